"""How much of the yaw's sign a policy must read to insert the cuboid as the paper's RL* did.

Scripted policies that move by minus the TRUE x, y error (the oracle's translation) and turn by
a fixed step whose direction is right with probability ``p`` per attempt (a coin per attempt,
seeded per trial), evaluated with the paper's protocol (the same trials as Table I) on the
yaw-sensitive objects. ``p = 0.5`` is a policy blind to the yaw's sign that still turns (a random
walk); "no turn" never turns (what the calibrated RL* does: its yaw gain is about 0); ``p = 1``
turns the right way by the fixed step (no magnitude); "oracle" is ``OraclePolicy`` (true
magnitude too); "sweep" turns by ``tactinsert.agents.search.YawSweep`` (offsets 0, +s, -s, +2s,
-2s over the attempts, reading nothing). Everything but the yaw's sign is given for free, so each row is an upper bound
for a tactile policy whose per-attempt yaw sign is right with that probability; compare it with
what one attempt's signals carry (``benches/yaw_signals.py``: 0.62 for the flow's twist).

Run: ``.venv/bin/python benches/yaw_ceiling.py`` (defaults: cuboid and paper box, 250 trials,
seed 0, sweeps of 1.5, 2 and 2.5 degree steps, coins of 3 and 5 degree steps with p in 0.5 0.62
0.75 0.9 1; ``--no-coins`` skips the coins). The last printed line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np


class SignCoinPolicy:
    """True x, y correction; a yaw step of ``step`` rad, toward zero with probability ``p``."""

    obs_mode = "ft"  # the observation is ignored; ft is the cheapest to build
    wants_info = True

    def __init__(self, p: float, step: float) -> None:
        from tactinsert.baselines import OraclePolicy

        self.p, self.step = float(p), float(step)
        self.name = f"coin p={p:g} step={math.degrees(step):g}deg"
        self._oracle = OraclePolicy()
        self._rng = np.random.default_rng(0)

    def reset(self, seed: int | None = None) -> None:
        self._rng = np.random.default_rng(seed)

    def act(self, obs: np.ndarray, info: Mapping[str, Any] | None = None) -> np.ndarray:
        a = self._oracle.act(obs, info).astype(np.float64)
        theta = float(np.asarray(info["error"])[2])  # type: ignore[index]
        right = -math.copysign(1.0, theta) if theta != 0.0 else 1.0
        sign = right if self._rng.random() < self.p else -right
        a[2] = np.clip(sign * self.step / self._oracle.action_scale[2], -1.0, 1.0)
        return a.astype(np.float32)


class TrueXYSweepPolicy(SignCoinPolicy):
    """True x, y correction; the yaw of ``tactinsert.agents.search.YawSweep`` (no yaw reading)."""

    def __init__(self, step: float) -> None:
        from tactinsert.agents.search import YawSweep

        super().__init__(p=0.5, step=0.0)
        self.name = f"sweep step={math.degrees(step):g}deg"
        self._sweep = YawSweep(step, float(self._oracle.action_scale[2]))

    def reset(self, seed: int | None = None) -> None:
        self._sweep.reset(seed)

    def act(self, obs: np.ndarray, info: Mapping[str, Any] | None = None) -> np.ndarray:
        a = self._oracle.act(obs, info)
        a[2] = 0.0
        return self._sweep.apply(a)


class NoTurnPolicy(SignCoinPolicy):
    """True x, y correction, never turns."""

    def __init__(self) -> None:
        super().__init__(p=0.5, step=0.0)
        self.name = "no turn"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--objects", default="cuboid,paper_box")
    ap.add_argument("--trials", type=int, default=250)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps-deg", type=float, nargs="+", default=[3.0, 5.0])
    ap.add_argument("--p", type=float, nargs="+", default=[0.5, 0.62, 0.75, 0.9, 1.0])
    ap.add_argument(
        "--sweep-deg", type=float, nargs="*", default=[1.5, 2.0, 2.5], help="YawSweep steps"
    )
    ap.add_argument("--no-coins", action="store_true", help="only the oracle, no turn, sweeps")
    ap.add_argument("--workers", type=int, default=1)
    args = ap.parse_args()

    from tactinsert.baselines import OraclePolicy
    from tactinsert.evaluation import EvalConfig, evaluate

    objects = tuple(o.strip() for o in args.objects.split(",") if o.strip())
    cfg = EvalConfig(objects=objects, trials=args.trials, seed=args.seed)
    oracle = OraclePolicy()
    oracle.obs_mode = "ft"  # type: ignore[misc]
    policies: list[Any] = [oracle, NoTurnPolicy()]
    policies += [TrueXYSweepPolicy(math.radians(s)) for s in args.sweep_deg]
    if not args.no_coins:
        policies += [SignCoinPolicy(p, math.radians(s)) for s in args.steps_deg for p in args.p]
    rows = []
    print(f"{'policy':28s} " + " ".join(f"{o:>22s}" for o in objects))
    for pol in policies:
        t0 = time.perf_counter()
        res = evaluate(pol, cfg, name=pol.name, progress=False, workers=args.workers)
        per = res.by_object()
        cells = [
            f"{100 * per[o].success_rate:5.1f} / {per[o].mean_attempts:4.2f} attempts"
            for o in objects
        ]
        print(f"{pol.name:28s} " + " ".join(f"{c:>22s}" for c in cells), flush=True)
        rows.append(
            {
                "policy": pol.name,
                "wall_s": round(time.perf_counter() - t0, 1),
                **{
                    o: {
                        "success": round(per[o].success_rate, 4),
                        "mean_attempts": round(per[o].mean_attempts, 3),
                    }
                    for o in objects
                },
            }
        )
    print(json.dumps({"trials": args.trials, "seed": args.seed, "rows": rows}))


if __name__ == "__main__":
    main()
