"""What defines an InsertionEnv: ``EnvConfig``, the action scale and the observation spaces.

``ACTION_SCALE`` maps an action in ``[-1, 1]^3`` to an object move (m, m, rad); the observation
constants (frames and F/T samples kept, flow grid, image size, clipping limits) define the boxes
of ``observation_space``. The fake env (``tactinsert.envs.fake``) shares them.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from tactinsert.envs import reward as rwd
from tactinsert.envs.attempt import AttemptConfig
from tactinsert.sim import scenes
from tactinsert.sim.objects import ALL_OBJECTS, TRAINING_OBJECTS
from tactinsert.sim.robot import DescentConfig, GraspVariation
from tactinsert.tactile.detector import BlockedDetector
from tactinsert.tactile.sensor_model import SensorConfig
from tactinsert.tactile.tracking import TrackerConfig, subsample_indices

ACTION_SCALE = np.array([0.006, 0.006, math.radians(10.0)])  # (m, m, rad) per unit action
OBS_MODES = ("flow", "rgb", "ft")
KEEP_RGB = ("auto", "observed", "all")
FRAMES_KEPT = 12
FT_KEPT = 32
FLOW_GRID = (24, 32)
RGB_SIZE = (48, 64)  # rows, cols
FLOW_LIMIT = 200.0  # px
FT_LIMIT = 1000.0  # N and N m
INSERTED_START = ("redraw", "report")  # what reset does with a start whose first attempt ends it
MAX_START_DRAWS = 100  # starts that "redraw" draws in one reset before it gives up
RESET_OPTIONS = ("env", "object", "error")


class InsertedAtReset(RuntimeError):
    """``reset(options={"error": ...})`` with ``inserted_start="redraw"``: the first attempt at
    the given error already ended the episode, and a given error cannot be drawn again."""


_SPACES: dict[str, spaces.Box] = {}


def _space(obs_mode: str) -> spaces.Box:
    """The (shared, read-only) Box of a mode: building a Box costs 0.2 ms, once per attempt."""
    if obs_mode not in _SPACES:
        _SPACES[obs_mode] = observation_space(obs_mode)
    return _SPACES[obs_mode]


def observation_space(obs_mode: str) -> spaces.Box:
    """The observation box of ``obs_mode``: flow (frames, 4, grid) float32, rgb (frames, 6,
    height, width) uint8 or ft (samples, 5) float32; ValueError for another mode."""
    if obs_mode == "flow":
        return spaces.Box(-FLOW_LIMIT, FLOW_LIMIT, (FRAMES_KEPT, 4, *FLOW_GRID), np.float32)
    if obs_mode == "rgb":
        return spaces.Box(0, 255, (FRAMES_KEPT, 6, *RGB_SIZE), np.uint8)
    if obs_mode == "ft":
        return spaces.Box(-FT_LIMIT, FT_LIMIT, (FT_KEPT, 5), np.float32)
    raise ValueError(f"obs_mode: expected one of {OBS_MODES}, got {obs_mode!r}")


def rgb_block(height: int, width: int) -> int:
    """The block side that area-downsamples a frame to ``RGB_SIZE`` (0 if none does: the rgb
    observation then resizes with OpenCV)."""
    k = height // RGB_SIZE[0]
    return k if k > 0 and (height, width) == (k * RGB_SIZE[0], k * RGB_SIZE[1]) else 0


def frame_indices(n: int = 30, keep: int = FRAMES_KEPT) -> np.ndarray:
    """The paper's 30-to-12 frame subsampling (marker_track's ``subsample_indices``)."""
    return np.asarray(subsample_indices(n, keep), dtype=np.int64)


def ft_indices(n: int = 120, keep: int = FT_KEPT) -> np.ndarray:
    """Evenly spaced samples of the F/T stream, first and last included (120 -> 32)."""
    return np.round(np.linspace(0, n - 1, keep)).astype(np.int64)


def sensor_config_for(
    physics: scenes.GraspPhysics, config: SensorConfig | None = None
) -> SensorConfig:
    """The sensor config the env renders with: ``config`` (default ``SensorConfig()``) with the
    gel/object friction set to the grasp's, ``physics.grip_friction`` (scaled by
    ``config.friction / SensorConfig().friction``, so domain randomisation still varies it).

    One interface, one friction: the grasp slips when the pads' traction reaches
    ``grip_friction`` x the normal force, so the gel's stuck region must give way at the same
    ratio. With the sensor's own default friction a blocked object drags the gel surface by
    marker spacings, and the tracker loses the grid (docs/results.md, "Environment and probe")."""
    default = SensorConfig()
    base = config or default
    scale = float(base.friction) / float(default.friction)
    return dataclasses.replace(base, friction=float(physics.grip_friction) * scale)


@dataclass
class EnvConfig:
    """Everything that defines an InsertionEnv; the env's kwargs override these fields."""

    env: str = "hole"
    objects: tuple[str, ...] = TRAINING_OBJECTS
    obs_mode: str = "flow"
    xy_range: float = 0.006  # m; evaluation uses 0.005
    theta_range: float = math.radians(10.0)  # rad
    decide_by: str = "detector"  # "detector" (slip detector, the paper) or "truth"
    grasp: GraspVariation = field(default_factory=GraspVariation)
    physics: scenes.GraspPhysics = field(default_factory=scenes.GraspPhysics)
    descent: DescentConfig = field(default_factory=DescentConfig)
    reward: rwd.RewardConfig = field(default_factory=rwd.RewardConfig)
    # None = SensorConfig() defaults. Its friction is read as a scale of physics.grip_friction
    # (one gel/object friction: see sensor_config_for)
    sensor_config: SensorConfig | None = None
    randomize_sensor: bool = False  # a SensorConfig.randomized(rng) per seeded reset
    render_all_frames: bool = True  # False: render/track only the 12 kept frames (faster)
    # which frames' pixels a reading keeps (every frame is rendered and tracked either way):
    # "auto" what the observation needs (the 12 observed frames' block averages in rgb mode,
    # none otherwise), "observed" the 12 observed frames (observation_for(res, "rgb") in any
    # mode), "all"
    keep_rgb: str = "auto"
    tracker_config: TrackerConfig | None = None  # None = TrackerConfig() defaults
    # how the tracker's slip evidence becomes "blocked"; None = BlockedDetector() defaults
    blocked_detector: BlockedDetector | None = None
    # a sampled start whose first attempt (made in reset) inserts: "redraw" draws another start
    # (plain Gymnasium clients: reset never returns an episode that is over), "report" returns
    # it with info["done_at_reset"] (the paper's protocol: a success with zero actions)
    inserted_start: str = "redraw"

    def __post_init__(self) -> None:
        if isinstance(self.objects, str):
            self.objects = (self.objects,)
        self.objects = tuple(self.objects)
        scenes._check_env(self.env)
        observation_space(self.obs_mode)
        AttemptConfig(self.decide_by)
        if self.keep_rgb not in KEEP_RGB:
            raise ValueError(f"keep_rgb: expected one of {KEEP_RGB}, got {self.keep_rgb!r}")
        if not self.objects:
            raise ValueError("objects: expected at least one object name")
        unknown = [o for o in self.objects if o not in ALL_OBJECTS]
        if unknown:
            raise ValueError(f"objects: expected names from {ALL_OBJECTS}, got {unknown}")
        if self.inserted_start not in INSERTED_START:
            raise ValueError(
                f"inserted_start: expected one of {INSERTED_START}, got {self.inserted_start!r}"
            )
        r = self.reward
        self.xy_range = _check_range("xy_range", self.xy_range, r.max_xy, 1e3, "mm")
        self.theta_range = _check_range(
            "theta_range", self.theta_range, r.max_theta, math.degrees(1.0), "deg"
        )


def _check_range(name: str, value: Any, bound: float, scale: float, unit: str) -> float:
    """``value`` as a float in ``[0, bound]`` (SI units; ``scale`` and ``unit`` for the message)."""
    accepted = (
        f"a finite number in [0, {bound:.6g}] ({bound * scale:.6g} {unit}, the episode's bounds)"
    )
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {accepted}, got {value!r}") from None
    if not (math.isfinite(v) and 0.0 <= v <= bound):
        raise ValueError(f"{name}: expected {accepted}, got {value!r}")
    return v
