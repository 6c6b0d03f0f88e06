//! Bindings of `marker_track`: conversion and validation only.
//!
//! Above 500 lines: one function's argument checks stand beside its conversion, for every
//! function of the crate's Python surface (the grid estimate's in `grid`).

mod grid;

use marker_track::synth::SynthConfig;
use marker_track::{Frame, TrackOutput, TrackState, Tracker, TrackerConfig};
use numpy::{
    IntoPyArray, PyArrayDescrMethods, PyArrayDyn, PyArrayMethods, PyReadonlyArrayDyn,
    PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::PyDict;

use crate::validate;

/// Checks that `obj` is a C-contiguous uint8 array with one of the allowed ndims, no empty axis,
/// and returns it.
fn u8_array<'py>(
    name: &str,
    obj: &Bound<'py, PyAny>,
    allowed: &[usize],
    what: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, u8>> {
    let py = obj.py();
    let arr = obj.cast::<PyUntypedArray>().map_err(|_| {
        PyTypeError::new_err(format!(
            "{name}: expected a numpy.ndarray of dtype uint8 shaped {what}, got {}",
            validate::describe(obj)
        ))
    })?;
    if !arr.dtype().is_equiv_to(&numpy::dtype::<u8>(py)) {
        return Err(PyTypeError::new_err(format!(
            "{name}: expected dtype uint8 shaped {what}, got {}",
            validate::describe(obj)
        )));
    }
    validate::ndim_in(name, arr.ndim(), allowed)?;
    if arr.shape().contains(&0) {
        return Err(PyValueError::new_err(format!(
            "{name}: expected a non-empty array shaped {what}, got shape {:?}",
            arr.shape()
        )));
    }
    validate::elements_at_most(name, arr.shape())?;
    if !arr.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "{name}: expected a C-contiguous array (use numpy.ascontiguousarray), got strides \
             {:?}",
            arr.strides()
        )));
    }
    let ro: PyReadonlyArrayDyn<'py, u8> = obj
        .cast::<PyArrayDyn<u8>>()
        .map_err(|_| PyTypeError::new_err(format!("{name}: expected dtype uint8")))?
        .try_readonly()
        .map_err(|e| validate::borrow_error(name, e))?;
    Ok(ro)
}

/// Splits the trailing image axes of `shape` into (height, width, channels), given the number of
/// leading (sequence) axes; the channel axis is optional (grayscale).
fn image_dims(name: &str, shape: &[usize], lead: usize) -> PyResult<(usize, usize, usize)> {
    let img = &shape[lead..];
    let (h, w, c) = match img.len() {
        2 => (img[0], img[1], 1),
        3 => (img[0], img[1], img[2]),
        n => {
            return Err(PyValueError::new_err(format!(
                "{name}: expected 2 or 3 image dimensions after {lead} leading ones, got {n}"
            )))
        }
    };
    if c != 3 && c != 1 {
        return Err(PyValueError::new_err(format!(
            "{name}: expected 3 colour channels (RGB) or none (grayscale), got {c} channels in \
             shape {shape:?}"
        )));
    }
    if h < marker_track::frame::MIN_SIDE || w < marker_track::frame::MIN_SIDE {
        return Err(PyValueError::new_err(format!(
            "{name}: frames of {w}x{h} pixels are too small, each side must be at least {}",
            marker_track::frame::MIN_SIDE
        )));
    }
    if h > marker_track::frame::MAX_SIDE || w > marker_track::frame::MAX_SIDE {
        return Err(PyValueError::new_err(format!(
            "{name}: frames of {w}x{h} pixels are too large, each side must be at most {}",
            marker_track::frame::MAX_SIDE
        )));
    }
    Ok((h, w, c))
}

fn get_f32(name: &str, v: &Bound<'_, PyAny>) -> PyResult<f32> {
    let Ok(x) = v.extract::<validate::Arg<f64>>();
    let lim = f32::MAX as f64;
    Ok(validate::float_in(&format!("config.{name}"), x, -lim, lim)? as f32)
}

fn get_usize(name: &str, v: &Bound<'_, PyAny>) -> PyResult<usize> {
    let Ok(x) = v.extract::<validate::Int>();
    validate::usize_in(&format!("config.{name}"), x, 0, u32::MAX as usize)
}

const CONFIG_KEYS: &[&str] = &[
    "dark_threshold",
    "min_area",
    "background_block",
    "spacing",
    "marker_half_size",
    "double_dots",
    "search_margin",
    "lost_mass_fraction",
    "max_neighbor_deviation",
    "max_iterations",
    "flow_grid",
    "flow_neighbors",
    "contact_threshold_px",
    "active_threshold_px",
    "slip_residual_px",
    "slip_count",
    "slip_since_first",
    "recover_jumps",
    "edge_markers",
];

/// Builds a `TrackerConfig` from a dict of its fields (missing keys keep their defaults).
fn tracker_config(config: Option<validate::Arg<Bound<'_, PyDict>>>) -> PyResult<TrackerConfig> {
    let mut c = TrackerConfig::default();
    let Some(d) = config else { return Ok(c) };
    let d = d.get("config", "a dict of TrackerConfig fields or None")?;
    for (k, v) in d.iter() {
        let key: String = k.extract().map_err(|_| {
            PyTypeError::new_err(format!(
                "config: keys must be strings, got {}",
                validate::describe(&k)
            ))
        })?;
        let none = v.is_none();
        match key.as_str() {
            "dark_threshold" => c.dark_threshold = get_f32(&key, &v)?,
            "min_area" => c.min_area = get_usize(&key, &v)?,
            "background_block" => c.background_block = get_usize(&key, &v)?,
            "spacing" => c.spacing = if none { None } else { Some(get_f32(&key, &v)?) },
            "marker_half_size" => {
                c.marker_half_size = if none {
                    None
                } else {
                    let (a, b): (Bound<'_, PyAny>, Bound<'_, PyAny>) =
                        v.extract().map_err(|_| {
                            PyTypeError::new_err(format!(
                                "config.marker_half_size: expected (hx, hy) or None, got {}",
                                validate::describe(&v)
                            ))
                        })?;
                    Some((
                        get_f32("marker_half_size[0]", &a)?,
                        get_f32("marker_half_size[1]", &b)?,
                    ))
                }
            }
            "double_dots" => {
                c.double_dots = if none {
                    None
                } else {
                    let Ok(b) = v.extract::<validate::Arg<bool>>();
                    Some(b.get("config.double_dots", "True, False or None")?)
                }
            }
            "search_margin" => c.search_margin = if none { None } else { Some(get_f32(&key, &v)?) },
            "lost_mass_fraction" => c.lost_mass_fraction = get_f32(&key, &v)?,
            "max_neighbor_deviation" => c.max_neighbor_deviation = get_f32(&key, &v)?,
            "max_iterations" => c.max_iterations = get_usize(&key, &v)?,
            "flow_grid" => {
                let (r, k): (Bound<'_, PyAny>, Bound<'_, PyAny>) = v.extract().map_err(|_| {
                    PyTypeError::new_err(format!(
                        "config.flow_grid: expected (rows, cols) of integers, got {}",
                        validate::describe(&v)
                    ))
                })?;
                c.flow_grid = (
                    get_usize("flow_grid[0]", &r)?,
                    get_usize("flow_grid[1]", &k)?,
                )
            }
            "flow_neighbors" => c.flow_neighbors = get_usize(&key, &v)?,
            "contact_threshold_px" => c.contact_threshold_px = get_f32(&key, &v)?,
            "active_threshold_px" => c.active_threshold_px = get_f32(&key, &v)?,
            "slip_residual_px" => c.slip_residual_px = get_f32(&key, &v)?,
            "slip_count" => c.slip_count = get_usize(&key, &v)?,
            "slip_since_first" => {
                let Ok(b) = v.extract::<validate::Arg<bool>>();
                c.slip_since_first = b.get("config.slip_since_first", "True or False")?
            }
            "recover_jumps" => {
                let Ok(b) = v.extract::<validate::Arg<bool>>();
                c.recover_jumps = b.get("config.recover_jumps", "True or False")?
            }
            "edge_markers" => {
                let Ok(b) = v.extract::<validate::Arg<bool>>();
                c.edge_markers = b.get("config.edge_markers", "True or False")?
            }
            _ => {
                return Err(PyValueError::new_err(format!(
                    "config: unknown key {key:?}; valid keys: {}",
                    CONFIG_KEYS.join(", ")
                )))
            }
        }
    }
    c.validate()
        .map_err(|e| PyValueError::new_err(format!("config: {e}")))?;
    Ok(c)
}

fn arr<'py, T: numpy::Element>(
    py: Python<'py>,
    v: Vec<T>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    v.into_pyarray(py).reshape(shape.to_vec())
}

pub(crate) fn output_dict<'py>(py: Python<'py>, o: TrackOutput) -> PyResult<Bound<'py, PyDict>> {
    let (f, m) = (o.n_frames, o.n_markers);
    let (gh, gw) = o.flow_grid;
    let d = PyDict::new(py);
    d.set_item("positions", arr(py, o.positions, &[f, m, 2])?)?;
    d.set_item("tracked", arr(py, o.tracked, &[f, m])?)?;
    d.set_item("truncated", arr(py, o.truncated, &[f, m])?)?;
    d.set_item("displacement", arr(py, o.displacement, &[f, m, 2])?)?;
    d.set_item("flow", arr(py, o.flow, &[f, gh, gw, 2])?)?;
    d.set_item("contact", arr(py, o.contact, &[f])?)?;
    d.set_item("slip", arr(py, o.slip, &[f])?)?;
    let dev: Vec<i64> = o.deviating.iter().map(|&x| x as i64).collect();
    d.set_item("deviating", arr(py, dev, &[f])?)?;
    d.set_item("residual", arr(py, o.residual, &[f, m])?)?;
    d.set_item("stick", arr(py, o.stick, &[f, m])?)?;
    d.set_item("rotation_deg", arr(py, o.rotation_deg, &[f])?)?;
    d.set_item("mean_shift", arr(py, o.mean_shift, &[f, 2])?)?;
    d.set_item("divergence", arr(py, o.divergence, &[f])?)?;
    Ok(d)
}

/// A marker tracker built from a reference (no-contact) frame.
#[pyclass(name = "MarkerTrackerCore", module = "tactinsert._native", frozen)]
pub(crate) struct PyTracker {
    pub(crate) inner: Tracker,
    channels: usize,
}

impl PyTracker {
    /// Checks a frame sequence `frames` ((F, H, W, 3) or (F, H, W) uint8, frames of the
    /// reference's size); returns it with its number of frames and of channels.
    fn sequence<'py>(
        &self,
        frames: &Bound<'py, PyAny>,
    ) -> PyResult<(PyReadonlyArrayDyn<'py, u8>, usize, usize)> {
        let (th, tw) = (self.inner.height(), self.inner.width());
        single_frame_error(frames, th, tw)?;
        let a = u8_array("frames", frames, &[3, 4], "(F, H, W, 3) or (F, H, W)")?;
        let shape = a.shape().to_vec();
        let (h, w, c) = image_dims("frames", &shape, 1)?;
        if (h, w) != (th, tw) {
            return Err(PyValueError::new_err(format!(
                "frames: expected frames of {th}x{tw} (H x W) like the reference frame, got shape \
                 {shape:?}"
            )));
        }
        output_size_ok("frames", shape[0], 1, &self.inner)?;
        Ok((a, shape[0], c))
    }
}

/// The ValueError of a single frame (H, W, 3) or (H, W) passed where a sequence is expected:
/// a sequence of one frame is `frame[None]`.
fn single_frame_error(frames: &Bound<'_, PyAny>, th: usize, tw: usize) -> PyResult<()> {
    let Ok(a) = frames.cast::<PyUntypedArray>() else {
        return Ok(());
    };
    let s = a.shape();
    let single = match s.len() {
        2 => true,
        3 => s[..2] == [th, tw] && s[2] == 3,
        _ => false,
    };
    if single {
        return Err(PyValueError::new_err(format!(
            "frames: expected (N, H, W, 3) or (N, H, W) uint8, got a single frame of shape {} \
             (a sequence of one frame is frame[None])",
            validate::shape_str(s)
        )));
    }
    Ok(())
}

/// Most values one tracking call may return (2^30, 4 GiB of float32): a bound on the frames
/// per call for a given flow grid and marker count.
const MAX_OUTPUT_VALUES: usize = 1 << 30;

/// Checks that tracking `n` frames of `sensors` sensors (argument `name`) returns at most
/// [`MAX_OUTPUT_VALUES`].
pub(crate) fn output_size_ok(name: &str, n: usize, sensors: usize, t: &Tracker) -> PyResult<()> {
    let (gh, gw) = t.config().flow_grid;
    // positions, displacement (2 each), tracked, truncated, residual, stick per marker; the flow grid;
    // 8 per-frame statistics.
    let per_frame = 8 * t.n_markers() + 2 * gh * gw + 8;
    let total = n
        .checked_mul(sensors)
        .and_then(|x| x.checked_mul(per_frame));
    match total {
        Some(v) if v <= MAX_OUTPUT_VALUES => Ok(()),
        _ => Err(PyValueError::new_err(format!(
            "{name}: {n} frames of {sensors} sensor(s) would return more than {MAX_OUTPUT_VALUES} \
             values ({per_frame} per frame with a {gh}x{gw} flow grid); track at most {} frames \
             per call (TrackStream tracks a long sequence chunk by chunk)",
            MAX_OUTPUT_VALUES / (per_frame * sensors.max(1))
        ))),
    }
}

#[pymethods]
impl PyTracker {
    /// Detects the reference markers of `frame` ((H, W, 3) or (H, W) uint8).
    #[staticmethod]
    #[pyo3(signature = (frame, config=None))]
    fn from_reference(
        py: Python<'_>,
        frame: &Bound<'_, PyAny>,
        config: Option<validate::Arg<Bound<'_, PyDict>>>,
    ) -> PyResult<Self> {
        let cfg = tracker_config(config)?;
        let a = u8_array("frame", frame, &[2, 3], "(H, W, 3) or (H, W)")?;
        let (h, w, c) = image_dims("frame", a.shape(), 0)?;
        let data = a.as_slice()?;
        let inner = py.detach(|| {
            validate::guarded("MarkerTrackerCore.from_reference", "frame", || {
                let f = Frame::new(data, w, h, c)?;
                Tracker::from_reference(&f, cfg)
            })
        })?;
        Ok(PyTracker { inner, channels: c })
    }

    /// Reference positions (M, 2) float32, pixels (x, y).
    #[getter]
    fn reference_positions<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
        let r = self.inner.reference();
        let flat: Vec<f32> = r.positions.iter().flat_map(|p| [p[0], p[1]]).collect();
        arr(py, flat, &[r.positions.len(), 2])
    }
    /// Grid row of each reference marker (M,) int32, -1 where unknown.
    #[getter]
    fn rows<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray1<i32>> {
        self.inner.reference().rows.clone().into_pyarray(py)
    }
    /// Grid column of each reference marker (M,) int32, -1 where unknown.
    #[getter]
    fn cols<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray1<i32>> {
        self.inner.reference().cols.clone().into_pyarray(py)
    }
    /// Whether each reference marker is cut by the frame's border (M,) bool.
    #[getter]
    fn cut<'py>(&self, py: Python<'py>) -> Bound<'py, numpy::PyArray1<bool>> {
        self.inner.reference().cut.clone().into_pyarray(py)
    }
    /// What the reference frame says about the grid: a dict of `GridEstimate`'s fields.
    #[getter]
    fn grid_estimate<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        grid::estimate_dict(py, &self.inner.grid_estimate())
    }
    #[getter]
    fn spacing(&self) -> f32 {
        self.inner.reference().spacing
    }
    #[getter]
    fn half_size(&self) -> (f32, f32) {
        self.inner.reference().half_size
    }
    #[getter]
    fn merged_pairs(&self) -> usize {
        self.inner.reference().merged_pairs
    }
    #[getter]
    fn n_markers(&self) -> usize {
        self.inner.n_markers()
    }
    /// (height, width) of the frames this tracker accepts.
    #[getter]
    fn image_shape(&self) -> (usize, usize) {
        (self.inner.height(), self.inner.width())
    }
    /// Channels of the reference frame (3 or 1).
    #[getter]
    fn channels(&self) -> usize {
        self.channels
    }
    /// Half sizes (x, y) of the search window.
    #[getter]
    fn window(&self) -> (i32, i32) {
        self.inner.window()
    }

    /// Tracks frames (F, H, W, 3) or (F, H, W) uint8; returns a dict of arrays.
    fn track<'py>(
        &self,
        py: Python<'py>,
        frames: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let (a, n, c) = self.sequence(frames)?;
        let data = a.as_slice()?;
        let out = py.detach(|| {
            validate::guarded("MarkerTrackerCore.track", "frames", || {
                self.inner.track(data, n, c, true)
            })
        })?;
        output_dict(py, out)
    }

    /// Tracks the next frames (F, H, W, 3) or (F, H, W) uint8 of the sequence that `state`
    /// follows and advances it; the chunks of a sequence give one `track` call's results.
    fn track_chunk<'py>(
        &self,
        py: Python<'py>,
        frames: &Bound<'py, PyAny>,
        state: validate::Arg<Bound<'py, PyTrackState>>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let state = state.get("state", "a TrackStateCore")?;
        let (a, n, c) = self.sequence(frames)?;
        let data = a.as_slice()?;
        let st = state.get();
        let out = py.detach(|| {
            validate::guarded("MarkerTrackerCore.track_chunk", "state", || {
                let mut guard = st
                    .inner
                    .lock()
                    .map_err(|_| "poisoned by an earlier failure".to_string())?;
                self.inner
                    .track_chunk(data, n, c, &mut guard, true)
                    .map_err(|e| e.to_string())
            })
        })?;
        output_dict(py, out)
    }
}

/// Where a sequence tracked chunk by chunk stands (`MarkerTrackerCore.track_chunk`).
#[pyclass(name = "TrackStateCore", module = "tactinsert._native", frozen)]
struct PyTrackState {
    inner: std::sync::Mutex<TrackState>,
}

#[pymethods]
impl PyTrackState {
    /// The state before the first frame of a sequence tracked by `tracker`.
    #[new]
    fn new(tracker: validate::Arg<PyRef<'_, PyTracker>>) -> PyResult<Self> {
        let tracker = tracker.get("tracker", "a MarkerTrackerCore")?;
        Ok(PyTrackState {
            inner: std::sync::Mutex::new(tracker.inner.new_state()),
        })
    }
    /// Frames tracked so far.
    #[getter]
    fn frames_done(&self) -> PyResult<usize> {
        Ok(lock_state(&self.inner)?.frames_done)
    }
}

fn lock_state(m: &std::sync::Mutex<TrackState>) -> PyResult<std::sync::MutexGuard<'_, TrackState>> {
    m.lock()
        .map_err(|_| PyValueError::new_err("state: poisoned by an earlier failure"))
}

/// Tracks an acquisition (F, S, H, W, 3) or (F, S, H, W) with one tracker per sensor.
#[pyfunction]
fn track_acquisition<'py>(
    py: Python<'py>,
    frames: &Bound<'py, PyAny>,
    trackers: validate::Arg<Vec<PyRef<'py, PyTracker>>>,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let trackers = trackers.get("trackers", "a list of MarkerTrackerCore")?;
    let a = u8_array("frames", frames, &[4, 5], "(F, S, H, W, 3) or (F, S, H, W)")?;
    let shape = a.shape().to_vec();
    let (h, w, c) = image_dims("frames", &shape, 2)?;
    if trackers.len() != shape[1] {
        return Err(PyValueError::new_err(format!(
            "trackers: expected one tracker per sensor ({} sensors in frames of shape {shape:?}), \
             got {}",
            shape[1],
            trackers.len()
        )));
    }
    for (k, t) in trackers.iter().enumerate() {
        if (t.inner.height(), t.inner.width()) != (h, w) {
            return Err(PyValueError::new_err(format!(
                "trackers: tracker {k} expects {}x{} frames, frames are {h}x{w}",
                t.inner.height(),
                t.inner.width()
            )));
        }
        output_size_ok("frames", shape[0], shape[1], &t.inner)?;
    }
    let refs: Vec<&Tracker> = trackers.iter().map(|t| &t.inner).collect();
    let data = a.as_slice()?;
    let n = shape[0];
    let outs = py.detach(|| {
        validate::guarded("track_acquisition", "frames", || {
            marker_track::track_acquisition(data, n, c, &refs)
        })
    })?;
    outs.into_iter().map(|o| output_dict(py, o)).collect()
}

/// Detects the markers of one frame; returns a dict (positions, area, dots, border, spacing,
/// half_size, merged_pairs).
#[pyfunction]
#[pyo3(signature = (frame, config=None))]
fn detect_markers<'py>(
    py: Python<'py>,
    frame: &Bound<'py, PyAny>,
    config: Option<validate::Arg<Bound<'py, PyDict>>>,
) -> PyResult<Bound<'py, PyDict>> {
    let cfg = tracker_config(config)?;
    let a = u8_array("frame", frame, &[2, 3], "(H, W, 3) or (H, W)")?;
    let (h, w, c) = image_dims("frame", a.shape(), 0)?;
    let data = a.as_slice()?;
    let det = py.detach(|| {
        validate::guarded("detect_markers", "frame", || {
            let f = Frame::new(data, w, h, c)?;
            marker_track::detect(&f, &cfg)
        })
    })?;
    let n = det.markers.len();
    let d = PyDict::new(py);
    let pos: Vec<f32> = det.markers.iter().flat_map(|b| [b.x, b.y]).collect();
    d.set_item("positions", arr(py, pos, &[n, 2])?)?;
    let area: Vec<u32> = det.markers.iter().map(|b| b.area).collect();
    d.set_item("area", area.into_pyarray(py))?;
    let dots: Vec<u8> = det.markers.iter().map(|b| b.dots).collect();
    d.set_item("dots", dots.into_pyarray(py))?;
    let border: Vec<bool> = det.markers.iter().map(|b| b.border).collect();
    d.set_item("border", border.into_pyarray(py))?;
    d.set_item("spacing", det.spacing)?;
    d.set_item("half_size", det.half_size)?;
    d.set_item("merged_pairs", det.merged_pairs)?;
    Ok(d)
}

/// Side of a synthetic frame, pixels.
const SYNTH_SIDE: (usize, usize) = (16, 4096);

/// The `SynthConfig` of `synth_frame`'s and `synth_lattice`'s arguments, each checked.
#[allow(clippy::too_many_arguments)]
fn synth_config(
    width: validate::Int,
    height: validate::Int,
    spacing: validate::Arg<f64>,
    dot_radius: validate::Arg<f64>,
    double_gap: validate::Arg<Option<f64>>,
    noise: validate::Arg<f64>,
    colored: validate::Arg<bool>,
    seed: validate::Int,
) -> PyResult<SynthConfig> {
    let (lo, hi) = SYNTH_SIDE;
    let width = validate::usize_in("width", width, lo, hi)?;
    let height = validate::usize_in("height", height, lo, hi)?;
    let side = width.max(height) as f64;
    let spacing = validate::float_in("spacing", spacing, 4.0, side)? as f32;
    let dot_radius = validate::float_in("dot_radius", dot_radius, 0.5, spacing as f64)? as f32;
    let double_gap = match double_gap.get("double_gap", "a finite number >= 0 or None")? {
        Some(g) => Some(validate::float_in("double_gap", validate::Arg::of(g), 0.0, side)? as f32),
        None => None,
    };
    let noise = validate::float_in("noise", noise, 0.0, 255.0)? as f32;
    let colored = colored.get("colored", "True or False")?;
    let seed = validate::u64_arg("seed", seed)?;
    Ok(SynthConfig {
        width,
        height,
        spacing,
        dot_radius,
        double_gap,
        noise,
        colored,
        seed,
        ..SynthConfig::default()
    })
}

/// Renders a synthetic GelSlim-like frame (H, W, 3) uint8 with markers at `positions` (N, 2)
/// float64 pixels; for tests and benchmarks.
#[pyfunction]
#[pyo3(
    signature = (positions, width=validate::Int::of(640), height=validate::Int::of(480),
                 spacing=validate::Arg::of(32.0), dot_radius=validate::Arg::of(3.5),
                 double_gap=validate::Arg::of(Some(8.0)), noise=validate::Arg::of(2.0),
                 colored=validate::Arg::of(true), seed=validate::Int::of(1)),
    text_signature = "(positions, width=640, height=480, spacing=32.0, dot_radius=3.5, \
                      double_gap=8.0, noise=2.0, colored=True, seed=1)"
)]
#[allow(clippy::too_many_arguments)]
fn synth_frame<'py>(
    py: Python<'py>,
    positions: &Bound<'py, PyAny>,
    width: validate::Int,
    height: validate::Int,
    spacing: validate::Arg<f64>,
    dot_radius: validate::Arg<f64>,
    double_gap: validate::Arg<Option<f64>>,
    noise: validate::Arg<f64>,
    colored: validate::Arg<bool>,
    seed: validate::Int,
) -> PyResult<Bound<'py, PyArrayDyn<u8>>> {
    let cfg = synth_config(
        width, height, spacing, dot_radius, double_gap, noise, colored, seed,
    )?;
    let positions = validate::array_of::<f64>("positions", "float64", positions)?;
    validate::shape_is("positions", positions.shape(), &[None, Some(2)])?;
    let p = positions
        .try_readonly()
        .map_err(|e| validate::borrow_error("positions", e))?;
    let flat: Vec<f64> = p.as_array().iter().copied().collect();
    validate::finite("positions", &flat)?;
    // Markers beyond a frame's size off the image draw nothing; the bound keeps float32 exact
    // to well under a pixel.
    let lim = 1e6;
    if let Some(i) = flat.iter().position(|v| v.abs() > lim) {
        return Err(PyValueError::new_err(format!(
            "positions: expected values in [-{lim}, {lim}] px, found {} at flat index {i}",
            flat[i]
        )));
    }
    let pts: Vec<[f32; 2]> = flat
        .chunks_exact(2)
        .map(|c| [c[0] as f32, c[1] as f32])
        .collect();
    let img = py.detach(|| {
        validate::guarded("synth_frame", "positions", || {
            Ok::<_, String>(cfg.frame(&pts))
        })
    })?;
    arr(py, img, &[cfg.height, cfg.width, 3])
}

/// The regular lattice of marker positions (N, 2) float64 that `synth_frame` uses by default.
#[pyfunction]
#[pyo3(
    signature = (width=validate::Int::of(640), height=validate::Int::of(480),
                 spacing=validate::Arg::of(32.0)),
    text_signature = "(width=640, height=480, spacing=32.0)"
)]
fn synth_lattice<'py>(
    py: Python<'py>,
    width: validate::Int,
    height: validate::Int,
    spacing: validate::Arg<f64>,
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    let cfg = synth_config(
        width,
        height,
        spacing,
        validate::Arg::of(1.0),
        validate::Arg::of(None),
        validate::Arg::of(0.0),
        validate::Arg::of(true),
        validate::Int::of(0),
    )?;
    let pts = cfg.lattice();
    let flat: Vec<f64> = pts
        .iter()
        .flat_map(|p| [p[0] as f64, p[1] as f64])
        .collect();
    arr(py, flat, &[pts.len(), 2])
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyTracker>()?;
    m.add_class::<PyTrackState>()?;
    m.add_function(wrap_pyfunction!(track_acquisition, m)?)?;
    m.add_function(wrap_pyfunction!(detect_markers, m)?)?;
    m.add_function(wrap_pyfunction!(synth_frame, m)?)?;
    m.add_function(wrap_pyfunction!(synth_lattice, m)?)?;
    Ok(())
}
