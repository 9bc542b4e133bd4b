"""``--help`` text from a schema and a YAML: each key's type, range or choices (the schema), its default and
comment (the YAML, where the values and their provenance live), and the folder's ``--config-name`` variants."""
from __future__ import annotations

import dataclasses
import re
import textwrap
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, get_type_hints

from torchrl_mbrl.recipe.settings import RunSettings, describe_rule, rule_of

__all__ = ["YamlEntry", "dataclass_help", "read_yaml_entries", "settings_help"]

_KEY = re.compile(r"^([A-Za-z_][\w-]*):\s?(.*)$")
_COMMENT = re.compile(r"\s+#\s?")  # a comment after a value (values here hold no " #")
WIDTH = 100


@dataclass
class YamlEntry:
    """A top-level key of a YAML file as written: its value's text, its comment (continuation lines joined) and
    the comment line heading its group (``# planner: ...``), if one precedes it."""

    key: str
    value: str
    comment: str = ""
    heading: str = ""


def read_yaml_entries(text: str) -> tuple[list[str], list[YamlEntry]]:
    """The lines of the file's leading comment and its top-level keys, in order; nested blocks (``hydra:``) are
    skipped.

    Examples:
        >>> title, entries = read_yaml_entries("# SAC\\n\\n# networks\\nlr: 3.0e-4  # Adam\\n    # both nets\\nseed: 0\\n")
        >>> title, [(e.key, e.value, e.comment, e.heading) for e in entries]
        (['SAC'], [('lr', '3.0e-4', 'Adam both nets', 'networks'), ('seed', '0', '', '')])
    """
    title, heading, entries, nested, in_title = [], [], [], False, True
    for line in text.splitlines():
        stripped = line.strip()
        if not stripped:  # a blank line ends the title and a heading that no key follows
            heading, in_title = [], False
            continue
        if line.startswith("#"):
            (title if in_title else heading).append(stripped.lstrip("#").strip())
            continue
        if stripped.startswith("#"):  # an indented comment line: the previous key's comment goes on
            if entries and not nested:
                entries[-1].comment = f"{entries[-1].comment} {stripped.lstrip('#').strip()}".strip()
            continue
        match = _KEY.match(line)
        in_title = False
        if match is None:  # inside a nested block
            continue
        value, *comment = _COMMENT.split(match.group(2), maxsplit=1)
        value, comment = value.strip(), "".join(comment)
        nested = not value
        if not nested:
            entries.append(YamlEntry(match.group(1), value, comment.strip(), " ".join(heading)))
        heading = []
    return title, entries


def _block(name: str, kind: str, default: str, comment: str) -> list[str]:
    """One key: ``name = default`` then its type and comment, indented and wrapped."""
    lines = [f"  {name} = {default}" if default else f"  {name}"]
    text = ". ".join(part for part in (kind, comment) if part)
    lines += textwrap.wrap(text, WIDTH, initial_indent="      ", subsequent_indent="      ") if text else []
    return lines


def settings_help(schema: type[RunSettings], yaml_path: str | Path, *, usage: str, about: str = "",
                  variants: Sequence[str] = (), default_variant: str | None = None,
                  env_overrides: str | Path | None = None) -> str:
    """A recipe's ``--help``: ``usage`` and ``about``, its variants (the YAML files of its folder, with their first
    comment line), then every key of ``yaml_path`` with its rule and comment, and the schema's keys this YAML
    leaves unset."""
    yaml_path = Path(yaml_path)
    title, entries = read_yaml_entries(yaml_path.read_text())
    hints, fields = get_type_hints(schema), {f.name: f for f in dataclasses.fields(schema)}
    out = [f"usage: {usage}", ""]
    if about:
        out += [about, ""]
    if len(variants) > 1:
        out.append("variants (--config-name NAME):")
        for name in variants:
            first = (read_yaml_entries((yaml_path.parent / f"{name}.yaml").read_text())[0] or [""])[0]
            mark = " (the default)" if name == default_variant else ""
            out.append(f"  {name:<12}{first}{mark}")
        out.append("")
    out.append(f"settings of {yaml_path.name} (key=value on the command line):")
    out += [f"  # {line}" for line in title]
    if env_overrides is not None and Path(env_overrides).exists():
        out.append(f"  per-env defaults: {Path(env_overrides).name} (the command line wins)")
    for entry in entries:
        if entry.key not in fields:
            continue
        if entry.heading:
            out += ["", f"  # {entry.heading}"]
        out += _block(entry.key, describe_rule(hints[entry.key], rule_of(fields[entry.key])), entry.value,
                      entry.comment)
    unset = [name for name in fields if name not in {e.key for e in entries}]
    if unset:
        out += ["", f"  # not set in {yaml_path.name}"]
        for name in unset:
            out += _block(name, describe_rule(hints[name], rule_of(fields[name])), "", "")
    out += ["", "--hydra-help: Hydra's own options"]
    return "\n".join(out)


def _docstring_args(doc: str) -> dict[str, str]:
    """The ``Args:`` section of a Google docstring: name -> text (``a / b: text`` gives both names the text)."""
    args, names, lines = {}, [], doc.splitlines()
    start = next((i for i, line in enumerate(lines) if line.strip() == "Args:"), None)
    if start is None:
        return args
    indent = None
    for line in lines[start + 1:]:
        if not line.strip():
            continue
        depth = len(line) - len(line.lstrip())
        indent = depth if indent is None else indent
        if depth < indent:
            break
        head, sep, text = line.strip().partition(": ")
        if depth == indent and sep:
            names = [n.strip() for n in head.split("/")]
            for name in names:
                args[name] = text.strip()
        else:
            for name in names:
                args[name] = f"{args[name]} {line.strip()}"
    return args


def _default(field: dataclasses.Field) -> Any:
    if field.default is not dataclasses.MISSING:
        return field.default
    return field.default_factory() if field.default_factory is not dataclasses.MISSING else None


def dataclass_help(cls: type, *, skip: Iterable[str] = ()) -> str:
    """A plain dataclass's fields for ``--help``: ``name = default``, its annotation and its ``Args:`` text."""
    args, skip = _docstring_args(cls.__doc__ or ""), set(skip)
    out = []
    for field in dataclasses.fields(cls):
        if field.name not in skip:
            kind = field.type if isinstance(field.type, str) else getattr(field.type, "__name__", str(field.type))
            out += _block(field.name, kind, repr(_default(field)), args.get(field.name, ""))
    return "\n".join(out)
