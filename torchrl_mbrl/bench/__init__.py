"""The benchmark harness: sweeps of recipes x envs x seeds (and noise, early-termination and hyper-parameter
axes) on a local pool, Ray or Slurm; the paper's metrics; reports shaped like the paper's tables.

Command line: ``python -m torchrl_mbrl.bench run|status|report key=value ...`` (see ``__main__``).
"""
from __future__ import annotations

from torchrl_mbrl.extras import require

# checked before anything imports them, so a core install hears of the harness's extra (it holds the recipes')
for _module in ("yaml", "omegaconf", "hydra"):
    require(_module, "bench", what="torchrl_mbrl.bench")

from torchrl_mbrl.bench.config import LAUNCHERS, SCHEMES, SweepConfig, load_sweep_config, parse_overrides
from torchrl_mbrl.bench.grid import Job, expand_grid, variant_name
from torchrl_mbrl.bench.jobs import job_status, run_job
from torchrl_mbrl.bench.metrics import action_seconds, final_performance, learning_curve, mean_std, real_time
from torchrl_mbrl.bench.report import collect_runs, paper_results, write_report
from torchrl_mbrl.bench.sweep import SweepSummary, run_sweep

__all__ = [
    "LAUNCHERS", "SCHEMES", "Job", "SweepConfig", "SweepSummary", "action_seconds", "collect_runs", "expand_grid",
    "final_performance", "job_status", "learning_curve", "load_sweep_config", "mean_std", "paper_results",
    "parse_overrides", "real_time", "run_job", "run_sweep", "variant_name", "write_report",
]
