"""Any saved policy with the calibration's search on top: a yaw sweep and an x, y bound.

The calibration of an RL run keeps a yaw sweep (``tactinsert.agents.search.YawSweep``) and a
bound on the hand's travel (``XYBound``) when they return more on its episodes; the SL baseline
is not an RL run and gets neither, so Table I's RL* vs SL is not like for like. This evaluates a
policy (``--run``: a run folder or ``policy.pt``) with the sweep and bound given here, replacing
any of its own, on the paper's protocol (the same trials as Table I for the same seed).

Run: ``.venv/bin/python benches/with_search.py --run runs/reproduce_s9/runs/sl --yaw-sweep-deg
2.5 --xy-bound-mm 6`` (defaults: all eight objects, 250 trials, seed 0, 2 workers;
``--out DIR`` writes the evaluation's files as ``tactinsert evaluate`` does). The last printed
line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np


class WithSearch:
    """``policy``'s actions with a yaw sweep, then an x, y bound (each reset per trial)."""

    def __init__(self, path: str, sweep_deg: float, bound_mm: float) -> None:
        from tactinsert.agents import XYBound, YawSweep
        from tactinsert.env import ACTION_SCALE
        from tactinsert.evaluation import load_any

        self.pol, self.base_name, _ = load_any(path)
        self.obs_mode = getattr(self.pol, "obs_mode", "flow")
        for own in ("sweep", "bound"):  # the policy's own search, if any, is replaced
            if hasattr(self.pol, own):
                setattr(self.pol, own, YawSweep() if own == "sweep" else XYBound())
        self.sweep = YawSweep(math.radians(sweep_deg), float(ACTION_SCALE[2]))
        self.bound = XYBound(bound_mm * 1e-3, ACTION_SCALE)
        self.name = f"{self.base_name} + sweep {sweep_deg:g} deg + bound {bound_mm:g} mm"

    def reset(self, seed: int | None = None) -> None:
        reset = getattr(self.pol, "reset", None)
        if callable(reset):
            reset(seed)
        self.sweep.reset(seed)
        self.bound.reset(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.bound.apply(self.sweep.apply(self.pol.act(obs)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--run", required=True)
    ap.add_argument("--yaw-sweep-deg", type=float, default=2.5)
    ap.add_argument("--xy-bound-mm", type=float, default=6.0)
    ap.add_argument("--objects", default="all")
    ap.add_argument("--trials", type=int, default=250)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    from tactinsert.evaluation import EvalConfig, evaluate
    from tactinsert.objects import ALL_OBJECTS

    objects = (
        ALL_OBJECTS
        if args.objects == "all"
        else tuple(o.strip() for o in args.objects.split(",") if o.strip())
    )
    pol = WithSearch(args.run, args.yaw_sweep_deg, args.xy_bound_mm)
    cfg = EvalConfig(objects=objects, trials=args.trials, seed=args.seed)
    t0 = time.perf_counter()
    res = evaluate(pol, cfg, name=pol.name, progress=False, workers=args.workers)
    if args.out is not None:
        res.write(args.out)
    per = res.by_object()
    row: dict[str, Any] = {
        o: {
            "success": round(per[o].success_rate, 4),
            "mean_attempts": round(per[o].mean_attempts, 3),
        }
        for o in objects
    }
    for o in objects:
        print(f"{o:14s} {100 * row[o]['success']:5.1f} % / {row[o]['mean_attempts']:.2f} attempts")
    print(
        json.dumps(
            {
                "policy": pol.name,
                "run": args.run,
                "seed": args.seed,
                "trials": args.trials,
                "wall_s": round(time.perf_counter() - t0, 1),
                "objects": row,
            }
        )
    )


if __name__ == "__main__":
    main()
