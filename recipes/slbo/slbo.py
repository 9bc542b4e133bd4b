"""SLBO on any env with a reward function and a horizon (an MBBL suite env, or a name registered with both): TRPO
on imagined rollouts of a model trained with a multi-step loss, in stages.

Stochastic Lower Bound Optimization, Luo et al. 2019, https://arxiv.org/abs/1807.03858, as mbbl-slbo ran it
for the benchmark. Each stage:

1. collect ``stage_steps`` real steps with the policy plus Ornstein-Uhlenbeck noise;
2. refresh the whitening (the model's inputs and deltas on every stored transition; the policy's and value's
   observations with the stage's samples, cumulatively);
3. ``inner_rounds`` times: ``model_steps`` Adam steps of the multi-step (2-step) model loss, then
   ``trpo_updates`` TRPO updates, each on ``imagined_steps`` imagined steps (``imagined_steps / horizon``
   rollouts of the env's horizon from the true initial distribution) with GAE on a value network that is
   fitted after each update;
4. evaluate the stochastic policy (no OU noise) on the real env: the metric.

    python recipes/slbo/slbo.py env=Pendulum seed=0

SLBO's multi-step loss fits the dynamics only, so imagination needs the env's reward: a ``gym:`` or ``dmc:`` env
(no reward function) is refused; register it with ``reward=`` and ``horizon=`` (``torchrl_mbrl.envs.register_env``).
Off the suite, imagined rollouts start from observations of the env's own resets.

Logs ``eval/episode_return``, ``train/episode_return`` (the noisy collection), ``imagined/return``,
``train/kl``, ``model/*``, ``data/rejected_transitions`` and ``imagined/rejected_rollouts`` (real transitions
and imagined rollouts with a NaN or inf, never learned from) and ``time/model_fit_s``, ``time/imagination_s``,
``time/policy_update_s`` against env steps; writes ``run_dir/results.json``; checkpoints every
``checkpoint_every`` steps.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import ValueEstimators

from torchrl_mbrl.collectors import EnvResetSampler, ImaginedCollector, InitialStateSampler, drop_nonfinite_rollouts
from torchrl_mbrl.envs import Task, get_task
from torchrl_mbrl.envs import ModelEnv
from torchrl_mbrl.finite import check_finite
from torchrl_mbrl.modules import (
    EnsembleWorldModel, OrnsteinUhlenbeckNoise, RunningMoments, gaussian_actor, value_network,
)
from torchrl_mbrl.modules.activations import ACTIVATIONS
from torchrl_mbrl.objectives import MultiStepDynamicsLoss, TRPOLoss
from torchrl_mbrl.recipe import DynaSettings, options, recipe_main, setting
from torchrl_mbrl.recipe.footprint import Plan, run_batches
from torchrl_mbrl.record import METRIC_STREAMS, Run, RunResults
from torchrl_mbrl.seeding import spawn_seeds
from torchrl_mbrl.suite import imagined_env  # registers the suite's names with get_task
from torchrl_mbrl.trainers import DynamicsTrainer, drop_nonfinite

log = logging.getLogger(__name__)


@dataclass
class SLBOSettings(DynaSettings):
    """The keys of ``config.yaml``: their types, ranges and choices (the values are the YAML's); the policy's and
    TRPO's are :class:`~torchrl_mbrl.recipe.DynaSettings`."""

    stage_steps: int = setting(ge=1)
    ou_theta: float = setting(ge=0)
    ou_sigma: float = setting(ge=0)
    buffer_size: int = setting(ge=1)
    hidden_sizes: list[int] = setting(ge=1)
    activation: str = setting(choices=ACTIVATIONS)
    multi_step: int = setting(ge=1)
    model_loss_error: str = setting(choices=("delta", "state"))
    model_loss_norm: str = setting(choices=("rms", "l2"))
    model_lr: float = setting(gt=0)
    model_weight_decay: float = setting(ge=0)
    model_grad_clip: float | None = setting(gt=0)
    model_batch_size: int = setting(ge=1)
    inner_rounds: int = setting(ge=1)
    model_steps: int = setting(ge=0)
    trpo_updates: int = setting(ge=0)
    imagined_steps: int = setting(ge=1)
    value_hidden_sizes: list[int] = setting(ge=1)
    value_lr: float = setting(gt=0)
    value_epochs: int = setting(ge=0)
    value_batch_size: int = setting(ge=1)
    entropy_coeff: float = setting(ge=0)
    eval_steps: int = setting(ge=0)
    metric_stream: str = setting(choices=METRIC_STREAMS)

    def relations(self):
        yield from super().relations()
        task = get_task(self.env)
        yield from task_problems(task)
        horizon = task.horizon
        if horizon is not None and self.imagined_steps < horizon:
            yield f"imagined_steps={self.imagined_steps}: at least one rollout of the horizon ({horizon} for {self.env})"
        if self.metric_stream == "eval" and self.eval_steps < (horizon or 1):
            yield f"eval_steps={self.eval_steps}: metric_stream=eval needs at least one episode ({horizon} steps)"
        if self.buffer_size < self.stage_steps:  # else the stage's first steps are gone before its first fit
            yield f"buffer_size={self.buffer_size}: at least one stage of real data (stage_steps={self.stage_steps})"
        first = min(self.stage_steps, self.total_steps)  # the first stage: the data of the first model fit
        if self.multi_step >= first:  # a window of k steps needs k + 1 transitions
            yield (f"multi_step={self.multi_step}: at most {first - 1}, as the first model fit has the {first} "
                   f"transitions of the first stage (stage_steps={self.stage_steps})")


def task_problems(task: Task):
    """SLBO's refusals of an env: one without a reward function (the multi-step loss learns no reward) or without
    a horizon (the imagined rollouts have its length)."""
    if task.reward is None:
        yield (f"env={task.name!r}: SLBO's multi-step model loss fits the dynamics only and cannot learn a reward, and "
               "this env has no reward function; register it with reward=reward(observation, action, next_observation) "
               "(torchrl_mbrl.envs.register_env), or run ME-TRPO or MB-MPO, which learn the reward")
    if task.horizon is None:
        yield (f"env={task.name!r}: SLBO imagines rollouts of the env's horizon, and this env has none (unbounded "
               "episodes); register it with horizon=... (torchrl_mbrl.envs.register_env)")


# ---- the harness's view of this recipe: its name, its row in the paper, its schedule ----------------------------
DISPLAY_NAME = "SLBO"
PAPER_KEY = "slbo"


def schedule(cfg: SLBOSettings, total_steps: int) -> Plan:
    """Stages of ``stage_steps`` real steps, each followed by model steps and TRPO updates (a fixed amount); a short
    run of one stage."""
    return Plan(cfg.stage_steps, run_batches(total_steps, 0, cfg.stage_steps), checkpoint_every=cfg.checkpoint_every)


def train(cfg: SLBOSettings) -> RunResults:
    """One SLBO run; ``cfg`` as :func:`configure` leaves it (validated)."""
    run = Run.from_config({**cfg.to_dict(), "frames_per_batch": cfg.stage_steps}, algorithm="slbo")
    env_seed, eval_seed, model_seed, imagination_seed, start_seed, noise_seed = spawn_seeds(cfg.seed, 6)
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)

    task = get_task(cfg.env)
    env = task.make(seed=env_seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device)
    eval_env = task.make(seed=eval_seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device)
    horizon = task.horizon

    # the model: one MLP, the multi-step loss on windows of the stored transitions, one optimiser throughout
    model = EnsembleWorldModel(
        task.observation_dim, task.action_dim, num_members=1, hidden_sizes=tuple(cfg.hidden_sizes),
        activation=cfg.activation, weight_decay=cfg.model_weight_decay,
    ).to(device)
    trainer = DynamicsTrainer(
        model, loss=MultiStepDynamicsLoss(model, error=cfg.model_loss_error, norm=cfg.model_loss_norm),
        lr=cfg.model_lr, batch_size=cfg.model_batch_size, holdout_ratio=0.0, bootstrap=False,
        grad_clip=cfg.model_grad_clip, slice_len=cfg.multi_step, refit_normalizers=False, logger=run.logger,
        seed=model_seed,
    )
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=device))

    # the policy and value function share one cumulative observation whitener
    moments = RunningMoments(task.observation_dim).to(device)
    actor = gaussian_actor(task.observation_dim, task.action_dim, hidden_sizes=tuple(cfg.policy_hidden_sizes),
                           activation=cfg.policy_activation, init_log_std=cfg.init_log_std, whitener=moments).to(device)
    critic = value_network(task.observation_dim, hidden_sizes=tuple(cfg.value_hidden_sizes), activation="tanh",
                           whitener=moments).to(device)
    loss = TRPOLoss(actor, critic, **options(cfg, TRPOLoss))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=cfg.gamma, lmbda=cfg.gae_lambda)
    optim_critic = torch.optim.Adam(critic.parameters(), lr=cfg.value_lr)
    noise = OrnsteinUhlenbeckNoise(task.action_dim, theta=cfg.ou_theta, sigma=cfg.ou_sigma, seed=noise_seed).to(device)

    if task.definition is not None:  # the suite's reward, termination and specs
        imagined = imagined_env(model, cfg.env, termination_handling="ignore", seed=imagination_seed, device=device)
        starts = InitialStateSampler(task.definition, seed=start_seed)
    else:  # the registered reward and termination, the real env's specs, starts from the env's resets
        imagined = ModelEnv(model, reward=task.reward, termination=task.termination, env=env,
                            termination_handling="ignore", seed=imagination_seed, device=device)
        starts = EnvResetSampler(task.make(seed=start_seed, device=device))
    source = ImaginedCollector(
        imagined, actor, num_rollouts=max(1, cfg.imagined_steps // horizon), horizon=horizon,
        start_sampler=starts, member_mode="model", seed=imagination_seed,
        compile=cfg.compile_imagination,
    )

    def fit_value(batch) -> torch.Tensor:
        """``value_epochs`` epochs of minibatch Adam on GAE's lambda-returns."""
        flat = batch.reshape(-1)
        target = flat.get("value_target").detach()
        value_loss = torch.zeros(())
        for _ in range(cfg.value_epochs):
            for idx in torch.randperm(flat.numel(), device=device).split(cfg.value_batch_size):
                value_loss = 0.5 * (critic(flat[idx].select("observation")).get("state_value") - target[idx]).pow(2).mean()
                optim_critic.zero_grad()
                value_loss.backward()
                optim_critic.step()
        return value_loss.detach()

    def policy_phase() -> dict[str, float]:
        """``inner_rounds`` x (model steps, TRPO updates on imagined batches)."""
        timing = {"time/model_fit_s": 0.0, "time/imagination_s": 0.0, "time/policy_update_s": 0.0}
        kls, returns, model_loss, value_loss, rejected = [], [], float("nan"), float("nan"), 0
        for _ in range(cfg.inner_rounds):
            if cfg.model_steps:
                with run.timed("model_fit") as fit_time:
                    model_loss = trainer.fit(buffer, steps=cfg.model_steps).train_loss[-1]
                timing["time/model_fit_s"] += fit_time.seconds
            for _ in range(cfg.trpo_updates):
                with run.timed("policy_update"):  # the imagined batch included, a sub-phase
                    with run.timed("imagination") as imagination:
                        # a rollout the model made non-finite would make the value net NaN for the rest of the run
                        batch, dropped = drop_nonfinite_rollouts(source.rollout(), phase="SLBO policy phase",
                                                                 model=model)
                    rejected += dropped
                    timing["time/imagination_s"] += imagination.seconds
                    with run.timed("trpo_step") as step:
                        with torch.no_grad():
                            loss.value_estimator(batch)  # bootstraps at the horizon (SLBO's timeouts)
                        stats = loss.update_actor(batch)
                        value_loss = float(fit_value(batch))
                        # a NaN value net makes every later advantage NaN and every TRPO step rejected: stop here
                        check_finite("SLBO TRPO update and value fit", advantage=batch.get("advantage"), actor=actor,
                                     critic=critic)
                    timing["time/policy_update_s"] += step.seconds
                kls.append(float(stats["kl"]))
                returns.append(float(batch.get(("next", "reward")).sum(-2).mean()))
        metrics = {**timing, "model/final_train_loss": model_loss, "train/loss_critic": value_loss,
                   "imagined/rejected_rollouts": rejected}
        if kls:
            metrics.update({"train/kl": sum(kls) / len(kls), "imagined/return": returns[-1]})
        return metrics

    collector = Collector(env, run.time_actions(TensorDictSequential(actor, noise)), frames_per_batch=run.collector_frames,
                          total_frames=-1, device=device)
    state = {"env": env, "eval_env": eval_env, "actor": actor, "critic": critic, "optim_critic": optim_critic,
             "moments": moments, "noise": noise, "model": model, "trainer": trainer, "buffer": buffer,
             "imagined": imagined, "source": source}
    run.restore(state, collector)

    with run:
        for batch in run.collect(collector):  # one stage's real steps, policy plus OU noise
            run.record(batch)
            transitions, rejected = drop_nonfinite(batch)  # one NaN row would poison every refit
            buffer.extend(transitions)  # in collection order: the multi-step loss trains on windows of it
            with run.timed("model_fit"):  # the model's whitening, refit once per stage
                stored = buffer[:]
                model.fit_normalizers(stored.get("observation"), stored.get("action"), stored.get(("next", "observation")))
            moments.update_from(batch)  # the policy's and value's whitening: cumulative over the stages
            metrics = {"data/rejected_transitions": rejected, **policy_phase()}
            collector.update_policy_weights_()
            run.log(metrics)
            log.info("env step %d: model %.1f s, imagination %.1f s, TRPO and value updates %.1f s, imagined return %.1f",
                     run.env_steps, metrics["time/model_fit_s"], metrics["time/imagination_s"],
                     metrics["time/policy_update_s"], metrics.get("imagined/return", float("nan")))
            if cfg.eval_steps:
                run.evaluate(actor, eval_env, steps=cfg.eval_steps, deterministic=False)  # SLBO: the sampled policy
            run.end_of_batch(state)  # checkpoint when due
        return run.close(collector, state)


configure, main = recipe_main(train, SLBOSettings, __file__)


if __name__ == "__main__":
    main()
