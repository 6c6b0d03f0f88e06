"""tactinsert track: track the markers of a real or rendered GelSlim recording.

INPUT is a video file OpenCV can read or a folder of images (sorted by name). The first frame
is the reference (no contact) unless --reference names another frame (an index into INPUT or
an image file). Writes markers.csv, slip.csv, an annotated PNG sequence with flow arrows, and a
plot of mean displacement, contact and slip over time.

The recording streams through in chunks of --chunk frames (read, tracked, written), so a
long video needs memory for one chunk only; the results equal those of tracking all frames
at once (the tracker carries its state from chunk to chunk).
"""

from __future__ import annotations

import argparse
import csv
import io
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from tactinsert.commands import _args
from tactinsert.tactile import frames as frame_io
from tactinsert.tactile.frames import IMAGE_SUFFIXES

MARKERS_HEADER = ("frame", "marker", "row", "col", "x0", "y0", "x", "y", "tracked")
SLIP_HEADER = ("frame", "contact", "slip", "deviating", "rotation_deg")
MAX_CHUNK = 4096


def add_parser(sub: argparse._SubParsersAction) -> None:
    """Register ``tactinsert track`` on the subcommands ``sub``."""
    p = sub.add_parser(
        "track",
        help="track markers of a video or image folder; write CSVs, arrows and a plot",
        # the module docstring, plain text (no markup) since --help prints it as it is
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("input", type=Path, metavar="INPUT", help="video file or folder of images")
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
    p.add_argument("--no-images", action="store_true", help="skip the annotated PNG sequence")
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


class FrameSource:
    """The RGB frames of a video file or a folder of images (sorted by file name), read one
    at a time in order; ``total`` is the frame count where known (folders; videos whose
    container says)."""

    def __init__(self, path: Path) -> None:
        import cv2

        if not path.exists():
            raise FileNotFoundError(f"INPUT {path} does not exist")
        self.path = path
        self.files: list[Path] | None = None
        self.total: int | None = None
        if path.is_dir():
            files = frame_io.image_files(path)
            if not files:
                raise ValueError(
                    f"INPUT folder {path} holds no images ({', '.join(IMAGE_SUFFIXES)})"
                )
            self.files = files
            self.total = len(files)
            return
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise ValueError(f"OpenCV cannot open the video {path}")
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        cap.release()
        self.total = count if count > 0 else None

    def __iter__(self) -> Iterator[np.ndarray]:
        import cv2

        if self.files is not None:
            for f in self.files:
                yield frame_io.read_image(f)
            return
        cap = cv2.VideoCapture(str(self.path))
        try:
            n = 0
            while True:
                ok, img = cap.read()
                if not ok:
                    break
                n += 1
                yield np.ascontiguousarray(img[:, :, ::-1])
            if n == 0:
                raise ValueError(f"the video {self.path} holds no frames")
        finally:
            cap.release()

    def frame(self, k: int) -> np.ndarray:
        """Frame ``k`` (negative: from the end)."""
        if self.files is not None:
            n = len(self.files)
            if not -n <= k < n:
                raise ValueError(f"--reference {k}: INPUT has {n} frames")
            return frame_io.read_image(self.files[k])
        if k < 0:
            # The count a container states can be wrong: count by reading.
            n = sum(1 for _ in self)
            if not -n <= k:
                raise ValueError(f"--reference {k}: INPUT has {n} frames")
            k += n
        for i, img in enumerate(self):
            if i == k:
                return img
        raise ValueError(f"--reference {k}: INPUT has {i + 1} frames")


def chunks(frames: Iterator[np.ndarray], size: int) -> Iterator[list[np.ndarray]]:
    """Consecutive lists of ``size`` frames (the last may be shorter)."""
    buf: list[np.ndarray] = []
    for f in frames:
        buf.append(f)
        if len(buf) == size:
            yield buf
            buf = []
    if buf:
        yield buf


def _reference(source: FrameSource, ref: str | None) -> np.ndarray:
    if ref is None:
        return source.frame(0)
    if ref.lstrip("-").isdigit():
        return source.frame(int(ref))
    return frame_io.read_image(Path(ref))


def marker_rows(reference: Any, result: Any, first: int = 0) -> Iterator[tuple[Any, ...]]:
    """Rows ``frame,marker,row,col,x0,y0,x,y,tracked`` of ``result``, whose frame 0 is frame
    ``first`` of the recording."""
    ref = reference.positions
    rows = reference.row
    cols = reference.col
    ref_txt = [(f"{ref[i, 0]:.3f}", f"{ref[i, 1]:.3f}") for i in range(len(ref))]
    for k in range(len(result)):
        pos = result.positions[k]
        tr = result.tracked[k]
        for i in range(len(ref)):
            yield (
                first + k,
                i,
                int(rows[i]),
                int(cols[i]),
                ref_txt[i][0],
                ref_txt[i][1],
                f"{pos[i, 0]:.3f}",
                f"{pos[i, 1]:.3f}",
                int(tr[i]),
            )


def slip_rows(result: Any, first: int = 0) -> Iterator[tuple[Any, ...]]:
    """Rows ``frame,contact,slip,deviating,rotation_deg`` of ``result`` (frame 0 = ``first``)."""
    for k in range(len(result)):
        yield (
            first + k,
            int(result.contact[k]),
            int(result.slip[k]),
            int(result.deviating[k]),
            f"{result.rotation_deg[k]:.4f}",
        )


@dataclass
class Series:
    """Per-frame figures of the plot, gathered chunk by chunk (a few floats per frame)."""

    mean_mag: list[np.ndarray] = field(default_factory=list)
    mean_shift: list[np.ndarray] = field(default_factory=list)
    contact: list[np.ndarray] = field(default_factory=list)
    slip: list[np.ndarray] = field(default_factory=list)

    def add(self, result: Any) -> None:
        """Append the figures of the next chunk's tracking ``result``."""
        tr = result.tracked
        mag = np.linalg.norm(result.displacement, axis=-1)
        self.mean_mag.append(
            np.where(tr.any(1), (mag * tr).sum(1) / np.maximum(tr.sum(1), 1), np.nan)
        )
        self.mean_shift.append(np.asarray(result.mean_shift))
        self.contact.append(np.asarray(result.contact, dtype=bool))
        self.slip.append(np.asarray(result.slip, dtype=bool))

    def arrays(self) -> dict[str, np.ndarray]:
        """The figures of all frames so far, one array each: ``mean_mag`` (px), ``mean_shift``
        (frames x 2, px), ``contact`` and ``slip`` (bool)."""
        if not self.contact:
            return {
                "mean_mag": np.zeros(0),
                "mean_shift": np.zeros((0, 2)),
                "contact": np.zeros(0, bool),
                "slip": np.zeros(0, bool),
            }
        return {
            "mean_mag": np.concatenate(self.mean_mag),
            "mean_shift": np.concatenate(self.mean_shift),
            "contact": np.concatenate(self.contact),
            "slip": np.concatenate(self.slip),
        }


def annotate(
    frame: np.ndarray, reference: Any, result: Any, k: int, scale: float, label: int | None = None
) -> np.ndarray:
    """BGR image of frame ``k`` of ``result`` with an arrow from each reference marker along its
    flow (green tracked, red lost) and the frame's number (``label``, default ``k``) and
    decision in the corner."""
    import cv2

    img = np.ascontiguousarray(frame[:, :, ::-1])
    ref = reference.positions
    disp = result.displacement[k]
    for i in range(len(ref)):
        a = (round(float(ref[i, 0])), round(float(ref[i, 1])))
        b = (
            round(float(ref[i, 0] + scale * disp[i, 0])),
            round(float(ref[i, 1] + scale * disp[i, 1])),
        )
        color = (0, 220, 0) if result.tracked[k, i] else (0, 0, 255)
        cv2.arrowedLine(img, a, b, color, 1, cv2.LINE_AA, tipLength=0.3)
    n = k if label is None else label
    label_txt = f"{n}  {'SLIP' if result.slip[k] else ('contact' if result.contact[k] else '')}"
    cv2.putText(img, label_txt, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
    return img


def plot(path: Path, series: Series | Any) -> None:
    """Mean displacement (magnitude and x, y), contact and slip over frames (``series``: a
    Series, or a TrackResult of the whole recording)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tactinsert.atomic_io import write_bytes

    if not isinstance(series, Series):
        whole = Series()
        whole.add(series)
        series = whole
    a = series.arrays()
    f = np.arange(len(a["contact"]))
    mean_mag = a["mean_mag"]
    fig, ax = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True, height_ratios=(3, 1))
    ax[0].plot(f, mean_mag, label="mean |displacement|")
    ax[0].plot(f, a["mean_shift"][:, 0], label="mean dx")
    ax[0].plot(f, a["mean_shift"][:, 1], label="mean dy")
    ax[0].set_ylabel("pixels")
    ax[0].legend(loc="upper left", fontsize=8)
    ax[0].grid(alpha=0.3)
    ax[1].step(f, a["contact"].astype(int), where="mid", label="contact")
    ax[1].step(f, a["slip"].astype(int) * 0.9, where="mid", label="slip")
    ax[1].set_yticks([0, 1], ["no", "yes"])
    ax[1].set_xlabel("frame")
    ax[1].legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    write_bytes(path, buf.getvalue())


def run(args: argparse.Namespace) -> int:
    """Track the recording ``args.input`` chunk by chunk and write the CSVs, the annotated
    frames and the plot into the output folder; return 0."""
    import cv2
    from tqdm import tqdm

    from tactinsert.atomic_io import atomic_open, check_writable, write_bytes
    from tactinsert.tactile.tracking import MarkerTracker

    out: Path = check_writable(args.out, folder=True)
    progress = not args.no_progress
    source = FrameSource(args.input)
    reference_frame = _reference(source, args.reference)
    shape = reference_frame.shape
    tracker = MarkerTracker.from_reference(reference_frame)
    ref = tracker.reference
    stream = tracker.stream()
    out.mkdir(parents=True, exist_ok=True)
    series = Series()
    n = 0
    with (
        atomic_open(out / "markers.csv", "w") as fm,
        atomic_open(out / "slip.csv", "w") as fs,
        tqdm(total=source.total, desc="tracking", unit="frame", disable=not progress) as bar,
    ):
        wm = csv.writer(fm, lineterminator="\n")
        ws = csv.writer(fs, lineterminator="\n")
        wm.writerow(MARKERS_HEADER)
        ws.writerow(SLIP_HEADER)
        for frames in chunks(iter(source), args.chunk):
            for j, fr in enumerate(frames):
                if fr.shape != shape:
                    raise ValueError(f"frame {n + j} is {fr.shape}, the reference frame is {shape}")
            result = stream.track(np.stack(frames))
            wm.writerows(marker_rows(ref, result, first=n))
            ws.writerows(slip_rows(result, first=n))
            series.add(result)
            if not args.no_images:
                for j, fr in enumerate(frames):
                    img = annotate(fr, ref, result, j, args.arrow_scale, label=n + j)
                    ok, png = cv2.imencode(".png", img)
                    if not ok:
                        raise ValueError(f"cannot encode annotated frame {n + j}")
                    write_bytes(out / "annotated" / f"frame_{n + j:05d}.png", png.tobytes())
            n += len(frames)
            bar.update(len(frames))
    plot(out / "displacement.png", series)
    a = series.arrays()
    print(
        f"{n} frames, {len(ref)} markers (spacing {ref.spacing:.1f} px); "
        f"contact in {int(a['contact'].sum())}, slip in {int(a['slip'].sum())} frames; "
        f"wrote {out}/markers.csv, slip.csv, displacement.png"
        + ("" if args.no_images else ", annotated/")
    )
    return 0
