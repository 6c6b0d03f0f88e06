"""The tracker against the simulator's true marker motion on blocked cuboid attempts in the hole
(1.5 mm gap per side), where the gel moves fastest between two frames. In seeds 300-419 no pad's
markers step more than a sixth of a spacing (at most 5.3 px) between frames: the blocked object
rests on the rim and the gel follows it smoothly. The attempts checked are those with the
largest steps (seeds 391, 414, 320, 308). Jumps of most of a spacing, where the tracker's jump
recovery works, are tested on synthetic drags (``cargo test -p marker_track --test jumps``)."""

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


@pytest.mark.parametrize("seed,pad", [(391, 1), (414, 0), (320, 0), (308, 1)])
def test_tracked_displacement_follows_the_gel(env: InsertionEnv, seed: int, pad: int) -> None:
    err, tracked, in_view, step = _tracked_vs_truth(env, seed)[pad]
    assert step > 3.0, (seed, pad, step)  # the case: the fastest gel motion of the seeds
    frac = tracked[in_view].mean()
    mean = err[tracked].mean()
    print(f"seed {seed} pad {pad}: in-view tracked {frac:.3f}, mean error {mean:.3f} px")
    assert frac > 0.95, (seed, pad, frac)
    assert mean < 1.0, (seed, pad, mean)
