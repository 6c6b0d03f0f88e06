"""The simulated GelSlim 3.0: sensor config, domain randomisation and batch rendering.

The model itself is in Rust (``contact_sim``; see ``crates/contact_sim/README.md``). Conventions:

- Pad frame: origin at the centre of the undeformed gel surface, +z the gel's outward normal
  (toward the object), +x along image columns, +y along image rows. The object indents the gel
  where its surface lies at z < 0.
- A pose is ``[x, y, z, qw, qx, qy, qz]``: the object's frame in the pad frame (metres, unit
  quaternion). ``grasp_poses`` are the poses when the grasp formed: the stuck gel follows the
  object's motion since then.
- Pixels: x = column, y = row, pixel centres at integer coordinates. Cell (i, j) of the depth
  grid (``grid_step`` px) is centred on pixel ``(step * i + (step - 1) / 2, step * j + ...)``;
  the shear grid (``shear_step`` px) likewise.
"""

from __future__ import annotations

import dataclasses
import operator
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tactinsert import _native
from tactinsert.sim.objects import get_object, mesh
from tactinsert.sim.transforms import quat_from_euler, quat_mul, quat_to_matrix

_RGB = tuple[float, float, float]

U64_MAX = 2**64 - 1
"""The largest seed or noise key (the native code takes them as unsigned 64-bit integers)."""


def int_arg(name: str, value: Any, lo: int = 0, hi: int = U64_MAX) -> int:
    """``value`` as an int in ``[lo, hi]`` (an int or numpy integer, not a float or bool);
    TypeError or ValueError naming ``name`` and the range otherwise."""
    if isinstance(value, bool | float | np.bool_):
        raise TypeError(f"{name}: expected an integer in [{lo}, {hi}], got {value!r}")
    try:
        v = operator.index(value)
    except TypeError:
        raise TypeError(
            f"{name}: expected an integer in [{lo}, {hi}], got {type(value).__name__}"
        ) from None
    if not lo <= v <= hi:
        raise ValueError(f"{name}: expected an integer in [{lo}, {hi}], got {v}")
    return v


@dataclass
class SensorConfig:
    """Every parameter of the simulated sensor, SI units; defaults approximate a GelSlim 3.0.

    The lights, ambient and vignette are a least-squares fit of the model to a real GelSlim 3.0
    reference frame. ``pad_size`` is the gel's sensing area (width along x, height along y).
    """

    image_size: tuple[int, int] = (480, 640)
    pad_size: tuple[float, float] = (0.025, 0.01875)
    gel_thickness: float = 0.002
    pad_curvature_radius: float = 0.0
    grid_step: int = 4
    shear_step: int = 16
    marker_pitch: float = 0.00125
    marker_style: str = "double"
    marker_dot_radius: float = 3.3
    marker_dot_spacing: float = 8.5
    marker_edge: float = 3.0
    marker_darkness: float = 0.8
    light_colors: tuple[_RGB, _RGB, _RGB] = (
        (1.0, 0.34, 0.46),
        (0.146, 1.0, 0.855),
        (0.0, 0.336, 1.0),
    )
    light_gains: _RGB = (427.0, 404.0, 491.0)
    light_azimuth_deg: _RGB = (60.0, 170.0, -60.0)
    light_elevation_deg: float = 35.0
    light_spread: float = 0.5
    light_distance: float = 1.1
    ambient: _RGB = (124.0, 103.0, 114.0)
    vignette: float = 0.7
    noise_std: float = 2.0
    gel_blur: float = 0.0005
    shading_gain: float = 2.5
    shading_limit: float = 0.6
    texture_gain: float = 1.0
    friction: float = 1.0
    gel_modulus: float = 2.0e5
    stiffness_ratio: float = 3.0
    shear_decay: float = 0.0015
    dilation_sigma: float = 0.0015
    dilation_gain: float = 0.5
    slip_area_fraction: float = 0.5

    def to_native(self) -> dict[str, Any]:
        """The flat dict the Rust renderer takes."""
        d = dataclasses.asdict(self)
        h, w = d.pop("image_size")
        pw, ph = d.pop("pad_size")
        d.update(image_height=int(h), image_width=int(w), pad_width=float(pw), pad_height=float(ph))
        d["light_colors"] = [list(c) for c in self.light_colors]
        for k in ("light_gains", "light_azimuth_deg", "ambient"):
            d[k] = list(d[k])
        return d

    @classmethod
    def randomized(
        cls,
        rng: np.random.Generator,
        base: SensorConfig | None = None,
        ranges: RandomizationRanges | None = None,
    ) -> SensorConfig:
        """A config drawn around ``base`` (default: the defaults) within ``ranges``."""
        b = base or cls()
        r = ranges or RandomizationRanges()

        def u(lo_hi: tuple[float, float]) -> float:
            return float(rng.uniform(*lo_hi))

        colors = tuple(
            tuple(
                float(np.clip(c + rng.uniform(-r.light_color_jitter, r.light_color_jitter), 0, 1))
                for c in rgb
            )
            for rgb in b.light_colors
        )
        return dataclasses.replace(
            b,
            marker_pitch=b.marker_pitch * u(r.marker_pitch_scale),
            marker_dot_radius=u(r.marker_dot_radius),
            marker_darkness=u(r.marker_darkness),
            light_colors=colors,  # type: ignore[arg-type]
            light_gains=tuple(g * u(r.light_gain_scale) for g in b.light_gains),  # type: ignore[arg-type]
            light_azimuth_deg=tuple(
                a + u((-r.light_azimuth_jitter_deg, r.light_azimuth_jitter_deg))
                for a in b.light_azimuth_deg
            ),  # type: ignore[arg-type]
            ambient=tuple(a * u(r.ambient_scale) for a in b.ambient),  # type: ignore[arg-type]
            vignette=u(r.vignette),
            noise_std=u(r.noise_std),
            shading_gain=u(r.shading_gain),
            texture_gain=u(r.texture_gain),
            friction=u(r.friction),
        )


@dataclass(frozen=True)
class RandomizationRanges:
    """Domain-randomisation ranges used by :meth:`SensorConfig.randomized` (uniform draws)."""

    marker_pitch_scale: tuple[float, float] = (0.92, 1.08)
    marker_dot_radius: tuple[float, float] = (2.7, 3.8)
    marker_darkness: tuple[float, float] = (0.65, 0.9)
    light_gain_scale: tuple[float, float] = (0.8, 1.2)
    light_color_jitter: float = 0.08
    light_azimuth_jitter_deg: float = 10.0
    ambient_scale: tuple[float, float] = (0.85, 1.15)
    vignette: tuple[float, float] = (0.5, 0.85)
    noise_std: tuple[float, float] = (1.0, 4.0)
    shading_gain: tuple[float, float] = (1.5, 3.5)
    texture_gain: tuple[float, float] = (0.5, 1.5)
    friction: tuple[float, float] = (0.7, 1.3)


@dataclass
class Acquisition:
    """Frames of F time steps x P pads with their ground truth.

    ``markers`` are the true marker pixel positions (the midpoint of each double dot);
    ``depth`` (m) and ``contact_mask`` are on the depth grid, ``shear`` (pixels, x then y) on the
    shear grid; these three are None unless rendering asked for ``fields=True``.
    ``slip`` is the simulator's truth: more than ``slip_area_fraction`` of the contact slips.
    """

    rgb: np.ndarray
    markers: np.ndarray
    reference_markers: np.ndarray
    contact: np.ndarray
    contact_area: np.ndarray
    contact_centroid: np.ndarray
    max_depth: np.ndarray
    normal_force: np.ndarray
    slip_fraction: np.ndarray
    slip: np.ndarray
    depth: np.ndarray | None = None
    contact_mask: np.ndarray | None = None
    shear: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    # the kept frames averaged over blocks (``render_and_track``'s ``small_factor``), or None
    rgb_small: np.ndarray | None = None


def _as_poses(name: str, a: Any, ndim: int) -> np.ndarray:
    want = "(F, P, 7)" if ndim == 3 else "(P, 7)"
    try:
        arr = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
    except (TypeError, ValueError) as e:
        raise TypeError(f"{name}: expected an array {want} of numbers, got {e}") from None
    if arr.ndim != ndim or arr.shape[-1] != 7:
        raise ValueError(
            f"{name}: expected shape {want} [x, y, z, qw, qx, qy, qz], got {arr.shape}"
        )
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: expected finite values")
    return arr


class GelSlimSim:
    """A simulated GelSlim 3.0; renders whole acquisitions in parallel in Rust.

    Deterministic: a fresh ``GelSlimSim(config, seed)`` making the same calls renders the same
    bytes. Each ``render`` call draws new noise (a frame counter advances).
    """

    def __init__(self, config: SensorConfig | None = None, seed: int = 0) -> None:
        config = config or SensorConfig()
        seed = int_arg("seed", seed)
        self._setup(config, seed, _native.GelSlimRenderer(config.to_native(), seed))

    def _setup(self, config: SensorConfig, seed: int, renderer: Any) -> None:
        self.config = config
        self.seed = seed
        self._r = renderer
        self._key = 0
        self.reference_markers: np.ndarray = self._r.reference_markers()

    def reseeded(self, seed: int) -> GelSlimSim:
        """A sim of the same config with another seed: the same frames as
        ``GelSlimSim(self.config, seed)``, built without rendering the lit background and the
        sprites again (only the noise depends on the seed; those are copied)."""
        seed = int_arg("seed", seed)
        sim = object.__new__(GelSlimSim)
        sim._setup(self.config, seed, self._r.reseeded(seed))
        return sim

    @property
    def image_size(self) -> tuple[int, int]:
        """(H, W) of the rendered frames, px."""
        return self._r.image_size

    @property
    def grid_shape(self) -> tuple[int, int]:
        """(rows, cols) of the depth / contact-mask grid."""
        return self._r.grid_shape

    @property
    def shear_grid_shape(self) -> tuple[int, int]:
        """(rows, cols) of the shear grid."""
        return self._r.shear_grid_shape

    @property
    def n_markers(self) -> int:
        """The number of markers printed on the gel."""
        return self._r.n_markers

    def background(self) -> np.ndarray:
        """The lit background without markers or noise, (H, W, 3) uint8."""
        return self._r.background()

    def reference_frame(self, key: int = 0) -> np.ndarray:
        """The no-contact frame, (H, W, 3) uint8; ``key`` picks the noise."""
        h, w = self.image_size
        out = np.empty((h, w, 3), np.uint8)
        self._r.reference_frame(int_arg("key", key), out)
        return out

    def render(
        self,
        object_name: str,
        poses: np.ndarray,
        grasp_poses: np.ndarray,
        out: np.ndarray | None = None,
        *,
        fields: bool = False,
        noise_key: int | None = None,
        parallel: bool = True,
    ) -> Acquisition:
        """Render F x P frames of ``object_name`` at ``poses`` (F, P, 7), stuck since
        ``grasp_poses`` (P, 7); ``out`` is an optional preallocated (F, P, H, W, 3) uint8 array."""
        get_object(object_name)
        poses = _as_poses("poses", poses, 3)
        f, p = poses.shape[:2]
        grasp_poses = _as_poses("grasp_poses", grasp_poses, 2)
        if grasp_poses.shape[0] != p:
            raise ValueError(
                f"grasp_poses: expected {p} poses (one per pad), got {grasp_poses.shape[0]}"
            )
        h, w = self.image_size
        if out is None:
            out = np.empty((f, p, h, w, 3), np.uint8)
        elif not isinstance(out, np.ndarray) or out.dtype != np.uint8:
            raise TypeError("out: expected a numpy uint8 array")
        elif out.shape != (f, p, h, w, 3):
            raise ValueError(f"out: expected shape {(f, p, h, w, 3)}, got {out.shape}")
        elif not (out.flags.c_contiguous and out.flags.writeable):
            raise ValueError("out: expected a writeable C-contiguous array")
        m = self.n_markers
        markers = np.empty((f, p, m, 2), np.float32)
        stats = np.empty((f, p, 8), np.float64)
        gh, gw = self.grid_shape
        sh, sw = self.shear_grid_shape
        depth = np.empty((f, p, gh, gw), np.float32) if fields else None
        mask = np.empty((f, p, gh, gw), np.uint8) if fields else None
        shear = np.empty((f, p, sh, sw, 2), np.float32) if fields else None
        key = self._next_key(f * p, noise_key)
        self._r.render(
            object_name, poses, grasp_poses, key, out, markers, stats, depth, mask, shear, parallel
        )
        return self._acquisition(object_name, key, out, markers, stats, depth, mask, shear)

    def render_and_track(
        self,
        object_name: str,
        poses: np.ndarray,
        grasp_poses: np.ndarray,
        trackers: Sequence[Any],
        keep: Sequence[int] | np.ndarray = (),
        out: np.ndarray | None = None,
        *,
        keep_full: bool = True,
        small_factor: int = 0,
        parallel: bool = False,
    ) -> tuple[Acquisition, list[dict[str, np.ndarray]]]:
        """``render`` with pad p's frames tracked by ``trackers[p]`` (a tracker's native core,
        ``tactinsert.tactile.tracking.MarkerTracker``) as each is rendered, while it is in cache: the
        same frames, and the tracking ``tracking.track_acquisition`` gives over them, bit for
        bit, without writing every frame to memory and reading it back. Only the frames at the
        increasing indices ``keep`` are in the acquisition's ``rgb`` (K, P, H, W, 3) (``out``:
        an optional preallocated one; none with ``keep_full=False``) and, with ``small_factor``
        f, averaged over f x f blocks in ``rgb_small`` (K, P, H / f, W / f, 3), the pixels of
        ``cv2.resize(..., INTER_AREA)``. Returns the acquisition (its ``meta`` has the seconds
        spent rendering and tracking, ``render_s`` and ``track_s``) and one tracking dict per
        pad (``tracking.TrackResult`` fields)."""
        get_object(object_name)
        poses = _as_poses("poses", poses, 3)
        f, p = poses.shape[:2]
        grasp_poses = _as_poses("grasp_poses", grasp_poses, 2)
        keep_in = np.asarray(keep)
        if keep_in.size and not np.issubdtype(keep_in.dtype, np.integer):
            raise TypeError(f"keep: expected integer frame indices, got dtype {keep_in.dtype}")
        keep_a = keep_in.astype(np.int64).reshape(-1)
        h, w = self.image_size
        shape = (len(keep_a) if keep_full else 0, p, h, w, 3)
        if not isinstance(out, np.ndarray) or out.dtype != np.uint8 or out.shape != shape:
            out = np.empty(shape, np.uint8)
        small = None
        small_factor = int_arg("small_factor", small_factor, 0, min(h, w))
        if small_factor:
            k = small_factor
            if h % k or w % k:
                raise ValueError(f"small_factor: expected a divisor of {h}x{w}, got {k}")
            small = np.empty((len(keep_a), p, h // k, w // k, 3), np.uint8)
        markers = np.empty((f, p, self.n_markers, 2), np.float32)
        stats = np.empty((f, p, 8), np.float64)
        key = self._next_key(f * p, None)
        tracks, render_s, track_s = _native.render_and_track(
            self._r,
            object_name,
            poses,
            grasp_poses,
            key,
            list(trackers),
            keep_a,
            out if keep_full else None,
            markers,
            stats,
            parallel,
            small,
            small_factor,
        )
        acq = self._acquisition(object_name, key, out, markers, stats)
        acq.rgb_small = small
        acq.meta.update(render_s=render_s, track_s=track_s)
        return acq, tracks

    def _next_key(self, n: int, noise_key: int | None) -> int:
        """The noise key of the next ``n`` frames (or ``noise_key``, which takes none)."""
        if noise_key is not None:
            return int_arg("noise_key", noise_key)
        key = self._key
        self._key += n
        return key

    def _acquisition(
        self,
        object_name: str,
        key: int,
        rgb: np.ndarray,
        markers: np.ndarray,
        stats: np.ndarray,
        depth: np.ndarray | None = None,
        mask: np.ndarray | None = None,
        shear: np.ndarray | None = None,
    ) -> Acquisition:
        return Acquisition(
            rgb=rgb,
            markers=markers,
            reference_markers=self.reference_markers,
            contact=stats[..., 0] > 0.5,
            contact_area=stats[..., 1].copy(),
            contact_centroid=stats[..., 2:4].copy(),
            max_depth=stats[..., 4].copy(),
            normal_force=stats[..., 5].copy(),
            slip_fraction=stats[..., 6].copy(),
            slip=stats[..., 7] > 0.5,
            depth=depth,
            contact_mask=None if mask is None else mask.astype(bool),
            shear=shear,
            meta={"object": object_name, "noise_key": key, "seed": self.seed},
        )

    def render_one(
        self,
        object_name: str,
        pose: np.ndarray,
        grasp_pose: np.ndarray | None = None,
        fields: bool = True,
    ) -> Acquisition:
        """One frame of one pad (F = P = 1), with the fields by default."""
        pose = np.asarray(pose, np.float64).reshape(1, 1, 7)
        grasp = pose[0] if grasp_pose is None else np.asarray(grasp_pose, np.float64).reshape(1, 7)
        return self.render(object_name, pose, grasp, fields=fields)


def side_contact_pose(
    object_name: str,
    press_depth: float,
    x: float = 0.0,
    y: float = 0.0,
    theta: float = 0.0,
    spin: float = 0.0,
) -> np.ndarray:
    """The pose of an object grasped by its side and pressed ``press_depth`` into the gel.

    The object's axis runs along the pad's -y (its top up in the image), the grasp centre (at
    ``grasp_height``) over the pad point (x, y); ``theta`` rotates it in the pad plane about
    that point, ``spin`` about its own axis (``spin = pi/2`` puts the hexagon's flat on the gel).
    """
    spec = get_object(object_name)
    # Rx(+90 deg): object z -> pad -y, object -y -> pad -z (that side touches the gel).
    q = quat_mul(
        quat_from_euler(0.0, 0.0, theta),
        quat_mul(quat_from_euler(np.pi / 2, 0, 0), quat_from_euler(0, 0, spin)),
    )
    rot = quat_to_matrix(q)
    centre = rot @ np.array([0.0, 0.0, spec.grasp_height])
    v, _ = mesh(object_name)
    zmin = (v @ rot.T)[:, 2].min()
    t = np.array([x, y, -press_depth - zmin]) - np.array([centre[0], centre[1], 0.0])
    return np.concatenate([t, q])
