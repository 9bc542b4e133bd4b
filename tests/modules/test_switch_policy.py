"""SwitchPolicy: one collector through several acting policies (MB-MF's planner, then its neural policy)."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector

from torchrl_mbrl.modules import SwitchPolicy, gaussian_actor
from torchrl_mbrl.suite import make_env


def constant(value: float, dim: int = 1) -> TensorDictModule:
    return TensorDictModule(lambda o: torch.full((*o.shape[:-1], dim), value), in_keys=["observation"],
                            out_keys=["action"])


def test_the_active_policy_acts_and_missing_entries_are_zeros():
    actor = gaussian_actor(3, 1, hidden_sizes=(8,))
    policy = SwitchPolicy({"expert": constant(0.25), "actor": actor})
    assert policy.active == "expert" and policy.out_keys == ["action", "loc", "scale", "action_log_prob"]
    td = policy(TensorDict(observation=torch.randn(4, 3), batch_size=[4]))
    assert torch.equal(td["action"], torch.full((4, 1), 0.25))
    assert td["loc"].shape == (4, 1) and not td["loc"].any() and td["action_log_prob"].shape == (4,)
    policy.switch("actor")
    td = policy(TensorDict(observation=torch.randn(4, 3), batch_size=[4]))
    assert td["scale"].gt(0).all() and td["action_log_prob"].ne(0).all()
    with pytest.raises(KeyError, match="unknown policy 'mpc'; valid: expert, actor"):
        policy.switch("mpc")


def test_the_active_policy_is_saved():
    policy = SwitchPolicy({"a": constant(0.0), "b": constant(1.0)}, active="b")
    other = SwitchPolicy({"a": constant(0.0), "b": constant(1.0)})
    other.load_state_dict(policy.state_dict())
    assert other.active == "b"


def test_one_collector_runs_through_a_switch():
    """The collector's batches keep one layout across the hand-over, and the episode in progress goes on."""
    env = make_env("Pendulum", seed=0)
    actor = gaussian_actor(3, 1, hidden_sizes=(8,))
    policy = SwitchPolicy({"expert": constant(0.5), "actor": actor})
    collector = Collector(env, policy, frames_per_batch=50, total_frames=150)
    batches = []
    for i, batch in enumerate(collector):
        batches.append(batch)
        if i == 0:
            policy.switch("actor")
    collector.shutdown()
    assert len({frozenset(b.keys(True, True)) for b in batches}) == 1
    assert torch.equal(batches[0]["action"], torch.full((50, 1), 0.5))
    assert not torch.equal(batches[1]["action"], torch.full((50, 1), 0.5))
    assert batches[1]["action_log_prob"].ne(0).all() and not batches[0]["action_log_prob"].any()
    assert torch.equal(batches[1]["observation"][0], batches[0]["next", "observation"][-1])  # the episode goes on
