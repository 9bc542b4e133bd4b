"""TRPO on the MBBL suite: torchrl_mbrl's TRPOLoss (natural gradient, line search) with TorchRL's GAE.

Trust Region Policy Optimization, Schulman et al. 2015, https://arxiv.org/abs/1502.05477. Each batch of
2000 env steps: GAE advantages, one natural-gradient actor step within ``max_kl``, then the value
network regressed on the GAE targets. Actions are clipped to [-1, 1] on their way into the env.

    python recipes/trpo/trpo.py env=CartPole seed=0 total_steps=200000

Logs ``train/episode_return`` (and ``train/kl``, ``train/surrogate_improvement``, ``train/loss_critic``,
``time/updates_per_s``) against env steps; writes ``run_dir/results.json``; checkpoints every
``checkpoint_every`` steps.
"""
from __future__ import annotations

import time

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.collectors import Collector
from torchrl.envs import ClipTransform, TransformedEnv
from torchrl.objectives import ValueEstimators

from torchrl_mbrl.suite import env_spec, make_env
from torchrl_mbrl.modules import gaussian_actor, value_network
from torchrl_mbrl.objectives import TRPOLoss
from torchrl_mbrl.record import Run, RunResults


def train(cfg: DictConfig) -> RunResults:
    run = Run.from_config(OmegaConf.to_container(cfg, resolve=True), algorithm="trpo")
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)

    env = make_env(cfg.env, seed=cfg.seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device)
    env = TransformedEnv(env, ClipTransform(in_keys_inv=["action"], out_keys_inv=["action"], low=-1.0, high=1.0))
    spec = env_spec(cfg.env)
    sizes = dict(hidden_sizes=tuple(cfg.hidden_sizes), activation=cfg.activation)
    actor = gaussian_actor(spec.observation_dim, spec.action_dim, init_log_std=cfg.init_log_std, **sizes).to(device)
    critic = value_network(spec.observation_dim, **sizes).to(device)

    loss = TRPOLoss(
        actor, critic, max_kl=cfg.max_kl, damping=cfg.damping, cg_iters=cfg.cg_iters,
        max_backtracks=cfg.max_backtracks, entropy_coeff=cfg.entropy_coeff,
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=cfg.gamma, lmbda=cfg.gae_lambda)
    optim_critic = torch.optim.Adam(critic.parameters(), lr=cfg.value_lr)

    def update(batch) -> dict[str, torch.Tensor]:
        with torch.no_grad():
            loss.value_estimator(batch)
        flat = batch.reshape(-1)
        stats = loss.update_actor(flat)
        for _ in range(cfg.value_epochs):
            for idx in torch.randperm(flat.numel(), device=device).split(cfg.value_minibatch_size):
                critic_loss = loss(flat[idx])["loss_critic"]
                optim_critic.zero_grad()
                critic_loss.backward()
                optim_critic.step()
        return {"train/kl": stats["kl"], "train/surrogate_improvement": stats["improvement"],
                "train/step_fraction": stats["step_fraction"], "train/loss_critic": critic_loss}

    collector = Collector(env, run.time_actions(actor), frames_per_batch=cfg.frames_per_batch, total_frames=-1, device=device)
    state = {"actor": actor, "critic": critic, "optim_critic": optim_critic, "env": env}
    run.restore(state, collector)

    with run:
        for batch in run.collect(collector):  # collect one on-policy batch
            run.record(batch)
            start = time.perf_counter()
            metrics = update(batch)  # GAE, one natural-gradient step, value epochs
            collector.update_policy_weights_()
            run.log({**metrics, "time/updates_per_s": 1.0 / (time.perf_counter() - start)})
            run.end_of_batch(state)  # checkpoint when due
        return run.close(collector, state)


@hydra.main(config_path=".", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    train(cfg)


if __name__ == "__main__":
    main()
