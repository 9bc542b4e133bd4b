"""The README's main job does what the README says: its command, read from the README itself, runs to the end and
its episodes score what the README claims."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

from main_job import readme_main_job, with_overrides  # noqa: E402  (benchmarks/ is not a package)

# the sentence of the README that states the main job's outcome, e.g. "its last two episodes score at least 190"
CLAIM = re.compile(r"its\s+last\s+(\w+)\s+episodes\s+score\s+at\s+least\s+(\d+)\s+of\s+the\s+maximum\s+200")
WORDS = {"two": 2, "three": 3, "four": 4}


def test_the_readme_names_a_command_and_its_outcome():
    argv = readme_main_job()
    assert argv[:2] == ["python", "recipes/shooting/shooting.py"] and any(a.startswith("seed=") for a in argv)
    assert CLAIM.search((ROOT / "README.md").read_text()), "the README states no checkable outcome of its main job"


def test_the_main_job_scores_what_the_readme_claims(tmp_path):
    count, threshold = CLAIM.search((ROOT / "README.md").read_text()).groups()
    count, threshold = WORDS[count], int(threshold)
    argv = with_overrides(readme_main_job()[1:], run_dir=tmp_path / "quickstart", progress="false")
    one_thread = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}  # beside the other test worker
    done = subprocess.run([sys.executable, *argv], cwd=ROOT, env=one_thread, capture_output=True, text=True,
                          timeout=2400)
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads((tmp_path / "quickstart" / "results.json").read_text())
    returns = results["episode_returns"]
    assert results["status"] == "finished" and len(returns) == results["total_steps"] // 200
    assert all(r >= threshold for r in returns[-count:]), f"episode returns {returns}: the README claims the last " \
                                                         f"{count} score at least {threshold}"
