"""The README's main job, over seeds: the command is read from the README itself (its first code block that runs a
recipe), so what this measures is what a newcomer runs.

    python benchmarks/main_job.py --seeds 0 1 2 3 4 --jobs 2 --out benchmarks/results/main_job

Each seed runs the command with ``seed=`` and ``run_dir=`` replaced, ``--jobs`` at a time, each at ``--threads``
torch threads (keep jobs x threads within the idle cores); the episode returns of every seed go to
``<out>/seeds.csv`` (``seed,episode,step,return``) and a table to ``<out>/seeds.md``, with the command and the CPU
it ran on. The seconds are each run's wall clock with its neighbours running: a cost, not a benchmark.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shlex
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def readme_main_job(readme: Path = ROOT / "README.md") -> list[str]:
    """The recipe command of the README's main job (the part after the install steps), as argv."""
    blocks = re.findall(r"```bash\n(.*?)\n```", readme.read_text(), flags=re.S)
    for block in blocks:
        for step in block.split("&&"):
            argv = shlex.split(step)
            if len(argv) > 1 and argv[0] == "python" and argv[1].startswith("recipes/"):
                return argv
    raise ValueError(f"{readme} has no code block that runs a recipe")


def with_overrides(argv: list[str], **values) -> list[str]:
    """``argv`` with ``key=value`` overrides replaced (or added where the command has none)."""
    out = [a for a in argv if a.split("=", 1)[0] not in values]
    return out + [f"{k}={v}" for k, v in values.items()]


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--jobs", type=int, default=1, help="runs at a time")
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "main_job")
    args = parser.parse_args()
    command = readme_main_job()
    args.out.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads), "MKL_NUM_THREADS": str(args.threads)}
    def run(seed: int) -> dict:
        run_dir = args.out / "runs" / f"seed{seed}"
        argv = [sys.executable, *with_overrides(command[1:], seed=seed, run_dir=run_dir, progress="false",
                                                resume="true")]
        subprocess.run(argv, cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
        results = json.loads((run_dir / "results.json").read_text())
        print(f"seed {seed}: {', '.join(f'{r:.1f}' for r in results['episode_returns'])}  "
              f"({results['wall_clock_s']:.0f} s)", flush=True)
        return results

    with ThreadPoolExecutor(args.jobs) as pool:  # each run is its own process
        runs = list(pool.map(run, args.seeds))
    rows, table = [], []
    for seed, results in zip(args.seeds, runs):
        returns = results["episode_returns"]
        rows += [f"{seed},{i},{s},{r}" for i, (s, r) in enumerate(zip(results["episode_steps"], returns))]
        table.append(f"| {seed} | {', '.join(f'{r:.0f}' for r in returns)} | {min(returns[-2:]):.1f} | "
                     f"{results['wall_clock_s']:.0f} |")
    (args.out / "seeds.csv").write_text("seed,episode,step,return\n" + "\n".join(rows) + "\n")
    header = [
        "# The README's main job over seeds", "",
        f"Command (from README.md, `seed` and `run_dir` replaced): `{shlex.join(command)}`", "",
        f"`python benchmarks/main_job.py --seeds {' '.join(map(str, args.seeds))} --threads {args.threads} "
        f"--jobs {args.jobs}`, on {cpu_name()}, {args.threads} torch thread(s) per run, {args.jobs} run(s) at a time "
        "(the seconds are each run's wall clock beside its neighbours).", "",
        "| seed | episode returns (of 200) | the lower of the last two | seconds |", "|---|---|---|---|",
    ]
    (args.out / "seeds.md").write_text("\n".join(header + table) + "\n")


if __name__ == "__main__":
    main()
