"""The committed results overview (``benchmarks/results/overview.md``, linked from the README) is what
``bench report`` makes of the committed runs today: rerunning the command at its top gives the same files."""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
OVERVIEW = ROOT / "benchmarks" / "results" / "overview.md"


def test_the_committed_overview_is_regenerated_by_the_command_at_its_top(tmp_path):
    command = re.search(r"^    (python -m torchrl_mbrl\.bench report .*)$", OVERVIEW.read_text(), re.M).group(1)
    args = shlex.split(command)[1:]
    assert "to=benchmarks/results" in args and "tables=[overview]" in args, command
    args = [f"to={tmp_path}" if a.startswith("to=") else a for a in args]
    done = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 0, done.stderr[-2000:]
    written = (tmp_path / "overview.md").read_text().replace(f"to={tmp_path}", "to=benchmarks/results")
    assert written == OVERVIEW.read_text(), "rerun the command at the top of benchmarks/results/overview.md"
    assert (tmp_path / "overview.csv").read_text() == (OVERVIEW.with_suffix(".csv")).read_text()
