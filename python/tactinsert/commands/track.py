"""tactinsert track: track the markers of a real or rendered GelSlim recording.

INPUT is a video file OpenCV can read, a folder of images (sorted by name) or a .npy array of
frames (F, H, W, 3) RGB or (F, H, W) gray uint8. The first frame is the reference (no
contact) unless --reference names another frame (an index into INPUT or an image file).

Writes into DIR:
  markers.csv       frame, marker, grid row and col, reference and current position, tracked
  slip.csv          frame, contact, slip, deviating markers, rotation (degrees)
  displacement.png  mean displacement, contact and slip over the frames
  grid_estimate.json what the reference frame says about the sensor's grid: dot size, single
                    or double dots, spacing, orientation, lens distortion (also printed)
  annotated.mp4     the recording with flow arrows and the contact/slip state (--annotated mp4,
                    the default); --annotated png writes annotated/frame_NNNNN.png instead,
                    both writes both, none neither (--no-images is short for none)

Each frame's brightness is matched to the reference's where it differs: channel by channel
(auto-exposure, a reference taken at another exposure), or by the ratio of the low-pass
illuminations where the lighting pattern changed (a vignette or light the reference lacks).
Frames that cannot be matched are refused with the measured difference: more than twice as
bright or dark, clipped (overexposed), or lit in another pattern altogether (another set-up).
--lighting ignore tracks the frames as they are.

The recording streams through in chunks of --chunk frames (read, tracked, written), so a
long video needs memory for one chunk only; the results equal those of tracking all frames
at once (the tracker carries its state from chunk to chunk).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tactinsert.commands import _args
from tactinsert.tactile.frames import FrameSource, read_image
from tactinsert.tactile.track_plot import Series, plot

MAX_CHUNK = 4096
ANNOTATED = ("mp4", "png", "both", "none")
DEFAULT_VIDEO_FPS = 30.0
"""Frame rate of annotated.mp4 where INPUT states none (folders, arrays) and --fps is not given."""


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tactinsert track`` on the subcommands ``sub``."""
    from tactinsert.tactile.lighting import MAX_EXPOSURE_RATIO

    p = sub.add_parser(
        "track",
        help="track markers of a video, image folder or .npy; write CSVs, an annotated video, "
        "a plot",
        # the module docstring, plain text (no markup) since --help prints it as it is
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "input", type=Path, metavar="INPUT", help="video file, folder of images or .npy array"
    )
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    p.add_argument(
        "--reference",
        default=None,
        metavar="FRAME",
        help="reference frame: an index into INPUT or an image file (default: frame 0)",
    )
    p.add_argument(
        "--arrow-scale",
        type=_args.real(0.0, lo_open=True, why="arrows of length 0 or pointing back show nothing"),
        default=3.0,
        help="length of drawn arrows per pixel of flow (> 0)",
    )
    p.add_argument(
        "--annotated",
        choices=ANNOTATED,
        default=None,
        help="annotated output: mp4 (annotated.mp4, the default), png (annotated/ PNG "
        "sequence), both, or none",
    )
    p.add_argument(
        "--no-images", action="store_true", help="no annotated output (= --annotated none)"
    )
    p.add_argument(
        "--fps",
        type=_args.real(0.0, lo_open=True, why="a video needs a positive frame rate"),
        default=None,
        help=f"frame rate of annotated.mp4 (default: INPUT's, else {DEFAULT_VIDEO_FPS:g})",
    )
    p.add_argument(
        "--lighting",
        choices=("normalize", "ignore"),
        default="normalize",
        help="normalize (default): scale frames to the reference's brightness, refuse those "
        f"more than a factor {MAX_EXPOSURE_RATIO:g} off, overexposed, or lit in another "
        "pattern; ignore: track the frames as they are",
    )
    p.add_argument(
        "--chunk",
        type=_args.integer(
            1, MAX_CHUNK, "a chunk's frames are held in memory at once, 0.9 MB per 640 x 480 frame"
        ),
        default=64,
        metavar="N",
        help=f"frames read, tracked and written at a time (bounds the memory; 1 to {MAX_CHUNK}, "
        "default 64)",
    )
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    p.set_defaults(func=run)


def annotated_kind(args: argparse.Namespace) -> str:
    """The annotated output asked for (one of ``ANNOTATED``), from --annotated and
    --no-images; UsageError where they disagree."""
    if args.no_images:
        if args.annotated not in (None, "none"):
            raise _args.UsageError(
                f"--no-images means --annotated none; it contradicts --annotated {args.annotated}"
            )
        return "none"
    return args.annotated or "mp4"


def _reference(source: FrameSource, ref: str | None) -> np.ndarray:
    if ref is None:
        return source.frame(0)
    if ref.lstrip("-").isdigit():
        return source.frame(int(ref))
    return read_image(Path(ref))


def run(args: argparse.Namespace) -> int:
    """Track the recording ``args.input`` chunk by chunk and write the CSVs, the annotated
    video or frames and the plot into the output folder; return 0."""
    from tqdm import tqdm

    from tactinsert.atomic_io import atomic_open, check_writable, write_json
    from tactinsert.tactile import annotation, lighting
    from tactinsert.tactile.frames import to_bgr
    from tactinsert.tactile.track_csv import (
        MARKERS_HEADER,
        SLIP_HEADER,
        MarkerTable,
        header_line,
        slip_rows,
    )
    from tactinsert.tactile.tracking import MarkerTracker

    kind = annotated_kind(args)
    out: Path = check_writable(args.out, folder=True)
    progress = not args.no_progress
    source = FrameSource(args.input)
    reference_frame = _reference(source, args.reference)
    shape = reference_frame.shape
    tracker = MarkerTracker.from_reference(reference_frame)
    ref = tracker.reference
    grid = tracker.grid_estimate  # what the reference alone says about the sensor's grid
    print(f"grid: {grid.summary()}")
    order = source.channel_order
    check = None
    if args.lighting == "normalize":
        same_order = reference_frame
        if order == "bgr" and reference_frame.ndim == 3:
            same_order = np.ascontiguousarray(reference_frame[:, :, ::-1])
        check = lighting.IlluminationCheck(same_order, ref.spacing)
    stream = tracker.stream()
    table = MarkerTable(ref)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "grid_estimate.json", grid.to_dict())
    video = None
    if kind in ("mp4", "both"):
        fps = args.fps or source.frame_rate or DEFAULT_VIDEO_FPS
        video = annotation.AnnotatedVideo(out / "annotated.mp4", fps)
    pngs = annotation.PngSequence(out / "annotated") if kind in ("png", "both") else None
    series = Series()
    n = 0
    try:
        with (
            atomic_open(out / "markers.csv", "wb") as fm,
            atomic_open(out / "slip.csv", "wb") as fs,
            tqdm(total=source.total, desc="tracking", unit="frame", disable=not progress) as bar,
        ):
            fm.write(header_line(MARKERS_HEADER).encode())
            fs.write(header_line(SLIP_HEADER).encode())
            # Each chunk is tracked, written and drawn before the next is read: one buffer.
            for frames in source.chunks(args.chunk, reuse=True):
                if frames.shape[1:3] != shape[:2]:
                    raise ValueError(
                        f"frame {n} is {frames.shape[2]} x {frames.shape[1]}, the reference "
                        f"frame is {shape[1]} x {shape[0]}"
                    )
                if check is not None:
                    frames = check(frames, first=n)
                result = stream.track(frames)
                fm.write(table.rows(result, first=n))
                fs.write(slip_rows(result, first=n))
                series.add(result)
                if video is not None or pngs is not None:
                    for j, fr in enumerate(frames):
                        img = annotation.annotate(
                            to_bgr(fr, order), ref, result, j, args.arrow_scale, label=n + j
                        )
                        if video is not None:
                            video.write(img)
                        if pngs is not None:
                            pngs.write(img, n + j)
                n += len(frames)
                bar.update(len(frames))
        if video is not None:
            video.close()
    except BaseException:
        if video is not None:
            video.abort()
        raise
    plot(out / "displacement.png", series)
    a = series.arrays()
    wrote = ["markers.csv", "slip.csv", "displacement.png", "grid_estimate.json"]
    wrote += {
        "mp4": ["annotated.mp4"],
        "png": ["annotated/"],
        "both": ["annotated.mp4", "annotated/"],
        "none": [],
    }[kind]
    scaled = f", {check.normalised} scaled to the reference's brightness" if check else ""
    print(
        f"{n} frames{scaled}, {len(ref)} markers (spacing {ref.spacing:.1f} px); "
        f"contact in {int(a['contact'].sum())}, slip in {int(a['slip'].sum())} frames; "
        f"wrote {out}/{', '.join(wrote)}"
    )
    return 0
