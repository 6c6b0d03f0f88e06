"""How the trials of an evaluation ended: per policy and object, successes, truncations at
15 attempts, and divergences (the episode left the bounds) split by the axis that left them
(|x| or |y| > 12 mm, |theta| > 15 degrees).

Run: ``.venv/bin/python benches/failure_modes.py runs/reproduce_s4/eval/rl_star ...`` (folders
of ``tactinsert evaluate``, each with its ``trials.csv``). The last printed line is one JSON
object.
"""

from __future__ import annotations

import argparse
import collections
import csv
import json
import math
from pathlib import Path

XY_LIMIT, THETA_LIMIT = 0.012, math.radians(15.0)


def outcome(row: dict[str, str]) -> str:
    if row["outcome"] != "diverged":
        return row["outcome"]
    x, y, t = (float(row[k]) for k in ("x_final", "y_final", "theta_final"))
    axes = [a for a, out in (("x", abs(x) > XY_LIMIT), ("y", abs(y) > XY_LIMIT)) if out]
    if abs(t) > THETA_LIMIT:
        axes.append("theta")
    return "diverged:" + ("+".join(axes) or "?")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("evals", nargs="+", type=Path)
    args = ap.parse_args()
    report = {}
    for d in args.evals:
        with open(d / "trials.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        total = collections.Counter(outcome(r) for r in rows)
        per_obj: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
        for r in rows:
            per_obj[r["object"]][outcome(r)] += 1
        report[str(d)] = {"all": dict(total), "objects": {o: dict(c) for o, c in per_obj.items()}}
        print(f"{d} ({len(rows)} trials): " + ", ".join(f"{k} {v}" for k, v in total.most_common()))
        for o, c in per_obj.items():
            print(f"  {o:12s} " + ", ".join(f"{k} {v}" for k, v in c.most_common()))
    print(json.dumps(report))


if __name__ == "__main__":
    main()
