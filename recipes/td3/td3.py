"""TD3 on the MBBL suite: TorchRL's TD3Loss, Collector and replay buffer.

Twin Delayed DDPG, Fujimoto et al. 2018, https://arxiv.org/abs/1802.09477.

    python recipes/td3/td3.py env=Pendulum seed=0 total_steps=200000

Logs ``train/episode_return`` (and ``train/loss_*``, ``time/updates_per_s``) against env steps; writes
``run_dir/results.json``; checkpoints every ``checkpoint_every`` steps.
"""
from __future__ import annotations

import time

import hydra
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import SoftUpdate, TD3Loss

from torchrl_mbrl.suite import env_spec, make_env
from torchrl_mbrl.modules import deterministic_actor, q_network
from torchrl_mbrl.record import Run, RunResults


def train(cfg: DictConfig) -> RunResults:
    run = Run.from_config(OmegaConf.to_container(cfg, resolve=True), algorithm="td3")
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)

    env = make_env(cfg.env, seed=cfg.seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device)
    spec = env_spec(cfg.env)
    sizes = dict(hidden_sizes=tuple(cfg.hidden_sizes), activation=cfg.activation)
    actor = deterministic_actor(spec.observation_dim, spec.action_dim, **sizes).to(device)
    qvalue = q_network(spec.observation_dim, spec.action_dim, **sizes).to(device)
    # constant exploration noise N(0, sigma^2), clipped to the action bounds
    noise = AdditiveGaussianModule(
        env.action_spec, sigma_init=cfg.exploration_noise, sigma_end=cfg.exploration_noise, safe=True, device=device
    )
    explore = TensorDictSequential(actor, noise)

    loss = TD3Loss(
        actor, qvalue, action_spec=env.action_spec, num_qvalue_nets=2, loss_function="l2",
        policy_noise=cfg.policy_noise, noise_clip=cfg.noise_clip,
    )
    loss.make_value_estimator(gamma=cfg.gamma)
    target_update = SoftUpdate(loss, tau=cfg.tau)
    optim_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=cfg.lr)
    optim_critic = torch.optim.Adam(loss.qvalue_network_params.values(True, True), lr=cfg.lr)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=device), batch_size=cfg.batch_size)
    updates = {"n": 0}

    def update() -> dict[str, torch.Tensor]:
        out = loss(buffer.sample())
        updates["n"] += 1
        delayed = updates["n"] % cfg.policy_delay == 0  # actor and targets every policy_delay updates
        # one backward before any step: TD3Loss detaches the critic in the actor's loss
        (out["loss_qvalue"] + out["loss_actor"] if delayed else out["loss_qvalue"]).backward()
        optim_critic.step()
        optim_critic.zero_grad()
        metrics = {"train/loss_qvalue": out["loss_qvalue"]}
        if delayed:
            optim_actor.step()
            optim_actor.zero_grad()
            target_update.step()
            metrics["train/loss_actor"] = out["loss_actor"]
        return metrics

    collector = Collector(
        env, run.time_actions(explore), frames_per_batch=cfg.frames_per_batch, total_frames=-1, device=device,
        init_random_frames=cfg.init_random_steps,
    )
    state = {"actor": actor, "loss": loss, "optim_actor": optim_actor, "optim_critic": optim_critic,
             "buffer": buffer, "env": env, "updates": updates}
    if run.restore(state, collector):
        updates = state["updates"]

    with run:
        for batch in run.collect(collector):  # collect
            run.record(batch)
            buffer.extend(batch.reshape(-1))  # store
            if run.env_steps >= cfg.init_random_steps:  # update, utd_ratio gradient steps per env step
                start, n_updates = time.perf_counter(), max(1, int(cfg.utd_ratio * batch.numel()))
                metrics = {}
                for _ in range(n_updates):
                    metrics.update(update())
                run.log({**metrics, "time/updates_per_s": n_updates / (time.perf_counter() - start)})
            run.end_of_batch(state)  # checkpoint when due
        return run.close(collector, state)


@hydra.main(config_path=".", config_name="config", version_base=None)
def main(cfg: DictConfig) -> None:
    train(cfg)


if __name__ == "__main__":
    main()
