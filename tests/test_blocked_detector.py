"""BlockedDetector: per-frame block evidence and its persistence, computed by hand."""

from __future__ import annotations

import numpy as np
import pytest

from tactinsert.tactile.detector import BlockedDetector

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


def test_contact_shift_is_a_percentile_of_the_tracked_row_shifts() -> None:
    det = BlockedDetector(contact_percentile=90.0, contact_shift_spacings=0.3)
    # 1 frame, 10 markers: row shifts 0..9 px (x shifts ignored), the last one untracked
    disp = np.zeros((1, 10, 2))
    disp[0, :, 1] = -np.arange(10.0)
    disp[0, :, 0] = 50.0
    tracked = np.ones((1, 10), bool)
    tracked[0, 9] = False  # counts as unmoved: |dy| = 0, 0, 1, ..., 8
    # 90th percentile of (0, 0, 1, 2, 3, 4, 5, 6, 7, 8) by linear interpolation: 7.1
    assert det.contact_shift_of(disp, tracked)[0] == pytest.approx(7.1)
    # evidence: 0.3 spacing = 9 px on sensor 0 (spacing 30), 6 px on sensor 1 (spacing 20)
    none = np.zeros((3, 2), int)
    shift = np.zeros((3, 2, 2))
    local = np.array([[8.9, 5.9], [9.0, 0.0], [0.0, 6.0]])
    ev = det.frame_evidence(none, shift, [200, 100], [30.0, 20.0], contact_shift=local)
    assert ev.tolist() == [False, True, True]
    # without contact_shift the term is off
    assert not det.frame_evidence(none, shift, [200, 100], [30.0, 20.0]).any()


def _evidence_by_hand(det: BlockedDetector, rd) -> list[bool]:
    """Each frame's block evidence from a reading's fields, by the rule the detector documents:
    on either sensor, deviating markers >= deviating_fraction of its markers, or |mean row
    shift| >= vertical_shift_spacings spacings, or the contact shift >= contact_shift_spacings
    spacings."""
    out = []
    for f in range(len(rd.deviating)):
        hit = False
        for s in range(len(rd.n_markers)):
            sp = float(rd.marker_spacing[s])
            hit |= float(rd.deviating[f][s]) >= det.deviating_fraction * float(rd.n_markers[s])
            hit |= abs(float(rd.mean_shift[f][s][1])) >= det.vertical_shift_spacings * sp
            hit |= float(rd.contact_shift[f][s]) >= det.contact_shift_spacings * sp
        out.append(hit)
    return out


def _longest_run_s(evidence: list[bool], times: np.ndarray) -> float:
    """The longest time the evidence holds in a row: a frame counts until the next one, the
    last one for the median frame interval."""
    t = [float(x) for x in times]
    gaps = [b - a for a, b in zip(t, t[1:], strict=False)]
    gaps.append(float(np.median(gaps)))
    best = run = 0.0
    for e, g in zip(evidence, gaps, strict=True):
        run = run + g if e else 0.0
        best = max(best, run)
    return best


def test_a_reading_carries_what_redecides_it() -> None:
    """A reading keeps the evidence, marker counts and spacings its decision was made from, so
    that another detector setting can be scored on recorded attempts (``tactinsert probe
    --calibrate-detector``): its evidence and decision follow from them by the detector's
    documented rule, computed here."""
    from tactinsert.envs.insertion import InsertionEnv

    # the centred start inserts at once: reported, not redrawn
    env = InsertionEnv(env="hole", objects=("cuboid",), obs_mode="flow", inserted_start="report")
    det = env.sensor.detector
    decisions = []
    for err in ([0.005, 0.0, 0.0], [0.0, 0.0, 0.0]):
        env.reset(seed=3, options={"object": "cuboid", "error": err})
        res = env.last_attempt
        rd = res.reading
        assert rd.n_markers.shape == rd.marker_spacing.shape == (2,)
        assert (rd.n_markers > 100).all() and (rd.marker_spacing > 10).all()
        ev = _evidence_by_hand(det, rd)
        assert rd.blocked_frames.tolist() == ev
        run = _longest_run_s(ev, res.record.frame_times)
        assert abs(run - det.persist_s) > 1e-6  # not on the threshold: the decision is clear
        assert rd.blocked == (run >= det.persist_s)
        decisions.append(rd.blocked)
    env.close()
    # the 5 mm offset is blocked on the hole's edge; the centred attempt went in
    assert decisions == [True, False]
