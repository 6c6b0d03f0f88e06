"""Agreement of our tracker with an independent one (``grid_match_baseline``: gsrobotics'
detection, GelSight find_marker's grid matching) on the real frames in ../shared/data/real/,
and both against the truth of synthetic frames.

    .venv/bin/python benches/bench_reference_agreement.py [--real DIR]

Real frames have no truth, so the two trackers are compared with each other: on every frame,
the markers each finds (the fraction of ours within 2 px of one of theirs, and of theirs within
2 px of ours); on the GelSlim 3.0 presses (ref.jpg against sample_*.jpg), the markers both
found in the reference and both call tracked, and the fraction of those whose tracked positions
agree within 2 px. Synthetic 640 x 480 frames (``_native.synth_frame``: a known rotation,
translation and press) give recall and precision against the true positions (a marker counts
when it is reported tracked within 2 px of its true place; recall over markers fully in view,
precision over markers reported tracked). The last printed line is one JSON object.
"""

from __future__ import annotations

import os

os.environ["RAYON_NUM_THREADS"] = "1"

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from bench_marker_track import HALF, SPACING, H, W, render
from grid_match_baseline import GridMatchTracker, detect
from tactinsert import _native
from tactinsert.tactile.tracking import MarkerTracker

AGREE_PX = 2.0
"""Two positions of one marker agree within this distance (px)."""
DEFAULT_REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
SINGLE_FRAMES = (
    "gelslim3/ref.jpg",
    "gelslim3/insertion_frame.jpg",
    "gelslim2/sensor1.png",
    "gelslim2/sensor2.png",
    "gelslim2/rectified.png",
)
PRESSES = ("gelslim3/sample_10.jpg", "gelslim3/sample_20.jpg", "gelslim3/sample_29.jpg")


def rgb(path: Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise SystemExit(f"cannot read {path}")
    return np.ascontiguousarray(img[:, :, ::-1])


def nearest(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each point of ``a``: the index of the nearest of ``b`` and its distance."""
    if len(a) == 0 or len(b) == 0:
        return np.zeros(len(a), np.int64), np.full(len(a), np.inf)
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    j = d.argmin(1)
    return j, d[np.arange(len(a)), j]


def detection_agreement(ours: np.ndarray, theirs: np.ndarray) -> dict[str, float]:
    """Counts and the fractions of each set within AGREE_PX of the other."""
    _, d_o = nearest(ours, theirs)
    _, d_t = nearest(theirs, ours)
    return {
        "ours": len(ours),
        "theirs": len(theirs),
        "ours_near_theirs": float((d_o <= AGREE_PX).mean()) if len(ours) else 0.0,
        "theirs_near_ours": float((d_t <= AGREE_PX).mean()) if len(theirs) else 0.0,
    }


def real_frames(real: Path) -> dict[str, object]:
    out: dict[str, object] = {}
    for name in SINGLE_FRAMES:
        img = rgb(real / name)
        ours = MarkerTracker.from_reference(img).reference.positions.astype(np.float64)
        out[name] = detection_agreement(ours, detect(img))
    ref = rgb(real / "gelslim3/ref.jpg")
    tracker = MarkerTracker.from_reference(ref)
    base = GridMatchTracker(ref)
    ours_ref = tracker.reference.positions.astype(np.float64)
    j, d = nearest(ours_ref, base.positions)
    paired = d <= AGREE_PX
    frames = np.stack([rgb(real / p) for p in PRESSES])
    res = tracker.track(frames)
    presses = {}
    for k, name in enumerate(PRESSES):
        bpos, bocc = base.track(frames[k])
        both = paired & res.tracked[k] & bocc[j]
        gap = np.linalg.norm(res.positions[k].astype(np.float64) - bpos[j], axis=1)
        moved = np.linalg.norm(res.displacement[k], axis=1)
        presses[name] = {
            "paired_markers": int(paired.sum()),
            "both_tracked": int(both.sum()),
            "agree_2px": float((gap[both] <= AGREE_PX).mean()) if both.any() else 0.0,
            "median_gap_px": float(np.median(gap[both])) if both.any() else float("nan"),
            "max_displacement_px": float(moved[res.tracked[k]].max()),
            "ours_tracked": int(res.tracked[k].sum()),
            "theirs_occupied": int(bocc.sum()),
        }
    out["gelslim3 presses"] = presses
    return out


def inside(t: np.ndarray) -> np.ndarray:
    m = 1.5
    return (
        (t[:, 0] > HALF[0] + m)
        & (t[:, 0] < W - 1 - HALF[0] - m)
        & (t[:, 1] > HALF[1] + m)
        & (t[:, 1] < H - 1 - HALF[1] - m)
    )


def recall_precision(ref_pos, p0, truth, positions, tracked) -> dict[str, float]:
    """Recall and precision of tracked positions against the truth (see the module docstring);
    each reported marker is paired with the lattice point nearest its reference position."""
    idx, dref = nearest(ref_pos, p0)
    tp = claimed = in_view = 0
    for k, t in enumerate(truth):
        tt = t[idx]
        ok = tracked[k] & (np.linalg.norm(positions[k] - tt, axis=1) <= AGREE_PX)
        ok &= dref <= AGREE_PX
        vis = inside(t)
        in_view += int(vis.sum())
        tp += int((ok & inside(tt)).sum())
        claimed += int(tracked[k].sum())
    return {"recall": tp / max(in_view, 1), "precision": tp / max(claimed, 1)}


def synthetic() -> dict[str, dict[str, float]]:
    p0 = np.asarray(_native.synth_lattice(W, H, SPACING))
    reference = _native.synth_frame(p0)
    frames, truth = render(p0, 10)
    shear_frames, shear_truth = render(p0, 10, shear=0.8)
    tracker = MarkerTracker.from_reference(reference)
    base = GridMatchTracker(reference)
    out = {}
    for name, fr, tr in (("press", frames, truth), ("shear_0.8", shear_frames, shear_truth)):
        res = tracker.track(fr)
        ours = recall_precision(
            tracker.reference.positions.astype(np.float64), p0, tr, res.positions, res.tracked
        )
        b = [base.track(f) for f in fr]
        theirs = recall_precision(
            base.positions, p0, tr, [x[0] for x in b], np.stack([x[1] for x in b])
        )
        out[name] = {
            "ours_recall": ours["recall"],
            "ours_precision": ours["precision"],
            "baseline_recall": theirs["recall"],
            "baseline_precision": theirs["precision"],
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--real", type=Path, default=DEFAULT_REAL, help="folder of real frames")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    if not (args.real / "gelslim3").is_dir():
        raise SystemExit(f"no real frames at {args.real} (gelslim3/ missing); pass --real DIR")
    real = real_frames(args.real)
    syn = synthetic()
    for name in SINGLE_FRAMES:
        a = real[name]
        print(
            f"{name:<30} markers ours {a['ours']:4d}, baseline {a['theirs']:4d}; ours within "
            f"2 px of baseline {a['ours_near_theirs']:.3f}, baseline within 2 px of ours "
            f"{a['theirs_near_ours']:.3f}"
        )
    for name, a in real["gelslim3 presses"].items():
        print(
            f"{name:<30} both tracked {a['both_tracked']:4d} of {a['paired_markers']} paired; "
            f"agree within 2 px {a['agree_2px']:.3f} (median gap {a['median_gap_px']:.2f} px, "
            f"largest displacement {a['max_displacement_px']:.1f} px)"
        )
    for name, a in syn.items():
        print(
            f"synthetic {name:<20} recall ours {a['ours_recall']:.4f} / baseline "
            f"{a['baseline_recall']:.4f}; precision ours {a['ours_precision']:.4f} / baseline "
            f"{a['baseline_precision']:.4f}"
        )
    print(json.dumps({"real": real, "synthetic": syn}, default=float))


if __name__ == "__main__":
    main()
