"""On-policy imagined rollouts (the Dyna recipes' data source): ImaginedCollector against a bare tensor loop.

Both run the same math in the same process: N rollouts x H steps of a tanh-MLP Gaussian policy (sampled, with
its log-probability), the action clipped to [-1, 1], one ensemble member drawn per step for the whole batch
(ME-TRPO), the member's ReLU MLP on whitened inputs, the delta de-whitened and added, and the env's reward.
The bare loop is hand-written matmuls with no modules and no TensorDicts; it records the same tensors. A third
row runs the collector with ``compile=True`` (each step one compiled graph); its noise is inductor's, so its
steps are checked against the eager model and reward of their recorded actions instead.

    python benchmarks/imagined_onpolicy.py                               # ME-TRPO's Pendulum: 300 x 200, 5 x 4x1000
    python benchmarks/imagined_onpolicy.py --hidden 200 200              # the CPU setting of the recipe's test
    python benchmarks/imagined_onpolicy.py --members 1 --hidden 500 500 --rollouts 20   # SLBO's Pendulum
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch

from timing import markdown_table, median_seconds
from torchrl_mbrl.collectors import ImaginedCollector, InitialStateSampler
from torchrl_mbrl.modules import EnsembleWorldModel, gaussian_actor
from torchrl_mbrl.envs import RewardFunction
from torchrl_mbrl.suite import env_spec, imagined_env

ENV = "Pendulum"


def bare_loop(actor, model, reward, starts, horizon, generator):
    """The reference: the same rollout as ImaginedCollector(member_mode="shared_per_step"), tensors only."""
    mlp = actor.module[0].module[0]  # the policy's MLP (linear layers and tanh)
    log_std = actor.module[0].module[1].state_independent_scale
    linears = [m for m in mlp.modules() if isinstance(m, torch.nn.Linear)]
    layers = model.net.layers
    in_mean, in_std = model.input_normalizer.mean, model.input_normalizer.std
    t_mean, t_std = model.target_normalizer.mean, model.target_normalizer.std
    obs, record = starts, []
    for _ in range(horizon):
        h = obs
        for i, lin in enumerate(linears):
            h = torch.nn.functional.linear(h, lin.weight, lin.bias)
            if i < len(linears) - 1:
                h = torch.tanh(h)
        scale = log_std.exp().expand_as(h)
        action = h + scale * torch.randn(h.shape)
        log_prob = (-((action - h) ** 2) / (2 * scale**2) - scale.log() - 0.9189385332046727).sum(-1)
        clipped = action.clamp(-1, 1)
        k = int(torch.randint(model.num_members, (1,), generator=generator))
        x = ((torch.cat([obs, clipped], -1) - in_mean) / in_std).unsqueeze(0)
        for j, layer in enumerate(layers):
            x = torch.baddbmm(layer.bias[k : k + 1], x, layer.weight[k : k + 1])
            if j < len(layers) - 1:
                x = torch.relu(x)
        next_obs = obs + x[0] * t_std + t_mean
        record.append((obs, action, log_prob, h, scale, next_obs, reward(obs, clipped, next_obs)))
        obs = next_obs
    return [torch.stack(x, 1) for x in zip(*record)]


def check_transitions(batch, model, reward):
    """Every recorded step of a batch is the eager model's and reward's transition of its recorded action."""
    obs, action = batch["observation"], batch["action"]
    clipped = action.clamp(-1, 1)
    propagation, model.propagation = model.propagation, "fixed_model"  # the recorded members, as the collector ran
    expected = model.predict(obs, clipped, members=batch["member_index"])
    model.propagation = propagation
    torch.testing.assert_close(batch["next", "observation"], expected, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(batch["next", "reward"], reward(obs, clipped, expected), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(batch["observation"][:, 1:], batch["next", "observation"][:, :-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rollouts", type=int, default=300)
    parser.add_argument("--horizon", type=int, default=200)
    parser.add_argument("--members", type=int, default=5)
    parser.add_argument("--hidden", type=int, nargs="+", default=[1000, 1000, 1000, 1000])
    parser.add_argument("--policy-hidden", type=int, nargs="+", default=[64, 64])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's; never more than idle cores)")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    device = torch.device(args.device)
    spec = env_spec(ENV)
    model = EnsembleWorldModel(spec.observation_dim, spec.action_dim, num_members=args.members,
                               hidden_sizes=tuple(args.hidden), activation="relu", propagation="random_model")
    model.fit_normalizers(torch.randn(1000, 3), torch.rand(1000, 1) * 2 - 1, torch.randn(1000, 3) * 0.1)
    model = model.to(device)
    actor = gaussian_actor(spec.observation_dim, spec.action_dim, hidden_sizes=tuple(args.policy_hidden)).to(device)
    env = imagined_env(model, ENV, termination_handling="ignore", device=device)
    source = ImaginedCollector(env, actor, num_rollouts=args.rollouts, horizon=args.horizon, seed=0,
                               start_sampler=InitialStateSampler(spec, seed=0), member_mode="shared_per_step")
    compiled = ImaginedCollector(env, actor, num_rollouts=args.rollouts, horizon=args.horizon, seed=0,
                                 start_sampler=InitialStateSampler(spec, seed=0), member_mode="shared_per_step",
                                 compile=True)
    reward = RewardFunction(spec)
    starts = InitialStateSampler(spec, seed=1)(args.rollouts, device=device)

    def sync(x):
        if device.type == "cuda":
            torch.cuda.synchronize()
        return x

    with torch.no_grad():
        # same math: the same member draws and action noise give the same trajectories
        torch.manual_seed(3)
        ours = source.rollout(start_observations=starts)
        source.generator.manual_seed(0)
        torch.manual_seed(3)
        bare = bare_loop(actor, model, reward, starts, args.horizon, torch.Generator().manual_seed(0))
        names = ["observation", "action", "action_log_prob", "loc", "scale", ("next", "observation"), ("next", "reward")]
        for name, tensor in zip(names, bare):
            torch.testing.assert_close(ours[name], tensor.reshape(ours[name].shape), rtol=1e-4, atol=1e-4)
        # the compiled graph draws its own noise: check its steps against the eager model and reward instead
        start = time.perf_counter()
        batch = compiled.rollout(start_observations=starts)
        compile_s = time.perf_counter() - start
        check_transitions(batch, model, reward)
        t_bare, t_ours, t_compiled = [], [], []
        for _ in range(args.repeats):  # interleaved, so drifts in machine load hit all alike
            t_bare.append(median_seconds(
                lambda: sync(bare_loop(actor, model, reward, starts, args.horizon, torch.Generator().manual_seed(0))), 1))
            t_ours.append(median_seconds(lambda: sync(source.rollout(start_observations=starts)), 1))
            t_compiled.append(median_seconds(lambda: sync(compiled.rollout(start_observations=starts)), 1))
        t_bare, t_ours, t_compiled = (statistics.median(t) for t in (t_bare, t_ours, t_compiled))
    steps = args.rollouts * args.horizon
    print(f"{args.rollouts} rollouts x H={args.horizon}, {args.members} x {'x'.join(map(str, args.hidden))} ReLU members, "
          f"policy {'x'.join(map(str, args.policy_hidden))}, {device}, {torch.get_num_threads()} threads, median of {args.repeats}\n")
    print(markdown_table(["path", "s per batch", "imagined steps/s", "x bare"], [
        ["bare tensor loop", f"{t_bare:.3f}", f"{steps / t_bare:,.0f}", "1.00"],
        ["ImaginedCollector.rollout", f"{t_ours:.3f}", f"{steps / t_ours:,.0f}", f"{t_ours / t_bare:.2f}"],
        ["ImaginedCollector.rollout, compile=True", f"{t_compiled:.3f}", f"{steps / t_compiled:,.0f}",
         f"{t_compiled / t_bare:.2f}"],
    ]))
    print(f"\n(compile=True: the first batch, compiling included, took {compile_s:.1f} s)")


if __name__ == "__main__":
    main()
