//! Bindings of `contact_sim`: conversion and validation only.
//!
//! Above 500 lines: one function's argument checks stand beside its conversion, for every
//! function of the crate's Python surface.

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

use contact_sim::geometry::pose_from_array;
use contact_sim::objects;
use contact_sim::objects::capture;
use contact_sim::{
    FieldKind, FieldValue, FrameOut, FrameStats, MarkerStyle, Renderer, SensorConfig,
};
use numpy::{PyArray1, PyArray3, PyArrayMethods, PyUntypedArrayMethods};
use pyo3::exceptions::PyTypeError;

use crate::validate;

fn lookup(name: validate::Arg<String>) -> PyResult<(objects::ObjectSpec, String)> {
    let name = name.get("name", "an object name (str)")?;
    let o = objects::get_object(&name).map_err(|e| PyValueError::new_err(format!("name: {e}")))?;
    Ok((o, name))
}

/// The catalogue as a list of dicts (lengths in metres), training objects first.
#[pyfunction]
fn object_catalogue<'py>(py: Python<'py>) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let mut out = Vec::new();
    for o in objects::catalogue() {
        let d = PyDict::new(py);
        d.set_item("name", o.name)?;
        d.set_item("kind", o.kind)?;
        d.set_item("novel", o.novel)?;
        d.set_item("width", o.width)?;
        d.set_item("depth", o.depth)?;
        d.set_item("height", o.height)?;
        d.set_item("grasp_height", o.grasp_height)?;
        d.set_item("texture", o.texture.name())?;
        d.set_item("texture_amplitude", o.texture_amplitude)?;
        d.set_item("chamfer", o.chamfer)?;
        d.set_item("corner_radius", o.corner_radius)?;
        out.push(d);
    }
    Ok(out)
}

/// Convex footprint outline (K, 2) of `name`, grown by `offset` metres, counter-clockwise.
#[pyfunction]
#[pyo3(
    signature = (name, offset=validate::Arg::of(0.0), n=validate::Int::of(64)),
    text_signature = "(name, offset=0.0, n=64)"
)]
fn object_footprint<'py>(
    py: Python<'py>,
    name: validate::Arg<String>,
    offset: validate::Arg<f64>,
    n: validate::Int,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let (o, name) = lookup(name)?;
    // Offsets beyond a metre are no footprint of a gripped object.
    let offset = validate::float_in("offset", offset, -1.0, 1.0)?;
    // Shrinking is exact down to the smallest radius of curvature of the outline.
    let min_offset = match o.core {
        objects::Core::Ellipse { a, b } => -(a.min(b).powi(2) / a.max(b)),
        _ => -o.corner_radius.max(0.0),
    };
    if offset < min_offset - 1e-12 {
        return Err(PyValueError::new_err(format!(
            "offset: must be >= {min_offset} for {name} (minus its corner radius), got {offset}"
        )));
    }
    let n = validate::usize_in("n", n, 8, 100_000)?;
    let f = validate::guarded("object_footprint", "offset", || {
        Ok::<_, String>(o.footprint(offset, n))
    })?;
    let flat: Vec<f64> = f.iter().flat_map(|p| [p[0], p[1]]).collect();
    let a = Array2::from_shape_vec((f.len(), 2), flat)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(a.into_pyarray(py))
}

/// Reads a C-contiguous float64 array of shape `expected` and checks it is finite.
fn floats_from(
    name: &str,
    obj: &Bound<'_, PyAny>,
    expected: &[Option<usize>],
) -> PyResult<(Vec<f64>, Vec<usize>)> {
    let a = validate::array_of::<f64>(name, "float64", obj)?;
    let shape = a.shape().to_vec();
    validate::shape_is(name, &shape, expected)?;
    let r = a
        .try_readonly()
        .map_err(|e| validate::borrow_error(name, e))?;
    validate::c_contiguous(name, &r)?;
    let flat = r.as_slice().map_err(validate::value_error)?.to_vec();
    validate::finite(name, &flat)?;
    Ok((flat, shape))
}

/// Whether each error's footprint (shrunk by `erode`) lies inside an opening (grown by `grow`):
/// the hole (`gap`: the footprint grown by it) or half-planes `normals @ p <= offsets`.
#[pyfunction]
#[pyo3(
    signature = (name, errors, erode=validate::Arg::of(0.0), grow=validate::Arg::of(0.0), gap=None, normals=None, offsets=None),
    text_signature = "(name, errors, erode=0.0, grow=0.0, gap=None, normals=None, offsets=None)"
)]
#[allow(clippy::too_many_arguments)]
fn capture_fits<'py>(
    py: Python<'py>,
    name: validate::Arg<String>,
    errors: &Bound<'py, PyAny>,
    erode: validate::Arg<f64>,
    grow: validate::Arg<f64>,
    gap: Option<validate::Arg<f64>>,
    normals: Option<&Bound<'py, PyAny>>,
    offsets: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArray1<bool>>> {
    let (o, name) = lookup(name)?;
    let (errs, shape) = floats_from("errors", errors, &[None, Some(3)])?;
    let limit = o.max_erode();
    let erode = validate::float_in("erode", erode, 0.0, limit)?;
    let grow = validate::float_in("grow", grow, 0.0, 1.0)?;
    let opening = match (gap, normals, offsets) {
        (Some(g), None, None) => capture::Opening::Grown {
            gap: validate::float_in("gap", g, 0.0, 1.0)?,
        },
        (None, Some(n), Some(d)) => {
            let (n, ns) = floats_from("normals", n, &[None, Some(2)])?;
            let (d, _) = floats_from("offsets", d, &[Some(ns[0])])?;
            let mut planes = Vec::with_capacity(ns[0]);
            for (i, (nv, dv)) in n.chunks_exact(2).zip(d).enumerate() {
                if (nv[0].hypot(nv[1]) - 1.0).abs() > 1e-9 {
                    return Err(PyValueError::new_err(format!(
                        "normals[{i}]: expected a unit vector, got {nv:?}"
                    )));
                }
                planes.push(([nv[0], nv[1]], dv));
            }
            capture::Opening::HalfPlanes(planes)
        }
        _ => {
            return Err(PyValueError::new_err(format!(
                "gap, normals, offsets: expected either gap (the hole) or normals and offsets \
                 (half-planes) for {name}"
            )))
        }
    };
    let out = py.detach(|| {
        validate::guarded("capture_fits", "errors", || {
            errs.chunks_exact(3)
                .map(|e| o.fits(&opening, erode, grow, [e[0], e[1], e[2]]))
                .collect::<Result<Vec<bool>, _>>()
        })
    })?;
    debug_assert_eq!(out.len(), shape[0]);
    Ok(out.into_pyarray(py))
}

type MeshArrays<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<i32>>);

/// Closed convex triangle mesh of `name`: vertices (N, 3) float64 m, faces (M, 3) int32.
#[pyfunction]
#[pyo3(
    signature = (name, segments=validate::Int::of(128)),
    text_signature = "(name, segments=128)"
)]
fn object_mesh<'py>(
    py: Python<'py>,
    name: validate::Arg<String>,
    segments: validate::Int,
) -> PyResult<MeshArrays<'py>> {
    let (o, _) = lookup(name)?;
    let segments = validate::usize_in("segments", segments, 8, 4096)?;
    let (v, f) = validate::guarded("object_mesh", "segments", || {
        Ok::<_, String>(o.mesh_with(segments))
    })?;
    let vflat: Vec<f64> = v.iter().flat_map(|p| *p).collect();
    let fflat: Vec<i32> = f.iter().flat_map(|t| t.map(|i| i as i32)).collect();
    let va = Array2::from_shape_vec((v.len(), 3), vflat)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    let fa = Array2::from_shape_vec((f.len(), 3), fflat)
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok((va.into_pyarray(py), fa.into_pyarray(py)))
}

/// A finite config number (`SensorConfig::validate` checks each field's own range).
fn get_f64(key: &str, v: &Bound<'_, PyAny>) -> PyResult<f64> {
    let Ok(x) = v.extract::<validate::Arg<f64>>();
    validate::float_in(&format!("config[{key:?}]"), x, -f64::MAX, f64::MAX)
}

/// A config count (pixels, steps; `SensorConfig::validate` checks each field's own range).
fn get_usize(key: &str, v: &Bound<'_, PyAny>) -> PyResult<usize> {
    let Ok(x) = v.extract::<validate::Int>();
    validate::usize_in(&format!("config[{key:?}]"), x, 0, u32::MAX as usize)
}

fn get3(key: &str, v: &Bound<'_, PyAny>) -> PyResult<[f64; 3]> {
    let bad = || {
        PyTypeError::new_err(format!(
            "config[{key:?}]: expected 3 numbers, got {}",
            validate::describe(v)
        ))
    };
    let t: Vec<Bound<'_, PyAny>> = v.extract().map_err(|_| bad())?;
    if t.len() != 3 {
        return Err(PyValueError::new_err(format!(
            "config[{key:?}]: expected 3 numbers, got {}",
            t.len()
        )));
    }
    let mut out = [0.0; 3];
    for (o, x) in out.iter_mut().zip(&t) {
        *o = get_f64(key, x)?;
    }
    Ok(out)
}

/// The value of a config field of kind `kind` from the Python value `v` of `config[key]`.
fn get_value(key: &str, kind: FieldKind, v: &Bound<'_, PyAny>) -> PyResult<FieldValue> {
    let arg = format!("config[{key:?}]");
    Ok(match kind {
        FieldKind::Count => FieldValue::Count(get_usize(key, v)?),
        FieldKind::Number => FieldValue::Number(get_f64(key, v)?),
        FieldKind::Triple => FieldValue::Triple(get3(key, v)?),
        FieldKind::Triples => {
            let Ok(rows) = v.extract::<validate::Arg<Vec<Bound<'_, PyAny>>>>();
            let rows = rows.get(&arg, "3 RGB triples")?;
            if rows.len() != 3 {
                return Err(PyValueError::new_err(format!(
                    "{arg}: expected 3 RGB triples"
                )));
            }
            let mut t = [[0.0; 3]; 3];
            for (o, r) in t.iter_mut().zip(&rows) {
                *o = get3(key, r)?;
            }
            FieldValue::Triples(t)
        }
        FieldKind::Style => {
            let Ok(s) = v.extract::<validate::Arg<String>>();
            let s = s.get(&arg, "'double' or 'single'")?;
            let style = MarkerStyle::from_name(&s).ok_or_else(|| {
                PyValueError::new_err(format!("{arg}: expected 'double' or 'single', got {s:?}"))
            })?;
            FieldValue::Style(style)
        }
    })
}

/// Builds the Rust config from a dict of overrides (unknown keys are an error).
fn config_from_dict(d: &Bound<'_, PyDict>) -> PyResult<SensorConfig> {
    let mut c = SensorConfig::default();
    for (k, v) in d.iter() {
        let key: String = k.extract().map_err(|_| {
            PyTypeError::new_err(format!(
                "config: keys must be str, got {}",
                validate::describe(&k)
            ))
        })?;
        let Some(kind) = SensorConfig::field_kind(&key) else {
            return Err(PyValueError::new_err(format!(
                "config: unknown key {key:?}"
            )));
        };
        c.set(&key, get_value(&key, kind, &v)?)
            .map_err(|e| PyValueError::new_err(format!("config: {e}")))?;
    }
    c.validate()
        .map_err(|e| PyValueError::new_err(format!("config: {e}")))?;
    Ok(c)
}

/// The Rust defaults of every sensor parameter, as a dict (the Python dataclass mirrors it).
#[pyfunction]
fn default_sensor_config<'py>(py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    for (name, v) in SensorConfig::default().fields() {
        match v {
            FieldValue::Count(x) => d.set_item(name, x)?,
            FieldValue::Number(x) => d.set_item(name, x)?,
            FieldValue::Triple(x) => d.set_item(name, x.to_vec())?,
            FieldValue::Triples(x) => d.set_item(name, x.map(|r| r.to_vec()).to_vec())?,
            FieldValue::Style(s) => d.set_item(name, s.name())?,
        }
    }
    Ok(d)
}

/// Reads a C-contiguous float64 pose array of shape `expected` and checks it is finite.
pub(crate) fn poses_from<'py>(
    name: &str,
    obj: &Bound<'py, PyAny>,
    expected: &[Option<usize>],
) -> PyResult<(Vec<contact_sim::Pose>, Vec<usize>)> {
    let a = validate::array_of::<f64>(name, "float64", obj)?;
    let shape = a.shape().to_vec();
    validate::shape_is(name, &shape, expected)?;
    let r = a
        .try_readonly()
        .map_err(|e| validate::borrow_error(name, e))?;
    validate::c_contiguous(name, &r)?;
    let flat = r.as_slice().map_err(validate::value_error)?;
    validate::finite(name, flat)?;
    let poses = flat
        .chunks_exact(7)
        .enumerate()
        .map(|(i, c)| {
            pose_from_array(c).map_err(|e| PyValueError::new_err(format!("{name}[{i}]: {e}")))
        })
        .collect::<PyResult<Vec<_>>>()?;
    Ok((poses, shape))
}

/// A C-contiguous output array of the given shape, borrowed for writing.
pub(crate) fn writable<'py, T: numpy::Element>(
    name: &str,
    dtype: &str,
    obj: &Bound<'py, PyAny>,
    expected: &[usize],
) -> PyResult<numpy::PyReadwriteArrayDyn<'py, T>> {
    let a = validate::array_of::<T>(name, dtype, obj)?;
    let want: Vec<Option<usize>> = expected.iter().map(|&e| Some(e)).collect();
    validate::shape_is(name, a.shape(), &want)?;
    if !a.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "{name}: expected a C-contiguous array (use numpy.ascontiguousarray)"
        )));
    }
    a.try_readwrite()
        .map_err(|e| validate::borrow_error(name, e))
}

/// The GelSlim renderer of one sensor config (precomputes background, noise and sprites).
#[pyclass(name = "GelSlimRenderer", module = "tactinsert._native", frozen)]
pub(crate) struct PyRenderer {
    pub(crate) inner: Renderer,
}

#[pymethods]
impl PyRenderer {
    #[new]
    #[pyo3(
        signature = (config=None, seed=validate::Int::of(0)),
        text_signature = "(config=None, seed=0)"
    )]
    fn new(
        config: Option<validate::Arg<Bound<'_, PyDict>>>,
        seed: validate::Int,
    ) -> PyResult<Self> {
        let cfg = match config {
            Some(d) => {
                config_from_dict(&d.get("config", "a dict of SensorConfig fields or None")?)?
            }
            None => SensorConfig::default(),
        };
        let seed = validate::u64_arg("seed", seed)?;
        let inner = validate::guarded("GelSlimRenderer", "config", || Renderer::new(cfg, seed))?;
        Ok(PyRenderer { inner })
    }

    /// The renderer of the same config with another seed (only the noise is recomputed; the
    /// same frames as a new renderer of that config and seed).
    fn reseeded(&self, py: Python<'_>, seed: validate::Int) -> PyResult<PyRenderer> {
        let seed = validate::u64_arg("seed", seed)?;
        let inner = py.detach(|| {
            validate::guarded("GelSlimRenderer.reseeded", "seed", || {
                Ok::<_, String>(self.inner.reseeded(seed))
            })
        })?;
        Ok(PyRenderer { inner })
    }

    /// (height, width) of the frames.
    #[getter]
    fn image_size(&self) -> (usize, usize) {
        (self.inner.cfg.image_height, self.inner.cfg.image_width)
    }

    /// (rows, cols) of the depth/mask grid and of the shear grid.
    #[getter]
    fn grid_shape(&self) -> (usize, usize) {
        (self.inner.grid.ny, self.inner.grid.nx)
    }

    #[getter]
    fn shear_grid_shape(&self) -> (usize, usize) {
        (self.inner.sgrid.ny, self.inner.sgrid.nx)
    }

    #[getter]
    fn n_markers(&self) -> usize {
        self.inner.n_markers()
    }

    /// Reference marker positions (M, 2) float32 pixels (x = column, y = row).
    fn reference_markers<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let flat: Vec<f32> = self.inner.ref_markers_px.iter().flat_map(|p| *p).collect();
        let a = Array2::from_shape_vec((self.inner.n_markers(), 2), flat)
            .map_err(validate::value_error)?;
        Ok(a.into_pyarray(py))
    }

    /// The lit, vignetted background without markers or noise, (H, W, 3) uint8.
    fn background<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray3<u8>>> {
        let (h, w) = self.image_size();
        let a = PyArray1::from_slice(py, self.inner.background());
        a.reshape([h, w, 3])
    }

    /// Renders the no-contact frame with the noise of `frame_key` into `out` (H, W, 3) uint8.
    fn reference_frame(
        &self,
        py: Python<'_>,
        frame_key: validate::Int,
        out: &Bound<'_, PyAny>,
    ) -> PyResult<()> {
        let frame_key = validate::u64_arg("frame_key", frame_key)?;
        let (h, w) = self.image_size();
        let mut rw = writable::<u8>("out", "uint8", out, &[h, w, 3])?;
        let buf = rw.as_slice_mut().map_err(validate::value_error)?;
        py.detach(|| {
            validate::guarded("GelSlimRenderer.reference_frame", "out", || {
                self.inner.reference_frame(frame_key, buf);
                Ok::<_, String>(())
            })
        })
    }

    /// Renders F x P frames of `object` into preallocated arrays, the GIL released.
    ///
    /// poses (F, P, 7) float64, grasp_poses (P, 7) float64, rgb_out (F, P, H, W, 3) uint8,
    /// markers_out (F, P, M, 2) float32, stats_out (F, P, 8) float64 = [contact, area,
    /// centroid_x, centroid_y, max_depth, normal_force, slip_fraction, slip]; optional
    /// depth_out (F, P, gh, gw) float32, mask_out (F, P, gh, gw) uint8,
    /// shear_out (F, P, sh, sw, 2) float32. Frame (f, p) uses noise key `key_base + f * P + p`.
    #[pyo3(
        signature = (object, poses, grasp_poses, key_base, rgb_out, markers_out, stats_out,
                     depth_out=None, mask_out=None, shear_out=None,
                     parallel=validate::Arg::of(true)),
        text_signature = "(self, object, poses, grasp_poses, key_base, rgb_out, markers_out, \
                          stats_out, depth_out=None, mask_out=None, shear_out=None, parallel=True)"
    )]
    #[allow(clippy::too_many_arguments)]
    fn render(
        &self,
        py: Python<'_>,
        object: validate::Arg<String>,
        poses: &Bound<'_, PyAny>,
        grasp_poses: &Bound<'_, PyAny>,
        key_base: validate::Int,
        rgb_out: &Bound<'_, PyAny>,
        markers_out: &Bound<'_, PyAny>,
        stats_out: &Bound<'_, PyAny>,
        depth_out: Option<&Bound<'_, PyAny>>,
        mask_out: Option<&Bound<'_, PyAny>>,
        shear_out: Option<&Bound<'_, PyAny>>,
        parallel: validate::Arg<bool>,
    ) -> PyResult<()> {
        let r = &self.inner;
        let object = object.get("object", "an object name (str)")?;
        let key_base = validate::u64_arg("key_base", key_base)?;
        let parallel = parallel.get("parallel", "True or False")?;
        let obj = r
            .object_index(&object)
            .map_err(|e| PyValueError::new_err(format!("object: {e}")))?;
        let (pose_v, shape) = poses_from("poses", poses, &[None, None, Some(7)])?;
        let (f, p) = (shape[0], shape[1]);
        if p == 0 {
            return Err(PyValueError::new_err(
                "poses: expected at least one pad (P >= 1)",
            ));
        }
        let (grasp_v, _) = poses_from("grasp_poses", grasp_poses, &[Some(p), Some(7)])?;
        let (h, w) = self.image_size();
        let (gh, gw) = self.grid_shape();
        let (sh, sw) = self.shear_grid_shape();
        let m = r.n_markers();
        let mut rgb_rw = writable::<u8>("rgb_out", "uint8", rgb_out, &[f, p, h, w, 3])?;
        let mut mk_rw = writable::<f32>("markers_out", "float32", markers_out, &[f, p, m, 2])?;
        let mut st_rw = writable::<f64>("stats_out", "float64", stats_out, &[f, p, 8])?;
        let mut d_rw = depth_out
            .map(|o| writable::<f32>("depth_out", "float32", o, &[f, p, gh, gw]))
            .transpose()?;
        let mut m_rw = mask_out
            .map(|o| writable::<u8>("mask_out", "uint8", o, &[f, p, gh, gw]))
            .transpose()?;
        let mut s_rw = shear_out
            .map(|o| writable::<f32>("shear_out", "float32", o, &[f, p, sh, sw, 2]))
            .transpose()?;
        let rgb = rgb_rw.as_slice_mut().map_err(validate::value_error)?;
        let mk = mk_rw.as_slice_mut().map_err(validate::value_error)?;
        let st = st_rw.as_slice_mut().map_err(validate::value_error)?;
        let n = f * p;
        let mut dd = optional_chunks(
            d_rw.as_mut()
                .map(|a| a.as_slice_mut())
                .transpose()
                .map_err(validate::value_error)?,
            gh * gw,
            n,
        );
        let mut mm = optional_chunks(
            m_rw.as_mut()
                .map(|a| a.as_slice_mut())
                .transpose()
                .map_err(validate::value_error)?,
            gh * gw,
            n,
        );
        let mut ss = optional_chunks(
            s_rw.as_mut()
                .map(|a| a.as_slice_mut())
                .transpose()
                .map_err(validate::value_error)?,
            sh * sw * 2,
            n,
        );
        if n == 0 {
            return Ok(());
        }
        let outs: Vec<FrameOut<'_>> = rgb
            .chunks_mut(h * w * 3)
            .zip(mk.chunks_mut(m * 2))
            .zip(dd.drain(..))
            .zip(mm.drain(..))
            .zip(ss.drain(..))
            .map(|((((rgb, markers), depth), mask), shear)| FrameOut {
                rgb,
                markers,
                depth,
                mask,
                shear,
            })
            .collect();
        let mut stats = vec![FrameStats::default(); n];
        py.detach(|| {
            validate::guarded("GelSlimRenderer.render", "poses", || {
                r.render_batch(obj, &pose_v, &grasp_v, key_base, outs, &mut stats, parallel);
                Ok::<_, String>(())
            })
        })?;
        write_stats(st, &stats);
        Ok(())
    }
}

/// Frame statistics as rows of 8 float64 (contact, area, centroid x, y, max depth, normal
/// force, slip fraction, slip), the layout of `stats_out`.
pub(crate) fn write_stats(out: &mut [f64], stats: &[FrameStats]) {
    for (row, s) in out.chunks_mut(8).zip(stats) {
        row.copy_from_slice(&[
            s.contact as u8 as f64,
            s.area,
            s.centroid[0],
            s.centroid[1],
            s.max_depth,
            s.normal_force,
            s.slip_fraction,
            s.slip as u8 as f64,
        ]);
    }
}

pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyRenderer>()?;
    m.add_function(wrap_pyfunction!(default_sensor_config, m)?)?;
    m.add_function(wrap_pyfunction!(object_catalogue, m)?)?;
    m.add_function(wrap_pyfunction!(object_footprint, m)?)?;
    m.add_function(wrap_pyfunction!(object_mesh, m)?)?;
    m.add_function(wrap_pyfunction!(capture_fits, m)?)?;
    Ok(())
}

/// One chunk per frame of an optional output array, or `n` Nones where it was not requested.
fn optional_chunks<T>(out: Option<&mut [T]>, chunk: usize, n: usize) -> Vec<Option<&mut [T]>> {
    match out {
        Some(s) => s.chunks_mut(chunk).map(Some).collect(),
        None => (0..n).map(|_| None).collect(),
    }
}
