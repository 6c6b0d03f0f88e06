"""What the Ray tests share: a tiny sweep on the fake env, its serial reference, comparisons."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import torch

from tactinsert.execution.sweep import EVAL_DIR, SweepSpec, run_trial, trial_key
from tactinsert.training.checkpoints import load_checkpoint
from test_training import tiny

# The columns of metrics.csv that the training determines (the others are wall times).
TRAINED_COLUMNS = (
    "episode",
    "attempts_total",
    "env",
    "object",
    "reward",
    "success",
    "attempts",
    "stage",
    "critic_loss",
    "actor_loss",
)


def tiny_base(budget: int = 30) -> dict:
    """The tests' tiny RL* on the fake env, checkpointing every 3 episodes whatever the time
    (so that a kill mid-training finds a checkpoint to resume), as ``TrainConfig.to_dict``."""
    cfg = tiny("rl_star", budget=budget)
    cfg = dataclasses.replace(cfg, run=dataclasses.replace(cfg.run, checkpoint_min_seconds=0.0))
    return cfg.to_dict()


def tiny_spec(out: Path, seeds: tuple[int, ...] = (0, 1)) -> SweepSpec:
    """Two tiny trainings (two seeds) with an evaluation of 4 trials on two objects each."""
    return SweepSpec(
        out=out,
        configs=("tiny",),
        seeds=seeds,
        fake_env=True,
        trials=4,
        objects=("cylinder", "cuboid"),
        bases={"tiny": tiny_base()},
        report_every=2,
    )


def serial_reference(spec: SweepSpec, out: Path) -> SweepSpec:
    """Run every trial of ``spec`` in this process into ``out`` (no Ray); return that spec."""
    ref = dataclasses.replace(spec, out=out)
    for point in ref.points():
        run_trial(point, ref.common())
    return ref


_REFERENCE: dict[str, SweepSpec] = {}


def shared_reference(tmp_path_factory) -> SweepSpec:
    """The serial reference of ``tiny_spec``, run once per pytest run (both Ray modules
    compare against it)."""
    if "tiny" not in _REFERENCE:
        spec = tiny_spec(Path("unused"))
        _REFERENCE["tiny"] = serial_reference(spec, tmp_path_factory.mktemp("serial"))
    return _REFERENCE["tiny"]


def _rows(path: Path, columns: tuple[str, ...] | None = None) -> list[list[str]]:
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    return [[r[c] for c in (columns or tuple(r))] for r in rows]


def assert_same_trials(a: SweepSpec, b: SweepSpec) -> None:
    """The two sweeps trained the same networks (every tensor equal), logged the same episodes
    and evaluated the same trials (every field of trials.csv equal)."""
    for point in a.points():
        ra, rb = a.out / "runs" / trial_key(point), b.out / "runs" / trial_key(point)
        assert _rows(ra / "metrics.csv", TRAINED_COLUMNS) == _rows(
            rb / "metrics.csv", TRAINED_COLUMNS
        )
        pa = load_checkpoint(ra / "checkpoint.pt")["agent"]["actor"]
        pb = load_checkpoint(rb / "checkpoint.pt")["agent"]["actor"]
        assert pa.keys() == pb.keys()
        for k in pa:
            assert torch.equal(pa[k], pb[k]), (point, k)
        ta, tb = _rows(ra / EVAL_DIR / "trials.csv"), _rows(rb / EVAL_DIR / "trials.csv")
        assert len(ta) == a.trials * len(a.objects) and ta == tb, point
