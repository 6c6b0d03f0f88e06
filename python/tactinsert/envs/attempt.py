"""One insertion attempt: place the object above the target with the current error, descend,
record the contact window, and decide blocked or inserted.

The pose error is the object's planar pose relative to the target: ``(x m, y m, theta rad)`` of
the object's frame (bottom-face centre) in the target frame. The gripper (hand) holds the object
at a planar offset set by the grasp, so the hand pose for an error, and the new error after an
action in the gripper frame, are computed here (``hand_pose_for_error``, ``apply_action``).

The decision follows the paper: the attempt is *blocked* when the tactile slip detector
(``tactinsert.tactile.tracking`` via ``tactinsert.tactile.detector.BlockedDetector``: strong
slip evidence that persists, not a brush along a wall edge) fires during the descent,
*inserted* otherwise. The simulator's truth (did the object enter the opening and reach the
insertion depth: ``tactinsert.sim.robot``) is kept beside it.
``decide_by="truth"`` uses the truth instead (and needs no tactile images).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tactinsert.sim.robot import DescentRecord, Grasp, Robot
from tactinsert.sim.transforms import rot2
from tactinsert.tactile.sensors import TactileReading, TactileSensor


def hand_pose_for_error(error: np.ndarray, obj_in_hand_xy: tuple[float, float]) -> np.ndarray:
    """Hand pose ``(x, y, yaw)`` in the target frame that puts the object at ``error``."""
    x, y, th = (float(v) for v in error)
    hx, hy = np.array([x, y]) - rot2(th) @ np.asarray(obj_in_hand_xy)
    return np.array([hx, hy, th])


def error_for_hand_pose(hand: np.ndarray, obj_in_hand_xy: tuple[float, float]) -> np.ndarray:
    """Object pose error for a hand pose (inverse of ``hand_pose_for_error``)."""
    hx, hy, th = (float(v) for v in hand)
    ox, oy = np.array([hx, hy]) + rot2(th) @ np.asarray(obj_in_hand_xy)
    return np.array([ox, oy, th])


def apply_action(
    error: np.ndarray, delta: np.ndarray, obj_in_hand_xy: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    """New error after moving the gripper by ``delta = (dx, dy, dtheta)`` in its own frame."""
    hand = hand_pose_for_error(error, obj_in_hand_xy)
    dx, dy, dth = (float(v) for v in delta)
    hxy = hand[:2] + rot2(hand[2]) @ np.array([dx, dy])
    return error_for_hand_pose(np.array([hxy[0], hxy[1], hand[2] + dth]), obj_in_hand_xy)


@dataclass(frozen=True)
class AttemptConfig:
    decide_by: str = "detector"  # "detector" (the paper's slip detection) or "truth"
    frames: tuple[int, ...] | None = None  # frames of the window to acquire; None = all 30

    def __post_init__(self) -> None:
        if self.decide_by not in ("detector", "truth"):
            raise ValueError(f"decide_by: expected 'detector' or 'truth', got {self.decide_by!r}")


@dataclass
class AttemptResult:
    error: np.ndarray  # (3,) the error the attempt was made at
    record: DescentRecord
    reading: TactileReading | None
    blocked: bool  # the decision (detector, or truth when decide_by="truth")
    blocked_truth: bool  # the simulator's truth: the object did not enter the opening to depth
    unstable: bool
    physics_s: float
    render_s: float
    track_s: float

    @property
    def inserted(self) -> bool:
        """Whether the attempt counts as an insertion: not blocked, and the simulation stable."""
        return not self.blocked and not self.unstable


def start_episode(
    robot: Robot, sensor: TactileSensor | None, object_name: str, grasp: Grasp
) -> None:
    """Grasp the object (with this episode's variations) and take the tactile reference frames."""
    robot.grasp(object_name, grasp)
    if sensor is not None:
        sensor.start(object_name, robot.rest_pad_poses())


def run_attempt(
    robot: Robot, sensor: TactileSensor | None, error: np.ndarray, cfg: AttemptConfig | None = None
) -> AttemptResult:
    """One attempt at ``error``: descend, read the sensors, decide."""
    cfg = cfg or AttemptConfig()
    hand = hand_pose_for_error(np.asarray(error, dtype=np.float64), robot.hand_from_object_planar())
    rec = robot.attempt(hand)
    reading = None
    if sensor is not None and not rec.unstable:
        reading = sensor.read(rec, None if cfg.frames is None else np.asarray(cfg.frames))
    if cfg.decide_by == "detector" and reading is not None:
        blocked = reading.slipped if reading.blocked is None else reading.blocked
    elif rec.inserted is not None:
        blocked = not rec.inserted
    else:
        raise RuntimeError("decide_by='truth' needs a robot that reports the truth (a simulator)")
    # a real robot has no truth: the decision stands in for it
    truth_blocked = blocked if rec.inserted is None else not rec.inserted
    return AttemptResult(
        error=np.asarray(error, dtype=np.float64).copy(),
        record=rec,
        reading=reading,
        blocked=bool(blocked),
        blocked_truth=truth_blocked,
        unstable=bool(rec.unstable),
        physics_s=rec.physics_s,
        render_s=0.0 if reading is None else reading.render_s,
        track_s=0.0 if reading is None else reading.track_s,
    )
