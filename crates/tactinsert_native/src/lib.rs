//! `tactinsert._native`: the Python face of the pure crates `marker_track`, `contact_sim` and
//! `tactile_pipeline`.
//!
//! This crate only converts: it validates numpy input (shape, dtype, contiguity, finiteness),
//! releases the GIL around the work, and turns every error into a Python exception. No logic
//! lives here, and no panic crosses into Python.

use pyo3::prelude::*;

mod contact_sim_py;
mod marker_track_py;
mod tactile_pipeline_py;
mod validate;

/// Number of threads the native code uses for batch work (rayon's global pool).
#[pyfunction]
fn num_threads() -> usize {
    rayon::current_num_threads()
}

/// Version strings of the native module and its pure crates.
#[pyfunction]
fn versions() -> Vec<(&'static str, &'static str)> {
    vec![
        ("tactinsert_native", env!("CARGO_PKG_VERSION")),
        ("marker_track", marker_track::version()),
        ("contact_sim", contact_sim::version()),
        ("tactile_pipeline", tactile_pipeline::version()),
    ]
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(versions, m)?)?;
    marker_track_py::register(m)?;
    contact_sim_py::register(m)?;
    tactile_pipeline_py::register(m)?;
    Ok(())
}
