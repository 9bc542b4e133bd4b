"""The run's CSV logs: one file per metric under ``run_dir/logs/scalars``, ``step,value`` rows after a header, and
the cut a resume makes so that no row is logged twice."""
from __future__ import annotations

from pathlib import Path

from torchrl.record.loggers.csv import CSVExperiment, CSVLogger

__all__ = ["CSV_HEADER", "CSVLog", "csv_rows", "truncate_csv_logs"]

#: the first line of each metric's CSV log
CSV_HEADER = "step,value\n"


class _HeaderedCSVExperiment(CSVExperiment):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._headed: set[str] = set()  # the metrics whose file this logger has seen: one check per file

    def add_scalar(self, name: str, value: float, global_step: int | None = None) -> None:
        if name not in self._headed:
            path = Path(self.log_dir, "scalars", f"{name}.csv")
            if not path.exists() or path.stat().st_size == 0:  # a new file, or one a resume emptied
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(CSV_HEADER)
            self._headed.add(name)
        super().add_scalar(name, value, global_step)


class CSVLog(CSVLogger):
    """TorchRL's CSVLogger, each metric's file (``logs/scalars/<metric>.csv``) opening with a ``step,value``
    header."""

    def _create_experiment(self) -> CSVExperiment:
        return _HeaderedCSVExperiment(str(Path(self.log_dir, self.exp_name)), video_format=self.video_format,
                                      video_fps=self.video_fps)


def csv_rows(run_dir: Path) -> dict[str, int]:
    """Rows written so far to each CSV log (relative path: count), the cut a resume truncates back to."""
    root = run_dir / "logs" / "scalars"
    if not root.exists():
        return {}
    counts = {}
    for path in root.rglob("*.csv"):
        with open(path) as f:
            counts[str(path.relative_to(root))] = sum(1 for _ in f)
    return counts


def truncate_csv_logs(run_dir: Path, step: int, rows: dict[str, int] | None = None) -> None:
    """Drop CSV rows written after the checkpoint, so the resumed run's logs have no duplicates: each file back
    to the rows it had at the checkpoint (``rows``; a file made since is emptied), whatever its rows are indexed
    by (env steps, or a model's epochs). A checkpoint from before that record cuts at env step ``step``."""
    root = run_dir / "logs" / "scalars"
    for path in root.rglob("*.csv"):
        lines = path.read_text().splitlines(keepends=True)
        if rows is not None:
            kept = lines[: rows.get(str(path.relative_to(root)), 0)]
        else:
            kept = [line for line in lines
                    if line == CSV_HEADER or (line.strip() and int(float(line.split(",")[0])) <= step)]
        path.write_text("".join(kept))
