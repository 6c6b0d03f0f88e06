"""What one blocked attempt tells: the in-grasp motion and the wrist wrench at the end of the
press, for errors along one axis and their mirror images.

For each object and error (x or y toward a hole edge), one attempt in the hole env, and the last
frame's in-grasp deflection (x, y mm; rotations rx about the hand x axis, between the pads,
ry about the hand y axis, in the pads' plane, and rz about the vertical, the grasp's twist,
degrees) and the wrist F/T (N, N m, tared). ``--theta-deg T`` adds a yaw error of +T and -T
to every row (and rows with no x, y error), ``--k-twist`` sets the grasp's twist stiffness. With
``--centred`` the grasp has no variation (force 10 N, no tilt, offset or height change), so that
mirrored errors must give mirrored signals; without it, the env's grasp variations of the seed.

Run: ``.venv/bin/python benches/blocked_attempt_signals.py --objects cylinder,cuboid --centred``
(about 1 s per attempt); the yaw: ``--objects cuboid --centred --errors-mm 2 --theta-deg 5``.
The last printed line is one JSON object (one row per attempt).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--objects", default="cylinder,cuboid")
    ap.add_argument("--errors-mm", default="3.5,5", help="magnitudes along x; y uses 4 mm")
    ap.add_argument("--centred", action="store_true", help="no grasp variation")
    ap.add_argument("--env-friction", type=float, default=None, help="object/fixture friction")
    ap.add_argument("--theta-deg", type=float, default=0.0, help="yaw error, both signs")
    ap.add_argument("--k-twist", type=float, default=None, help="twist stiffness, N m/rad")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    from tactinsert import scenes
    from tactinsert.env import InsertionEnv
    from tactinsert.robot import GraspVariation

    grasp = (
        GraspVariation(force=(10.0, 10.0), height_offset=0.0, x_offset=0.0, tilt=0.0)
        if args.centred
        else GraspVariation()
    )
    over = {}
    if args.env_friction is not None:
        over["env_friction"] = args.env_friction
    if args.k_twist is not None:
        over["k_rot_twist"] = args.k_twist
    physics = scenes.GraspPhysics(**over)
    mags = [float(m) for m in args.errors_mm.split(",")]
    errors = [(s * m, 0.0, 0.0) for m in mags for s in (1, -1)] + [
        (0.0, 4.0, 0.0),
        (0.0, -4.0, 0.0),
    ]
    if args.theta_deg:
        t = args.theta_deg
        errors = [(0.0, 0.0, t), (0.0, 0.0, -t)] + [
            (ex, ey, s * t) for ex, ey, _ in errors for s in (1, -1)
        ]
    rows = []
    print(
        "object   error mm, deg      blocked  x mm   y mm  rx deg  ry deg  rz deg"
        "   Fx N   Fy N   Fz N   Tx N m  Ty N m"
    )
    for obj in args.objects.split(","):
        env = InsertionEnv(
            env="hole",
            objects=(obj,),
            obs_mode="ft",
            grasp=grasp,
            physics=physics,
            inserted_start="report",  # the attempt at each error, inserted or not
        )
        for ex, ey, et in errors:
            err = [ex * 1e-3, ey * 1e-3, math.radians(et)]
            _, info = env.reset(seed=args.seed, options={"object": obj, "error": err})
            rec = env.last_attempt.record
            d, f = rec.deflection[-1], rec.ft[-1]
            row = {
                "object": obj,
                "error_mm": [ex, ey],
                "theta_deg": et,
                "blocked_truth": bool(info["blocked_truth"]),
                "x_mm": 1e3 * d[1],
                "y_mm": 1e3 * d[2],
                "rx_deg": math.degrees(d[4]),
                "ry_deg": math.degrees(d[5]),
                "rz_deg": math.degrees(d[6]),
                "ft": [float(v) for v in f[:5]],
            }
            rows.append(row)
            print(
                f"{obj:8s} ({ex:+4.1f},{ey:+4.1f},{et:+5.1f}) {str(row['blocked_truth']):7s}"
                f" {row['x_mm']:+5.2f} {row['y_mm']:+6.2f} {row['rx_deg']:+6.2f} {row['ry_deg']:+7.2f}"
                f" {row['rz_deg']:+7.2f}"
                + "".join(f" {v:+6.2f}" for v in f[:3])
                + "".join(f" {v:+7.4f}" for v in f[3:5])
            )
    print(json.dumps({"centred": args.centred, "physics": over, "rows": rows}, default=float))


if __name__ == "__main__":
    np.set_printoptions(precision=4, suppress=True)
    main()
