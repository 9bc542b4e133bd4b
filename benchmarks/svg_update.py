"""SVG(1)'s cost per env step at the recipe's defaults: one update (a model step, then the SVG1Loss policy and
value step and the target network's soft update) beside a bare loop of the same math on plain tensors (no
TensorDict, no LossModule, no replay buffer), and the env step with the policy acting; the 200k-step run's
projected hours.

    python benchmarks/svg_update.py                      # Pendulum, 1 thread
    python benchmarks/svg_update.py --env HalfCheetah --repeats 5

Medians over ``--repeats`` blocks of ``--updates`` updates each; the ratio ours / bare is measured in the same run.
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import SoftUpdate

from torchrl_mbrl.envs import RewardFunction
from torchrl_mbrl.modules import EnsembleWorldModel, gaussian_actor, value_network
from torchrl_mbrl.objectives import DynamicsLoss, SVG1Loss
from torchrl_mbrl.suite import env_spec, make_env

SETTINGS = {"recipe": ((256, 256), (200, 200), 256), "CPU cut": ((64, 64), (64, 64), 64)}  # nets, model, batch


def recipe_update(name: str, data, hidden, model_hidden, batch_size):
    """The recipe's update() on a buffer holding ``data``."""
    spec = env_spec(name)
    actor = gaussian_actor(spec.observation_dim, spec.action_dim, state_dependent_std=True, hidden_sizes=hidden, activation="relu")
    model = EnsembleWorldModel(spec.observation_dim, spec.action_dim, num_members=1, probabilistic=True, hidden_sizes=model_hidden)
    model.fit_normalizers(data["observation"], data["action"], data["next", "observation"])
    loss = SVG1Loss(actor, value_network(spec.observation_dim, hidden_sizes=hidden, activation="relu"), model, RewardFunction(spec))
    model_loss, target = DynamicsLoss(model), SoftUpdate(loss, tau=0.005)
    optim_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=1e-4)
    optim_value = torch.optim.Adam(loss.value_network_params.values(True, True), lr=1e-3)
    optim_model = torch.optim.Adam(model.parameters(), lr=1e-3)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(25000), batch_size=batch_size)
    buffer.extend(data)

    def update():
        batch = buffer.sample()
        fit = model_loss(batch)
        (fit["loss_dynamics"] + fit["loss_logvar_bounds"] + fit["loss_weight_decay"]).backward()
        optim_model.step()
        optim_model.zero_grad()
        out = loss(batch)
        (out["loss_actor"] + out["loss_kl"] + out["loss_value"]).backward()
        for optim in (optim_actor, optim_value):
            optim.step()
            optim.zero_grad()
        target.step()

    return update


def mlp(sizes, activation) -> nn.Sequential:
    layers = []
    for i, o in zip(sizes[:-1], sizes[1:]):
        layers += [nn.Linear(i, o), activation()]
    return nn.Sequential(*layers[:-1])


def bare_update(name: str, data, hidden, model_hidden, batch_size):
    """The same update on plain tensors and plain nn.Sequential networks."""
    spec = env_spec(name)
    D, A = spec.observation_dim, spec.action_dim
    reward = RewardFunction(spec)
    policy, value = mlp([D, *hidden, 2 * A], nn.ReLU), mlp([D, *hidden, 1], nn.ReLU)
    target_value = mlp([D, *hidden, 1], nn.ReLU)
    target_value.load_state_dict(value.state_dict())
    model = mlp([D + A, *model_hidden, 2 * D], nn.SiLU)
    obs, act, nxt = data["observation"], data["action"], data["next", "observation"]
    rew, done, beh_lp = data["next", "reward"], data["next", "terminated"].float(), data["action_log_prob"]
    beh_loc, beh_scale = data["loc"], data["scale"]
    x_mean, x_std = torch.cat([obs, act], -1).mean(0), torch.cat([obs, act], -1).std(0)
    d_mean, d_std = (nxt - obs).mean(0), (nxt - obs).std(0)
    opt_p = torch.optim.Adam(policy.parameters(), lr=1e-4)
    opt_v = torch.optim.Adam(value.parameters(), lr=1e-3)
    opt_m = torch.optim.Adam(model.parameters(), lr=1e-3)
    frozen_value = list(value.parameters())

    def gaussian(o, a):
        mean, logvar = model((torch.cat([o, a], -1) - x_mean) / x_std).chunk(2, -1)
        logvar = 0.5 - nn.functional.softplus(0.5 - logvar)
        logvar = -10 + nn.functional.softplus(logvar + 10)
        return mean, logvar

    def update():
        i = torch.randint(obs.shape[0], (batch_size,))
        s, a, s2, r, d = obs[i], act[i], nxt[i], rew[i], done[i]
        mean, logvar = gaussian(s, a)
        target = (s2 - s - d_mean) / d_std
        ((mean - target).square() * (-logvar).exp() + logvar).mean().backward()
        opt_m.step()
        opt_m.zero_grad()
        loc, raw = policy(s).chunk(2, -1)
        scale = nn.functional.softplus(raw + 0.5413) + 1e-4
        with torch.no_grad():
            eta = (a - loc) / scale
            m0, lv0 = gaussian(s, a)
            xi = (s2 - s - (m0 * d_std + d_mean)) / ((0.5 * lv0).exp() * d_std)
            lp = torch.distributions.Normal(loc, scale).log_prob(a).sum(-1)
            w = (lp - beh_lp[i]).exp().clamp(max=5).unsqueeze(-1)
            y = r + 0.99 * (1 - d) * target_value(s2)
        a2 = loc + scale * eta
        for p in frozen_value:
            p.requires_grad_(False)
        m2, lv2 = gaussian(s, a2)
        s2_hat = s + m2 * d_std + d_mean + (0.5 * lv2).exp() * d_std * xi
        actor_loss = -(w * (reward(s, a2) + 0.99 * (1 - d) * value(s2_hat))).mean()
        for p in frozen_value:
            p.requires_grad_(True)
        kl = torch.distributions.kl_divergence(torch.distributions.Normal(beh_loc[i], beh_scale[i]),
                                               torch.distributions.Normal(loc, scale)).sum(-1).mean()
        value_loss = 0.5 * (w * (value(s) - y).square()).mean()
        (actor_loss + 1e-3 * kl + value_loss).backward()
        model.zero_grad()  # the actor term reached the model's weights: dropped, as the recipe never steps them
        opt_p.step()
        opt_v.step()
        opt_p.zero_grad()
        opt_v.zero_grad()
        with torch.no_grad():
            for p, q in zip(target_value.parameters(), value.parameters()):
                p.lerp_(q, 0.005)

    return update


def per_call(fn, calls: int, repeats: int) -> float:
    for _ in range(10):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        times.append((time.perf_counter() - start) / calls)
    return statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Pendulum")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--updates", type=int, default=100)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    spec = env_spec(args.env)
    actor = gaussian_actor(spec.observation_dim, spec.action_dim, state_dependent_std=True, hidden_sizes=(256, 256),
                           activation="relu")
    collector = Collector(make_env(args.env, seed=0), actor, frames_per_batch=1000, total_frames=-1)
    batches = iter(collector)
    data = next(batches).reshape(-1)
    env_s = []
    for _ in range(args.repeats):
        start = time.perf_counter()
        next(batches)
        env_s.append((time.perf_counter() - start) / 1000)
    collector.shutdown()
    env_step = statistics.median(env_s)
    print(f"{args.env}: {args.threads} thread(s), medians of {args.repeats}; env step with the 256x256 policy acting: "
          f"{1e3 * env_step:.2f} ms")
    print("| setting (policy/value, model, batch) | update, recipe | update, bare loop | recipe / bare | 200k steps at utd 1 |")
    print("|---|---|---|---|---|")
    for label, (hidden, model_hidden, batch) in SETTINGS.items():
        ours = per_call(recipe_update(args.env, data, hidden, model_hidden, batch), args.updates, args.repeats)
        bare = per_call(bare_update(args.env, data, hidden, model_hidden, batch), args.updates, args.repeats)
        print(f"| {label} ({hidden}, {model_hidden}, {batch}) | {1e3 * ours:.2f} ms | {1e3 * bare:.2f} ms | "
              f"{ours / bare:.2f} | {200_000 * (env_step + ours) / 3600:.2f} h |")


if __name__ == "__main__":
    main()
