"""The install lists every package of the tree: an editable install finds a package that a wheel would leave out."""
from __future__ import annotations

import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_folder_is_installed():
    settings = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(settings["packages"])
    folders = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "torchrl_mbrl").rglob("__init__.py")}
    assert folders - listed == set(), f"add to pyproject.toml's packages: {sorted(folders - listed)}"
    assert "torchrl_mbrl.suite" in listed and settings["package-dir"]["torchrl_mbrl.suite"] == "envs"
