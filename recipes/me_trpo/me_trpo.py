"""ME-TRPO on any env with a horizon (an MBBL suite env, ``gym:<id>``, ``dmc:<domain>-<task>``, a registered name):
TRPO on rollouts imagined by a deterministic model ensemble.

Model-Ensemble Trust-Region Policy Optimization, Kurutach et al. 2018, https://arxiv.org/abs/1802.10592, as
mbbl-metrpo ran it for the benchmark. After uniform random paths, each outer iteration:

1. fit the 5 members on every real transition (MSE on whitened deltas, validated every 5 epochs, stopped
   after 20 epochs without improvement, the last weights kept);
2. reset the policy's log-std;
3. ``trpo_iterations`` TRPO steps, each on a fresh batch of imagined rollouts (the env's horizon, the true
   initial distribution, one random member per step for the whole batch, actions clipped for the model),
   with rllab's linear feature baseline and GAE;
4. collect ``onpolicy_paths`` real paths with the stochastic policy; their returns are the metric.

    python recipes/me_trpo/me_trpo.py env=Pendulum seed=0
    python recipes/me_trpo/me_trpo.py env=gym:Pendulum-v1

Off the suite, imagination uses the env's registered reward and termination, or, without a reward, the members'
reward head (fitted with the dynamics); rollouts start from observations of the env's own resets (a copy of it
seeded from the run's start stream). The env must have a horizon: real data comes in paths of it.

Logs ``train/episode_return`` (real paths), ``imagined/return``, ``train/kl``, ``model/*``,
``data/rejected_transitions`` and ``imagined/rejected_rollouts`` (real transitions and imagined rollouts with a
NaN or inf, never learned from) and ``time/model_fit_s``, ``time/imagination_s``, ``time/policy_update_s``
against env steps; writes ``run_dir/results.json``; checkpoints every ``checkpoint_every`` steps
(``resume=true`` continues; a larger ``total_steps`` extends a finished run as if it had been the budget).
"""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import ValueEstimators

from torchrl_mbrl.collectors import (
    MEMBER_MODES, EnvResetSampler, ImaginedCollector, InitialStateSampler, drop_nonfinite_rollouts,
)
from torchrl_mbrl.envs import get_task
from torchrl_mbrl.envs import ModelEnv
from torchrl_mbrl.finite import check_finite
from torchrl_mbrl.modules import EnsembleWorldModel, LinearFeatureBaseline, gaussian_actor, reset_log_std
from torchrl_mbrl.objectives import TRPOLoss
from torchrl_mbrl.recipe import EnsembleDynaSettings, options, recipe_main, setting
from torchrl_mbrl.recipe.footprint import Plan, run_batches, stored_rows
from torchrl_mbrl.record import Run, RunResults
from torchrl_mbrl.seeding import spawn_seeds
from torchrl_mbrl.suite import imagined_env  # registers the suite's names with get_task
from torchrl_mbrl.trainers import DynamicsTrainer, drop_nonfinite

log = logging.getLogger(__name__)


@dataclass
class METRPOSettings(EnsembleDynaSettings):
    """The keys of ``config.yaml``: their types, ranges and choices (the values are the YAML's); the policy's and
    TRPO's and the ensemble's are
    :class:`~torchrl_mbrl.recipe.EnsembleDynaSettings`."""

    random_paths: int = setting(ge=0)
    onpolicy_paths: int = setting(ge=1)
    eval_every: int = setting(ge=1)
    max_holdout: int = setting(ge=0)
    reset_log_std: bool = setting()
    trpo_iterations: int = setting(ge=1)
    imagined_horizon: int | None = setting(ge=1)  # None: the env's horizon
    imagined_steps: int = setting(ge=1)
    parallel_rollouts: int = setting(ge=1)
    member_mode: str = setting(choices=MEMBER_MODES)
    observation_clip: float | None = setting(gt=0)
    accept_ratio: float = setting(ge=0)
    baseline_reg: float = setting(ge=0)

    def relations(self):
        yield from super().relations()
        episode = get_task(self.env).horizon
        if episode is None:
            yield horizon_problem(self.env)
            return
        horizon = self.imagined_horizon or episode
        if self.imagined_steps < horizon:
            yield f"imagined_steps={self.imagined_steps}: at least one rollout of the horizon ({horizon} for {self.env})"
        if self.random_paths * episode >= self.total_steps:
            yield (f"random_paths={self.random_paths}: its {self.random_paths * episode} steps leave none of "
                   f"total_steps={self.total_steps} to the policy")
        paths = max(self.random_paths, self.onpolicy_paths)
        if self.buffer_size < paths * episode:  # else the first fit already misses part of its batch
            yield (f"buffer_size={self.buffer_size}: at least one batch of real data ({paths * episode} steps: "
                   f"{paths} paths of {episode})")


def horizon_problem(env: str) -> str:
    """The refusal of an env without a horizon: ME-TRPO collects and imagines whole paths of it."""
    return (f"env={env!r}: ME-TRPO collects real data in paths of the env's horizon, and this env has none "
            "(unbounded episodes); register it with horizon=... (torchrl_mbrl.envs.register_env) or pick another env")


def imagined_rollouts(imagined_steps: int, parallel_rollouts: int, horizon: int) -> int:
    """The rollouts per TRPO step as the original's vectorised sampler made them: rounds of
    ``min(parallel_rollouts, imagined_steps // horizon)`` rollouts until ``imagined_steps`` steps are done.

    Examples:
        >>> imagined_rollouts(50000, 100, 200), imagined_rollouts(50000, 100, 1000), imagined_rollouts(25000, 100, 50)
        (300, 50, 500)
    """
    width = max(1, min(parallel_rollouts, imagined_steps // horizon))
    return width * math.ceil(imagined_steps / (width * horizon))


# ---- the harness's view of this recipe: its name, its row in the paper, its schedule ----------------------------
DISPLAY_NAME = "ME-TRPO"
PAPER_KEY = "me_trpo"


def schedule(cfg: METRPOSettings, total_steps: int) -> Plan:
    """``random_paths`` random paths, then batches of ``onpolicy_paths`` paths; after every batch but the last, the
    ensemble refitted on every stored row and a policy phase."""
    horizon = get_task(cfg.env).horizon
    random_steps, fpb = cfg.random_paths * horizon, cfg.onpolicy_paths * horizon
    batches = run_batches(total_steps, random_steps, fpb)
    return Plan(random_steps + fpb, batches, acting_from=random_steps, skips_last_round=True,
                model_fit="per_minibatch_step", checkpoint_every=cfg.checkpoint_every,
                fit_rows=stored_rows(batches, lambda i, start, end: end - start, cfg.buffer_size, skip_last=True))


def train(cfg: METRPOSettings) -> RunResults:
    """One ME-TRPO run; ``cfg`` as :func:`configure` leaves it (env overrides merged, validated)."""
    task = get_task(cfg.env)
    horizon = task.horizon
    run = Run.from_config(
        {**cfg.to_dict(), "frames_per_batch": cfg.onpolicy_paths * horizon, "init_random_steps": cfg.random_paths * horizon},
        algorithm="me_trpo",
    )
    env_seed, model_seed, imagination_seed, start_seed = spawn_seeds(cfg.seed, 4)
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)

    env = task.make(seed=env_seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device)

    # the ensemble, refit on every real transition after each real batch; it learns the reward where the env has none
    model = EnsembleWorldModel(
        task.observation_dim, task.action_dim, num_members=cfg.num_members, hidden_sizes=tuple(cfg.hidden_sizes),
        activation=cfg.activation, propagation="random_model", learn_reward=task.reward is None,
    ).to(device)
    trainer = DynamicsTrainer(
        model, lr=cfg.model_lr, batch_size=cfg.model_batch_size, epochs=cfg.model_epochs,
        holdout_ratio=cfg.holdout_ratio, max_holdout=cfg.max_holdout, patience=cfg.patience, improvement_threshold=0.0,
        eval_every=cfg.eval_every, restore_best=cfg.restore_best, bootstrap=False, reset_optimizer=True,
        logger=run.logger, seed=model_seed,
    )
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=device))

    # the policy, its baseline and TRPO; GAE reads the baseline's values of the imagined steps
    actor = gaussian_actor(task.observation_dim, task.action_dim, hidden_sizes=tuple(cfg.policy_hidden_sizes),
                           activation=cfg.policy_activation, init_log_std=cfg.init_log_std).to(device)
    baseline = LinearFeatureBaseline(task.observation_dim, reg_coeff=cfg.baseline_reg).to(device)
    loss = TRPOLoss(actor, baseline, **options(cfg, TRPOLoss))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=cfg.gamma, lmbda=cfg.gae_lambda)

    # imagination: the env's reward (or the model's), no termination, starts from the true initial distribution
    if task.definition is not None:  # the suite's reward, termination and specs
        imagined = imagined_env(model, cfg.env, termination_handling="ignore", seed=imagination_seed, device=device)
        starts = InitialStateSampler(task.definition, seed=start_seed)
    else:  # the registered reward (None: the model's head) and termination, starts from the env's resets
        imagined = ModelEnv(model, reward=task.reward, termination=task.termination, env=env,
                            termination_handling="ignore", seed=imagination_seed, device=device)
        starts = EnvResetSampler(task.make(seed=start_seed, device=device))
    imagined_horizon = cfg.imagined_horizon or horizon
    source = ImaginedCollector(
        imagined, actor, num_rollouts=imagined_rollouts(cfg.imagined_steps, cfg.parallel_rollouts, imagined_horizon),
        horizon=imagined_horizon, start_sampler=starts, member_mode=cfg.member_mode,
        observation_clip=cfg.observation_clip, seed=imagination_seed,
        compile=cfg.compile_imagination,
    )

    def policy_phase() -> dict[str, float]:
        """``trpo_iterations`` TRPO steps, each on a fresh imagined batch."""
        kls, returns, imagination_s, update_s, rejected = [], [], 0.0, 0.0, 0
        for _ in range(cfg.trpo_iterations):  # sub-phases of the policy update
            with run.timed("imagination") as imagination:
                # a rollout the model made non-finite would make GAE, the baseline's fit and the step NaN
                batch, dropped = drop_nonfinite_rollouts(source.rollout(), phase="ME-TRPO policy phase", model=model)
            rejected += dropped
            imagination_s += imagination.seconds
            with run.timed("trpo_step") as step:
                batch.set(("next", "terminated"), batch.get(("next", "done")).clone())  # rllab: no bootstrap at path ends
                with torch.no_grad():
                    loss.value_estimator(batch)  # GAE on the baseline fitted to the previous batch
                stats = loss.update_actor(batch)
                baseline.fit(batch)  # on GAE's targets (advantage + baseline), as the original's sampler did
                # a NaN advantage would have the step rejected silently, freezing the policy: stop here instead
                check_finite("ME-TRPO TRPO step", advantage=batch.get("advantage"), actor=actor, baseline=baseline)
            update_s += step.seconds
            kls.append(float(stats["kl"]))
            returns.append(float(batch.get(("next", "reward")).sum(-2).mean()))
        return {"train/kl": sum(kls) / len(kls), "imagined/return": returns[-1], "imagined/rejected_rollouts": rejected,
                "time/imagination_s": imagination_s, "time/policy_update_s": update_s,
                "imagined/steps_per_s": cfg.trpo_iterations * source.frames_per_batch / max(imagination_s, 1e-9)}

    def learn() -> dict[str, float]:
        """Refit the ensemble on every real transition, then the policy phase."""
        with run.timed("model_fit") as fit_time:
            fit = trainer.fit(buffer)
        metrics = {"time/model_fit_s": fit_time.seconds, "model/epochs": fit.epochs,
                   "model/final_train_loss": fit.train_loss[-1]}
        if fit.val_mse:  # the last validation, mean over members
            metrics["model/val_mse"] = sum(fit.val_mse[-1]) / len(fit.val_mse[-1])
        with run.timed("policy_update"):  # the imagined rollouts included
            if cfg.reset_log_std:
                reset_log_std(actor, cfg.init_log_std)
            metrics.update(policy_phase())
            collector.update_policy_weights_()
        log.info("env step %d: model fit %.1f s (%d epochs), %d TRPO steps: imagination %.1f s, updates %.1f s, "
                 "imagined return %.1f", run.env_steps, metrics["time/model_fit_s"], fit.epochs,
                 cfg.trpo_iterations, metrics["time/imagination_s"], metrics["time/policy_update_s"],
                 metrics["imagined/return"])
        return metrics

    collector = Collector(env, run.time_actions(actor), frames_per_batch=run.collector_frames, total_frames=-1,
                          device=device, init_random_frames=run.random_steps)
    state = {"env": env, "actor": actor, "baseline": baseline, "model": model, "trainer": trainer, "buffer": buffer,
             "imagined": imagined, "source": source, "policy_phase_skipped": False}
    run.restore(state, collector)

    with run:
        if state["policy_phase_skipped"] and not run.done:  # a finished run extended: what its last batch skipped
            run.log(learn())
            state["policy_phase_skipped"] = False
        for batch in run.collect(collector):  # random paths, then on-policy paths after each policy phase
            run.record(batch)
            transitions, rejected = drop_nonfinite(batch)  # one NaN row would poison every refit
            buffer.extend(transitions)
            metrics = {"data/rejected_transitions": rejected}
            if run.done:  # no policy phase after the last real batch: nothing would use it, unless the run is extended
                state["policy_phase_skipped"] = True
            else:
                metrics.update(learn())
            run.log(metrics)
            run.end_of_batch(state)  # checkpoint when due
        return run.close(collector, state)


configure, main = recipe_main(train, METRPOSettings, __file__)


if __name__ == "__main__":
    main()
