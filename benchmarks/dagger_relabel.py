"""DAgger's relabelling (MB-MF): the MPC planned for every visited state, in batched solves of ``chunk`` states
(``expert_actions``), against one planning call per state as the original's sampler asked its workers.

Random shooting with MBBL's MB-MF settings (250 candidates x depth 20, what ran; 5000 with --population) on a
1000x1000 ReLU net, over HalfCheetah-sized observations (17) and actions (6). Reports states relabelled per
second and the ratio against one state per call, medians of --repeats.

    python benchmarks/dagger_relabel.py                    # MBBL's sizes
    python benchmarks/dagger_relabel.py --env InvertedPendulum --hidden 200 --population 500 --horizon 10 \
        --threads 1 --states 256 --chunks 1 8 32 128      # the test's
"""
from __future__ import annotations

import argparse

import torch

from timing import markdown_table, median_seconds
from torchrl_mbrl.modules import EnsembleWorldModel
from torchrl_mbrl.planners import MPCPlanner, RandomShootingOptimizer
from torchrl_mbrl.suite import env_spec, imagined_env
from torchrl_mbrl.trainers import expert_actions


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah")
    parser.add_argument("--hidden", type=int, default=1000)
    parser.add_argument("--population", type=int, default=250)
    parser.add_argument("--horizon", type=int, default=20)
    parser.add_argument("--states", type=int, default=64)
    parser.add_argument("--chunks", type=int, nargs="+", default=[1, 4, 8, 16, 32])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    spec = env_spec(args.env)
    torch.manual_seed(0)
    model = EnsembleWorldModel(spec.observation_dim, spec.action_dim, num_members=1,
                               hidden_sizes=(args.hidden, args.hidden), activation="relu").to(device)
    env = imagined_env(model, args.env, termination_handling="ignore", device=device)
    planner = MPCPlanner(env, RandomShootingOptimizer(num_candidates=args.population), horizon=args.horizon,
                         warm_start=False, seed=0)
    states = torch.randn(args.states, spec.observation_dim, device=device)

    def relabel(chunk: int):
        def call():
            expert_actions(planner, states, chunk_size=chunk)
            if device.type == "cuda":
                torch.cuda.synchronize()
        return call

    seconds = {chunk: median_seconds(relabel(chunk), args.repeats) for chunk in args.chunks}
    base = seconds[args.chunks[0]]
    rows = [[chunk, f"{args.states / s:.1f}", f"{1e3 * s / args.states:.2f}", f"x{base / s:.2f}"]
            for chunk, s in seconds.items()]
    print(f"{args.env}: {args.states} states, RS {args.population} x {args.horizon} on {args.hidden}x{args.hidden}, "
          f"{torch.get_num_threads()} threads, {device}")
    print(markdown_table(["states per call", "states/s", "ms per state", f"x {args.chunks[0]} per call"], rows))


if __name__ == "__main__":
    main()
