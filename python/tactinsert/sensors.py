"""The tactile sensor pair behind a small interface: simulated GelSlims and a replay of frames.

Whatever produces the images (the simulator, recorded files, real cameras), they go through one
path: ``TrackingPath`` tracks each sensor's frames against its reference frame with
``tactinsert.tracking`` and returns the dense marker flow and the slip/contact detector's
decisions. ``SimGelSlimPair`` renders the frames with ``tactinsert.sensor_model.GelSlimSim`` from
the object's pose in each pad frame (``tactinsert.robot.DescentRecord``); ``ReplaySensor`` feeds
recorded frames (a folder of images per sensor) through the same path.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


@dataclass
class TactileReading:
    """One attempt seen by the tactile sensors (F frames, P sensors)."""

    rgb: np.ndarray  # (F, P, H, W, 3) uint8
    flow: np.ndarray  # (F, P, gh, gw, 2) float32, marker flow in pixels vs the reference frame
    contact: np.ndarray  # (F, P) bool, the detector's contact decision
    slip: np.ndarray  # (F, P) bool, the detector's slip decision
    slip_truth: np.ndarray | None = None  # (F, P) bool, the simulator's gel slip (sim only)
    markers_truth: np.ndarray | None = None  # (F, P, M, 2) true marker pixels (sim only)
    reference_markers: np.ndarray | None = None  # (M, 2) their rest positions (sim only)
    render_s: float = 0.0
    track_s: float = 0.0

    @property
    def slipped(self) -> bool:
        """The detector saw slip on any sensor in any frame: the attempt was blocked."""
        return bool(np.asarray(self.slip).any())


class TrackingPath:
    """Marker tracking of a sensor pair against per-sensor reference frames."""

    def __init__(self, references: np.ndarray, config: object | None = None) -> None:
        from tactinsert import tracking

        refs = np.asarray(references)
        if refs.ndim != 4 or refs.shape[-1] != 3 or refs.dtype != np.uint8:
            raise ValueError(
                f"references: expected (P, H, W, 3) uint8, got {refs.shape} {refs.dtype}"
            )
        self._tracking = tracking
        self.trackers = [
            tracking.MarkerTracker.from_reference(np.ascontiguousarray(r), config) for r in refs
        ]

    def track(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(flow (F, P, gh, gw, 2), contact (F, P), slip (F, P))`` of frames (F, P, H, W, 3)."""
        frames = np.ascontiguousarray(rgb)
        if frames.ndim != 5 or frames.shape[1] != len(self.trackers):
            raise ValueError(
                f"rgb: expected (F, {len(self.trackers)}, H, W, 3), got {frames.shape}"
            )
        results = self._tracking.track_acquisition(frames, self.trackers)
        flow = np.stack([np.asarray(r.flow, dtype=np.float32) for r in results], axis=1)
        contact = np.stack([np.asarray(r.contact, dtype=bool) for r in results], axis=1)
        slip = np.stack([np.asarray(r.slip, dtype=bool) for r in results], axis=1)
        return flow, contact, slip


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

    The ``rgb`` of a reading is a buffer that the next ``read`` overwrites (copy it to keep it).
    ``parallel`` is off by default: GelSlimSim's parallel render is not bit-reproducible at the
    time of writing (a frame's pixels depend on which frame its worker rendered before), and the
    env's seeded resets must be exact (Gymnasium's check_env tests that).
    """

    n_pads = 2

    def __init__(
        self,
        config: object | None = None,
        seed: int = 0,
        tracker_config: object | None = None,
        parallel: bool = False,
    ) -> None:
        from tactinsert.sensor_model import GelSlimSim

        self.parallel = parallel
        self.config = config
        self.tracker_config = tracker_config
        self.sim = GelSlimSim(config, seed=seed)
        self._object: str | None = None
        self._grasp: np.ndarray | None = None
        self._path: TrackingPath | None = None
        self._buf: np.ndarray | None = None  # reused output of render (60 frames = 55 MB)
        self.reference_rgb: np.ndarray | None = None

    def reseed(self, seed: int, config: object | None = None) -> None:
        """Restart the sensor noise (and optionally swap the config) for reproducible resets."""
        from tactinsert.sensor_model import GelSlimSim

        if config is not None:
            self.config = config
        self.sim = GelSlimSim(self.config, seed=seed)

    def start(self, object_name: str, grasp_pad_poses: np.ndarray) -> None:
        self._object = object_name
        self._grasp = np.ascontiguousarray(grasp_pad_poses, dtype=np.float64)
        acq = self.sim.render(object_name, self._grasp[None], self._grasp, parallel=self.parallel)
        self.reference_rgb = np.asarray(acq.rgb[0])
        self._path = TrackingPath(self.reference_rgb, self.tracker_config)

    def read(self, record: object, frames: np.ndarray | None = None) -> TactileReading:
        if self._path is None or self._object is None:
            raise RuntimeError("start() must be called before read()")
        poses = np.asarray(record.pad_poses, dtype=np.float64)  # type: ignore[attr-defined]
        if frames is not None:
            poses = poses[np.asarray(frames)]
        poses = np.ascontiguousarray(poses)
        f, p = poses.shape[:2]
        h, w = self.sim.image_size
        if self._buf is None or self._buf.shape != (f, p, h, w, 3):
            self._buf = np.empty((f, p, h, w, 3), np.uint8)
        t0 = time.perf_counter()
        acq = self.sim.render(
            self._object, poses, self._grasp, out=self._buf, parallel=self.parallel
        )
        t1 = time.perf_counter()
        rgb = np.asarray(acq.rgb)
        flow, contact, slip = self._path.track(rgb)
        t2 = time.perf_counter()
        truth = getattr(acq, "slip", None)
        return TactileReading(
            rgb=rgb,
            flow=flow,
            contact=contact,
            slip=slip,
            slip_truth=None if truth is None else np.asarray(truth, dtype=bool),
            markers_truth=getattr(acq, "markers", None),
            reference_markers=getattr(acq, "reference_markers", None),
            render_s=t1 - t0,
            track_s=t2 - t1,
        )


def _read_image(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"could not read image {path}")
    return np.ascontiguousarray(img[:, :, ::-1])  # BGR -> RGB


def load_frame_folders(folders: Sequence[str | Path]) -> np.ndarray:
    """Images of each folder (one folder per sensor, sorted by name) as (F, P, H, W, 3) uint8."""
    per_sensor = []
    for folder in folders:
        files = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise FileNotFoundError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {folder}")
        per_sensor.append(np.stack([_read_image(p) for p in files]))
    n = min(len(s) for s in per_sensor)
    return np.stack([s[:n] for s in per_sensor], axis=1)


class ReplaySensor:
    """Recorded frames through the same tracking path: the first frame is each sensor's reference.

    ``frames`` is (N, P, H, W, 3) uint8; each ``read`` returns the next ``frames_per_read`` frames
    after the reference (wrapping around), so a recorded session can drive the attempt loop.
    """

    def __init__(
        self, frames: np.ndarray, frames_per_read: int = 30, tracker_config: object | None = None
    ) -> None:
        f = np.asarray(frames)
        if f.ndim != 5 or f.shape[-1] != 3 or f.dtype != np.uint8 or f.shape[0] < 2:
            raise ValueError(
                f"frames: expected (N >= 2, P, H, W, 3) uint8, got {f.shape} {f.dtype}"
            )
        self.frames = f
        self.n_pads = int(f.shape[1])
        self.frames_per_read = int(frames_per_read)
        self.tracker_config = tracker_config
        self._path: TrackingPath | None = None
        self._pos = 1

    @classmethod
    def from_folders(cls, folders: Sequence[str | Path], frames_per_read: int = 30) -> ReplaySensor:
        return cls(load_frame_folders(folders), frames_per_read)

    def start(self, object_name: str = "", grasp_pad_poses: np.ndarray | None = None) -> None:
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
        t0 = time.perf_counter()
        flow, contact, slip = self._path.track(rgb)
        return TactileReading(
            rgb=rgb, flow=flow, contact=contact, slip=slip, track_s=time.perf_counter() - t0
        )
