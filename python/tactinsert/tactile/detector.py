"""Blocked or not: the attempt's decision from the tracker's per-frame slip evidence.

``BlockedDetector`` turns the tracker's per-frame slip evidence into the
attempt's decision. The tracker's own per-frame ``slip`` (a handful of markers off the rigid fit)
also fires while the object merely brushes a wall edge on its way into the hole (tilt and local
shear of the pad); a blocked object is stopped by the fixture and pushed up in the grasp for the
rest of the window, so the decision asks for strong evidence (the stuck region broken: nearly
half of the markers off the rigid fit, or the pad's contact pushed along the gripper's vertical
axis, image rows: the pad's mean by a fifth of the marker spacing, or the most displaced markers,
the contact region, by 0.3 spacings) that PERSISTS for ``persist_s``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BlockedDetector:
    """Blocked from the tracker's slip evidence (fractions of markers and of marker spacing, so
    that it does not depend on the image size).

    A frame shows block evidence when, on either sensor, at least ``deviating_fraction`` of the
    markers deviate from the rigid fit of the motion since the first frame (the stuck region is
    broken), or the mean marker shift along the image rows (the gripper's vertical axis: the object
    pushed up in the grasp) reaches ``vertical_shift_spacings`` marker spacings, or the
    ``contact_percentile``-th percentile of the tracked markers' row shift reaches
    ``contact_shift_spacings`` spacings (the contact region pushed up: a narrow contact, an edge
    of the hexagon or a cylinder's line, hardly moves the pad's mean). The attempt is blocked when
    the evidence lasts ``persist_s`` seconds in a row (frames at ``frame_times``).
    Measured on 2 x 240 hole attempts (docs/results.md, probe): agreement with the simulator's
    truth 0.64 with the raw slip flag; 0.86 without the percentile term, 0.89-0.93 with it (missed
    blocks, i.e. false successes, 16-21 -> 1-3 of 240)."""

    deviating_fraction: float = 0.45
    vertical_shift_spacings: float = 0.2
    persist_s: float = 0.2
    contact_percentile: float = 98.0
    contact_shift_spacings: float = 0.3

    def frame_evidence(
        self,
        deviating: np.ndarray,
        mean_shift: np.ndarray,
        n_markers: Sequence[int],
        spacing: Sequence[float],
        contact_shift: np.ndarray | None = None,
    ) -> np.ndarray:
        """(F,) bool from deviating (F, P), mean_shift (F, P, 2) px, per-sensor counts and
        spacings, and optionally contact_shift (F, P) px (``contact_shift_of``)."""
        dev = np.asarray(deviating, dtype=np.float64) / np.maximum(
            np.asarray(n_markers, dtype=np.float64), 1.0
        )
        sp = np.asarray(spacing, dtype=np.float64)
        shift_y = np.abs(np.nan_to_num(np.asarray(mean_shift, dtype=np.float64)[..., 1]))
        pushed = shift_y >= self.vertical_shift_spacings * sp
        if contact_shift is not None:
            local = np.nan_to_num(np.asarray(contact_shift, dtype=np.float64))
            pushed = pushed | (local >= self.contact_shift_spacings * sp)
        return ((dev >= self.deviating_fraction) | pushed).any(axis=1)

    def contact_shift_of(self, displacement: np.ndarray, tracked: np.ndarray) -> np.ndarray:
        """(F,) px: the ``contact_percentile``-th percentile over the markers of |row shift|
        (displacement (F, M, 2) px; untracked markers (F, M) count as unmoved)."""
        dy = np.abs(np.nan_to_num(np.asarray(displacement, dtype=np.float64)[..., 1]))
        dy = np.where(np.asarray(tracked, dtype=bool), dy, 0.0)
        if dy.shape[-1] == 0:
            return np.zeros(dy.shape[0])
        return np.percentile(dy, self.contact_percentile, axis=-1)

    def evidence_and_decision(
        self,
        deviating: np.ndarray,
        mean_shift: np.ndarray,
        n_markers: Sequence[int],
        spacing: Sequence[float],
        contact_shift: np.ndarray | None,
        frame_times: np.ndarray,
    ) -> tuple[np.ndarray, bool]:
        """``frame_evidence`` of an attempt's tracker statistics and its ``decide``."""
        ev = self.frame_evidence(deviating, mean_shift, n_markers, spacing, contact_shift)
        return ev, self.decide(ev, frame_times)

    def decide(self, evidence: np.ndarray, frame_times: np.ndarray) -> bool:
        """True when the evidence (F,) holds over ``persist_s`` s in a row (times (F,) s; a
        frame counts for the interval up to the next one, the last for the median interval)."""
        ev = np.asarray(evidence, dtype=bool)
        t = np.asarray(frame_times, dtype=np.float64)
        if ev.size == 0:
            return False
        dt = np.diff(t)
        step = float(np.median(dt)) if dt.size else 1.0 / 60.0
        spans = np.append(dt, step)
        run = 0.0
        for e, s in zip(ev, spans, strict=True):
            run = run + s if e else 0.0
            if run >= self.persist_s - 1e-9:
                return True
        return False
