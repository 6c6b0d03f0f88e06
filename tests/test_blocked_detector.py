"""BlockedDetector: per-frame block evidence and its persistence, computed by hand."""

from __future__ import annotations

import numpy as np

from tactinsert.sensors import BlockedDetector

T60 = np.arange(1, 31) / 60.0  # 30 frames at 60 fps


def _evidence(det: BlockedDetector, dev: list[list[int]], shift_y: list[list[float]]) -> np.ndarray:
    d = np.asarray(dev)
    shift = np.zeros((*d.shape, 2))
    shift[..., 1] = shift_y
    return det.frame_evidence(d, shift, n_markers=[200, 100], spacing=[30.0, 20.0])


def test_frame_evidence_uses_fractions_of_markers_and_spacing() -> None:
    det = BlockedDetector(deviating_fraction=0.45, vertical_shift_spacings=0.2, persist_s=0.2)
    ev = _evidence(
        det,
        dev=[[89, 0], [90, 0], [0, 44], [0, 45], [0, 0], [0, 0], [0, 0], [0, 0]],
        # 0.2 spacing = 6 px on sensor 0, 4 px on sensor 1; either sign (image rows)
        shift_y=[[0, 0], [0, 0], [0, 0], [0, 0], [5.9, 3.9], [-6.0, 0], [0, 4.0], [0, -3.9]],
    )
    assert ev.tolist() == [False, True, False, True, False, True, True, False]


def test_blocked_needs_the_evidence_to_persist() -> None:
    det = BlockedDetector(persist_s=0.2)
    ev = np.zeros(30, bool)
    ev[5:16] = True  # 11 frames = 0.183 s: a brush
    assert not det.decide(ev, T60)
    ev[16] = True  # 12 frames = 0.2 s in a row
    assert det.decide(ev, T60)
    gaps = np.zeros(30, bool)
    gaps[::2] = True  # half the frames, never two in a row
    assert not det.decide(gaps, T60)
    # the same 0.2 s on the 12 kept frames (every 2.6th frame): 5 frames in a row
    kept = np.round(np.linspace(0, 29, 12)).astype(int)
    ev12 = np.zeros(12, bool)
    ev12[6:11] = True
    assert det.decide(ev12, T60[kept]) and not det.decide(ev12[:10], T60[kept][:10])
    assert not det.decide(np.zeros(0, bool), np.zeros(0))
