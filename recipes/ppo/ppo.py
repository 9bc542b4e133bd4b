"""PPO on any env (an MBBL suite env, ``gym:<id>``, ``dmc:<domain>-<task>``, a registered name): TorchRL's ClipPPOLoss and GAE with the Collector.

Proximal Policy Optimization, Schulman et al. 2017, https://arxiv.org/abs/1707.06347, as MBBL ran it: 64x64
tanh networks on whitened observations (cumulative stats, updated after each batch), 2000 steps per batch,
clip 0.1, 20 epochs of 10 minibatches (the policy steps in the first 10, the value net in all 20, each with
its own Adam), a linearly decaying policy learning rate, no gradient clipping, no bootstrap at episode ends.
The Gaussian sample goes to the env unclipped (the simulator bounds what it must; the control cost sees the
raw action); ``clip_actions=true`` clips it to the env's action bounds
first ([-1, 1] on the suite).

    python recipes/ppo/ppo.py env=CartPole seed=0 total_steps=200000

Logs ``train/episode_return`` (and ``train/loss_*``, ``train/lr``, ``time/updates_per_s``, and
``data/rejected_transitions``: steps left out of the update because they hold or depend on a NaN) against env steps;
writes ``run_dir/results.json``; checkpoints every ``checkpoint_every`` steps.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torchrl.collectors import Collector
from torchrl.envs import EnvBase

from torchrl_mbrl.envs import Task, clip_actions, get_task
from torchrl_mbrl.modules import RunningMoments, gaussian_actor, value_network
from torchrl_mbrl.recipe import ClipPPOSettings, options, recipe_main
from torchrl_mbrl.recipe.footprint import Plan, run_batches
from torchrl_mbrl.record import Run, RunResults
from torchrl_mbrl.suite import episode_budget_problems  # registers the suite's names with get_task
from torchrl_mbrl.trainers import PPOUpdater, drop_nonfinite


@dataclass
class PPOSettings(ClipPPOSettings):
    """The keys of ``config.yaml``: their types and ranges (the values are the YAML's); the shared ones are
    :class:`~torchrl_mbrl.recipe.ClipPPOSettings`."""


    def relations(self):
        yield from super().relations()
        yield from episode_budget_problems(self.env, self.total_steps)


# ---- the harness's view of this recipe: its name, its row in the paper, its schedule ----------------------------
DISPLAY_NAME = "PPO"
PAPER_KEY = "ppo"


def schedule(cfg: PPOSettings, total_steps: int) -> Plan:
    """Batches of ``frames_per_batch`` on-policy steps, the updates after each; a short run of two batches."""
    return Plan(2 * cfg.frames_per_batch, run_batches(total_steps, 0, cfg.frames_per_batch),
                checkpoint_every=cfg.checkpoint_every)


def make_env(task: Task, **kwargs) -> EnvBase:
    """The real env (``task.make``'s keywords): one function builds the training and the evaluation env."""
    return task.make(**kwargs)



def train(cfg: PPOSettings) -> RunResults:
    run = Run.from_config(cfg.to_dict(), algorithm="ppo")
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
    # ClipPPOLoss and GAE, one Adam each for the policy (decaying lr) and the value net (MBBL's betas)
    ppo = PPOUpdater(actor, critic, **options(cfg, PPOUpdater))

    collector = Collector(env, run.time_actions(actor), frames_per_batch=run.collector_frames, total_frames=-1, device=device)
    state = {"actor": actor, "critic": critic, "ppo": ppo, "moments": moments, "env": env}
    run.restore(state, collector)

    with run:
        for batch in run.collect(collector):  # collect one on-policy batch
            run.record(batch)
            with run.timed("policy_update"):
                # GAE, then clipped-surrogate and value epochs over minibatches; steps that hold a NaN are left out
                metrics = ppo.update(batch, run.env_steps)
                # the next batch is whitened with every (finite) observation so far
                moments.update_from(drop_nonfinite(batch, ["observation", ("next", "observation")])[0])
                collector.update_policy_weights_()
            run.log(metrics)
            run.end_of_batch(state)  # checkpoint when due
        return run.close(collector, state)


configure, main = recipe_main(train, PPOSettings, __file__)


if __name__ == "__main__":
    main()
