"""The PPO update as MBBL ran it, shared by the PPO recipe and MB-MF's fine-tuning phase."""
from __future__ import annotations

import time

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.objectives import ClipPPOLoss, ValueEstimators

__all__ = ["PPOTrainer"]


class PPOTrainer:
    """One PPO update per on-policy batch: TorchRL's ``ClipPPOLoss`` and ``GAE``, with MBBL's schedule.

    GAE over the batch (time the last batch dimension), then ``max(epochs, value_epochs)`` passes over
    ``num_minibatches`` shuffled minibatches: the policy's Adam steps in the first ``epochs`` passes only, the
    value net's (betas (0.5, 0.99), eps 1e-4) in all ``value_epochs``. The policy's learning rate decays
    linearly, ``lr * max(1 - steps / lr_decay_steps, 0)`` (``lr_decay_steps=None``: constant). With
    ``bootstrap_truncated=False`` no episode end is bootstrapped, time limits included (MBBL).

    Args:
        actor: a probabilistic actor writing ``action_log_prob`` (e.g. ``gaussian_actor``).
        critic: a value network writing ``state_value``.

    ``state_dict()`` holds both optimisers (the networks are the caller's).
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
        """Update on ``batch`` (modified: advantages and value targets are written into it); ``steps_so_far``
        sets the decayed learning rate. Returns the last minibatch's losses, the learning rate and the minibatch
        updates per second (``time/updates_per_s``)."""
        start = time.perf_counter()
        lr = self.learning_rate(steps_so_far)
        for group in self.optim_actor.param_groups:
            group["lr"] = lr
        if not self.bootstrap_truncated:  # MBBL: no value bootstrap at any episode end, time limits included
            batch.set(("next", "terminated"), batch.get(("next", "done")).clone())
        with torch.no_grad():
            self.loss.value_estimator(batch)
        flat = batch.reshape(-1)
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
        return {"train/loss_objective": out["loss_objective"], "train/loss_critic": out["loss_critic"], "train/lr": lr,
                "time/updates_per_s": self.updates_per_batch / (time.perf_counter() - start)}

    def state_dict(self) -> dict:
        return {"optim_actor": self.optim_actor.state_dict(), "optim_critic": self.optim_critic.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.optim_actor.load_state_dict(state["optim_actor"])
        self.optim_critic.load_state_dict(state["optim_critic"])
