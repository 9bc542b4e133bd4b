"""iLQG: model-predictive control by iterative LQR through the dynamics' derivatives (the paper's iLQG, on the
true simulator), or through a learned ensemble (``model=ensemble``):

    python recipes/ilqg/ilqg.py env=Pendulum                       # the true dynamics, autograd derivatives
    python recipes/ilqg/ilqg.py env=InvertedPendulum               # MuJoCo: finite differences, as MBBL
    python recipes/ilqg/ilqg.py env=HalfCheetah linearization=mjd  # MuJoCo's own transition derivatives
    python recipes/ilqg/ilqg.py env=Pendulum model=ensemble total_steps=10000

``env`` is any name :func:`torchrl_mbrl.envs.get_task` takes whose env has an analytic, differentiable reward
``r(observation, action)`` (the suite's, or one registered with ``torchrl_mbrl.envs.register_env(..., reward=...)``);
``model=ground_truth`` also needs a settable simulator state (the suite's envs).
Per-env settings (budgets, batch sizes) are in ``env_overrides.yaml``, which the command line beats. Logs
``train/episode_return``, ``time/planning_s`` (seconds per action) and its split into ``time/linearize_s``,
``time/quadratize_s``, ``time/backward_s`` and ``time/forward_s`` per env step, ``plan/accepted_steps`` (the
share of line searches that moved a candidate), ``plan/nonfinite_candidates`` (the share of candidates whose cost
went NaN or inf), and with an ensemble ``model/*`` and ``time/model_fit_s``;
writes ``run_dir/results.json``; checkpoints every ``checkpoint_every`` steps (``resume=true`` continues).
CartPole and Acrobot threshold their actions, so their action Jacobian is zero: there iLQG keeps the best of
its warm-started random sequences.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import InitTracker, TransformedEnv

import torchrl_mbrl.suite  # noqa: F401  (registers the suite's names with get_task)
from torchrl_mbrl.envs import get_task
from torchrl_mbrl.envs.derivatives import LINEARIZATIONS, linearization_method
from torchrl_mbrl.modules import ACTIVATIONS, EnsembleWorldModel
from torchrl_mbrl.planners import DampingSchedule, ILQRPlanner
from torchrl_mbrl.recipe import RunSettings, recipe_main, setting
from torchrl_mbrl.recipe.footprint import Plan, run_batches, stored_rows
from torchrl_mbrl.record import Run, RunResults
from torchrl_mbrl.seeding import spawn_seeds
from torchrl_mbrl.suite import episode_budget_problems, ground_truth_dynamics
from torchrl_mbrl.trainers import DynamicsTrainer, drop_nonfinite

log = logging.getLogger(__name__)
MODELS = ("ground_truth", "ensemble")


@dataclass
class ILQGSettings(RunSettings):
    """The keys of ``config.yaml``: their types, ranges and choices (the values are the YAML's)."""

    model: str = setting(choices=MODELS)
    linearization: str = setting(choices=LINEARIZATIONS)
    fd_eps: float = setting(gt=0)
    horizon: int = setting(ge=1)
    iterations: int = setting(ge=0)
    num_trajectories: int = setting(ge=1)
    max_backtracks: int = setting(ge=1)
    backtrack_decay: float = setting(gt=1)
    accept_ratio: float = setting(ge=0)
    damping: float = setting(ge=0)
    min_damping: float = setting(ge=0)
    max_damping: float = setting(gt=0)
    damping_factor: float = setting(gt=1)
    initial_multiplier: float = setting(gt=0)
    backward_budget: int | None = setting(ge=1)
    steps_per_pass: int = setting(ge=1)
    frames_per_batch: int = setting(ge=1)
    # the learned ensemble (model=ensemble)
    num_members: int = setting(ge=1)
    hidden_sizes: list[int] = setting(ge=1)
    activation: str = setting(choices=ACTIVATIONS)
    weight_decay: float | list[float] = setting(ge=0)
    whiten_targets: bool = setting()
    model_lr: float = setting(gt=0)
    model_batch_size: int = setting(ge=1)
    model_epochs: int = setting(ge=1)
    init_random_steps: int = setting(ge=0)
    buffer_size: int = setting(ge=1)

    def relations(self):
        yield from super().relations()
        task = get_task(self.env)
        if (problem := task.cost_problem("iLQG's cost")) is not None:
            yield problem
        if self.model == "ground_truth" and not task.simulator:
            yield (f"model=ground_truth: {self.env} has no settable simulator state to plan on (the suite's envs have "
                   f"one); use model=ensemble")
        yield from episode_budget_problems(self.env, self.total_steps)
        if self.model == "ensemble" and self.init_random_steps >= self.total_steps:
            yield (f"init_random_steps={self.init_random_steps}: not below total_steps={self.total_steps}: the planner "
                   "would never act")
        if self.model == "ground_truth" and task.simulator and self.linearization in ("autograd", "mjd"):
            try:  # the method the true dynamics of this env support (cheap: no simulator step)
                linearization_method(ground_truth_dynamics(task.name, num_threads=1), self.linearization)
            except ValueError as exc:
                yield f"linearization={self.linearization}: not for env={self.env}: {exc}"
        if not self.min_damping <= self.damping <= self.max_damping:
            yield (f"damping={self.damping}: must lie in [min_damping, max_damping] = [{self.min_damping}, "
                   f"{self.max_damping}]")
        if self.model == "ensemble" and self.linearization == "mjd":
            yield "linearization=mjd: MuJoCo's derivatives are the true simulator's; model=ensemble uses autograd (or fd)"
        layers = len(self.hidden_sizes) + 1
        if isinstance(self.weight_decay, list) and len(self.weight_decay) != layers:
            yield f"weight_decay={self.weight_decay}: one value, or one per layer ({layers} for hidden_sizes={self.hidden_sizes})"



def make_planner(cfg: ILQGSettings, model, env, seed: int) -> ILQRPlanner:
    return ILQRPlanner(
        model, get_task(cfg.env).reward, env.action_spec, horizon=cfg.horizon, iterations=cfg.iterations,
        num_trajectories=cfg.num_trajectories, max_backtracks=cfg.max_backtracks, backtrack_decay=cfg.backtrack_decay,
        accept_ratio=cfg.accept_ratio,
        damping=DampingSchedule(cfg.damping, cfg.min_damping, cfg.max_damping, cfg.damping_factor),
        initial_multiplier=cfg.initial_multiplier, backward_budget=cfg.backward_budget,
        linearization=cfg.linearization, fd_eps=cfg.fd_eps, steps_per_pass=cfg.steps_per_pass, seed=seed,
    )


# ---- the harness's view of this recipe: its name, its row in the paper, its schedule ----------------------------
DISPLAY_NAME = "iLQG"
PAPER_KEY = "ilqg"


def schedule(cfg: ILQGSettings, total_steps: int) -> Plan:
    """On the true model: batches of ``frames_per_batch`` from step 0, a short run of one. With the ensemble: the
    random phase, then batches of ``frames_per_batch``, the ensemble refitted on every stored row after each."""
    fpb = cfg.frames_per_batch
    if cfg.model == "ground_truth":
        return Plan(fpb, run_batches(total_steps, 0, fpb), checkpoint_every=cfg.checkpoint_every)
    batches = run_batches(total_steps, cfg.init_random_steps, fpb)
    return Plan(cfg.init_random_steps + fpb, batches, acting_from=cfg.init_random_steps, model_fit="per_minibatch_step",
                fit_rows=stored_rows(batches, lambda i, start, end: end - start, cfg.buffer_size),
                checkpoint_every=cfg.checkpoint_every)


def train(cfg: ILQGSettings) -> RunResults:
    """One run; ``cfg`` as :func:`configure` leaves it (env overrides merged)."""
    learned = cfg.model == "ensemble"
    # init_random_steps is the ensemble's: the true model plans from step 0, in batches (log rows, checkpoints)
    # of frames_per_batch from the start, not one batch of the first init_random_steps
    run = Run.from_config(cfg.to_dict(), algorithm="ilqg", random_steps=cfg.init_random_steps if learned else 0)
    env_seed, planner_seed, model_seed = spawn_seeds(cfg.seed, 3)
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)

    # InitTracker marks episode starts, where the planner draws fresh candidates
    task = get_task(cfg.env)
    env = task.make(seed=env_seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device)
    env = env.append_transform(InitTracker()) if isinstance(env, TransformedEnv) else TransformedEnv(env, InitTracker())
    if learned:
        model = EnsembleWorldModel(
            env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1], num_members=cfg.num_members, hidden_sizes=tuple(cfg.hidden_sizes),
            activation=cfg.activation, probabilistic=True,
            weight_decay=tuple(cfg.weight_decay) if isinstance(cfg.weight_decay, list) else cfg.weight_decay,
            propagation="expectation", whiten_targets=cfg.whiten_targets,  # planned through the members' mean
        ).to(device)
        trainer = DynamicsTrainer(model, lr=cfg.model_lr, batch_size=cfg.model_batch_size, epochs=cfg.model_epochs,
                                  holdout_ratio=0.0, bootstrap=cfg.num_members > 1, logger=run.logger, seed=model_seed)
        buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=device))
    else:
        model = ground_truth_dynamics(task.name, num_threads=torch.get_num_threads())  # a suite env; the harness's thread share
    planner = make_planner(cfg, model, env, planner_seed)
    timed_planner = run.time_actions(planner)
    collector = Collector(env, timed_planner, frames_per_batch=run.collector_frames, total_frames=-1, device=device,
                          init_random_frames=cfg.init_random_steps if learned else 0)
    state = {"env": env, "planner": planner}
    if learned:
        state.update(model=model, trainer=trainer, buffer=buffer)
    run.restore(state, collector)
    # each batch logs its own share and seconds, without the collector's probing call on creation (no action
    # of the run; in a resumed run it fell into the first batch's share, which a straight run does not have)
    accepted_before, attempted_before = planner.accepted_steps, planner.attempted_steps
    nonfinite_before, evaluated_before = planner.nonfinite_candidates, planner.evaluated_candidates
    planner.reset_timings()
    with run:
        for batch in run.collect(collector):
            run.record(batch)
            metrics = {}
            planned = int(batch.numel()) if (planning_s := timed_planner.lap()) is not None else 0
            if planned:  # seconds per action, and per phase per planned step
                metrics["time/planning_s"] = planning_s
                metrics.update({f"time/{phase}_s": seconds / planned for phase, seconds in planner.reset_timings().items()})
            attempted = planner.attempted_steps - attempted_before
            if attempted:
                metrics["plan/accepted_steps"] = (planner.accepted_steps - accepted_before) / attempted
            accepted_before, attempted_before = planner.accepted_steps, planner.attempted_steps
            evaluated = planner.evaluated_candidates - evaluated_before
            if evaluated:  # the share of planned candidates whose cost went NaN or inf (ranked last, redrawn)
                metrics["plan/nonfinite_candidates"] = (planner.nonfinite_candidates - nonfinite_before) / evaluated
            nonfinite_before, evaluated_before = planner.nonfinite_candidates, planner.evaluated_candidates
            if learned:
                transitions, rejected = drop_nonfinite(batch)
                if rejected:
                    log.warning("rejected %d transitions with non-finite values at env step %d", rejected, run.env_steps)
                buffer.extend(transitions)
                with run.timed("model_fit") as fit_time:  # planning, on the true or the learned model, is acting
                    fit = trainer.fit(buffer)
                metrics.update({"model/final_train_loss": fit.train_loss[-1], "time/model_fit_s": fit_time.seconds})
            run.log(metrics)
            run.end_of_batch(state)
        return run.close(collector, state)


configure, main = recipe_main(train, ILQGSettings, __file__)


if __name__ == "__main__":
    main()
