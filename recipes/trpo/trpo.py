"""TRPO on any env (an MBBL suite env, ``gym:<id>``, ``dmc:<domain>-<task>``, a registered name): torchrl_mbrl's TRPOLoss (natural gradient, line search) with TorchRL's GAE.

Trust Region Policy Optimization, Schulman et al. 2015, https://arxiv.org/abs/1502.05477, as MBBL ran it.
Each batch of 2000 env steps: GAE advantages (no bootstrap at episode ends), one natural-gradient actor step
within ``max_kl``, then 20 full-batch Adam steps of the value network on the GAE targets. Both networks see
observations whitened with cumulative stats (updated after each batch). The Gaussian sample goes to the env
unclipped (the control cost sees the raw action); ``clip_actions=true`` clips it to the env's action bounds
first ([-1, 1] on the suite).

    python recipes/trpo/trpo.py env=CartPole seed=0 total_steps=200000

Logs ``train/episode_return`` (and ``train/kl``, ``train/surrogate_improvement``, ``train/loss_critic``,
``time/updates_per_s``, ``data/rejected_transitions``: steps left out of the update because they hold or depend
on a NaN) against env steps; writes ``run_dir/results.json``; checkpoints every
``checkpoint_every`` steps.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torchrl.collectors import Collector
from torchrl.envs import EnvBase
from torchrl.objectives import ValueEstimators

from torchrl_mbrl.envs import Task, clip_actions, get_task
from torchrl_mbrl.finite import check_finite
from torchrl_mbrl.modules import RunningMoments, gaussian_actor, value_network
from torchrl_mbrl.objectives import TRPOLoss
from torchrl_mbrl.recipe import OnPolicySettings, options, recipe_main, setting
from torchrl_mbrl.recipe.footprint import Plan, run_batches
from torchrl_mbrl.record import Run, RunResults
from torchrl_mbrl.suite import episode_budget_problems  # registers the suite's names with get_task
from torchrl_mbrl.trainers import drop_nonfinite, estimate_advantages


@dataclass
class TRPOSettings(OnPolicySettings):
    """The keys of ``config.yaml``: their types and ranges (the values are the YAML's); the shared ones are
    :class:`~torchrl_mbrl.recipe.OnPolicySettings`."""

    max_kl: float = setting(gt=0)
    damping: float = setting(ge=0)
    cg_iters: int = setting(ge=1)
    max_backtracks: int = setting(ge=1)
    value_minibatch_size: int | None = setting(ge=1)  # None: full batch

    def relations(self):
        yield from super().relations()
        yield from episode_budget_problems(self.env, self.total_steps)


# ---- the harness's view of this recipe: its name, its row in the paper, its schedule ----------------------------
DISPLAY_NAME = "TRPO"
PAPER_KEY = "trpo"


def schedule(cfg: TRPOSettings, total_steps: int) -> Plan:
    """Batches of ``frames_per_batch`` on-policy steps, the updates after each; a short run of two batches."""
    return Plan(2 * cfg.frames_per_batch, run_batches(total_steps, 0, cfg.frames_per_batch),
                checkpoint_every=cfg.checkpoint_every)


def make_env(task: Task, **kwargs) -> EnvBase:
    """The real env (``task.make``'s keywords): one function builds the training and the evaluation env."""
    return task.make(**kwargs)



def train(cfg: TRPOSettings) -> RunResults:
    run = Run.from_config(cfg.to_dict(), algorithm="trpo")
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)

    # env: raw Gaussian actions, as MBBL's (optionally clipped)
    task = get_task(cfg.env)
    env = make_env(task, seed=cfg.seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device)
    if cfg.clip_actions:  # to the spec's bounds; [-1, 1] (the suite's) as plain floats, as checkpoints hold them
        env = clip_actions(env)
    moments = RunningMoments(task.observation_dim).to(device)  # one whitener in front of both networks
    sizes = dict(hidden_sizes=tuple(cfg.hidden_sizes), activation=cfg.activation,
                 whitener=moments if cfg.observation_norm else None)
    actor = gaussian_actor(task.observation_dim, task.action_dim, init_log_std=cfg.init_log_std, **sizes).to(device)
    critic = value_network(task.observation_dim, **sizes).to(device)

    loss = TRPOLoss(actor, critic, **options(cfg, TRPOLoss))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=cfg.gamma, lmbda=cfg.gae_lambda)
    optim_critic = torch.optim.Adam(critic.parameters(), lr=cfg.value_lr, betas=(0.5, 0.99), eps=1e-4)  # MBBL's

    def update(batch) -> dict[str, torch.Tensor]:
        # GAE (MBBL: no value bootstrap at any episode end, time limits included), without the steps that hold or
        # depend on a NaN: their advantages and value targets would be NaN
        flat, rejected = estimate_advantages(loss, batch, bootstrap_truncated=cfg.bootstrap_truncated)
        if not flat.numel():
            return {"data/rejected_transitions": rejected}
        stats = loss.update_actor(flat)
        for _ in range(cfg.value_epochs):
            for idx in torch.randperm(flat.numel(), device=device).split(cfg.value_minibatch_size or flat.numel()):
                critic_loss = loss(flat[idx])["loss_critic"]
                optim_critic.zero_grad()
                critic_loss.backward()
                optim_critic.step()
        check_finite("TRPO update", actor=actor, critic=critic)  # fail here, not at the next action or checkpoint
        return {"train/kl": stats["kl"], "train/surrogate_improvement": stats["improvement"],
                "train/step_fraction": stats["step_fraction"], "train/loss_critic": critic_loss,
                "data/rejected_transitions": rejected}

    collector = Collector(env, run.time_actions(actor), frames_per_batch=run.collector_frames, total_frames=-1, device=device)
    state = {"actor": actor, "critic": critic, "optim_critic": optim_critic, "moments": moments, "env": env}
    run.restore(state, collector)

    with run:
        for batch in run.collect(collector):  # collect one on-policy batch
            run.record(batch)
            with run.timed("policy_update") as update_time:
                metrics = update(batch)  # GAE, one natural-gradient step, value epochs
                # the next batch is whitened with every (finite) observation so far
                moments.update_from(drop_nonfinite(batch, ["observation", ("next", "observation")])[0])
                collector.update_policy_weights_()
            run.log({**metrics, "time/updates_per_s": 1.0 / update_time.seconds})
            run.end_of_batch(state)  # checkpoint when due
        return run.close(collector, state)


configure, main = recipe_main(train, TRPOSettings, __file__)


if __name__ == "__main__":
    main()
