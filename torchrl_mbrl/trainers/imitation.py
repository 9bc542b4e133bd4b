"""Behaviour cloning onto an aggregate demonstration set, and expert relabelling (MB-MF's distillation and DAgger)."""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.modules import ProbabilisticActor
from torchrl.objectives import BCLoss

from torchrl_mbrl.finite import check_finite
from torchrl_mbrl.modules.actors import gaussian_network
from torchrl_mbrl.trainers.dynamics import drop_nonfinite

__all__ = ["BehaviourCloning", "CloningFit", "expert_actions"]


@dataclass
class CloningFit:
    """One :meth:`BehaviourCloning.fit`: the mean training loss per epoch and the final validation loss."""

    train_loss: list[float] = field(default_factory=list)
    val_loss: float | None = None
    samples: int = 0


class BehaviourCloning:
    """Fits a policy to expert actions by TorchRL's ``BCLoss`` (``loss_function="l2"``: the mean squared error
    of the policy's action), on a demonstration set that grows with :meth:`add`, as MBBL's MB-MF distilled its
    planner (``train_initial_policy``).

    For a Gaussian ``ProbabilisticActor`` (:func:`~torchrl_mbrl.modules.gaussian_actor`) the cloned action is
    its mean (``loc``): the log-std gets no gradient. Any other ``TensorDictModule`` is cloned on the action it
    writes. The parameters are the policy's own (BCLoss shares them), so the policy in a collector learns.

    Each :meth:`fit` shuffles the set once, holds out ``validation_ratio`` of it (reported, not used to stop;
    redrawn at every fit, so after a DAgger refit it holds rows earlier fits trained on, as the original's), and runs ``epochs`` passes over the rest in that fixed order, in minibatches of ``batch_size`` with the last
    partial one dropped. Adam's state persists from one fit to the next (DAgger refits continue). A fit leaves no
    gradient on the policy (another trainer, MB-MF's PPO, steps it next) and raises
    :class:`~torchrl_mbrl.finite.NonFiniteError` if the policy went non-finite; :meth:`add` refuses pairs with a
    NaN or inf.

    Args:
        actor: the policy to train.
        lr / batch_size / epochs / validation_ratio: MBBL's 1e-4, 500, 300 and 0.1.
        seed: seeds the shuffles and :meth:`perturb_actions` (``None``: the global RNG).
    """

    def __init__(
        self,
        actor: nn.Module,
        *,
        lr: float = 1e-4,
        batch_size: int = 500,
        epochs: int = 300,
        validation_ratio: float = 0.1,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        seed: int | None = None,
    ):
        if lr <= 0 or batch_size < 1 or epochs < 1 or not 0 <= validation_ratio < 1:
            raise ValueError(f"need lr > 0, batch_size >= 1, epochs >= 1 and 0 <= validation_ratio < 1, got {lr}, "
                             f"{batch_size}, {epochs}, {validation_ratio}")
        self.batch_size, self.epochs, self.validation_ratio = batch_size, epochs, validation_ratio
        self.observation_key, self.action_key = observation_key, action_key
        self.policy = actor
        if isinstance(actor, ProbabilisticActor):  # clone the mean: a module writing it where the expert's action is
            actor = TensorDictModule(gaussian_network(actor, observation_key), in_keys=[observation_key],
                                     out_keys=[action_key, "scale"])
        with warnings.catch_warnings():  # TorchRL's LossModule notes an attribute BCLoss never declared
            warnings.filterwarnings("ignore", message="The name target_actor_network_params")
            self.loss = BCLoss(actor, loss_function="l2")
        self.loss.set_keys(action=action_key)
        self.optimizer = torch.optim.Adam(self.loss.actor_network_params.values(True, True), lr=lr)
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(seed)
        else:
            self.generator.seed()
        self.dataset: TensorDictBase | None = None

    def __len__(self) -> int:
        return 0 if self.dataset is None else self.dataset.shape[0]

    def add(self, data: TensorDictBase) -> int:
        """Append ``(observation, expert action)`` pairs (any batch shape; flattened), except those holding a NaN
        or inf (one would make every later fit NaN); returns how many were left out."""
        pairs, rejected = drop_nonfinite(data.select(self.observation_key, self.action_key),
                                         [self.observation_key, self.action_key])
        pairs = pairs.detach().clone()
        self.dataset = pairs if self.dataset is None else torch.cat([self.dataset, pairs])
        return rejected

    @torch.no_grad()
    def perturb_actions(self, std: float) -> None:
        """Add Gaussian noise of ``std`` to every stored expert action (MBBL's MB-MF did, after each model-based
        iteration, so the earliest actions collect it several times)."""
        if std < 0:
            raise ValueError(f"need std >= 0, got {std}")
        if self.dataset is None or std == 0:
            return
        actions = self.dataset.get(self.action_key)
        noise = torch.randn(actions.shape, generator=self.generator, dtype=actions.dtype)
        self.dataset.set_(self.action_key, actions + std * noise.to(actions.device))

    def _order(self, n: int) -> torch.Tensor:
        return torch.randperm(n, generator=self.generator).to(self.dataset.device)

    def fit(self) -> CloningFit:
        """``epochs`` passes over the set (see the class); the policy's parameters are updated in place."""
        if self.dataset is None:
            raise ValueError("no demonstrations: add() some before fit()")
        data = self.dataset[self._order(len(self))]
        n_val = int(len(self) * self.validation_ratio)
        val, train = data[:n_val], data[n_val:]
        batches = train.shape[0] // self.batch_size
        if batches < 1:
            raise ValueError(f"batch_size={self.batch_size} exceeds the {train.shape[0]} training demonstrations")
        result = CloningFit(samples=train.shape[0])
        for _ in range(self.epochs):
            total = 0.0
            for b in range(batches):
                loss = self.loss(train[b * self.batch_size:(b + 1) * self.batch_size])["loss_bc"]
                self.optimizer.zero_grad()
                loss.backward()
                self.optimizer.step()
                total += loss.detach()
            result.train_loss.append(float(total) / batches)
        # no gradient left behind: a resumed process has none, and the policy's next optimiser would step on it
        self.optimizer.zero_grad(set_to_none=True)
        check_finite("behaviour cloning", policy=self.policy)
        if n_val:
            with torch.no_grad():
                result.val_loss = float(self.loss(val)["loss_bc"])
        return result

    def state_dict(self) -> dict:
        dataset = None if self.dataset is None else self.dataset.clone().to_dict()  # perturb_actions writes in place
        device = None if self.dataset is None or self.dataset.device is None else str(self.dataset.device)
        return {"optimizer": self.optimizer.state_dict(), "generator": self.generator.get_state(),
                "dataset": dataset, "device": device}

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        data = state["dataset"]
        self.dataset = None if data is None else TensorDict.from_dict(data, batch_dims=1, device=state["device"]).clone()


@torch.no_grad()
def expert_actions(
    expert: nn.Module,
    observations: torch.Tensor,
    *,
    chunk_size: int = 256,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
) -> torch.Tensor:
    """The expert's actions for ``observations`` ``(*B, D)``, asked ``chunk_size`` states per call (a planner plans
    a batch of states in one batched solve). DAgger's relabelling: every visited state gets an action.

    An expert with a ``reset()`` (e.g. :class:`~torchrl_mbrl.planners.MPCPlanner`'s warm start) is reset before
    each chunk, so each state is planned afresh, whatever order the states come in; the expert is left reset."""
    if chunk_size < 1:
        raise ValueError(f"need chunk_size >= 1, got {chunk_size}")
    lead = observations.shape[:-1]
    flat = observations.reshape(-1, observations.shape[-1])
    actions = []
    for chunk in flat.split(chunk_size):
        if hasattr(expert, "reset"):
            expert.reset()
        td = expert(TensorDict({observation_key: chunk}, batch_size=[chunk.shape[0]], device=chunk.device))
        actions.append(td.get(action_key))
    if hasattr(expert, "reset"):
        expert.reset()
    action = torch.cat(actions)
    return action.reshape(*lead, action.shape[-1])
