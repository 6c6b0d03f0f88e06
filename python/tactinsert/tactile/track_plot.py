"""The plot of a tracked recording: mean displacement, contact and slip over the frames,
gathered chunk by chunk (``Series``) and drawn once at the end (``plot``)."""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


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
