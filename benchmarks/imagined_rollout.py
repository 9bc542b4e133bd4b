"""Imagined rollouts: our ModelEnv (env.rollout and the imagine() fast path) against a plain torch loop.

All three run the same math in the same process: B start states x H steps of a K-member 4x200 swish
ensemble at HalfCheetah sizes (17 + 6 -> 17), inputs whitened, the members' mean prediction
("expectation" propagation) added to the state, and HalfCheetah's reward vx - 0.1|a|^2 summed.

    python benchmarks/imagined_rollout.py                      # B=500, H=30, K=5, fp32
    python benchmarks/imagined_rollout.py --autocast --repeats 5
"""
from __future__ import annotations

import argparse

import torch
from tensordict import TensorDict

from timing import markdown_table, median_seconds
from torchrl_mbrl.envs import ModelEnv
from torchrl_mbrl.suite import imagined_env, make_env, reward_module
from torchrl_mbrl.modules import EnsembleWorldModel


def plain_loop(model: EnsembleWorldModel, obs: torch.Tensor, actions: torch.Tensor, bf16: bool) -> torch.Tensor:
    """The reference: hand-written batched matmuls, no modules, no TensorDicts."""
    layers = model.net.layers
    weights = [layer.weight for layer in layers]
    biases = [layer.bias for layer in layers]
    in_mean, in_std = model.input_normalizer.mean, model.input_normalizer.std
    t_mean, t_std = model.target_normalizer.mean, model.target_normalizer.std
    k, d = model.num_members, model.observation_dim
    returns = obs.new_zeros(obs.shape[0])
    with torch.autocast(obs.device.type, dtype=torch.bfloat16, enabled=bf16):
        for t in range(actions.shape[1]):
            a = actions[:, t]
            h = ((torch.cat([obs, a], -1) - in_mean) / in_std).expand(k, *obs.shape[:-1], d + a.shape[-1])
            for i, (w, b) in enumerate(zip(weights, biases)):
                h = torch.baddbmm(b, h, w)
                if i < len(weights) - 1:
                    h = torch.nn.functional.silu(h, inplace=True)
            delta = h[..., :d].float().mean(0) * t_std + t_mean
            returns = returns + obs[:, 8] - 0.1 * a.pow(2).sum(-1)
            obs = obs + delta
    return returns


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch", type=int, default=500)
    parser.add_argument("--horizon", type=int, default=30)
    parser.add_argument("--members", type=int, default=5)
    parser.add_argument("--probabilistic", action="store_true", default=True)
    parser.add_argument("--autocast", action="store_true", help="bfloat16 autocast for the model forward")
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = parser.parse_args()
    torch.manual_seed(0)
    device = torch.device(args.device)
    model = EnsembleWorldModel(17, 6, num_members=args.members, probabilistic=args.probabilistic)
    model.fit_normalizers(torch.randn(1000, 17), torch.rand(1000, 6) * 2 - 1, torch.randn(1000, 17))
    model = model.to(device)
    env = imagined_env(model, "HalfCheetah", autocast=args.autocast)
    # the generic constructor with the reward as a TensorDictModule (what a user's own task would pass)
    generic = ModelEnv(model, reward=reward_module("HalfCheetah"), env=make_env("HalfCheetah", device=device),
                          autocast=args.autocast)
    obs = torch.randn(args.batch, 17, device=device)
    actions = torch.rand(args.batch, args.horizon, 6, device=device) * 2 - 1
    action_list = [actions[:, t] for t in range(args.horizon)]

    def sync(x):
        if device.type == "cuda":
            torch.cuda.synchronize()
        return x

    def run_env():
        start = env.reset(TensorDict(observation=obs, batch_size=[args.batch], device=device))
        return sync(env.rollout(args.horizon, actions=action_list, auto_reset=False, tensordict=start))

    with torch.no_grad():
        ref = plain_loop(model, obs, actions, args.autocast)
        fast = env.imagine(obs, actions)
        rolled = run_env()["next", "reward"].sum((1, 2))
        tol = 1e-1 if args.autocast else 1e-3
        assert torch.allclose(ref, fast, rtol=tol, atol=tol) and torch.allclose(ref, rolled, rtol=tol, atol=tol)
        assert torch.allclose(fast, generic.imagine(obs, actions), rtol=tol, atol=tol)
        t_plain = median_seconds(lambda: sync(plain_loop(model, obs, actions, args.autocast)), args.repeats)
        t_fast = median_seconds(lambda: sync(env.imagine(obs, actions)), args.repeats)
        t_generic = median_seconds(lambda: sync(generic.imagine(obs, actions)), args.repeats)
        t_env = median_seconds(run_env, args.repeats)
    print(
        f"B={args.batch} H={args.horizon} K={args.members} 4x200 swish, "
        f"{'bf16 autocast' if args.autocast else 'fp32'}, {device}, median of {args.repeats}\n"
    )
    rows = [
        ["plain torch loop", f"{t_plain * 1e3:.1f}", "1.00"],
        ["ModelEnv.imagine (fast path)", f"{t_fast * 1e3:.1f}", f"{t_fast / t_plain:.2f}"],
        ["ModelEnv.imagine, reward as a TensorDictModule", f"{t_generic * 1e3:.1f}", f"{t_generic / t_plain:.2f}"],
        ["ModelEnv.rollout (TorchRL)", f"{t_env * 1e3:.1f}", f"{t_env / t_plain:.2f}"],
    ]
    print(markdown_table(["path", "ms per rollout", "x plain"], rows))


if __name__ == "__main__":
    main()
