"""Progress of long work (a model fit, a run's env steps), reported to whoever listens: a no-op when no one does.

Library code calls :func:`report` where a long loop makes headway (``report("model_fit", epoch=3, loss=0.12)``);
a :class:`~torchrl_mbrl.record.Run` listens while inside ``with run:`` and shows it on its progress bar. This module
imports nothing from the project, so any floor of it may report.

Examples:
    >>> heard = []
    >>> report("model_fit", epoch=1, loss=0.5)  # nobody listens: nothing happens
    >>> with listening(lambda phase, values: heard.append((phase, values))):
    ...     report("model_fit", epoch=2, loss=0.25)
    >>> heard
    [('model_fit', {'epoch': 2, 'loss': 0.25})]
"""
from __future__ import annotations

from contextlib import contextmanager
from typing import Any, Callable, Iterator

__all__ = ["Listener", "add_listener", "listening", "remove_listener", "report"]

#: Called with the phase and the reported values; it should return fast (a loop step waits on it).
Listener = Callable[[str, dict[str, Any]], None]

# the innermost listener hears: a stack, not a contextvar, so that a collector's worker threads reach it too
_listeners: list[Listener] = []


def report(phase: str, **values: Any) -> None:
    """Tell the innermost listener that ``phase`` made headway (``values``: e.g. ``epoch``, ``loss``, ``steps``)."""
    if _listeners:
        _listeners[-1](phase, values)


def add_listener(listener: Listener) -> None:
    """Hear every :func:`report` from now on, until :func:`remove_listener` (or a listener added after it)."""
    _listeners.append(listener)


def remove_listener(listener: Listener) -> None:
    """Stop ``listener`` hearing reports; one that is not listening is ignored."""
    if listener in _listeners:
        _listeners.remove(listener)


@contextmanager
def listening(listener: Listener) -> Iterator[None]:
    """``listener`` hears the reports made inside the block."""
    add_listener(listener)
    try:
        yield
    finally:
        remove_listener(listener)
