"""The cost of a run's per-step progress: policy calls through ``run.time_actions`` and a DynamicsTrainer fit, with
the progress bar listening against a baseline measured in the same run.

Rows, interleaved repetition by repetition so that a slower moment of the machine hits every row alike:
  * ``--calls`` calls of a small policy (an MLP, one env): bare (for reference); in an ``ActionTimer`` that
    reports nothing (the baseline: ``run.time_actions`` before it moved the bar); wrapped by ``run.time_actions``
    outside ``with run:`` (a report nobody hears), and inside ``with run:`` with the bar on, and with it off (the
    periodic log line instead);
  * a ``DynamicsTrainer.fit`` of a small ensemble: nobody listening (the baseline), and inside ``with run:`` with
    the bar on (a report per epoch).
Each row is the median of ``--repeats`` repetitions and its ratio to its baseline. The bar draws into a buffer, not
the terminal, so the terminal's speed is not measured.

    python benchmarks/progress_overhead.py              # about 20 s
    python benchmarks/progress_overhead.py --calls 5000 --repeats 9
"""
from __future__ import annotations

import argparse
import io
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from tqdm import tqdm

from timing import markdown_table
from torchrl_mbrl.modules import EnsembleWorldModel
from torchrl_mbrl.record import ActionTimer, Run
from torchrl_mbrl.trainers import DynamicsTrainer

OBS, ACT = 17, 6


def cpu_model() -> str:
    try:
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown (no lscpu)"
    return next((line.split(":", 1)[1].strip() for line in out.splitlines() if line.startswith("Model name")), "unknown")


def make_run(folder: Path, name: str, show: bool) -> Run:
    run = Run(folder / name, algorithm="bench", env="none", seed=0, total_steps=10**9, logger="none", progress=show)
    if show:  # drawn into a buffer: the bar's own work is timed, not the terminal's
        run.progress.bar = tqdm(total=run.results.total_steps, file=io.StringIO(), unit="step")
    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=2000, help="policy calls per repetition")
    parser.add_argument("--rows", type=int, default=2000, help="transitions of the model fit")
    parser.add_argument("--epochs", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"CPU: {cpu_model()}; torch threads: {torch.get_num_threads()}; torch {torch.__version__}")

    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(OBS, 64), torch.nn.Tanh(), torch.nn.Linear(64, ACT))
    policy = TensorDictModule(net, in_keys=["observation"], out_keys=["action"])
    obs = TensorDict(observation=torch.randn(OBS))
    data = TensorDict(observation=torch.randn(args.rows, OBS), action=torch.randn(args.rows, ACT), batch_size=[args.rows])
    data["next", "observation"] = data["observation"] + 0.1 * data["action"].sum(-1, keepdim=True)

    folder = Path(tempfile.mkdtemp(prefix="progress_overhead_"))
    runs = {"bar on": make_run(folder, "on", True), "bar off": make_run(folder, "off", False),
            "not listening": make_run(folder, "quiet", False)}
    wrapped = {name: run.time_actions(policy) for name, run in runs.items()}

    def act(module, run: Run | None):
        def go():
            if run is None:
                for _ in range(args.calls):
                    module(obs)
                return
            with run:
                for _ in range(args.calls):
                    module(obs)
        return go

    def fit(run: Run | None):
        def go():
            model = EnsembleWorldModel(OBS, ACT, num_members=3, hidden_sizes=(64, 64))
            trainer = DynamicsTrainer(model, epochs=args.epochs, holdout_ratio=0.0, batch_size=64, seed=0)
            if run is None:
                trainer.fit(data)
                return
            with run:
                trainer.fit(data)
        return go

    acting = {
        "bare policy": act(policy, None),
        "ActionTimer, no report (baseline)": act(ActionTimer(policy), None),
        "time_actions, outside `with run:`": act(wrapped["not listening"], None),
        "time_actions, bar on": act(wrapped["bar on"], runs["bar on"]),
        "time_actions, bar off (log line)": act(wrapped["bar off"], runs["bar off"]),
    }
    fitting = {"fit, nobody listening (baseline)": fit(None), "fit, bar on": fit(runs["bar on"])}
    rows = {**acting, **fitting}
    times = {name: [] for name in rows}
    for fn in rows.values():  # warm-up
        fn()
    for _ in range(args.repeats):
        for name, fn in rows.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    medians = {name: statistics.median(t) for name, t in times.items()}
    table = []
    groups = ((acting, "ActionTimer, no report (baseline)", args.calls, 1e6, "us per call"),
              (fitting, "fit, nobody listening (baseline)", args.epochs, 1e3, "ms per epoch"))
    for group, baseline, per, scale, unit in groups:
        for name in group:
            table.append([name, f"{medians[name] / per * scale:.2f} {unit}", f"{medians[name] / medians[baseline]:.3f}"])
    print(f"{args.calls} policy calls, a fit of {args.rows} rows x {args.epochs} epochs; median of {args.repeats}\n")
    print(markdown_table(["row", "time", "ratio to baseline"], table))
    moved = runs["bar on"].progress.position
    print(f"\nthe bar-on run counted {moved} steps from its timed policy (the bar moved per action)")
    for run in runs.values():
        run.finish()


if __name__ == "__main__":
    main()
