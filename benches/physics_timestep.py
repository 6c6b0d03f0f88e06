"""Is the physics step converged? The bounce of a blocked object, per MuJoCo timestep.

For each timestep, ``--seeds`` resets of the hole env (one attempt each, the episode's grasp
varied as in training) with one object; per attempt the total downward excursion of the gel's
vertical shear (object z in the hand, less the grasp's slip) over the 30 frames. A shear that
ramps up to the grip's friction limit and stays there gives 0; an object bouncing on the
fixture gives millimetres. Also the physics CPU time per attempt.

    .venv/bin/python benches/physics_timestep.py [--object cuboid] [--seeds 100]
        [--timesteps 240,480,960,1920]

Prints one line per timestep and, as its last line, one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os

os.environ.setdefault("RAYON_NUM_THREADS", "1")

import numpy as np  # noqa: E402


def shear_bounce_mm(deflection: np.ndarray) -> float:
    """Total downward excursion (mm) of the gel's vertical shear over the recorded frames."""
    dz = np.diff(deflection[:, 3] - deflection[:, 0]) * 1000.0
    return float(-dz[dz < 0].sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--object", default="cuboid")
    ap.add_argument("--seeds", type=int, default=100, help="attempts per timestep (seeds 300..)")
    ap.add_argument("--timesteps", default="240,480,960,1920", help="steps per second")
    args = ap.parse_args()

    from tactinsert import scenes
    from tactinsert.env import InsertionEnv

    out = {}
    for hz in (int(h) for h in args.timesteps.split(",")):
        ph = dataclasses.replace(scenes.GraspPhysics(), timestep=1.0 / hz)
        # every attempt is a first attempt, inserted or not
        env = InsertionEnv(
            env="hole", objects=args.object, obs_mode="ft", physics=ph, inserted_start="report"
        )
        bounce, physics_s, inserted = [], 0.0, 0
        for seed in range(300, 300 + args.seeds):
            _, info = env.reset(seed=seed)
            rec = env.last_attempt.record
            bounce.append(shear_bounce_mm(np.asarray(rec.deflection)))
            physics_s += rec.physics_s
            inserted += bool(info["success"])
        b = np.asarray(bounce)
        row = {
            "bounce_mean_mm": round(float(b.mean()), 3),
            "bounce_over_0p5mm": round(float((b > 0.5).mean()), 3),
            "physics_ms": round(1000 * physics_s / len(b), 2),
            "inserted": inserted,
        }
        out[f"1/{hz}"] = row
        print(
            f"dt 1/{hz:<5d} bounce mean {row['bounce_mean_mm']:.2f} mm, "
            f"> 0.5 mm in {100 * row['bounce_over_0p5mm']:.0f} % of attempts, "
            f"physics {row['physics_ms']:.1f} ms/attempt, inserted {inserted}/{len(b)}",
            flush=True,
        )
    print(json.dumps({"object": args.object, "seeds": args.seeds, "timesteps": out}))


if __name__ == "__main__":
    main()
