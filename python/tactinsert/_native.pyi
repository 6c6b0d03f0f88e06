"""Typed stub of the Rust extension module ``tactinsert._native``.

Every argument is checked before any work: a wrong type raises TypeError, a wrong value, shape,
dtype, layout (arrays must be C-contiguous, outputs writeable and sharing no memory) or a
non-finite number raises ValueError, each message starting with the argument's name and saying
what it accepts and what it got. Seeds and noise keys are ints in [0, 2**64 - 1]. A defect of
the native code surfaces as RuntimeError, never as a crash.
"""

__version__: str

def num_threads() -> int:
    """Number of threads the native code uses for batch work."""

def versions() -> list[tuple[str, str]]:
    """(crate, version) of the native module and its pure crates."""

# --- marker_track -------------------------------------------------------------------------
# Marker detection, tracking, flow and slip detection (crate marker_track). Frames are uint8
# (H, W, 3) RGB or (H, W) grayscale, C-contiguous, each side 16..8192 px. ``config`` is a dict
# of TrackerConfig fields (tactinsert.tactile.tracking.TrackerConfig.to_native()).

from typing import Any as _Any  # noqa: E402, I001

import numpy as _np  # noqa: E402

class MarkerTrackerCore:
    """A marker tracker built from a reference (no-contact) frame."""

    @staticmethod
    def from_reference(
        frame: _np.ndarray, config: dict[str, _Any] | None = None
    ) -> MarkerTrackerCore: ...
    @property
    def reference_positions(self) -> _np.ndarray:
        """(M, 2) float32 subpixel positions (x, y), pixels."""
    @property
    def rows(self) -> _np.ndarray:
        """(M,) int32 grid row, -1 where unknown."""
    @property
    def cols(self) -> _np.ndarray:
        """(M,) int32 grid column, -1 where unknown."""
    @property
    def cut(self) -> _np.ndarray:
        """(M,) bool: the frame's border cuts the reference marker (centre fitted)."""
    @property
    def grid_estimate(self) -> dict[str, _Any]:
        """The reference's grid: image_size (W, H), n_markers, n_cut, rows, cols,
        placed_fraction, spacing, column_step, row_step, angle_deg, axes_angle_deg,
        double_dots, dot_gap, dot_radius, marker_half_size (hx, hy), radial_k1,
        distortion_px, fit_rms_projective, fit_rms (NaN where too few markers)."""
    @property
    def spacing(self) -> float: ...
    @property
    def half_size(self) -> tuple[float, float]: ...
    @property
    def merged_pairs(self) -> int: ...
    @property
    def n_markers(self) -> int: ...
    @property
    def image_shape(self) -> tuple[int, int]:
        """(H, W) of the frames this tracker accepts."""
    @property
    def channels(self) -> int: ...
    @property
    def window(self) -> tuple[int, int]:
        """Half sizes (x, y) of the search window, pixels."""
    def track(self, frames: _np.ndarray) -> dict[str, _np.ndarray]:
        """Tracks (F, H, W, 3) or (F, H, W) uint8; keys: positions, tracked, truncated, displacement,
        flow, contact, slip, deviating, residual, stick, rotation_deg, mean_shift, divergence.
        A single frame (H, W, 3) is a ValueError: ``frame[None]`` is a sequence of one."""
    def track_chunk(self, frames: _np.ndarray, state: TrackStateCore) -> dict[str, _np.ndarray]:
        """Tracks the next frames of the sequence ``state`` follows and advances it (the keys
        of ``track``); the chunks of a sequence give one ``track`` call's results exactly."""

class TrackStateCore:
    """Where a sequence tracked chunk by chunk stands (last positions, motion, slip base)."""

    def __init__(self, tracker: MarkerTrackerCore) -> None: ...
    @property
    def frames_done(self) -> int: ...

def track_acquisition(
    frames: _np.ndarray, trackers: list[MarkerTrackerCore]
) -> list[dict[str, _np.ndarray]]:
    """Tracks (F, S, H, W, 3) uint8 with one tracker per sensor, in parallel, GIL released."""

def render_and_track(
    renderer: GelSlimRenderer,
    object: str,
    poses: _np.ndarray,
    grasp_poses: _np.ndarray,
    key_base: int,
    trackers: list[MarkerTrackerCore],
    keep: _np.ndarray,
    rgb_out: _np.ndarray | None,
    markers_out: _np.ndarray,
    stats_out: _np.ndarray,
    parallel: bool = False,
    small_out: _np.ndarray | None = None,
    small_factor: int = 0,
) -> tuple[list[dict[str, _np.ndarray]], float, float]:
    """Renders (F, P) frames (poses (F, P, 7) float64, grasp_poses (P, 7)) and tracks pad p's
    with trackers[p] as each is rendered; frames at the increasing indices keep (K,) int64 go to
    rgb_out (K, P, H, W, 3) uint8 and, averaged over small_factor-square blocks (OpenCV's
    INTER_AREA pixels), to small_out (K, P, H / f, W / f, 3) uint8, each if given; true markers
    to markers_out (F, P, M, 2) float32, statistics to stats_out (F, P, 8) float64. Returns one
    tracking dict per pad (track_acquisition's, bit for bit) and the seconds spent rendering and
    tracking. GIL released."""

def detect_markers(frame: _np.ndarray, config: dict[str, _Any] | None = None) -> dict[str, _Any]:
    """Markers of one frame: positions (N, 2) float32, area (N,) uint32, dots (N,) uint8,
    border (N,) bool, spacing float, half_size (hx, hy), merged_pairs int."""

def synth_frame(
    positions: _np.ndarray,
    width: int = 640,
    height: int = 480,
    spacing: float = 32.0,
    dot_radius: float = 3.5,
    double_gap: float | None = 8.0,
    noise: float = 2.0,
    colored: bool = True,
    seed: int = 1,
) -> _np.ndarray:
    """A synthetic GelSlim-like (H, W, 3) uint8 frame with markers at positions (N, 2) float64."""

def synth_lattice(width: int = 640, height: int = 480, spacing: float = 32.0) -> _np.ndarray:
    """The regular (N, 2) float64 marker lattice synth_frame uses by default."""

# --- end marker_track ---------------------------------------------------------------------

# --- contact_sim --------------------------------------------------------------------------
# The GelSlim sensor model (crate contact_sim); the Python API is tactinsert.tactile.sensor_model
# and tactinsert.sim.objects. Lengths in metres; poses [x, y, z, qw, qx, qy, qz] of the object in the
# pad frame, float64, C-contiguous; outputs are preallocated C-contiguous arrays.

def object_catalogue() -> list[dict[str, _Any]]:
    """Every catalogue object: name, kind, novel, width, depth, height, grasp_height, texture,
    texture_amplitude, chamfer, corner_radius (metres)."""

def object_footprint(name: str, offset: float = 0.0, n: int = 64) -> _np.ndarray:
    """(K, 2) float64 convex outline, counter-clockwise, grown by ``offset``."""

def capture_fits(
    name: str,
    errors: _np.ndarray,
    erode: float = 0.0,
    grow: float = 0.0,
    gap: float | None = None,
    normals: _np.ndarray | None = None,
    offsets: _np.ndarray | None = None,
) -> _np.ndarray:
    """(N,) bool: the footprint of ``name`` shrunk by ``erode`` (m), moved by each error of
    ``errors`` (N, 3) float64 (x m, y m, theta rad), lies inside the opening grown by ``grow``
    (m): the hole (``gap``: the footprint grown by it) or the half-planes ``normals @ p <=
    offsets`` ((M, 2) unit normals, (M,) m). Exact (``contact_sim::objects::capture``)."""

def object_mesh(name: str, segments: int = 128) -> tuple[_np.ndarray, _np.ndarray]:
    """(N, 3) float64 vertices and (M, 3) int32 outward triangles of the closed convex mesh."""

def default_sensor_config() -> dict[str, _Any]:
    """The Rust defaults of every SensorConfig field (flat keys, as GelSlimRenderer takes)."""

class GelSlimRenderer:
    """Renderer of one sensor config: background, noise tile and marker sprites precomputed."""

    def __init__(self, config: dict[str, _Any] | None = None, seed: int = 0) -> None: ...
    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W)."""
    @property
    def grid_shape(self) -> tuple[int, int]:
        """(rows, cols) of the depth / contact-mask grid."""
    @property
    def shear_grid_shape(self) -> tuple[int, int]:
        """(rows, cols) of the shear grid."""
    @property
    def n_markers(self) -> int: ...
    def reference_markers(self) -> _np.ndarray:
        """(M, 2) float32 rest positions of the markers, pixels."""
    def background(self) -> _np.ndarray:
        """(H, W, 3) uint8 lit background without markers or noise."""
    def reference_frame(self, frame_key: int, out: _np.ndarray) -> None:
        """Writes the no-contact frame into ``out`` (H, W, 3) uint8."""
    def render(
        self,
        object: str,
        poses: _np.ndarray,
        grasp_poses: _np.ndarray,
        key_base: int,
        rgb_out: _np.ndarray,
        markers_out: _np.ndarray,
        stats_out: _np.ndarray,
        depth_out: _np.ndarray | None = None,
        mask_out: _np.ndarray | None = None,
        shear_out: _np.ndarray | None = None,
        parallel: bool = True,
    ) -> None:
        """Renders F x P frames (poses (F, P, 7), grasp_poses (P, 7)) into rgb_out
        (F, P, H, W, 3) uint8, markers_out (F, P, M, 2) float32, stats_out (F, P, 8) float64
        [contact, area, centroid_x, centroid_y, max_depth, normal_force, slip_fraction, slip],
        and optionally depth_out / mask_out (F, P, gh, gw) float32 / uint8 and shear_out
        (F, P, sh, sw, 2) float32 px; GIL released. ValueError / TypeError name the argument."""
