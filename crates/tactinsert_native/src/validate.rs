//! Input checks shared by all bindings: every failure names the argument and what was expected.

#![allow(dead_code)]

use numpy::{PyReadonlyArrayDyn, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

/// Checks that `arr` has one of the allowed numbers of dimensions.
pub fn ndim_in(name: &str, ndim: usize, allowed: &[usize]) -> PyResult<()> {
    if allowed.contains(&ndim) {
        Ok(())
    } else {
        Err(PyValueError::new_err(format!(
            "{name}: expected an array with {} dimensions, got {ndim}",
            allowed
                .iter()
                .map(|d| d.to_string())
                .collect::<Vec<_>>()
                .join(" or ")
        )))
    }
}

/// Checks that an array is C-contiguous.
pub fn c_contiguous<T: numpy::Element>(
    name: &str,
    arr: &PyReadonlyArrayDyn<'_, T>,
) -> PyResult<()> {
    if arr.is_c_contiguous() {
        Ok(())
    } else {
        Err(PyValueError::new_err(format!(
            "{name}: expected a C-contiguous array (use numpy.ascontiguousarray)"
        )))
    }
}

/// Checks that every value of a float slice is finite.
pub fn finite(name: &str, values: &[f64]) -> PyResult<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(PyValueError::new_err(format!(
            "{name}: expected finite values, found {} at flat index {i}",
            values[i]
        ))),
    }
}

/// Checks that every value of an f32 slice is finite.
pub fn finite_f32(name: &str, values: &[f32]) -> PyResult<()> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(PyValueError::new_err(format!(
            "{name}: expected finite values, found {} at flat index {i}",
            values[i]
        ))),
    }
}

/// The `ValueError` of an output array that cannot be borrowed for writing.
pub fn borrow_error(name: &str, e: numpy::BorrowError) -> PyErr {
    PyValueError::new_err(format!(
        "{name}: {e} (arrays must be distinct and writeable)"
    ))
}

/// Turns an error of a pure crate into a Python `ValueError`.
pub fn value_error<E: std::fmt::Display>(e: E) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Casts `obj` to a numpy array of element type `T` (`dtype` names it in the message), or raises
/// TypeError naming the argument and the dtype found.
pub fn array_of<'py, T: numpy::Element>(
    name: &str,
    dtype: &str,
    obj: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, numpy::PyArrayDyn<T>>> {
    match obj.cast::<numpy::PyArrayDyn<T>>() {
        Ok(a) => Ok(a.clone()),
        Err(_) => {
            let found = match obj.cast::<numpy::PyUntypedArray>() {
                Ok(a) => format!("an array of {}", a.dtype()),
                Err(_) => format!("{}", obj.get_type().name()?),
            };
            Err(pyo3::exceptions::PyTypeError::new_err(format!(
                "{name}: expected a numpy array of {dtype}, got {found}"
            )))
        }
    }
}

/// Checks an array's shape against `expected` (None = any size on that axis).
pub fn shape_is(name: &str, shape: &[usize], expected: &[Option<usize>]) -> PyResult<()> {
    let ok = shape.len() == expected.len()
        && shape
            .iter()
            .zip(expected)
            .all(|(s, e)| e.is_none_or(|e| e == *s));
    if ok {
        Ok(())
    } else {
        let want: Vec<String> = expected
            .iter()
            .map(|e| e.map_or("any".to_string(), |v| v.to_string()))
            .collect();
        Err(PyValueError::new_err(format!(
            "{name}: expected shape ({}), got {shape:?}",
            want.join(", ")
        )))
    }
}
