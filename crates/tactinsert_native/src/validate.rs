//! Input checks shared by all bindings: every failure names the argument, says what it got and
//! what is accepted. Scalars and objects arrive as [`Arg`] (a conversion that cannot fail), so
//! that the check in the function body, not pyo3's conversion, reports a bad value.

use numpy::{PyReadonlyArrayDyn, PyUntypedArray, PyUntypedArrayMethods};
use pyo3::exceptions::{PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyFloat, PyInt};
use std::panic::{catch_unwind, AssertUnwindSafe};

/// The largest number of elements an array argument may declare (2^40, beyond any frame batch
/// this machine can hold), so that a shape's products cannot overflow.
pub const MAX_ELEMENTS: usize = 1 << 40;

/// A Python argument converted in the function body: the value, or a description of the object
/// that could not be converted (its type and value).
pub struct Arg<T>(Result<T, String>);

impl<T> Arg<T> {
    /// The default of an optional argument.
    pub const fn of(v: T) -> Self {
        Arg(Ok(v))
    }
    /// The value, or a TypeError naming `name`, the `expected` kind and what was passed.
    pub fn get(self, name: &str, expected: &str) -> PyResult<T> {
        self.0.map_err(|found| {
            PyTypeError::new_err(format!("{name}: expected {expected}, got {found}"))
        })
    }
}

impl<'a, 'py, T: FromPyObject<'a, 'py>> FromPyObject<'a, 'py> for Arg<T> {
    type Error = std::convert::Infallible;
    fn extract(obj: pyo3::Borrowed<'a, 'py, PyAny>) -> Result<Self, Self::Error> {
        Ok(Arg(obj.extract::<T>().map_err(|_| describe(&obj))))
    }
}

/// A short description of a Python object for error messages: its type and a truncated repr,
/// or the dtype and shape of an array.
pub fn describe(obj: &Bound<'_, PyAny>) -> String {
    if let Ok(a) = obj.cast::<PyUntypedArray>() {
        return format!("an array of {} shaped {}", a.dtype(), shape_str(a.shape()));
    }
    let ty = obj
        .get_type()
        .name()
        .map(|n| n.to_string())
        .unwrap_or_else(|_| "?".into());
    let mut r = obj
        .repr()
        .map(|r| r.to_string())
        .unwrap_or_else(|_| "?".into());
    if r.chars().count() > 40 {
        r = r.chars().take(37).collect::<String>() + "...";
    }
    format!("{ty} {r}")
}

/// A Python integer argument (an int, or an object with `__index__`): its value, or a
/// description of what was passed and whether it was an integer (out of range) at all.
pub struct Int(Result<i128, (String, bool)>);

impl Int {
    /// The default of an optional argument.
    pub const fn of(v: i128) -> Self {
        Int(Ok(v))
    }
}

impl<'a, 'py> FromPyObject<'a, 'py> for Int {
    type Error = std::convert::Infallible;
    fn extract(obj: pyo3::Borrowed<'a, 'py, PyAny>) -> Result<Self, Self::Error> {
        if obj.is_instance_of::<PyFloat>() {
            return Ok(Int(Err((describe(&obj), false))));
        }
        // A Python int that does not fit is out of range; anything else is no integer.
        Ok(Int(obj.extract::<i128>().map_err(|_| {
            (describe(&obj), obj.is_instance_of::<PyInt>())
        })))
    }
}

/// The value of `arg` in `lo..=hi`: TypeError for a non-integer, ValueError outside the range,
/// both naming `name` and the range.
pub fn int_in(name: &str, arg: Int, lo: i128, hi: i128) -> PyResult<i128> {
    let range = format!("an integer in [{lo}, {hi}]");
    match arg.0 {
        Ok(v) if (lo..=hi).contains(&v) => Ok(v),
        Ok(v) => Err(PyValueError::new_err(format!(
            "{name}: expected {range}, got {v}"
        ))),
        Err((found, true)) => Err(PyValueError::new_err(format!(
            "{name}: expected {range}, got {found}"
        ))),
        Err((found, false)) => Err(PyTypeError::new_err(format!(
            "{name}: expected {range}, got {found}"
        ))),
    }
}

/// [`int_in`] as a `usize` (`hi` must fit one).
pub fn usize_in(name: &str, arg: Int, lo: usize, hi: usize) -> PyResult<usize> {
    int_in(name, arg, lo as i128, hi as i128).map(|v| v as usize)
}

/// [`int_in`] over the whole `u64` range (seeds and noise keys).
pub fn u64_arg(name: &str, arg: Int) -> PyResult<u64> {
    int_in(name, arg, 0, u64::MAX as i128).map(|v| v as u64)
}

/// A real number (int or float) in `lo..=hi` (finite); TypeError for other types, ValueError
/// outside the range.
pub fn float_in(name: &str, arg: Arg<f64>, lo: f64, hi: f64) -> PyResult<f64> {
    let expected = format!("a finite number in [{lo}, {hi}]");
    let v = arg.get(name, &expected)?;
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(v)
    } else {
        Err(PyValueError::new_err(format!(
            "{name}: expected {expected}, got {v}"
        )))
    }
}

/// A shape as numpy writes it: `(480, 640, 3)`, `(5,)`.
pub fn shape_str(shape: &[usize]) -> String {
    match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(|s| s.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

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

/// The `ValueError` of an output array that cannot be borrowed for writing.
pub fn borrow_error(name: &str, e: numpy::BorrowError) -> PyErr {
    PyValueError::new_err(format!(
        "{name}: {e} (output arrays must be writeable and share no memory with each other)"
    ))
}

/// Turns an error of a pure crate into a Python `ValueError`.
pub fn value_error<E: std::fmt::Display>(e: E) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Casts `obj` to a numpy array of element type `T` (`dtype` names it in the message), or raises
/// TypeError naming the argument and what was found.
pub fn array_of<'py, T: numpy::Element>(
    name: &str,
    dtype: &str,
    obj: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, numpy::PyArrayDyn<T>>> {
    match obj.cast::<numpy::PyArrayDyn<T>>() {
        Ok(a) => Ok(a.clone()),
        Err(_) => Err(PyTypeError::new_err(format!(
            "{name}: expected a numpy array of {dtype}, got {}",
            describe(obj)
        ))),
    }
}

/// Checks an array's shape against `expected` (None = any size on that axis) and bounds its
/// number of elements by [`MAX_ELEMENTS`].
pub fn shape_is(name: &str, shape: &[usize], expected: &[Option<usize>]) -> PyResult<()> {
    let ok = shape.len() == expected.len()
        && shape
            .iter()
            .zip(expected)
            .all(|(s, e)| e.is_none_or(|e| e == *s));
    if ok {
        elements_at_most(name, shape)
    } else {
        let want: Vec<String> = expected
            .iter()
            .map(|e| e.map_or("any".to_string(), |v| v.to_string()))
            .collect();
        Err(PyValueError::new_err(format!(
            "{name}: expected shape ({}), got {}",
            want.join(", "),
            shape_str(shape)
        )))
    }
}

/// Checks that a shape declares at most [`MAX_ELEMENTS`] elements (without overflowing).
pub fn elements_at_most(name: &str, shape: &[usize]) -> PyResult<()> {
    let n = shape
        .iter()
        .try_fold(1usize, |acc, &s| acc.checked_mul(s))
        .filter(|&n| n <= MAX_ELEMENTS);
    match n {
        Some(_) => Ok(()),
        None => Err(PyValueError::new_err(format!(
            "{name}: shape {shape:?} declares more than {MAX_ELEMENTS} elements"
        ))),
    }
}

/// Runs `f`, turning a panic into an error that says where it happened (a panic is a defect of
/// the native code, never a message for bad input: the checks above come first).
pub fn no_panic<T, E>(
    what: &str,
    f: impl FnOnce() -> Result<T, E>,
) -> Result<Result<T, E>, String> {
    catch_unwind(AssertUnwindSafe(f)).map_err(|p| {
        let msg = p
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "no message".into());
        format!("{what}: internal error in the native code ({msg}); please report it")
    })
}

/// [`no_panic`] with the errors turned into Python exceptions: RuntimeError for a panic in
/// `what`, ValueError for an error of the pure crate, prefixed with the argument `arg` that it
/// is about.
pub fn guarded<T, E: std::fmt::Display>(
    what: &str,
    arg: &str,
    f: impl FnOnce() -> Result<T, E>,
) -> PyResult<T> {
    match no_panic(what, f) {
        Ok(r) => r.map_err(|e| PyValueError::new_err(format!("{arg}: {e}"))),
        Err(msg) => Err(PyRuntimeError::new_err(msg)),
    }
}

#[cfg(test)]
mod tests {
    use super::no_panic;

    #[test]
    fn a_panic_becomes_an_error_naming_the_function() {
        let r: Result<Result<(), String>, String> =
            no_panic("track", || panic!("index out of bounds"));
        let msg = r.unwrap_err();
        assert!(msg.starts_with("track: internal error"), "{msg}");
        assert!(msg.contains("index out of bounds"), "{msg}");
        let formatted: Result<Result<(), String>, String> =
            no_panic("render", || panic!("{} of {}", 3, 4));
        assert!(formatted.unwrap_err().contains("3 of 4"));
    }

    #[test]
    fn results_pass_through() {
        assert_eq!(no_panic("f", || Ok::<_, String>(7)), Ok(Ok(7)));
        assert_eq!(
            no_panic("f", || Err::<u8, _>("bad".to_string())),
            Ok(Err("bad".to_string()))
        );
    }
}
