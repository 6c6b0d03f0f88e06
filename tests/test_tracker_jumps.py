"""The tracker against the simulator's true marker motion where a blocked cuboid's gel springs
back by most of a marker spacing between two frames (hole env, 1.5 mm gap per side; seeds
376 and 397 step 19-24 px; without the jump recovery the grid of seed 397's pads is lost, off
by one spacing and more). Seed 318 (a 23 px step) still loses it (see the xfail). In 120 seeds
7 attempts step more than 18 px on a pad and 3 of them lose the grid on one pad."""

from __future__ import annotations

import numpy as np
import pytest

from tactinsert.env import InsertionEnv
from tactinsert.tracking import TrackerConfig


@pytest.fixture(scope="module")
def env() -> InsertionEnv:
    return InsertionEnv(env="hole", objects="cuboid", keep_rgb="all")


def _tracked_vs_truth(env: InsertionEnv, seed: int, config: TrackerConfig | None = None):
    """Per pad: (error (F, M) px of the tracked displacement against the true one, tracked
    (F, M), in view (F, M): the true marker lies fully inside the image, true step max px)."""
    from tactinsert.tracking import MarkerTracker

    env.reset(seed=seed)
    rd = env.last_attempt.reading
    rgb = np.ascontiguousarray(rd.rgb)
    truth = np.asarray(rd.markers_truth)  # (F, P, Mt, 2)
    ref_truth = np.asarray(env.sensor.reference_markers_truth)  # (P, Mt, 2)
    out = []
    for p, tracker in enumerate(env.sensor._path.trackers):
        if config is not None:
            tracker = MarkerTracker.from_reference(env.sensor.reference_rgb[p], config)
        res = tracker.track(np.ascontiguousarray(rgb[:, p]))
        ref = np.asarray(tracker.reference.positions)
        d = np.linalg.norm(ref[:, None] - ref_truth[p][None], axis=-1)
        j = d.argmin(axis=1)
        # every reference marker is a true marker, but for at most a few spurious detections in
        # the vignetted image corners (16 px from any marker; left out of the comparison)
        real = d.min(axis=1) < 1.0
        assert (~real).sum() <= 2, ref[~real]
        ref, j = ref[real], j[real]
        true_disp = truth[:, p, j] - ref_truth[p, j][None]
        pos = np.asarray(res.positions)[:, real]
        err = np.linalg.norm(pos - ref[None] - true_disp, axis=-1)
        hx, hy = tracker.reference.half_size
        h, w = rgb.shape[2:4]
        t = truth[:, p, j]
        in_view = (
            (t[..., 0] - hx >= 0)
            & (t[..., 1] - hy >= 0)
            & (t[..., 0] + hx <= w - 1)
            & (t[..., 1] + hy <= h - 1)
        )
        step = np.abs(np.diff(truth[:, p], axis=0)).max()
        out.append((err, np.asarray(res.tracked)[:, real], in_view, step))
    return out


@pytest.mark.parametrize(
    "seed",
    [
        376,
        397,
        pytest.param(
            318,
            marks=pytest.mark.xfail(
                strict=True,
                reason="pad 1 steps 23 px (0.7 spacing) in one frame: the least-motion lattice "
                "choice is off by a spacing (mean error 11 px); 3 of 120 blocked or inserted "
                "cuboid attempts in the hole lose the grid on one pad like this",
            ),
        ),
    ],
)
def test_tracked_displacement_follows_the_springing_gel(env: InsertionEnv, seed: int) -> None:
    pads = _tracked_vs_truth(env, seed)
    for p, (err, tracked, in_view, step) in enumerate(pads):
        assert step > 18.0, (seed, p, step)  # the case: a jump of most of a spacing
        frac = tracked[in_view].mean()
        mean = err[tracked].mean()
        print(f"seed {seed} pad {p}: in-view tracked {frac:.3f}, mean error {mean:.3f} px")
        assert frac > 0.95, (seed, p, frac)
        assert mean < 1.0, (seed, p, mean)


def test_without_recovery_the_cuboid_loses_the_grid(env: InsertionEnv) -> None:
    """The same attempt with the recovery off: the case above is the recovery's doing."""
    pads = _tracked_vs_truth(env, 397, TrackerConfig(recover_jumps=False))
    assert max(err[tracked].mean() for err, tracked, _, _ in pads) > 5.0
