"""Render then track: marker_track recovers contact_sim's ground-truth marker positions."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from tactinsert.sim.objects import ALL_OBJECTS
from tactinsert.tactile import tracking
from tactinsert.tactile.sensor_model import GelSlimSim, side_contact_pose


@pytest.fixture(scope="module")
def setup() -> tuple[GelSlimSim, object, np.ndarray, np.ndarray]:
    sim = GelSlimSim(seed=2)
    tracker = tracking.MarkerTracker.from_reference(sim.reference_frame())
    found = tracker.reference.positions
    d = np.linalg.norm(found[:, None] - sim.reference_markers[None], axis=2)
    return sim, tracker, d.argmin(1), d.min(1)


def test_the_tracker_finds_the_rendered_reference_markers(setup) -> None:
    sim, tracker, _, dist = setup
    assert tracker.n_markers >= 0.95 * sim.n_markers
    assert dist.mean() < 0.2 and dist.max() < 0.5


@pytest.mark.parametrize("name", ALL_OBJECTS)
def test_tracked_positions_match_the_ground_truth(setup, name: str) -> None:
    """A press that deepens by 0.1 mm while the object shifts 0.4 mm and -0.3 mm and turns
    1.5 deg in the grasp (up to ~16 px of marker motion), over 10 frames."""
    sim, tracker, match, dist = setup
    spin = np.pi / 2 if name == "hexagon" else 0.0  # flat side on the gel
    grasp = side_contact_pose(name, 0.0006, spin=spin)
    n = 10
    poses = np.stack(
        [
            side_contact_pose(
                name,
                0.0006 + 1e-4 * k / n,
                4e-4 * k / n,
                -3e-4 * k / n,
                np.radians(1.5) * k / n,
                spin,
            )
            for k in range(n)
        ]
    )[:, None]
    acq = sim.render(name, poses, grasp[None])
    assert acq.contact.all() and not acq.slip.any()
    truth = acq.markers[:, 0][:, match]
    assert np.abs(truth - acq.reference_markers[match]).max() > 10, "the sequence has real shear"
    res = tracker.track(acq.rgb[:, 0])
    ok = res.tracked & (dist[None] < 1.0)
    assert ok.mean() > 0.9
    err = np.linalg.norm(res.positions - truth, axis=2)[ok]
    assert err.mean() < 0.2, f"{name}: mean error {err.mean():.3f} px"


def _press(name: str, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Two pads' poses (n, 2, 7) of a press that deepens and shears, and their grasps (2, 7)."""
    grasp = side_contact_pose(name, 0.0006)
    poses = np.stack(
        [
            [
                side_contact_pose(name, 0.0006 + 1e-4 * k / n, 4e-4 * k / n, -3e-4 * k / n),
                side_contact_pose(name, 0.0006 + 5e-5 * k / n, -2e-4 * k / n, 5e-4 * k / n),
            ]
            for k in range(n)
        ]
    )
    return poses, np.stack([grasp, grasp])


@pytest.mark.parametrize("parallel", [False, True])
def test_render_and_track_is_render_then_track_bit_for_bit(setup, parallel: bool) -> None:
    """Each frame tracked as it is rendered (in cache) gives what rendering the acquisition and
    then tracking it gives: the same kept frames, truth, statistics and every tracked array."""
    _, tracker, _, _ = setup
    poses, grasps = _press("cuboid", 8)
    batch = GelSlimSim(seed=2).render("cuboid", poses, grasps, parallel=False)
    want = tracking.track_acquisition(batch.rgb, [tracker, tracker])
    keep = [0, 5, 7]
    acq, native = GelSlimSim(seed=2).render_and_track(
        "cuboid",
        poses,
        grasps,
        [tracker.core, tracker.core],
        keep,
        small_factor=10,
        parallel=parallel,
    )
    got = tracking.track_results(native)
    assert acq.rgb.shape == (3, 2, *batch.rgb.shape[2:])
    # Bit for bit: the fused loop runs the render and track kernels of render + track_acquisition
    # on each frame, the same code twice in one process.
    assert np.array_equal(acq.rgb, batch.rgb[keep])
    for j, k in enumerate(keep):  # the block averages are OpenCV's INTER_AREA resize
        for p in range(2):
            area = cv2.resize(batch.rgb[k, p], (64, 48), interpolation=cv2.INTER_AREA)
            assert np.array_equal(acq.rgb_small[j, p], area)
    assert np.array_equal(acq.markers, batch.markers)
    assert np.array_equal(acq.slip, batch.slip) and np.array_equal(acq.max_depth, batch.max_depth)
    assert acq.meta["render_s"] > 0 and acq.meta["track_s"] > 0
    assert np.abs(want[0].mean_shift).max() > 1.0, "the markers move"
    for a, b in zip(got, want, strict=True):
        for f in dataclasses.fields(a):
            np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name), f.name)


def test_render_and_track_rejects_bad_input_with_clear_errors(setup) -> None:
    _, tracker, _, _ = setup
    sim = GelSlimSim(seed=2)
    poses, grasps = _press("cuboid", 3)
    core = tracker.core
    with pytest.raises(ValueError, match="keep: expected increasing frame indices"):
        sim.render_and_track("cuboid", poses, grasps, [core, core], [2, 1])
    with pytest.raises(ValueError, match=r"keep: expected increasing frame indices in \[0, 3\)"):
        sim.render_and_track("cuboid", poses, grasps, [core, core], [3])
    with pytest.raises(ValueError, match="small_factor: expected a divisor"):
        sim.render_and_track("cuboid", poses, grasps, [core, core], [0], small_factor=7)
    with pytest.raises(ValueError, match="one tracker per pad"):
        sim.render_and_track("cuboid", poses, grasps, [core], [])
    with pytest.raises(ValueError, match="grasp_poses"):
        sim.render_and_track("cuboid", poses, grasps[:1], [core, core], [])
    bad = poses.copy()
    bad[1, 0, 0] = np.nan
    with pytest.raises(ValueError, match="poses"):
        sim.render_and_track("cuboid", bad, grasps, [core, core], [])
    small = tracking.MarkerTracker.from_reference(
        np.ascontiguousarray(sim.reference_frame()[::2, ::2])
    )
    with pytest.raises(ValueError, match="expects 240x320 frames"):
        sim.render_and_track("cuboid", poses, grasps, [core, small.core], [])
