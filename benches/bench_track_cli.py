"""Benchmark of ``tactinsert track`` end to end on a synthetic 640 x 480 recording, per input
kind, on one core (RAYON_NUM_THREADS=1, cv2.setNumThreads(1)).

    .venv/bin/python benches/bench_track_cli.py [--frames N] [--image-frames N]

The recording is rendered by ``_native.synth_frame`` (300 double-dot markers, a rotation,
translation and press growing over the frames, as benches/bench_marker_track.py) and stored as
a .npy array, an MP4 video (mp4v), and folders of PNG and JPEG images. For each kind the command
runs in this process (``tactinsert.cli.main``, ``--annotated none``) and its CPU time gives
frames per second; the fixed costs of a run (the reference, the plot) are measured apart, so that
``*_steady_fps`` is what a long recording gets. The stages (decode, lighting check, track, CSV) are
timed on their own on the .npy and MP4 inputs (decoding a .npy is lazy: its pages are read
where the next stage first touches them), and the annotated video's cost (drawing, encoding) per
frame. Times are CPU seconds of this process (time.process_time): on a shared machine that is
what the work costs one core; wall time is printed beside. The last line is one JSON object.
"""

from __future__ import annotations

import os

os.environ["RAYON_NUM_THREADS"] = "1"  # before the native module starts its pool

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from bench_marker_track import SPACING, H, W, field
from tactinsert import _native
from tactinsert.cli import main as cli_main
from tactinsert.tactile import annotation
from tactinsert.tactile.frames import FrameSource, to_bgr
from tactinsert.tactile.lighting import IlluminationCheck
from tactinsert.tactile.track_csv import MarkerTable, slip_rows
from tactinsert.tactile.track_plot import Series, plot
from tactinsert.tactile.tracking import MarkerTracker

CHUNK = 64


def clock(fn) -> tuple[float, float]:
    """(CPU seconds, wall seconds) of one call of ``fn``."""
    c0, t0 = time.process_time(), time.perf_counter()
    fn()
    return time.process_time() - c0, time.perf_counter() - t0


def make_recording(folder: Path, n: int, n_images: int) -> dict[str, Path]:
    """The synthetic recording in each input kind; returns kind -> path."""
    p0 = np.asarray(_native.synth_lattice(W, H, SPACING))
    frames = np.empty((n, H, W, 3), np.uint8)
    frames[0] = _native.synth_frame(p0, seed=0)
    for k in range(1, n):
        # The motion repeats every 50 frames, so that every part of a long recording moves.
        frames[k] = _native.synth_frame(field(p0, (k % 50) / 49.0), seed=k)
    paths = {"npy": folder / "rec.npy", "mp4": folder / "rec.mp4"}
    np.save(paths["npy"], frames)
    vw = cv2.VideoWriter(
        str(paths["mp4"]), cv2.VideoWriter_fourcc(*annotation.VIDEO_FOURCC), 60.0, (W, H)
    )
    for f in frames:
        vw.write(np.ascontiguousarray(f[:, :, ::-1]))
    vw.release()
    for kind, ext, params in (
        ("png", ".png", [cv2.IMWRITE_PNG_COMPRESSION, 1]),
        ("jpeg", ".jpg", [cv2.IMWRITE_JPEG_QUALITY, 95]),
    ):
        d = folder / kind
        d.mkdir()
        for k in range(n_images):
            cv2.imwrite(str(d / f"f{k:05d}{ext}"), frames[k][:, :, ::-1], params)
        paths[kind] = d
    return paths


def command(path: Path, out: Path) -> tuple[float, float]:
    if out.exists():
        shutil.rmtree(out)
    args = ["track", str(path), "--out", str(out), "--annotated", "none", "--no-progress"]
    code = [1]

    def go():
        code[0] = cli_main(args)

    cpu, wall = clock(go)
    if code[0] != 0:
        raise SystemExit(f"tactinsert track {path} failed ({code[0]})")
    return cpu, wall


def stages(path: Path, out: Path) -> dict[str, float]:
    """CPU ms per frame of decoding, tracking and CSV formatting of ``path``, each alone, and
    the fixed costs (s) of the reference tracker and the plot."""
    src = FrameSource(path)
    chunks: list[np.ndarray] = []
    dec, _ = clock(lambda: chunks.extend(src.chunks(CHUNK)))
    n = sum(len(c) for c in chunks)
    ref_frame = src.frame(0)
    tracker: list[MarkerTracker] = []
    ref_s, _ = clock(lambda: tracker.append(MarkerTracker.from_reference(ref_frame)))
    check = IlluminationCheck(
        ref_frame if src.channel_order != "bgr" else ref_frame[:, :, ::-1],
        tracker[0].reference.spacing,
    )
    light_s, _ = clock(lambda: [check(c) for c in chunks])
    stream = tracker[0].stream()
    results = []
    trk, _ = clock(lambda: results.extend(stream.track(c) for c in chunks))
    table = MarkerTable(tracker[0].reference)
    first = np.cumsum([0] + [len(c) for c in chunks])

    def csv():
        for r, f0 in zip(results, first, strict=False):
            table.rows(r, int(f0))
            slip_rows(r, int(f0))

    csv_s, _ = clock(csv)
    series = Series()
    for r in results:
        series.add(r)
    plot(out / "plot.png", series)  # matplotlib's import, which a run pays once
    plot_s, _ = clock(lambda: plot(out / "plot.png", series))

    # The annotated video: drawing and encoding, per frame, on the first chunks.
    k = min(n, 256)
    sub = [(c, r) for c, r in zip(chunks, results, strict=False)][: -(-k // CHUNK)]
    imgs: list[np.ndarray] = []
    ref = tracker[0].reference

    def draw():
        for c, r in sub:
            for j, fr in enumerate(c):
                imgs.append(annotation.annotate(to_bgr(fr, src.channel_order), ref, r, j, 3.0))

    draw_s, _ = clock(draw)
    video = annotation.AnnotatedVideo(out / "annotated.mp4", 60.0)

    def encode():
        for im in imgs:
            video.write(im)
        video.close()

    enc_s, _ = clock(encode)
    cap = cv2.VideoCapture(str(out / "annotated.mp4"))
    decoded = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    cap.release()
    if decoded != len(imgs):
        raise SystemExit(f"annotated.mp4 holds {decoded} frames, {len(imgs)} written")
    return {
        "frames": n,
        "decode_ms": 1e3 * dec / n,
        "track_ms": 1e3 * trk / n,
        "csv_ms": 1e3 * csv_s / n,
        "lighting_ms": 1e3 * light_s / n,
        "reference_s": ref_s,
        "plot_s": plot_s,
        "annotate_ms": 1e3 * draw_s / len(imgs),
        "encode_ms": 1e3 * enc_s / len(imgs),
        "markers": tracker[0].n_markers,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000, help="frames of the .npy and MP4")
    ap.add_argument("--image-frames", type=int, default=300, help="frames of the image folders")
    args = ap.parse_args()
    cv2.setNumThreads(1)
    tmp = Path(tempfile.mkdtemp(prefix="bench_track_cli_"))
    try:
        paths = make_recording(tmp, args.frames, args.image_frames)
        st = {kind: stages(paths[kind], tmp / f"stages_{kind}") for kind in ("npy", "mp4")}
        fixed = st["npy"]["reference_s"] + st["npy"]["plot_s"]
        runs = {}
        for kind, path in paths.items():
            command(path, tmp / "warm")  # imports and caches
            cpu, wall = command(path, tmp / f"out_{kind}")
            n = args.frames if kind in ("npy", "mp4") else args.image_frames
            runs[kind] = {
                "frames": n,
                "fps": n / cpu,
                "steady_fps": n / max(cpu - fixed, 1e-9),
                "wall_fps": n / wall,
            }
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    for kind, r in runs.items():
        print(
            f"{kind:<5} {r['frames']:5d} frames: {r['fps']:7.0f} frames/s per core end to end "
            f"({r['steady_fps']:.0f} without the fixed {fixed:.2f} s; wall {r['wall_fps']:.0f})"
        )
    for kind, s in st.items():
        print(
            f"{kind:<5} stages, CPU ms/frame: decode {s['decode_ms']:.3f}, lighting "
            f"{s['lighting_ms']:.3f}, track "
            f"{s['track_ms']:.3f}, CSV {s['csv_ms']:.3f}; annotated video: draw "
            f"{s['annotate_ms']:.3f} + encode {s['encode_ms']:.3f}"
        )
    s = st["npy"]
    out = {
        "cli_fps": round(runs["npy"]["fps"], 1),
        "cli_fps_steady": round(runs["npy"]["steady_fps"], 1),
        "cli_fps_by_input": {k: round(r["fps"], 1) for k, r in runs.items()},
        "cli_fps_steady_by_input": {k: round(r["steady_fps"], 1) for k, r in runs.items()},
        "video_writer_ms_per_frame": round(s["annotate_ms"] + s["encode_ms"], 3),
        "annotate_ms_per_frame": round(s["annotate_ms"], 3),
        "encode_ms_per_frame": round(s["encode_ms"], 3),
        "breakdown_ms_per_frame": {
            kind: {k: round(v[k], 4) for k in ("decode_ms", "lighting_ms", "track_ms", "csv_ms")}
            for kind, v in st.items()
        },
        "fixed_s": {"reference": round(s["reference_s"], 4), "plot": round(s["plot_s"], 3)},
        "frames": args.frames,
        "image_frames": args.image_frames,
        "markers": s["markers"],
        "threads": _native.num_threads(),
        "load_average_1min": round(os.getloadavg()[0], 2),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
