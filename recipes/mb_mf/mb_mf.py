"""MB-MF: model-based MPC first, distilled into a neural policy, then fine-tuned by PPO.

Model-based/model-free hybrid, Nagabandi et al. 2018, https://arxiv.org/abs/1708.02596, as MBBL's MB-MF ran it
(``mbmf_main.py``, ``mbmf.sh``). One collector on one env runs the phases in turn (a :class:`SwitchPolicy`
hands over between batches):

1. ``random``: ``init_random_steps`` uniform random steps;
2. ``model_based``: random-shooting MPC on a learned 1000x1000 net (MBBL's RS model: whitened deltas, refit for
   ``model_epochs`` after every ``model_batch_steps`` steps, weights and Adam kept) until ``model_based_steps``;
   every action taken so far is a demonstration, and after each batch Gaussian noise (``demo_action_noise``)
   is added to all of them, as the original did;
3. behaviour cloning of a 64x64 policy's mean onto the demonstrations (TorchRL's ``BCLoss``, MSE);
4. ``dagger``: ``dagger_iterations`` batches of ``dagger_steps`` (whole episodes) played by ``dagger_actor``,
   every visited state relabelled by the MPC on the last model, the policy re-cloned on the aggregate set;
5. ``ppo``: PPO from the cloned policy (a fresh value net) to the budget, 1000 steps per batch.

    python recipes/mb_mf/mb_mf.py env=InvertedPendulum seed=0
    python recipes/mb_mf/mb_mf.py env=gym:InvertedPendulum-v5    # the model learns the reward too

``env`` is any name :func:`torchrl_mbrl.envs.get_task` takes with a fixed episode length (DAgger plays whole
episodes): where it has no analytic reward, the MPC's model learns one (a reward head).

The phase is a function of the env step (the schedule is fixed by the config) and is saved with the
policy that acts in it, so a run killed in any phase resumes there. Logs ``train/episode_return``,
``time/planning_s``, ``time/model_fit_s``, ``distill/*``, ``eval/episode_return`` (the cloned policy's
deterministic episodes after each distillation), the PPO losses, and each schedule phase's seconds
(``results.metrics["<phase>_s"]``: collection and updates together), and ``data/rejected_transitions`` (steps
with a NaN or inf left out of the model's data, the demonstrations, or PPO's update with the steps whose advantages
it reaches); the results' ``phase_seconds`` split the time by kind of work instead (acting, model_fit,
policy_update: cloning and PPO, evaluation, relabelling); writes ``run_dir/results.json``; checkpoints every
``checkpoint_every`` steps.
"""
from __future__ import annotations

import copy
import dataclasses
import logging
import math
from dataclasses import dataclass

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase, InitTracker, TransformedEnv

import torchrl_mbrl.suite  # noqa: F401  (registers the suite's names with get_task)
from torchrl_mbrl.envs import ModelEnv, Task, clip_actions, get_task

from torchrl_mbrl.modules import (
    ACTIVATIONS, EnsembleWorldModel, RunningMoments, SwitchPolicy, gaussian_actor, reset_log_std, value_network,
)
from torchrl_mbrl.planners import MPCPlanner, RandomShootingOptimizer
from torchrl_mbrl.recipe import ClipPPOSettings, options, recipe_main, setting
from torchrl_mbrl.recipe.footprint import Plan, cut_batches
from torchrl_mbrl.record import Run, RunResults
from torchrl_mbrl.seeding import spawn_seeds
from torchrl_mbrl.suite import episode_budget_problems, imagined_env
from torchrl_mbrl.trainers import BehaviourCloning, DynamicsTrainer, PPOUpdater, drop_nonfinite, expert_actions

log = logging.getLogger(__name__)
PHASES = ("random", "model_based", "dagger", "ppo")
OBSERVATIONS = ("observation", ("next", "observation"))  # what the policy's whitener learns from
DAGGER_ACTORS = ("initial", "distilled")  # who plays DAgger's episodes: the untrained policy (what ran) or the clone


@dataclass
class MBMFSettings(ClipPPOSettings):
    """The keys of ``config.yaml``: their types, ranges and choices (the values are the YAML's); the PPO
    phase's are :class:`~torchrl_mbrl.recipe.ClipPPOSettings` (``hidden_sizes`` etc. are the policy's)."""

    # the model-based phase
    init_random_steps: int = setting(ge=1)
    model_based_steps: int = setting(ge=1)
    model_batch_steps: int = setting(ge=1)
    model_hidden_sizes: list[int] = setting(ge=1)
    model_activation: str = setting(choices=ACTIVATIONS)
    model_lr: float = setting(gt=0)
    model_batch_size: int = setting(ge=1)
    model_epochs: int = setting(ge=1)
    holdout_ratio: float = setting(ge=0, lt=1)
    max_holdout: int = setting(ge=0)
    buffer_size: int = setting(ge=1)
    population: int = setting(ge=1)
    horizon: int = setting(ge=1)
    demo_action_noise: float = setting(ge=0)
    # distillation and DAgger
    bc_lr: float = setting(gt=0)
    bc_batch_size: int = setting(ge=1)
    bc_epochs: int = setting(ge=1)
    bc_validation_ratio: float = setting(ge=0, lt=1)
    dagger_iterations: int = setting(ge=0)
    dagger_steps: int = setting(ge=1)
    dagger_actor: str = setting(choices=DAGGER_ACTORS)
    relabel_chunk: int = setting(ge=1)
    pretrain_whitening: bool = setting()
    handover_log_std: float | None = setting()
    eval_episodes: int = setting(ge=0)

    def relations(self):
        yield from super().relations()
        task = get_task(self.env)
        if task.horizon is None:
            yield (f"env={self.env}: MB-MF's DAgger and evaluation play whole episodes, and this env has no fixed "
                   f"episode length; register it with horizon=...")
        if self.model_based_steps < self.init_random_steps:
            yield (f"model_based_steps={self.model_based_steps}: the model-based phase includes the "
                   f"init_random_steps={self.init_random_steps} random steps; at least that many")
        train_rows = self.model_based_steps - int(self.model_based_steps * self.bc_validation_ratio)  # as fit() splits
        if self.bc_batch_size > train_rows:
            yield (f"bc_batch_size={self.bc_batch_size}: above the {train_rows} demonstrations the first "
                   f"distillation trains on (model_based_steps x (1 - bc_validation_ratio))")
        if self.pretrain_whitening and not self.observation_norm:
            yield "pretrain_whitening=true: needs the policy's whitener (observation_norm=true)"
        if self.buffer_size < max(self.init_random_steps, self.model_batch_steps):
            yield (f"buffer_size={self.buffer_size}: less than one batch of the model's data (init_random_steps="
                   f"{self.init_random_steps}, then model_batch_steps={self.model_batch_steps})")
        if task.horizon is not None:
            schedule = Schedule.from_settings(self)
            if self.total_steps <= schedule.ppo_start:
                yield (f"total_steps={self.total_steps}: the random, model-based and DAgger phases take "
                       f"{schedule.ppo_start} steps; PPO needs some")
            else:
                yield from episode_budget_problems(self.env, self.total_steps)


@dataclass(frozen=True)
class Schedule:
    """MB-MF's phases as env-step intervals, each cut into batches (the last one of a phase may be short)::

        [0, random_end)            random       one batch
        [random_end, mb_end)       model_based  batches of model_batch
        [mb_end, ppo_start)        dagger       batches of dagger_batch (whole episodes)
        [ppo_start, total)         ppo          batches of ppo_batch
    """

    random_end: int
    mb_end: int
    ppo_start: int
    total: int
    model_batch: int
    dagger_batch: int
    ppo_batch: int

    @classmethod
    def from_settings(cls, cfg: MBMFSettings) -> Schedule:
        horizon = get_task(cfg.env).horizon
        dagger_batch = math.ceil(cfg.dagger_steps / horizon) * horizon  # MBBL's sampler played whole episodes
        ppo_start = cfg.model_based_steps + cfg.dagger_iterations * dagger_batch
        return cls(cfg.init_random_steps, cfg.model_based_steps, ppo_start, cfg.total_steps, cfg.model_batch_steps,
                   dagger_batch, cfg.frames_per_batch)

    def phase(self, step: int) -> str:
        """The phase env step ``step`` (0-based) belongs to."""
        if step < self.random_end:
            return "random"
        if step < self.mb_end:
            return "model_based"
        return "dagger" if step < self.ppo_start else "ppo"

    def _interval(self, phase: str) -> tuple[int, int, int]:
        return {"random": (0, self.random_end, self.random_end),
                "model_based": (self.random_end, self.mb_end, self.model_batch),
                "dagger": (self.mb_end, self.ppo_start, self.dagger_batch),
                "ppo": (self.ppo_start, self.total, self.ppo_batch)}[phase]

    def batch_end(self, start: int) -> int:
        """Where the batch starting at env step ``start`` ends (:meth:`Run.collect`'s ``batch_end``)."""
        begin, end, size = self._interval(self.phase(start))
        return min(begin + ((start - begin) // size + 1) * size, end, self.total)

    @property
    def collector_frames(self) -> int:
        """A collector batch that divides every batch of every phase."""
        return math.gcd(self.random_end, self.mb_end, self.ppo_start, self.total, self.model_batch, self.dagger_batch,
                        self.ppo_batch)


# ---- the harness's view of this recipe: its name, its row in the paper, its schedule ----------------------------
def make_env(task: Task, **kwargs) -> EnvBase:
    """The real env (``task.make``'s keywords): one function builds the training and the evaluation env."""
    return task.make(**kwargs)



DISPLAY_NAME = "MB-MF"
PAPER_KEY = "mb_mf"


def schedule(cfg: MBMFSettings, total_steps: int) -> Plan:
    """The batches of :class:`Schedule`; the pretraining (random, MPC, cloning, DAgger) happens once, then PPO. A
    short run gets one PPO batch."""
    phases = dataclasses.replace(Schedule.from_settings(cfg), total=total_steps)
    return Plan(phases.ppo_start + cfg.frames_per_batch, cut_batches(total_steps, phases.batch_end),
                fixed_until=phases.ppo_start, checkpoint_every=cfg.checkpoint_every)


def train(cfg: MBMFSettings) -> RunResults:
    """One MB-MF run; ``cfg`` as :func:`configure` leaves it (validated)."""
    schedule = Schedule.from_settings(cfg)
    run = Run.from_config(cfg.to_dict(), algorithm="mb_mf")
    env_seed, planner_seed, model_seed, cloning_seed, eval_seed = spawn_seeds(cfg.seed, 5)
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)
    task = get_task(cfg.env)

    # the real env: raw Gaussian actions in the PPO phase, as the PPO recipe (optionally clipped to its bounds)
    env = make_env(task, seed=env_seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device)
    observation_dim, action_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
    env = env.append_transform(InitTracker()) if isinstance(env, TransformedEnv) else TransformedEnv(env, InitTracker())
    if cfg.clip_actions:
        env = clip_actions(env)

    # phase 2: MBBL's RS model and planner (one deterministic net on whitened deltas, random shooting); it learns
    # the reward where the env has no analytic one
    model = EnsembleWorldModel(
        observation_dim, action_dim, num_members=1, hidden_sizes=tuple(cfg.model_hidden_sizes),
        activation=cfg.model_activation, probabilistic=False, propagation="expectation", whiten_targets=True,
        learn_reward=task.reward is None,
    ).to(device)
    trainer = DynamicsTrainer(
        model, lr=cfg.model_lr, batch_size=cfg.model_batch_size, epochs=cfg.model_epochs,
        holdout_ratio=cfg.holdout_ratio, max_holdout=cfg.max_holdout, early_stopping=False, bootstrap=False,
        logger=run.logger, seed=model_seed,
    )
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=device))
    if task.kind == "suite":  # the suite's reward, termination and [-1, 1] action spec
        imagined = imagined_env(model, task.name, termination_handling="ignore", reward_observation="current",
                                device=device)
    else:
        imagined = ModelEnv(model, env=env, reward=task.reward, termination=task.termination,
                            termination_handling="ignore", reward_observation="current", device=device)
    planner = MPCPlanner(imagined, RandomShootingOptimizer(num_candidates=cfg.population), horizon=cfg.horizon,
                         warm_start=False, seed=planner_seed)

    # phases 3-5: the policy (cloned, then PPO's), its whitener and value net; the untrained copy plays DAgger
    moments = RunningMoments(observation_dim).to(device)
    sizes = dict(hidden_sizes=tuple(cfg.hidden_sizes), activation=cfg.activation,
                 whitener=moments if cfg.observation_norm else None)
    actor = gaussian_actor(observation_dim, action_dim, init_log_std=cfg.init_log_std, **sizes).to(device)
    initial_actor = copy.deepcopy(actor)
    critic = value_network(observation_dim, **sizes).to(device)
    cloning = BehaviourCloning(actor, lr=cfg.bc_lr, batch_size=cfg.bc_batch_size, epochs=cfg.bc_epochs,
                               validation_ratio=cfg.bc_validation_ratio, seed=cloning_seed)
    ppo = PPOUpdater(actor, critic, **options(cfg, PPOUpdater))
    eval_env = make_env(task, seed=eval_seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise,
                        device=device) if cfg.eval_episodes else None

    timed_planner = run.time_actions(planner)
    policy = SwitchPolicy({"planner": timed_planner, "initial": initial_actor, "actor": actor}, active="planner")
    collector = Collector(env, policy, frames_per_batch=schedule.collector_frames, total_frames=-1, device=device,
                          init_random_frames=schedule.random_end)
    state = {"env": env, "policy": policy, "model": model, "critic": critic, "model_trainer": trainer,
             "buffer": buffer, "cloning": cloning, "ppo": ppo}
    if eval_env is not None:
        state["eval_env"] = eval_env  # its initial states go on where they were
    run.restore(state, collector)

    def fit_model(transitions) -> dict[str, float]:
        """MBBL's RS refit: a third of the newest batch held out (logged only), the rest trains with the buffer."""
        with run.timed("model_fit") as fit_time:
            fit = trainer.fit(buffer, newest=transitions)
            buffer.extend(transitions)
        return {"model/final_train_loss": fit.train_loss[-1], "time/model_fit_s": fit_time.seconds}

    def distill() -> dict[str, float]:
        """Clone the demonstrations into the policy's mean; play the clone deterministically on the eval env."""
        with run.timed("policy_update") as cloning_time:  # behaviour cloning is the policy's update in these phases
            fit = cloning.fit()
            collector.update_policy_weights_()
        metrics = {"distill/train_loss": fit.train_loss[-1], "distill/demonstrations": len(cloning),
                   "time/distill_s": cloning_time.seconds}
        if fit.val_loss is not None:
            metrics["distill/val_loss"] = fit.val_loss
        if eval_env is not None:
            returns = run.evaluate(actor, eval_env, steps=cfg.eval_episodes * task.horizon)
            log.info("env step %d: distilled on %d demonstrations (loss %.4f), deterministic return %s",
                     run.env_steps, len(cloning), fit.train_loss[-1], [round(r, 1) for r in returns])
        return metrics

    def hand_over_to(name: str) -> None:
        if name == "actor" and policy.active != "actor" and cfg.handover_log_std is not None:
            reset_log_std(actor, cfg.handover_log_std)  # the clone's first turn to act (DAgger or PPO)
        policy.switch(name)
        collector.update_policy_weights_()

    with run:
        tick = run.elapsed  # the run's clock: each MB-MF phase's seconds, collection and updates together
        for batch in run.collect(collector, batch_end=schedule.batch_end):
            run.record(batch)
            phase, step = schedule.phase(run.env_steps - 1), run.env_steps
            metrics = {}
            if phase in ("random", "model_based"):
                if (planning_s := timed_planner.lap()) is not None:
                    metrics["time/planning_s"] = planning_s  # seconds per action in this batch
                transitions, rejected = drop_nonfinite(batch.select("observation", "action", "next"))
                metrics.update(fit_model(transitions), **{"data/rejected_transitions": rejected})
                cloning.add(transitions)  # what was played is demonstrated, random steps included
                cloning.perturb_actions(cfg.demo_action_noise)
                if cfg.pretrain_whitening:
                    moments.update(batch.get("observation").reshape(-1, observation_dim))
                if step == schedule.mb_end:  # the model-based phase is over: clone it, DAgger next
                    metrics.update(distill())
                    hand_over_to("initial" if cfg.dagger_actor == "initial" else "actor")
            elif phase == "dagger":
                with run.timed("relabelling") as relabel_time:  # the MPC's actions at the visited states: planning, but not acting
                    relabelled = batch.select("observation").reshape(-1)
                    relabelled.set("action", expert_actions(planner, relabelled.get("observation"),
                                                            chunk_size=cfg.relabel_chunk))
                metrics["time/relabel_s"] = relabel_time.seconds
                metrics["data/rejected_transitions"] = cloning.add(relabelled)  # without NaN states or expert actions
                if cfg.pretrain_whitening:
                    moments.update(relabelled.get("observation"))
                metrics.update(distill())
            else:
                with run.timed("policy_update"):
                    metrics.update(ppo.update(batch, step - schedule.ppo_start))  # leaves out steps that hold a NaN
                    # the next batch is whitened with every (finite) observation so far
                    moments.update_from(drop_nonfinite(batch, OBSERVATIONS)[0])
                    collector.update_policy_weights_()
            if step == schedule.ppo_start and phase != "ppo":  # pretraining done: PPO from the clone
                # with no gradient on it (cloning leaves none, PPO clears any), as a resume from this checkpoint has
                hand_over_to("actor")
            now = run.elapsed
            run.add_to_summary(f"{phase}_s", now - tick)  # collection + updates
            tick = now
            run.log(metrics)
            run.end_of_batch(state)  # checkpoint when due
        return run.close(collector, state)


configure, main = recipe_main(train, MBMFSettings, __file__)


if __name__ == "__main__":
    main()
