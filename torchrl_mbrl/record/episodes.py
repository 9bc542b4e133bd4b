"""Episode accounting: the episodes that end in a run's collector batches (and the partial ones they carry on), and
the evaluation episodes a run plays."""
from __future__ import annotations

from typing import NamedTuple

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = ["EpisodeLog", "FinishedEpisode", "play_episodes"]


class FinishedEpisode(NamedTuple):
    """An episode that ended: the run's env step at its end, its return and its length."""

    step: int
    ret: float
    length: int


class EpisodeLog:
    """Reads the episodes out of collector batches (``("next", "reward")`` and ``("next", "done")``, time the last
    batch dimension, envs before it), carrying each env's episode in progress from one batch into the next.

    Returns are sums over an episode's own steps (not differences of running sums), in float64, so a NaN reward
    spoils its own episode's return only.

    Examples:
        >>> from tensordict import TensorDict
        >>> batch = TensorDict({("next", "reward"): torch.ones(3, 1),
        ...                     ("next", "done"): torch.tensor([[False], [True], [False]])}, batch_size=[3])
        >>> episodes = EpisodeLog()
        >>> episodes.record(batch, start=0)  # the first episode ends at step 2; the next one is carried
        [FinishedEpisode(step=2, ret=2.0, length=2)]
        >>> episodes.in_episode
        True
    """

    def __init__(self):
        self.carry_return: torch.Tensor | None = None  # per-env return of the episode in progress
        self.carry_length: torch.Tensor | None = None

    @property
    def in_episode(self) -> bool:
        """Whether an episode is in progress (its steps counted, its end not seen yet)."""
        return self.carry_length is not None and bool((self.carry_length > 0).any())

    def record(self, batch: TensorDictBase, start: int) -> list[FinishedEpisode]:
        """The episodes that end in ``batch``, whose first step is the run's env step ``start``, in env-step order
        (by time, then env). ``batch.numel()`` env steps are accounted for."""
        reward = batch.get(("next", "reward")).reshape(*batch.batch_size)
        done = batch.get(("next", "done")).reshape(*batch.batch_size)
        if batch.batch_dims == 1:
            reward, done = reward.unsqueeze(0), done.unsqueeze(0)
        n_envs, horizon = reward.shape
        if self.carry_return is None or self.carry_return.shape[0] != n_envs:
            self.carry_return = torch.zeros(n_envs, dtype=torch.float64)
            self.carry_length = torch.zeros(n_envs, dtype=torch.long)
        finished = []
        reward, done = reward.double().cpu(), done.cpu()
        last_end = torch.full((n_envs,), -1)
        for e, t in sorted(done.nonzero().tolist(), key=lambda et: (et[1], et[0])):
            prev = int(last_end[e])
            episode_return = float(self.carry_return[e] + reward[e, prev + 1:t + 1].sum())
            length = int(self.carry_length[e]) + t - prev
            finished.append(FinishedEpisode(start + (t + 1) * n_envs, episode_return, length))
            self.carry_return[e], self.carry_length[e] = 0.0, 0
            last_end[e] = t
        # the episodes still running carry their partial sums into the next batch
        in_tail = torch.arange(horizon) > last_end[:, None]
        self.carry_return += torch.where(in_tail, reward, 0.0).sum(1)
        self.carry_length += horizon - 1 - last_end
        return finished

    def drop_carried(self) -> None:
        """Forget the episodes in progress (a resume that cannot continue them starts new ones)."""
        if self.carry_length is not None:
            self.carry_return.zero_()
            self.carry_length.zero_()

    def state_dict(self) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """The carried returns and lengths (the checkpoint's ``"carry"``)."""
        return self.carry_return, self.carry_length

    def load_state_dict(self, carry: tuple[torch.Tensor | None, torch.Tensor | None]) -> None:
        self.carry_return, self.carry_length = carry


@torch.no_grad()
def play_episodes(policy, env: EnvBase, *, steps: int, deterministic: bool = True) -> list[tuple[float, int]]:
    """Play ``policy`` deterministically (its mode: ``ExplorationType.DETERMINISTIC``; ``deterministic=False``:
    sampled, as SLBO evaluated) on ``env`` for up to ``steps`` env steps, episode after episode, as rlkit's
    evaluation did: an episode cut short by the step budget is dropped. Returns each complete episode's
    ``(return, length)``."""
    horizon = getattr(env, "horizon", None) or steps
    played, remaining = [], steps
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    with set_exploration_type(mode):
        while remaining > 0:
            episode = env.rollout(min(remaining, horizon), policy, break_when_any_done=True)
            remaining -= episode.numel()
            if not bool(episode.get(("next", "done"))[-1].all()):
                break  # cut short by the budget: not an episode
            played.append((float(episode.get(("next", "reward")).sum()), episode.numel()))
    return played
