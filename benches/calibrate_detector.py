"""Calibrates ``tactinsert.sensors.BlockedDetector`` against the simulator's truth.

Collects random hole attempts over the training objects (errors uniform in +-6 mm, +-10 deg,
as the probe) and keeps, per attempt, the tracker's per-frame slip evidence (markers off the
rigid fit, mean and contact-region row shift, per sensor), the frame times and the truth
(inserted or blocked). Then it scores detector settings on a calibration half and reports
the agreement of the best ones on the held-out half, beside the current defaults.

Run: ``.venv/bin/python benches/calibrate_detector.py --attempts 1200 --out runs/detector``
(collection about 1.5 attempts/s per process; ``--collect-only`` / ``--score-only`` split the
two steps; several ``--seed`` collections can be scored together with ``--data a.npz b.npz``).
The last printed line is one JSON object.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time
from pathlib import Path

import numpy as np

from tactinsert.sensors import BlockedDetector


def collect(attempts: int, seed: int) -> dict[str, np.ndarray]:
    from tactinsert.env import InsertionEnv
    from tactinsert.objects import TRAINING_OBJECTS

    # every attempt is a first attempt, inserted or not
    env = InsertionEnv(
        env="hole", objects=tuple(TRAINING_OBJECTS), obs_mode="flow", inserted_start="report"
    )
    keys = ("deviating", "mean_shift", "contact_shift")
    out: dict[str, list] = {k: [] for k in (*keys, "n_markers", "spacing", "frame_times")}
    out.update(truth_blocked=[], object=[], error=[], slip_z=[])
    t0 = time.perf_counter()
    for i in range(attempts):
        obj = TRAINING_OBJECTS[i % len(TRAINING_OBJECTS)]
        _, info = env.reset(seed=seed if i == 0 else None, options={"object": obj})
        res = env.last_attempt
        rd = res.reading if res is not None else None
        if rd is None or info["unstable"]:
            continue
        for k in keys:
            out[k].append(np.asarray(getattr(rd, k), dtype=np.float64))
        out["n_markers"].append(np.asarray(rd.n_markers, dtype=np.float64))
        out["spacing"].append(np.asarray(rd.marker_spacing, dtype=np.float64))
        out["frame_times"].append(np.asarray(res.record.frame_times, dtype=np.float64))
        out["slip_z"].append(np.asarray(res.record.deflection[:, 0], dtype=np.float64))
        out["truth_blocked"].append(bool(info["blocked_truth"]))
        out["object"].append(obj)
        out["error"].append(np.asarray(info["error"], dtype=np.float64))
        if (i + 1) % 100 == 0:
            rate = (i + 1) / (time.perf_counter() - t0)
            print(f"collect: {i + 1}/{attempts} attempts ({rate:.1f}/s)", flush=True)
    return {k: np.stack(v) if k != "object" else np.asarray(v) for k, v in out.items()}


def decisions(det: BlockedDetector, d: dict[str, np.ndarray]) -> np.ndarray:
    """The detector's decision for every attempt of ``d``."""
    n = len(d["truth_blocked"])
    out = np.zeros(n, dtype=bool)
    for i in range(n):
        _, out[i] = det.evidence_and_decision(
            *(d[k][i] for k in ("deviating", "mean_shift", "n_markers", "spacing")),
            d["contact_shift"][i],
            d["frame_times"][i],
        )
    return out


def agreement(pred: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    return {
        "agreement": float((pred == truth).mean()),
        "false_blocks": int((pred & ~truth).sum()),  # truth inserted, detector says blocked
        "missed_blocks": int((~pred & truth).sum()),  # false successes
        "n": int(truth.size),
    }


GRID = {
    "deviating_fraction": (0.35, 0.45, 0.6, 0.8, 1.01),
    "vertical_shift_spacings": (0.1, 0.2, 0.3, 0.5),
    "contact_shift_spacings": (0.2, 0.3, 0.5, 0.8),
    "persist_s": (0.1, 0.15, 0.2, 0.3),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--attempts", type=int, default=1200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("runs/detector"))
    ap.add_argument("--collect-only", action="store_true")
    ap.add_argument("--data", type=Path, nargs="*", help="score these collections (no collecting)")
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    if args.data:
        parts = [dict(np.load(p)) for p in args.data]
        data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    else:
        data = collect(args.attempts, args.seed)
        path = args.out / f"detector_attempts_seed{args.seed}.npz"
        np.savez_compressed(path, **data)
        print(f"saved {path}")
        if args.collect_only:
            return
    truth = data["truth_blocked"].astype(bool)
    n = truth.size
    rng = np.random.default_rng(0)
    idx = rng.permutation(n)
    cal, test = np.sort(idx[: n // 2]), np.sort(idx[n // 2 :])
    pick = lambda sel: {k: v[sel] for k, v in data.items()}  # noqa: E731
    dcal, dtest = pick(cal), pick(test)
    base = BlockedDetector()
    rows = []
    names = list(GRID)
    for values in itertools.product(*(GRID[k] for k in names)):
        det = dataclasses.replace(base, **dict(zip(names, values, strict=True)))
        a = agreement(decisions(det, dcal), truth[cal])
        rows.append((a["agreement"], values))
    rows.sort(key=lambda r: -r[0])
    print(
        f"{n} attempts, {int(truth.sum())} blocked by the truth; calibration {cal.size}, test {test.size}"
    )
    report = {
        "default": {**dataclasses.asdict(base), **agreement(decisions(base, dtest), truth[test])}
    }
    print("default (held out):", report["default"])
    best = []
    for score, values in rows[:5]:
        det = dataclasses.replace(base, **dict(zip(names, values, strict=True)))
        a = agreement(decisions(det, dtest), truth[test])
        best.append({**dict(zip(names, values, strict=True)), "calibration_agreement": score, **a})
        print("candidate (held out):", best[-1])
    report["best"] = best
    (args.out / "calibration.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report))


if __name__ == "__main__":
    main()
