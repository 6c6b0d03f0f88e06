"""The tactile sensor pair behind a small interface: simulated GelSlims and a replay of frames.

Whatever produces the images (the simulator, recorded files, real cameras), they go through one
path: ``TrackingPath`` tracks each sensor's frames against its reference frame with
``tactinsert.tactile.tracking`` and returns the dense marker flow and the slip/contact detector's
decisions. ``SimGelSlimPair`` renders the frames with
``tactinsert.tactile.sensor_model.GelSlimSim`` from the object's pose in each pad frame
(``tactinsert.sim.robot.DescentRecord``); ``ReplaySensor`` feeds
recorded frames (a folder of images per sensor) through the same path.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from tactinsert.tactile import tracking
from tactinsert.tactile.detector import BlockedDetector
from tactinsert.tactile.frames import load_frame_folders
from tactinsert.tactile.sensor_model import GelSlimSim, int_arg


@dataclass
class TactileReading:
    """One attempt seen by the tactile sensors (F frames, P sensors)."""

    # (F, P, H, W, 3) uint8; a simulated pair may keep only some frames: see rgb_frames
    rgb: np.ndarray
    flow: np.ndarray  # (F, P, gh, gw, 2) float32, marker flow in pixels vs the reference frame
    contact: np.ndarray  # (F, P) bool, the detector's contact decision
    slip: np.ndarray  # (F, P) bool, the detector's slip decision
    slip_truth: np.ndarray | None = None  # (F, P) bool, the simulator's gel slip (sim only)
    deviating: np.ndarray | None = None  # (F, P) int, markers off the rigid fit (tracker)
    mean_shift: np.ndarray | None = None  # (F, P, 2) px, mean marker shift vs the reference
    # (F, P) px, the BlockedDetector.contact_percentile of the tracked markers' |row shift|
    contact_shift: np.ndarray | None = None
    # (P,) reference markers and (P,) marker spacing (px) per sensor: what the detector's
    # fractions are of (tracker)
    n_markers: np.ndarray | None = None
    marker_spacing: np.ndarray | None = None
    blocked_frames: np.ndarray | None = None  # (F,) bool, BlockedDetector's per-frame evidence
    blocked: bool | None = None  # BlockedDetector's decision for the attempt
    markers_truth: np.ndarray | None = None  # (F, P, M, 2) true marker pixels (sim only)
    reference_markers: np.ndarray | None = None  # (M, 2) their rest positions (sim only)
    render_s: float = 0.0
    track_s: float = 0.0
    # indices (K,) of the F frames that ``rgb`` and ``rgb_small`` hold; None: all F
    rgb_frames: np.ndarray | None = None
    # (K, P, h, w, 3) uint8, those frames averaged over blocks (SimGelSlimPair small_factor)
    rgb_small: np.ndarray | None = None

    def rgb_at(self, frames: np.ndarray, small: bool = False) -> np.ndarray:
        """The pixels of the frames at positions ``frames`` (of the F read), (len, P, H, W, 3),
        or with ``small`` their block averages from ``rgb_small``; ValueError if the reading did
        not keep them (``rgb_frames``)."""
        frames = np.asarray(frames, dtype=np.int64)
        pixels = self.rgb_small if small else self.rgb
        what = "block averages" if small else "pixels"
        if pixels is None or (len(pixels) == 0 and len(frames) > 0):
            raise ValueError(
                f"frames {frames.tolist()}: the reading kept no {what} (SimGelSlimPair "
                "keep_rgb / small_factor; the env's keep_rgb)"
            )
        if self.rgb_frames is None:
            return np.asarray(pixels)[frames]
        kept = np.asarray(self.rgb_frames, dtype=np.int64)
        pos = np.searchsorted(kept, frames)
        if (pos >= len(kept)).any() or (kept[np.minimum(pos, len(kept) - 1)] != frames).any():
            raise ValueError(
                f"frames {frames.tolist()}: the reading kept the {what} of frames "
                f"{kept.tolist()} only (SimGelSlimPair keep_rgb; the env's keep_rgb)"
            )
        return np.asarray(pixels)[pos]

    @property
    def slipped(self) -> bool:
        """The tracker's raw slip flag fired on any sensor in any frame (not the decision:
        it also fires when the object brushes a wall on its way in; see ``blocked``)."""
        return bool(np.asarray(self.slip).any())


class TrackingPath:
    """Marker tracking of a sensor pair against per-sensor reference frames."""

    def __init__(self, references: np.ndarray, config: object | None = None) -> None:
        refs = np.asarray(references)
        if refs.ndim != 4 or refs.shape[-1] != 3 or refs.dtype != np.uint8:
            raise ValueError(
                f"references: expected (P, H, W, 3) uint8, got {refs.shape} {refs.dtype}"
            )
        self._tracking = tracking
        self.trackers = [
            tracking.MarkerTracker.from_reference(np.ascontiguousarray(r), config) for r in refs
        ]

    @property
    def n_markers(self) -> list[int]:
        """The number of markers each sensor's reference holds."""
        return [t.n_markers for t in self.trackers]

    @property
    def spacing(self) -> list[float]:
        """Each sensor's marker spacing in its reference (px)."""
        return [float(t.reference.spacing) for t in self.trackers]

    def track(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(flow (F, P, gh, gw, 2), contact (F, P), slip (F, P))`` of frames (F, P, H, W, 3)."""
        return self.analyse(rgb)[:3]

    def analyse(
        self, rgb: np.ndarray, detector: BlockedDetector | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``track`` plus the slip evidence: ``deviating (F, P)``, ``mean_shift (F, P, 2)``,
        ``contact_shift (F, P)`` px (``detector.contact_shift_of``, default detector)."""
        frames = np.ascontiguousarray(rgb)
        if frames.ndim != 5 or frames.shape[1] != len(self.trackers):
            raise ValueError(
                f"rgb: expected (F, {len(self.trackers)}, H, W, 3), got {frames.shape}"
            )
        return self.summarise(self._tracking.track_acquisition(frames, self.trackers), detector)

    def summarise(
        self, results: Sequence[object], detector: BlockedDetector | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``analyse``'s outputs from one ``tracking.TrackResult`` per sensor."""
        flow = np.stack([np.asarray(r.flow, dtype=np.float32) for r in results], axis=1)
        contact = np.stack([np.asarray(r.contact, dtype=bool) for r in results], axis=1)
        slip = np.stack([np.asarray(r.slip, dtype=bool) for r in results], axis=1)
        deviating = np.stack([np.asarray(r.deviating) for r in results], axis=1)
        shift = np.stack([np.asarray(r.mean_shift, dtype=np.float64) for r in results], axis=1)
        det = detector or BlockedDetector()
        local = np.stack([det.contact_shift_of(r.displacement, r.tracked) for r in results], axis=1)
        return flow, contact, slip, deviating, shift, local

    def reading(
        self,
        rgb: np.ndarray,
        frame_times: np.ndarray,
        detector: BlockedDetector,
        **extra: object,
    ) -> TactileReading:
        """Track ``rgb`` (F, P, H, W, 3) and decide blocked: a TactileReading (``extra``: its
        other fields)."""
        t0 = time.perf_counter()
        return self.reading_of(self.analyse(rgb, detector), rgb, frame_times, detector, t0, **extra)

    def reading_of(
        self,
        analysed: tuple[np.ndarray, ...],
        rgb: np.ndarray,
        frame_times: np.ndarray,
        detector: BlockedDetector,
        t0: float,
        **extra: object,
    ) -> TactileReading:
        """The TactileReading of ``analyse`` (or ``summarise``) outputs, its decision made;
        ``track_s`` counts from ``t0`` (``time.perf_counter``)."""
        flow, contact, slip, deviating, shift, local = analysed
        evidence, blocked = detector.evidence_and_decision(
            deviating, shift, self.n_markers, self.spacing, local, frame_times
        )
        return TactileReading(
            rgb=rgb,
            flow=flow,
            contact=contact,
            slip=slip,
            deviating=deviating,
            mean_shift=shift,
            contact_shift=local,
            n_markers=np.asarray(self.n_markers, dtype=np.int64),
            marker_spacing=np.asarray(self.spacing, dtype=np.float64),
            blocked_frames=evidence,
            blocked=blocked,
            track_s=time.perf_counter() - t0,
            **extra,  # type: ignore[arg-type]
        )


class TactileSensor(Protocol):
    """What the attempt loop needs from a pair of tactile sensors."""

    n_pads: int

    def start(self, object_name: str, grasp_pad_poses: np.ndarray) -> None:
        """The grasp has formed: take the reference frames the flow is measured against."""

    def read(self, record: object, frames: np.ndarray | None = None) -> TactileReading:
        """The frames of one attempt's contact window, tracked (``record``: a DescentRecord).

        ``frames``: indices of the window's frames to acquire (default: all of them)."""


class SimGelSlimPair:
    """Two simulated GelSlim sensors: render with contact_sim, track with marker_track.

    Each frame is tracked as it is rendered, while it is still in cache
    (``GelSlimSim.render_and_track``: the frames and the tracking of rendering the whole
    acquisition and then tracking it, bit for bit). ``keep_rgb`` says which frames' pixels a
    reading keeps: None (default) all, or the indices of the window's frames to keep (an empty
    tuple: none; the env keeps only what its observation needs); ``TactileReading.rgb_frames``
    says which they are. ``small_factor`` f > 0 also keeps them averaged over f x f blocks
    (``TactileReading.rgb_small``, the pixels of ``cv2.resize(..., INTER_AREA)``), and
    ``keep_full=False`` keeps only those. The ``rgb`` of a reading is a buffer that the next
    ``read`` overwrites (copy it to keep it). ``parallel`` (off by default) runs the two pads on
    their own threads.
    """

    n_pads = 2

    def __init__(
        self,
        config: object | None = None,
        seed: int = 0,
        tracker_config: object | None = None,
        parallel: bool = False,
        detector: BlockedDetector | None = None,
        keep_rgb: Sequence[int] | None = None,
        small_factor: int = 0,
        keep_full: bool = True,
    ) -> None:
        self.parallel = parallel
        self.config = config
        self.tracker_config = tracker_config
        self.detector = detector or BlockedDetector()
        self.keep_rgb = (
            None
            if keep_rgb is None
            else tuple(int_arg("keep_rgb", i, 0, 2**63 - 1) for i in keep_rgb)
        )
        self.small_factor = int_arg("small_factor", small_factor, 0, 2**31 - 1)
        self.keep_full = bool(keep_full)
        self.sim = GelSlimSim(config, seed=seed)
        self._object: str | None = None
        self._grasp: np.ndarray | None = None
        self._path: TrackingPath | None = None
        self._buf: np.ndarray | None = None  # reused kept frames (all 60 = 55 MB)
        self.reference_rgb: np.ndarray | None = None
        # (P, M, 2) true marker pixels of the reference frames (the grasp at rest): the truth
        # that a tracked displacement (measured against those frames) compares with
        self.reference_markers_truth: np.ndarray | None = None

    def reseed(self, seed: int, config: object | None = None) -> None:
        """Restart the sensor noise (and optionally swap the config) for reproducible resets."""
        if config is not None:
            self.config = config
        if config is not None and config != self.sim.config:
            self.sim = GelSlimSim(config, seed=seed)
        else:  # the same config: only the noise is new (the same frames, 20x cheaper)
            self.sim = self.sim.reseeded(seed)

    def start(self, object_name: str, grasp_pad_poses: np.ndarray) -> None:
        """The grasp has formed: render the reference frames of ``object_name`` at the pad poses
        ``grasp_pad_poses`` (P, 7) and detect their markers."""
        self._object = object_name
        self._grasp = np.ascontiguousarray(grasp_pad_poses, dtype=np.float64)
        acq = self.sim.render(object_name, self._grasp[None], self._grasp, parallel=self.parallel)
        self.reference_rgb = np.asarray(acq.rgb[0])
        markers = getattr(acq, "markers", None)
        self.reference_markers_truth = None if markers is None else np.asarray(markers[0])
        self._path = TrackingPath(self.reference_rgb, self.tracker_config)

    def read(self, record: object, frames: np.ndarray | None = None) -> TactileReading:
        """Render and track the frames of the DescentRecord ``record`` (only the window's
        ``frames`` if given); RuntimeError before ``start``."""
        if self._path is None or self._object is None:
            raise RuntimeError("start() must be called before read()")
        poses = np.asarray(record.pad_poses, dtype=np.float64)  # type: ignore[attr-defined]
        times = getattr(record, "frame_times", None)
        times = np.arange(len(poses)) / 60.0 if times is None else np.asarray(times, np.float64)
        window = np.arange(len(poses))  # the window's index of each frame read
        if frames is not None:
            window = window[np.asarray(frames)]
            poses = poses[np.asarray(frames)]
            times = times[np.asarray(frames)]
        poses = np.ascontiguousarray(poses)
        if self.keep_rgb is None:
            keep, rgb_frames = np.arange(len(poses)), None
        else:
            keep = np.flatnonzero(np.isin(window, self.keep_rgb))
            rgb_frames = keep
        path = self._path
        cores = [t.core for t in path.trackers]
        t_call = time.perf_counter()
        acq, tracks = self.sim.render_and_track(
            self._object,
            poses,
            self._grasp,
            cores,
            keep,
            out=self._buf,
            keep_full=self.keep_full,
            small_factor=self.small_factor,
            parallel=self.parallel,
        )
        self._buf = acq.rgb
        t0 = time.perf_counter()
        # the call's own overhead counts as rendering, its tracking (in the same loop) as tracking
        render_s = t0 - t_call - acq.meta["track_s"]
        results = path._tracking.track_results(tracks)
        reading = path.reading_of(
            path.summarise(results, self.detector),
            acq.rgb,
            times,
            self.detector,
            t0,
            slip_truth=np.asarray(acq.slip, dtype=bool),
            markers_truth=acq.markers,
            reference_markers=acq.reference_markers,
            render_s=render_s,
            rgb_frames=rgb_frames,
            rgb_small=acq.rgb_small,
        )
        reading.track_s += acq.meta["track_s"]
        return reading


class ReplaySensor:
    """Recorded frames through the same tracking path: the first frame is each sensor's reference.

    ``frames`` is (N, P, H, W, 3) uint8; each ``read`` returns the next ``frames_per_read`` frames
    after the reference (wrapping around), so a recording can drive the attempt loop.
    """

    def __init__(
        self,
        frames: np.ndarray,
        frames_per_read: int = 30,
        tracker_config: object | None = None,
        fps: float = 60.0,
        detector: BlockedDetector | None = None,
    ) -> None:
        f = np.asarray(frames)
        if f.ndim != 5 or f.shape[-1] != 3 or f.dtype != np.uint8 or f.shape[0] < 2:
            raise ValueError(
                f"frames: expected (N >= 2, P, H, W, 3) uint8, got {f.shape} {f.dtype}"
            )
        if not isinstance(fps, int | float | np.integer | np.floating) or not 0 < fps < np.inf:
            raise ValueError(f"fps: expected a finite number > 0, got {fps!r}")
        self.frames = f
        self.n_pads = int(f.shape[1])
        self.frames_per_read = int_arg("frames_per_read", frames_per_read, 1, 2**31 - 1)
        self.tracker_config = tracker_config
        self.fps = float(fps)
        self.detector = detector or BlockedDetector()
        self._path: TrackingPath | None = None
        self._pos = 1

    @classmethod
    def from_folders(cls, folders: Sequence[str | Path], frames_per_read: int = 30) -> ReplaySensor:
        """A replay of image folders, one per sensor (their images sorted by name)."""
        return cls(load_frame_folders(folders), frames_per_read)

    def start(self, object_name: str = "", grasp_pad_poses: np.ndarray | None = None) -> None:
        """Take the first recorded frames as the references and replay from the next one (the
        arguments are unused)."""
        self._path = TrackingPath(self.frames[0], self.tracker_config)
        self._pos = 1

    def read(self, record: object = None, frames: np.ndarray | None = None) -> TactileReading:
        """The next ``frames_per_read`` recorded frames (``record`` and ``frames`` are unused)."""
        if self._path is None:
            self.start()
        assert self._path is not None
        n = len(self.frames) - 1
        idx = 1 + (self._pos - 1 + np.arange(self.frames_per_read)) % n
        self._pos = int(idx[-1]) + 1 if idx[-1] < n else 1
        rgb = np.ascontiguousarray(self.frames[idx])
        times = np.arange(1, len(idx) + 1) / self.fps
        return self._path.reading(rgb, times, self.detector)
