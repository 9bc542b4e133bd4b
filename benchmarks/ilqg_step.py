"""iLQG at MBBL's settings: seconds per env step split into linearisation, reward quadratisation, backward
pass and forward passes; and linearisation throughput against the bare simulator.

One env step = 10 iterations over 10 candidates of depth 20, each a linearisation of 200 (x, u) pairs, a
Riccati pass and a line search (the planner's own ``timings``), measured over ``--steps`` env steps of a live
episode after one warm-up step. Linearisation throughput: (x, u) pairs linearised per second by each method
against the simulator's env-steps/s on the same batch (one ``predict`` call of 200 rows); finite differences
cost 1 + D + A rows per pair.

    python benchmarks/ilqg_step.py                                   # Pendulum InvertedPendulum HalfCheetah Ant
    python benchmarks/ilqg_step.py --envs HalfCheetah Ant --steps-per-pass 2     # the recipe's MuJoCo setting
    python benchmarks/ilqg_step.py --envs Humanoid-ET --pairs 20 --throughput-only
"""
from __future__ import annotations

import argparse
import time
import warnings

import torch

from timing import markdown_table, median_seconds
from torchrl_mbrl.envs import RewardFunction, linearize
from torchrl_mbrl.envs.derivatives import linearization_method
from torchrl_mbrl.planners import ILQRPlanner
from torchrl_mbrl.planners.ilqr import PHASES
from torchrl_mbrl.suite import env_spec, ground_truth_dynamics, make_env


def step_split(name: str, args) -> list[object]:
    env = make_env(name, seed=0)
    model = ground_truth_dynamics(name, num_threads=args.threads)
    planner = ILQRPlanner(model, RewardFunction(env_spec(name)), env.action_spec, iterations=args.iterations,
                          steps_per_pass=args.steps_per_pass, seed=0)
    td = env.reset()
    td = env.step(planner(td))["next"]  # warm-up
    planner.reset_timings()
    start = time.perf_counter()
    for _ in range(args.steps):
        td = env.step(planner(td))["next"]
    total = (time.perf_counter() - start) / args.steps
    split = {k: v / args.steps for k, v in planner.reset_timings().items()}
    return [name, planner.linearization, f"{total:.3f}", *(f"{split[p]:.3f}" for p in PHASES)]


def throughput(name: str, args) -> list[list[object]]:
    model = ground_truth_dynamics(name, num_threads=args.threads)
    obs = make_env(name, seed=0).rollout(args.pairs)["observation"].double()
    obs = obs[torch.arange(args.pairs) % len(obs)]  # an -ET episode may end early
    act = torch.rand(args.pairs, env_spec(name).action_dim, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 2 - 1
    sim = median_seconds(lambda: model.predict(obs, act), args.repeats)
    rows = []
    for method in ("autograd", "fd", "mjd"):
        try:
            linearization_method(model, method)
        except ValueError:
            continue
        seconds = median_seconds(lambda: linearize(model, obs, act, method=method), args.repeats)
        rows.append([name, method, f"{args.pairs / seconds:,.0f}", f"{args.pairs / sim:,.0f}", f"{sim / seconds:.3f}"])
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["Pendulum", "InvertedPendulum", "HalfCheetah", "Ant"])
    parser.add_argument("--steps", type=int, default=3)
    parser.add_argument("--iterations", type=int, default=10)
    parser.add_argument("--steps-per-pass", type=int, default=10)
    parser.add_argument("--pairs", type=int, default=200, help="(x, u) pairs per linearisation (10 x 20)")
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--throughput-only", action="store_true", help="skip the env steps (Humanoid-ET: minutes each)")
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    print(f"torch threads {torch.get_num_threads()}, MuJoCo threads {args.threads}\n")
    if not args.throughput_only:
        print(markdown_table(["env", "derivatives", "s / env step", *(f"{p} s" for p in PHASES)],
                             [step_split(name, args) for name in args.envs]))
        print()
    print(markdown_table(["env", "method", "pairs/s", "simulator env-steps/s", "ratio"],
                         [row for name in args.envs for row in throughput(name, args)]))


if __name__ == "__main__":
    main()
