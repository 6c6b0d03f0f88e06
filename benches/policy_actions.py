"""What a trained policy does with what it cannot see: per axis, the mean and spread of its
actions over blocked hole attempts and their correlation with the corrective direction.

An action axis whose correlation with minus the error is near zero but whose spread is large
moves the robot at random (the yaw of the flow policies: the pose error's yaw is not
observable from one attempt, R^2 ~ 0 in the probe), and a random walk in yaw ends episodes
at the 15-degree bound.

Run: ``.venv/bin/python benches/policy_actions.py runs/reproduce_s4/runs/rl_star/policy.pt ...
--attempts 160`` (attempts at errors uniform within 5 mm and 10 degrees over the training
objects; those that insert at once are skipped). The last printed line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

AXES = (("x", 6.0, "mm"), ("y", 6.0, "mm"), ("theta", 10.0, "deg"))  # ACTION_SCALE units


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("policies", nargs="+", type=Path, help="policy.pt files or run folders")
    ap.add_argument("--attempts", type=int, default=160)
    ap.add_argument("--seed", type=int, default=100)
    args = ap.parse_args()
    from tactinsert.agents import load_policy
    from tactinsert.env import ACTION_SCALE, InsertionEnv
    from tactinsert.objects import TRAINING_OBJECTS

    assert np.allclose(ACTION_SCALE * [1e3, 1e3, 180 / np.pi], [s for _, s, _ in AXES])
    pols = {str(p): load_policy(p) for p in args.policies}
    shapes = {tuple(p.actor.spec.obs_shape) for p in pols.values()}
    by_shape = {(12, 4, 24, 32): "flow", (12, 6, 48, 64): "rgb", (32, 5): "ft"}
    if len(shapes) != 1 or next(iter(shapes)) not in by_shape:
        raise SystemExit(f"policies: expected one observation mode for all, got shapes {shapes}")
    obs_mode = by_shape[shapes.pop()]
    env = InsertionEnv(
        env="hole",
        objects=tuple(TRAINING_OBJECTS),
        obs_mode=obs_mode,
        xy_range=0.005,
        inserted_start="report",  # first attempts; the inserted ones are left out below
    )
    obs, errs = [], []
    for i in range(args.attempts):
        o, info = env.reset(
            seed=args.seed if i == 0 else None, options={"object": TRAINING_OBJECTS[i % 4]}
        )
        if not info["success"]:
            obs.append(o)
            errs.append(info["error"])
    obs, errs = np.stack(obs), np.stack(errs)
    print(f"{len(obs)} blocked attempts ({obs_mode})")
    out = {}
    for name, pol in pols.items():
        a = np.asarray(pol.act_batch(obs), dtype=np.float64)
        out[name] = {}
        for k, (axis, scale, unit) in enumerate(AXES):
            c = float(np.corrcoef(a[:, k], -errs[:, k])[0, 1]) if a[:, k].std() > 0 else 0.0
            out[name][axis] = {
                "mean": float(a[:, k].mean() * scale),
                "std": float(a[:, k].std() * scale),
                "corr_with_minus_error": c,
                "unit": unit,
            }
            print(
                f"{name}  {axis:5s} mean {a[:, k].mean() * scale:+.2f} std {a[:, k].std() * scale:.2f}"
                f" {unit}  corr with -error {c:+.2f}"
            )
    print(json.dumps({"attempts": len(obs), "policies": out}))


if __name__ == "__main__":
    main()
