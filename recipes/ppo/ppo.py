"""PPO on the MBBL suite: TorchRL's ClipPPOLoss and GAE with the Collector.

Proximal Policy Optimization, Schulman et al. 2017, https://arxiv.org/abs/1707.06347, as MBBL ran it: 64x64
tanh networks on whitened observations (cumulative stats, updated after each batch), 2000 steps per batch,
clip 0.1, 20 epochs of 10 minibatches (the policy steps in the first 10, the value net in all 20, each with
its own Adam), a linearly decaying policy learning rate, no gradient clipping, no bootstrap at episode ends.
The Gaussian sample goes to the env unclipped (the simulator bounds what it must; the control cost sees the
raw action); ``clip_actions=true`` clips it to [-1, 1] first.

    python recipes/ppo/ppo.py env=CartPole seed=0 total_steps=200000

Logs ``train/episode_return`` (and ``train/loss_*``, ``train/lr``, ``time/updates_per_s``) against env steps;
writes ``run_dir/results.json``; checkpoints every ``checkpoint_every`` steps.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import hydra
import torch
from omegaconf import DictConfig
from torchrl.collectors import Collector
from torchrl.envs import ClipTransform, TransformedEnv
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from torchrl_mbrl.modules import RunningMoments, gaussian_actor, value_network
from torchrl_mbrl.record import OnPolicySettings, Run, RunResults, check_config, exit_on_config_error, setting
from torchrl_mbrl.suite import ENV_NAMES, env_spec, make_env


@dataclass
class PPOSettings(OnPolicySettings):
    """The keys of ``config.yaml``: their types and ranges (the values are the YAML's); the shared ones are
    :class:`~torchrl_mbrl.record.OnPolicySettings`."""

    env: str = setting(choices=ENV_NAMES)
    clip_epsilon: float = setting(gt=0)
    lr: float = setting(gt=0)
    lr_decay_steps: int | None = setting(ge=1)
    epochs: int = setting(ge=1)
    num_minibatches: int = setting(ge=1)
    max_grad_norm: float | None = setting(gt=0)


def train(cfg: PPOSettings) -> RunResults:
    run = Run.from_config(cfg.to_dict(), algorithm="ppo")
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)

    # env: raw Gaussian actions, as MBBL's (optionally clipped)
    env = make_env(cfg.env, seed=cfg.seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device)
    if cfg.clip_actions:
        env = TransformedEnv(env, ClipTransform(in_keys_inv=["action"], out_keys_inv=["action"], low=-1.0, high=1.0))
    spec = env_spec(cfg.env)
    moments = RunningMoments(spec.observation_dim).to(device)  # one whitener in front of both networks
    sizes = dict(hidden_sizes=tuple(cfg.hidden_sizes), activation=cfg.activation,
                 whitener=moments if cfg.observation_norm else None)
    actor = gaussian_actor(spec.observation_dim, spec.action_dim, init_log_std=cfg.init_log_std, **sizes).to(device)
    critic = value_network(spec.observation_dim, **sizes).to(device)

    # loss, and one Adam each for the policy (decaying lr) and the value net (MBBL's betas)
    loss = ClipPPOLoss(
        actor, critic, clip_epsilon=cfg.clip_epsilon, entropy_bonus=cfg.entropy_coeff > 0,
        entropy_coeff=cfg.entropy_coeff, loss_critic_type="l2", normalize_advantage=True,
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=cfg.gamma, lmbda=cfg.gae_lambda)
    optim_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=cfg.lr)
    optim_critic = torch.optim.Adam(loss.critic_network_params.values(True, True), lr=cfg.value_lr, betas=(0.5, 0.99),
                                    eps=1e-4)

    def update(batch, steps_so_far: int) -> dict[str, torch.Tensor]:
        lr = cfg.lr * max(1.0 - steps_so_far / cfg.lr_decay_steps, 0.0) if cfg.lr_decay_steps else cfg.lr
        for group in optim_actor.param_groups:
            group["lr"] = lr
        if not cfg.bootstrap_truncated:  # MBBL: no value bootstrap at any episode end, time limits included
            batch.set(("next", "terminated"), batch.get(("next", "done")).clone())
        with torch.no_grad():
            loss.value_estimator(batch)
        flat = batch.reshape(-1)
        for epoch in range(max(cfg.epochs, cfg.value_epochs)):
            for idx in torch.randperm(flat.numel(), device=device).chunk(cfg.num_minibatches):
                out = loss(flat[idx])
                (out["loss_objective"] + out["loss_critic"] + out.get("loss_entropy", 0.0)).backward()
                if cfg.max_grad_norm is not None:
                    torch.nn.utils.clip_grad_norm_(loss.parameters(), cfg.max_grad_norm)
                for optim, epochs in ((optim_actor, cfg.epochs), (optim_critic, cfg.value_epochs)):
                    if epoch < epochs:  # the policy's epochs end first; the value net goes on
                        optim.step()
                    optim.zero_grad()
        return {"train/loss_objective": out["loss_objective"], "train/loss_critic": out["loss_critic"], "train/lr": lr}

    collector = Collector(env, run.time_actions(actor), frames_per_batch=run.collector_frames, total_frames=-1, device=device)
    state = {"actor": actor, "critic": critic, "optim_actor": optim_actor, "optim_critic": optim_critic,
             "moments": moments, "env": env}
    run.restore(state, collector)

    with run:
        for batch in run.collect(collector):  # collect one on-policy batch
            run.record(batch)
            start = time.perf_counter()
            metrics = update(batch, run.env_steps)  # GAE, then clipped-surrogate and value epochs over minibatches
            moments.update_from(batch)  # the next batch is whitened with every observation so far
            collector.update_policy_weights_()
            n_updates = max(cfg.epochs, cfg.value_epochs) * cfg.num_minibatches
            run.log({**metrics, "time/updates_per_s": n_updates / (time.perf_counter() - start)})
            run.end_of_batch(state)  # checkpoint when due
        return run.close(collector, state)


def configure(cfg: DictConfig, command_line: list[str] = ()) -> PPOSettings:
    """The composed config, validated: every key's type, range and choices (one message per bad key)."""
    return check_config(cfg, PPOSettings, name="ppo")


@hydra.main(config_path=".", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    with exit_on_config_error():  # bad settings: one line per key, exit status 2
        train(configure(cfg))


if __name__ == "__main__":
    main()
