"""A run's progress on screen: a bar that moves per env step and shows the headway of a model fit."""
from __future__ import annotations

import logging
import time
from typing import Any

try:
    from tqdm.auto import tqdm
except ModuleNotFoundError:  # a core install (tqdm comes with the 'recipes' extra): log lines instead of a bar
    tqdm = None

__all__ = ["RunProgress"]

log = logging.getLogger(__name__)


class RunProgress:
    """A tqdm bar over the run's env steps (or, with ``show`` off, a log line every ``log_every_s`` seconds).

    :meth:`batch_done` sets it to the run's recorded position; in between, :meth:`hear` (a
    :mod:`torchrl_mbrl.progress` listener) moves it by the steps the policy acts (``report("acting", steps=n)``,
    a count the next batch's record corrects) and shows other phases' reports as a postfix
    (``report("model_fit", epoch=3, loss=0.12)``: ``model_fit=epoch 3 loss 0.12``). The screen is refreshed at
    most every ``refresh_s`` seconds, so a report costs a clock read.

    Args:
        total: the run's env-step budget.
        desc: the bar's label.
        show: draw a bar (off: log lines, e.g. without a terminal; log lines also where tqdm is not installed).
        initial: the env steps already done (a resumed run).
    """

    def __init__(self, *, total: int, desc: str, show: bool, initial: int = 0, refresh_s: float = 0.25,
                 log_every_s: float = 30.0):
        self.total, self.desc, self.show = total, desc, show and tqdm is not None
        self.refresh_s, self.log_every_s = refresh_s, log_every_s
        self.bar = None
        self.env_steps = initial  # the run's recorded position
        self.acted = 0  # env steps acted since it (a provisional count)
        self.postfix: dict[str, str] = {}
        self._last_refresh = self._last_log = time.perf_counter()

    @property
    def position(self) -> int:
        """The env step shown: the recorded one plus the steps acted since, within the budget."""
        return min(self.env_steps + self.acted, self.total)

    def batch_done(self, env_steps: int, steps: int, last_return: float, fps: float) -> None:
        """The run recorded a batch of ``steps`` env steps, reaching ``env_steps``."""
        self.env_steps, self.acted = env_steps, 0
        self.postfix.update(ret=f"{last_return:.1f}", fps=f"{fps:.0f}")
        if self.show:
            bar = self._bar(initial=env_steps - steps)
            bar.set_postfix(self.postfix, refresh=False)
            bar.update(env_steps - bar.n)
        elif time.perf_counter() - self._last_log > self.log_every_s:
            log.info("step %d/%d  last return %.1f  %.0f steps/s%s", env_steps, self.total, last_return, fps,
                     self._phases_text())
            self._last_log = time.perf_counter()

    def hear(self, phase: str, values: dict[str, Any]) -> None:
        """A :mod:`torchrl_mbrl.progress` report: ``steps`` acted, or a phase's headway for the postfix."""
        if "steps" in values:
            self.acted += int(values["steps"])
        else:
            self.postfix[phase] = " ".join(f"{k} {_short(v)}" for k, v in values.items())
        now = time.perf_counter()
        if now - self._last_refresh < self.refresh_s:
            return
        self._last_refresh = now
        if self.show:
            bar = self._bar(initial=self.env_steps)
            bar.set_postfix(self.postfix, refresh=False)
            if self.position != bar.n:
                bar.update(self.position - bar.n)
            else:
                bar.refresh()
        elif now - self._last_log > self.log_every_s:
            log.info("step %d/%d%s", self.position, self.total, self._phases_text())
            self._last_log = now

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()

    def _bar(self, initial: int):
        if self.bar is None:
            self.bar = tqdm(total=self.total, initial=initial, unit="step", desc=self.desc)
        return self.bar

    def _phases_text(self) -> str:
        return "".join(f"  {k}: {v}" for k, v in self.postfix.items() if k not in ("ret", "fps"))


def _short(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)
