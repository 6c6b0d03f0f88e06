"""Reading recorded tactile frames: image files, folders of them, videos and ``.npy`` arrays,
as uint8 arrays."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def image_files(folder: str | Path) -> list[Path]:
    """The image files of ``folder`` (by suffix, ``IMAGE_SUFFIXES``), sorted by name."""
    return sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)


def read_image(path: Path) -> np.ndarray:
    """The image at ``path`` as (H, W, 3) RGB uint8 (ValueError naming it if unreadable)."""
    import cv2  # lazily: OpenCV costs start-up time that the simulator-only paths do not need

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"cannot read image {path}")
    return np.ascontiguousarray(img[:, :, ::-1])  # BGR -> RGB


def load_frame_folders(folders: Sequence[str | Path]) -> np.ndarray:
    """Images of each folder (one folder per sensor, sorted by name) as (F, P, H, W, 3) uint8."""
    per_sensor = []
    for folder in folders:
        files = image_files(folder)
        if not files:
            raise FileNotFoundError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {folder}")
        per_sensor.append(np.stack([read_image(p) for p in files]))
    n = min(len(s) for s in per_sensor)
    return np.stack([s[:n] for s in per_sensor], axis=1)


def read_image_bgr(path: Path) -> np.ndarray:
    """The image at ``path`` as (H, W, 3) uint8 in OpenCV's BGR order (ValueError naming it if
    unreadable)."""
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"cannot read image {path}")
    return img


NPY_SUFFIX = ".npy"
"""A numpy array file of frames (F, H, W, 3) RGB or (F, H, W) gray uint8."""


class FrameSource:
    """The frames of a recording: a video file OpenCV reads, a folder of images (sorted by file
    name) or a ``.npy`` array of frames (F, H, W, 3) RGB or (F, H, W) gray uint8, read in order.

    ``total`` is the frame count where known (folders, arrays, videos whose container says).
    Iterating yields RGB frames one by one; ``chunks`` yields arrays of consecutive frames in
    the source's own channel order (``channel_order``: ``"bgr"`` for videos and images as
    OpenCV decodes them, ``"rgb"`` or ``"gray"`` for arrays), which saves a copy per frame: the
    tracker's intensity is r + g + b, the same in either order.
    """

    def __init__(self, path: Path) -> None:
        import cv2

        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"INPUT {path} does not exist")
        self.path = path
        self.files: list[Path] | None = None
        self.array: np.ndarray | None = None
        self.total: int | None = None
        self.channel_order = "bgr"
        if path.is_dir():
            files = image_files(path)
            if not files:
                raise ValueError(
                    f"INPUT folder {path} holds no images ({', '.join(IMAGE_SUFFIXES)})"
                )
            self.files = files
            self.total = len(files)
            return
        if path.suffix.lower() == NPY_SUFFIX:
            try:
                arr = np.load(path, mmap_mode="r", allow_pickle=False)
            except (OSError, ValueError) as exc:
                raise ValueError(f"INPUT {path}: not a readable .npy array ({exc})") from exc
            if arr.dtype != np.uint8 or not (
                arr.ndim == 3 or (arr.ndim == 4 and arr.shape[-1] == 3)
            ):
                raise ValueError(
                    f"INPUT {path}: expected frames (F, H, W, 3) or (F, H, W) uint8, got "
                    f"{arr.shape} {arr.dtype}"
                )
            if len(arr) == 0:
                raise ValueError(f"INPUT {path} holds no frames")
            self.array = arr
            self.total = len(arr)
            self.channel_order = "rgb" if arr.ndim == 4 else "gray"
            return
        cap = cv2.VideoCapture(str(path))
        if not cap.isOpened():
            raise ValueError(f"OpenCV cannot open the video {path}")
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.fps = float(cap.get(cv2.CAP_PROP_FPS))
        cap.release()
        self.total = count if count > 0 else None

    @property
    def frame_rate(self) -> float | None:
        """Frames per second the video's container states (None for folders, arrays, or a
        video that states none)."""
        fps = getattr(self, "fps", 0.0)
        return fps if fps > 0 else None

    def __iter__(self) -> Iterator[np.ndarray]:
        for chunk in self.chunks(1):
            yield to_rgb(chunk[0], self.channel_order)

    def chunks(self, size: int, reuse: bool = False) -> Iterator[np.ndarray]:
        """Arrays (n, H, W, 3) or (n, H, W) uint8 of ``size`` consecutive frames (the last may
        be shorter) in ``channel_order``. Each array is new (the caller may keep it), unless
        ``reuse``: then a video's frames are decoded into one buffer, refilled for the next
        chunk (which saves allocating and faulting in a chunk's memory each time)."""
        import cv2

        if self.array is not None:
            for s in range(0, len(self.array), size):
                yield np.ascontiguousarray(self.array[s : s + size])
            return
        if self.files is not None:
            for s in range(0, len(self.files), size):
                yield _stack_same([read_image_bgr(f) for f in self.files[s : s + size]], s)
            return
        cap = cv2.VideoCapture(str(self.path))
        try:
            n = 0
            buf: np.ndarray | None = None
            j = 0
            while True:
                if buf is None:
                    ok, img = cap.read()
                    if not ok:
                        break
                    buf = np.empty((size, *img.shape), np.uint8)
                    buf[0] = img
                else:
                    ok, _ = cap.read(buf[j])
                    if not ok:
                        break
                j += 1
                n += 1
                if j == size:
                    yield buf
                    buf, j = (buf if reuse else np.empty_like(buf)), 0
            if buf is not None and j:
                yield buf[:j]
            if n == 0:
                raise ValueError(f"the video {self.path} holds no frames")
        finally:
            cap.release()

    def frame(self, k: int) -> np.ndarray:
        """Frame ``k`` (negative: from the end) as RGB (or gray for gray arrays)."""
        if self.files is not None or self.array is not None:
            n = int(self.total or 0)
            if not -n <= k < n:
                raise ValueError(f"--reference {k}: INPUT has {n} frames")
            if self.array is not None:
                return np.array(self.array[k])
            return read_image(self.files[k])  # type: ignore[index]
        if k < 0:
            # The count a container states can be wrong: count by reading.
            n = sum(len(c) for c in self.chunks(64))
            if not -n <= k:
                raise ValueError(f"--reference {k}: INPUT has {n} frames")
            k += n
        i = -1
        for i, img in enumerate(self):
            if i == k:
                return img
        raise ValueError(f"--reference {k}: INPUT has {i + 1} frames")


def to_rgb(frame: np.ndarray, order: str) -> np.ndarray:
    """``frame`` (H, W, 3) or (H, W) in channel ``order`` (``"bgr"``, ``"rgb"``, ``"gray"``) as
    RGB (gray stays (H, W))."""
    if order == "bgr":
        return np.ascontiguousarray(frame[:, :, ::-1])
    return np.asarray(frame)


def to_bgr(frame: np.ndarray, order: str) -> np.ndarray:
    """``frame`` (H, W, 3) or (H, W) in channel ``order`` as (H, W, 3) BGR, for OpenCV."""
    import cv2

    if order == "bgr":
        return frame
    if order == "gray":
        return cv2.cvtColor(np.ascontiguousarray(frame), cv2.COLOR_GRAY2BGR)
    return np.ascontiguousarray(frame[:, :, ::-1])


def _stack_same(images: list[np.ndarray], first: int) -> np.ndarray:
    shape = images[0].shape
    for j, im in enumerate(images):
        if im.shape != shape:
            raise ValueError(f"frame {first + j} is {im.shape}, frame {first} is {shape}")
    return np.stack(images)
