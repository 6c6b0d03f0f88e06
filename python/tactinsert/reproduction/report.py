"""The reproduction's report: our Table I beside the paper's, the bootstrap margin, the plots."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from tactinsert import paper
from tactinsert.evaluation.results import EvalResult
from tactinsert.evaluation.statistics import paired_comparison
from tactinsert.evaluation.tables import markdown_table
from tactinsert.reproduction.findings import findings_markdown

if TYPE_CHECKING:  # annotations only: the pipeline imports this module
    from tactinsert.reproduction.pipeline import ReproduceConfig

BOOTSTRAP = "bootstrap"  # the row of the untrained bootstrap (SL-initialised actor, before RL)


def bootstrap_margin(results: Sequence[EvalResult]) -> dict[str, float] | None:
    """RL*'s mean success on the training objects minus the bootstrap's (percentage points)."""
    d = {r.policy: r for r in results}
    if "rl_star" not in d or BOOTSTRAP not in d:
        return None
    a = 100 * d["rl_star"].mean_success(paper.TRAINING_OBJECTS)
    b = 100 * d[BOOTSTRAP].mean_success(paper.TRAINING_OBJECTS)
    rows = [o for o in d["rl_star"].objects if o.object in paper.TRAINING_OBJECTS]
    n = sum(o.trials for o in rows)
    first = 100 * sum(o.first_attempt for o in rows) / n if n else math.nan
    out = {"rl_star": a, "bootstrap": b, "margin_points": a - b, "first_attempt": first}
    if d["rl_star"].trials and d[BOOTSTRAP].trials:
        c = paired_comparison(d["rl_star"].trials, d[BOOTSTRAP].trials, paper.TRAINING_OBJECTS)
        out.update(paired_trials=c.n, only_rl_star=c.only_a, only_bootstrap=c.only_b)
        out["p_value"] = c.p_value
    return out


def comparison_markdown(
    results: Sequence[EvalResult],
    cfg: ReproduceConfig,
    runs: dict[str, Path] | None = None,
    wall: str | None = None,
) -> str:
    """Our Table I (with CIs) beside the paper's, and a compact table of the differences."""
    head = "# Table I: ours beside the paper's\n\n"
    configs = {n: cfg.train_configs.get(n, n) for n in cfg.policies}
    head += (
        f"Command: `tactinsert reproduce{' --quick' if cfg.quick else ''} --out {cfg.out}`; "
        f"seed {cfg.seed}; training configs {configs}; budgets "
        f"{cfg.budgets or 'those of the configs'}.\n\n"
    )
    if wall is not None:
        head += wall + "\n\n"
    body = markdown_table(list(results), with_paper=True)
    diff = ["", "Difference ours - paper, success percentage points (attempts):", ""]
    objs = [o for o in paper.TABLE_OBJECTS if o in cfg.objects]
    diff.append("| policy | " + " | ".join(paper.OBJECT_LABELS[o] for o in objs) + " |")
    diff.append("|" + "---|" * (len(objs) + 1))
    for r in results:
        if r.policy not in paper.TABLE_I:
            continue
        d = r.by_object()
        cells = []
        for o in objs:
            ours, ref = d.get(o), paper.TABLE_I[r.policy][o]
            if ours is None:
                cells.append("–")
                continue
            att = (
                "–"
                if math.isnan(ours.mean_attempts)
                else f"{ours.mean_attempts - ref.attempts:+.2f}"
            )
            cells.append(f"{100 * ours.success_rate - ref.success:+.1f} ({att})")
        diff.append(f"| {paper.POLICY_LABELS[r.policy]} | " + " | ".join(cells) + " |")
    margin = bootstrap_margin(results)
    tail = ""
    if margin is not None:
        tail = (
            f"\nLearning check: RL* {margin['rl_star']:.1f} % vs untrained bootstrap "
            f"{margin['bootstrap']:.1f} % mean success on the training objects "
            f"(margin {margin['margin_points']:+.1f} points"
            + (
                f"; paired over {margin['paired_trials']:.0f} trials: only RL* inserted "
                f"{margin['only_rl_star']:.0f}, only the bootstrap {margin['only_bootstrap']:.0f}, "
                f"McNemar p = {margin['p_value']:.3g}"
                if "p_value" in margin
                else ""
            )
            + f"). Both include the {margin['first_attempt']:.1f} % inserted at the first "
            "attempt, before any action.\n"
        )
    return head + body + "\n".join(diff) + "\n" + tail + "\n" + findings_markdown(results, runs)


def comparison_csv(results: Sequence[EvalResult]) -> str:
    """One line per (policy, object): ours with CI, and the paper's where it has the cell."""
    lines = [
        "policy,object,novel,trials,success_pct,ci_low_pct,ci_high_pct,mean_attempts,"
        "paper_success_pct,paper_attempts"
    ]
    for r in results:
        for o in r.objects:
            ref = paper.TABLE_I.get(r.policy, {}).get(o.object)
            lines.append(
                ",".join(
                    str(v)
                    for v in (
                        r.policy,
                        o.object,
                        int(o.novel),
                        o.trials,
                        round(100 * o.success_rate, 3),
                        round(100 * o.ci_low, 3),
                        round(100 * o.ci_high, 3),
                        "" if math.isnan(o.mean_attempts) else round(o.mean_attempts, 4),
                        "" if ref is None else ref.success,
                        "" if ref is None else ref.attempts,
                    )
                )
            )
    return "\n".join(lines) + "\n"


def make_all_plots(
    out: Path, runs: dict[str, Path], results: Sequence[EvalResult]
) -> dict[str, Path]:
    """Learning curves, success and attempts per object, the failure analysis per policy."""
    from tactinsert.reproduction import plots  # lazily: matplotlib, only when plotting

    pdir = out / "plots"
    paths: dict[str, Path] = {}
    lc = plots.plot_learning_curves(runs, pdir / "learning_curves.png")
    if lc is not None:
        paths["learning_curves"] = lc
    if results:
        paths["success"] = plots.plot_success(results, pdir / "success.png")
        paths["attempts"] = plots.plot_attempts(results, pdir / "attempts.png")
    for r in results:
        if r.trials and r.policy not in ("oracle", "zero", "random"):
            paths[f"failures_{r.policy}"] = plots.plot_failures(
                r.trials,
                pdir / f"failures_{r.policy}.png",
                title=f"{paper.POLICY_LABELS.get(r.policy, r.policy)}: outcome against the "
                "initial error",
            )
    return paths
