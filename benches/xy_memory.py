"""What a memory of the hand's own moves adds to a calibrated RL run's x, y (issue 7).

The calibrated RL* corrects x by only 0.28 of what its actor asks (the flow carries little of x
per attempt), and 3.8 % of its training-object trials (4.5 % of all) walk out of the episode's
12 mm bound in x.
Each variant wraps the run's deployed policy (its gains and yaw sweep; any x, y bound of its own
removed) and changes only the x, y of its actions, with nothing the policy does not know (its
own moves, tracked in the start's frame, and the training's error range ``--radius``):

- ``none``: the policy as calibrated, without a bound (the Table I row of session 8);
- ``clip``: the hand kept within +-radius of its start by clipping the move;
- ``mirror``: ``tactinsert.agents.search.XYBound``, a move past the radius heads for the mirror
  image of the hand's position instead (what the calibration now tries);
- ``mean``: the target's position taken as the mean, over the episode's attempts, of the
  measurements ``hand + move_as_trained / k`` (``k``: the actor's slope against the corrective
  action, fitted on ``--fit-n`` random attempts; the hand then moves to that mean), no bound;
- ``kalman``: the same with a prior N(0, radius^2 / 3) on the target (uniform within the
  radius) and the measurement noise of the fit: the mean shrunk toward the start, with ``clip``;
- ``kalman_x``: ``kalman`` on x only (y as the policy asks), with ``clip``.

Run: ``.venv/bin/python benches/xy_memory.py --run runs/reproduce_s8/runs/rl_star`` (defaults: the
training objects, 250 trials, seed 0 (Table I's trials), 2 workers, all variants; about 3 min a
variant). The last printed line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from typing import Any

import numpy as np

VARIANTS = ("none", "clip", "mirror", "mean", "kalman", "kalman_x")


def rot(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s], [s, c]])


class XYMemory:
    """A run's deployed policy (gains, sweep; no bound of its own) with one variant's x, y."""

    def __init__(self, path: str, variant: str, radius: float, k: Any, noise_var: Any) -> None:
        from tactinsert.agents import XYBound, load_policy

        self.pol = load_policy(path)
        self.pol.bound = (
            XYBound(radius, self.pol.meta["action_scale"]) if variant == "mirror" else XYBound()
        )
        self.obs_mode = self.pol.meta.get("obs_mode", "flow")
        self.variant, self.radius = variant, float(radius)
        self.k, self.noise_var = np.asarray(k, float), np.asarray(noise_var, float)
        self.scale = np.asarray(self.pol.meta["action_scale"], float)
        self.gains = np.asarray(self.pol.meta["calibration_gains"], float)
        self.name = variant
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        self.pol.reset(seed)
        self.xy, self.yaw = np.zeros(2), 0.0
        self.m_sum, self.n = np.zeros(2), 0

    def act(self, obs: np.ndarray) -> np.ndarray:
        a = np.array(self.pol.act(obs), dtype=np.float64)  # gains, sweep (and mirror)
        if self.variant in ("mean", "kalman", "kalman_x"):
            as_trained = a[:2] / self.gains[:2] * self.scale[:2]  # m, gripper frame
            self.m_sum += self.xy + rot(self.yaw) @ (as_trained / self.k)
            self.n += 1
            prior = 0.0 if self.variant == "mean" else self.noise_var / (self.radius**2 / 3)
            target = self.m_sum / (self.n + prior)
            move = rot(-self.yaw) @ (target - self.xy) / self.scale[:2]
            if self.variant == "kalman_x":
                a[0] = move[0]
            else:
                a[:2] = move
        a = np.clip(a, -1.0, 1.0)
        if self.variant not in ("none", "mirror", "mean"):
            new = np.clip(
                self.xy + rot(self.yaw) @ (a[:2] * self.scale[:2]), -self.radius, self.radius
            )
            a[:2] = np.clip(rot(-self.yaw) @ (new - self.xy) / self.scale[:2], -1.0, 1.0)
        self.xy = self.xy + rot(self.yaw) @ (a[:2] * self.scale[:2])
        self.yaw += a[2] * self.scale[2]
        return a.astype(np.float32)


def fit_slope(path: str, n: int, objects: tuple[str, ...], xy_range: float) -> dict[str, Any]:
    """The actor's x, y (as trained) against the corrective action on ``n`` random first
    attempts in the training range: slope k, residual sd, and the noise of ``move / k`` (m^2)."""
    import gymnasium as gym

    import tactinsert.env  # noqa: F401  (registers the env)
    from tactinsert.agents import load_policy

    pol = load_policy(path)
    scale = np.asarray(pol.meta["action_scale"], float)
    gains = np.asarray(pol.meta["calibration_gains"], float)
    env = gym.make(
        "tactinsert/Insertion-v0",
        env="hole",
        objects=objects,
        obs_mode="flow",
        xy_range=xy_range,
        theta_range=math.radians(10),
        seed=123,
        inserted_start="report",  # first attempts; the inserted ones are left out below
        disable_env_checker=True,
    )
    rng = np.random.default_rng(7)
    acts, targets = [], []
    hi = np.array([xy_range, xy_range, math.radians(10)])
    while len(acts) < n:
        e = rng.uniform(-hi, hi)
        obs, info = env.reset(seed=int(rng.integers(2**31)), options={"error": tuple(e)})
        if info.get("success") or info.get("unstable"):
            continue
        acts.append(pol.act_batch(np.asarray(obs)[None])[0][:2] / gains[:2])
        targets.append(-e[:2] / scale[:2])
    env.close()
    a, t = np.asarray(acts), np.asarray(targets)
    k = (a * t).sum(0) / (t * t).sum(0)
    resid = a - k * t
    return {
        "n": n,
        "k": k.tolist(),
        "resid_sd_unit": resid.std(0).tolist(),
        "r2": (1 - resid.var(0) / a.var(0)).tolist(),
        "noise_var_m2": ((resid.std(0) / k * scale[:2]) ** 2).tolist(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--run", default="runs/reproduce_s8/runs/rl_star")
    ap.add_argument("--objects", default="cylinder,hexagon,ellipse,cuboid")
    ap.add_argument("--trials", type=int, default=250)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--radius", type=float, default=0.006, help="m (the training's error range)")
    ap.add_argument("--fit-n", type=int, default=300)
    ap.add_argument("--variants", nargs="+", choices=VARIANTS, default=list(VARIANTS))
    args = ap.parse_args()
    from tactinsert.evaluation import EvalConfig, evaluate

    objects = tuple(o.strip() for o in args.objects.split(",") if o.strip())
    fit: dict[str, Any] = {"k": [1.0, 1.0], "noise_var_m2": [0.0, 0.0]}
    if any(v in ("mean", "kalman", "kalman_x") for v in args.variants):
        fit = fit_slope(args.run, args.fit_n, objects, args.radius)
        print("fit", json.dumps(fit), flush=True)
    cfg = EvalConfig(objects=objects, trials=args.trials, seed=args.seed)
    rows = []
    for v in args.variants:
        pol = XYMemory(args.run, v, args.radius, fit["k"], fit["noise_var_m2"])
        t0 = time.perf_counter()
        res = evaluate(pol, cfg, name=v, progress=False, workers=args.workers)
        per = res.by_object()
        outcomes: dict[str, int] = {}
        for t in res.trials:
            outcomes[t.outcome] = outcomes.get(t.outcome, 0) + 1
        row = {
            "variant": v,
            "wall_s": round(time.perf_counter() - t0, 1),
            "successes": sum(t.success for t in res.trials),
            "outcomes": outcomes,
            **{
                o: {
                    "success": round(per[o].success_rate, 4),
                    "mean_attempts": round(per[o].mean_attempts, 3),
                }
                for o in objects
            },
        }
        cells = " ".join(
            f"{o} {100 * row[o]['success']:5.1f} / {row[o]['mean_attempts']:.2f}" for o in objects
        )
        print(f"{v:9s} {cells}  {outcomes}", flush=True)
        rows.append(row)
    print(json.dumps({"run": args.run, "fit": fit, "rows": rows}))


if __name__ == "__main__":
    main()
