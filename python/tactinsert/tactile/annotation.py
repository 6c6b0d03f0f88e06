"""Annotated frames of a tracked recording: flow arrows and the contact/slip state drawn on
the image, written as an MP4 video (``AnnotatedVideo``) or a PNG sequence (``PngSequence``)."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

VIDEO_FOURCC = "mp4v"
"""MPEG-4 Part 2: the MP4 codec that the opencv-python-headless wheels from PyPI encode with
their bundled FFmpeg (H.264, ``avc1``, is not built into them)."""

TRACKED_BGR = (0, 220, 0)
LOST_BGR = (0, 0, 255)
STATE_BGR = {"": (90, 90, 90), "contact": (0, 165, 255), "SLIP": (0, 0, 255)}
"""Banner colours of the three states (none, contact, slip)."""


TIP_LENGTH = 0.3
"""Arrow head length as a fraction of the arrow's (cv2.arrowedLine's tipLength)."""


def _arrow_heads(a: np.ndarray, b: np.ndarray, tip: float) -> tuple[np.ndarray, np.ndarray]:
    """The two barb ends (M, 2) int32 of arrows from ``a`` to ``b`` (M, 2), as cv2.arrowedLine
    draws them: ``tip`` x the arrow's length from the point, 45 degrees to each side."""
    d = (a - b).astype(np.float64)
    size = np.hypot(d[:, 0], d[:, 1]) * tip
    ang = np.arctan2(d[:, 1], d[:, 0])
    out = []
    for turn in (np.pi / 4, -np.pi / 4):
        p = b + size[:, None] * np.stack([np.cos(ang + turn), np.sin(ang + turn)], axis=1)
        out.append(np.rint(p).astype(np.int32))
    return out[0], out[1]


def state_of(result: Any, k: int) -> str:
    """``"SLIP"``, ``"contact"`` or ``""``: the decision of frame ``k`` of ``result``."""
    if result.slip[k]:
        return "SLIP"
    return "contact" if result.contact[k] else ""


def annotate(
    frame_bgr: np.ndarray,
    reference: Any,
    result: Any,
    k: int,
    scale: float,
    label: int | None = None,
) -> np.ndarray:
    """A BGR copy of ``frame_bgr`` (frame ``k`` of ``result``) with an arrow from each
    reference marker along ``scale`` times its displacement (green tracked, red lost), and a
    banner with the frame's number (``label``, default ``k``), its state (contact, SLIP), the
    tracked count and the mean displacement; the banner and a frame border take the state's
    colour (``STATE_BGR``)."""
    import cv2

    img = np.array(frame_bgr, dtype=np.uint8, order="C", copy=True)
    ref = np.asarray(reference.positions, dtype=np.float64)
    disp = np.asarray(result.displacement[k], dtype=np.float64)
    tracked = np.asarray(result.tracked[k], dtype=bool)
    a = np.rint(ref).astype(np.int32)
    b = np.rint(ref + scale * disp).astype(np.int32)
    heads = _arrow_heads(a, b, TIP_LENGTH)
    for sel, color in ((tracked, TRACKED_BGR), (~tracked, LOST_BGR)):
        if sel.any():
            shafts = np.stack([a[sel], b[sel]], axis=1)
            tips = np.stack([heads[0][sel], b[sel], heads[1][sel]], axis=1)
            cv2.polylines(img, list(shafts), False, color, 1, cv2.LINE_AA)
            cv2.polylines(img, list(tips), False, color, 1, cv2.LINE_AA)
    state = state_of(result, k)
    color = STATE_BGR[state]
    h, w = img.shape[:2]
    n = k if label is None else label
    mag = np.linalg.norm(disp[tracked], axis=1)
    mean = float(mag.mean()) if len(mag) else float("nan")
    text = f"{n}  {state or 'no contact'}  {int(tracked.sum())}/{len(ref)}  {mean:.2f} px"
    cv2.rectangle(img, (0, 0), (w - 1, 18), color, -1)
    cv2.rectangle(img, (0, 0), (w - 1, h - 1), color, 2)
    cv2.putText(img, text, (4, 13), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1)
    return img


def video_size(width: int, height: int) -> tuple[int, int]:
    """(width, height) of the video of frames ``width`` x ``height``: rounded up to even, as
    MPEG-4 encodes whole 2 x 2 chroma blocks (odd sizes are padded with one black column or
    row on the right or bottom)."""
    return width + width % 2, height + height % 2


class AnnotatedVideo:
    """An MP4 video written frame by frame (BGR uint8, all of one size; odd sizes padded as
    ``video_size``), under a temporary name beside ``path`` until ``close`` renames it into
    place (``abort`` deletes it): a run that stops part way leaves no truncated video behind."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path = Path(path)
        self.fps = float(fps)
        self._writer: Any = None
        self._size: tuple[int, int] | None = None
        self.frames = 0
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.stem}.", suffix=".mp4", dir=path.parent)
        os.close(fd)  # OpenCV opens it by name; the .mp4 suffix picks the container
        self._tmp = Path(tmp)

    def write(self, img: np.ndarray) -> None:
        """Append the BGR frame ``img`` (H, W, 3) uint8."""
        import cv2

        h, w = img.shape[:2]
        vw, vh = video_size(w, h)
        if (vw, vh) != (w, h):
            img = cv2.copyMakeBorder(img, 0, vh - h, 0, vw - w, cv2.BORDER_CONSTANT, value=0)
        if self._writer is None:
            self._writer = cv2.VideoWriter(
                str(self._tmp), cv2.VideoWriter_fourcc(*VIDEO_FOURCC), self.fps, (vw, vh)
            )
            if not self._writer.isOpened():
                self.abort()
                raise ValueError(
                    f"OpenCV {cv2.__version__} cannot write {VIDEO_FOURCC} MP4 video "
                    f"({self.path}); rerun with --images png for a PNG sequence instead"
                )
            self._size = (w, h)
        elif (w, h) != self._size:
            raise ValueError(f"annotated frame is {w} x {h}, the video is {self._size}")
        self._writer.write(img)
        self.frames += 1

    def close(self) -> None:
        """Finish the video and rename it to ``path``."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        mask = os.umask(0)
        os.umask(mask)
        os.chmod(self._tmp, 0o666 & ~mask)  # mkstemp makes 0600; give open()'s usual mode
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        """Stop and delete the partial video."""
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self._tmp)


class PngSequence:
    """Annotated frames as ``frame_NNNNN.png`` files in a folder, each written atomically."""

    def __init__(self, folder: Path) -> None:
        self.folder = Path(folder)
        self.frames = 0

    def write(self, img: np.ndarray, number: int) -> None:
        """Write the BGR frame ``img`` as frame ``number``."""
        import cv2

        from tactinsert.atomic_io import write_bytes

        ok, png = cv2.imencode(".png", img)
        if not ok:
            raise ValueError(f"cannot encode annotated frame {number}")
        write_bytes(self.folder / f"frame_{number:05d}.png", png.tobytes())
        self.frames += 1
