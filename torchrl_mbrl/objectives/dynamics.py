"""Losses that fit world models: single-step (MSE / Gaussian NLL) and SLBO's multi-step unroll."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from torchrl_mbrl.modules.world_model import EnsembleWorldModel

__all__ = ["DynamicsLoss", "MultiStepDynamicsLoss"]


def _per_member(tensordict: TensorDictBase, model: EnsembleWorldModel, time_dims: int) -> bool:
    """A batch of shape ``(K, N, [T])`` gives each member its own rows (bootstrap samples)."""
    return tensordict.batch_dims == 2 + time_dims and tensordict.batch_size[0] == model.num_members


def _get(tensordict: TensorDictBase, key: NestedKey) -> torch.Tensor:
    value = tensordict.get(key, None)
    if value is None:
        raise KeyError(f"the loss reads {key!r}, missing from the tensordict (keys: {list(tensordict.keys(True, True))})")
    return value


def _model_keys(loss: LossModule, model: torch.nn.Module, names: tuple[str, ...]) -> None:
    """Read the model's keys (``EnsembleWorldModel(..., observation_key=...)``) into the loss's, so a rename
    made on the model needs no ``set_keys``; keys set on the loss afterwards still win."""
    renamed = {name: getattr(model, f"{name}_key") for name in names if hasattr(model, f"{name}_key")}
    renamed = {name: key for name, key in renamed.items() if key != getattr(loss.default_keys, name)}
    if renamed:
        loss.set_keys(**renamed)


def _regularisers(model: EnsembleWorldModel, logvar_bound_coeff: float, out: dict) -> None:
    out["loss_weight_decay"] = model.net.weight_decay_loss()
    if model.probabilistic:
        out["loss_logvar_bounds"] = logvar_bound_coeff * model.net.logvar_bound_loss()


class DynamicsLoss(LossModule):
    """One-step loss of an :class:`~torchrl_mbrl.modules.EnsembleWorldModel` on whitened delta targets.

    ``"mse"`` for deterministic members; ``"nll"`` (the Gaussian negative log-likelihood of PETS, Chua
    et al. 2018, https://arxiv.org/abs/1805.12114, up to constants) for probabilistic ones, plus
    ``logvar_bound_coeff * (sum max_logvar - sum min_logvar)``. Per-member terms are averaged over rows
    and dimensions and summed over members. A batch of shape ``(K, N)`` (K = members) gives each member
    its own rows, as bootstrap training needs; any other batch is shared by all members.

    A model with a reward head (``learn_reward=True``) fits the reward of each transition as one more
    whitened target dimension, in the same loss.

    Returns a TensorDict with ``loss_dynamics``, ``loss_weight_decay``, ``loss_logvar_bounds``
    (probabilistic only) to be summed, and the detached diagnostic ``mse`` (mean over members).

    The entries read are the model's keys (``EnsembleWorldModel(..., observation_key="obs")`` reads ``"obs"``);
    ``set_keys`` overrides them.

    Args:
        model: the world model to fit.
        loss_type: ``"auto"`` (NLL if the model is probabilistic, else MSE), ``"mse"`` or ``"nll"``.
        logvar_bound_coeff: weight of the log-variance bound penalty (PETS: 0.01).

    Examples:
        >>> from torchrl_mbrl.modules import EnsembleWorldModel
        >>> model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(8,), probabilistic=True)
        >>> loss = DynamicsLoss(model)
        >>> td = TensorDict(observation=torch.randn(2, 16, 3), action=torch.randn(2, 16, 1), batch_size=[2, 16])
        >>> td["next", "observation"] = td["observation"] + 0.1
        >>> sorted(loss(td).keys())
        ['loss_dynamics', 'loss_logvar_bounds', 'loss_weight_decay', 'mse']
    """

    @dataclass
    class _AcceptedKeys:
        """Entries read. ``observation``, ``action``: the transition's start; ``next_observation``: where it
        ended; ``reward``: its reward (read only for a model with a reward head)."""

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        reward: NestedKey = ("next", "reward")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        model: EnsembleWorldModel,
        *,
        loss_type: Literal["auto", "mse", "nll"] = "auto",
        logvar_bound_coeff: float = 0.01,
    ):
        super().__init__()
        if loss_type not in ("auto", "mse", "nll"):
            raise ValueError(f"unknown loss_type {loss_type!r}; valid: auto, mse, nll")
        if loss_type == "nll" and not model.probabilistic:
            raise ValueError("loss_type='nll' needs a probabilistic model")
        self.model = model
        self.loss_type = ("nll" if model.probabilistic else "mse") if loss_type == "auto" else loss_type
        self.logvar_bound_coeff = logvar_bound_coeff
        _model_keys(self, model, ("observation", "action", "next_observation", "reward"))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys = self.tensor_keys
        obs = _get(tensordict, keys.observation)
        act = _get(tensordict, keys.action)
        reward = _get(tensordict, keys.reward) if self.model.learns_reward else None
        target = self.model.normalized_target(obs, _get(tensordict, keys.next_observation), reward)
        if not _per_member(tensordict, self.model, time_dims=0):
            obs, act, target = (t.reshape(-1, t.shape[-1]) for t in (obs, act, target))
        mean, logvar = self.model.member_outputs(obs, act)
        sq_err = (mean - target).pow(2)  # (K, N, d)
        if self.loss_type == "nll":
            per_member = (sq_err * torch.exp(-logvar) + logvar).mean(dim=(-2, -1))
        else:
            per_member = sq_err.mean(dim=(-2, -1))
        out = {"loss_dynamics": per_member.sum()}
        _regularisers(self.model, self.logvar_bound_coeff, out)
        out["mse"] = sq_err.detach().mean()
        return TensorDict(out, batch_size=[])


class MultiStepDynamicsLoss(LossModule):
    """SLBO's multi-step model loss (Luo et al. 2019, https://arxiv.org/abs/1807.03858).

    On contiguous slices ``o_0, a_0, ..., a_{H-1}, o_H`` (time = the last batch dimension, e.g. from a
    ``SliceSampler`` reshaped to ``(N, H)``), each member unrolls open loop from ``o_0``:
    ``o^_{t+1} = o^_t + delta_mean(o^_t, a_t)``, and the loss is the norm (not squared) of each step's
    error in units of ``std(delta)``, averaged over steps and rows, summed over members. The error is
    ``error="state"``: ``o^_{t+1} - o_{t+1}`` (the accumulated error of the unrolled state), or
    ``error="delta"``: ``delta_mean(o^_t, a_t) - (o_{t+1} - o_t)`` (each step's predicted change against
    the true one, from the unrolled state: what SLBO's code computed); the norm is ``"l2"`` or ``"rms"``
    (the L2 norm over ``sqrt(obs_dim)``, SLBO's code). Steps after a ``done`` inside a slice are masked out
    (the step into it counts), so episode ends are respected even when slices cross them. Probabilistic
    members unroll their means.

    Returns ``loss_dynamics``, ``loss_weight_decay`` (and ``loss_logvar_bounds`` for probabilistic
    members), and the detached diagnostic ``error_per_step`` (mean norm at each of the H steps).

    Args:
        model: the world model to fit.
        logvar_bound_coeff: as :class:`DynamicsLoss`.
        error: ``"state"`` or ``"delta"`` (see above).
        norm: ``"l2"`` or ``"rms"``.

    Examples:
        >>> from torchrl_mbrl.modules import EnsembleWorldModel
        >>> model = EnsembleWorldModel(3, 1, num_members=1, hidden_sizes=(8,))
        >>> td = TensorDict(observation=torch.randn(4, 2, 3), action=torch.randn(4, 2, 1), batch_size=[4, 2])
        >>> td["next", "observation"] = td["observation"] + 0.1
        >>> td["next", "done"] = torch.zeros(4, 2, 1, dtype=torch.bool)
        >>> MultiStepDynamicsLoss(model)(td)["error_per_step"].shape
        torch.Size([2])
    """

    @dataclass
    class _AcceptedKeys:
        """Entries read, per step of a slice: ``observation``, ``action``, ``next_observation`` and ``done``
        (the transition ended its episode)."""

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        next_observation: NestedKey = ("next", "observation")
        done: NestedKey = ("next", "done")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, model: EnsembleWorldModel, *, logvar_bound_coeff: float = 0.01, error: str = "state",
                 norm: str = "l2"):
        super().__init__()
        if error not in ("state", "delta") or norm not in ("l2", "rms"):
            raise ValueError(f"unknown error={error!r} or norm={norm!r}; valid: error state, delta; norm l2, rms")
        self.error, self.norm = error, norm
        if model.learns_reward:
            raise ValueError("MultiStepDynamicsLoss fits the dynamics only; train a model with a reward head with DynamicsLoss")
        self.model = model
        self.logvar_bound_coeff = logvar_bound_coeff
        _model_keys(self, model, ("observation", "action", "next_observation"))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        keys, model = self.tensor_keys, self.model
        if tensordict.batch_dims < 2:
            raise ValueError(f"expected slices of shape (N, H) or (K, N, H), got batch {tuple(tensordict.batch_size)}")
        per_member = _per_member(tensordict, model, time_dims=1)
        obs = _get(tensordict, keys.observation)
        act = _get(tensordict, keys.action)
        nxt = _get(tensordict, keys.next_observation)
        done = tensordict.get(keys.done, None)
        if per_member:
            k, n, horizon = tensordict.batch_size
        else:
            horizon = tensordict.batch_size[-1]
            obs, act, nxt = (t.reshape(-1, horizon, t.shape[-1]) for t in (obs, act, nxt))
            done = None if done is None else done.reshape(-1, horizon)
            k, n = model.num_members, obs.shape[0]
            obs, act, nxt = (t.unsqueeze(0).expand(k, *t.shape) for t in (obs, act, nxt))
            done = None if done is None else done.unsqueeze(0).expand(k, n, horizon)
        if done is not None:
            done = done.reshape(k, n, horizon)
            # alive[t] = no done at steps < t
            alive = torch.cat([done.new_zeros(k, n, 1), done[..., :-1]], -1).cumsum(-1) == 0
        else:
            alive = torch.ones(k, n, horizon, dtype=torch.bool, device=obs.device)
        std = model.target_normalizer.std
        state = obs[:, :, 0]
        errors = []
        scale = math.sqrt(obs.shape[-1]) if self.norm == "rms" else 1.0
        for t in range(horizon):
            mean, _ = model.member_outputs(state, act[:, :, t])
            delta = model.target_normalizer.inverse(mean)
            if self.error == "delta":
                error = delta - (nxt[:, :, t] - obs[:, :, t])
            else:
                error = state + delta - nxt[:, :, t]
            state = state + delta
            errors.append((error / std).norm(dim=-1) / scale)
        err = torch.stack(errors, -1)  # (K, N, H)
        weight = alive.to(err.dtype)
        per_member_loss = (err * weight).sum(dim=(-2, -1)) / weight.sum(dim=(-2, -1)).clamp_min(1.0)
        out = {"loss_dynamics": per_member_loss.sum()}
        _regularisers(model, self.logvar_bound_coeff, out)
        out["error_per_step"] = ((err * weight).sum(dim=(0, 1)) / weight.sum(dim=(0, 1)).clamp_min(1.0)).detach()
        return TensorDict(out, batch_size=[])
