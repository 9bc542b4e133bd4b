"""PETS-RS: PETS's PE ensemble planned with random shooting.

    python recipes/pets_rs/pets_rs.py env=CartPole seed=0 total_steps=200000

The shared loop is ``recipes/common/shooting.py``; this entry point adds the recipe's config.yaml and
env_overrides.yaml. Logs ``train/episode_return``, ``time/planning_s`` (seconds per action), ``model/*`` and ``time/model_fit_s``
against env steps; writes ``run_dir/results.json``; checkpoints every ``checkpoint_every`` steps.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # recipes/: the shared loop
from common.shooting import recipe  # noqa: E402

train, main = recipe(__file__)

if __name__ == "__main__":
    main()
