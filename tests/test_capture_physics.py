"""The simulated first attempt against geometric capture, on a grid of errors.

The truth is the geometry (``tactinsert.sim.capture``, exact containment of the catalogue's
footprints): where the whole footprint fits in the opening the attempt must insert, where even
its flat bottom lands on the rim it must be blocked. A grasp without noise, every object, both
constrained environments; band errors (a chamfer or a rounded edge meets the rim) are the
physics' to decide and are not asserted.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tactinsert.envs.attempt import hand_pose_for_error
from tactinsert.sim import capture, objects
from tactinsert.sim.robot import Grasp, MujocoRobot

MM = 1e-3
GRID = np.array(
    [
        (x * MM, y * MM, math.radians(t))
        for x in (-4.0, 0.0, 1.0, 4.0)
        for y in (-4.0, 0.0, 4.0)
        for t in (-8.0, 0.0, 3.0)
    ]
)


@pytest.mark.parametrize("env", capture.CAPTURE_ENVIRONMENTS)
def test_first_attempt_follows_the_capture_sets(env: str) -> None:
    robot = MujocoRobot(env=env)
    wrong = []
    judged = 0
    for obj in objects.ALL_OBJECTS:
        classes = capture.classify(env, obj, GRID)
        for err, c in zip(GRID, classes, strict=True):
            if c == capture.BAND:
                continue
            robot.grasp(obj, Grasp())
            rec = robot.attempt(hand_pose_for_error(err, robot.hand_from_object_planar()))
            assert not rec.unstable, (env, obj, err)
            judged += 1
            if rec.inserted != (c == capture.FITS):
                wrong.append((obj, tuple(np.round(err * [1e3, 1e3, 180 / math.pi], 2)), int(c)))
    assert judged > 100, judged  # the grid has both sets on every object
    assert not wrong, wrong
