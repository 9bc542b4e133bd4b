"""The dynamics-model contract that :class:`~torchrl_mbrl.envs.ModelEnv` and the planners rely on.

A model is a ``torch.nn.Module`` (the imagined env follows its parameters' device and moves it with itself) that
needs only ``predict``; each further capability is its own protocol, found by what the model has:

* :class:`DynamicsModel`: ``predict(observation, action, **keywords) -> next_observation`` over matching
  leading batch dimensions. The keywords of :data:`PREDICT_KEYWORDS` it accepts are named in its
  ``predict_keywords`` attribute: ``members`` (one member index per row), ``generator`` (a ``torch.Generator``
  for its random draws) and ``return_reward`` (then it returns ``(next_observation, reward)``; a model that sets
  ``learns_reward = True`` must accept it);
* :class:`MemberModel`: ``assign_members(batch_shape, device=...)``, a member per row, drawn at reset and kept
  for the whole rollout (TS-inf);
* :class:`SequenceModel`: ``predict_sequence(observation, actions) -> next_observations`` (``(..., H, obs_dim)``
  for actions ``(..., H, action_dim)``) with ``simulates_sequences`` true: a whole open-loop sequence in one
  call (the true simulator's ``protocol="whole_sequence"``);
* :class:`ParticleModel`: ``distinct_particles(num_particles)``, the weights of the particles that differ when
  particles repeat each other (see :meth:`~torchrl_mbrl.modules.EnsembleWorldModel.distinct_particles`), or
  ``None``; planners use it to evaluate each distinct particle once.
"""
from __future__ import annotations

import inspect
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import torch

__all__ = ["PREDICT_KEYWORDS", "DynamicsModel", "MemberModel", "ParticleModel", "SequenceModel", "predict_keywords"]

PREDICT_KEYWORDS: frozenset[str] = frozenset({"members", "generator", "return_reward"})


@runtime_checkable
class DynamicsModel(Protocol):
    """Anything with ``predict(observation, action, **keywords)``; ``predict_keywords`` (optional, default:
    read from the signature) names the keywords of :data:`PREDICT_KEYWORDS` it takes.

    Examples:
        >>> class Still:
        ...     def predict(self, observation, action):
        ...         return observation
        >>> isinstance(Still(), DynamicsModel), predict_keywords(Still())
        (True, frozenset())
    """

    def predict(self, observation: torch.Tensor, action: torch.Tensor, **keywords) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
        ...


@runtime_checkable
class MemberModel(DynamicsModel, Protocol):
    """A model whose rows are predicted by members kept for a whole rollout. A rollout source that picks the
    members itself (:class:`~torchrl_mbrl.collectors.ImaginedCollector`) draws them from the model's ``elites``
    and runs its batch with the model's ``propagation`` set to ``"fixed_model"`` where it has one (an ensemble's
    propagation modes), putting it back after."""

    def assign_members(self, batch_shape: Sequence[int], *, device: torch.device | str | None = None) -> torch.Tensor:
        ...


@runtime_checkable
class SequenceModel(DynamicsModel, Protocol):
    """A model that predicts a whole open-loop action sequence in one call (where ``simulates_sequences``)."""

    simulates_sequences: bool

    def predict_sequence(self, observation: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        ...


@runtime_checkable
class ParticleModel(DynamicsModel, Protocol):
    """A model that says which of a candidate's particles repeat each other."""

    def distinct_particles(self, num_particles: int) -> torch.Tensor | None:
        ...


def predict_keywords(model: DynamicsModel) -> frozenset[str]:
    """The keywords of :data:`PREDICT_KEYWORDS` that ``model.predict`` takes: its declared ``predict_keywords``,
    else those its signature names (all of them for a ``**kwargs`` signature), so a model written without the
    declaration keeps working as it did."""
    declared = getattr(model, "predict_keywords", None)
    if declared is not None:
        unknown = set(declared) - PREDICT_KEYWORDS
        if unknown:
            raise ValueError(f"{type(model).__name__}.predict_keywords names {sorted(unknown)}; valid: {', '.join(sorted(PREDICT_KEYWORDS))}")
        return frozenset(declared)
    parameters = inspect.signature(model.predict).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
        return PREDICT_KEYWORDS
    return frozenset(k for k in PREDICT_KEYWORDS if k in parameters)
