"""Render then track: marker_track recovers contact_sim's ground-truth marker positions."""

from __future__ import annotations

import numpy as np
import pytest

from tactinsert.objects import ALL_OBJECTS
from tactinsert.sensor_model import GelSlimSim, side_contact_pose

tracking = pytest.importorskip("tactinsert.tracking", reason="tactinsert.tracking not available")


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
