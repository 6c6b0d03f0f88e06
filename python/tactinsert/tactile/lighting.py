"""Illumination of a recording against its reference frame: exposure differences normalised,
lighting that cannot be normalised refused with the measured difference.

The tracker compares each marker's dark mass and shape with the reference's, which makes it
sensitive to the frame's overall brightness: a frame that is a uniformly scaled copy of the
reference shows a spurious displacement that grows with the scale (docs/results.md has the
measurement on the real GelSlim 3.0 frames). A frame whose brightness differs from the
reference's is therefore scaled back, channel by channel, to the reference's mean (a lookup
table per channel, only for frames that need it). What a gain cannot undo is refused:
- frames darker than 1 / ``MAX_EXPOSURE_RATIO`` of the reference or brighter than
  ``MAX_EXPOSURE_RATIO`` times (too few grey levels left, or clipped),
- frames with ``MAX_NEW_SATURATION`` more of their pixels clipped at 255 than the reference
  (overexposed: markers in the clipped region are gone),
- frames whose lighting pattern differs from the reference's beyond what normalising can
  follow: after the gain, a block of a 4 x 4 division of the frame is more than
  ``MAX_BLOCK_CHANGE`` brighter or darker than in the reference (another sensor or set-up).

A lighting pattern that changed less (a vignette or light that the reference does not have,
a block off by more than ``LOWPASS_TRIGGER``) is normalised pixel by pixel: the frame is
multiplied by the ratio of the reference's low-pass illumination to its own.

Uneven but constant lighting and vignetting, present in the reference as in the frames, need
nothing here: the detector normalises each frame by its own coarse background.

The statistics are taken on a sparse grid of pixels (``SAMPLE_ROWS``).
"""

from __future__ import annotations

import numpy as np

SAMPLE_ROWS = 40
"""The statistics sample about this many rows and as many columns per row's length (every
12th pixel of every 12th row of a 640 x 480 frame: 2,160 samples; every 8th of a 427 x 320)."""


def _stride(shape: tuple[int, ...]) -> int:
    return max(1, min(shape[0], shape[1]) // SAMPLE_ROWS)


GAIN_TOLERANCE = 0.03
"""Gains within 3 % of 1 are left as they are: the real GelSlim 3.0 presses change the
median ratio to the reference by up to 2 % in a channel (contact shading, not exposure)."""
LIT = 16.0
"""Reference samples darker than this grey level are left out of the gain (noise, markers)."""
MAX_EXPOSURE_RATIO = 2.0
"""Frames more than this factor brighter or darker than the reference are refused."""
MAX_NEW_SATURATION = 0.05
"""Refused when this fraction more of the frame's pixels than the reference's is clipped."""
LOWPASS_TRIGGER = 0.1
"""A frame in which a block of the 4 x 4 division differs from the reference's by more than
this fraction after the gain is normalised by the low-pass illumination (the real GelSlim 3.0
presses change a block's background by up to 0.082 through their shading, and are left
alone)."""
MAX_BLOCK_CHANGE = 0.25
"""Refused when a block differs by more than this fraction (ref.jpg against the frame of
another GelSlim 3.0 set-up, insertion_frame.jpg: 0.257; a vignette the reference lacks, 55 % darker corners: 0.17)."""
LOWPASS_SIGMA = 0.75
"""Width (Gaussian sigma) of the low-pass illumination, in marker spacings: wide enough that
a marker barely shows in it, narrow enough to follow a vignette."""
LOWPASS_STEP = 8
"""The low-pass is computed on the frame shrunk by this factor (area averaging)."""
BLOCKS = 4
BACKGROUND_QUANTILE = 0.75
"""A block's illumination is this quantile of its samples' brightness: markers cover well
under a quarter of the pad, so it reads the gel between them, however they move."""


class LightingError(ValueError):
    """A frame whose illumination differs from the reference's in a way a gain cannot undo."""


def _stats(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame of ``frames`` (n, H, W[, C]) uint8: channel means (n, C), the fraction of
    sampled pixels clipped in any channel (n,), and block backgrounds (``BACKGROUND_QUANTILE``) of the channel sum
    (n, BLOCKS, BLOCKS)."""
    st = _stride(frames.shape[1:])
    s = frames[:, ::st, ::st]
    if s.ndim == 3:
        s = s[..., None]
    f = s.astype(np.float32)
    means = f.mean(axis=(1, 2))
    clipped = (s == 255).any(axis=-1).mean(axis=(1, 2))
    tot = f.sum(axis=-1)
    n, h, w = tot.shape
    hb, wb = h // BLOCKS, w // BLOCKS
    cells = tot[:, : hb * BLOCKS, : wb * BLOCKS].reshape(n, BLOCKS, hb, BLOCKS, wb)
    cells = cells.transpose(0, 1, 3, 2, 4).reshape(n, BLOCKS, BLOCKS, hb * wb)
    # The block's background, not its markers: the sample at BACKGROUND_QUANTILE.
    q = int(BACKGROUND_QUANTILE * (hb * wb - 1))
    blocks = np.partition(cells, q, axis=-1)[..., q]
    return means, clipped, blocks


class IlluminationCheck:
    """Checks and normalises frames against the reference ``reference`` (H, W, 3) or (H, W)
    uint8, whose channels are in the same order as the frames', with markers ``spacing`` px
    apart (which sets the low-pass's width)."""

    def __init__(self, reference: np.ndarray, spacing: float) -> None:
        means, clipped, blocks = _stats(np.asarray(reference)[None])
        if (means <= 0).any():
            raise LightingError("the reference frame has a channel that is black throughout")
        self.means = means[0]
        self.clipped = float(clipped[0])
        self.blocks = blocks[0]
        self._stride = _stride(np.shape(reference))
        st = self._stride
        self._sample = np.asarray(reference)[::st, ::st].astype(np.float32)
        if self._sample.ndim == 2:
            self._sample = self._sample[..., None]
        self.sigma = LOWPASS_SIGMA * float(spacing) / LOWPASS_STEP
        self._ref = np.asarray(reference)
        self._ref_low: np.ndarray | None = None
        self.normalised = 0
        """Frames scaled so far."""

    def __call__(self, frames: np.ndarray, first: int = 0) -> np.ndarray:
        """``frames`` (n, H, W[, C]) with the frames whose brightness differs scaled to the
        reference's (a new array where any is scaled; ``frames`` itself where none is);
        LightingError naming the first refused frame (``first`` = the number of frame 0).

        A frame's channel means screen it (cheap); where one is more than GAIN_TOLERANCE off
        the reference's, its gain is the median over sampled pixels of frame / reference, per
        channel, which a contact's local shading barely moves."""
        means, clipped, blocks = _stats(frames)
        screened = np.abs(means / self.means - 1.0).max(axis=1) > GAIN_TOLERANCE
        gains = np.ones_like(means)
        for k in np.flatnonzero(screened):
            gains[k] = self._median_ratio(frames[k])
        change = np.zeros(len(frames))
        for k in range(len(frames)):
            change[k] = self._refuse(
                first + k, float(gains[k].mean()), float(clipped[k]), blocks[k]
            )
        scale = np.abs(gains - 1.0).max(axis=1) > GAIN_TOLERANCE
        lowpass = change > LOWPASS_TRIGGER
        if not (scale | lowpass).any():
            return frames
        out = np.array(frames, copy=True)
        for k in np.flatnonzero(scale | lowpass):
            if lowpass[k]:
                out[k] = self._flatten(frames[k])
            else:
                out[k] = _apply_gain(frames[k], 1.0 / gains[k])
            self.normalised += 1
        return out

    def _low(self, frame: np.ndarray) -> np.ndarray:
        import cv2

        h, w = frame.shape[:2]
        small = cv2.resize(
            frame.astype(np.float32),
            (max(1, w // LOWPASS_STEP), max(1, h // LOWPASS_STEP)),
            interpolation=cv2.INTER_AREA,
        )
        small = cv2.GaussianBlur(small, (0, 0), self.sigma, borderType=cv2.BORDER_REPLICATE)
        return cv2.resize(small, (w, h), interpolation=cv2.INTER_LINEAR).reshape(frame.shape)

    def _flatten(self, frame: np.ndarray) -> np.ndarray:
        """``frame`` times the ratio of the reference's low-pass illumination to its own."""
        if self._ref_low is None:
            self._ref_low = self._low(self._ref)
        ratio = self._ref_low / np.maximum(self._low(frame), 1.0)
        return np.clip(np.rint(frame * ratio), 0, 255).astype(np.uint8)

    def _median_ratio(self, frame: np.ndarray) -> np.ndarray:
        s = frame[:: self._stride, :: self._stride].astype(np.float32)
        if s.ndim == 2:
            s = s[..., None]
        ok = self._sample > LIT
        return np.array(
            [
                np.median(s[..., c][ok[..., c]] / self._sample[..., c][ok[..., c]])
                if ok[..., c].any()
                else 1.0
                for c in range(s.shape[-1])
            ]
        )

    def _refuse(self, number: int, r: float, clipped: float, blocks: np.ndarray) -> float:
        """LightingError where frame ``number`` cannot be normalised; else its largest block
        change after the gain ``r``."""
        name = f"frame {number}"
        if not 1.0 / MAX_EXPOSURE_RATIO <= r <= MAX_EXPOSURE_RATIO:
            raise LightingError(
                f"{name} is {r:.2f} times as bright as the reference frame (more than a "
                f"factor {MAX_EXPOSURE_RATIO:g}): a reference taken at another exposure or "
                "lights that changed; take the reference at the recording's exposure "
                "(--reference), or --lighting ignore to track it as it is"
            )
        if clipped - self.clipped > MAX_NEW_SATURATION:
            raise LightingError(
                f"{name} is overexposed: {100 * clipped:.1f} % of its pixels are clipped at "
                f"255 against {100 * self.clipped:.1f} % in the reference, and markers there "
                "are lost; lower the camera's exposure or gain"
            )
        change = blocks / (self.blocks * r) - 1.0
        worst = float(np.abs(change).max())
        if worst > MAX_BLOCK_CHANGE:
            i, j = np.unravel_index(np.abs(change).argmax(), change.shape)
            raise LightingError(
                f"{name}: the lighting differs from the reference frame's (block row {i}, "
                f"col {j} of a {BLOCKS} x {BLOCKS} division is {100 * change[i, j]:+.0f} % "
                f"after matching the overall brightness, more than the "
                f"{100 * MAX_BLOCK_CHANGE:.0f} % that normalising follows): lights moved or changed, or the reference "
                "is from another set-up or sensor; use a reference from this recording "
                "(--reference), or --lighting ignore"
            )
        return worst


def _apply_gain(frame: np.ndarray, gain: np.ndarray) -> np.ndarray:
    """``frame`` with channel c multiplied by ``gain[c]``, rounded and clipped to uint8."""
    import cv2

    levels = np.arange(256, dtype=np.float64)
    lut = np.clip(np.rint(levels[:, None] * gain[None, :]), 0, 255).astype(np.uint8)
    if frame.ndim == 2:
        return cv2.LUT(frame, lut[:, 0])
    return cv2.LUT(frame, lut.reshape(256, 1, -1))
