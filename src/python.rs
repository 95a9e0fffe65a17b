//! The thin pyo3 layer: validate and convert, call the core, return numpy arrays.

use numpy::{IntoPyArray, PyArray2, PyArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::windows as core_windows;

/// All windows as a `[W, 2]` uint32 array of `(sample, start)` rows.
#[pyfunction]
#[pyo3(signature = (samples, frames, length, stride=1, start_min=0, start_max=None))]
fn windows<'py>(
    py: Python<'py>,
    samples: usize,
    frames: usize,
    length: usize,
    stride: usize,
    start_min: usize,
    start_max: Option<usize>,
) -> PyResult<Bound<'py, PyArray2<u32>>> {
    let start_max = start_max.unwrap_or_else(|| frames.saturating_sub(length));
    let w = py
        .detach(|| core_windows::windows(samples, frames, length, stride, start_min, start_max))
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    let n = w.len();
    let flat: Vec<u32> = w.iter().flat_map(|w| [w.sample, w.start]).collect();
    flat.into_pyarray(py).reshape([n, 2])
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(windows, m)?)?;
    Ok(())
}
