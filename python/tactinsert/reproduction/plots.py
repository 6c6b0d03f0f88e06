"""Figures of the reproduction (matplotlib, Agg backend; PNG files written atomically).

- learning curves per policy from each run's ``metrics.csv``, curriculum stages marked;
- success rate per object and policy, bars with Wilson 95 % intervals, the paper's as markers;
- mean attempts per successful trial, per object and policy;
- the failure analysis: outcome against the initial x, y and theta error.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tactinsert import (
    atomic_io,  # noqa: E402
    paper,
)
from tactinsert.evaluation.results import EvalResult, TrialRecord  # noqa: E402


def save_figure(fig: Any, path: str | Path) -> Path:
    """Write a figure as PNG (atomically) and close it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    atomic_io.write_bytes(path, buf.getvalue())
    return Path(path)


def read_metrics(path: str | Path) -> dict[str, np.ndarray | list[str]]:
    """Columns of a training run's metrics.csv (numeric ones as float arrays)."""
    with Path(path).open(newline="") as f:
        rows = list(csv.DictReader(f))
    cols: dict[str, Any] = {}
    if not rows:
        return cols
    for key in rows[0]:
        vals = [r.get(key, "") for r in rows]
        try:
            cols[key] = np.array([float(v) for v in vals], dtype=np.float64)
        except (TypeError, ValueError):
            if all(v in ("True", "False") for v in vals):
                cols[key] = np.array([v == "True" for v in vals], dtype=np.float64)
            else:
                cols[key] = [str(v) for v in vals]
    return cols


def rolling_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start)."""
    x = np.asarray(x, dtype=np.float64)
    if x.size == 0:
        return x
    c = np.concatenate([[0.0], np.cumsum(x)])
    idx = np.arange(1, x.size + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


def stage_changes(stages: Sequence[Any]) -> list[tuple[int, str]]:
    """(index, stage) where each run of equal stage labels begins."""
    out: list[tuple[int, str]] = []
    prev: Any = object()
    for i, s in enumerate(stages):
        if s != prev:
            out.append((i, str(s)))
            prev = s
    return out


def plot_learning_curves(
    runs: Mapping[str, str | Path], path: str | Path, window: int = 30
) -> Path | None:
    """One panel per policy: rolling success rate and reward against attempts (data points),
    a dashed line and label where each curriculum stage starts, the frozen-actor episodes
    shaded. None if no run has metrics."""
    data = {}
    for name, run in runs.items():
        m = Path(run) / "metrics.csv"
        if m.is_file():
            cols = read_metrics(m)
            if cols.get("episode") is not None and len(cols["episode"]):
                data[name] = cols
    if not data:
        return None
    fig, axes = plt.subplots(len(data), 1, figsize=(8, 2.6 * len(data)), squeeze=False)
    for ax, (name, cols) in zip(axes[:, 0], data.items(), strict=True):
        n = len(cols["episode"])
        x = np.asarray(cols.get("attempts_total", np.arange(1, n + 1)), dtype=np.float64)
        succ = np.asarray(cols.get("success", np.zeros(n)), dtype=np.float64)
        ax.plot(x, 100 * rolling_mean(succ, window), color="tab:blue", label="success %")
        ax.set_ylim(-2, 102)
        ax.set_ylabel("success % (rolling)")
        if "reward" in cols:
            ax2 = ax.twinx()
            ax2.plot(x, rolling_mean(cols["reward"], window), color="tab:orange", alpha=0.8)
            ax2.set_ylabel("episode reward", color="tab:orange")
        frozen = np.asarray(cols.get("actor_frozen", np.zeros(n)), dtype=np.float64) > 0
        if frozen.any():  # the paper's first episodes with the actor frozen
            ax.axvspan(x[0], x[np.flatnonzero(frozen)[-1]], color="grey", alpha=0.15, lw=0)
        stage_key = "stage" if "stage" in cols else ("env" if "env" in cols else None)
        if stage_key is not None:
            stages = cols[stage_key]
            labels = cols.get("stage_name", cols.get("env", stages))
            for i, _ in stage_changes(list(stages)):
                ax.axvline(x[i], color="grey", ls="--", lw=0.8)
                ax.text(x[i], 98, f"{labels[i]} ", va="top", ha="right", rotation=90, fontsize=7)
        ax.set_title(f"{paper.POLICY_LABELS.get(name, name)}: rolling mean over {window} episodes")
    axes[-1, 0].set_xlabel("attempts (data points) so far")
    fig.tight_layout()
    return save_figure(fig, path)


def _grouped(
    results: Sequence[EvalResult], value: str, path: str | Path, ylabel: str, title: str
) -> Path:
    objs = [o for o in paper.TABLE_OBJECTS if any(o in r.by_object() for r in results)]
    width = 0.8 / max(1, len(results))
    fig, ax = plt.subplots(figsize=(max(7, 1.3 * len(objs)), 4))
    xs = np.arange(len(objs))
    for k, r in enumerate(results):
        d = r.by_object()
        off = xs - 0.4 + width * (k + 0.5)
        color = f"C{k}"
        if value == "success":
            v = np.array([100 * d[o].success_rate if o in d else np.nan for o in objs])
            lo = np.array([100 * d[o].ci_low if o in d else np.nan for o in objs])
            hi = np.array([100 * d[o].ci_high if o in d else np.nan for o in objs])
            ax.bar(off, v, width, color=color, label=paper.POLICY_LABELS.get(r.policy, r.policy))
            ax.errorbar(
                off, v, yerr=[v - lo, hi - v], fmt="none", ecolor="black", lw=0.8, capsize=2
            )
            ref = (
                [paper.TABLE_I[r.policy][o].success for o in objs]
                if r.policy in paper.TABLE_I
                else None
            )
        else:
            v = np.array([d[o].mean_attempts if o in d else np.nan for o in objs])
            ax.bar(off, v, width, color=color, label=paper.POLICY_LABELS.get(r.policy, r.policy))
            ref = (
                [paper.TABLE_I[r.policy][o].attempts for o in objs]
                if r.policy in paper.TABLE_I
                else None
            )
        if ref is not None:
            ax.scatter(off, ref, marker="_", s=120, color="black", zorder=3)
    ax.scatter([], [], marker="_", s=120, color="black", label="paper")
    ax.set_xticks(xs, [paper.OBJECT_LABELS.get(o, o) for o in objs], rotation=20, ha="right")
    n_train = sum(o in paper.TRAINING_OBJECTS for o in objs)
    if 0 < n_train < len(objs):
        ax.axvline(n_train - 0.5, color="grey", lw=0.8)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    if value == "success":
        ax.set_ylim(0, 122)  # room for the legend above 100 %
        ax.set_yticks(range(0, 101, 20))
    ax.legend(fontsize=7, ncol=6, loc="upper center")
    fig.tight_layout()
    return save_figure(fig, path)


def plot_success(results: Sequence[EvalResult], path: str | Path) -> Path:
    """Success rate per object and policy with Wilson 95 % intervals; the paper's as dashes."""
    return _grouped(results, "success", path, "success rate %", "Success per object (95 % CI)")


def plot_attempts(results: Sequence[EvalResult], path: str | Path) -> Path:
    """Mean attempts over successful trials per object and policy; the paper's as dashes."""
    return _grouped(
        results, "attempts", path, "attempts per successful trial", "Attempts to insert"
    )


def plot_failures(trials: Sequence[TrialRecord], path: str | Path, title: str = "") -> Path:
    """Outcome against the initial error: x-y scatter, |theta| against |(x, y)|, and the
    success rate in bins of |theta| and of |(x, y)| (the paper: failures when both are large)."""
    x = np.array([t.x0 for t in trials]) * 1000
    y = np.array([t.y0 for t in trials]) * 1000
    th = np.degrees(np.array([t.theta0 for t in trials]))
    ok = np.array([t.success for t in trials], dtype=bool)
    r = np.hypot(x, y)
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for mask, c, lab in ((ok, "tab:green", "success"), (~ok, "tab:red", "failure")):
        axes[0].scatter(x[mask], y[mask], s=6, c=c, label=f"{lab} ({mask.sum()})", alpha=0.7)
        axes[1].scatter(r[mask], np.abs(th[mask]), s=6, c=c, alpha=0.7)
    axes[0].set_xlabel("initial x error (mm)")
    axes[0].set_ylabel("initial y error (mm)")
    axes[0].set_aspect("equal")
    axes[0].legend(fontsize=7)
    axes[1].set_xlabel("initial |(x, y)| error (mm)")
    axes[1].set_ylabel("initial |theta| error (deg)")
    for vals, lab, col in (
        (np.abs(th), "|theta| (deg)", "tab:purple"),
        (r, "|(x, y)| (mm)", "tab:blue"),
    ):
        if vals.size == 0:
            continue
        edges = np.linspace(0, max(vals.max(), 1e-9), 6)
        idx = np.clip(np.digitize(vals, edges) - 1, 0, len(edges) - 2)
        rate = [
            100 * ok[idx == b].mean() if np.any(idx == b) else np.nan for b in range(len(edges) - 1)
        ]
        mids = 0.5 * (edges[1:] + edges[:-1]) / max(edges[-1], 1e-9)
        axes[2].plot(mids, rate, "o-", color=col, label=f"binned by {lab}")
    axes[2].set_xlabel("initial error, fraction of its range")
    axes[2].set_ylabel("success %")
    axes[2].set_ylim(-2, 102)
    axes[2].legend(fontsize=7)
    fig.suptitle(title or "Outcome against the initial error")
    fig.tight_layout()
    return save_figure(fig, path)


def failure_table(trials: Sequence[TrialRecord]) -> dict[str, float]:
    """Success rates (%) of the four quadrants of (large |theta|, large |(x, y)|), each split
    where it halves the protocol's uniform distribution (|theta| at half its range, |(x, y)| at
    the radius of a circle of half the square's area): the paper says failures gather where
    both are large."""
    th = np.abs(np.array([t.theta0 for t in trials]))
    r = np.hypot(np.array([t.x0 for t in trials]), np.array([t.y0 for t in trials]))
    ok = np.array([t.success for t in trials], dtype=bool)
    if ok.size == 0:
        return {}
    th_cut = paper.EVAL_THETA_RANGE / 2
    r_cut = paper.EVAL_XY_RANGE * math.sqrt(2.0 / math.pi)  # pi r^2 = (2 a)^2 / 2
    out = {}
    for big_t in (False, True):
        for big_r in (False, True):
            m = ((th > th_cut) == big_t) & ((r > r_cut) == big_r)
            key = f"{'large' if big_t else 'small'}_theta_{'large' if big_r else 'small'}_xy"
            out[key] = float(100 * ok[m].mean()) if m.any() else math.nan
            out[key + "_n"] = float(m.sum())
    return out
