"""The LossModule contract, for every loss of torchrl_mbrl.objectives: every key it reads is remappable with
``set_keys``, its ``loss_*`` entries are finite scalars, and a call leaks no state (same output twice, the input
and the parameters untouched)."""
from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules.models.rbf_controller import RBFController
from torchrl.objectives import LossModule, ValueEstimators

import torchrl_mbrl.objectives as objectives
from torchrl_mbrl.envs import RewardFunction
from torchrl_mbrl.modules import EnsembleWorldModel, SparseGPWorldModel, gaussian_actor, value_network
from torchrl_mbrl.suite import env_spec

F64 = torch.float64


class Case(NamedTuple):
    loss: LossModule
    batch: TensorDictBase
    reads: tuple[str, ...]  # the accepted keys this batch's entries are read through
    elsewhere: dict[str, str]  # the other accepted keys, and why they name no entry of this batch


def _randn(g: torch.Generator, *shape: int) -> torch.Tensor:
    return torch.randn(*shape, generator=g)


def _dynamics() -> Case:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(8,), probabilistic=True, learn_reward=True)
    batch = TensorDict(observation=_randn(g, 2, 16, 3), action=_randn(g, 2, 16, 1), batch_size=[2, 16])
    batch["next"] = TensorDict(observation=batch["observation"] + 0.1, reward=_randn(g, 2, 16, 1), batch_size=[2, 16])
    model.fit_normalizers(batch["observation"], batch["action"], batch["next", "observation"], batch["next", "reward"])
    return Case(objectives.DynamicsLoss(model), batch, ("observation", "action", "next_observation", "reward"), {})


def _multi_step_dynamics() -> Case:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(8,))
    batch = TensorDict(observation=_randn(g, 4, 3, 3), action=_randn(g, 4, 3, 1), batch_size=[4, 3])
    done = torch.zeros(4, 3, 1, dtype=torch.bool)
    done[0, 1] = True  # a slice that crosses an episode end: its done is read
    batch["next"] = TensorDict(observation=batch["observation"] + 0.1, done=done, batch_size=[4, 3])
    return Case(objectives.MultiStepDynamicsLoss(model), batch, ("observation", "action", "next_observation", "done"), {})


def _on_policy_batch(actor, g: torch.Generator, shape: tuple[int, ...]) -> TensorDict:
    batch = TensorDict(observation=_randn(g, *shape, 3), batch_size=list(shape))
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        batch = actor(batch)
    batch["advantage"] = batch["action"].squeeze(-1) - batch["observation"][..., 0]
    return batch


def _trpo() -> Case:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    loss = objectives.TRPOLoss(gaussian_actor(3, 1, hidden_sizes=(8,)), value_network(3, hidden_sizes=(8,)), entropy_coeff=0.01)
    batch = _on_policy_batch(loss.actor_network, g, (32,))
    batch["value_target"] = _randn(g, 32, 1)
    return Case(loss, batch, ("advantage", "value_target", "action"), {
        "value": "written by the critic inside the loss",
        "reward": "read by the value estimator, only for a batch without advantages",
        "done": "read by the value estimator, only for a batch without advantages",
        "terminated": "read by the value estimator, only for a batch without advantages",
    })


def _maml_trpo() -> Case:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    actor = gaussian_actor(3, 1, hidden_sizes=(8,))
    batch = TensorDict(pre=_on_policy_batch(actor, g, (2, 10)), post=_on_policy_batch(actor, g, (2, 10)), batch_size=[])
    return Case(objectives.MAMLTRPOLoss(actor, inner_lr=0.1), batch,
                ("pre", "post", "observation", "action", "advantage", "loc", "scale"), {})


def _svg1() -> Case:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    spec = env_spec("Pendulum")
    actor = gaussian_actor(3, 1, hidden_sizes=(8,), state_dependent_std=True)
    model = EnsembleWorldModel(3, 1, num_members=1, hidden_sizes=(8,), probabilistic=True)
    loss = objectives.SVG1Loss(actor, value_network(3, hidden_sizes=(8,)), model, RewardFunction(spec))
    batch = TensorDict(observation=_randn(g, 16, 3), batch_size=[16])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        batch = actor(batch)
    batch["next"] = TensorDict(observation=batch["observation"] + 0.1 * _randn(g, 16, 3), reward=_randn(g, 16, 1),
                               terminated=torch.zeros(16, 1, dtype=torch.bool), batch_size=[16])
    return Case(loss, batch, ("observation", "action", "sample_log_prob", "behavior_loc", "behavior_scale",
                              "next_observation", "reward", "terminated"),
                {"value": "written by the value network inside the loss"})


def _pilco() -> Case:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    data = TensorDict(observation=_randn(g, 30, 2), action=torch.rand(30, 1, generator=g) * 2 - 1, batch_size=[30])
    data["next", "observation"] = data["observation"] + 0.1 * data["action"]
    model = SparseGPWorldModel(2, 1, num_inducing=8)
    model.fit(data, iterations=5, generator=torch.Generator().manual_seed(2))
    controller = RBFController(2, 1, 1.0, n_basis=4).double()
    loss = objectives.PILCOLoss(model, controller, RewardFunction(env_spec("MountainCar")), horizon=3)
    batch = TensorDict(observation_mean=torch.zeros(2, dtype=F64), observation_cov=0.01 * torch.eye(2, dtype=F64))
    return Case(loss, batch, ("observation_mean", "observation_cov"), {})


def _guided_policy() -> Case:
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    a = _randn(g, 6, 2, 2)
    batch = TensorDict(observation=_randn(g, 6, 3), target_action=_randn(g, 6, 2),
                       target_precision=a @ a.mT + torch.eye(2), batch_size=[6])
    return Case(objectives.GuidedPolicyLoss(torch.nn.Linear(3, 2)), batch, ("observation", "target_action", "target_precision"), {})


BUILDERS: dict[str, Callable[[], Case]] = {
    "DynamicsLoss": _dynamics,
    "MultiStepDynamicsLoss": _multi_step_dynamics,
    "TRPOLoss": _trpo,
    "MAMLTRPOLoss": _maml_trpo,
    "SVG1Loss": _svg1,
    "PILCOLoss": _pilco,
    "GuidedPolicyLoss": _guided_policy,
}


def _renamed(key):
    return f"{key}_renamed" if isinstance(key, str) else (*key[:-1], f"{key[-1]}_renamed")


def _as_tuple(key) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


def _remap_path(path: tuple[str, ...], longest: list[tuple[str, ...]], mapping) -> tuple[str, ...]:
    """``path`` with the last name of every mapped key along it replaced (the longest match first), so a key
    is renamed at the top as well as inside a sub-batch."""
    new, i = [], 0
    while i < len(path):
        match = next((k for k in longest if path[i:i + len(k)] == k), None)
        new.extend(mapping[match] if match else path[i:i + 1])
        i += len(match) if match else 1
    return tuple(new)


def _remap(td: TensorDictBase, mapping: dict[tuple[str, ...], tuple[str, ...]]) -> TensorDict:
    """``td`` with every key path rewritten by :func:`_remap_path`; sub-batches keep their batch sizes."""
    longest = sorted(mapping, key=len, reverse=True)
    out = TensorDict(batch_size=td.batch_size)
    for path in td.keys(include_nested=True, leaves_only=True):
        out.set(_remap_path(_as_tuple(path), longest, mapping), td.get(path))
    for path in td.keys(include_nested=True):
        value = td.get(path)
        if isinstance(value, TensorDictBase):
            out.get(_remap_path(_as_tuple(path), longest, mapping)).batch_size = value.batch_size
    return out


def _assert_same(a: TensorDictBase, b: TensorDictBase) -> None:
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        torch.testing.assert_close(a.get(key), b.get(key), rtol=0, atol=0, msg=f"{key} differs")


def _state(loss: LossModule) -> dict[str, torch.Tensor]:
    state = {f"param:{n}": p.detach().clone() for n, p in loss.named_parameters()}
    state.update({f"buffer:{n}": b.detach().clone() for n, b in loss.named_buffers()})
    return state


def test_every_loss_module_has_a_contract_case():
    losses = {name for name in objectives.__all__
              if isinstance(getattr(objectives, name), type) and issubclass(getattr(objectives, name), LossModule)}
    assert losses == set(BUILDERS)


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_every_accepted_key_is_read_from_the_batch_or_accounted_for(name):
    case = BUILDERS[name]()
    fields = {f.name for f in dataclasses.fields(case.loss._AcceptedKeys)}
    assert set(case.reads) | set(case.elsewhere) == fields
    assert not set(case.reads) & set(case.elsewhere)


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_remapped_keys_are_read_under_their_new_names(name):
    case = BUILDERS[name]()
    expected = case.loss(case.batch.clone())
    keys = {field: getattr(case.loss.tensor_keys, field) for field in case.reads}
    case.loss.set_keys(**{field: _renamed(key) for field, key in keys.items()})
    renamed = _remap(case.batch, {_as_tuple(key): _as_tuple(_renamed(key)) for key in keys.values()})
    for key in keys.values():  # the batch no longer holds any of the default names
        assert _as_tuple(key) not in {_as_tuple(k) for k in renamed.keys(True, True)}
    _assert_same(case.loss(renamed), expected)


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_loss_entries_are_finite_scalars(name):
    case = BUILDERS[name]()
    out = case.loss(case.batch)
    losses = [key for key in out.keys() if key.startswith("loss_")]
    assert losses
    for key in losses:
        assert out[key].shape == () and bool(torch.isfinite(out[key])), key


@pytest.mark.parametrize("name", sorted(BUILDERS))
def test_a_call_leaks_no_state(name):
    case = BUILDERS[name]()
    before, state = case.batch.clone(), _state(case.loss)
    first = case.loss(case.batch)
    _assert_same(case.batch, before)  # the input is not modified
    second = case.loss(case.batch)
    _assert_same(first.detach(), second.detach())  # the same output for the same input
    after = _state(case.loss)
    assert after.keys() == state.keys()
    for key, value in state.items():  # forward moves no parameter or buffer
        assert torch.equal(after[key], value), key


def test_trpo_value_estimator_reads_and_writes_the_remapped_keys():
    case = _trpo()
    case.loss.make_value_estimator(ValueEstimators.GAE, gamma=0.9, lmbda=0.9)
    g = torch.Generator().manual_seed(3)
    batch = case.batch.reshape(4, 8).exclude("advantage", "value_target")
    batch["next"] = TensorDict(observation=_randn(g, 4, 8, 3), reward=_randn(g, 4, 8, 1),
                               done=torch.zeros(4, 8, 1, dtype=torch.bool), terminated=torch.zeros(4, 8, 1, dtype=torch.bool),
                               batch_size=[4, 8])
    expected = case.loss(batch.clone())
    fields = ("advantage", "value_target", "action", "reward", "done", "terminated")
    keys = {field: getattr(case.loss.tensor_keys, field) for field in fields}
    case.loss.set_keys(**{field: _renamed(key) for field, key in keys.items()})
    renamed = _remap(batch, {_as_tuple(key): _as_tuple(_renamed(key)) for key in keys.values()})
    _assert_same(case.loss(renamed), expected)
    # the estimator writes its advantages under the remapped name (TorchRL's convention: into the batch)
    assert "advantage_renamed" in renamed.keys() and "advantage" not in renamed.keys()
