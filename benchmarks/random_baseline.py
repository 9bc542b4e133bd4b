"""The return of a uniform random policy on each env of a sweep (or on env strings given), to set beside a sweep's
results: the floor a learner has to clear.

Each seed ``s`` builds the env as the recipes do (:meth:`torchrl_mbrl.envs.Task.make`, clean: no noise) with the
env seed the recipes derive from ``s`` (``--seed-stream``): ``spawned`` is ``spawn_seeds(s, n)[0]``, the first of
the run's independent streams (the shooting family, MB-MF, iLQG, GPS, ME-TRPO, MB-MPO, SLBO), ``run`` is ``s``
itself (SAC, TD3, SVG, PPO, TRPO, PILCO); ``auto`` picks the one the sweep's recipes share. The first of its
``--episodes`` episodes then starts from the first initial state the recipe's run saw, and so on. Actions are drawn
uniformly from the env's action spec (TorchRL's ``RandomPolicy``), torch's RNG seeded with the env seed.

    python benchmarks/random_baseline.py benchmarks/sweeps/gym_pets.yaml --episodes 10
    python benchmarks/random_baseline.py --envs Pendulum gym:Pendulum-v1 --seeds 3 --episodes 5 --name pendulums

It writes ``<out>/<name>/random.md`` (the command at its top; a table of env, seeds, episodes, mean ± std over
all the episodes, min, max) and ``random.csv`` beside it (plain numbers), which
``python -m torchrl_mbrl.bench report ... baselines=<out>/<name>/random.csv`` sets beside ours in the overview.
``--out`` defaults to ``benchmarks/results``, ``--name`` to the sweep's name.
"""
from __future__ import annotations

import argparse
import csv
import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import yaml
from torchrl.envs.utils import RandomPolicy

import torchrl_mbrl.suite  # noqa: F401 - registers the suite's envs by name
from torchrl_mbrl.envs.tasks import TASK_FORMS, get_task, task_problem
from torchrl_mbrl.seeding import spawn_seeds

SEED_STREAMS = ("auto", "spawned", "run")
#: the recipes (harness names) whose env gets the run seed itself; every other recipe seeds it with the first of
#: ``spawn_seeds(seed, n)``
RUN_SEED_RECIPES = ("sac", "td3", "svg", "ppo", "trpo", "pilco")
#: the cap on an episode's steps where the env names no horizon
DEFAULT_MAX_STEPS = 1000


@dataclass
class Baseline:
    """The random policy's episode returns on one env."""

    env: str
    seeds: list[int]
    returns: list[float]  # every episode, seed by seed

    @property
    def row(self) -> list:
        values = np.asarray(self.returns, dtype=float)
        return [self.env, len(self.seeds), len(values), float(values.mean()), float(values.std()),
                float(values.min()), float(values.max())]


def env_seed(seed: int, stream: str) -> int:
    """The env seed a recipe derives from the run seed ``seed`` (``stream``: ``spawned`` or ``run``).

    Examples:
        >>> env_seed(3, "run"), env_seed(0, "spawned") == spawn_seeds(0, 3)[0] == spawn_seeds(0, 5)[0]
        (3, True)
    """
    if stream not in ("spawned", "run"):
        raise ValueError(f"unknown seed stream {stream!r}; valid: spawned, run")
    return seed if stream == "run" else spawn_seeds(seed, 1)[0]  # a SeedSequence's first child, whatever n


def stream_of(algos: list[str]) -> str:
    """The env seed stream the recipes ``algos`` share; a one-line error where they differ."""
    streams = {("run" if algo in RUN_SEED_RECIPES else "spawned") for algo in algos}
    if len(streams) != 1:
        raise ValueError(f"the sweep's recipes {', '.join(algos)} seed their envs differently: pass --seed-stream "
                         f"spawned or --seed-stream run")
    return streams.pop()


def random_returns(env_name: str, seeds: list[int], episodes: int, *, stream: str = "spawned",
                   max_steps: int = DEFAULT_MAX_STEPS, device: str | torch.device = "cpu") -> Baseline:
    """``episodes`` episodes of a uniform random policy per seed on ``env_name``, each seed's env built as a
    recipe's run of that seed builds it.

    Episodes end when the env says done, or after the task's horizon (``max_steps`` where it has none).

    Examples:
        >>> b = random_returns("gym:Pendulum-v1", [0], 2)
        >>> len(b.returns), b.returns == random_returns("gym:Pendulum-v1", [0], 2).returns
        (2, True)
    """
    task = get_task(env_name)
    steps = task.horizon or max_steps
    returns = []
    for seed in seeds:
        env = task.make(seed=env_seed(seed, stream), device=device)
        torch.manual_seed(env_seed(seed, stream))  # the random policy's draws (the action spec's rand)
        policy = RandomPolicy(env.action_spec)
        with torch.no_grad():
            for _ in range(episodes):  # each rollout resets: the env's next initial state, as in a run
                rollout = env.rollout(steps, policy, break_when_any_done=True)
                returns.append(float(rollout["next", "reward"].sum()))
        env.close()
    return Baseline(task.name, list(seeds), returns)


def write_tables(baselines: list[Baseline], folder: Path, command: str, stream: str) -> Path:
    """``random.md`` (the command on top) and ``random.csv`` in ``folder``; returns the Markdown's path."""
    folder.mkdir(parents=True, exist_ok=True)
    header = ["env", "seeds", "episodes", "mean", "std", "min", "max"]
    with open(folder / "random.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        writer.writerows(b.row for b in baselines)
    lines = ["| env | seeds | episodes | mean ± std | min | max |", "|---|---|---|---|---|---|"]
    for b in baselines:
        env, seeds, n, mean, std, low, high = b.row
        lines.append(f"| {env} | {seeds} | {n} | {mean:.1f} ± {std:.1f} | {low:.1f} | {high:.1f} |")
    text = (f"# A uniform random policy\n\nGenerated by `benchmarks/random_baseline.py`; regenerate it, never edit it by "
            f"hand:\n\n    {command}\n\nThe return of episodes of uniform random actions, each seed's env seeded as "
            f"the recipes seed it (the `{stream}` stream); mean ± std over all the episodes of all the seeds.\n\n"
            + "\n".join(lines) + "\n")
    path = folder / "random.md"
    path.write_text(text)
    return path


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sweep", nargs="?", type=Path, help="a sweep file (its envs, seeds, algos and name)")
    parser.add_argument("--envs", nargs="+", metavar="ENV", help=f"env strings instead of a sweep's ({TASK_FORMS})")
    parser.add_argument("--seeds", type=int, default=None, help="seeds 0..N-1 (default: the sweep's, else 3)")
    parser.add_argument("--episodes", type=int, default=10, help="episodes per seed (default 10)")
    parser.add_argument("--seed-stream", choices=SEED_STREAMS, default="auto",
                        help="how the recipes seed their env from the run seed (default: the sweep's recipes', "
                             "else spawned)")
    parser.add_argument("--max-steps", type=int, default=DEFAULT_MAX_STEPS,
                        help=f"episode cap where the env has no horizon (default {DEFAULT_MAX_STEPS})")
    parser.add_argument("--name", help="the results folder's name (default: the sweep's name)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"), help="default benchmarks/results")
    args = parser.parse_args(argv)
    sweep = {}
    if args.sweep is not None:
        if not args.sweep.is_file():
            parser.error(f"no sweep file {args.sweep}")
        sweep = yaml.safe_load(args.sweep.read_text()) or {}
    elif not args.envs:
        parser.error("give a sweep file or --envs")
    args.envs = args.envs or sweep.get("envs") or parser.error(f"{args.sweep} names no envs")
    for env in args.envs:
        problem = task_problem(env)
        if problem is not None:
            parser.error(problem)
    seeds = sweep.get("seeds", 3) if args.seeds is None else args.seeds
    args.seed_list = list(range(seeds)) if isinstance(seeds, int) else list(seeds)
    if not args.seed_list or any(not isinstance(s, int) or s < 0 for s in args.seed_list):
        parser.error(f"seeds must be a count >= 1 or a list of seeds >= 0, got {seeds!r}")
    for key in ("episodes", "max_steps"):
        if getattr(args, key) < 1:
            parser.error(f"--{key.replace('_', '-')} {getattr(args, key)}: expected an integer >= 1")
    if args.seed_stream == "auto":
        try:
            args.seed_stream = stream_of(sweep["algos"]) if sweep.get("algos") else "spawned"
        except ValueError as exc:
            parser.error(str(exc))
    args.name = args.name or sweep.get("name") or parser.error("name the results folder: --name")
    return args


def main(argv: list[str] | None = None) -> Path:
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    torch.set_num_threads(1)
    baselines = [random_returns(env, args.seed_list, args.episodes, stream=args.seed_stream, max_steps=args.max_steps)
                 for env in args.envs]
    command = shlex.join(["python", "benchmarks/random_baseline.py", *argv])
    path = write_tables(baselines, args.out / args.name, command, args.seed_stream)
    print(path.read_text())
    print(f"written to {path} and {path.with_suffix('.csv')}")
    return path


if __name__ == "__main__":
    main()
