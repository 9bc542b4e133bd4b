"""The PPO update as MBBL ran it, shared by the PPO recipe and MB-MF's fine-tuning phase; and the GAE step of the
on-policy learners, which keeps non-finite steps out of their updates."""
from __future__ import annotations

import logging
import time
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import ClipPPOLoss, LossModule, ValueEstimators

from torchrl_mbrl.compat import former_names
from torchrl_mbrl.finite import check_finite
from torchrl_mbrl.trainers.dynamics import nonfinite_rows

__all__ = ["ON_POLICY_KEYS", "PPOUpdater", "estimate_advantages", "tainted_steps"]


log = logging.getLogger(__name__)
ON_POLICY_KEYS: tuple[NestedKey, ...] = ("observation", "action", ("next", "observation"), ("next", "reward"))


def tainted_steps(batch: TensorDictBase, keys: Sequence[NestedKey] = ON_POLICY_KEYS,
                  done_key: NestedKey = ("next", "done")) -> torch.Tensor:
    """The steps of an on-policy batch (time its last dimension) whose GAE advantage or value target depends on a
    NaN or inf in ``keys`` (those present): every such step and the steps before it in its episode, since GAE
    sums each step's later rewards and values up to the episode's end. Later steps of that episode, and other
    episodes, do not depend on it.

    Returns:
        bool, ``batch.shape``.

    Examples:
        >>> from tensordict import TensorDict
        >>> reward = torch.zeros(6, 1); reward[4] = float("nan")
        >>> done = torch.tensor([0, 1, 0, 0, 0, 0], dtype=torch.bool).unsqueeze(-1)  # episodes [0, 1], [2, 5]
        >>> td = TensorDict({("next", "reward"): reward, ("next", "done"): done}, batch_size=[6])
        >>> tainted_steps(td).tolist()
        [False, False, True, True, True, False]
    """
    flat = batch.reshape(-1)
    present = [key for key in keys if key in flat.keys(True)]
    bad = nonfinite_rows(flat, present).reshape(-1, batch.shape[-1])  # (envs, time)
    tainted = torch.zeros_like(bad)
    if bad.any():
        done = batch.get(done_key).reshape(bad.shape)
        ahead = torch.zeros_like(bad[:, 0])  # a bad step later in the same episode
        for t in reversed(range(bad.shape[-1])):  # backwards, as GAE; an episode's end cuts the dependence
            ahead = bad[:, t] | (ahead & ~done[:, t])
            tainted[:, t] = ahead
    return tainted.reshape(batch.shape)


def estimate_advantages(
    loss: LossModule,
    batch: TensorDictBase,
    *,
    bootstrap_truncated: bool,
    keys: Sequence[NestedKey] = ON_POLICY_KEYS,
) -> tuple[TensorDictBase, int]:
    """GAE by ``loss.value_estimator`` on an on-policy ``batch`` (time last), then the batch flattened to the steps
    an update may use, and how many steps were left out: those :func:`tainted_steps` names, whose advantage or
    value target would be non-finite. A row cannot just be dropped before GAE (the recursion would join the two
    halves of its episode), and a NaN left in place crosses episode ends (GAE multiplies the next step's advantage
    by ``1 - done``, and ``0 * nan`` is nan), so the bad values are zeroed for GAE and the steps that depend on
    them left out after it. A clean batch is used as it is (and gets its advantages in place).

    ``bootstrap_truncated=False``: no value bootstrap at any episode end, time limits included (MBBL).
    """
    if not bootstrap_truncated:
        batch.set(("next", "terminated"), batch.get(("next", "done")).clone())
    tainted = tainted_steps(batch, keys)
    rejected = int(tainted.sum())
    if rejected:
        batch = batch.clone()
        for key in (key for key in keys if key in batch.keys(True)):
            batch.set(key, torch.nan_to_num(batch.get(key), nan=0.0, posinf=0.0, neginf=0.0))
        log.warning("left %d of %d steps out of the update: they hold or depend on non-finite values", rejected,
                    tainted.numel())
    with torch.no_grad():
        loss.value_estimator(batch)
    flat = batch.reshape(-1)
    return (flat[~tainted.reshape(-1)] if rejected else flat), rejected


class PPOUpdater:
    """One PPO update per on-policy batch: TorchRL's ``ClipPPOLoss`` and ``GAE``, with MBBL's schedule.

    GAE over the batch (time the last batch dimension), then ``max(epochs, value_epochs)`` passes over
    ``num_minibatches`` shuffled minibatches: the policy's Adam steps in the first ``epochs`` passes only, the
    value net's (betas (0.5, 0.99), eps 1e-4) in all ``value_epochs``. The policy's learning rate decays
    linearly, ``lr * max(1 - steps / lr_decay_steps, 0)`` (``lr_decay_steps=None``: constant). With
    ``bootstrap_truncated=False`` no episode end is bootstrapped, time limits included (MBBL).

    Steps that hold or depend on a NaN or inf are left out of the update (:func:`estimate_advantages`, logged
    as ``data/rejected_transitions``), and an update that leaves either network non-finite anyway raises
    :class:`~torchrl_mbrl.finite.NonFiniteError`. Gradients another trainer left on the networks (MB-MF's
    behaviour cloning shares the policy) are cleared before the first step.

    Args:
        actor: a probabilistic actor writing ``action_log_prob`` (e.g. ``gaussian_actor``).
        critic: a value network writing ``state_value``.

    ``state_dict()`` holds both optimisers (the networks are the caller's). It is one update, not a training
    loop (TorchRL's ``torchrl.trainers.algorithms.PPOTrainer`` is); ``PPOTrainer``, its former name, is a
    deprecated alias for one release.
    """

    def __init__(
        self,
        actor: nn.Module,
        critic: nn.Module,
        *,
        clip_epsilon: float = 0.1,
        entropy_coeff: float = 0.0,
        gamma: float = 0.99,
        gae_lambda: float = 0.95,
        lr: float = 3e-4,
        lr_decay_steps: int | None = None,
        value_lr: float = 3e-4,
        epochs: int = 10,
        value_epochs: int = 20,
        num_minibatches: int = 10,
        max_grad_norm: float | None = None,
        bootstrap_truncated: bool = False,
    ):
        if epochs < 1 or value_epochs < 1 or num_minibatches < 1:
            raise ValueError(f"need epochs, value_epochs and num_minibatches >= 1, got {epochs}, {value_epochs}, "
                             f"{num_minibatches}")
        self.actor, self.critic = actor, critic
        self.lr, self.lr_decay_steps = lr, lr_decay_steps
        self.epochs, self.value_epochs, self.num_minibatches = epochs, value_epochs, num_minibatches
        self.max_grad_norm, self.bootstrap_truncated = max_grad_norm, bootstrap_truncated
        self.loss = ClipPPOLoss(
            actor, critic, clip_epsilon=clip_epsilon, entropy_bonus=entropy_coeff > 0, entropy_coeff=entropy_coeff,
            loss_critic_type="l2", normalize_advantage=True,
        )
        self.loss.make_value_estimator(ValueEstimators.GAE, gamma=gamma, lmbda=gae_lambda)
        self.optim_actor = torch.optim.Adam(self.loss.actor_network_params.values(True, True), lr=lr)
        self.optim_critic = torch.optim.Adam(self.loss.critic_network_params.values(True, True), lr=value_lr,
                                             betas=(0.5, 0.99), eps=1e-4)

    @property
    def updates_per_batch(self) -> int:
        return max(self.epochs, self.value_epochs) * self.num_minibatches

    def learning_rate(self, steps_so_far: int) -> float:
        if not self.lr_decay_steps:
            return self.lr
        return self.lr * max(1.0 - steps_so_far / self.lr_decay_steps, 0.0)

    def update(self, batch: TensorDictBase, steps_so_far: int) -> dict[str, torch.Tensor | float]:
        """Update on ``batch`` (modified: advantages and value targets are written into it, unless some of its
        steps are left out); ``steps_so_far`` sets the decayed learning rate. Returns the last minibatch's
        losses, the learning rate, the steps left out (``data/rejected_transitions``) and the minibatch updates
        per second (``time/updates_per_s``); only the steps left out if no step is left."""
        start = time.perf_counter()
        lr = self.learning_rate(steps_so_far)
        for group in self.optim_actor.param_groups:
            group["lr"] = lr
        keys = (*ON_POLICY_KEYS, self.loss.tensor_keys.sample_log_prob)
        flat, rejected = estimate_advantages(self.loss, batch, bootstrap_truncated=self.bootstrap_truncated, keys=keys)
        if not flat.numel():
            return {"data/rejected_transitions": rejected}
        for optim in (self.optim_actor, self.optim_critic):  # a resumed process has no gradients either
            optim.zero_grad(set_to_none=True)
        for epoch in range(max(self.epochs, self.value_epochs)):
            for idx in torch.randperm(flat.numel(), device=flat.device).chunk(self.num_minibatches):
                out = self.loss(flat[idx])
                (out["loss_objective"] + out["loss_critic"] + out.get("loss_entropy", 0.0)).backward()
                if self.max_grad_norm is not None:
                    torch.nn.utils.clip_grad_norm_(self.loss.parameters(), self.max_grad_norm)
                for optim, epochs in ((self.optim_actor, self.epochs), (self.optim_critic, self.value_epochs)):
                    if epoch < epochs:  # the policy's epochs end first; the value net goes on
                        optim.step()
                    optim.zero_grad()
        check_finite("PPO update", actor=self.actor, critic=self.critic)
        return {"train/loss_objective": out["loss_objective"], "train/loss_critic": out["loss_critic"], "train/lr": lr,
                "data/rejected_transitions": rejected,
                "time/updates_per_s": self.updates_per_batch / (time.perf_counter() - start)}

    def state_dict(self) -> dict:
        return {"optim_actor": self.optim_actor.state_dict(), "optim_critic": self.optim_critic.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.optim_actor.load_state_dict(state["optim_actor"])
        self.optim_critic.load_state_dict(state["optim_critic"])


# the former name, for one release: torchrl.trainers.algorithms.PPOTrainer is a whole training loop
__getattr__ = former_names(__name__, PPOTrainer=("torchrl_mbrl.trainers.PPOUpdater", PPOUpdater))
