"""PILCO: a sparse-GP dynamics model, an RBF controller, and policy search on the expected return
computed by moment matching (torchrl_mbrl.modules.SparseGPWorldModel, torchrl_mbrl.objectives.PILCOLoss).

PILCO, Deisenroth and Rasmussen 2011, https://mlg.eng.cam.ac.uk/pub/pdf/DeiRas11.pdf; MBBL's implementation is
edlanglois/mbbl-pilco.

    python recipes/pilco/pilco.py env=MountainCar total_steps=2000
    python recipes/pilco/pilco.py env=CartPole seed=1 resume=true

``env`` is any name :func:`torchrl_mbrl.envs.get_task` takes whose env has a fixed episode length and an
analytic, differentiable reward ``r(observation, action)`` (the suite's, or one registered with
``torchrl_mbrl.envs.register_env(..., reward=..., horizon=...)``) and symmetric action bounds (the controller's
``max_action * sin``).

One iteration is one episode (``horizon`` env steps) with the controller's deterministic action, then:

1. fit the GP on the newest ``max_transitions`` transitions (warm-started from the last fit);
2. maximise the expected return of ``N(x0, S0)`` over ``planning_horizon`` steps with L-BFGS on the controller.

``x0`` and ``S0`` are the mean and covariance of ``initial_state_samples`` resets of the env (its own initial-state
distribution). Logs ``train/episode_return``, ``pilco/expected_return`` (after the policy search), the model's
``pilco/noise`` and ``pilco/model_objective`` (the best bound of the fit, minus the curb), ``pilco/policy_evaluations``,
``data/rejected_transitions`` (transitions with a NaN or inf, left out of the model's data), and seconds per iteration split into
``time/model_fit_s`` and ``time/policy_search_s``; writes ``run_dir/results.json``; checkpoints at iteration ends.
On the -ET envs an iteration is ``horizon`` env steps, which may hold several episodes.
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules.models.rbf_controller import RBFController

import torchrl_mbrl.suite  # noqa: F401  (registers the suite's names with get_task)
from torchrl_mbrl.envs import Task, action_bounds, get_task
from torchrl_mbrl.modules import SparseGPWorldModel, minimize_keep_best, moment_controller_actor
from torchrl_mbrl.objectives import PILCOLoss
from torchrl_mbrl.recipe import RunSettings, recipe_main, setting
from torchrl_mbrl.recipe.footprint import Plan, run_batches, stored_rows
from torchrl_mbrl.record import Run, RunResults
from torchrl_mbrl.seeding import spawn_seeds
from torchrl_mbrl.trainers import drop_nonfinite

log = logging.getLogger(__name__)


@dataclass
class PILCOSettings(RunSettings):
    """The keys of ``config.yaml``: their types and ranges (the values are the YAML's)."""

    num_inducing: int = setting(ge=1)
    min_noise: float = setting(ge=0)
    jitter: float = setting(ge=0)
    model_iterations: int = setting(ge=1)
    max_transitions: int = setting(ge=2)
    model_variance: str = setting(choices=("conditional", "posterior"))
    model_curb: bool = setting()
    num_basis: int = setting(ge=1)
    planning_horizon: int = setting(ge=1)
    policy_iterations: int = setting(ge=1)
    initial_state_samples: int = setting(ge=2)

    def relations(self):
        yield from super().relations()
        task = get_task(self.env)
        if (problem := task.cost_problem("PILCO's reward")) is not None:
            yield problem
        if task.horizon is None:
            yield (f"env={self.env}: a PILCO iteration is one episode of a fixed length, and this env has none; "
                   f"register it with horizon=...")



def max_action(env) -> float | torch.Tensor:
    """The controller's bound: the env's upper action bound, which must mirror the lower one."""
    low, high = action_bounds(env, needed_by="PILCO's controller (actions squashed into the bounds)")
    if isinstance(low, float):
        symmetric, bound = low == -high, high
    else:
        symmetric, bound = torch.equal(low, -high), high.double()
    if not symmetric:
        shown = (low, high) if isinstance(low, float) else (low.tolist(), high.tolist())
        raise ValueError(f"PILCO's controller squashes its actions into [-b, b]; this env's bounds are {shown[0]} "
                         f"to {shown[1]}: register it with its actions rescaled to symmetric bounds")
    return bound


def initial_state_distribution(task: Task, samples: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and covariance (float64) of the first observations of ``samples`` resets of the env of ``task``."""
    env = task.make(seed=seed)
    obs = torch.stack([env.reset()["observation"] for _ in range(samples)]).to(torch.float64)
    env.close()
    return obs.mean(0), torch.cov(obs.T).reshape(obs.shape[1], obs.shape[1])


def rbf_controller(observation_dim: int, action_dim: int, num_basis: int,
                   max_action: float | torch.Tensor = 1.0) -> RBFController:
    """TorchRL's RBF controller initialised as MBBL's: centres and weights N(0, 1), lengthscales e, in float64."""
    controller = RBFController(observation_dim, action_dim, max_action=max_action, n_basis=num_basis).double()
    with torch.no_grad():
        controller.centers.normal_()
        controller.weights.normal_()
        controller.lengthscales.fill_(math.e)
    return controller


def search_policy(loss: PILCOLoss, start: TensorDict, iterations: int) -> tuple[float, int]:
    """Maximise the expected return with L-BFGS (a fresh optimiser, as each of MBBL's scipy calls); returns the
    expected return it reached and the number of evaluations. A line-search step into parameters where the
    moments break down (a non-finite return, a covariance that is not positive semi-definite) ends the search
    at the best controller evaluated so far."""
    frozen = [p for p in loss.model.parameters() if p.requires_grad]
    for p in frozen:  # the search differentiates the controller only
        p.requires_grad_(False)
    try:
        best, evaluations = minimize_keep_best(list(loss.controller.parameters()), lambda: loss(start)["loss_policy"],
                                               max_iter=iterations)
    finally:
        for p in frozen:
            p.requires_grad_(True)
    return -best * loss.horizon, evaluations


# ---- the harness's view of this recipe: its name, its row in the paper, its schedule ----------------------------
DISPLAY_NAME = "PILCO"
PAPER_KEY = "pilco"


def schedule(cfg: PILCOSettings, total_steps: int) -> Plan:
    """Per episode: a GP fit on the newest ``max_transitions`` transitions, then a policy search; a short run of
    three episodes."""
    horizon = get_task(cfg.env).horizon
    batches = run_batches(total_steps, 0, horizon)
    return Plan(3 * horizon, batches, model_fit="per_row_evaluation", checkpoint_every=cfg.checkpoint_every,
                fit_rows=stored_rows(batches, lambda i, start, end: end - start, cfg.max_transitions))


def train(cfg: PILCOSettings) -> RunResults:
    task = get_task(cfg.env)
    horizon = task.horizon
    run = Run.from_config({**cfg.to_dict(), "frames_per_batch": horizon}, algorithm="pilco")
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)
    model_seed, start_seed = spawn_seeds(cfg.seed, 3)[1:]

    env = task.make(seed=cfg.seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device)
    observation_dim, action_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    controller = rbf_controller(observation_dim, action_dim, cfg.num_basis, max_action(env)).to(device)
    model = SparseGPWorldModel(observation_dim, action_dim, num_inducing=cfg.num_inducing,
                               min_noise=cfg.min_noise, jitter=cfg.jitter, variance=cfg.model_variance,
                               curb=cfg.model_curb).to(device)
    loss = PILCOLoss(model, controller, task.reward, horizon=min(cfg.planning_horizon, horizon))
    mean, cov = initial_state_distribution(task, cfg.initial_state_samples, start_seed)
    start = TensorDict(observation_mean=mean.to(device), observation_cov=cov.to(device))
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.max_transitions, device=device))

    collector = Collector(env, run.time_actions(moment_controller_actor(controller)), frames_per_batch=run.collector_frames,
                          total_frames=-1, device=device)
    state = {"controller": controller, "model": model, "buffer": buffer, "env": env}
    run.restore(state, collector)

    with run:
        for batch in run.collect(collector):  # one episode with the controller
            run.record(batch)
            # a NaN or inf transition would make every prediction of the GP NaN: left out, counted
            transitions, rejected = drop_nonfinite(batch.select("observation", "action", ("next", "observation")))
            if rejected:
                log.warning("rejected %d transitions with non-finite values at env step %d", rejected, run.env_steps)
            buffer.extend(transitions)
            # the generator places the first fit's inducing inputs; seeded by the step, so a resumed run redraws the same
            generator = torch.Generator().manual_seed(model_seed + run.env_steps)
            with run.timed("model_fit") as fit_time:
                bound = model.fit(buffer[:], iterations=cfg.model_iterations, generator=generator)
            with run.timed("policy_update") as search_time:  # the expected return by moment matching through the GP
                expected_return, evaluations = search_policy(loss, start, cfg.policy_iterations)
            run.log({"pilco/expected_return": expected_return, "pilco/policy_evaluations": evaluations,
                     "pilco/noise": float(model.gp.noise.detach()), "pilco/model_objective": max(bound, default=float("nan")),
                     "data/rejected_transitions": rejected, "time/model_fit_s": fit_time.seconds,
                     "time/policy_search_s": search_time.seconds})
            run.end_of_batch(state)  # checkpoint when due
        return run.close(collector, state)


configure, main = recipe_main(train, PILCOSettings, __file__)


if __name__ == "__main__":
    main()
