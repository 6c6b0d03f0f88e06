//! The grid estimate of a reference frame as a Python dict (conversion only).

use marker_track::GridEstimate;
use pyo3::prelude::*;
use pyo3::types::PyDict;

/// Every field of `g` under its own name; tuples as tuples, NaN where a fit had too few
/// markers.
pub(crate) fn estimate_dict<'py>(
    py: Python<'py>,
    g: &GridEstimate,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("image_size", g.image_size)?;
    d.set_item("n_markers", g.n_markers)?;
    d.set_item("n_cut", g.n_cut)?;
    d.set_item("rows", g.rows)?;
    d.set_item("cols", g.cols)?;
    d.set_item("placed_fraction", g.placed_fraction)?;
    d.set_item("spacing", g.spacing)?;
    d.set_item("column_step", g.column_step)?;
    d.set_item("row_step", g.row_step)?;
    d.set_item("angle_deg", g.angle_deg)?;
    d.set_item("axes_angle_deg", g.axes_angle_deg)?;
    d.set_item("double_dots", g.double_dots)?;
    d.set_item("dot_gap", g.dot_gap)?;
    d.set_item("dot_radius", g.dot_radius)?;
    d.set_item("marker_half_size", g.marker_half_size)?;
    d.set_item("radial_k1", g.radial_k1)?;
    d.set_item("distortion_px", g.distortion_px)?;
    d.set_item("fit_rms_projective", g.fit_rms_projective)?;
    d.set_item("fit_rms", g.fit_rms)?;
    Ok(d)
}
