"""The paper's findings, checked on our evaluation results: a claim, our numbers, a verdict."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tactinsert import paper
from tactinsert.evaluation.results import EvalResult
from tactinsert.evaluation.statistics import paired_comparison, wilson_interval

# ------------------------------------------------------------------------------ findings
ROUND_OBJECTS: tuple[str, ...] = ("cylinder", "ellipse", "big_bottle", "small_bottle")


ROTATION_SENSITIVE: tuple[str, ...] = ("cuboid", "charger", "paper_box")


@dataclass
class Finding:
    """One of the paper's conclusions, tested on our numbers."""

    claim: str
    holds: bool | None  # None: the rows it needs were not evaluated
    evidence: str


def _pooled(r: EvalResult, objects: Sequence[str]) -> tuple[int, int]:
    rows = [o for o in r.objects if o.object in objects]
    return sum(o.successes for o in rows), sum(o.trials for o in rows)


def _pooled_ci(r: EvalResult, objects: Sequence[str]) -> str:
    k, n = _pooled(r, objects)
    if n == 0:
        return "–"
    lo, hi = wilson_interval(k, n)
    return f"{100 * k / n:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}] (n={n})"


def _attempts_or_never(n: float) -> str:
    return "never" if not math.isfinite(n) else f"{n:.0f} attempts"


def _mean_attempts(r: EvalResult, objects: Sequence[str]) -> float:
    att = [t.attempts for t in r.trials if t.success and t.object in objects]
    return sum(att) / len(att) if att else math.nan


def hole_learning(run: Path, window: int = 30, level: float = 0.8) -> dict[str, float] | None:
    """From a run's metrics.csv: the attempts spent (all stages) until the rolling success rate
    over ``window`` hole-env episodes first reached ``level``, and the final rolling rate."""
    from tactinsert.reproduction.plots import read_metrics, rolling_mean  # lazily: matplotlib

    m = run / "metrics.csv"
    if not m.is_file():
        return None
    cols = read_metrics(m)
    if "env" not in cols or "success" not in cols or "attempts_total" not in cols:
        return None
    hole = np.array([e == "hole" for e in cols["env"]])
    if not hole.any():
        return None
    succ = np.asarray(cols["success"], dtype=np.float64)[hole]
    att = np.asarray(cols["attempts_total"], dtype=np.float64)[hole]
    roll = rolling_mean(succ, window)
    full = np.arange(1, succ.size + 1) >= window
    reached = np.flatnonzero((roll >= level) & full)
    return {
        "attempts_to_level": float(att[reached[0]]) if reached.size else math.nan,
        "final_rolling_success": float(roll[-1]),
        "hole_episodes": float(succ.size),
        "attempts_total": float(np.asarray(cols["attempts_total"])[-1]),
    }


def findings(results: Sequence[EvalResult], runs: dict[str, Path] | None = None) -> list[Finding]:
    """The paper's conclusions (Sec. V) as checks on our evaluations, with the numbers.

    Comparisons between two policies are paired over the same trials (common random numbers)
    with an exact McNemar test; "holds" needs the direction of the paper and p < 0.05.
    """
    d = {r.policy: r for r in results}
    allobj = (
        tuple(o for o in paper.TABLE_OBJECTS if any(o == x.object for x in results[0].objects))
        if results
        else ()
    )
    novel = tuple(o for o in paper.NOVEL_OBJECTS if o in allobj)
    out: list[Finding] = []

    def paired(a: str, b: str, objs: Sequence[str]) -> tuple[bool, str] | None:
        if a not in d or b not in d or not objs:
            return None
        c = paired_comparison(d[a].trials, d[b].trials, objs)
        if c.n == 0:
            return None
        ok = c.a_success > c.b_success and c.p_value < 0.05
        txt = (
            f"{paper.POLICY_LABELS.get(a, a)} {100 * c.a_success:.1f} % vs "
            f"{paper.POLICY_LABELS.get(b, b)} {100 * c.b_success:.1f} % over {c.n} paired trials "
            f"({c.difference_points:+.1f} points; only one inserted: {c.only_a} vs {c.only_b}, "
            f"McNemar p = {c.p_value:.3g})"
        )
        return ok, txt

    p = paired("rl_star", "sl", allobj)
    out.append(
        Finding(
            "RL* inserts more often than SL", None if p is None else p[0], "" if p is None else p[1]
        )
    )

    p = paired("rl_star", "rl_no_curriculum", allobj)
    if p is None:
        out.append(
            Finding("The curriculum gives a better policy than none at the same budget", None, "")
        )
    else:
        a1 = _mean_attempts(d["rl_star"], allobj)
        a2 = _mean_attempts(d["rl_no_curriculum"], allobj)
        speed = ""
        if runs and "rl_star" in runs and "rl_no_curriculum" in runs:
            h1, h2 = hole_learning(runs["rl_star"]), hole_learning(runs["rl_no_curriculum"])
            if h1 and h2:
                speed = (
                    f"; training: rolling success of the last 30 hole episodes "
                    f"{100 * h1['final_rolling_success']:.0f} vs "
                    f"{100 * h2['final_rolling_success']:.0f} %, 80 % first reached after "
                    f"{_attempts_or_never(h1['attempts_to_level'])} vs "
                    f"{_attempts_or_never(h2['attempts_to_level'])}, of "
                    f"{h1['attempts_total']:.0f} vs {h2['attempts_total']:.0f} attempts"
                )
        out.append(
            Finding(
                "The curriculum gives a better policy than none at the same budget "
                "(more successes, fewer attempts)",
                p[0] and a1 <= a2,
                p[1] + f"; mean attempts per success {a1:.2f} vs {a2:.2f}" + speed,
            )
        )

    p = paired("rl_star", "rl_rgb", novel)
    if p is None:
        out.append(Finding("Flow generalizes to the novel objects better than RGB", None, ""))
    else:
        drop = {
            k: 100 * (d[k].mean_success(paper.TRAINING_OBJECTS) - d[k].mean_success(novel))
            for k in ("rl_star", "rl_rgb")
        }
        out.append(
            Finding(
                "Flow generalizes to the novel objects better than RGB",
                p[0],
                "novel objects: " + p[1] + f"; drop from training to novel objects "
                f"{drop['rl_star']:.1f} (flow) vs {drop['rl_rgb']:.1f} points (RGB)",
            )
        )

    if "rl_ft" in d:
        r = d["rl_ft"]
        kr, nr = _pooled(r, ROUND_OBJECTS)
        ks, ns = _pooled(r, ROTATION_SENSITIVE)
        if nr and ns:
            lo_r, _ = wilson_interval(kr, nr)
            _, hi_s = wilson_interval(ks, ns)
            out.append(
                Finding(
                    "F/T is strong on round objects and weak on rotation-sensitive ones",
                    lo_r > hi_s,
                    f"RL F/T on round objects ({', '.join(ROUND_OBJECTS)}) "
                    f"{_pooled_ci(r, ROUND_OBJECTS)} vs rotation-sensitive "
                    f"({', '.join(ROTATION_SENSITIVE)}) {_pooled_ci(r, ROTATION_SENSITIVE)}; "
                    "holds if the 95 % intervals are disjoint (paper: 98.5 vs 56.3 %)",
                )
            )
    else:
        out.append(
            Finding("F/T is strong on round objects and weak on rotation-sensitive ones", None, "")
        )

    if "rl_star" in d and d["rl_star"].trials:
        from tactinsert.reproduction.plots import failure_table  # lazily: matplotlib

        q = failure_table(d["rl_star"].trials)
        quads = ("small_theta_small_xy", "small_theta_large_xy", "large_theta_small_xy")
        rest = [q[k] for k in quads if not math.isnan(q[k])]
        worst = q["large_theta_large_xy"]
        out.append(
            Finding(
                "RL* fails most where both the translational and the rotational initial error "
                "are large",
                None if math.isnan(worst) or not rest else bool(worst < min(rest)),
                "RL* success by quadrant of the initial error (|theta| split at 5 deg, |(x, y)| "
                "at 4.0 mm; holds if the both-large quadrant is the lowest, no test): "
                + ", ".join(
                    f"{k.replace('_', ' ')} {q[k]:.1f} % (n={q[k + '_n']:.0f})"
                    for k in (*quads, "large_theta_large_xy")
                ),
            )
        )

    if "rl_star" in d:
        r = d["rl_star"].by_object()
        lines, ok = [], True
        for o in paper.TRAINING_OBJECTS:
            if o in r:
                ref = paper.TABLE_I["rl_star"][o]
                s_ok = 100 * r[o].success_rate >= ref.success
                a_ok = not math.isnan(r[o].mean_attempts) and r[o].mean_attempts <= ref.attempts
                ok &= s_ok and a_ok
                lines.append(
                    f"{o} {100 * r[o].success_rate:.1f} % / {r[o].mean_attempts:.2f} "
                    f"(paper {ref.success} / {ref.attempts})"
                )
        if novel:
            m = 100 * d["rl_star"].mean_success(novel)
            ok &= m >= paper.RL_STAR_NOVEL_MEAN_TARGET
            lines.append(f"novel mean {m:.1f} % (target {paper.RL_STAR_NOVEL_MEAN_TARGET:g} %)")
        out.append(
            Finding(
                "RL* at or above the paper on every training object, at least 86 % on the novel "
                "objects on average, with no more attempts",
                ok if lines else None,
                "; ".join(lines),
            )
        )
    return out


def findings_markdown(results: Sequence[EvalResult], runs: dict[str, Path] | None = None) -> str:
    """The findings as a Markdown list (verdict and numbers per claim)."""
    lines = ["## The paper's findings, checked", ""]
    for f in findings(results, runs):
        verdict = {True: "holds", False: "does NOT hold", None: "not evaluated"}[f.holds]
        lines.append(f"- **{f.claim}**: {verdict}." + (f" {f.evidence}." if f.evidence else ""))
    return "\n".join(lines) + "\n"
