"""The documentation holds: every ``python`` block of ``docs/*.md`` runs (a page's blocks in order, in one
namespace), every recipe command in a ``bash`` block names an existing recipe, config and keys, and every relative
link of the Markdown pages points at a file (and, into a Markdown page, at a heading it has)."""
from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from torchrl_mbrl.bench.config import find_recipes

ROOT = Path(__file__).resolve().parents[1]
DOC_PAGES = sorted((ROOT / "docs").glob("*.md"))
MARKDOWN = [ROOT / "README.md", *DOC_PAGES, *sorted((ROOT / "recipes").glob("**/README.md")),
            ROOT / "benchmarks" / "README.md"]
FRONT_PAGE_LINES = 260  # the front page stays a page: what it is, quick start, layout, where to add things, links

BLOCK = re.compile(r"^```(\w*)\n(.*?)^```", flags=re.S | re.M)
LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")
RUNNER = """
import sys
namespace = {"__name__": "__doc_page__"}
for i, block in enumerate(sys.argv[1:]):
    try:
        exec(compile(block, f"<block {i + 1}>", "exec"), namespace)
    except BaseException:
        print(f"block {i + 1} of the page failed:\\n{block}", file=sys.stderr)
        raise
"""


def blocks(path: Path, language: str) -> list[str]:
    return [body for lang, body in BLOCK.findall(path.read_text()) if lang == language]


def without_code(text: str) -> str:
    """The page without its fenced blocks, where a ``[x](y)`` is code, not a link."""
    return BLOCK.sub("", text)


def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower().replace("`", ""))
    return text.replace(" ", "-")


def anchors(path: Path) -> set[str]:
    return {slug(m) for m in re.findall(r"^#+ (.*)$", without_code(path.read_text()), flags=re.M)}


@pytest.mark.parametrize("page", DOC_PAGES, ids=lambda p: p.name)
def test_the_python_blocks_of_a_doc_page_run(page, tmp_path):
    code = blocks(page, "python")
    if not code:
        pytest.skip(f"{page.name} has no python block")
    one_thread = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    done = subprocess.run([sys.executable, "-c", RUNNER, *code], cwd=tmp_path, env=one_thread,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, f"{page.name}: {done.stderr[-4000:]}"


INLINE_RECIPE = re.compile(r"`(python recipes/[^`]+)`")


def recipe_commands(path: Path) -> list[list[str]]:
    """Every ``python recipes/...`` command of the page, as argv (comments dropped): in its bash blocks, and inline
    in backticks in its text."""
    lines = [line for block in blocks(path, "bash") for line in block.splitlines()]
    lines += INLINE_RECIPE.findall(without_code(path.read_text()))
    commands = []
    for line in lines:
        line = line.split(" #", 1)[0].strip()
        for step in line.split("&&"):
            argv = shlex.split(step)
            template = any("<" in arg for arg in argv)  # <a|b> placeholders: a pattern of commands, not one
            if len(argv) > 1 and argv[0] == "python" and argv[1].startswith("recipes/") and "--help" not in argv \
                    and not template:
                commands.append(argv)
    return commands


def bench_commands(path: Path) -> list[list[str]]:
    commands = []
    for block in blocks(path, "bash"):
        for line in block.splitlines():
            argv = shlex.split(line.split(" #", 1)[0])
            if argv[:3] == ["python", "-m", "torchrl_mbrl.bench"]:
                commands.append(argv)
    return commands


def check_recipe_command(argv: list[str]) -> None:
    """The recipe and its config exist, every override names a key of the config, and the recipe's own
    ``configure`` accepts the values (Hydra's composition, then the schema: nothing runs)."""
    script = ROOT / argv[1]
    assert script.is_file(), f"{shlex.join(argv)}: no recipe {argv[1]}"
    args = argv[2:]
    config = "config"
    if "--config-name" in args:
        at = args.index("--config-name")
        config = args[at + 1]
        args = args[:at] + args[at + 2:]
    yaml_file = script.parent / f"{config}.yaml"
    assert yaml_file.is_file(), f"{shlex.join(argv)}: no config {yaml_file.relative_to(ROOT)}"
    keys = set(yaml.safe_load(yaml_file.read_text()))
    for arg in args:
        assert "=" in arg, f"{shlex.join(argv)}: {arg!r} is not a key=value override"
        key = arg.split("=", 1)[0]
        assert key in keys, f"{shlex.join(argv)}: {key!r} is not a key of {yaml_file.relative_to(ROOT)}"
    name = script.parent.name if config == "config" else config
    try:
        find_recipes(ROOT / "recipes")[name].settings(args)
    except ValueError as error:  # Hydra's refusal, or the schema's ConfigError
        raise AssertionError(f"{shlex.join(argv)}: the recipe refuses its settings: {error}") from None


@pytest.mark.parametrize("page", MARKDOWN, ids=lambda p: str(p.relative_to(ROOT)))
def test_the_recipe_commands_of_a_page_name_real_recipes_and_keys(page):
    for argv in recipe_commands(page):
        check_recipe_command(argv)
    for argv in bench_commands(page):
        for arg in argv[3:]:
            if arg.startswith("config="):
                assert (ROOT / arg.split("=", 1)[1]).is_file(), f"{shlex.join(argv)}: no such sweep file"


def test_the_command_check_catches_a_bad_key_a_bad_value_and_a_missing_recipe():
    with pytest.raises(AssertionError, match="not a key"):
        check_recipe_command(["python", "recipes/sac/sac.py", "env=Pendulum", "learning_rate=1"])
    with pytest.raises(AssertionError, match="no recipe"):
        check_recipe_command(["python", "recipes/nope/nope.py"])
    with pytest.raises(AssertionError, match="refuses its settings"):
        check_recipe_command(["python", "recipes/sac/sac.py", "env=Pendulum", "gamma=2.0"])
    with pytest.raises(AssertionError, match="no config"):
        check_recipe_command(["python", "recipes/shooting/shooting.py", "--config-name", "pets_nope"])


@pytest.mark.parametrize("page", MARKDOWN, ids=lambda p: str(p.relative_to(ROOT)))
def test_the_relative_links_of_a_page_resolve(page):
    assert page.is_file(), f"{page.relative_to(ROOT)} is missing"
    broken = []
    for target in LINK.findall(without_code(page.read_text())):
        if re.match(r"^[a-z]+:", target):  # https:, mailto:
            continue
        path, _, anchor = target.partition("#")
        resolved = (page.parent / path).resolve() if path else page
        if not resolved.exists():
            broken.append(f"{target} (no {resolved.relative_to(ROOT) if ROOT in resolved.parents else resolved})")
        elif anchor and resolved.suffix == ".md" and anchor not in anchors(resolved):
            broken.append(f"{target} (no heading #{anchor} in {resolved.name})")
    assert not broken, f"{page.relative_to(ROOT)}: broken links: {broken}"


def test_every_recipe_has_a_page_that_links_the_deviations_table():
    for script in sorted((ROOT / "recipes").glob("*/*.py")):
        if script.stem != script.parent.name:
            continue
        page = script.parent / "README.md"
        assert page.is_file(), f"recipes/{script.parent.name} has no README.md"
        assert "../README.md#deviations-from-the-original-code" in page.read_text(), \
            f"{page.relative_to(ROOT)} does not link the deviations table"


def test_the_front_page_stays_short():
    lines = (ROOT / "README.md").read_text().count("\n")
    assert lines <= FRONT_PAGE_LINES, f"README.md has {lines} lines; move detail to docs/ (at most {FRONT_PAGE_LINES})"
