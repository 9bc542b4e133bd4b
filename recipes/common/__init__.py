"""Code shared by the recipes (importable once a recipe puts ``recipes/`` on ``sys.path``)."""
