"""What a yaw error does to a blocked grasp: in-grasp rotations, wrist torque, markers' rotation.

For objects in the hole, one attempt per (grasp, error) on a grid of yaw errors, alone and with
an offset along x or y, through ``InsertionEnv(decide_by="truth", inserted_start="report")`` and
``reset(options={"error": ...})``; from the env's ``last_attempt`` it keeps, at the last frame,
the object's in-grasp rotation in the hand frame (rx tilts it between the pads, ry turns it in the
pads' plane, rz twists it about the vertical), the wrist force and torque (mean of the last
quarter of the samples), each pad's rotation of the true markers and of the tracked flow grid
(2-D rigid fits against the reference frame), and each pad's mean marker shift. The first grasp
is the centred one (no height, x or tilt offset, 10 N), the others the env's random variations.

Run: ``python -m tactinsert.analysis.yaw_signal --grasps 8 --out FILE.npz``.
"""

from __future__ import annotations

import argparse
import io
import math
import sys
import time
from collections.abc import Sequence

import numpy as np

from tactinsert import atomic_io
from tactinsert.envs.insertion import InsertionEnv
from tactinsert.sim.robot import GraspVariation

THETAS_DEG = (0.0, 3.0, -3.0, 5.0, -5.0, 7.0, -7.0, 10.0, -10.0)
OFFSET_MM = 4.0  # the offset along x or y combined with each yaw (beyond the 1.5 mm gap)
CENTRED = GraspVariation(force=(10.0, 10.0), height_offset=0.0, x_offset=0.0, tilt=0.0)


def error_grid(
    thetas_deg: Sequence[float] = THETAS_DEG, offset_mm: float = OFFSET_MM
) -> list[tuple[float, float, float]]:
    """Errors (x m, y m, theta rad): each yaw alone, with x = +-offset, with y = +-offset."""
    o = offset_mm / 1000.0
    shifts = [(0.0, 0.0), (o, 0.0), (-o, 0.0), (0.0, o), (0.0, -o)]
    return [(x, y, math.radians(t)) for x, y in shifts for t in thetas_deg]


def rigid_rotation_deg(ref: np.ndarray, cur: np.ndarray) -> float:
    """Rotation (degrees, +x toward +y) of the 2-D rigid fit taking points ``ref`` (N, 2) to
    ``cur`` (N, 2); ValueError for other shapes or fewer than two points."""
    a = np.asarray(ref, dtype=np.float64)
    b = np.asarray(cur, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or a.shape != b.shape or a.shape[0] < 2:
        raise ValueError(f"ref, cur: expected two (N >= 2, 2) arrays, got {a.shape} and {b.shape}")
    a = a - a.mean(axis=0)
    b = b - b.mean(axis=0)
    s = float(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]))
    c = float(np.sum(a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1]))
    return math.degrees(math.atan2(s, c))


def flow_rotation_deg(flow: np.ndarray, image_size: tuple[int, int]) -> float:
    """Rotation (degrees) of a flow grid ``flow`` (gh, gw, 2) px sampled at the cell centres of
    an image of ``image_size`` (H, W): the rigid fit of the cells moved by their flow."""
    f = np.asarray(flow, dtype=np.float64)
    if f.ndim != 3 or f.shape[2] != 2:
        raise ValueError(f"flow: expected a (gh, gw, 2) array, got {f.shape}")
    h, w = image_size
    gh, gw = f.shape[:2]
    ys, xs = np.meshgrid(
        (np.arange(gh) + 0.5) * h / gh, (np.arange(gw) + 0.5) * w / gw, indexing="ij"
    )
    ref = np.stack([xs.ravel(), ys.ravel()], axis=1)
    return rigid_rotation_deg(ref, ref + f.reshape(-1, 2))


def attempt_signals(env: InsertionEnv) -> dict[str, float]:
    """The yaw's candidate signals of the env's last attempt (degrees, mm, N, N m, px)."""
    res = env.last_attempt
    if res is None:
        raise RuntimeError("attempt_signals: the env has made no attempt")
    rec, rd = res.record, res.reading
    d = rec.deflection  # (F, 7): slip z, x, y, z, rx, ry, rz in the hand frame
    if d is None:
        raise RuntimeError("attempt_signals: the robot reports no in-grasp motion (a simulator)")
    ft = rec.ft[-max(1, len(rec.ft) // 4) :].mean(axis=0)
    out = {
        "blocked": float(res.blocked_truth),
        "depth_mm": float(rec.depth) * 1e3 if rec.depth is not None else math.nan,
        "slip_mm": float(d[-1, 0]) * 1e3,
        "rx": math.degrees(d[-1, 4]),
        "ry": math.degrees(d[-1, 5]),
        "rz": math.degrees(d[-1, 6]),
    }
    out.update({k: float(v) for k, v in zip(("fx", "fy", "fz", "tx", "ty", "tz"), ft, strict=True)})
    for p in range(2):
        for k in ("markers_rot", "flow_rot", "shift_x", "shift_y"):
            out[f"{k}{p}"] = math.nan
    if rd is not None:
        size = tuple(env.sensor.config.image_size)
        for p in range(rd.flow.shape[1]):
            out[f"flow_rot{p}"] = flow_rotation_deg(rd.flow[-1, p], size)
            if rd.markers_truth is not None and rd.reference_markers is not None:
                cur, ref = rd.markers_truth[-1, p], rd.reference_markers
                out[f"markers_rot{p}"] = rigid_rotation_deg(ref, cur)
                shift = (cur - ref).mean(axis=0)
                out[f"shift_x{p}"], out[f"shift_y{p}"] = float(shift[0]), float(shift[1])
    return out


def measure(
    objects: Sequence[str], grasps: int, obs_mode: str = "flow", progress: bool = True
) -> dict[str, np.ndarray]:
    """One attempt per object, grasp (the centred one, then ``grasps`` random ones, reset seeds
    1001...) and error of ``error_grid()``; columns of ``attempt_signals`` plus object, grasp,
    x, y (mm) and theta (deg)."""
    rows: list[dict[str, object]] = []
    t0 = time.perf_counter()
    for obj in objects:
        for g in range(grasps + 1):
            env = InsertionEnv(
                env="hole",
                objects=obj,
                obs_mode=obs_mode,
                decide_by="truth",
                inserted_start="report",
                grasp=CENTRED if g == 0 else GraspVariation(),
            )
            for err in error_grid():
                env.reset(seed=1000 + g, options={"error": err})
                row: dict[str, object] = {
                    "object": obj,
                    "grasp": g,
                    "x_mm": err[0] * 1e3,
                    "y_mm": err[1] * 1e3,
                    "theta_deg": math.degrees(err[2]),
                }
                row.update(attempt_signals(env))
                rows.append(row)
            if progress:
                print(
                    f"yaw_signal: {obj} grasp {g}: {len(rows)} attempts "
                    f"({time.perf_counter() - t0:.0f} s)",
                    file=sys.stderr,
                    flush=True,
                )
    return {k: np.array([r[k] for r in rows]) for k in rows[0]}


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: measure and write the columns to an .npz file (atomically)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", default="cuboid,paper_box", help="comma-separated objects")
    ap.add_argument("--grasps", type=int, default=8, help="random grasps beside the centred one")
    ap.add_argument("--out", required=True, help="output .npz file")
    a = ap.parse_args(argv)
    if a.grasps < 0:
        ap.error("--grasps: expected a count >= 0")
    objs = [o.strip() for o in a.objects.split(",") if o.strip()]
    cols = measure(objs, a.grasps)
    buf = io.BytesIO()
    np.savez(buf, **cols)
    atomic_io.write_bytes(a.out, buf.getvalue())
    print(f"wrote {a.out} ({len(cols['object'])} attempts)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
