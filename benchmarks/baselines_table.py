"""Results table of the model-free baselines on the six small envs, next to the paper's Table 1.

Runs each recipe (SAC, TD3, PPO, TRPO) x env x seed as its own process (``--jobs`` at a time, one thread
each), resuming any run already in ``--out``, then tabulates the paper's metric (mean return of the
episodes ending in the last 5000 env steps; mean +- std over seeds) beside the published value at 200k
steps. Budgets are per algorithm and far below the paper's 200k: read the table as "how far a short run
gets", not as a reproduction.

    python benchmarks/baselines_table.py                              # the default grid (about 1 hour)
    python benchmarks/baselines_table.py --algos sac --envs Pendulum --seeds 0 --steps sac=5000
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from timing import markdown_table
from torchrl_mbrl.record import RunResults

ROOT = Path(__file__).resolve().parents[1]
ENVS = ["Pendulum", "InvertedPendulum", "Acrobot", "CartPole", "MountainCar", "Reacher"]
# Table 1 of the paper (200k env steps, 4 seeds): mean, std
PAPER = {
    "ppo": [(163.4, 8.0), (-40.8, 21.0), (-95.3, 8.9), (86.5, 7.8), (21.7, 13.1), (-17.2, 0.9)],
    "trpo": [(166.7, 7.3), (-27.6, 15.8), (-147.5, 12.3), (47.3, 15.7), (-37.2, 16.4), (-10.1, 0.6)],
    "td3": [(161.4, 14.4), (-224.5, 0.4), (-64.3, 6.9), (196.0, 3.1), (-60.0, 1.2), (-14.0, 0.9)],
    "sac": [(168.2, 9.5), (-0.2, 0.1), (-52.9, 2.0), (199.4, 0.4), (52.6, 0.6), (-6.4, 0.5)],
}
DEFAULT_STEPS = {"sac": 10_000, "td3": 10_000, "ppo": 40_000, "trpo": 40_000}
EXTRA = {"sac": ["init_random_steps=2000"], "td3": ["init_random_steps=2000"]}


def run_one(algo: str, env: str, seed: int, steps: int, out: Path) -> Path:
    run_dir = out / algo / env / f"seed{seed}"
    cmd = [sys.executable, str(ROOT / "recipes" / algo / f"{algo}.py"), f"env={env}", f"seed={seed}",
           f"total_steps={steps}", f"run_dir={run_dir}", "progress=false", "resume=true", *EXTRA.get(algo, [])]
    if (run_dir / "results.json").exists() and RunResults.load(run_dir / "results.json").status == "finished":
        return run_dir
    environ = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    done = subprocess.run(cmd, env=environ, capture_output=True, text=True)
    if done.returncode:
        print(f"FAILED {algo} {env} seed {seed}:\n{done.stderr[-2000:]}", file=sys.stderr)
    else:
        print(f"done {algo} {env} seed {seed}", flush=True)
    return run_dir


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--algos", nargs="+", default=list(PAPER))
    parser.add_argument("--envs", nargs="+", default=ENVS, choices=ENVS)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--steps", nargs="*", default=[], help="per-algorithm budgets, e.g. sac=20000")
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "baselines")
    args = parser.parse_args()
    steps = {**DEFAULT_STEPS, **{k: int(v) for k, v in (s.split("=") for s in args.steps)}}
    grid = [(a, e, s) for a in args.algos for e in args.envs for s in args.seeds]
    with ThreadPoolExecutor(args.jobs) as pool:
        list(pool.map(lambda job: run_one(*job, steps[job[0]], args.out), grid))

    rows, hours = [], 0.0
    for algo in args.algos:
        row = [f"{algo.upper()} ({steps[algo] // 1000}k steps)"]
        for env in args.envs:
            perf = []
            for seed in args.seeds:
                path = args.out / algo / env / f"seed{seed}" / "results.json"
                if path.exists():
                    result = RunResults.load(path)
                    if result.status == "finished":
                        perf.append(result.final_performance(5000))
                        hours += result.wall_clock_s / 3600
            mean, std = PAPER[algo][ENVS.index(env)]
            ours = f"{np.mean(perf):.1f} +- {np.std(perf):.1f}" if perf else "n/a"
            row.append(f"{ours} ({mean} +- {std})")
        rows.append(row)
    table = markdown_table(["algorithm"] + args.envs, rows)
    text = (f"Ours: mean +- std over seeds {args.seeds} of the mean return in the last 5000 env steps; "
            f"in brackets the paper's Table 1 (200k steps, 4 seeds). {hours:.2f} CPU-hours in all.\n\n{table}\n")
    print(text)
    (args.out / "table.md").write_text(text)


if __name__ == "__main__":
    main()
