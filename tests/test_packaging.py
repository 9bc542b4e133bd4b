"""The install lists every package of the tree (an editable install finds a package that a wheel would leave out),
and every optional module the code imports belongs to a declared extra."""
from __future__ import annotations

import importlib.metadata
import re
import tomllib
from pathlib import Path

from torchrl_mbrl.extras import EXTRAS

ROOT = Path(__file__).resolve().parents[1]


def test_every_package_folder_is_installed():
    settings = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(settings["packages"])
    folders = {".".join(p.parent.relative_to(ROOT).parts) for p in (ROOT / "torchrl_mbrl").rglob("__init__.py")}
    assert folders - listed == set(), f"add to pyproject.toml's packages: {sorted(folders - listed)}"
    assert "torchrl_mbrl.suite" in listed and settings["package-dir"]["torchrl_mbrl.suite"] == "envs"


def _extras() -> dict[str, set[str]]:
    """pyproject.toml's extras, each with the requirements it installs, the project's own extras expanded."""
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]

    def expand(name: str) -> set[str]:
        names = set()
        for requirement in declared[name]:
            if requirement.startswith("torchrl_mbrl["):
                for inner in requirement.removeprefix("torchrl_mbrl[").rstrip("]").split(","):
                    names |= expand(inner.strip())
            else:
                names.add(re.split(r"[<>=!~\[; ]", requirement, maxsplit=1)[0].lower())
        return names

    return {name: expand(name) for name in declared}


def _distribution(module: str) -> str:
    """The distribution that provides a top-level module (``yaml`` -> ``pyyaml``): the installed one's name, else
    the module's own (every extra's module is installed where the suite runs; the oldest-version smoke runs
    without some)."""
    names = importlib.metadata.packages_distributions().get(module, [module])
    return names[0].lower().replace("_", "-")


def test_every_extra_the_code_requires_is_declared():
    extras = _extras()
    calls = set()
    for path in [*(ROOT / "torchrl_mbrl").rglob("*.py"), *(ROOT / "envs").rglob("*.py"), *(ROOT / "recipes").rglob("*.py")]:
        if path.name == "extras.py":  # its examples require modules of no extra
            continue
        calls |= set(re.findall(r"""require\(\s*["']([\w.]+)["']\s*,\s*["'](\w+)["']""", path.read_text()))
    assert calls, "no require(module, extra) call found"
    for module, extra in sorted(calls):
        top = module.split(".")[0]
        assert extra in extras, f"require({module!r}, {extra!r}): add the extra {extra!r} to pyproject.toml"
        assert top in EXTRAS[extra], f"require({module!r}, {extra!r}): add {top!r} to EXTRAS[{extra!r}]"
    for extra, modules in EXTRAS.items():
        assert extra in extras, f"EXTRAS names {extra!r}, which pyproject.toml does not declare"
        for module in modules:
            assert _distribution(module) in extras[extra], f"{module!r} ({_distribution(module)}) is not in [{extra}]"


def test_all_holds_every_extra_and_test_holds_all():
    extras = _extras()
    for name, requirements in extras.items():
        if name not in ("all", "test"):
            assert requirements <= extras["all"], f"[all] lacks {sorted(requirements - extras['all'])} of [{name}]"
    assert extras["all"] <= extras["test"] and {"pytest", "pytest-xdist"} <= extras["test"]


def test_the_core_install_holds_the_library_only():
    core = {re.split(r"[<>=!~\[; ]", r, maxsplit=1)[0].lower()
            for r in tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]}
    assert core == {"torch", "torchrl", "tensordict", "gymnasium", "mujoco", "numpy"}
