"""``tactinsert track``: track the markers of a real or rendered GelSlim recording.

INPUT is a video file OpenCV can read or a folder of images (sorted by name). The first frame
is the reference (no contact) unless ``--reference`` names another frame (an index into INPUT
or an image file). Writes ``markers.csv``, ``slip.csv``, an annotated PNG sequence with flow
arrows, and a plot of mean displacement, contact and slip over time.
"""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

import numpy as np

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
MARKERS_HEADER = ("frame", "marker", "row", "col", "x0", "y0", "x", "y", "tracked")
SLIP_HEADER = ("frame", "contact", "slip", "deviating", "rotation_deg")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "track",
        help="track markers of a video or image folder; write CSVs, arrows and a plot",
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
        "--arrow-scale", type=float, default=3.0, help="length of drawn arrows per pixel of flow"
    )
    p.add_argument("--no-images", action="store_true", help="skip the annotated PNG sequence")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    p.set_defaults(func=run)


def _read_image(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"cannot read image {path}")
    return np.ascontiguousarray(img[:, :, ::-1])


def read_frames(path: Path, progress: bool = True) -> list[np.ndarray]:
    """RGB frames of a video file or a folder of images (sorted by file name)."""
    import cv2
    from tqdm import tqdm

    if not path.exists():
        raise FileNotFoundError(f"INPUT {path} does not exist")
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise ValueError(f"INPUT folder {path} holds no images ({', '.join(IMAGE_SUFFIXES)})")
        return [_read_image(f) for f in tqdm(files, desc="reading", disable=not progress)]
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise ValueError(f"OpenCV cannot open the video {path}")
    frames = []
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
    with tqdm(total=total, desc="reading", disable=not progress) as bar:
        while True:
            ok, img = cap.read()
            if not ok:
                break
            frames.append(np.ascontiguousarray(img[:, :, ::-1]))
            bar.update(1)
    cap.release()
    if not frames:
        raise ValueError(f"the video {path} holds no frames")
    return frames


def _reference(frames: list[np.ndarray], ref: str | None) -> np.ndarray:
    if ref is None:
        return frames[0]
    if ref.lstrip("-").isdigit():
        k = int(ref)
        if not -len(frames) <= k < len(frames):
            raise ValueError(f"--reference {k}: INPUT has {len(frames)} frames")
        return frames[k]
    return _read_image(Path(ref))


def write_markers_csv(path: Path, reference, result) -> None:
    """One row per marker per frame: ``frame,marker,row,col,x0,y0,x,y,tracked``."""
    from tactinsert.atomic_io import atomic_open

    ref = reference.positions
    with atomic_open(path, "w") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(MARKERS_HEADER)
        for k in range(len(result)):
            pos = result.positions[k]
            tr = result.tracked[k]
            for i in range(len(ref)):
                w.writerow(
                    (
                        k,
                        i,
                        int(reference.row[i]),
                        int(reference.col[i]),
                        f"{ref[i, 0]:.3f}",
                        f"{ref[i, 1]:.3f}",
                        f"{pos[i, 0]:.3f}",
                        f"{pos[i, 1]:.3f}",
                        int(tr[i]),
                    )
                )


def write_slip_csv(path: Path, result) -> None:
    """One row per frame: ``frame,contact,slip,deviating,rotation_deg``."""
    from tactinsert.atomic_io import atomic_open

    with atomic_open(path, "w") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(SLIP_HEADER)
        for k in range(len(result)):
            w.writerow(
                (
                    k,
                    int(result.contact[k]),
                    int(result.slip[k]),
                    int(result.deviating[k]),
                    f"{result.rotation_deg[k]:.4f}",
                )
            )


def annotate(frame: np.ndarray, reference, result, k: int, scale: float) -> np.ndarray:
    """BGR image of frame ``k`` with an arrow from each reference marker along its flow
    (green tracked, red lost) and the frame's decision in the corner."""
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
    label = f"{k}  {'SLIP' if result.slip[k] else ('contact' if result.contact[k] else '')}"
    cv2.putText(img, label, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
    return img


def plot(path: Path, result) -> None:
    """Mean displacement (magnitude and x, y), contact and slip over frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from tactinsert.atomic_io import write_bytes

    f = np.arange(len(result))
    tr = result.tracked
    mag = np.linalg.norm(result.displacement, axis=-1)
    mean_mag = np.where(tr.any(1), (mag * tr).sum(1) / np.maximum(tr.sum(1), 1), np.nan)
    fig, ax = plt.subplots(2, 1, figsize=(7, 4.5), sharex=True, height_ratios=(3, 1))
    ax[0].plot(f, mean_mag, label="mean |displacement|")
    ax[0].plot(f, result.mean_shift[:, 0], label="mean dx")
    ax[0].plot(f, result.mean_shift[:, 1], label="mean dy")
    ax[0].set_ylabel("pixels")
    ax[0].legend(loc="upper left", fontsize=8)
    ax[0].grid(alpha=0.3)
    ax[1].step(f, result.contact.astype(int), where="mid", label="contact")
    ax[1].step(f, result.slip.astype(int) * 0.9, where="mid", label="slip")
    ax[1].set_yticks([0, 1], ["no", "yes"])
    ax[1].set_xlabel("frame")
    ax[1].legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120)
    plt.close(fig)
    write_bytes(path, buf.getvalue())


def run(args: argparse.Namespace) -> int:
    import cv2
    from tqdm import tqdm

    from tactinsert.atomic_io import write_bytes
    from tactinsert.tracking import MarkerTracker

    progress = not args.no_progress
    frames = read_frames(args.input, progress)
    reference_frame = _reference(frames, args.reference)
    shape = reference_frame.shape
    for k, fr in enumerate(frames):
        if fr.shape != shape:
            raise ValueError(f"frame {k} is {fr.shape}, the reference frame is {shape}")
    tracker = MarkerTracker.from_reference(reference_frame)
    ref = tracker.reference
    result = tracker.track(np.stack(frames))
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    write_markers_csv(out / "markers.csv", ref, result)
    write_slip_csv(out / "slip.csv", result)
    plot(out / "displacement.png", result)
    if not args.no_images:
        for k in tqdm(range(len(frames)), desc="annotating", disable=not progress):
            img = annotate(frames[k], ref, result, k, args.arrow_scale)
            ok, png = cv2.imencode(".png", img)
            if not ok:
                raise ValueError(f"cannot encode annotated frame {k}")
            write_bytes(out / "annotated" / f"frame_{k:05d}.png", png.tobytes())
    print(
        f"{len(frames)} frames, {len(ref)} markers (spacing {ref.spacing:.1f} px); "
        f"contact in {int(result.contact.sum())}, slip in {int(result.slip.sum())} frames; "
        f"wrote {out}/markers.csv, slip.csv, displacement.png"
        + ("" if args.no_images else ", annotated/")
    )
    return 0
