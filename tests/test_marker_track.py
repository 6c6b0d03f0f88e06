"""marker_track through the bindings: truth on synthetic frames, real GelSlim frames, and the
argument checks of every entry point."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tactinsert import _native
from tactinsert.tactile.tracking import (
    MarkerTracker,
    TrackerConfig,
    TrackResult,
    subsample_indices,
    track_acquisition,
)

# By-eye count of ref.jpg (GelSlim 3.0, 427x320): 14 rows x 18 columns of whole double-dot
# markers = 252, plus a column of 14 cut by the left border (about one dot of each pair in
# view) and slivers of 5 cut by the bottom border (less than half a dot in view).
BY_EYE_WHOLE_MARKERS = 252
BY_EYE_LEFT_CUT = 14


def _rgb(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert img is not None, path
    return np.ascontiguousarray(img[:, :, ::-1])


@pytest.fixture(scope="module")
def lattice() -> np.ndarray:
    return np.asarray(_native.synth_lattice())


@pytest.fixture(scope="module")
def tracker(lattice: np.ndarray) -> MarkerTracker:
    return MarkerTracker.from_reference(_native.synth_frame(lattice))


def _render(positions: list[np.ndarray]) -> np.ndarray:
    return np.stack([_native.synth_frame(p, seed=10 + k) for k, p in enumerate(positions)])


def _errors(tr: MarkerTracker, truth0: np.ndarray, truth: list[np.ndarray], res: TrackResult):
    ref = tr.reference.positions
    # Reference markers matched to the lattice by proximity (within 0.5 px).
    d = np.linalg.norm(ref[:, None, :] - truth0[None, :, :], axis=-1)
    idx = d.argmin(1)
    assert d.min(1).max() < 0.5
    err = np.stack(
        [np.linalg.norm(res.positions[k] - truth[k][idx], axis=-1) for k in range(len(truth))]
    )
    return err, res.tracked


def test_reference_finds_every_synthetic_marker(tracker: MarkerTracker, lattice: np.ndarray):
    ref = tracker.reference
    assert len(ref) == len(lattice)
    assert ref.positions.dtype == np.float32 and ref.positions.shape == (len(lattice), 2)
    assert abs(ref.spacing - 32.0) < 0.5
    # 15 x 20 lattice: rows 0..14, cols 0..19, each (row, col) once.
    assert ref.row.max() == 14 and ref.col.max() == 19
    assert len({(int(r), int(c)) for r, c in zip(ref.row, ref.col, strict=True)}) == len(ref)


def test_rotation_and_translation_recovered(tracker: MarkerTracker, lattice: np.ndarray):
    th = np.radians(np.linspace(0, 3, 12))
    c = np.array([320.0, 240.0])
    truth = []
    for k, t in enumerate(th):
        R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
        truth.append((lattice - c) @ R.T + c + [0.4 * k, -0.2 * k])
    res = tracker.track(_render(truth))
    err, tracked = _errors(tracker, lattice, truth, res)
    # Markers whose true extent lies inside the image are found; those leaving it are lost.
    ref = tracker.reference.positions
    idx = np.linalg.norm(ref[:, None] - lattice[None], axis=-1).argmin(1)
    hx, hy = 8.0 + 1.5, 4.0 + 1.5
    t = np.stack([tr[idx] for tr in truth])
    inside = (t[..., 0] > hx) & (t[..., 0] < 639 - hx) & (t[..., 1] > hy) & (t[..., 1] < 479 - hy)
    ox, oy = 8.0 - 1.5, 4.0 - 1.5  # extent crossing the border by more than 1.5 px
    out = (t[..., 0] < ox) | (t[..., 0] > 639 - ox) | (t[..., 1] < oy) | (t[..., 1] > 479 - oy)
    assert out.any() and tracked[inside].all()
    # Markers cut by the border are never reported whole; those tracked while cut (at least
    # half of a dot in view) lie within 0.3 px of their true centres.
    whole = tracked & ~res.truncated
    assert (~whole[out]).all()
    cut = tracked & res.truncated
    assert cut.any() and err[cut].max() <= 0.3, err[cut].max()
    assert err[inside].mean() <= 0.1 and err[inside].max() <= 0.5, (err.mean(), err.max())
    assert res.rotation_deg[-1] == pytest.approx(3.0, abs=0.05)
    expected = (t[-1] - lattice[idx])[tracked[-1]].mean(0)  # over the markers still tracked
    assert np.allclose(res.mean_shift[-1], expected, atol=0.02)
    assert res.flow.shape == (12, 24, 32, 2) and res.flow.dtype == np.float32
    assert not res.slip.any()


def test_acquisition_matches_single_tracking(tracker: MarkerTracker, lattice: np.ndarray):
    truth = [lattice + [0.3 * k, 0.1 * k] for k in range(6)]
    frames = _render(truth)
    acq = np.stack([frames, frames[:, :, ::-1].copy()], axis=1)  # sensor 1: mirrored
    tr1 = MarkerTracker.from_reference(_native.synth_frame(lattice)[:, ::-1].copy())
    out = track_acquisition(acq, [tracker, tr1])
    single = tracker.track(frames)
    assert len(out) == 2
    # Batch (sensors on their own threads) against a single call: positions <= 640 px in
    # float32 after 5 mean-shift iterations, atol = 8 ulps at 640 px = 8 * 640 * eps32.
    np.testing.assert_allclose(
        out[0].positions, single.positions, rtol=0, atol=8 * 640 * np.finfo(np.float32).eps
    )
    # The mirrored sensor sees the x motion reversed.
    assert out[1].mean_shift[-1, 0] == pytest.approx(-1.5, abs=0.05)


@pytest.mark.parametrize("since_first", [True, False])
def test_stream_chunks_match_one_call(lattice: np.ndarray, since_first: bool):
    """A sequence tracked chunk by chunk (TrackStream) gives one call's arrays exactly; the
    right part of the pad slips, so the slip base (the first frame) matters."""
    import dataclasses

    frames = []
    for k in range(11):
        q = lattice + [0.6 * k, -0.3 * k]
        q[lattice[:, 0] > 400, 0] += 0.8 * k
        frames.append(_native.synth_frame(q, seed=k))
    seq = np.stack(frames)
    tr = MarkerTracker.from_reference(
        _native.synth_frame(lattice), TrackerConfig(slip_since_first=since_first)
    )
    whole = tr.track(seq)
    assert whole.slip.any()
    for size in (1, 4, 11):
        s = tr.stream()
        parts = [s.track(seq[i : i + size]) for i in range(0, len(seq), size)]
        assert s.frames_done == len(seq)
        for f in dataclasses.fields(whole):
            a = getattr(whole, f.name)
            b = np.concatenate([getattr(p, f.name) for p in parts])
            assert np.array_equal(a, b, equal_nan=True), (f.name, size)
    with pytest.raises(ValueError, match="frames.*480x640"):
        tr.stream().track(np.zeros((1, 240, 320, 3), np.uint8))


def test_stream_state_belongs_to_its_tracker(tracker: MarkerTracker, lattice: np.ndarray):
    mirrored = MarkerTracker.from_reference(_native.synth_frame(lattice)[:, ::-1].copy())
    assert mirrored.n_markers == tracker.n_markers
    frames = _native.synth_frame(lattice)[None]
    with pytest.raises(ValueError, match="state.*another tracker"):
        tracker._core.track_chunk(frames, mirrored.stream()._state)
    with pytest.raises(TypeError):
        tracker._core.track_chunk(frames, "not a state")


def test_subsample_indices():
    idx = subsample_indices()
    assert idx.shape == (12,) and idx[0] == 0 and idx[-1] == 29
    assert np.all(np.diff(idx) >= 2) and np.all(np.diff(idx) <= 3)
    assert list(subsample_indices(5, 5)) == [0, 1, 2, 3, 4]
    with pytest.raises(ValueError, match="keep"):
        subsample_indices(10, 11)
    with pytest.raises(TypeError, match="integers"):
        subsample_indices(30.0, 12)  # type: ignore[arg-type]


def test_grayscale_reference_and_frames(lattice: np.ndarray):
    gray = _native.synth_frame(lattice).mean(axis=2).astype(np.uint8)
    tr = MarkerTracker.from_reference(gray)
    frames = np.stack([_native.synth_frame(lattice + [1.2, 0.7]).mean(axis=2).astype(np.uint8)])
    res = tr.track(frames)
    assert res.tracked.all()
    assert np.allclose(res.mean_shift[0], [1.2, 0.7], atol=0.05)


# ---- real GelSlim 3.0 frames ---------------------------------------------------------------


def test_real_reference_count_and_double_dots(real_data_dir: Path):
    ref = _rgb(real_data_dir / "gelslim3" / "ref.jpg")
    tr = MarkerTracker.from_reference(ref)
    m = tr.reference
    whole = ~m.cut
    assert abs(whole.sum() - BY_EYE_WHOLE_MARKERS) <= 0.05 * BY_EYE_WHOLE_MARKERS, whole.sum()
    # Cut markers: only at the border, at most the by-eye column cut by the left border.
    hx, hy = m.half_size
    x, y = m.positions[m.cut].T
    assert m.cut.sum() <= BY_EYE_LEFT_CUT
    assert ((x < hx) | (y < hy) | (x > 426 - hx) | (y > 319 - hy)).all()
    # Double dots merged: no two markers closer than 0.6 spacing (the dots of a pair are
    # about 5 px apart, the lattice about 22 px).
    d = np.linalg.norm(m.positions[:, None] - m.positions[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    assert d.min() > 0.6 * m.spacing, d.min()
    assert 19.0 < m.spacing < 24.0
    # The grid: 14 rows x 18 columns of whole markers, every marker placed.
    r, c = m.row[whole], m.col[whole]
    assert (m.row >= 0).all() and r.max() - r.min() + 1 == 14 and c.max() - c.min() + 1 == 18
    # Each marker spans both dots of its pair: about twice as wide as tall.
    hx, hy = m.half_size
    assert hx > 1.4 * hy, m.half_size


@pytest.mark.parametrize("name", ["sensor1.png", "sensor2.png", "rectified.png"])
def test_real_gelslim2_grid_follows_the_perspective(real_data_dir: Path, name: str):
    """GelSlim 2.0 frames: a dense grid seen in perspective (spacing and directions change
    across the view), plus blobs off the gel. At least 90 % of the markers get a grid cell,
    each cell once, and grid neighbours are lattice neighbours: (r, c + 1) one step to the
    right of (r, c), (r + 1, c) one step below it."""
    m = MarkerTracker.from_reference(_rgb(real_data_dir / "gelslim2" / name)).reference
    placed = m.row >= 0
    assert placed.mean() >= 0.9, placed.mean()
    cell = {(int(r), int(c)): i for i, (r, c) in enumerate(zip(m.row, m.col, strict=True))}
    assert len({k for k in cell if k[0] >= 0}) == placed.sum()  # no cell twice
    p = m.positions
    right: dict[tuple[int, int], float] = {}  # step from (r, c) to (r, c + 1)
    down: dict[tuple[int, int], float] = {}  # step from (r, c) to (r + 1, c)
    for (r, c), i in cell.items():
        if r < 0:
            continue
        if (r, c + 1) in cell:
            v = p[cell[r, c + 1]] - p[i]
            assert v[0] > 0 and abs(v[1]) < 0.5 * v[0], (r, c, v)
            right[r, c] = float(v[0])
        if (r + 1, c) in cell:
            v = p[cell[r + 1, c]] - p[i]
            assert v[1] > 0 and abs(v[0]) < 0.6 * v[1], (r, c, v)
            down[r, c] = float(v[1])
    assert len(right) + len(down) > 1.5 * placed.sum()
    # No step skips a marker: along a grid line the spacing changes slowly (perspective), so
    # consecutive steps differ by less than 1.5 times (a skipped marker gives 2). Spurious
    # blobs in the shadowed band at the gel's edge break a few pairs: at most 2 %.
    ratios = [right[r, c + 1] / x for (r, c), x in right.items() if (r, c + 1) in right]
    ratios += [down[r + 1, c] / y for (r, c), y in down.items() if (r + 1, c) in down]
    ratios = np.array(ratios)
    bad = (ratios <= 1 / 1.5) | (ratios >= 1.5)
    assert len(ratios) > placed.sum() and bad.mean() <= 0.02, (bad.sum(), len(ratios))


# Ball centres in the samples, by eye (x, y pixels).
BALLS = {"sample_10.jpg": (180, 105), "sample_20.jpg": (265, 255), "sample_29.jpg": (285, 50)}


@pytest.mark.parametrize("name", sorted(BALLS))
def test_real_ball_press(real_data_dir: Path, name: str):
    ref = _rgb(real_data_dir / "gelslim3" / "ref.jpg")
    tr = MarkerTracker.from_reference(ref)
    res = tr.track(_rgb(real_data_dir / "gelslim3" / name)[None])
    p = tr.reference.positions
    r = np.linalg.norm(p - np.array(BALLS[name]), axis=1)
    d = np.linalg.norm(res.displacement[0], axis=1)
    far = (r > 120) & res.tracked[0]
    near = r < 35
    assert far.sum() > 100
    # Far from the ball the gel does not move: at least 98 % within 1 px, median below 0.3 px.
    assert (d[far] <= 1.0).mean() >= 0.98, np.sort(d[far])[-5:]
    assert np.median(d[far]) < 0.3
    # Under the ball the markers move.
    assert near.sum() >= 4 and np.median(d[near]) > 1.5, d[near]
    assert res.contact[0]


# ---- argument checks -----------------------------------------------------------------------


def test_reference_argument_errors():
    good = _native.synth_frame(np.asarray(_native.synth_lattice()))
    with pytest.raises(TypeError, match="frame.*uint8"):
        MarkerTracker.from_reference(good.astype(np.float32))
    with pytest.raises(TypeError, match="frame.*numpy.ndarray"):
        MarkerTracker.from_reference([[1, 2], [3, 4]])  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="frame.*dimensions"):
        MarkerTracker.from_reference(good[None])
    with pytest.raises(ValueError, match="frame.*channels"):
        MarkerTracker.from_reference(np.zeros((480, 640, 4), np.uint8))
    with pytest.raises(ValueError, match="frame.*non-empty"):
        MarkerTracker.from_reference(np.zeros((0, 640, 3), np.uint8))
    with pytest.raises(ValueError, match="frame.*too small"):
        MarkerTracker.from_reference(np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(ValueError, match="no markers"):
        MarkerTracker.from_reference(np.full((120, 160, 3), 128, np.uint8))
    with pytest.raises(ValueError, match="dark_threshold"):
        MarkerTracker.from_reference(good, TrackerConfig(dark_threshold=2.0))
    with pytest.raises(ValueError, match="config.spacing.*finite"):
        MarkerTracker.from_reference(good, TrackerConfig(spacing=float("nan")))
    with pytest.raises(ValueError, match="unknown key"):
        _native.MarkerTrackerCore.from_reference(good, {"bogus": 1})


def test_track_argument_errors(tracker: MarkerTracker):
    with pytest.raises(ValueError, match="frames.*dimensions"):
        tracker.track(np.zeros((480, 640), np.uint8)[None, None, None])
    with pytest.raises(ValueError, match="frames.*480x640"):
        tracker.track(np.zeros((2, 240, 320, 3), np.uint8))
    with pytest.raises(TypeError, match="frames.*uint8"):
        tracker.track(np.zeros((2, 480, 640, 3), np.int16))
    with pytest.raises(ValueError, match="frames.*non-empty"):
        tracker.track(np.zeros((0, 480, 640, 3), np.uint8))
    with pytest.raises(ValueError, match="frames.*channels"):
        tracker.track(np.zeros((1, 480, 640, 2), np.uint8))
    frames = np.zeros((2, 2, 480, 640, 3), np.uint8)
    with pytest.raises(ValueError, match="trackers.*one tracker per sensor"):
        track_acquisition(frames, [tracker])
    with pytest.raises(ValueError, match="frames.*dimensions"):
        track_acquisition(frames[0, 0], [tracker, tracker])
    small = MarkerTracker.from_reference(
        _native.synth_frame(
            np.asarray(_native.synth_lattice(320, 240, 20.0)),
            width=320,
            height=240,
            spacing=20.0,
            dot_radius=2.5,
            double_gap=5.0,
        )
    )
    with pytest.raises(ValueError, match="trackers.*expects 240x320"):
        track_acquisition(frames, [tracker, small])


def test_noise_and_non_contiguous_input(tracker: MarkerTracker):
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, (3, 480, 640, 3), dtype=np.uint8)
    res = tracker.track(noise)
    assert np.isfinite(res.positions).all() and np.isfinite(res.flow).all()
    # A strided view is accepted by the Python layer (copied to contiguous).
    res2 = tracker.track(np.concatenate([noise, noise], axis=2)[:, :, ::2])
    assert res2.positions.shape == res.positions.shape
    with pytest.raises(ValueError, match="contiguous"):
        tracker._core.track(np.concatenate([noise, noise], axis=2)[:, :, ::2])


def test_synth_argument_errors():
    with pytest.raises(ValueError, match="positions.*finite"):
        _native.synth_frame(np.array([[np.nan, 1.0]]))
    with pytest.raises(ValueError, match=r"positions: expected shape \(any, 2\), got \(3, 3\)"):
        _native.synth_frame(np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"width: expected an integer in \[16, 4096\], got 8"):
        _native.synth_lattice(8, 8)
    with pytest.raises(
        ValueError, match=r"seed: expected an integer in \[0, 18446744073709551615\]"
    ):
        _native.synth_frame(np.zeros((1, 2)), seed=-1)
    with pytest.raises(TypeError, match="seed: expected an integer .*, got float 1.5"):
        _native.synth_frame(np.zeros((1, 2)), seed=1.5)
