"""Markdown tables of evaluation results, beside the paper's Table I cells."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

from tactinsert import paper

if TYPE_CHECKING:  # annotations only: results imports this module
    from tactinsert.evaluation.results import EvalResult, ObjectResult


# --------------------------------------------------------------------------- tables
def _cell(r: ObjectResult | None, ci: bool = True) -> str:
    if r is None:
        return "–"
    att = "–" if math.isnan(r.mean_attempts) else f"{r.mean_attempts:.2f}"
    s = f"{100 * r.success_rate:.1f}"
    if ci:
        s += f" [{100 * r.ci_low:.1f}, {100 * r.ci_high:.1f}]"
    return f"{s} / {att}"


def paper_key(policy: str) -> str | None:
    """The Table I row a policy name stands for (``rl_star``, ``rl_star_quick`` -> ``rl_star``)."""
    base = policy.removesuffix("_quick")
    return base if base in paper.TABLE_I else None


def _paper_cell(policy: str, obj: str) -> str:
    key = paper_key(policy)
    row = paper.TABLE_I.get(key) if key else None
    if row is None:
        return "–"
    c = row[obj]
    return f"{c.success!r} / {c.attempts:.2f}"  # the paper's own digits (42.46, 98.0)


def _label(policy: str) -> str:
    if policy.endswith("_quick") and paper_key(policy):
        return f"{paper.POLICY_LABELS[paper_key(policy)]} (quick)"
    return paper.POLICY_LABELS.get(policy, policy)


def markdown_table(results: Sequence[EvalResult], with_paper: bool = False, ci: bool = True) -> str:
    """Our Table I as Markdown: success % [Wilson 95 % CI] / mean attempts over successes.

    With ``with_paper``, each policy of the paper gets a second row with the paper's numbers.
    Columns are the paper's objects that were evaluated, then the training and novel means.
    """
    objs = [o for o in paper.TABLE_OBJECTS if any(o in r.by_object() for r in results)]
    objs += sorted({o for r in results for o in r.by_object()} - set(objs))
    head = ["policy", "source"] if with_paper else ["policy"]
    head += [paper.OBJECT_LABELS.get(o, o) for o in objs] + ["mean train", "mean novel"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in results:
        d = r.by_object()
        cells = [_label(r.policy)] + (["ours"] if with_paper else [])
        cells += [_cell(d.get(o), ci) for o in objs]
        cells += [
            _pct(r.mean_success(paper.TRAINING_OBJECTS)),
            _pct(r.mean_success(paper.NOVEL_OBJECTS)),
        ]
        lines.append("| " + " | ".join(cells) + " |")
        key = paper_key(r.policy)
        if with_paper and key is not None:
            pc = ["", "paper"] + [
                _paper_cell(r.policy, o) if o in paper.TABLE_OBJECTS else "–" for o in objs
            ]
            pc += [
                f"{paper.paper_mean_success(key, paper.TRAINING_OBJECTS):.1f}",
                f"{paper.paper_mean_success(key, paper.NOVEL_OBJECTS):.1f}",
            ]
            lines.append("| " + " | ".join(pc) + " |")
    note = (
        "\nCells: success rate % [Wilson 95 % CI] / mean attempts over successful trials; "
        "means are unweighted over the objects.\n"
        if ci
        else "\nCells: success rate % / mean attempts over successful trials.\n"
    )
    if results:
        first = results[0]
        k = sum(o.first_attempt for o in first.objects)
        n = sum(o.trials for o in first.objects)
        if n:
            note += (
                f"Inserted at the first attempt, before any action (the same trials for every "
                f"policy, by common random numbers): {100 * k / n:.1f} % of the trials.\n"
            )
        confirmed = [
            (r, sum(o.confirmed for o in r.objects), sum(o.successes for o in r.objects))
            for r in results
            if r.objects and all(o.confirmed >= 0 for o in r.objects)
        ]
        if confirmed:
            note += (
                "Successes that the simulator confirms (the object reached the insertion depth; "
                "the rest are slip-detector misses, counted as successes as on the real robot): "
                + "; ".join(f"{_label(r.policy)} {c} of {k}" for r, c, k in confirmed)
                + ".\n"
            )
        c = results[0].config
        note += (
            f"Protocol: {c.env} env, {c.trials} trials per object, x, y uniform in "
            f"+-{1000 * c.xy_range:g} mm, theta in +-{math.degrees(c.theta_range):g} deg, at most "
            f"{c.max_attempts} attempts, seed {c.seed}.\n"
        )
    return "\n".join(lines) + "\n" + note


def _pct(v: float) -> str:
    return "–" if math.isnan(v) else f"{100 * v:.1f}"
