"""MB-MPO on any env with a horizon (an MBBL suite env, ``gym:<id>``, ``dmc:<domain>-<task>``, a registered name): a
policy meta-learned (MAML, TRPO outer step) to adapt to any ensemble member.

Model-Based Meta-Policy-Optimization, Clavera et al. 2018, https://arxiv.org/abs/1809.05214, with the
settings MBBL tuned. Each task is an ensemble member (``tasks // num_members`` tasks per member). After
uniform random steps, each iteration:

1. collect one real path per task, each with that task's adapted policy (``TaskCyclingPolicy``); their
   returns are the metric;
2. fit the members on every stored transition;
3. ``maml_steps`` times: imagine ``rollouts_per_task`` rollouts per task with the meta-policy on the task's
   member, adapt each task by one policy-gradient step, imagine the same number with each adapted policy,
   and take one outer TRPO step on the post-update surrogate through the inner step
   (:class:`~torchrl_mbrl.objectives.MAMLTRPOLoss`). Advantages: GAE on a linear feature baseline refit on
   the same rollouts, per task.

    python recipes/mb_mpo/mb_mpo.py env=Pendulum seed=0
    python recipes/mb_mpo/mb_mpo.py env=gym:Pendulum-v1

Off the suite, imagination uses the env's registered reward and termination (rows masked after it where the env
may end early), or, without a reward, the members' reward head (fitted with the dynamics); rollouts start from
observations of the env's own resets. The env must have a horizon: each task's real path is one episode of it.

Logs ``train/episode_return``, ``imagined/pre_return``, ``imagined/post_return``, ``train/kl``, ``model/*``,
``data/rejected_transitions`` and ``imagined/rejected_rollouts`` (real transitions and imagined rollouts with a
NaN or inf, never learned from; every task keeps as many rollouts as the task with the fewest finite ones) and
``time/model_fit_s``, ``time/imagination_s``, ``time/adaptation_s``, ``time/outer_step_s`` against env steps;
writes ``run_dir/results.json``; checkpoints every ``checkpoint_every`` steps (a larger ``total_steps`` extends a
finished run as if it had been the budget).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import InitTracker
from torchrl.objectives.value.functional import generalized_advantage_estimate, reward2go

from torchrl_mbrl.collectors import EnvResetSampler, ImaginedCollector, InitialStateSampler, drop_nonfinite_rollouts
from torchrl_mbrl.envs import ModelEnv, get_task, with_transforms
from torchrl_mbrl.finite import check_finite
from torchrl_mbrl.modules import EnsembleWorldModel, LinearFeatureBaseline, TaskCyclingPolicy, gaussian_actor
from torchrl_mbrl.objectives import MAMLTRPOLoss
from torchrl_mbrl.recipe import EnsembleDynaSettings, options, recipe_main, setting
from torchrl_mbrl.recipe.footprint import Plan, run_batches, stored_rows
from torchrl_mbrl.record import Run, RunResults
from torchrl_mbrl.seeding import spawn_seeds
from torchrl_mbrl.suite import imagined_env  # registers the suite's names with get_task
from torchrl_mbrl.trainers import DynamicsTrainer, drop_nonfinite

log = logging.getLogger(__name__)


@dataclass
class MBMPOSettings(EnsembleDynaSettings):
    """The keys of ``config.yaml``: their types, ranges and choices (the values are the YAML's); the policy's and
    TRPO's and the ensemble's are
    :class:`~torchrl_mbrl.recipe.EnsembleDynaSettings`."""

    init_random_steps: int = setting(ge=0)
    tasks: int = setting(ge=1)
    maml_steps: int = setting(ge=1)
    rollouts_per_task: int = setting(ge=1)
    imagined_horizon: int | None = setting(ge=1)  # None: the env's horizon
    observation_clip: float | None = setting(gt=0)
    inner_lr: float = setting(ge=0)
    first_order: bool = setting()
    baseline_reg: float = setting(ge=0)
    backtrack_ratio: float = setting(gt=0, lt=1)

    def relations(self):
        yield from super().relations()
        if self.tasks % self.num_members:
            yield f"tasks={self.tasks}: a multiple of num_members={self.num_members} (each member takes tasks // members tasks)"
        if self.init_random_steps >= self.total_steps:
            yield (f"init_random_steps={self.init_random_steps}: below total_steps={self.total_steps}, or the run "
                   "only acts at random")
        horizon = get_task(self.env).horizon
        if horizon is None:
            yield (f"env={self.env!r}: MB-MPO collects one real path of the env's horizon per task, and this env has "
                   "none (unbounded episodes); register it with horizon=... (torchrl_mbrl.envs.register_env)")
        else:
            batch = max(self.init_random_steps, self.tasks * horizon)
            if self.buffer_size < batch:  # else the first fit already misses part of its batch
                yield (f"buffer_size={self.buffer_size}: at least one batch of real data ({batch} steps: the larger of "
                       f"init_random_steps and tasks x the env's horizon)")


def task_advantages(batch, baseline: LinearFeatureBaseline, tasks: int, *, gamma: float, lmbda: float, reg: float):
    """GAE advantages of imagined rollouts whose rows are ``tasks`` contiguous groups, each task's linear
    feature baseline refit on that task's own discounted returns first (the original sampler's order), all
    tasks solved at once. Written to ``advantage``; paths end at the horizon with no bootstrap (rllab)."""
    reward = batch.get(("next", "reward"))  # (N, H, 1)
    done = batch.get(("next", "done"))
    returns = reward2go(reward, done, gamma, time_dim=-2)
    phi = baseline.features(batch.get("observation"), batch.get("step_count"))  # (N, H, F)
    n, horizon, width = phi.shape
    grouped = phi.reshape(tasks, -1, width)
    coefficients = LinearFeatureBaseline.solve(grouped, returns.reshape(tasks, -1, 1), reg)  # (K, F, 1)
    value = (grouped.double() @ coefficients).float().reshape(n, horizon, 1)
    next_value = torch.cat([value[:, 1:], torch.zeros_like(value[:, :1])], 1)
    advantage, _ = generalized_advantage_estimate(gamma, lmbda, value, next_value, reward, done, done, time_dim=-2)
    batch.set("advantage", advantage.squeeze(-1))
    return batch


# ---- the harness's view of this recipe: its name, its row in the paper, its schedule ----------------------------
DISPLAY_NAME = "MB-MPO"
PAPER_KEY = "mb_mpo"


def schedule(cfg: MBMPOSettings, total_steps: int) -> Plan:
    """The random phase, then batches of one path per task; after every batch but the last, the ensemble refitted
    on every stored row and a meta-policy phase."""
    random_steps, fpb = cfg.init_random_steps, cfg.tasks * get_task(cfg.env).horizon
    batches = run_batches(total_steps, random_steps, fpb)
    return Plan(random_steps + fpb, batches, acting_from=random_steps, skips_last_round=True,
                model_fit="per_minibatch_step", checkpoint_every=cfg.checkpoint_every,
                fit_rows=stored_rows(batches, lambda i, start, end: end - start, cfg.buffer_size, skip_last=True))


def train(cfg: MBMPOSettings) -> RunResults:
    """One MB-MPO run; ``cfg`` as :func:`configure` leaves it (validated)."""
    task = get_task(cfg.env)
    run = Run.from_config({**cfg.to_dict(), "frames_per_batch": cfg.tasks * task.horizon}, algorithm="mb_mpo")
    env_seed, model_seed, imagination_seed, start_seed = spawn_seeds(cfg.seed, 4)
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)

    # the real env; InitTracker marks the episode starts at which the policy moves to the next task
    env = with_transforms(task.make(seed=env_seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise,
                                    device=device), InitTracker())

    model = EnsembleWorldModel(
        task.observation_dim, task.action_dim, num_members=cfg.num_members, hidden_sizes=tuple(cfg.hidden_sizes),
        activation=cfg.activation, propagation="fixed_model", learn_reward=task.reward is None,  # no reward: learn it
    ).to(device)
    trainer = DynamicsTrainer(
        model, lr=cfg.model_lr, batch_size=cfg.model_batch_size, epochs=cfg.model_epochs, holdout_ratio=cfg.holdout_ratio,
        patience=cfg.patience, improvement_threshold=0.0, restore_best=cfg.restore_best, bootstrap=False,
        logger=run.logger, seed=model_seed,
    )
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=device))

    actor = gaussian_actor(task.observation_dim, task.action_dim, hidden_sizes=tuple(cfg.policy_hidden_sizes),
                           activation=cfg.policy_activation, init_log_std=cfg.init_log_std).to(device)
    behaviour = TaskCyclingPolicy(actor)  # task k's adapted parameters for the k-th real path of a batch
    loss = MAMLTRPOLoss(actor, **options(cfg, MAMLTRPOLoss))
    baseline = LinearFeatureBaseline(task.observation_dim, reg_coeff=cfg.baseline_reg)

    # imagination: rollouts_per_task rows per task, each task on its member for the whole rollout
    horizon = cfg.imagined_horizon or task.horizon
    if task.definition is not None:  # the suite's reward, termination and specs
        imagined = imagined_env(model, cfg.env, termination_handling="mask" if task.early_termination else "ignore",
                                seed=imagination_seed, device=device)
        starts = InitialStateSampler(task.definition, seed=start_seed)
    else:  # the registered reward (None: the model's head) and termination, starts from the env's resets
        masked = task.early_termination and task.termination is not None
        imagined = ModelEnv(model, reward=task.reward, termination=task.termination, env=env,
                            termination_handling="mask" if masked else "ignore", seed=imagination_seed, device=device)
        starts = EnvResetSampler(task.make(seed=start_seed, device=device))
    source = ImaginedCollector(
        imagined, actor, num_rollouts=cfg.tasks * cfg.rollouts_per_task, horizon=horizon,
        start_sampler=starts, clip_actions=False,
        observation_clip=cfg.observation_clip, seed=imagination_seed,
        compile=cfg.compile_imagination,
    )
    task_of_row = torch.arange(cfg.tasks, device=device).repeat_interleave(cfg.rollouts_per_task)
    members = task_of_row // (cfg.tasks // cfg.num_members)  # tasks 0..t-1 on member 0, the next t on member 1, ...

    def advantages(batch):
        return task_advantages(batch, baseline, cfg.tasks, gamma=cfg.gamma, lmbda=cfg.gae_lambda, reg=cfg.baseline_reg)

    def by_task(batch):
        return batch.reshape(cfg.tasks, -1, horizon)

    def imagine(phase: str, **kwargs):
        """Rollouts on each task's member with their advantages, less those the model made non-finite (as many
        dropped from every task, so that the tasks stay equal in size)."""
        batch, dropped = drop_nonfinite_rollouts(source.rollout(members=members, **kwargs), phase=phase, model=model,
                                                 groups=cfg.tasks, group_name="task")
        return advantages(batch), dropped

    def meta_phase() -> dict[str, float]:
        """``maml_steps`` MAML-TRPO steps; leaves the adapted policies of the last step to the collector."""
        timing = {"time/imagination_s": 0.0, "time/adaptation_s": 0.0, "time/outer_step_s": 0.0}
        kls, pre_returns, post_returns, rejected = [], [], [], 0
        adapted = None
        for _ in range(cfg.maml_steps):  # sub-phases of the policy update
            with run.timed("imagination") as block:
                pre, dropped = imagine("MB-MPO pre-adaptation imagination")  # the meta-policy on each task's member
            timing["time/imagination_s"] += block.seconds
            with run.timed("adaptation") as block:
                adapted = loss.adapt(by_task(pre))  # one policy-gradient step per task
            timing["time/adaptation_s"] += block.seconds
            with run.timed("imagination") as block:
                post, dropped_post = imagine("MB-MPO post-adaptation imagination", task_params=adapted)
            rejected += dropped + dropped_post
            timing["time/imagination_s"] += block.seconds
            with run.timed("outer_step") as block:
                stats = loss.update(by_task(pre), by_task(post))  # the outer step, through the inner one
                check_finite("MB-MPO meta step", pre_advantage=pre.get("advantage"),
                             post_advantage=post.get("advantage"), actor=actor, adapted=adapted)
            timing["time/outer_step_s"] += block.seconds
            kls.append(float(stats["kl"]))
            pre_returns.append(float(pre.get(("next", "reward")).sum(-2).mean()))
            post_returns.append(float(post.get(("next", "reward")).sum(-2).mean()))
        # the real paths come from the last step's adapted policies, computed before its outer step (the original)
        behaviour.set_task_params(adapted)
        return {**timing, "train/kl": sum(kls) / len(kls), "imagined/pre_return": pre_returns[-1],
                "imagined/post_return": post_returns[-1], "imagined/rejected_rollouts": rejected}

    def learn() -> dict[str, float]:
        """Refit the members on every stored transition, then meta-train."""
        with run.timed("model_fit") as fit_time:
            fit = trainer.fit(buffer)
        metrics = {"time/model_fit_s": fit_time.seconds, "model/epochs": fit.epochs,
                   "model/final_train_loss": fit.train_loss[-1]}
        with run.timed("policy_update"):  # imagined rollouts, adaptation and outer steps
            metrics.update(meta_phase())
        log.info("env step %d: model fit %.1f s (%d epochs), %d MAML steps: imagination %.1f s, adaptation "
                 "%.1f s, outer steps %.1f s; imagined return %.1f before adaptation, %.1f after",
                 run.env_steps, metrics["time/model_fit_s"], fit.epochs, cfg.maml_steps,
                 metrics["time/imagination_s"], metrics["time/adaptation_s"], metrics["time/outer_step_s"],
                 metrics["imagined/pre_return"], metrics["imagined/post_return"])
        return metrics

    collector = Collector(env, run.time_actions(behaviour), frames_per_batch=run.collector_frames, total_frames=-1,
                          device=device, init_random_frames=run.random_steps)
    state = {"env": env, "actor": actor, "behaviour": behaviour, "model": model, "trainer": trainer,
             "buffer": buffer, "imagined": imagined, "source": source, "meta_phase_skipped": False}
    run.restore(state, collector)

    with run:
        if state["meta_phase_skipped"] and not run.done:  # a finished run extended: what its last batch skipped
            run.log(learn())
            state["meta_phase_skipped"] = False
        for batch in run.collect(collector):  # random steps, then one path per task with its adapted policy
            run.record(batch)
            transitions, rejected = drop_nonfinite(batch)  # one NaN row would poison every refit
            buffer.extend(transitions)
            metrics = {"data/rejected_transitions": rejected}
            if run.done:  # no meta-training after the last real batch: nothing would use it, unless the run is extended
                state["meta_phase_skipped"] = True
            else:
                metrics.update(learn())
            run.log(metrics)
            run.end_of_batch(state)  # checkpoint when due
        return run.close(collector, state)


configure, main = recipe_main(train, MBMPOSettings, __file__)


if __name__ == "__main__":
    main()
