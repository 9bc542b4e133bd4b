"""Guided policy search (MD-GPS, the paper's GPS): local linear-Gaussian controllers improved by KL-bounded
LQR on fitted dynamics, distilled into a neural policy.

    python recipes/gps/gps.py env=Pendulum
    python recipes/gps/gps.py env=Reacher seed=1
    python recipes/gps/gps.py env=Pendulum sample_on_policy=true     # sample the neural policy after iteration 0

``env`` is any name :func:`torchrl_mbrl.envs.get_task` takes whose env has an analytic, differentiable reward
``r(observation, action)`` and episodes of one fixed length (the suite's, or one registered with
``torchrl_mbrl.envs.register_env(..., reward=..., horizon=..., early_termination=False)``).

One iteration (``steps_per_iteration`` env steps, ``steps_per_iteration / horizon`` whole episodes):

1. sample the episodes with the linear-Gaussian controller (smoothed Gaussian noise);
2. expand the cost (the suite's reward, by autograd) around every sample;
3. fit every step's linear-Gaussian dynamics under a mixture prior over ``(x, u, x')``;
4. (iteration 0) regress the policy onto the initial controller;
5. linearise the neural policy around the samples under its own mixture prior;
6. (from iteration 1) adapt the KL step from the predicted and actual improvement;
7. C-step: the controller minimising the expected cost within the KL step of the policy's linearisation;
8. S-step: regress the policy onto the new controller's means, weighted by its precisions;

then one noiseless episode of the policy (``eval/episode_return``). Logs ``train/episode_return``, the
C-step's ``gps/eta``, ``gps/kl``, ``gps/kl_step``, ``gps/step_mult``, ``gps/dual_iterations``, the S-step's
``gps/policy_loss``, and seconds per iteration split into ``time/sampling_s``, ``time/dynamics_fit_s``,
``time/c_step_s`` and ``time/s_step_s`` (the cost expansion counts with the dynamics fit, the policy's
linearisation with the S-step); writes ``run_dir/results.json``; checkpoints at iteration ends (``resume=true``
continues exactly). On the -ET envs every episode runs the whole horizon (the original's agent never read
``done``): the models are indexed by time step.
"""
from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.envs import InitTracker, StepCounter

import torchrl_mbrl.suite  # noqa: F401  (registers the suite's names with get_task)
from torchrl_mbrl.envs import get_task, with_transforms
from torchrl_mbrl.modules import (
    DynamicsPrior, GuidedPolicyActor, GuidedPolicyNetwork, LinearGaussianController, LinearGaussianDynamics,
    LinearGaussianPolicy, PolicyPrior, SmoothedNoise, SwitchPolicy, init_lqr_controller,
)
from torchrl_mbrl.planners import QuadraticCost, adjust_step_multiplier, expected_cost, kl_constrained_lqr
from torchrl_mbrl.recipe import RunSettings, host_checks_enabled, recipe_main, setting
from torchrl_mbrl.recipe.footprint import Plan, run_batches
from torchrl_mbrl.record import METRIC_STREAMS, Run, RunResults
from torchrl_mbrl.seeding import spawn_seeds
from torchrl_mbrl.trainers import GuidedPolicyTrainer

log = logging.getLogger(__name__)
STEP_RULES = ("laplace", "mc")


@dataclass
class GPSSettings(RunSettings):
    """The keys of ``config.yaml``: their types, ranges and choices (the values are the YAML's)."""

    steps_per_iteration: int = setting(ge=1)
    sample_on_policy: bool = setting()
    metric_stream: str = setting(choices=METRIC_STREAMS)
    init_var: float = setting(gt=0)
    init_stiffness: float = setting(ge=0)
    init_stiffness_vel: float = setting(ge=0)
    init_final_weight: float = setting(gt=0)
    init_dt: float = setting(gt=0)
    init_state: list[float] | None = setting()
    noise_smoothing: float = setting(ge=0)
    noise_renormalize: bool = setting()
    dynamics_max_clusters: int = setting(ge=1)
    dynamics_min_samples_per_cluster: int = setting(ge=1)
    dynamics_max_samples: int = setting(ge=2)
    dynamics_prior_strength: float = setting(ge=0)
    dynamics_regularization: float = setting(ge=0)
    initial_state_variance: float = setting(ge=0)
    policy_max_clusters: int = setting(ge=1)
    policy_min_samples_per_cluster: int = setting(ge=1)
    policy_prior_strength: float = setting(ge=0)
    kl_step: float = setting(gt=0)
    min_step_mult: float = setting(gt=0)
    max_step_mult: float = setting(gt=0)
    step_rule: str = setting(choices=STEP_RULES)
    init_eta: float = setting(gt=0)
    min_eta: float = setting(gt=0)
    max_eta: float = setting(gt=0)
    eta_iterations: int = setting(ge=1)
    kl_tolerance: float = setting(gt=0)
    hidden_sizes: list[int] = setting(ge=1)
    policy_lr: float = setting(gt=0)
    policy_batch_size: int = setting(ge=1)
    policy_iterations: int = setting(ge=0)
    policy_weight_decay: float = setting(ge=0)
    init_policy_var: float = setting(gt=0)
    eval_episodes: int = setting(ge=0)

    def relations(self):
        yield from super().relations()
        task = get_task(self.env)
        if (problem := task.cost_problem("GPS's cost")) is not None:
            yield problem
        if task.horizon is None or (task.early_termination and task.kind != "suite"):
            yield (f"env={self.env}: GPS's local models are indexed by time step and need every episode to run a fixed "
                   f"horizon; register the env with horizon=... and early_termination=False")
            return
        spec = dims(self.env)
        if self.steps_per_iteration % spec.horizon or self.steps_per_iteration < 2 * spec.horizon:
            yield (f"steps_per_iteration={self.steps_per_iteration}: must be a multiple of {self.env}'s horizon "
                   f"{spec.horizon}, at least two episodes")
        elif (self.steps_per_iteration // spec.horizon) * spec.horizon < self.policy_batch_size:
            yield f"policy_batch_size={self.policy_batch_size}: more than an iteration's {self.steps_per_iteration} rows"
        if self.total_steps % self.steps_per_iteration:
            yield f"total_steps={self.total_steps}: must be a multiple of steps_per_iteration={self.steps_per_iteration}"
        if not self.min_step_mult <= 1.0 <= self.max_step_mult:
            yield f"min_step_mult={self.min_step_mult}, max_step_mult={self.max_step_mult}: the range must hold 1 (the first step)"
        if not self.min_eta <= self.init_eta < self.max_eta:
            yield f"init_eta={self.init_eta}: must lie in [min_eta, max_eta) = [{self.min_eta}, {self.max_eta})"
        if self.init_state is not None and len(self.init_state) != spec.observation_dim:
            yield f"init_state: {len(self.init_state)} values, {self.env}'s observation has {spec.observation_dim}"
        if spec.observation_dim < 2 * spec.action_dim:
            yield (f"env={self.env}: the initial controller needs 2 state coordinates per action, {spec.observation_dim} < "
                   f"2 x {spec.action_dim}")
        if self.metric_stream == "eval" and not self.eval_episodes:
            yield "metric_stream=eval: needs evaluation episodes (eval_episodes > 0)"
        if self.steps_per_iteration % spec.horizon == 0 and host_checks_enabled():  # else refused above
            need, have = local_models_bytes(self.env, self.steps_per_iteration), physical_memory_bytes()
            if have is not None and need > have:
                yield (f"env={self.env}: GPS's per-step local models would need about {need / 2**30:.1f} GiB "
                       f"({spec.horizon} steps of {2 * spec.observation_dim + spec.action_dim}-dimensional covariances, "
                       f"{self.steps_per_iteration // spec.horizon} samples' cost Hessians), more than this machine's "
                       f"{have / 2**30:.1f} GiB (the paper lists GPS as N/A there)")


@dataclass(frozen=True)
class Dims:
    """The sizes GPS's local models are built from."""

    horizon: int
    observation_dim: int
    action_dim: int


def dims(env: str) -> Dims:
    """Episode length and observation and action sizes of ``env`` (the suite's from its definition, unbuilt)."""
    task = get_task(env)
    source = task.definition if task.definition is not None else task
    return Dims(task.horizon, source.observation_dim, source.action_dim)



@dataclass
class Iteration:
    """What the step adjustment of the next iteration needs from this one; checkpointed as :meth:`state_dict`
    (tensors and numbers: a checkpoint opens without this script, even with ``torch.load(weights_only=True)``)."""

    dynamics: LinearGaussianDynamics
    cost: QuadraticCost
    policy_linearization: LinearGaussianController
    controller: LinearGaussianController
    sample_cost: float

    def state_dict(self) -> dict:
        return {"dynamics": self.dynamics.state_dict(), "cost": self.cost.state_dict(),
                "policy_linearization": self.policy_linearization.state_dict(),
                "controller": self.controller.state_dict(), "sample_cost": self.sample_cost}

    @classmethod
    def from_state_dict(cls, state: dict) -> Iteration:
        return cls(LinearGaussianDynamics(**state["dynamics"]), QuadraticCost(**state["cost"]),
                   LinearGaussianController(**state["policy_linearization"]), LinearGaussianController(**state["controller"]),
                   state["sample_cost"])


def local_models_bytes(env: str, steps_per_iteration: int) -> int:
    """The memory GPS's per-step local models need at their peak, from the sizes: the cost's second-order
    expansion around every sample (``N T`` Hessians of ``D + A`` squared, about three copies alive), or the
    dynamics fit's ``T - 1`` joint covariances of ``2 D + A`` squared (as many), whichever is larger, plus this
    and the previous iteration's cost and dynamics (float64). Checked against the peak RSS of one iteration's
    local fits and C-step at Humanoid-ET's sizes with 20- to 60-step horizons: 0.020 GiB a step, plus 0.003 for
    the previous iteration's models, against the formula's 0.024 (24 GiB at its 1000 steps)."""
    spec = dims(env)
    T, D, A = spec.horizon, spec.observation_dim, spec.action_dim
    samples = steps_per_iteration // T
    peak = max(3 * samples * T * (D + A) ** 2, 3 * (T - 1) * (2 * D + A) ** 2)
    kept = 2 * T * ((D + A) ** 2 + D * (D + A) + D * D)
    return 8 * (peak + kept)


def physical_memory_bytes() -> int | None:
    """This machine's RAM (None where the OS does not say)."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):
        return None


def episodes(batch, horizon: int, key) -> torch.Tensor:
    """A batch of whole episodes as ``(episodes, horizon, ...)`` float64."""
    value = batch.get(key)
    return value.reshape(-1, horizon, *value.shape[1:]).double()


# ---- the harness's view of this recipe: its name, its row in the paper, its schedule ----------------------------
DISPLAY_NAME = "GPS"
PAPER_KEY = "gps"


def schedule(cfg: GPSSettings, total_steps: int) -> Plan:
    """Iterations of ``steps_per_iteration``; the first ones, while the dynamics prior's window of
    ``dynamics_max_samples`` episodes fills, happen once. A short run gets one iteration past them."""
    fpb = cfg.steps_per_iteration
    filling = math.ceil(cfg.dynamics_max_samples / max(1, fpb // get_task(cfg.env).horizon)) * fpb
    return Plan(filling + fpb, run_batches(total_steps, 0, fpb), fixed_until=filling,
                checkpoint_every=cfg.checkpoint_every)


def train(cfg: GPSSettings) -> RunResults:
    """One run; ``cfg`` as :func:`configure` leaves it (env overrides merged)."""
    run = Run.from_config({**cfg.to_dict(), "frames_per_batch": cfg.steps_per_iteration}, algorithm="gps")
    env_seed, eval_seed, noise_seed, prior_seed, shuffle_seed = spawn_seeds(cfg.seed, 5)
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)
    task, spec = get_task(cfg.env), dims(cfg.env)
    T, D, A = spec.horizon, spec.observation_dim, spec.action_dim
    like = dict(dtype=torch.float64, device=device)  # the local models' math in double precision

    # StepCounter indexes the time-varying controller and the noise; InitTracker draws each episode's noise
    # an -ET env's episodes go on to the horizon, as the original's agent stepped through `done`
    suite_et = task.definition is not None and task.definition.termination is not None
    full_length = {"termination_grace": T} if suite_et else {}
    env = task.make(seed=env_seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device, **full_length)
    env = with_transforms(env, StepCounter())
    env.append_transform(InitTracker())
    eval_env = task.make(seed=eval_seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device,
                        **full_length)

    x0 = torch.tensor(cfg.init_state, **like) if cfg.init_state is not None else torch.zeros(D, **like)
    controller = LinearGaussianPolicy(init_lqr_controller(
        x0, A, T, dt=cfg.init_dt, init_var=cfg.init_var, stiffness=cfg.init_stiffness, stiffness_vel=cfg.init_stiffness_vel,
        final_weight=cfg.init_final_weight))
    network = GuidedPolicyNetwork(D, A, hidden_sizes=tuple(cfg.hidden_sizes), init_variance=cfg.init_policy_var).to(device)
    policy = GuidedPolicyActor(network)
    noise = SmoothedNoise(T, A, sigma=cfg.noise_smoothing, renormalize=cfg.noise_renormalize,
                          generator=torch.Generator().manual_seed(noise_seed))
    sampler = SwitchPolicy({"controller": controller, "policy": policy})
    trainer = GuidedPolicyTrainer(network, lr=cfg.policy_lr, batch_size=cfg.policy_batch_size, iterations=cfg.policy_iterations,
                                  weight_decay=cfg.policy_weight_decay, seed=shuffle_seed)
    prior_generator = torch.Generator().manual_seed(prior_seed)
    dynamics_prior = DynamicsPrior(
        max_clusters=cfg.dynamics_max_clusters, min_samples_per_cluster=cfg.dynamics_min_samples_per_cluster,
        max_samples=cfg.dynamics_max_samples, strength=cfg.dynamics_prior_strength, regularization=cfg.dynamics_regularization,
        initial_state_variance=cfg.initial_state_variance, generator=prior_generator)
    policy_prior = PolicyPrior(max_clusters=cfg.policy_max_clusters, min_samples_per_cluster=cfg.policy_min_samples_per_cluster,
                               strength=cfg.policy_prior_strength, generator=prior_generator)
    reward = task.reward

    collector = Collector(env, run.time_actions(TensorDictSequential(noise, sampler)), frames_per_batch=run.collector_frames,
                          total_frames=-1, device=device)
    state = {"env": env, "eval_env": eval_env, "controller": controller, "network": network, "noise": noise, "sampler": sampler,
             "trainer": trainer, "dynamics_prior": dynamics_prior, "policy_prior": policy_prior,
             # previous: the last Iteration's state_dict() (plain tensors and numbers in the checkpoint)
             "progress": {"iteration": 0, "eta": cfg.init_eta, "step_mult": 1.0, "previous": None}}
    run.restore(state, collector)
    progress = state["progress"]

    def s_step(X, target: LinearGaussianController) -> float:
        """Regress the policy onto ``target``'s means at the sampled states, weighted by its precisions."""
        rows = X.shape[0] * T
        losses = trainer.fit(X.reshape(rows, D), target.mean(X).reshape(rows, A),
                             target.precision.expand(X.shape[0], T, A, A).reshape(rows, A, A))
        return sum(losses[-50:]) / max(1, len(losses[-50:]))  # the original's last logged average

    with run:
        acting_before = run.phase_seconds.get("acting", 0.0)
        for batch in run.collect(collector):
            timings = {"sampling_s": run.phase_seconds["acting"] - acting_before}  # the collector's, this iteration
            run.record(batch)
            steps = batch.get("step_count").reshape(-1, T)
            if bool((steps[:, 0] != 0).any()):
                raise RuntimeError("the iteration's batch does not start each episode at step 0: GPS needs whole episodes")
            X, U = episodes(batch, T, "observation"), episodes(batch, T, "action")
            first = progress["iteration"] == 0

            with run.timed("model_fit") as fit_time:  # the local models: the cost's quadratisation, the linear-Gaussian dynamics
                cost, sample_costs = QuadraticCost.from_samples(reward, X, U)
                dynamics_prior.update(X, U)
                dynamics = dynamics_prior.fit(X, U)
            timings["dynamics_fit_s"] = fit_time.seconds
            metrics = {}
            with run.timed("policy_update"):  # the C-step's local controllers and the S-step's network: sub-phases
                with run.timed("s_step") as block:
                    if first:  # catch the policy up with the initial controller
                        metrics["gps/policy_loss"] = s_step(X, controller.controller)
                    with torch.no_grad():
                        policy_mean = network(X).double()
                    linearization = policy_prior.fit(X, policy_mean, network.covariance.to(**like))
                timings["s_step_s"] = block.seconds

                with run.timed("c_step") as block:
                    previous = progress["previous"]  # an Iteration itself in checkpoints from before its state_dict
                    if isinstance(previous, dict):
                        previous = Iteration.from_state_dict(previous)
                    mc_cost = float(sample_costs.mean(0).sum())
                    if previous is not None:  # the step size from the previous step's predicted against actual improvement
                        before = (previous.sample_cost if cfg.step_rule == "mc"
                                  else float(expected_cost(previous.policy_linearization, previous.dynamics, previous.cost).sum()))
                        predicted = before - float(expected_cost(previous.controller, previous.dynamics, previous.cost).sum())
                        actual = before - (mc_cost if cfg.step_rule == "mc"
                                           else float(expected_cost(linearization, dynamics, cost).sum()))
                        progress["step_mult"] = adjust_step_multiplier(predicted, actual, progress["step_mult"],
                                                                       min_multiplier=cfg.min_step_mult, max_multiplier=cfg.max_step_mult)
                    c_step = kl_constrained_lqr(dynamics, cost, linearization, cfg.kl_step * progress["step_mult"] * T,
                                                eta=progress["eta"], min_eta=cfg.min_eta, max_eta=cfg.max_eta,
                                                max_iterations=cfg.eta_iterations, tolerance=cfg.kl_tolerance)
                    if not c_step.converged:
                        log.warning("iteration %d: the dual search ended at KL %.3g for a bound of %.3g", progress["iteration"],
                                    c_step.kl, c_step.kl_step)
                timings["c_step_s"] = block.seconds

                with run.timed("s_step") as block:
                    metrics["gps/policy_loss"] = s_step(X, c_step.controller)
                timings["s_step_s"] += block.seconds

            controller.load(c_step.controller)
            progress.update(iteration=progress["iteration"] + 1, eta=c_step.eta,
                            previous=Iteration(dynamics, cost, linearization, c_step.controller, mc_cost).state_dict())
            if cfg.sample_on_policy:
                sampler.switch("policy")
            if cfg.eval_episodes:
                run.evaluate(policy, eval_env, steps=cfg.eval_episodes * T)
            metrics.update({"gps/eta": c_step.eta, "gps/kl": c_step.kl, "gps/kl_step": c_step.kl_step,
                            "gps/step_mult": progress["step_mult"], "gps/dual_iterations": c_step.iterations,
                            "gps/sample_cost": mc_cost, **{f"time/{k}": v for k, v in timings.items()}})
            run.log(metrics)
            run.end_of_batch(state)
            acting_before = run.phase_seconds["acting"]
        return run.close(collector, state)


configure, main = recipe_main(train, GPSSettings, __file__)


if __name__ == "__main__":
    main()
