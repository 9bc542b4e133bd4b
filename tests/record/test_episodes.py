"""EpisodeLog: episodes closed across batches and envs, partial sums carried on, a NaN reward kept to its episode."""
from __future__ import annotations

import math

import torch
from tensordict import TensorDict

from torchrl_mbrl.record.episodes import EpisodeLog, FinishedEpisode


def _batch(rewards, dones):
    r = torch.tensor(rewards, dtype=torch.float32)
    td = TensorDict(batch_size=r.shape)
    td["next", "reward"] = r.unsqueeze(-1)
    td["next", "done"] = torch.tensor(dones).unsqueeze(-1)
    return td


def test_an_episode_is_closed_in_the_batch_it_ends_in():
    episodes = EpisodeLog()
    assert episodes.record(_batch([1, 2, 3], [False, False, True]), start=0) == [FinishedEpisode(3, 6.0, 3)]
    assert not episodes.in_episode
    assert episodes.record(_batch([4, 5], [False, False]), start=3) == []
    assert episodes.in_episode
    # carried on: the return and length of the episode that began in the previous batch
    assert episodes.record(_batch([6, 1], [True, False]), start=5) == [FinishedEpisode(6, 15.0, 3)]


def test_several_envs_close_their_episodes_in_env_step_order():
    episodes = EpisodeLog()
    # (envs, time): env 1 ends at t=0 (step 2), env 0 at t=1 (step 4), env 1 again at t=2 (step 6)
    finished = episodes.record(_batch([[1, 1, 1], [2, 3, 4]], [[False, True, False], [True, False, True]]), start=0)
    assert finished == [FinishedEpisode(2, 2.0, 1), FinishedEpisode(4, 2.0, 2), FinishedEpisode(6, 7.0, 2)]
    assert episodes.carry_return.tolist() == [1.0, 0.0] and episodes.carry_length.tolist() == [1, 0]


def test_a_nan_reward_spoils_its_own_episode_only():
    episodes = EpisodeLog()
    finished = episodes.record(_batch([1, float("nan"), 2, 3, 4], [False, True, False, True, False]), start=0)
    assert math.isnan(finished[0].ret) and finished[1] == FinishedEpisode(4, 5.0, 2)
    assert episodes.record(_batch([5], [True]), start=5) == [FinishedEpisode(6, 9.0, 2)]


def test_the_carried_episode_goes_on_from_its_saved_state():
    first, second = EpisodeLog(), EpisodeLog()
    first.record(_batch([1, 2, 3], [False, True, False]), start=0)
    second.load_state_dict(tuple(t.clone() for t in first.state_dict()))
    tail = _batch([4, 5], [False, True])
    assert first.record(tail, start=3) == second.record(tail, start=3) == [FinishedEpisode(5, 12.0, 3)]


def test_dropping_the_carried_episode_starts_the_next_one_afresh():
    episodes = EpisodeLog()
    episodes.drop_carried()  # nothing carried yet: nothing to drop
    episodes.record(_batch([1, 2], [False, False]), start=0)
    episodes.drop_carried()
    assert not episodes.in_episode
    assert episodes.record(_batch([3], [True]), start=2) == [FinishedEpisode(3, 3.0, 1)]
