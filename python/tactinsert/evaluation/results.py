"""Evaluation results: trial records, per-object summaries, their CSV/JSON files, the journal."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tactinsert import atomic_io, paper
from tactinsert.evaluation.protocol import EvalConfig
from tactinsert.evaluation.statistics import wilson_interval
from tactinsert.evaluation.tables import markdown_table

TRIAL_FIELDS: tuple[str, ...] = (
    "policy",
    "object",
    "trial",
    "x0",
    "y0",
    "theta0",
    "env_seed",
    "success",
    "attempts",
    "outcome",
    "x_final",
    "y_final",
    "theta_final",
    "return",
    "inserted_truth",
)


SUMMARY_FIELDS: tuple[str, ...] = (
    "policy",
    "object",
    "novel",
    "trials",
    "successes",
    "success_rate",
    "ci_low",
    "ci_high",
    "mean_attempts",
    "diverged",
    "max_attempts",
    "unstable",
    "first_attempt",
    "confirmed",
)


# The file of an evaluation's trials as they finish (``evaluate(journal=...)``): its first line
# says what the evaluation is, each next line is one trial.
TRIALS_JOURNAL = "trials.jsonl"


# --------------------------------------------------------------------------- records
@dataclass
class TrialRecord:
    """One trial, for the table and for the failure analysis."""

    policy: str
    object: str
    trial: int
    x0: float
    y0: float
    theta0: float
    env_seed: int
    success: bool
    attempts: int
    outcome: str  # "success" | "diverged" | "max_attempts" | "unstable"
    x_final: float
    y_final: float
    theta_final: float
    ret: float  # the episode return (sum of rewards)
    # The simulator's truth of the last attempt (did the object reach the insertion depth),
    # beside the success that the slip detector decided as on the real robot; None where the
    # env reports no truth.
    inserted_truth: bool | None = None

    def row(self) -> dict[str, Any]:
        """The trial as a row of ``trials.csv``: ``ret`` named ``return``, the booleans as 0/1,
        an unknown ``inserted_truth`` empty."""
        d = asdict(self)
        d["return"] = d.pop("ret")
        d["success"] = int(self.success)
        d["inserted_truth"] = "" if self.inserted_truth is None else int(self.inserted_truth)
        return d


@dataclass
class ObjectResult:
    """Per-object summary: success rate (fraction) with its Wilson interval, mean attempts."""

    policy: str
    object: str
    novel: bool
    trials: int
    successes: int
    success_rate: float
    ci_low: float
    ci_high: float
    mean_attempts: float  # over successful trials; NaN if none succeeded
    diverged: int
    max_attempts: int
    unstable: int
    # Successes at the env's first attempt (made in reset, before any action). By common random
    # numbers they are the same trials for every policy: the floor any policy gets for free.
    first_attempt: int = 0
    # Successes the simulator confirms (the object really reached the insertion depth at the
    # last attempt); -1 where the trials carry no truth. The rest are the slip detector's misses.
    confirmed: int = -1

    @classmethod
    def from_trials(cls, policy: str, obj: str, records: Sequence[TrialRecord]) -> ObjectResult:
        """The summary of ``policy``'s trials ``records`` on the object ``obj``."""
        n = len(records)
        k = sum(r.success for r in records)
        lo, hi = wilson_interval(k, n, paper.CONFIDENCE)
        att = [r.attempts for r in records if r.success]
        return cls(
            policy=policy,
            object=obj,
            novel=obj in paper.NOVEL_OBJECTS,
            trials=n,
            successes=k,
            success_rate=k / n if n else math.nan,
            ci_low=lo,
            ci_high=hi,
            mean_attempts=float(np.mean(att)) if att else math.nan,
            diverged=sum(r.outcome == "diverged" for r in records),
            max_attempts=sum(r.outcome == "max_attempts" for r in records),
            unstable=sum(r.outcome == "unstable" for r in records),
            first_attempt=sum(r.success and r.attempts == 1 for r in records),
            confirmed=(
                sum(bool(r.success and r.inserted_truth) for r in records)
                if records and all(r.inserted_truth is not None for r in records)
                else -1
            ),
        )


@dataclass
class EvalResult:
    """One policy's evaluation: per-object results, the trials, and what produced them."""

    policy: str
    config: EvalConfig
    objects: list[ObjectResult]
    trials: list[TrialRecord]
    source: dict[str, Any] = field(default_factory=dict)  # checkpoint path and sha256, ...
    wall_s: float = math.nan

    def by_object(self) -> dict[str, ObjectResult]:
        """The per-object summaries keyed by object name."""
        return {r.object: r for r in self.objects}

    def mean_success(self, objects: Iterable[str]) -> float:
        """Unweighted mean success rate (fraction) over ``objects`` (those evaluated)."""
        d = self.by_object()
        vals = [d[o].success_rate for o in objects if o in d]
        return float(np.mean(vals)) if vals else math.nan

    def summary(self) -> dict[str, Any]:
        """The JSON-able summary (no per-trial records); the wall time sits under ``meta``."""
        return {
            "policy": self.policy,
            "protocol": self.config.protocol(),
            "source": self.source,
            "objects": [asdict(r) for r in self.objects],
            "mean_success_training": self.mean_success(paper.TRAINING_OBJECTS),
            "mean_success_novel": self.mean_success(paper.NOVEL_OBJECTS),
            "meta": {"wall_s": self.wall_s},
        }

    def write(self, out: str | Path) -> dict[str, Path]:
        """Write trials.csv, summary.csv, summary.json and table.md atomically into ``out``.

        summary.json is written last: its presence means the evaluation is complete.
        """
        out = Path(out)
        paths = {
            "trials": out / "trials.csv",
            "summary_csv": out / "summary.csv",
            "table": out / "table.md",
            "summary": out / "summary.json",
        }
        atomic_io.write_text(
            paths["trials"], _csv_text(TRIAL_FIELDS, (t.row() for t in self.trials))
        )
        atomic_io.write_text(
            paths["summary_csv"],
            _csv_text(SUMMARY_FIELDS, (_fmt_row(asdict(r)) for r in self.objects)),
        )
        atomic_io.write_text(paths["table"], markdown_table([self]))
        atomic_io.write_json(paths["summary"], _nan_to_none(self.summary()))
        return paths


def _fmt_row(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (int(v) if isinstance(v, bool) else v) for k, v in d.items()}


def _csv_text(fields: Sequence[str], rows: Iterable[Mapping[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(fields), lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in row.items()})
    return buf.getvalue()


def _nan_to_none(obj: Any) -> Any:
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _nan_to_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_nan_to_none(v) for v in obj]
    return obj


def load_result(out: str | Path) -> EvalResult:
    """Read an evaluation written by :meth:`EvalResult.write` (summary.json and trials.csv)."""
    out = Path(out)
    s = json.loads((out / "summary.json").read_text())
    proto = dict(s["protocol"])
    proto["objects"] = tuple(proto["objects"])
    cfg = EvalConfig(**proto)
    objs = [
        ObjectResult(**{k: (math.nan if v is None else v) for k, v in o.items()})
        for o in s["objects"]
    ]
    trials: list[TrialRecord] = []
    tpath = out / "trials.csv"
    if tpath.exists():
        with tpath.open(newline="") as f:
            for row in csv.DictReader(f):
                trials.append(
                    TrialRecord(
                        policy=row["policy"],
                        object=row["object"],
                        trial=int(row["trial"]),
                        x0=float(row["x0"]),
                        y0=float(row["y0"]),
                        theta0=float(row["theta0"]),
                        env_seed=int(row["env_seed"]),
                        success=bool(int(row["success"])),
                        attempts=int(row["attempts"]),
                        outcome=row["outcome"],
                        x_final=float(row["x_final"]),
                        y_final=float(row["y_final"]),
                        theta_final=float(row["theta_final"]),
                        ret=float(row["return"]),
                        inserted_truth=(
                            bool(int(row["inserted_truth"]))
                            if row.get("inserted_truth") not in (None, "")
                            else None
                        ),
                    )
                )
    if trials:  # the per-trial records are the source of truth of the summary
        objs = [
            ObjectResult.from_trials(
                s["policy"], o.object, [t for t in trials if t.object == o.object]
            )
            for o in objs
        ]
    wall = s.get("meta", {}).get("wall_s")
    return EvalResult(
        policy=s["policy"],
        config=cfg,
        objects=objs,
        trials=trials,
        source=s.get("source", {}),
        wall_s=math.nan if wall is None else float(wall),
    )


class TrialJournal:
    """The trials of one evaluation as they finish, in an ``atomic_io.AppendLog``: a first
    line that says which evaluation it is (policy name, protocol, source), then one JSON line
    per trial. ``done`` maps (object, trial) to the records found at opening."""

    def __init__(
        self,
        path: str | Path,
        policy: str,
        cfg: EvalConfig,
        source: dict[str, Any],
        replace_other: bool = False,
    ) -> None:
        self.log = atomic_io.AppendLog(path)
        self.header = json.loads(
            json.dumps(
                {"policy": policy, "protocol": cfg.protocol(), "source": source},
                default=_plain,
            )
        )
        self.done: dict[tuple[str, int], TrialRecord] = {}
        if not self.log.lines:
            return
        problem = None
        try:
            first = json.loads(self.log.lines[0])
            records = [TrialRecord(**json.loads(line)) for line in self.log.lines[1:]]
            theirs = first.get("evaluation") if isinstance(first, dict) else None
            if theirs != self.header:
                problem = (
                    f"{self.log.path.parent} holds an evaluation with other arguments "
                    f"({_differences(theirs, self.header)})"
                )
        except (json.JSONDecodeError, TypeError) as exc:
            problem = f"{self.log.path}: not an evaluation's trials ({exc})"
        if problem is not None and replace_other:
            self.log.path.unlink()
            self.log = atomic_io.AppendLog(path)
            return
        if problem is not None:
            raise ValueError(f"{problem}; use another --out or delete it")
        self.done = {(r.object, r.trial): r for r in records}

    def add(self, records: Sequence[TrialRecord]) -> None:
        """Append finished trials to the journal (after its header line, written with the
        first), durably."""
        lines = [json.dumps(asdict(r)) for r in records]
        if not self.log.lines:
            lines.insert(0, json.dumps({"evaluation": self.header}, sort_keys=True))
            self.log.lines.append(lines[0])
        self.log.append(lines)

    def close(self) -> None:
        """Close the journal's file."""
        self.log.close()


def _plain(obj: Any) -> Any:
    """A JSON form of what ``json`` cannot write (numpy values, dataclasses such as a
    RewardConfig in ``env_kwargs``)."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {type(obj).__name__: asdict(obj)}
    return str(obj)


def _differences(theirs: Any, ours: dict[str, Any]) -> str:
    """Which settings differ, e.g. ``protocol.trials 20 there, 30 here``."""
    if not isinstance(theirs, dict):
        return "unreadable settings"
    out = []
    for key in sorted(set(theirs) | set(ours)):
        a, b = theirs.get(key), ours.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += [
                f"{key}.{k} {a.get(k)!r} there, {b.get(k)!r} here"
                for k in sorted(set(a) | set(b))
                if a.get(k) != b.get(k)
            ]
        elif a != b:
            out.append(f"{key} {a!r} there, {b!r} here")
    return "; ".join(out)
