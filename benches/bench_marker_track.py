"""Benchmark of marker_track against a baseline written the way the published GelSlim code
does it (cv2.SimpleBlobDetector on a difference-of-Gaussians image, nearest-neighbour matching
to the reference) and against a grid-matching one (benches/grid_match_baseline.py: gsrobotics'
detection, GelSight find_marker's matching; its speed and errors only), in one process on the same synthetic 640x480 frames with known marker
positions. Everything runs on one core (RAYON_NUM_THREADS=1, cv2.setNumThreads(1)).

    .venv/bin/python benches/bench_marker_track.py [--repeats N]

The last printed line is one JSON object.
"""

from __future__ import annotations

import os

os.environ["RAYON_NUM_THREADS"] = "1"  # before the native module starts its pool

import argparse
import json
import statistics
import time

import cv2
import numpy as np

from grid_match_baseline import GridMatchTracker
from tactinsert import _native
from tactinsert.tactile.tracking import MarkerTracker, track_acquisition

W, H, SPACING = 640, 480, 32.0
HALF = (8.0, 4.0)  # half extent of a synthetic double-dot marker (dot radius 3.5, gap 8)


# ---- the scenario ----------------------------------------------------------------------------


def field(p0: np.ndarray, t: float, shear: float = 0.0) -> np.ndarray:
    """True positions at time t in [0, 1]. Without shear: rotation 2 deg, translation
    (5, -2) px and a local press. With shear: a simple shear whose bottom row moves `shear`
    spacings along x relative to the fixed top row (beyond half a spacing, nearest-neighbour
    matching to the reference swaps markers)."""
    if shear:
        y0, y1 = p0[:, 1].min(), p0[:, 1].max()
        q = p0.copy()
        q[:, 0] += shear * SPACING * t * (p0[:, 1] - y0) / (y1 - y0)
        return q
    c = np.array([320.0, 240.0])
    th = np.radians(2.0) * t
    R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    q = (p0 - c) @ R.T + c + np.array([5.0, -2.0]) * t
    d = q - [300.0, 250.0]
    k = 6.0 * t * np.exp(-(d**2).sum(1) / (2 * 70.0**2)) / 70.0
    return q + k[:, None] * d


def render(p0: np.ndarray, n: int, shear: float = 0.0) -> tuple[np.ndarray, list[np.ndarray]]:
    truth = [field(p0, (k + 1) / n, shear) for k in range(n)]
    frames = np.stack([_native.synth_frame(t, seed=100 + k) for k, t in enumerate(truth)])
    return frames, truth


def inside(t: np.ndarray) -> np.ndarray:
    m = 1.5
    return (
        (t[:, 0] > HALF[0] + m)
        & (t[:, 0] < W - 1 - HALF[0] - m)
        & (t[:, 1] > HALF[1] + m)
        & (t[:, 1] < H - 1 - HALF[1] - m)
    )


def errors(ref: np.ndarray, p0: np.ndarray, truth, positions, found) -> dict[str, float]:
    """Errors against truth of markers found, over markers fully in view; a marker not found
    while in view counts as lost; a swap shows as an error of about one spacing."""
    idx = np.linalg.norm(ref[:, None] - p0[None], axis=-1).argmin(1)
    errs, lost, n = [], 0, 0
    for k, t in enumerate(truth):
        tt = t[idx]
        vis = inside(tt)
        n += int(vis.sum())
        ok = vis & found[k]
        lost += int((vis & ~found[k]).sum())
        errs.append(np.linalg.norm(positions[k][ok] - tt[ok], axis=1))
    e = np.concatenate(errs)
    return {
        "mean": float(e.mean()),
        "max": float(e.max()),
        "swapped": float((e > 0.5 * SPACING).mean()),
        "lost": lost / max(n, 1),
    }


# ---- the baseline ----------------------------------------------------------------------------


class GelSlimBaseline:
    """DoG + cv2.SimpleBlobDetector per frame, nearest-neighbour matching to the reference."""

    def __init__(self, reference: np.ndarray, spacing: float = SPACING) -> None:
        p = cv2.SimpleBlobDetector_Params()
        p.filterByColor = True
        p.blobColor = 255
        p.minThreshold = 8
        p.maxThreshold = 200
        p.thresholdStep = 8
        p.filterByArea = True
        p.minArea = 8
        p.maxArea = 4 * spacing * spacing
        p.filterByCircularity = False
        p.filterByConvexity = False
        p.filterByInertia = False
        p.minDistBetweenBlobs = 0.4 * spacing
        self.detector = cv2.SimpleBlobDetector_create(p)
        self.spacing = spacing
        self.reference = self.detect(reference)

    def detect(self, rgb: np.ndarray) -> np.ndarray:
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
        # Dark markers become bright blobs; the small blur fuses the two dots of a pair.
        dog = cv2.GaussianBlur(gray, (0, 0), 10.0) - cv2.GaussianBlur(gray, (0, 0), 2.5)
        dog = np.clip(4.0 * dog, 0, 255).astype(np.uint8)
        kps = self.detector.detect(dog)
        return np.array([k.pt for k in kps], dtype=np.float64).reshape(-1, 2)

    def track(self, frame: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pts = self.detect(frame)
        ref = self.reference
        if len(pts) == 0:
            return ref.copy(), np.zeros(len(ref), bool)
        d = np.linalg.norm(ref[:, None] - pts[None], axis=-1)
        j = d.argmin(1)
        found = d[np.arange(len(ref)), j] < 0.5 * self.spacing
        return np.where(found[:, None], pts[j], ref), found


# ---- timing ------------------------------------------------------------------------------------


def timed(fn, repeats: int) -> tuple[float, float, float]:
    """(median wall, min wall, median CPU) seconds over `repeats` calls after one warm-up.
    CPU time (time.process_time, all threads of this process) is what the work costs on one
    core when other jobs share the machine; wall time includes waiting for a core."""
    fn()
    wall, cpu = [], []
    for _ in range(repeats):
        c0 = time.process_time()
        t0 = time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), min(wall), statistics.median(cpu)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    args = ap.parse_args()
    cv2.setNumThreads(1)

    p0 = np.asarray(_native.synth_lattice(W, H, SPACING))
    reference = _native.synth_frame(p0)
    frames, truth = render(p0, 30)
    shear_frames, shear_truth = render(p0, 30, shear=0.8)

    # Ours.
    detect_s, detect_min, detect_cpu = timed(
        lambda: _native.detect_markers(reference), 10 * args.repeats
    )
    tracker = MarkerTracker.from_reference(reference)
    track_s, track_min, track_cpu = timed(lambda: tracker.track(frames), args.repeats)
    acq = np.ascontiguousarray(np.stack([frames, frames], axis=1))
    acq_s, acq_min, acq_cpu = timed(
        lambda: track_acquisition(acq, [tracker, tracker]), args.repeats
    )
    res = tracker.track(frames)
    ours = errors(tracker.reference.positions, p0, truth, res.positions, res.tracked)
    res_shear = tracker.track(shear_frames)
    ours_shear = errors(
        tracker.reference.positions, p0, shear_truth, res_shear.positions, res_shear.tracked
    )

    # Baseline.
    base = GelSlimBaseline(reference)

    def run_base(fr: np.ndarray):
        out = [base.track(f) for f in fr]
        return [o[0] for o in out], np.stack([o[1] for o in out])

    base_s, base_min, base_cpu = timed(lambda: run_base(frames), max(3, args.repeats // 3))
    bpos, bfound = run_base(frames)
    theirs = errors(base.reference, p0, truth, bpos, bfound)
    bpos_s, bfound_s = run_base(shear_frames)
    theirs_shear = errors(base.reference, p0, shear_truth, bpos_s, bfound_s)

    # The grid-matching baseline (gsrobotics detection, find_marker matching).
    grid = GridMatchTracker(reference)

    def run_grid(fr: np.ndarray):
        out = [grid.track(f) for f in fr]
        return [o[0] for o in out], np.stack([o[1] for o in out])

    grid_s, _, grid_cpu = timed(lambda: run_grid(frames), max(2, args.repeats // 5))
    gpos, gfound = run_grid(frames)
    grid_err = errors(grid.positions, p0, truth, gpos, gfound)
    gpos_s, gfound_s = run_grid(shear_frames)
    grid_shear = errors(grid.positions, p0, shear_truth, gpos_s, gfound_s)

    fps = 30 / track_s
    base_fps = 30 / base_s
    rows = [
        ("markers (ours / baseline reference)", f"{tracker.n_markers} / {len(base.reference)}"),
        ("detect 640x480 (ms, median / min)", f"{detect_s * 1e3:.3f} / {detect_min * 1e3:.3f}"),
        ("track 30 frames, 1 core (frames/s)", f"{fps:.0f} (best {30 / track_min:.0f})"),
        ("acquisition 30 x 2, 1 core (ms)", f"{acq_s * 1e3:.2f} (best {acq_min * 1e3:.2f})"),
        ("baseline track (frames/s)", f"{base_fps:.1f}"),
        ("speedup vs baseline", f"{fps / base_fps:.0f}x"),
        ("ours: mean / max err (px)", f"{ours['mean']:.4f} / {ours['max']:.3f}"),
        ("baseline: mean / max err (px)", f"{theirs['mean']:.4f} / {theirs['max']:.3f}"),
        (
            "0.8-spacing shear: ours mean err / swapped",
            f"{ours_shear['mean']:.4f} / {ours_shear['swapped']:.3f}",
        ),
        (
            "0.8-spacing shear: baseline mean err / swapped",
            f"{theirs_shear['mean']:.4f} / {theirs_shear['swapped']:.3f}",
        ),
        ("lost in view: ours / baseline", f"{ours['lost']:.4f} / {theirs['lost']:.4f}"),
        ("grid-matching baseline track (frames/s, CPU)", f"{30 / grid_cpu:.1f}"),
        (
            "grid-matching baseline: mean / max err (px), lost",
            f"{grid_err['mean']:.4f} / {grid_err['max']:.3f}, {grid_err['lost']:.4f}",
        ),
        (
            "0.8-spacing shear: grid baseline mean err / swapped",
            f"{grid_shear['mean']:.4f} / {grid_shear['swapped']:.3f}",
        ),
        ("CPU time: detect (ms)", f"{detect_cpu * 1e3:.3f}"),
        ("CPU time: track (frames/s per core)", f"{30 / track_cpu:.0f}"),
        ("CPU time: acquisition 30 x 2 (ms)", f"{acq_cpu * 1e3:.2f}"),
        ("CPU time: baseline track (frames/s)", f"{30 / base_cpu:.1f}"),
        ("CPU time: speedup vs baseline", f"{base_cpu / track_cpu:.0f}x"),
        ("machine load average (1 min)", f"{os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs"),
    ]
    for k, v in rows:
        print(f"{k:<48} {v}")
    print(
        json.dumps(
            {
                "detect_ms": round(detect_s * 1e3, 4),
                "track_fps_per_core": round(fps, 1),
                "acquisition_ms": round(acq_s * 1e3, 3),
                "baseline_track_fps": round(base_fps, 2),
                "speedup_vs_baseline": round(fps / base_fps, 1),
                "mean_err_px": round(ours["mean"], 4),
                "baseline_mean_err_px": round(theirs["mean"], 4),
                "max_err_px": round(ours["max"], 4),
                "baseline_max_err_px": round(theirs["max"], 4),
                "shear_mean_err_px": round(ours_shear["mean"], 4),
                "baseline_shear_mean_err_px": round(theirs_shear["mean"], 4),
                "shear_swapped_fraction": round(ours_shear["swapped"], 4),
                "baseline_shear_swapped_fraction": round(theirs_shear["swapped"], 4),
                "track_fps_per_core_best": round(30 / track_min, 1),
                "acquisition_ms_best": round(acq_min * 1e3, 3),
                "detect_ms_best": round(detect_min * 1e3, 4),
                "threads": _native.num_threads(),
                "cpu_detect_ms": round(detect_cpu * 1e3, 4),
                "cpu_track_fps_per_core": round(30 / track_cpu, 1),
                "cpu_acquisition_ms": round(acq_cpu * 1e3, 3),
                "cpu_baseline_track_fps": round(30 / base_cpu, 2),
                "cpu_speedup_vs_baseline": round(base_cpu / track_cpu, 1),
                "cpu_grid_baseline_track_fps": round(30 / grid_cpu, 2),
                "grid_baseline_mean_err_px": round(grid_err["mean"], 4),
                "grid_baseline_max_err_px": round(grid_err["max"], 4),
                "grid_baseline_lost": round(grid_err["lost"], 4),
                "grid_baseline_shear_mean_err_px": round(grid_shear["mean"], 4),
                "grid_baseline_shear_swapped_fraction": round(grid_shear["swapped"], 4),
                "load_average_1min": round(os.getloadavg()[0], 2),
            }
        )
    )


if __name__ == "__main__":
    main()
