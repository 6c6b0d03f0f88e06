"""Property tests of the native module under bad input.

Every function and class of ``tactinsert._native`` is called with one argument of a valid call
replaced by a drawn value (random shapes and dtypes, 0-size and 1-pixel arrays, huge declared
sizes through broadcasting, non-contiguous and reversed views, read-only and aliased outputs,
NaN/inf, negative and huge integers, objects of the wrong type). The outcome is a result or a
ValueError/TypeError whose message starts with the replaced argument's name; anything else
(a panic surfacing as RuntimeError or PanicException, another exception) fails the test. The
cases most likely to crash a process run once more in a subprocess.
"""

from __future__ import annotations

import functools
import subprocess
import sys
from collections.abc import Callable
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from tactinsert import _native

FUZZ = settings(
    max_examples=15,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

# A small synthetic sensor: 96 x 64 px frames, markers 12 px apart.
W, H, SPACING = 96, 64, 12.0
SYNTH = dict(width=W, height=H, spacing=SPACING, dot_radius=2.0, double_gap=None, noise=1.0)
# A small simulated sensor: 192 x 144 px (the default pad's 4:3, so the pixels stay square;
# the default shear step, 16 px, divides both sides).
SW, SH = 192, 144
SENSOR = {"image_width": SW, "image_height": SH}


@functools.cache
def lattice() -> np.ndarray:
    return np.asarray(_native.synth_lattice(W, H, SPACING))


@functools.cache
def reference() -> np.ndarray:
    return np.asarray(_native.synth_frame(lattice(), **SYNTH))


@functools.cache
def tracker() -> Any:
    return _native.MarkerTrackerCore.from_reference(reference())


@functools.cache
def frames() -> np.ndarray:
    return np.stack(
        [_native.synth_frame(lattice() + [0.5 * k, 0.3 * k], **SYNTH) for k in range(2)]
    )


@functools.cache
def renderer() -> Any:
    return _native.GelSlimRenderer(SENSOR, 0)


@functools.cache
def sim_tracker() -> Any:
    out = np.empty((SH, SW, 3), np.uint8)
    renderer().reference_frame(0, out)
    return _native.MarkerTrackerCore.from_reference(out)


def variants(good: np.ndarray) -> list[Any]:
    """Wrong versions of a valid array: other dtypes and ndims, 0-size, 1-pixel, strided,
    reversed, read-only, a huge broadcast view, NaN/inf, not an array."""
    strided = np.repeat(good, 2, axis=-1)[..., ::2]
    read_only = good.copy()
    read_only.setflags(write=False)
    out: list[Any] = [
        good.astype(np.float64),
        good.astype(np.int64),
        good.astype(bool),
        good.astype(object),
        good.astype(np.float64).clip(-6e4, 6e4).astype(np.float16),
        good[0],
        good[None],
        good[:0],
        good[..., :0],
        good[..., :1, :1] if good.ndim >= 2 else good[:1],
        strided,
        good[..., ::-1],
        read_only,
        np.broadcast_to(good.reshape(-1)[:1], (2**40,) + good.shape[1:]),
        None,
        "array",
        3,
    ]
    if good.dtype.kind == "f":
        for bad in (np.nan, np.inf, -np.inf, 1e300):
            v = good.copy()
            with np.errstate(over="ignore"):  # 1e300 is inf in float32
                v.reshape(-1)[0] = bad
            out.append(v)
    return out


def arrays_for(good: np.ndarray) -> st.SearchStrategy[Any]:
    """The variants of ``good`` and random arrays of random small shapes and dtypes."""
    random = hnp.arrays(
        dtype=st.sampled_from([np.uint8, np.float64, np.float32, np.int64, np.bool_, np.float16]),
        shape=hnp.array_shapes(min_dims=0, max_dims=5, min_side=0, max_side=5),
    )
    bad = variants(good)
    return st.one_of(st.integers(0, len(bad) - 1).map(bad.__getitem__), random)


def ints(lo: int, hi: int) -> st.SearchStrategy[Any]:
    """Integers in and far out of ``[lo, hi]``, and values that are no integer at all."""
    return st.one_of(
        st.integers(lo, hi),
        st.integers(-(2**70), 2**70),
        st.sampled_from([-1, 2**63, 2**64, -(2**63), 10**40]),
        st.integers(-(2**63), 2**63 - 1).map(np.int64),
        st.floats(allow_nan=True, allow_infinity=True),
        st.sampled_from([None, "1", [1], 1.0]),
    )


def floats() -> st.SearchStrategy[Any]:
    """Any float (NaN, inf, huge), big integers and non-numbers."""
    return st.one_of(
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-(2**70), 2**70),
        st.sampled_from([None, "1.0", [1.0], 1e308, -1e-308]),
    )


def others() -> st.SearchStrategy[Any]:
    """Values of the wrong kind for names, flags, trackers, states and configs."""
    return st.sampled_from([None, 0, 1.5, "cuboid", b"x", [], [None], {}, object(), np.zeros(3)])


def configs(keys: list[str]) -> st.SearchStrategy[Any]:
    """Config dicts with one key set to a drawn value (ints, floats, others), an unknown key,
    or no dict at all."""
    value = st.one_of(ints(0, 8), floats(), others(), st.tuples(floats(), floats()))
    one = st.builds(lambda k, v: {k: v}, st.sampled_from([*keys, "no_such_key"]), value)
    return st.one_of(one, others(), st.just({1: 2}))


def assert_named(fn: Callable[..., Any], kwargs: dict[str, Any], *names: str) -> Any:
    """Calls ``fn(**kwargs)``: returns its result, or checks that the ValueError/TypeError it
    raises starts with one of ``names`` (the replaced argument)."""
    try:
        return fn(**kwargs)
    except (ValueError, TypeError) as e:
        msg = str(e)
        assert msg.startswith(names), f"{names}: {msg!r}"
        return None


def replace_one(valid: dict[str, Any], strategies: dict[str, st.SearchStrategy[Any]]):
    """A strategy of (name, kwargs): ``valid`` with the argument ``name`` redrawn."""
    return st.sampled_from(sorted(strategies)).flatmap(
        lambda name: strategies[name].map(lambda v: (name, {**valid, name: v}))
    )


# --- marker_track ------------------------------------------------------------------------


@FUZZ
@given(
    case=st.one_of(
        st.tuples(st.just("frame"), arrays_for(reference())),
        st.tuples(st.just("config"), configs(["min_area", "spacing", "flow_grid", "double_dots"])),
    )
)
def test_from_reference_and_detect_markers(case) -> None:
    name, value = case
    kwargs = {"frame": reference(), "config": None, name: value}
    # A valid config may find too few markers in the frame: an error about the frame.
    for fn in (_native.MarkerTrackerCore.from_reference, _native.detect_markers):
        assert_named(fn, kwargs, name, "frame")


@FUZZ
@given(value=arrays_for(frames()))
def test_track_and_track_chunk(value) -> None:
    t = tracker()
    got = assert_named(t.track, {"frames": value}, "frames")
    if got is not None:
        assert got["positions"].shape == (len(value), t.n_markers, 2)
    assert_named(t.track_chunk, {"frames": value, "state": _native.TrackStateCore(t)}, "frames")


@FUZZ
@given(state=others())
def test_track_chunk_and_track_state_check_their_objects(state) -> None:
    t = tracker()
    assert_named(t.track_chunk, {"frames": frames(), "state": state}, "state")
    assert_named(_native.TrackStateCore, {"tracker": state}, "tracker")


def test_a_single_frame_is_not_a_sequence() -> None:
    t = tracker()
    for fn in (t.track, lambda frames: t.track_chunk(frames, _native.TrackStateCore(t))):
        try:
            fn(frames=reference())
        except ValueError as e:
            assert str(e).startswith(
                f"frames: expected (N, H, W, 3) or (N, H, W) uint8, got a "
                f"single frame of shape ({H}, {W}, 3)"
            ), str(e)
        else:
            raise AssertionError("a single frame was tracked as a sequence")


@FUZZ
@given(
    case=st.one_of(
        st.tuples(st.just("frames"), arrays_for(frames()[:, None])),
        st.tuples(st.just("trackers"), st.one_of(others(), st.just([tracker()] * 2))),
    )
)
def test_track_acquisition(case) -> None:
    name, value = case
    kwargs = {"frames": frames()[:, None], "trackers": [tracker()], name: value}
    assert_named(_native.track_acquisition, kwargs, name)


SYNTH_ARGS = {
    "width": ints(16, 4096),
    "height": ints(16, 4096),
    "spacing": floats(),
    "dot_radius": floats(),
    "double_gap": floats(),
    "noise": floats(),
    "colored": others(),
    "seed": ints(0, 2**64 - 1),
}


@FUZZ
@given(
    case=st.one_of(
        replace_one(
            {"positions": lattice(), **SYNTH}, {"positions": arrays_for(lattice()), **SYNTH_ARGS}
        ),
    )
)
def test_synth_frame(case) -> None:
    name, kwargs = case
    got = assert_named(_native.synth_frame, kwargs, name)
    if got is not None:
        assert got.shape == (kwargs["height"], kwargs["width"], 3) and got.dtype == np.uint8


@FUZZ
@given(
    case=replace_one(
        {"width": W, "height": H, "spacing": SPACING},
        {k: SYNTH_ARGS[k] for k in ("width", "height", "spacing")},
    )
)
def test_synth_lattice(case) -> None:
    name, kwargs = case
    got = assert_named(_native.synth_lattice, kwargs, name)
    if got is not None:
        assert got.ndim == 2 and got.shape[1] == 2


# --- contact_sim -------------------------------------------------------------------------


@FUZZ
@given(
    case=replace_one(
        {"name": "cuboid", "offset": 0.0, "n": 64},
        {"name": others(), "offset": floats(), "n": ints(8, 100_000)},
    ),
    segments=ints(8, 4096),
)
def test_object_footprint_and_mesh(case, segments) -> None:
    name, kwargs = case
    assert_named(_native.object_footprint, kwargs, name)
    assert_named(_native.object_mesh, {"name": "cuboid", "segments": segments}, "segments")
    assert_named(_native.object_mesh, {"name": kwargs["name"]}, "name")


@FUZZ
@given(
    case=st.one_of(
        st.tuples(st.just("seed"), ints(0, 2**64 - 1)),
        st.tuples(
            st.just("config"),
            configs(["image_width", "grid_step", "light_gains", "marker_style", "friction"]),
        ),
    ),
    key=ints(0, 2**64 - 1),
)
def test_renderer_construction_and_seeds(case, key) -> None:
    name, value = case
    kwargs = {"config": SENSOR, "seed": 0, name: value}
    assert_named(_native.GelSlimRenderer, kwargs, name)
    assert_named(renderer().reseeded, {"seed": key}, "seed")
    out = np.empty((SH, SW, 3), np.uint8)
    assert_named(renderer().reference_frame, {"frame_key": key, "out": out}, "frame_key")


@FUZZ
@given(out=arrays_for(np.zeros((SH, SW, 3), np.uint8)))
def test_reference_frame_out(out) -> None:
    assert_named(renderer().reference_frame, {"frame_key": 0, "out": out}, "out")


def render_args(f: int = 1, p: int = 1) -> dict[str, Any]:
    r = renderer()
    (h, w), (gh, gw), (sh, sw) = r.image_size, r.grid_shape, r.shear_grid_shape
    pose = np.array([0.0, 0.0, 0.0005, 1.0, 0.0, 0.0, 0.0])
    return {
        "object": "cuboid",
        "poses": np.tile(pose, (f, p, 1)),
        "grasp_poses": np.tile(pose, (p, 1)),
        "key_base": 0,
        "rgb_out": np.zeros((f, p, h, w, 3), np.uint8),
        "markers_out": np.zeros((f, p, r.n_markers, 2), np.float32),
        "stats_out": np.zeros((f, p, 8), np.float64),
        "depth_out": np.zeros((f, p, gh, gw), np.float32),
        "mask_out": np.zeros((f, p, gh, gw), np.uint8),
        "shear_out": np.zeros((f, p, sh, sw, 2), np.float32),
        "parallel": False,
    }


@functools.cache
def render_strategies() -> dict[str, st.SearchStrategy[Any]]:
    good = render_args()
    s = {k: arrays_for(v) for k, v in good.items() if isinstance(v, np.ndarray)}
    s.update(object=others(), key_base=ints(0, 2**64 - 1), parallel=others())
    return s


@FUZZ
@given(data=st.data())
def test_render(data) -> None:
    name, kwargs = data.draw(replace_one(render_args(), render_strategies()))
    assert_named(renderer().render, kwargs, name)


def aliased_outputs() -> list[tuple[dict[str, Any], tuple[str, ...]]]:
    """Render arguments whose outputs share memory, with the names the error may name."""
    cases = []
    kw = render_args()
    buf = np.zeros(max(kw["depth_out"].size, kw["markers_out"].size), np.float32)
    kw["markers_out"] = buf[: kw["markers_out"].size].reshape(kw["markers_out"].shape)
    kw["depth_out"] = buf[: kw["depth_out"].size].reshape(kw["depth_out"].shape)
    cases.append((kw, ("markers_out", "depth_out")))
    kw = render_args()
    kw["shear_out"] = (
        kw["depth_out"].reshape(-1)[: kw["shear_out"].size].reshape(kw["shear_out"].shape)
    )
    cases.append((kw, ("depth_out", "shear_out")))
    kw = render_args()
    kw["mask_out"] = kw["rgb_out"].reshape(-1)[: kw["mask_out"].size].reshape(kw["mask_out"].shape)
    cases.append((kw, ("rgb_out", "mask_out")))
    return cases


def test_render_rejects_outputs_sharing_memory() -> None:
    for kw, names in aliased_outputs():
        try:
            renderer().render(**kw)
        except ValueError as e:
            assert str(e).startswith(names) and "share no memory" in str(e), str(e)
        else:
            raise AssertionError(f"{names}: aliased outputs accepted")


# --- tactile_pipeline ------------------------------------------------------------------------


def pipeline_args(f: int = 2, p: int = 1) -> dict[str, Any]:
    kw = render_args(f, p)
    for k in ("depth_out", "mask_out", "shear_out"):
        del kw[k]
    r = renderer()
    h, w = r.image_size
    return {
        **kw,
        "renderer": r,
        "trackers": [sim_tracker()] * p,
        "keep": np.arange(f, dtype=np.int64),
        "rgb_out": np.zeros((f, p, h, w, 3), np.uint8),
        "small_out": np.zeros((f, p, h // 4, w // 4, 3), np.uint8),
        "small_factor": 4,
    }


@functools.cache
def pipeline_strategies() -> dict[str, st.SearchStrategy[Any]]:
    good = pipeline_args()
    s = {k: arrays_for(v) for k, v in good.items() if isinstance(v, np.ndarray)}
    s.update(
        renderer=others(),
        object=others(),
        key_base=ints(0, 2**64 - 1),
        trackers=st.one_of(others(), st.just([sim_tracker()] * 2), st.just([tracker()])),
        parallel=others(),
        small_factor=ints(0, 8),
    )
    s["keep"] = st.one_of(
        s["keep"], hnp.arrays(np.int64, st.integers(0, 4), elements=st.integers(-3, 3))
    )
    return s


@FUZZ
@given(data=st.data())
def test_render_and_track(data) -> None:
    name, kwargs = data.draw(replace_one(pipeline_args(), pipeline_strategies()))
    # Another small_factor that divides the frame no longer fits small_out, another keep no
    # longer fits rgb_out and small_out: the output may be named.
    also = {"small_factor": ("small_out",), "keep": ("rgb_out", "small_out")}.get(name, ())
    got = assert_named(_native.render_and_track, kwargs, name, *also)
    if got is not None:
        tracks, render_s, track_s = got
        assert len(tracks) == 1 and render_s >= 0 and track_s >= 0


# --- the process survives ----------------------------------------------------------------

CRASH_PRONE = """
import numpy as np
from tactinsert import _native

lat = np.asarray(_native.synth_lattice(96, 64, 12.0))
kw = dict(width=96, height=64, spacing=12.0, dot_radius=2.0, double_gap=None, noise=1.0)
ref = _native.synth_frame(lat, **kw)
tr = _native.MarkerTrackerCore.from_reference(ref)
frames = np.stack([ref, ref])
cases = [
    (tr.track, (np.broadcast_to(ref, (2**40, 64, 96, 3)),), {}),
    (tr.track, (frames[:, ::-1, ::-1],), {}),
    (_native.track_acquisition, (np.broadcast_to(ref, (2**30, 1, 64, 96, 3)), [tr]), {}),
    (_native.synth_frame, (np.full((3, 2), 1e300),), {}),
    (_native.synth_frame, (lat,), {"seed": 2**64}),
    (_native.synth_frame, (lat,), {"dot_radius": 1e30}),
]
r = _native.GelSlimRenderer({"image_width": 192, "image_height": 144}, 0)
out = np.zeros((144, 192, 3), np.uint8)
cases += [
    (r.reference_frame, (0, out[::-1]), {}),
    (r.reference_frame, (0, np.broadcast_to(out[:1, :1], out.shape)), {}),
]
for fn, args, kwargs in cases:
    try:
        fn(*args, **kwargs)
    except (ValueError, TypeError):
        pass
print("survived")
"""


def test_crash_prone_inputs_leave_the_process_alive() -> None:
    done = subprocess.run(
        [sys.executable, "-c", CRASH_PRONE], capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0 and done.stdout.strip() == "survived", done.stderr[-2000:]


# --- the Python wrappers check what they add ----------------------------------------------


def test_python_wrappers_name_their_arguments() -> None:
    import pytest

    from tactinsert.tactile.sensor_model import GelSlimSim, SensorConfig
    from tactinsert.tactile.sensors import ReplaySensor, SimGelSlimPair
    from tactinsert.tactile.tracking import MarkerTracker, track_acquisition

    cases: list[tuple[Callable[[], Any], type[Exception], str]] = [
        (lambda: GelSlimSim(seed=-1), ValueError, "seed: expected an integer in"),
        (lambda: GelSlimSim(seed=1.5), TypeError, "seed: expected an integer in"),
        (lambda: MarkerTracker.from_reference(reference(), {}), TypeError, "config: expected"),
        (lambda: track_acquisition(frames()[:, None], [tracker()]), TypeError, "trackers: item 0"),
        (lambda: MarkerTracker(tracker(), None).track(reference()), ValueError, "frames: expected"),
        (lambda: SimGelSlimPair(keep_rgb=[1.5]), TypeError, "keep_rgb: expected an integer"),
        (lambda: SimGelSlimPair(small_factor=-2), ValueError, "small_factor: expected"),
        (lambda: ReplaySensor(frames()[:, None], fps=0), ValueError, "fps: expected"),
        (lambda: ReplaySensor(frames()[:, None], 0), ValueError, "frames_per_read: expected"),
    ]
    sim = GelSlimSim(SensorConfig(image_size=(SH, SW)))
    pose = np.array([0.0, 0.0, 0.0005, 1.0, 0.0, 0.0, 0.0])
    poses, grasp = np.tile(pose, (2, 1, 1)), np.tile(pose, (1, 1))
    core = MarkerTracker(sim_tracker(), None).core
    cases += [
        (lambda: sim.reference_frame(-1), ValueError, "key: expected an integer"),
        (lambda: sim.render("cuboid", poses, grasp, noise_key=2**64), ValueError, "noise_key"),
        (lambda: sim.render("cuboid", "poses", grasp), TypeError, "poses: expected"),
        (lambda: sim.render_and_track("cuboid", poses, grasp, [core], [0.5]), TypeError, "keep"),
        (
            lambda: sim.render_and_track("cuboid", poses, grasp, [core], [0], small_factor=-1),
            ValueError,
            "small_factor: expected",
        ),
    ]
    for call, exc, start in cases:
        with pytest.raises(exc) as info:
            call()
        assert str(info.value).startswith(start), str(info.value)
