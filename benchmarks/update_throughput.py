"""Gradient updates per second of each model-free recipe's update at its default sizes.

SAC / TD3: one update = one 256-row replay batch through TorchRL's SACLoss / TD3Loss (256x256 networks,
twin Q) with its optimiser steps and the target update. PPO: one update = one 64-row minibatch of
ClipPPOLoss (64x64 tanh). TRPO: one update = one natural-gradient step (10 CG iterations, line search) on
a 2000-step batch, plus its 5 value epochs of 64-row minibatches. HalfCheetah sizes (17 -> 6) by default.

    python benchmarks/update_throughput.py
    python benchmarks/update_throughput.py --env Pendulum --repeats 50
"""
from __future__ import annotations

import argparse

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import ClipPPOLoss, SACLoss, SoftUpdate, TD3Loss, ValueEstimators

from timing import markdown_table, median_seconds
from torchrl_mbrl.suite import env_spec, make_env
from torchrl_mbrl.modules import deterministic_actor, gaussian_actor, q_network, value_network
from torchrl_mbrl.objectives import TRPOLoss


def transitions(env, n: int) -> TensorDict:
    """``n`` random transitions of ``env`` (episodes back to back)."""
    with set_exploration_type(ExplorationType.RANDOM):
        data = torch.cat([env.rollout(1000, break_when_any_done=False) for _ in range(-(-n // 1000))])
    return data[:n]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah")
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args()
    torch.manual_seed(0)
    env = make_env(args.env, seed=0)
    d = env_spec(args.env)
    o, a = d.observation_dim, d.action_dim
    data = transitions(env, 2000)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(2000), batch_size=256)
    buffer.extend(data)
    rows = []

    # SAC
    sac = SACLoss(gaussian_actor(o, a, squashed=True, hidden_sizes=(256, 256), activation="relu"), q_network(o, a),
                  num_qvalue_nets=2, loss_function="l2", action_spec=env.action_spec)
    sac.make_value_estimator(gamma=0.99)
    sac_target, sac_opt = SoftUpdate(sac, tau=0.005), torch.optim.Adam(sac.parameters(), lr=3e-4)

    def sac_update():
        out = sac(buffer.sample())
        (out["loss_qvalue"] + out["loss_actor"] + out["loss_alpha"]).backward()
        sac_opt.step()
        sac_opt.zero_grad()
        sac_target.step()

    rows.append(["SAC", "256-row batch", 1 / median_seconds(sac_update, args.repeats)])

    # TD3 (an actor step every second update: time a pair)
    td3 = TD3Loss(deterministic_actor(o, a), q_network(o, a), action_spec=env.action_spec, num_qvalue_nets=2, loss_function="l2")
    td3.make_value_estimator(gamma=0.99)
    td3_target = SoftUpdate(td3, tau=0.005)
    opt_q = torch.optim.Adam(td3.qvalue_network_params.values(True, True), lr=3e-4)
    opt_pi = torch.optim.Adam(td3.actor_network_params.values(True, True), lr=3e-4)

    def td3_pair():
        for delayed in (False, True):
            out = td3(buffer.sample())
            (out["loss_qvalue"] + out["loss_actor"] if delayed else out["loss_qvalue"]).backward()
            opt_q.step()
            opt_q.zero_grad()
            if delayed:
                opt_pi.step()
                opt_pi.zero_grad()
                td3_target.step()

    rows.append(["TD3", "256-row batch", 2 / median_seconds(td3_pair, args.repeats)])

    # PPO
    actor, critic = gaussian_actor(o, a), value_network(o)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        batch = actor(data.clone())
    ppo = ClipPPOLoss(actor, critic, clip_epsilon=0.1, entropy_bonus=False, loss_critic_type="l2", normalize_advantage=True)
    ppo.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    with torch.no_grad():
        ppo.value_estimator(batch)
    ppo_opt = torch.optim.Adam(ppo.parameters(), lr=3e-4)
    mini = batch[:64]

    def ppo_update():
        out = ppo(mini)
        (out["loss_objective"] + out["loss_critic"]).backward()
        torch.nn.utils.clip_grad_norm_(ppo.parameters(), 0.5)
        ppo_opt.step()
        ppo_opt.zero_grad()

    rows.append(["PPO", "64-row minibatch", 1 / median_seconds(ppo_update, args.repeats)])

    # TRPO
    trpo = TRPOLoss(gaussian_actor(o, a), value_network(o))
    trpo.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        batch = trpo.actor_network(data.clone())
    v_opt = torch.optim.Adam(trpo.critic_network.parameters(), lr=1e-3)

    def trpo_update():
        batch.exclude("advantage", "value_target", inplace=True)
        trpo.update_actor(batch)
        for _ in range(5):
            for idx in torch.randperm(2000).split(64):
                loss = trpo(batch[idx])["loss_critic"]
                v_opt.zero_grad()
                loss.backward()
                v_opt.step()

    rows.append(["TRPO", "natural-gradient step on 2000 steps + 5 value epochs", 1 / median_seconds(trpo_update, max(3, args.repeats // 4))])
    print(f"{args.env} sizes, {torch.get_num_threads()} threads, median of {args.repeats}\n")
    print(markdown_table(["recipe", "one update", "updates / s"], [[r[0], r[1], f"{r[2]:.1f}"] for r in rows]))


if __name__ == "__main__":
    main()
