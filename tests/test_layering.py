"""The dependency runs one way: the MBBL suite (``torchrl_mbrl.suite``, the top-level ``envs/`` folder) builds on
the generic library, and nothing generic imports it."""
from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
GENERIC = ["torchrl_mbrl", "torchrl_mbrl.collectors", "torchrl_mbrl.envs", "torchrl_mbrl.modules", "torchrl_mbrl.objectives",
           "torchrl_mbrl.planners", "torchrl_mbrl.recipe", "torchrl_mbrl.record", "torchrl_mbrl.trainers",
           "torchrl_mbrl.seeding", "torchrl_mbrl.finite", "torchrl_mbrl.envs.dm_control"]


@pytest.mark.parametrize("module", GENERIC)
def test_generic_packages_import_without_the_suite(module):
    code = f"import sys, {module}; assert 'torchrl_mbrl.suite' not in sys.modules, sorted(m for m in sys.modules if 'suite' in m)"
    # from the repository root, as a plain checkout: the local package is the one imported
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]


def test_no_generic_module_imports_the_suite():
    """Also the imports inside functions, which a fresh import would not run."""
    offenders = []
    for path in (ROOT / "torchrl_mbrl").rglob("*.py"):
        if path.parts[len(ROOT.parts) + 1] == "bench":  # the MBBL benchmark harness is built on the suite
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""] if isinstance(node, ast.ImportFrom) else []
            if any(n.startswith("torchrl_mbrl.suite") for n in names):
                offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders, offenders


def test_the_suite_registers_gymnasium_ids_on_import():
    code = ("import gymnasium, torchrl_mbrl.envs; assert 'mbbl/Hopper-v0' not in gymnasium.registry; "
            "import torchrl_mbrl.suite; assert 'mbbl/Hopper-v0' in gymnasium.registry")
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
