"""Typed recipe settings: a dataclass per recipe declares each key's type, range and choices, and
:func:`check_config` validates a composed config against it before anything runs, naming every bad key at once.

A recipe's YAML holds the values (the original code's protocol, with comments); its schema, a subclass of
:class:`RunSettings`, says what each key may be::

    @dataclass
    class SACSettings(RunSettings):
        env: str = setting(choices=ENV_NAMES)
        gamma: float = setting(ge=0, le=1)
        batch_size: int = setting(ge=1)
        hidden_sizes: list[int] = setting(ge=1)   # a range applies to every item of a list

    cfg = check_config(hydra_cfg, SACSettings, name="sac")   # a SACSettings, or ConfigError listing every bad key

Fields carry no defaults: the values come from the YAML and the command line, never from the schema.
A key some settings do not use is ``required`` only where it is used (``setting(required=uses_cem)``, a function
of the settings giving the reason or None), and :func:`options` hands a constructor the keys it takes.
"""
from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import inspect
import math
import sys
import types
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar, Union, get_args, get_origin, get_type_hints

import torch

from torchrl_mbrl.envs.tasks import TASK_FORMS, task_problem
from torchrl_mbrl.extras import require
from torchrl_mbrl.record import LOGGERS, RunSetupError

_omegaconf = require("omegaconf", "recipes", what="torchrl_mbrl.recipe")
DictConfig, ListConfig, OmegaConf = _omegaconf.DictConfig, _omegaconf.ListConfig, _omegaconf.OmegaConf

__all__ = ["ConfigError", "Rule", "RunSettings", "check_config", "describe_devices", "describe_rule",
           "exit_on_config_error", "host_checks", "host_checks_enabled", "options", "rule_of", "setting"]

S = TypeVar("S", bound="RunSettings")


class ConfigError(ValueError):
    """Bad recipe settings: ``problems`` holds one message per bad key (``key=value: what is valid``)."""

    def __init__(self, name: str, problems: Sequence[str]):
        self.name, self.problems = name, list(problems)
        keys = ", ".join(p.split("=", 1)[0].split(":", 1)[0] for p in self.problems)
        super().__init__(f"invalid settings for {name} ({keys}):\n" + "\n".join(f"  {p}" for p in self.problems))


@dataclass(frozen=True)
class Rule:
    """What a key's value may be beyond its type: bounds (numbers, or every number of a list), a set of
    choices, or a predicate with the words that describe it. ``required=False``: the key may be absent (None);
    a function of the settings: absent only where it returns None, else it returns why the key is needed
    (the settings that use it). ``option``: the value a constructor gets for it (:func:`options`)."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    choices: tuple | None = None
    valid: Callable[[Any], bool] | None = None
    valid_text: str = ""
    required: bool | Callable[[Any], str | None] = True
    option: Callable[[Any], Any] | None = None
    problem: Callable[[Any], str | None] | None = None

    def accepts(self, value: Any) -> bool:
        if isinstance(value, float) and not math.isfinite(value):
            return False
        if self.ge is not None and not value >= self.ge or self.gt is not None and not value > self.gt:
            return False
        if self.le is not None and not value <= self.le or self.lt is not None and not value < self.lt:
            return False
        if self.choices is not None and value not in self.choices:
            return False
        return self.valid is None or bool(self.valid(value))

    def describe(self) -> str:
        """The rule in words (after the type's, unless it names the values itself)."""
        if self.choices is not None:
            return "one of " + ", ".join(map(str, self.choices))
        low = f"[{self.ge}" if self.ge is not None else f"({self.gt}" if self.gt is not None else None
        high = f"{self.le}]" if self.le is not None else f"{self.lt})" if self.lt is not None else None
        if low and high:
            return f"in {low}, {high}"
        if low:
            return f"{'>=' if self.ge is not None else '>'} {low[1:]}"
        if high:
            return f"{'<=' if self.le is not None else '<'} {high[:-1]}"
        return self.valid_text


def setting(*, ge: float | None = None, gt: float | None = None, le: float | None = None, lt: float | None = None,
            choices: Sequence | None = None, valid: Callable[[Any], bool] | None = None, valid_text: str = "",
            required: bool | Callable[[Any], str | None] = True, option: Callable[[Any], Any] | None = None,
            problem: Callable[[Any], str | None] | None = None) -> Any:
    """A schema field: its annotation is the type, these its range, choices or predicate (see :class:`Rule`);
    ``problem(value)``, where given, says what is wrong with a value of the right type (None: nothing), for a check
    whose message is more than ``valid_text`` (an env name: the close matches)."""
    rule = Rule(ge, gt, le, lt, tuple(choices) if choices is not None else None, valid, valid_text, required, option,
                problem)
    return dataclasses.field(metadata={"rule": rule})


def rule_of(field: dataclasses.Field) -> Rule:
    """A schema field's :class:`Rule` (any value of its type for a field declared without :func:`setting`)."""
    return field.metadata.get("rule", Rule())


def options(settings: RunSettings, constructor: Callable, **given: Any) -> dict[str, Any]:
    """The keyword-only arguments of ``constructor`` that ``settings`` has a key for, with their values (through
    each key's ``option``, e.g. None as no limit), and ``given`` on top: one place names a constructor's keys, its
    signature (its positional arguments, the networks, are never settings).
    ``TRPOLoss(actor, critic, **options(cfg, TRPOLoss))``."""
    accepted = {name for name, p in inspect.signature(constructor).parameters.items() if p.kind is p.KEYWORD_ONLY}
    values = {}
    for field in dataclasses.fields(settings):
        if field.name in accepted and field.name not in given:
            value, convert = getattr(settings, field.name), rule_of(field).option
            values[field.name] = convert(value) if convert is not None else value
    return {**values, **given}


_HOST_CHECKS = contextvars.ContextVar("host_checks", default=True)


@contextlib.contextmanager
def host_checks(enabled: bool) -> Iterator[None]:
    """Whether settings are also checked against this machine (a device its torch can use, the memory a run would
    need): off where the settings are validated on one host to run on others (the harness's Ray and Slurm
    launchers), whose recipe processes then check them where they run."""
    token = _HOST_CHECKS.set(enabled)
    try:
        yield
    finally:
        _HOST_CHECKS.reset(token)


def host_checks_enabled() -> bool:
    """See :func:`host_checks` (on unless switched off)."""
    return _HOST_CHECKS.get()


def _is_device(name: Any) -> bool:
    """A device name (on this machine, with :func:`host_checks`: one this torch build can run on, so ``cuda`` on a
    CPU build is not one)."""
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        return False
    if not host_checks_enabled():
        return True
    if device.type == "cuda":
        return torch.cuda.is_available() and (device.index is None or device.index < torch.cuda.device_count())
    if device.type == "mps":
        return torch.backends.mps.is_available()
    return True


def describe_devices() -> str:
    """The devices a ``device`` setting may name on this machine, in words (the message for a bad one)."""
    available = ["cpu"] + (["cuda", *(f"cuda:{i}" for i in range(torch.cuda.device_count()))]
                           if torch.cuda.is_available() else [])
    return f"a torch device this build of torch can use: {', '.join(available)}"


@dataclass
class RunSettings:
    """The keys every recipe has: the task, the budget and the run's bookkeeping (:class:`~torchrl_mbrl.record.Run`)."""

    # any env name get_task resolves; a recipe refuses the kinds of env it cannot run in its relations()
    env: str = setting(problem=task_problem, valid_text=TASK_FORMS)
    seed: int = setting(ge=0)
    total_steps: int = setting(ge=1)
    obs_noise: float = setting(ge=0)
    action_noise: float = setting(ge=0)
    device: str = setting(valid=_is_device, valid_text=describe_devices())
    run_dir: str = setting(valid=lambda d: bool(d.strip()), valid_text="a folder of its own (not empty)")
    logger: str = setting(choices=LOGGERS)
    wandb_project: str = setting()
    wandb_group: str | None = setting()
    wandb_mode: str = setting(choices=("offline", "online"))
    resume: bool = setting()
    checkpoint_every: int = setting(ge=0)  # env steps; 0: never
    progress: bool = setting()

    def relations(self) -> Iterator[str]:
        """Problems between keys, checked once every key is valid on its own; subclasses extend it."""
        return iter(())

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain data, as a run records them: a key these settings do not use (one required only
        where it is used, and left unset here) is left out, so that a recipe gaining such a key does not make the
        runs recorded before it look different."""
        values = dataclasses.asdict(self)
        for field in dataclasses.fields(self):
            required = rule_of(field).required
            if callable(required) and values[field.name] is None and required(self) is None:
                del values[field.name]
        return values


_TYPE_WORDS = {int: "an integer", float: "a number", str: "a string", bool: "true or false", type(None): "null"}


def _describe_type(tp: Any) -> str:
    if get_origin(tp) in (Union, types.UnionType):
        return " or ".join(_describe_type(a) for a in get_args(tp))
    if get_origin(tp) is list:
        item = get_args(tp)[0] if get_args(tp) else Any
        return f"a list of {_describe_type(item).removeprefix('an ').removeprefix('a ')}s"
    return _TYPE_WORDS.get(tp, getattr(tp, "__name__", str(tp)))


def _expected(tp: Any, rule: Rule) -> str:
    """What a key may be, in words: ``"a number in [0, 1]"``, ``"one of csv, wandb, none"``."""
    if rule.choices is not None or (rule.valid_text and rule.ge is rule.gt is rule.le is rule.lt is None):
        return rule.describe()  # the rule names the values itself
    if get_origin(tp) in (Union, types.UnionType):
        return " or ".join(_expected(arm, rule) if arm is not type(None) else "null" for arm in get_args(tp))
    return " ".join(filter(None, (_describe_type(tp), rule.describe())))


def describe_rule(tp: Any, rule: Rule) -> str:
    """What a key may be and whether it must be set, in words (``--help``): ``"an integer >= 1"``,
    ``"an integer >= 1; needed with optimizer=cem"`` (a ``required`` function's docstring says where)."""
    text = _expected(tp, rule)
    if callable(rule.required):
        return f"{text}; needed with {(rule.required.__doc__ or rule.required.__name__).strip()}"
    return text if rule.required else f"{text}; optional"


_INVALID = object()


def _convert(value: Any, tp: Any, rule: Rule) -> Any:
    """``value`` as type ``tp`` satisfying ``rule`` (numbers and list items), or ``_INVALID``."""
    if tp is Any:
        return value
    if get_origin(tp) in (Union, types.UnionType):
        for option in get_args(tp):
            converted = _convert(value, option, rule)
            if converted is not _INVALID:
                return converted
        return _INVALID
    if get_origin(tp) is list:
        if not isinstance(value, (list, tuple)):
            return _INVALID
        item = get_args(tp)[0] if get_args(tp) else Any
        items = [_convert(v, item, rule) for v in value]
        return _INVALID if any(v is _INVALID for v in items) else items
    if tp is type(None):
        return None if value is None else _INVALID
    if tp is bool:
        converted = value if isinstance(value, bool) else _INVALID
    elif tp is int:  # 2e5 (a float on a command line) is the integer 200000; 1.5 and true are not integers
        if isinstance(value, float) and value.is_integer():
            value = int(value)
        converted = value if isinstance(value, int) and not isinstance(value, bool) else _INVALID
    elif tp is float:
        converted = float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else _INVALID
    elif tp is str:
        converted = value if isinstance(value, str) else _INVALID
    else:
        converted = value if isinstance(value, tp) else _INVALID
    if converted is _INVALID or converted is None or isinstance(converted, bool):
        return converted
    return converted if rule.accepts(converted) else _INVALID


def check_config(config: Mapping | DictConfig, schema: type[S], *, name: str) -> S:
    """``config`` (a composed recipe config, interpolations resolved) as an instance of ``schema``.

    Raises:
        ConfigError: one message per bad key: a wrong type, a value out of range or not among the choices, a
            key the schema does not have, a required key missing (one required by a function of the settings:
            once every key is valid on its own); then the schema's :meth:`relations`.
    """
    if isinstance(config, schema):
        return config
    values = OmegaConf.to_container(config, resolve=True) if isinstance(config, (DictConfig, ListConfig)) else dict(config)
    values.pop("hydra", None)  # Hydra's own node, when the YAML is read without Hydra
    hints = get_type_hints(schema)
    fields = {f.name: f for f in dataclasses.fields(schema)}
    problems, typed = [], {}
    for key in values:
        if key not in fields:
            problems.append(f"{key}: not a setting of {name}; valid: {', '.join(fields)}")
    for key, field in fields.items():
        rule = rule_of(field)
        if key not in values:
            if rule.required is True:
                problems.append(f"{key}: missing")
            typed[key] = None
            continue
        converted = _convert(values[key], hints[key], rule)
        if converted is _INVALID:
            problems.append(f"{key}={values[key]!r}: expected {_expected(hints[key], rule)}")
        elif rule.problem is not None and converted is not None and (problem := rule.problem(converted)) is not None:
            problems.append(f"{key}={values[key]!r}: {problem}")
        typed[key] = converted
    if not problems:
        instance = schema(**typed)
        problems = [f"{key}: missing ({why})" for key, field in fields.items() if callable(rule_of(field).required)
                    and typed[key] is None and (why := rule_of(field).required(instance))]
        problems = problems or list(instance.relations())
        if not problems:
            return instance
    raise ConfigError(name, problems)


@contextlib.contextmanager
def exit_on_config_error() -> Iterator[None]:
    """For a recipe's ``main``: bad settings, and a run that cannot start or resume as asked (its folder in use,
    its checkpoint damaged, its settings changed: :class:`~torchrl_mbrl.record.files.RunSetupError`), print their
    messages (no traceback) and exit with status 2."""
    try:
        yield
    except (ConfigError, RunSetupError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
