"""Results tables of the recipes on the six small envs, next to the paper's Table 1.

Runs each recipe x env x seed as its own process (``--jobs`` at a time, one thread each), resuming any
run already in ``--out/--name``, then tabulates the paper's metric (mean return of the episodes ending in
the last 5000 env steps, or in the last half of a shorter run; mean +- std over seeds) beside the
published value at 200k steps. Budgets and the planners' settings (``EXTRA``) are cut to what 2 CPU
cores allow: read the tables as "how far a short run gets", not as a reproduction.

    python benchmarks/results_table.py --name baselines --algos sac td3 ppo trpo      # about 1 hour
    python benchmarks/results_table.py --name shooting --algos gt_cem gt_rs rs pets_cem pets_rs
    python benchmarks/results_table.py --name quick --algos sac --envs Pendulum --seeds 0 --steps sac=5000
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
    "gt_cem": [(170.5, 35.2), (-0.2, 0.1), (13.9, 40.5), (199.9, 0.1), (-58.0, 2.9), (-3.6, 1.2)],
    "gt_rs": [(171.5, 31.8), (-0.0, 0.0), (2.5, 39.4), (200.0, 0.0), (-68.5, 2.2), (-25.7, 3.5)],
    "rs": [(164.4, 9.1), (-0.0, 0.0), (-4.9, 5.4), (200.0, 0.0), (-71.3, 0.5), (-27.1, 0.6)],
    "pets_cem": [(167.4, 53.0), (-20.5, 28.9), (12.5, 29.0), (199.5, 3.0), (-57.9, 3.6), (-12.3, 5.2)],
    "pets_rs": [(167.9, 35.8), (-12.1, 25.1), (-71.5, 44.6), (195.0, 28.0), (-78.5, 2.1), (-40.1, 6.9)],
    "ppo": [(163.4, 8.0), (-40.8, 21.0), (-95.3, 8.9), (86.5, 7.8), (21.7, 13.1), (-17.2, 0.9)],
    "trpo": [(166.7, 7.3), (-27.6, 15.8), (-147.5, 12.3), (47.3, 15.7), (-37.2, 16.4), (-10.1, 0.6)],
    "td3": [(161.4, 14.4), (-224.5, 0.4), (-64.3, 6.9), (196.0, 3.1), (-60.0, 1.2), (-14.0, 0.9)],
    "sac": [(168.2, 9.5), (-0.2, 0.1), (-52.9, 2.0), (199.4, 0.4), (52.6, 0.6), (-6.4, 0.5)],
}
DEFAULT_STEPS = {"sac": 10_000, "td3": 10_000, "ppo": 40_000, "trpo": 40_000,
                 "gt_cem": 400, "gt_rs": 400, "rs": 1500, "pets_cem": 600, "pets_rs": 600}
_SMALL_CEM = ["population=100", "num_elites=10", "cem_iterations=3"]
EXTRA = {
    "sac": ["init_random_steps=2000"],
    "td3": ["init_random_steps=2000"],
    "gt_cem": [*_SMALL_CEM, "frames_per_batch=200"],
    "gt_rs": ["population=500", "frames_per_batch=200"],
    "rs": ["init_random_steps=500", "frames_per_batch=500", "hidden_sizes=[200,200]", "model_epochs=20"],
    "pets_cem": [*_SMALL_CEM, "horizon=15", "init_random_steps=200"],
    "pets_rs": ["population=300", "horizon=15", "init_random_steps=200"],
}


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
    parser.add_argument("--name", default="baselines", help="the table's folder under --out")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = parser.parse_args()
    args.out = args.out / args.name
    steps = {**DEFAULT_STEPS, **{k: int(v) for k, v in (s.split("=") for s in args.steps)}}
    grid = [(a, e, s) for a in args.algos for e in args.envs for s in args.seeds]
    with ThreadPoolExecutor(args.jobs) as pool:
        list(pool.map(lambda job: run_one(*job, steps[job[0]], args.out), grid))

    rows, hours = [], 0.0
    for algo in args.algos:
        row = [f"{algo.upper().replace('_', '-')} ({steps[algo]:,} steps)"]
        for env in args.envs:
            perf = []
            for seed in args.seeds:
                path = args.out / algo / env / f"seed{seed}" / "results.json"
                if path.exists():
                    result = RunResults.load(path)
                    if result.status == "finished":
                        perf.append(result.final_performance(min(5000, result.total_steps // 2)))
                        hours += result.wall_clock_s / 3600
            mean, std = PAPER[algo][ENVS.index(env)]
            ours = f"{np.mean(perf):.1f} +- {np.std(perf):.1f}" if perf else "n/a"
            row.append(f"{ours} ({mean} +- {std})")
        rows.append(row)
    table = markdown_table(["algorithm"] + args.envs, rows)
    settings = "; ".join(f"{a}: {' '.join(EXTRA[a])}" for a in args.algos if EXTRA.get(a))
    text = (f"Ours: mean +- std over seeds {args.seeds} of the mean return in the last 5000 env steps (the last half "
            f"of shorter runs); settings beyond the recipes' defaults: {settings or 'none'}. "
            f"In brackets the paper's Table 1 (200k steps, 4 seeds). {hours:.2f} CPU-hours in all.\n\n{table}\n")
    print(text)
    (args.out / "table.md").write_text(text)


if __name__ == "__main__":
    main()
