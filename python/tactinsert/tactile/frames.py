"""Reading recorded tactile frames: image files and folders of them, as RGB uint8 arrays."""

from __future__ import annotations

from collections.abc import Sequence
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
