"""A core install (no extra): the library imports and runs, and what needs an extra says which one to install.

Each test runs a script in a fresh interpreter whose import system behaves as if the extras' packages were not
installed (every meta-path finder answers "not found" for them, so ``importlib.util.find_spec`` returns None and
``import`` raises ``ModuleNotFoundError``, as on a core install).
"""
from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: the top-level modules of every extra's packages (and pandas, which no part of the project needs)
EXTRA_MODULES = ("hydra", "omegaconf", "tqdm", "yaml", "matplotlib", "wandb", "dm_control", "pandas", "ray", "submitit")

HIDE_EXTRAS = f"""
import sys

HIDDEN = {EXTRA_MODULES!r}


class Hidden:
    '''A meta-path finder that answers "not found" for the hidden packages and asks ``finder`` otherwise.'''

    def __init__(self, finder):
        self.finder = finder

    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in HIDDEN:
            return None
        find = getattr(self.finder, "find_spec", None)
        return find(name, path, target) if find else None

    def __getattr__(self, name):  # find_distributions (importlib.metadata), invalidate_caches, ...
        return getattr(self.finder, name)


sys.meta_path[:] = [Hidden(finder) for finder in sys.meta_path]
"""

BLOCKS = ("envs", "modules", "planners", "objectives", "trainers", "collectors", "record", "suite", "seeding",
          "finite", "progress", "extras", "compat")


def run_without_extras(body: str, timeout: int = 600) -> subprocess.CompletedProcess:
    """Run ``body`` in a fresh interpreter without the extras' packages; the script's output on failure."""
    script = HIDE_EXTRAS + textwrap.dedent(body)
    done = subprocess.run([sys.executable, "-c", script], cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, done.stdout + done.stderr
    return done


def test_the_hidden_packages_are_missing():
    """The check itself: with the finders wrapped, an extra's package is neither found nor importable."""
    run_without_extras("""
        import importlib.util
        assert importlib.util.find_spec("yaml") is None
        try:
            import yaml
        except ModuleNotFoundError as error:
            assert error.name == "yaml"
        else:
            raise AssertionError("yaml imported")
    """)


def test_the_library_and_every_block_import_without_extras():
    run_without_extras(f"""
        import importlib
        import torchrl_mbrl
        for block in {BLOCKS!r}:
            importlib.import_module("torchrl_mbrl." + block)
        loaded = sorted(name for name in sys.modules if name.split(".")[0] in HIDDEN)
        assert not loaded, loaded
    """)


def test_blocks_run_end_to_end_without_extras():
    """A suite env's rollout under a TensorDictModule policy, an ensemble's prediction and a run's progress
    display (log lines without tqdm)."""
    run_without_extras("""
        import torch
        from tensordict.nn import TensorDictModule

        from torchrl_mbrl.modules import EnsembleWorldModel
        from torchrl_mbrl.record.progress import RunProgress
        from torchrl_mbrl.suite import make_env

        torch.manual_seed(0)
        env = make_env("Pendulum", seed=0)
        obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
        policy = TensorDictModule(torch.nn.Sequential(torch.nn.Linear(obs_dim, act_dim), torch.nn.Tanh()),
                                  in_keys=["observation"], out_keys=["action"])
        rollout = env.rollout(20, policy)
        assert rollout["next", "reward"].shape == (20, 1), rollout
        model = EnsembleWorldModel(obs_dim, act_dim, num_members=3, hidden_sizes=(16,))
        predicted = model(rollout.select("observation", "action"))["next", "observation"]
        assert predicted.shape == (20, obs_dim) and torch.isfinite(predicted).all()

        progress = RunProgress(total=20, desc="core", show=True)
        progress.hear("acting", {"steps": 5})
        progress.batch_done(20, 20, last_return=float(rollout["next", "reward"].sum()), fps=100.0)
        progress.close()
        assert not progress.show and progress.bar is None  # no tqdm: log lines, no bar
        loaded = sorted(name for name in sys.modules if name.split(".")[0] in HIDDEN)
        assert not loaded, loaded
    """)


def test_module_writes_never_import_pandas():
    """tensordict 0.14 probes for pandas on every TensorDictModule write; :mod:`torchrl_mbrl.compat` skips the
    probe for plain tensors (as tensordict 0.15 does), so pandas, where installed, is never imported."""
    done = subprocess.run([sys.executable, "-c", textwrap.dedent("""
        import sys
        import torch
        from tensordict import TensorDict
        from tensordict.nn import TensorDictModule
        import torchrl_mbrl

        module = TensorDictModule(torch.nn.Linear(2, 2), in_keys=["x"], out_keys=["y"])
        assert module(TensorDict(x=torch.zeros(3, 2), batch_size=[3]))["y"].shape == (3, 2)
        assert TensorDict.from_any({"z": torch.zeros(2)})["z"].shape == (2,)  # other inputs still convert
        assert "pandas" not in sys.modules
    """)], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout + done.stderr


#: what needs an extra, and the extra
NEEDS_AN_EXTRA = {
    "import torchrl_mbrl.recipe": "recipes",
    "import runpy; runpy.run_path('recipes/shooting/shooting.py', run_name='recipe')": "recipes",
    "import torchrl_mbrl.bench": "bench",
    "from torchrl_mbrl.envs.dm_control import parse_dm_control_name; parse_dm_control_name('cartpole-swingup')": "dmc",
    "from pathlib import Path; from types import SimpleNamespace; from torchrl_mbrl.record.run import make_logger;"
    " make_logger('wandb', Path('.'), SimpleNamespace(algorithm='a', env='e', seed=0, config={}), 'p', None,"
    " 'offline')": "wandb",
}


def test_a_missing_extra_is_named():
    """What needs an extra raises one ImportError line with the extra and the command that installs it (one
    interpreter for all the cases: each starts with an import of torch)."""
    run_without_extras(f"""
        import traceback
        from torchrl_mbrl.extras import MissingExtraError

        problems = []
        for code, extra in {NEEDS_AN_EXTRA!r}.items():
            try:
                exec(code, {{}})
            except MissingExtraError as error:
                message = str(error)
                if "\\n" in message or f"the {{extra!r}} extra" not in message \\
                        or f"pip install 'torchrl_mbrl[{{extra}}]'" not in message:
                    problems.append(f"{{code}}: {{message}}")
            except Exception:
                problems.append(f"{{code}}: " + traceback.format_exc(limit=-3))
            else:
                problems.append(f"{{code}}: no error")
        assert not problems, "\\n\\n".join(problems)
    """)
