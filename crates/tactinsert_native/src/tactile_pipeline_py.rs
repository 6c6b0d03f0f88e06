//! `render_and_track`: the Python face of `tactile_pipeline` (a simulated acquisition rendered
//! and tracked frame by frame, while each frame is in cache).

use crate::contact_sim_py::{poses_from, writable, write_stats, PyRenderer};
use crate::marker_track_py::{output_dict, output_size_ok, PyTracker};
use crate::validate;
use contact_sim::FrameStats;
use marker_track::Tracker;
use numpy::{PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use tactile_pipeline::Outputs;

/// Renders frames (F, P) of `object` at `poses` (F, P, 7), stuck since `grasp_poses` (P, 7),
/// with the noise keys of `GelSlimRenderer.render` from `key_base`, and tracks pad p's frames
/// with `trackers[p]`; the frames at the increasing indices `keep` (K,) int64 go to `rgb_out`
/// (K, P, H, W, 3) uint8 (if given) and, averaged over blocks of `small_factor` pixels square
/// as `cv2.resize(..., INTER_AREA)`, to `small_out` (K, P, H / f, W / f, 3) uint8 (if given);
/// the true markers go to `markers_out` (F, P, M, 2) float32 and the statistics to
/// `stats_out` (F, P, 8) float64. Returns one tracking dict per pad, as `track_acquisition`
/// over the rendered frames would (bit for bit), and the seconds spent rendering and tracking.
#[pyfunction]
#[pyo3(
    signature = (renderer, object, poses, grasp_poses, key_base, trackers, keep, rgb_out,
                 markers_out, stats_out, parallel=validate::Arg::of(false), small_out=None,
                 small_factor=validate::Int::of(0)),
    text_signature = "(renderer, object, poses, grasp_poses, key_base, trackers, keep, rgb_out, \
                      markers_out, stats_out, parallel=False, small_out=None, small_factor=0)"
)]
#[allow(clippy::too_many_arguments)]
fn render_and_track<'py>(
    py: Python<'py>,
    renderer: validate::Arg<PyRef<'py, PyRenderer>>,
    object: validate::Arg<String>,
    poses: &Bound<'py, PyAny>,
    grasp_poses: &Bound<'py, PyAny>,
    key_base: validate::Int,
    trackers: validate::Arg<Vec<PyRef<'py, PyTracker>>>,
    keep: &Bound<'py, PyAny>,
    rgb_out: Option<&Bound<'py, PyAny>>,
    markers_out: &Bound<'py, PyAny>,
    stats_out: &Bound<'py, PyAny>,
    parallel: validate::Arg<bool>,
    small_out: Option<&Bound<'py, PyAny>>,
    small_factor: validate::Int,
) -> PyResult<(Vec<Bound<'py, PyDict>>, f64, f64)> {
    let renderer = renderer.get("renderer", "a GelSlimRenderer")?;
    let r = &renderer.inner;
    let object = object.get("object", "an object name (str)")?;
    let key_base = validate::u64_arg("key_base", key_base)?;
    let trackers = trackers.get("trackers", "a list of MarkerTrackerCore")?;
    let parallel = parallel.get("parallel", "True or False")?;
    let obj = r
        .object_index(&object)
        .map_err(|e| PyValueError::new_err(format!("object: {e}")))?;
    let (pose_v, shape) = poses_from("poses", poses, &[None, None, Some(7)])?;
    let (f, p) = (shape[0], shape[1]);
    if p == 0 || trackers.len() != p {
        return Err(PyValueError::new_err(format!(
            "trackers: expected one tracker per pad ({p} pads in poses), got {}",
            trackers.len()
        )));
    }
    let (grasp_v, _) = poses_from("grasp_poses", grasp_poses, &[Some(p), Some(7)])?;
    let keep_a = validate::array_of::<i64>("keep", "int64", keep)?;
    validate::shape_is("keep", keep_a.shape(), &[None])?;
    let keep_r = keep_a
        .try_readonly()
        .map_err(|e| validate::borrow_error("keep", e))?;
    let keep_raw: Vec<i64> = keep_r.as_array().iter().copied().collect();
    tactile_pipeline::check_keep(&keep_raw, f).map_err(validate::value_error)?;
    // Checked just above: every index lies in [0, f).
    let keep_v: Vec<usize> = keep_raw.iter().map(|&k| k as usize).collect();
    let (cfg, m) = (r.config(), r.n_markers());
    let (h, w) = (cfg.image_height, cfg.image_width);
    for (k, t) in trackers.iter().enumerate() {
        if (t.inner.height(), t.inner.width()) != (h, w) {
            return Err(PyValueError::new_err(format!(
                "trackers: tracker {k} expects {}x{} frames, the renderer makes {h}x{w}",
                t.inner.height(),
                t.inner.width()
            )));
        }
        output_size_ok("poses", f, p, &t.inner)?;
    }
    let k = keep_v.len();
    let sf = validate::usize_in("small_factor", small_factor, 0, h.min(w))?;
    if small_out.is_some() && (sf == 0 || h % sf != 0 || w % sf != 0) {
        return Err(PyValueError::new_err(format!(
            "small_factor: expected a divisor of the {h}x{w} frame, got {sf}"
        )));
    }
    // Their first axis is keep's: a shape error says so.
    let per_kept = |e: PyErr| {
        if e.is_instance_of::<PyValueError>(py) {
            PyValueError::new_err(format!(
                "{} (one frame per index of keep: {k})",
                e.value(py)
            ))
        } else {
            e
        }
    };
    let mut rgb_rw = rgb_out
        .map(|o| writable::<u8>("rgb_out", "uint8", o, &[k, p, h, w, 3]))
        .transpose()
        .map_err(per_kept)?;
    let mut small_rw = small_out
        .map(|o| writable::<u8>("small_out", "uint8", o, &[k, p, h / sf, w / sf, 3]))
        .transpose()
        .map_err(per_kept)?;
    let mut mk_rw = writable::<f32>("markers_out", "float32", markers_out, &[f, p, m, 2])?;
    let mut st_rw = writable::<f64>("stats_out", "float64", stats_out, &[f, p, 8])?;
    let rgb: &mut [u8] = match rgb_rw.as_mut() {
        Some(a) => a.as_slice_mut().map_err(validate::value_error)?,
        None => &mut [],
    };
    let small: &mut [u8] = match small_rw.as_mut() {
        Some(a) => a.as_slice_mut().map_err(validate::value_error)?,
        None => &mut [],
    };
    let mk = mk_rw.as_slice_mut().map_err(validate::value_error)?;
    let st = st_rw.as_slice_mut().map_err(validate::value_error)?;
    let small_given = small_out.is_some();
    let refs: Vec<&Tracker> = trackers.iter().map(|t| &t.inner).collect();
    let mut stats = vec![FrameStats::default(); f * p];
    let (outs, time) = py.detach(|| {
        validate::guarded("render_and_track", "poses", || {
            let out = Outputs {
                markers: mk,
                stats: &mut stats,
                keep: &keep_v,
                rgb,
                small,
                small_factor: if small_given { sf } else { 0 },
            };
            tactile_pipeline::render_and_track(
                r, obj, &pose_v, &grasp_v, key_base, &refs, out, parallel,
            )
        })
    })?;
    write_stats(st, &stats);
    let dicts = outs
        .into_iter()
        .map(|o| output_dict(py, o))
        .collect::<PyResult<Vec<_>>>()?;
    Ok((dicts, time.render_s, time.track_s))
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(render_and_track, m)?)?;
    Ok(())
}
