"""A training run's logs: the per-episode ``metrics.csv``, the run's ``summary.json`` totals."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tactinsert import atomic_io

if TYPE_CHECKING:  # annotations only: the trainer imports this module
    from tactinsert.training.trainer import Trainer

METRIC_FIELDS = (
    "episode",
    "attempts_total",
    "env",
    "object",
    "reward",
    "success",
    "attempts",
    "stage",
    "stage_name",
    "actor_frozen",
    "critic_loss",
    "actor_loss",
    "seconds_env",
    "seconds_update",
    "acted",
)


def write_metrics(out: Path, rows: list[dict]) -> None:
    """Write ``rows`` (one per episode) to ``out/metrics.csv``, atomically."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=METRIC_FIELDS, extrasaction="ignore")
    w.writeheader()
    for row in rows:
        w.writerow(row)
    atomic_io.write_text(out / "metrics.csv", buf.getvalue())


def summary(trainer: Trainer) -> dict[str, Any]:
    """Totals of a run: counts, success, wall time split (env vs updates)."""
    m = trainer.metrics
    return {
        "config": trainer.cfg.name,
        "episodes": trainer.episode,
        "attempts_total": trainer.attempts_total,
        "finished": trainer.finished,
        "stage": trainer.curriculum.stage,
        "curriculum_history": trainer.curriculum.history,
        "success_rate_last_30": float(np.mean([r["success"] for r in m[-30:]])) if m else None,
        "seconds": trainer.seconds,
        "cpu_seconds": trainer.cpu_seconds,
        "bootstrap": None
        if trainer.bootstrap_result is None
        else {k: v for k, v in trainer.bootstrap_result.items() if k != "epoch_losses"},
        "calibration": None
        if trainer.calibration is None
        else {k: v for k, v in trainer.calibration.items() if k != "curves"},
    }


def run_finished(run: Path) -> bool:
    """Whether the trainer says the run in ``run`` finished (its summary.json), not stopped by
    Ctrl-C. Without a summary (another trainer) a normal return counts as finished."""
    s = run / "summary.json"
    if not s.is_file():
        return True
    try:
        return bool(json.loads(s.read_text()).get("finished", True))
    except (OSError, json.JSONDecodeError):
        return False


def read_metrics(run: str | Path) -> list[dict[str, str]]:
    """The rows of the run folder's ``metrics.csv``, one dict per episode (values as text)."""
    with open(Path(run) / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))
