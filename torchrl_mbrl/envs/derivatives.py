"""First- and second-order expansions of dynamics and rewards around a batch of trajectories (iLQG, GPS).

:func:`linearize` gives the Jacobians of any model with the ``predict(observation, action)`` contract, by one
of three methods:

- ``"autograd"``: exact, through torch (classic-control ground truth, learned ensembles);
- ``"fd"``: forward differences in observation space, as MBBL did, every perturbed row in one ``predict`` call
  (any model, e.g. the MuJoCo ground truth);
- ``"mjd"``: MuJoCo's own ``mjd_transitionFD`` chained over the frame skip, for MuJoCo ground truths whose
  observation is the simulator state itself (hinge and slide joints, ``qpos[skip:] ⊕ qvel``) and whose
  integrator it supports (not RK4: of the suite, HalfCheetah only).

:func:`quadratize_reward` gives the gradient and Hessian of a differentiable reward ``r(o, a)`` (the suite's
reward functions). MBBL differentiated its rewards by hand with the alive bonus dropped; a constant has zero
derivatives, so the autograd expansion of the full reward is the same expansion.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

__all__ = ["LINEARIZATIONS", "Linearization", "RewardExpansion", "linearize", "linearization_method", "model_dtype", "quadratize_reward"]

LINEARIZATIONS = ("auto", "autograd", "fd", "mjd")


@dataclass
class Linearization:
    """``next_observation ≈ f + fx (o - o0) + fu (a - a0)`` around each row.

    Attributes:
        next_observation: ``f(o0, a0)``, ``(..., D)``.
        fx: ``∂f/∂o``, ``(..., D, D)``.
        fu: ``∂f/∂a``, ``(..., D, A)``.
    """

    next_observation: torch.Tensor
    fx: torch.Tensor
    fu: torch.Tensor


@dataclass
class RewardExpansion:
    """Second-order expansion of ``r(o, a)`` around each row: value ``(...)``, gradients ``rx (..., D)``,
    ``ru (..., A)``, Hessians ``rxx (..., D, D)``, ``ruu (..., A, A)`` and ``rux (..., A, D)``."""

    reward: torch.Tensor
    rx: torch.Tensor
    ru: torch.Tensor
    rxx: torch.Tensor
    ruu: torch.Tensor
    rux: torch.Tensor


def _mujoco_simulator(model):
    simulator = getattr(model, "simulator", None)
    return simulator if hasattr(simulator, "predict_numpy") else None


def _state_observation(simulator) -> bool:
    """Whether the observation is ``qpos[skip:] ⊕ qvel`` of a model whose tangent space is its qpos, stepped by
    an integrator ``mjd_transitionFD`` supports (not RK4)."""
    import mujoco  # MuJoCo only where it is used

    from torchrl_mbrl.envs.mujoco_sim import QposQvelObservation

    obs, m = simulator.observation, simulator.model
    return (type(obs) is QposQvelObservation and not obs.fields and m.nq == m.nv
            and m.opt.integrator != mujoco.mjtIntegrator.mjINT_RK4)


def linearization_method(model, method: str = "auto") -> str:
    """The method :func:`linearize` uses for ``model``: ``method`` checked, or for ``"auto"`` autograd where
    the model is torch-differentiable (a ``differentiable`` attribute, else any ``nn.Module`` without one),
    otherwise finite differences (MBBL's)."""
    if method not in LINEARIZATIONS:
        raise ValueError(f"unknown linearisation method {method!r}; valid: {', '.join(LINEARIZATIONS)}")
    differentiable = getattr(model, "differentiable", isinstance(model, torch.nn.Module))
    if method == "auto":
        return "autograd" if differentiable else "fd"
    if method == "autograd" and not differentiable:
        raise ValueError(f"{type(model).__name__} is not differentiable in torch: use method='fd' (or 'mjd')")
    if method == "mjd":
        simulator = _mujoco_simulator(model)
        if simulator is None or not _state_observation(simulator):
            raise ValueError(
                "method='mjd' needs a MuJoCo ground truth whose observation is qpos[skip:] ⊕ qvel of hinge/slide "
                "joints and whose integrator is not RK4 (mjd_transitionFD does not support it): in the suite, "
                f"HalfCheetah; this {type(model).__name__} is not: use 'fd'"
            )
    return method


def linearize(model, observation: torch.Tensor, action: torch.Tensor, *, method: str = "auto", eps: float = 1e-6) -> Linearization:
    """Jacobians of ``model.predict`` at each row of ``observation (..., D)``, ``action (..., A)``.

    Args:
        model: anything with ``predict(observation, action) -> next_observation``.
        observation / action: the expansion points; any matching leading dimensions.
        method: ``"auto"`` (see :func:`linearization_method`), ``"autograd"``, ``"fd"`` or ``"mjd"``.
        eps: the finite-difference step (``"fd"``, ``"mjd"``); MBBL's is 1e-6, so those methods run in float64
            (``"fd"`` on a model with parameters runs in their dtype: a float32 network needs a larger ``eps``).

    Returns:
        a :class:`Linearization` in ``observation``'s dtype.

    Examples:
        >>> from torchrl_mbrl.suite import ground_truth_dynamics
        >>> lin = linearize(ground_truth_dynamics("Pendulum"), torch.zeros(4, 3), torch.zeros(4, 1))
        >>> lin.fx.shape, lin.fu.shape
        (torch.Size([4, 3, 3]), torch.Size([4, 3, 1]))
    """
    method = linearization_method(model, method)
    if observation.shape[:-1] != action.shape[:-1]:
        raise ValueError(f"observation batch {tuple(observation.shape[:-1])} and action batch {tuple(action.shape[:-1])} differ")
    if eps <= 0:
        raise ValueError(f"eps must be > 0, got {eps}")
    if method == "autograd":
        return _autograd(model, observation, action)
    if method == "fd":
        return _finite_differences(model, observation, action, eps)
    return _mjd(_mujoco_simulator(model), observation, action, eps)


def _autograd(model, observation, action) -> Linearization:
    # rows are independent, so the Jacobian of the batch sum gives every row's; one batched backward per call
    with torch.enable_grad():
        obs = observation.detach().requires_grad_(True)
        act = action.detach().requires_grad_(True)
        nxt = model.predict(obs, act)
        dim = nxt.shape[-1]
        basis = torch.eye(dim, dtype=nxt.dtype, device=nxt.device).reshape(dim, *([1] * (nxt.ndim - 1)), dim)
        gx, gu = torch.autograd.grad(nxt, (obs, act), basis.expand(dim, *nxt.shape), is_grads_batched=True, allow_unused=True)
    gx = torch.zeros(dim, *obs.shape, dtype=obs.dtype, device=obs.device) if gx is None else gx
    gu = torch.zeros(dim, *act.shape, dtype=act.dtype, device=act.device) if gu is None else gu
    return Linearization(nxt.detach(), gx.movedim(0, -2), gu.movedim(0, -2))


def model_dtype(model) -> torch.dtype:
    """float64 for a model without parameters (the ground truth), else its parameters' dtype."""
    params = next(iter(model.parameters()), None) if isinstance(model, torch.nn.Module) else None
    return torch.float64 if params is None else params.dtype


def _finite_differences(model, observation, action, eps) -> Linearization:
    d, a = observation.shape[-1], action.shape[-1]
    dtype = model_dtype(model)
    obs, act = observation.detach().to(dtype), action.detach().to(dtype)
    # rows: the centre, then one per perturbed observation and action coordinate
    bump = eps * torch.eye(d + a, dtype=dtype, device=obs.device)
    obs_rows = torch.cat([obs.unsqueeze(-2), obs.unsqueeze(-2) + bump[:, :d]], -2)  # (..., 1 + D + A, D)
    act_rows = torch.cat([act.unsqueeze(-2), act.unsqueeze(-2) + bump[:, d:]], -2)
    out = model.predict(obs_rows, act_rows).double()
    centre = out[..., 0, :]
    jac = ((out[..., 1:, :] - centre.unsqueeze(-2)) / eps).transpose(-1, -2)  # (..., D, D + A)
    dtype = observation.dtype
    return Linearization(centre.to(dtype), jac[..., :d].to(dtype), jac[..., d:].to(dtype))


def _mjd(simulator, observation, action, eps) -> Linearization:
    import mujoco

    m, skip, nv = simulator.model, simulator.observation.skip, simulator.model.nv
    lead, d = observation.shape[:-1], observation.shape[-1]
    obs = observation.detach().reshape(-1, d).to("cpu", torch.float64).numpy()
    act = action.detach().reshape(obs.shape[0], -1).to("cpu", torch.float64).numpy()
    qpos, qvel = simulator.observation.state_from_obs(obs)
    data = mujoco.MjData(m)
    n_state = 2 * nv + m.na
    A, B = np.zeros((n_state, n_state)), np.zeros((n_state, m.nu))
    keep = np.r_[skip:nv, nv : 2 * nv]  # observed tangent coordinates: root translations dropped
    fx, fu, nxt = np.zeros((len(obs), d, d)), np.zeros((len(obs), d, m.nu)), np.zeros((len(obs), d))
    for row in range(len(obs)):  # mjd works on one MjData; the chain over substeps is inherently sequential
        mujoco.mj_resetData(m, data)
        data.qpos[:], data.qvel[:], data.ctrl[:] = qpos[row], qvel[row], act[row]
        chain_a, chain_b = np.eye(n_state), np.zeros((n_state, m.nu))
        for _ in range(simulator.frame_skip):
            mujoco.mjd_transitionFD(m, data, eps, False, A, B, None, None)
            chain_a, chain_b = A @ chain_a, A @ chain_b + B
            mujoco.mj_step(m, data)
        fx[row] = chain_a[np.ix_(keep, keep)]
        fu[row] = chain_b[keep]
        nxt[row] = np.concatenate([data.qpos[skip:], data.qvel])
    as_tensor = lambda x: torch.as_tensor(x, dtype=observation.dtype, device=observation.device)  # noqa: E731
    return Linearization(
        as_tensor(nxt).reshape(*lead, d), as_tensor(fx).reshape(*lead, d, d), as_tensor(fu).reshape(*lead, d, m.nu)
    )


def quadratize_reward(reward: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], observation: torch.Tensor, action: torch.Tensor) -> RewardExpansion:
    """Gradient and Hessian of ``reward(o, a)`` (``(..., D), (..., A) -> (...)`` or ``(..., 1)``) at each row,
    exact through autograd (one batched double-backward, no loop over rows).

    Examples:
        >>> from torchrl_mbrl.envs import RewardFunction
        >>> from torchrl_mbrl.suite import env_spec
        >>> q = quadratize_reward(RewardFunction(env_spec("Pendulum")), torch.zeros(5, 3), torch.zeros(5, 1))
        >>> q.rxx.shape, q.rux.shape
        (torch.Size([5, 3, 3]), torch.Size([5, 1, 3]))
    """
    if observation.shape[:-1] != action.shape[:-1]:
        raise ValueError(f"observation batch {tuple(observation.shape[:-1])} and action batch {tuple(action.shape[:-1])} differ")
    lead, d = observation.shape[:-1], observation.shape[-1]
    size = d + action.shape[-1]
    # rows are independent: the gradient of the batch sum is every row's gradient, and one batched
    # double-backward (a basis vector per input coordinate) gives every row's Hessian
    with torch.enable_grad():
        z = torch.cat([observation, action], -1).detach().reshape(-1, size).requires_grad_(True)
        value = reward(z[:, :d], z[:, d:]).reshape(-1)
        (grad,) = torch.autograd.grad(value.sum(), z, create_graph=True)
        basis = torch.eye(size, dtype=z.dtype, device=z.device).unsqueeze(1).expand(size, z.shape[0], size)
        if grad.requires_grad:
            (hess,) = torch.autograd.grad(grad, z, basis, is_grads_batched=True, allow_unused=True)
        else:  # a reward linear in every input
            hess = None
    hess = torch.zeros(size, *z.shape, dtype=z.dtype, device=z.device) if hess is None else hess
    grad, hess = grad.detach().reshape(*lead, size), hess.movedim(0, -2).reshape(*lead, size, size)
    return RewardExpansion(
        value.detach().reshape(lead), grad[..., :d], grad[..., d:], hess[..., :d, :d], hess[..., d:, d:], hess[..., d:, :d]
    )
