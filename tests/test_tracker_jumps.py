"""The tracker against the simulator's true marker motion where a blocked cuboid's gel springs
back by most of a marker spacing between two frames (hole env, 1.5 mm gap per side). With the
elliptic friction cone, in seeds 300-419, 4 attempts step more than 18 px on a pad:
seed 405 (24 and 20 px) and pad 1 of seed 397 (35 px; without the jump recovery off by 6 px)
are followed; pad 0 of seed 397 (24 px) is recovered only in part (mean error 1.8 px, 5.4
without the recovery), and pad 1 of seeds 390 (20 px) and 320 (38 px) lose the grid (10 and
6 px): the xfails."""

from __future__ import annotations

import numpy as np
import pytest

from tactinsert.envs.insertion import InsertionEnv
from tactinsert.tactile.tracking import TrackerConfig


@pytest.fixture(scope="module")
def env() -> InsertionEnv:
    return InsertionEnv(env="hole", objects="cuboid", keep_rgb="all")


def _tracked_vs_truth(env: InsertionEnv, seed: int, config: TrackerConfig | None = None):
    """Per pad: (error (F, M) px of the tracked displacement against the true one, tracked
    (F, M), in view (F, M): the true marker lies fully inside the image, true step max px)."""
    from tactinsert.tactile.tracking import MarkerTracker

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
    "seed,pad",
    [
        (405, 0),
        (405, 1),
        (397, 1),
        pytest.param(
            397,
            0,
            marks=pytest.mark.xfail(
                strict=True,
                reason="a 24 px step (0.7 spacing) in one frame: the recovery brings the mean "
                "error from 5.4 to 1.8 px, not under 1",
            ),
        ),
        pytest.param(
            390,
            1,
            marks=pytest.mark.xfail(
                strict=True,
                reason="a 20 px step: the least-motion lattice choice is off by a spacing (mean "
                "error 10 px); 3 of the 4 attempts of 120 with such a step lose a pad's grid",
            ),
        ),
    ],
)
def test_tracked_displacement_follows_the_springing_gel(
    env: InsertionEnv, seed: int, pad: int
) -> None:
    err, tracked, in_view, step = _tracked_vs_truth(env, seed)[pad]
    assert step > 18.0, (seed, pad, step)  # the case: a jump of most of a spacing
    frac = tracked[in_view].mean()
    mean = err[tracked].mean()
    print(f"seed {seed} pad {pad}: in-view tracked {frac:.3f}, mean error {mean:.3f} px")
    assert frac > 0.95, (seed, pad, frac)
    assert mean < 1.0, (seed, pad, mean)


def test_without_recovery_the_cuboid_loses_the_grid(env: InsertionEnv) -> None:
    """The same attempt with the recovery off: the case above is the recovery's doing."""
    err, tracked, _, _ = _tracked_vs_truth(env, 397, TrackerConfig(recover_jumps=False))[1]
    assert err[tracked].mean() > 5.0
