"""PPO on the MBBL suite: TorchRL's ClipPPOLoss and GAE with the Collector.

Proximal Policy Optimization, Schulman et al. 2017, https://arxiv.org/abs/1707.06347, with the settings
MBBL ran (64x64 tanh, 2000 steps per batch, clip 0.1). Actions are clipped to [-1, 1] on their way into the
env; the policy's log-probabilities are of the unclipped Gaussian sample.

    python recipes/ppo/ppo.py env=CartPole seed=0 total_steps=200000

Logs ``train/episode_return`` (and ``train/loss_*``, ``time/updates_per_s``) against env steps; writes
``run_dir/results.json``; checkpoints every ``checkpoint_every`` steps.
"""
from __future__ import annotations

import time

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.collectors import Collector
from torchrl.envs import ClipTransform, TransformedEnv
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from torchrl_mbrl.suite import env_spec, make_env
from torchrl_mbrl.modules import gaussian_actor, value_network
from torchrl_mbrl.record import Run, RunResults


def train(cfg: DictConfig) -> RunResults:
    run = Run.from_config(OmegaConf.to_container(cfg, resolve=True), algorithm="ppo")
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)

    env = make_env(cfg.env, seed=cfg.seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device)
    env = TransformedEnv(env, ClipTransform(in_keys_inv=["action"], out_keys_inv=["action"], low=-1.0, high=1.0))
    spec = env_spec(cfg.env)
    sizes = dict(hidden_sizes=tuple(cfg.hidden_sizes), activation=cfg.activation)
    actor = gaussian_actor(spec.observation_dim, spec.action_dim, init_log_std=cfg.init_log_std, **sizes).to(device)
    critic = value_network(spec.observation_dim, **sizes).to(device)

    loss = ClipPPOLoss(
        actor, critic, clip_epsilon=cfg.clip_epsilon, entropy_bonus=cfg.entropy_coeff > 0,
        entropy_coeff=cfg.entropy_coeff, critic_coeff=cfg.critic_coeff, loss_critic_type="l2", normalize_advantage=True,
    )
    loss.make_value_estimator(ValueEstimators.GAE, gamma=cfg.gamma, lmbda=cfg.gae_lambda)
    optim = torch.optim.Adam(loss.parameters(), lr=cfg.lr)

    def update(batch) -> dict[str, torch.Tensor]:
        with torch.no_grad():
            loss.value_estimator(batch)
        flat = batch.reshape(-1)
        for _ in range(cfg.epochs):
            for idx in torch.randperm(flat.numel(), device=device).split(cfg.minibatch_size):
                out = loss(flat[idx])
                total = out["loss_objective"] + out["loss_critic"] + out.get("loss_entropy", 0.0)
                optim.zero_grad()
                total.backward()
                torch.nn.utils.clip_grad_norm_(loss.parameters(), cfg.max_grad_norm)
                optim.step()
        return {"train/loss_objective": out["loss_objective"], "train/loss_critic": out["loss_critic"]}

    collector = Collector(env, run.time_actions(actor), frames_per_batch=cfg.frames_per_batch, total_frames=-1, device=device)
    state = {"actor": actor, "critic": critic, "optim": optim, "env": env}
    run.restore(state, collector)

    with run:
        for batch in run.collect(collector):  # collect one on-policy batch
            run.record(batch)
            start = time.perf_counter()
            metrics = update(batch)  # GAE, then clipped-surrogate epochs over minibatches
            collector.update_policy_weights_()
            n_updates = cfg.epochs * -(-batch.numel() // cfg.minibatch_size)
            run.log({**metrics, "time/updates_per_s": n_updates / (time.perf_counter() - start)})
            run.end_of_batch(state)  # checkpoint when due
        return run.close(collector, state)


@hydra.main(config_path=".", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    train(cfg)


if __name__ == "__main__":
    main()
