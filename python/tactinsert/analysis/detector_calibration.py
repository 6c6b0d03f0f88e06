"""The blocked detector's thresholds scored against the simulator's truth.

``collect`` makes random hole attempts and keeps, per attempt, the tracker's per-frame slip
evidence (markers off the rigid fit, the pad's mean and contact-region shift, per sensor), the
frame times and the truth (blocked or inserted); ``calibrate`` scores every setting of ``GRID``
on one half of the attempts and reports the agreement of the best ones on the other half,
beside the current defaults (``tactinsert probe --calibrate-detector``).
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from typing import Any

import numpy as np

from tactinsert.tactile.detector import BlockedDetector

# The settings scored: every combination of these thresholds (5 x 4 x 4 x 4 = 320).
GRID: dict[str, tuple[float, ...]] = {
    "deviating_fraction": (0.35, 0.45, 0.6, 0.8, 1.01),
    "vertical_shift_spacings": (0.1, 0.2, 0.3, 0.5),
    "contact_shift_spacings": (0.2, 0.3, 0.5, 0.8),
    "persist_s": (0.1, 0.15, 0.2, 0.3),
}
_EVIDENCE = ("deviating", "mean_shift", "contact_shift")
# What ``collect`` keeps per attempt (the arrays of a saved collection).
COLLECTED = (*_EVIDENCE, "n_markers", "spacing", "frame_times", "truth_blocked", "object", "error")


def collect(
    attempts: int,
    seed: int,
    objects: tuple[str, ...],
    physics: Any = None,
    progress: bool = False,
) -> dict[str, np.ndarray]:
    """``attempts`` random first attempts in the hole over ``objects`` (in turn; errors as the
    probe's): per attempt the detector's inputs, the truth, the object and the error. Attempts
    whose physics went unstable are left out."""
    from tactinsert.envs.insertion import InsertionEnv

    extra = {} if physics is None else {"physics": physics}
    # every attempt is a first attempt, inserted or not
    env = InsertionEnv(
        env="hole", objects=objects, obs_mode="flow", inserted_start="report", **extra
    )
    out: dict[str, list[Any]] = {k: [] for k in COLLECTED}
    t0 = time.perf_counter()
    for i in range(attempts):
        obj = objects[i % len(objects)]
        _, info = env.reset(seed=seed if i == 0 else None, options={"object": obj})
        res = env.last_attempt
        rd = res.reading if res is not None else None
        if rd is None or info["unstable"]:
            continue
        for k in _EVIDENCE:
            out[k].append(np.asarray(getattr(rd, k), dtype=np.float64))
        out["n_markers"].append(np.asarray(rd.n_markers, dtype=np.float64))
        out["spacing"].append(np.asarray(rd.marker_spacing, dtype=np.float64))
        out["frame_times"].append(np.asarray(res.record.frame_times, dtype=np.float64))
        out["truth_blocked"].append(bool(info["blocked_truth"]))
        out["object"].append(obj)
        out["error"].append(np.asarray(info["error"], dtype=np.float64))
        if progress and (i + 1) % 100 == 0:
            rate = (i + 1) / (time.perf_counter() - t0)
            print(f"collect: {i + 1}/{attempts} attempts ({rate:.1f}/s)", flush=True)
    env.close()
    if not out["truth_blocked"]:
        raise ValueError("attempts: every attempt went unstable; none to score")
    return {k: np.asarray(v) if k == "object" else np.stack(v) for k, v in out.items()}


def decisions(det: BlockedDetector, data: dict[str, np.ndarray]) -> np.ndarray:
    """The decision (blocked) of ``det`` on every attempt of ``data``."""
    n = len(data["truth_blocked"])
    out = np.zeros(n, dtype=bool)
    for i in range(n):
        _, out[i] = det.evidence_and_decision(
            data["deviating"][i],
            data["mean_shift"][i],
            data["n_markers"][i],
            data["spacing"][i],
            data["contact_shift"][i],
            data["frame_times"][i],
        )
    return out


def agreement(pred: np.ndarray, truth: np.ndarray) -> dict[str, float]:
    """The share of decisions that are the truth's, and the two kinds of disagreement."""
    return {
        "agreement": float((pred == truth).mean()),
        "false_blocks": int((pred & ~truth).sum()),  # truth inserted, detector says blocked
        "missed_blocks": int((~pred & truth).sum()),  # false successes
        "n": int(truth.size),
    }


def calibrate(data: dict[str, np.ndarray], best: int = 5) -> dict[str, Any]:
    """Every setting of ``GRID`` scored on a random half of ``data`` (split by a fixed seed);
    the defaults and the ``best`` settings of that half, each with its agreement on the other,
    held-out half."""
    truth = np.asarray(data["truth_blocked"], dtype=bool)
    n = truth.size
    if n < 2:
        raise ValueError(f"attempts: expected at least 2 to split in halves, got {n}")
    idx = np.random.default_rng(0).permutation(n)
    cal, test = np.sort(idx[: n // 2]), np.sort(idx[n // 2 :])

    def part(sel: np.ndarray) -> dict[str, np.ndarray]:
        return {k: v[sel] for k, v in data.items()}

    dcal, dtest = part(cal), part(test)
    base = BlockedDetector()
    names = list(GRID)
    scored = []
    for values in itertools.product(*(GRID[k] for k in names)):
        det = dataclasses.replace(base, **dict(zip(names, values, strict=True)))
        scored.append((agreement(decisions(det, dcal), truth[cal])["agreement"], values))
    scored.sort(key=lambda r: -r[0])
    rows = []
    for score, values in scored[:best]:
        setting = dict(zip(names, values, strict=True))
        det = dataclasses.replace(base, **setting)
        held = agreement(decisions(det, dtest), truth[test])
        rows.append({**setting, "calibration_agreement": score, **held})
    return {
        "attempts": n,
        "blocked_by_truth": int(truth.sum()),
        "calibration_half": int(cal.size),
        "held_out_half": int(test.size),
        "default": {**dataclasses.asdict(base), **agreement(decisions(base, dtest), truth[test])},
        "best": rows,
    }
