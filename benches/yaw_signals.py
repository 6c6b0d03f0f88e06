"""How much one blocked attempt tells about the yaw error, read from a probe's saved features.

For each training object, over the blocked hole attempts (the simulator's truth) of a
``tactinsert probe --save-features`` run: the correlation of the yaw error theta with the grasp's
twist rz (the simulator's own in-grasp rotation about the vertical, last frame) and with the
flow's twist (the x-flow of the two pads summed, last kept frame: the pads face each other, so a
twist shows as the same sign in their own frames), and how often their sign is theta's where
|theta| is large enough to block the cuboid (3.4 deg). A linear readout of the whole flow is the
probe's theta R^2 (about 0); this asks whether one feature carries the sign.

Run: ``.venv/bin/python benches/yaw_signals.py runs/probe_s4_tilt0/probe_features.npz``. The last
printed line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

LARGE_DEG = 3.4  # the cuboid's yaw tolerance in the hole (1.5 mm per side)


def yaw_signals(features: dict[str, np.ndarray], objects: list[str]) -> dict[str, dict]:
    flow = features["feat_flow"].reshape(len(features["error"]), 12, 4, 6, 8)
    truth = features["feat_truth"].reshape(len(features["error"]), 30, 7)
    out = {}
    for k, name in enumerate(objects):
        m = (features["object"] == k) & features["blocked_truth"]
        theta = features["error"][m, 2]
        rz = truth[m, -1, 6]
        last = flow[m, -1].mean(axis=(2, 3))  # (n, 4): sensor 0 dx, dy, sensor 1 dx, dy
        twist = last[:, 0] + last[:, 2]
        large = np.abs(theta) > np.radians(LARGE_DEG)
        out[name] = {
            "blocked": int(m.sum()),
            "corr_theta_rz": float(np.corrcoef(theta, rz)[0, 1]),
            "corr_theta_flow_twist": float(np.corrcoef(theta, twist)[0, 1]),
            "corr_rz_flow_twist": float(np.corrcoef(rz, twist)[0, 1]),
            "large": int(large.sum()),
            "sign_rz_is_theta": float((np.sign(rz[large]) == np.sign(theta[large])).mean()),
            "sign_flow_twist_is_theta": float(
                (np.sign(twist[large]) == np.sign(theta[large])).mean()
            ),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("features", type=Path, help="probe_features.npz of `tactinsert probe`")
    args = ap.parse_args()
    from tactinsert.objects import TRAINING_OBJECTS

    with np.load(args.features) as f:
        features = {k: f[k] for k in f.files}
    res = yaw_signals(features, list(TRAINING_OBJECTS))
    print(
        f"{'object':<10} {'blocked':>7} {'corr(th,rz)':>11} {'corr(th,flow)':>13} "
        f"{'corr(rz,flow)':>13} {'|th|>3.4':>8} {'sign rz':>7} {'sign flow':>9}"
    )
    for name, r in res.items():
        print(
            f"{name:<10} {r['blocked']:>7} {r['corr_theta_rz']:>11.2f} "
            f"{r['corr_theta_flow_twist']:>13.2f} {r['corr_rz_flow_twist']:>13.2f} "
            f"{r['large']:>8} {r['sign_rz_is_theta']:>7.2f} {r['sign_flow_twist_is_theta']:>9.2f}"
        )
    print(json.dumps({"features": str(args.features), "objects": res}))


if __name__ == "__main__":
    main()
