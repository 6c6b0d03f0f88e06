"""Marker tracking, dense flow and slip detection for GelSlim frames (rendered or real).

A thin typed layer over the Rust crate ``marker_track`` (through ``tactinsert._native``): the
tracker finds the markers of a no-contact reference frame, follows each one through a sequence
with a neighbour-consistent window search, resamples their displacement on a regular grid (the
policy's input), and decides contact and slip after Dong et al. (2019). Pixels throughout:
x = column (right), y = row (down).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tactinsert import _native


@dataclass
class TrackerConfig:
    """Settings of detection, tracking, flow and slip detection (pixels unless noted).

    The defaults suit GelSlim 3.0 frames from 320x240 to 1280x960; spacing and marker size are
    measured on the reference frame unless given.
    """

    dark_threshold: float = 0.18
    """Ink is darker than (1 - dark_threshold) x the local background."""
    min_area: int = 3
    """Dark components with fewer pixels are noise."""
    background_block: int = 0
    """Side of the background blocks; 0 = max(4, min(H, W) / 60)."""
    spacing: float | None = None
    """Marker spacing; None = median nearest-neighbour distance of the reference."""
    marker_half_size: tuple[float, float] | None = None
    """Marker half extent (x, y); None = measured on the reference."""
    double_dots: bool | None = None
    """Merge GelSlim 3.0 dot pairs; None = merge close mutual-nearest pairs of similar size."""
    search_margin: float | None = None
    """Window margin beyond the marker's half extent; None = max(2, 0.15 spacing), capped."""
    lost_mass_fraction: float = 0.3
    """Lost when the dark mass in the window falls below this fraction of the reference's."""
    max_neighbor_deviation: float = 0.35
    """Lost when the frame-to-frame motion differs from the neighbours' median by more than
    this fraction of the spacing (after one re-search at their prediction)."""
    max_iterations: int = 5
    """Mean-shift iterations per marker per frame."""
    flow_grid: tuple[int, int] = (24, 32)
    """Rows x columns of the dense flow field over the image."""
    flow_neighbors: int = 6
    """Markers interpolated (inverse distance) into each flow cell."""
    contact_threshold_px: float = 0.5
    """Contact when the mean displacement magnitude exceeds this."""
    active_threshold_px: float = 0.5
    """Markers that moved more than this form the region fitted with a rigid motion."""
    slip_residual_px: float = 1.0
    """A marker deviates when it is farther than this from the rigid fit."""
    slip_count: int = 6
    """Slip when at least this many markers deviate (and there is contact)."""
    slip_since_first: bool = True
    """Judge slip on the motion since the sequence's first frame (the onset of contact, as
    Dong et al.), so that the grasp's indentation is not slip; False: since the reference."""
    recover_jumps: bool = True
    """Recover from a jump of the whole grid between two frames (a gel springing back): where a
    frame's motion exceeds 0.15 spacing or a quarter of the markers are lost, the frame is also
    tracked from the grid's best translation, the lattice vectors around it and the reference
    grid, and of the solutions that track about as many markers the least-motion one is kept."""
    edge_markers: bool = True
    """Track markers the frame's border cuts while at least half of one of their dots is in
    view, each centre fitted to the visible part with the dot shape of the reference's whole
    markers (``TrackResult.truncated`` flags them); False keeps only markers wholly in view."""

    def to_native(self) -> dict[str, Any]:
        """The fields as the dict ``_native`` expects."""
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class MarkerSet:
    """Markers of a reference frame: positions (M, 2) float32 px, grid row and col (M,) int32
    (-1 where the grid walk could not place a marker), and ``cut`` (M,) bool: the frame's
    border cuts the marker (its centre is fitted to the visible part)."""

    positions: np.ndarray
    row: np.ndarray
    col: np.ndarray
    spacing: float
    half_size: tuple[float, float]
    cut: np.ndarray = field(default_factory=lambda: np.zeros(0, bool), repr=False)

    def __len__(self) -> int:
        return int(self.positions.shape[0])


@dataclass(frozen=True)
class TrackResult:
    """Everything tracked in one sequence of F frames of M markers.

    ``positions`` (F, M, 2) float32 px (lost markers hold their predicted position, which
    follows their tracked neighbours' motion), ``tracked`` (F, M) bool (found: wholly in view,
    or cut by the frame's border with at least half of one of its dots in view),
    ``truncated`` (F, M) bool (tracked and cut by the border: the centre is fitted to the
    visible part of the marker's known shape; ``tracked & ~truncated`` are the markers wholly
    in view), ``displacement`` (F, M, 2) float32 (from the reference),
    ``flow`` (F, gh, gw, 2) float32 px on a regular grid of cell centres over the image,
    ``contact`` (F,) bool, ``slip`` (F,) bool, ``deviating`` (F,) int64 (markers off the rigid
    fit), ``rotation_deg`` (F,) (2D Kabsch fit; positive turns +x toward +y, clockwise on
    screen), ``mean_shift`` (F, 2) px, ``divergence`` (F,) (trace of the affine fit's gradient),
    and the slip evidence ``residual`` (F, M) px from the rigid fit (NaN outside the moving
    region) and ``stick`` (F, M) bool.
    """

    positions: np.ndarray
    tracked: np.ndarray
    truncated: np.ndarray
    displacement: np.ndarray
    flow: np.ndarray
    contact: np.ndarray
    slip: np.ndarray
    deviating: np.ndarray
    rotation_deg: np.ndarray
    mean_shift: np.ndarray
    divergence: np.ndarray
    residual: np.ndarray = field(repr=False)
    stick: np.ndarray = field(repr=False)

    @classmethod
    def _from_native(cls, d: dict[str, np.ndarray]) -> TrackResult:
        return cls(**{f.name: d[f.name] for f in dataclasses.fields(cls)})

    def __len__(self) -> int:
        return int(self.positions.shape[0])


@dataclass(frozen=True)
class GridEstimate:
    """What a reference frame says about its sensor's marker grid, measured on that frame
    alone (no setting tells the tracker a sensor's scale): ``to_dict()`` gives it for JSON.

    Lengths in pixels, angles in degrees. The lens distortion comes from a fit of the markers'
    grid indices to their positions: a projective map of the grid (the sensor's perspective),
    then a radial term about the image centre, ``p = c + q (1 + radial_k1 |q|^2 / R^2)`` with
    ``R`` the half diagonal; ``radial_k1 < 0`` is barrel distortion and ``distortion_px``
    (``radial_k1 * R``) the displacement it gives at the image's corner.
    """

    image_size: tuple[int, int]
    """(width, height) of the reference frame."""
    n_markers: int
    """Markers of the reference, whole and cut by the border."""
    n_cut: int
    """Markers the frame's border cuts."""
    rows: int
    """Grid rows spanned by the markers placed on the grid."""
    cols: int
    """Grid columns spanned."""
    placed_fraction: float
    """Fraction of the markers the grid walk placed."""
    spacing: float
    """Median nearest-neighbour distance."""
    column_step: float
    """Median step along a grid row (to the next column)."""
    row_step: float
    """Median step along a grid column (to the next row)."""
    angle_deg: float
    """Direction of the grid's rows from the image's x axis (positive turns +x toward +y)."""
    axes_angle_deg: float
    """Angle between the row and column directions (90 for a square grid)."""
    double_dots: bool
    """Each marker is two dots side by side (GelSlim 3.0)."""
    dot_gap: float
    """Distance between the two dots of a marker (0 for single dots)."""
    dot_radius: float
    """Radius of one dot at the ink threshold."""
    marker_half_size: tuple[float, float]
    """Half extent (x, y) of a marker's ink."""
    radial_k1: float
    """Radial distortion coefficient at the half diagonal (negative: barrel)."""
    distortion_px: float
    """Radial displacement at the image's corner, ``radial_k1 * R``."""
    fit_rms_projective: float
    """RMS residual of the grid fit with the projective map only (NaN: too few markers)."""
    fit_rms: float
    """RMS residual with the radial term too."""

    @classmethod
    def _from_native(cls, d: dict[str, Any]) -> GridEstimate:
        return cls(
            **{
                f.name: tuple(d[f.name]) if isinstance(d[f.name], tuple) else d[f.name]
                for f in dataclasses.fields(cls)
            }
        )

    def to_dict(self) -> dict[str, Any]:
        """The fields as JSON-ready values (tuples as lists, NaN as None)."""
        out: dict[str, Any] = {}
        for k, v in dataclasses.asdict(self).items():
            if isinstance(v, tuple):
                v = list(v)
            elif isinstance(v, float) and not np.isfinite(v):
                v = None
            out[k] = v
        return out

    def summary(self) -> str:
        """One line for a person: dots, grid, spacing, orientation, distortion."""
        dots = f"double dots {self.dot_gap:.1f} px apart" if self.double_dots else "single dots"
        return (
            f"{self.n_markers} markers ({self.n_cut} cut by the border), {self.rows} x "
            f"{self.cols} grid, spacing {self.spacing:.1f} px, {dots} of radius "
            f"{self.dot_radius:.1f} px, rows at {self.angle_deg:.1f} deg, lens distortion "
            f"{self.distortion_px:+.1f} px at the corner (k1 {self.radial_k1:+.3f})"
        )


def _frames_array(frames: Any, name: str, ndim: tuple[int, ...]) -> Any:
    """Makes numpy arrays C-contiguous; everything else goes to the native checks unchanged
    so that they raise the exception that names the argument."""
    if isinstance(frames, np.ndarray) and frames.ndim in ndim:
        return np.ascontiguousarray(frames)
    return frames


class MarkerTracker:
    """Tracks the markers of one sensor against its reference (no-contact) frame."""

    def __init__(self, core: Any, config: TrackerConfig) -> None:
        self._core = core
        self.config = config

    @classmethod
    def from_reference(
        cls, frame: np.ndarray, config: TrackerConfig | None = None
    ) -> MarkerTracker:
        """Detects the markers of ``frame`` ((H, W, 3) or (H, W) uint8) and builds the grid."""
        if config is not None and not isinstance(config, TrackerConfig):
            raise TypeError(
                f"config: expected a TrackerConfig or None, got {type(config).__name__}"
            )
        config = config or TrackerConfig()
        frame = _frames_array(frame, "frame", (2, 3))
        core = _native.MarkerTrackerCore.from_reference(frame, config.to_native())
        return cls(core, config)

    @property
    def reference(self) -> MarkerSet:
        """The markers of the reference frame (a new MarkerSet at each call)."""
        c = self._core
        return MarkerSet(
            positions=np.asarray(c.reference_positions),
            row=np.asarray(c.rows),
            col=np.asarray(c.cols),
            spacing=float(c.spacing),
            half_size=tuple(c.half_size),
            cut=np.asarray(c.cut),
        )

    @property
    def grid_estimate(self) -> GridEstimate:
        """What the reference frame says about the sensor's grid (dot size, spacing,
        orientation, lens distortion)."""
        return GridEstimate._from_native(self._core.grid_estimate)

    @property
    def core(self) -> Any:
        """The native tracker, for native calls that track (``GelSlimSim.render_and_track``)."""
        return self._core

    @property
    def image_shape(self) -> tuple[int, int]:
        """(H, W) of the frames this tracker accepts."""
        return tuple(self._core.image_shape)

    @property
    def n_markers(self) -> int:
        """The number of markers found in the reference frame."""
        return int(self._core.n_markers)

    def track(self, frames: np.ndarray) -> TrackResult:
        """Tracks frames (F, H, W, 3) or (F, H, W) uint8, starting from the reference; a single
        frame (H, W, 3) is a ValueError (``frame[None]`` is a sequence of one)."""
        frames = _frames_array(frames, "frames", (3, 4))
        return TrackResult._from_native(self._core.track(frames))

    def stream(self) -> TrackStream:
        """A sequence to track chunk by chunk (a long recording in bounded memory)."""
        return TrackStream(self)


class TrackStream:
    """One sequence tracked chunk by chunk: each ``track(frames)`` call continues from the
    last frame of the previous one, and slip is judged since the sequence's first frame, so
    that the chunks together give exactly the results of one ``MarkerTracker.track`` call over
    all the frames (bit for bit)."""

    def __init__(self, tracker: MarkerTracker) -> None:
        self.tracker = tracker
        self._state = _native.TrackStateCore(tracker._core)

    @property
    def frames_done(self) -> int:
        """Frames tracked so far."""
        return int(self._state.frames_done)

    def track(self, frames: np.ndarray) -> TrackResult:
        """Tracks the next frames (F, H, W, 3) or (F, H, W) uint8 of the sequence."""
        frames = _frames_array(frames, "frames", (3, 4))
        return TrackResult._from_native(self.tracker._core.track_chunk(frames, self._state))


def estimate_grid(reference: np.ndarray, config: TrackerConfig | None = None) -> GridEstimate:
    """The grid estimate of a reference (no-contact) frame ((H, W, 3) or (H, W) uint8):
    ``MarkerTracker.from_reference(reference, config).grid_estimate``."""
    return MarkerTracker.from_reference(reference, config).grid_estimate


def track_acquisition(frames: np.ndarray, trackers: Sequence[MarkerTracker]) -> list[TrackResult]:
    """Tracks a whole acquisition (F, S, H, W, 3) uint8 with one tracker per sensor, in
    parallel in Rust (sensors on their own threads, per-frame analysis across all), GIL
    released. Returns one TrackResult per sensor."""
    frames = _frames_array(frames, "frames", (4, 5))
    if isinstance(trackers, MarkerTracker) or not isinstance(trackers, Sequence):
        raise TypeError(
            f"trackers: expected a sequence of MarkerTracker, got {type(trackers).__name__}"
        )
    for k, t in enumerate(trackers):
        if not isinstance(t, MarkerTracker):
            raise TypeError(f"trackers: item {k} is a {type(t).__name__}, not a MarkerTracker")
    cores = [t._core for t in trackers]
    return [TrackResult._from_native(d) for d in _native.track_acquisition(frames, cores)]


def track_results(native: Sequence[dict[str, np.ndarray]]) -> list[TrackResult]:
    """The TrackResults of native tracking dicts (``GelSlimSim.render_and_track``'s)."""
    return [TrackResult._from_native(d) for d in native]


def subsample_indices(n: int = 30, keep: int = 12) -> np.ndarray:
    """Indices of ``keep`` frames spread evenly over ``n`` (the paper keeps 12 of 30), first
    and last included, strictly increasing."""
    if not isinstance(n, int | np.integer) or not isinstance(keep, int | np.integer):
        raise TypeError(
            f"n, keep: expected integers, got {type(n).__name__}, {type(keep).__name__}"
        )
    if n < 1 or keep < 1 or keep > n:
        raise ValueError(f"n, keep: expected 1 <= keep <= n, got n={n}, keep={keep}")
    if keep == 1:
        return np.array([n - 1], dtype=np.int64)
    return np.round(np.linspace(0, n - 1, keep)).astype(np.int64)
