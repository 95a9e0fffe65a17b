//! The thin pyo3 layer: validate and convert, call the core with the GIL
//! released, return numpy arrays (allocated once and handed over without a
//! copy, or the caller's `out=` buffers).
//!
//! Accepted dtypes: trajectories and positions float32; edge labels uint8;
//! node metadata any of (u)int8/16/32/64, float32/64; index arrays
//! (samples, starts, permutations) any integer dtype with values in
//! `0..2**32`. Large arrays must be C-contiguous. Wrong types raise
//! `TypeError`, wrong shapes, contiguity or values `ValueError`; every check
//! runs before any work, so the core never panics on bad input.

use numpy::ndarray::IxDyn;
use numpy::{
    dtype, Element, IntoPyArray, PyArray1, PyArray2, PyArrayDescrMethods, PyArrayDyn,
    PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArray, PyUntypedArrayMethods,
};
use pyo3::exceptions::{PyTypeError, PyValueError};
use pyo3::prelude::*;

use crate::error::PipelineError;
use crate::gather::{self as core_gather, Layout};
use crate::gru_rollout::{GruRollout, GruWeights, RolloutEdges, RolloutInput};
use crate::{permute, shuffle, windows as core_windows};

type F32Array<'py> = Bound<'py, PyArrayDyn<f32>>;

fn value_err(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

impl From<PipelineError> for PyErr {
    fn from(e: PipelineError) -> PyErr {
        value_err(e)
    }
}

/// An integer argument in `0..=max`, else `ValueError` naming it.
fn uint(name: &str, v: i128, max: u64) -> PyResult<u64> {
    if v < 0 || v > max as i128 {
        return Err(PyValueError::new_err(format!(
            "{name} must be in 0..={max}, got {v}"
        )));
    }
    Ok(v as u64)
}

fn size(name: &str, v: i128) -> PyResult<usize> {
    Ok(uint(name, v, u32::MAX as u64)? as usize)
}

fn untyped<'a, 'py>(
    obj: &'a Bound<'py, PyAny>,
    name: &str,
) -> PyResult<&'a Bound<'py, PyUntypedArray>> {
    obj.cast::<PyUntypedArray>().map_err(|_| {
        let ty = obj
            .get_type()
            .name()
            .map(|n| n.to_string())
            .unwrap_or_default();
        PyTypeError::new_err(format!("{name} must be a numpy.ndarray, got {ty}"))
    })
}

fn dtype_name(arr: &Bound<'_, PyUntypedArray>) -> String {
    arr.dtype()
        .str()
        .map(|s| s.to_string())
        .unwrap_or_else(|_| "?".into())
}

fn check_ndim(arr: &Bound<'_, PyUntypedArray>, name: &str, axes: &str) -> PyResult<()> {
    let want = axes.split(',').count();
    if arr.ndim() != want {
        return Err(PyValueError::new_err(format!(
            "{name} must have {want} dimensions [{axes}], got shape {:?}",
            arr.shape()
        )));
    }
    Ok(())
}

fn check_aligned(arr: &Bound<'_, PyUntypedArray>, name: &str) -> PyResult<()> {
    if !arr.is_aligned() {
        return Err(PyValueError::new_err(format!(
            "{name} is not aligned to its dtype (pass numpy.require({name}, requirements=\"CA\"))"
        )));
    }
    Ok(())
}

fn check_contiguous(arr: &Bound<'_, PyUntypedArray>, name: &str) -> PyResult<()> {
    if !arr.is_c_contiguous() {
        return Err(PyValueError::new_err(format!(
            "{name} must be C-contiguous (pass numpy.ascontiguousarray({name}))"
        )));
    }
    check_aligned(arr, name)
}

/// A C-contiguous `T` array of dimensions `axes` (e.g. `"S,T,N,D"`), borrowed read-only.
fn typed<'py, T: Element>(
    obj: &Bound<'py, PyAny>,
    name: &str,
    axes: &str,
    type_name: &str,
) -> PyResult<PyReadonlyArrayDyn<'py, T>> {
    let arr = untyped(obj, name)?;
    if !arr.dtype().is_equiv_to(&dtype::<T>(obj.py())) {
        return Err(PyTypeError::new_err(format!(
            "{name} must be a {type_name} array, got dtype {}",
            dtype_name(arr)
        )));
    }
    check_ndim(arr, name, axes)?;
    check_contiguous(arr, name)?;
    arr.cast::<PyArrayDyn<T>>()?
        .try_readonly()
        .map_err(|e| value_err(format!("{name} cannot be read: {e}")))
}

/// The output buffer: the caller's `out` after checking it, or a fresh array.
fn output<'py, T: Element>(
    py: Python<'py>,
    out: Option<&Bound<'py, PyAny>>,
    name: &str,
    shape: &[usize],
    type_name: &str,
) -> PyResult<Bound<'py, PyArrayDyn<T>>> {
    let Some(obj) = out else {
        // SAFETY: the output types (floats and integers) accept any bit pattern,
        // and the kernel writes every element before the array is returned (on
        // an error it is dropped unseen).
        return Ok(unsafe { PyArrayDyn::<T>::new(py, IxDyn(shape), false) });
    };
    let arr = untyped(obj, name)?;
    if !arr.dtype().is_equiv_to(&dtype::<T>(py)) {
        return Err(PyTypeError::new_err(format!(
            "{name} must be a {type_name} array, got dtype {}",
            dtype_name(arr)
        )));
    }
    if arr.shape() != shape {
        return Err(PyValueError::new_err(format!(
            "{name} must have shape {shape:?}, got {:?}",
            arr.shape()
        )));
    }
    check_contiguous(arr, name)?;
    Ok(arr.cast::<PyArrayDyn<T>>()?.clone())
}

macro_rules! with_int_dtype {
    ($arr:expr, $name:expr, $what:expr, |$t:ident| $body:expr) => {{
        let py = $arr.py();
        let d = $arr.dtype();
        if d.is_equiv_to(&dtype::<i64>(py)) {
            type $t = i64;
            $body
        } else if d.is_equiv_to(&dtype::<i32>(py)) {
            type $t = i32;
            $body
        } else if d.is_equiv_to(&dtype::<u32>(py)) {
            type $t = u32;
            $body
        } else if d.is_equiv_to(&dtype::<u64>(py)) {
            type $t = u64;
            $body
        } else if d.is_equiv_to(&dtype::<i16>(py)) {
            type $t = i16;
            $body
        } else if d.is_equiv_to(&dtype::<u16>(py)) {
            type $t = u16;
            $body
        } else if d.is_equiv_to(&dtype::<i8>(py)) {
            type $t = i8;
            $body
        } else if d.is_equiv_to(&dtype::<u8>(py)) {
            type $t = u8;
            $body
        } else {
            return Err(PyTypeError::new_err(format!(
                "{} must be {} array, got dtype {}",
                $name,
                $what,
                dtype_name($arr)
            )));
        }
    }};
}

/// An integer index array of dimensions `axes`, as u32 values (any strides).
fn indices(obj: &Bound<'_, PyAny>, name: &str, axes: &str) -> PyResult<(Vec<u32>, Vec<usize>)> {
    let arr = untyped(obj, name)?;
    check_ndim(arr, name, axes)?;
    check_aligned(arr, name)?;
    let shape = arr.shape().to_vec();
    let values = with_int_dtype!(arr, name, "an integer", |T| {
        let a = arr
            .cast::<PyArrayDyn<T>>()?
            .try_readonly()
            .map_err(value_err)?;
        let mut v = Vec::with_capacity(a.len());
        for (k, &x) in a.as_array().iter().enumerate() {
            let x = x as i128;
            if !(0..=u32::MAX as i128).contains(&x) {
                return Err(PyValueError::new_err(format!(
                    "{name} must hold indices in 0..2**32, got {x} at flat position {k}"
                )));
            }
            v.push(x as u32);
        }
        v
    });
    Ok((values, shape))
}

/// Permutations `[rows, nodes]` as u32 (checked as bijections by the core).
fn permutations(
    obj: Option<&Bound<'_, PyAny>>,
    rows: usize,
    nodes: usize,
) -> PyResult<Option<Vec<u32>>> {
    let Some(obj) = obj else { return Ok(None) };
    let (p, shape) = indices(obj, "permutations", "B,N")?;
    if shape != [rows, nodes] {
        return Err(PyValueError::new_err(format!(
            "permutations must have shape [{rows}, {nodes}] (one row per item, one entry per node), \
             got {shape:?}"
        )));
    }
    Ok(Some(p))
}

fn to_i64_array<'py>(
    py: Python<'py>,
    v: Vec<u32>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<i64>>> {
    let v: Vec<i64> = v.into_iter().map(i64::from).collect();
    v.into_pyarray(py).reshape(shape)
}

/// All windows as a `[W, 2]` uint32 array of `(sample, start)` rows, ordered by
/// sample then start; `start_max` is inclusive and defaults to `frames - length`.
#[pyfunction]
#[pyo3(signature = (samples, frames, length, stride=1, start_min=0, start_max=None))]
fn windows<'py>(
    py: Python<'py>,
    samples: i128,
    frames: i128,
    length: i128,
    stride: i128,
    start_min: i128,
    start_max: Option<i128>,
) -> PyResult<Bound<'py, PyArray2<u32>>> {
    let (samples, frames) = (size("samples", samples)?, size("frames", frames)?);
    let (length, stride) = (size("length", length)?, size("stride", stride)?);
    let start_min = size("start_min", start_min)?;
    let start_max = match start_max {
        Some(v) => size("start_max", v)?,
        None => frames.saturating_sub(length),
    };
    let w = py
        .detach(|| core_windows::windows(samples, frames, length, stride, start_min, start_max))
        .map_err(value_err)?;
    let n = w.len();
    let flat: Vec<u32> = w.iter().flat_map(|w| [w.sample, w.start]).collect();
    flat.into_pyarray(py).reshape([n, 2])
}

/// The seeded order `[n]` int64 (a permutation of `0..n`) in which epoch `epoch` visits `n`
/// items; a function of `(seed, epoch)` only (PCG64 keyed by SplitMix64).
#[pyfunction]
fn epoch_order<'py>(
    py: Python<'py>,
    n: i128,
    seed: i128,
    epoch: i128,
) -> PyResult<Bound<'py, PyArrayDyn<i64>>> {
    let n = size("n", n)?;
    let (seed, epoch) = (
        uint("seed", seed, u64::MAX)?,
        uint("epoch", epoch, u64::MAX)?,
    );
    let order = py.detach(|| shuffle::epoch_order(n as u32, seed, epoch));
    to_i64_array(py, order, &[n])
}

/// Random node permutations `[rows, n_nodes]` int64; row `r` is keyed by
/// `(seed, epoch, first_row + r)`, so any slice of an epoch's rows is produced directly.
#[pyfunction]
#[pyo3(signature = (rows, n_nodes, seed, epoch, first_row=0))]
fn node_permutations<'py>(
    py: Python<'py>,
    rows: i128,
    n_nodes: i128,
    seed: i128,
    epoch: i128,
    first_row: i128,
) -> PyResult<Bound<'py, PyArrayDyn<i64>>> {
    let (rows, n_nodes) = (size("rows", rows)?, size("n_nodes", n_nodes)?);
    let (seed, epoch) = (
        uint("seed", seed, u64::MAX)?,
        uint("epoch", epoch, u64::MAX)?,
    );
    let first_row = uint("first_row", first_row, u64::MAX - rows as u64)?;
    let p = py.detach(|| shuffle::node_permutations(rows, n_nodes, seed, epoch, first_row));
    to_i64_array(py, p, &[rows, n_nodes])
}

/// The first `n` raw outputs `[n]` uint64 of PCG64 from state `state` and increment `inc`
/// (the same numbers as numpy's `PCG64` set to that state), to check portability.
#[pyfunction]
fn pcg64_raw<'py>(
    py: Python<'py>,
    state: u128,
    inc: u128,
    n: i128,
) -> PyResult<Bound<'py, PyArray1<u64>>> {
    let n = size("n", n)?;
    let mut rng = shuffle::Pcg64::from_state(state, inc);
    Ok((0..n)
        .map(|_| rng.next_u64())
        .collect::<Vec<u64>>()
        .into_pyarray(py))
}

/// The inverse of each row of `permutations` `[R, N]`: `inv[r, p[r, i]] = i`, int64.
#[pyfunction]
fn invert_permutations<'py>(
    py: Python<'py>,
    permutations: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyArrayDyn<i64>>> {
    let (p, shape) = indices(permutations, "permutations", "R,N")?;
    let (rows, n) = (shape[0], shape[1]);
    let inv = py.detach(|| permute::invert_permutations(&p, rows, n))?;
    to_i64_array(py, inv, &shape)
}

/// Positions `[S, T, N, D]` float32 with the nodes of each sample relabelled:
/// `out[s, t, i, :] = x[s, t, permutations[s, i], :]`.
#[pyfunction]
#[pyo3(signature = (x, permutations, out=None))]
fn permute_positions<'py>(
    py: Python<'py>,
    x: &Bound<'py, PyAny>,
    permutations: &Bound<'py, PyAny>,
    out: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArrayDyn<f32>>> {
    let x = typed::<f32>(x, "x", "S,T,N,D", "float32")?;
    let shape: [usize; 4] = x.shape().try_into().expect("checked 4 dimensions");
    let p = self::permutations(Some(permutations), shape[0], shape[2])?.expect("given");
    let out = output::<f32>(py, out, "out", &shape, "float32")?;
    let mut w = out
        .try_readwrite()
        .map_err(|e| value_err(format!("out: {e}")))?;
    let (src, dst) = (x.as_slice()?, w.as_slice_mut()?);
    py.detach(|| permute::permute_nodes(src, shape, &p, dst))?;
    drop(w);
    Ok(out)
}

/// Edge labels `[S, N, N]` uint8 relabelled per sample: `out[s, i, j] = e[s, p[i], p[j]]`
/// with `p = permutations[s]` (`E' = P E P^T`).
#[pyfunction]
#[pyo3(signature = (edges, permutations, out=None))]
fn permute_edges<'py>(
    py: Python<'py>,
    edges: &Bound<'py, PyAny>,
    permutations: &Bound<'py, PyAny>,
    out: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArrayDyn<u8>>> {
    let e = typed::<u8>(edges, "edges", "S,N,N", "uint8")?;
    let shape = e.shape().to_vec();
    let (s, n) = (shape[0], shape[1]);
    if shape[2] != n {
        return Err(PyValueError::new_err(format!(
            "edges must be square [S, N, N], got {shape:?}"
        )));
    }
    let p = self::permutations(Some(permutations), s, n)?.expect("given");
    let out = output::<u8>(py, out, "out", &shape, "uint8")?;
    let mut w = out
        .try_readwrite()
        .map_err(|e| value_err(format!("out: {e}")))?;
    let (src, dst) = (e.as_slice()?, w.as_slice_mut()?);
    py.detach(|| permute::permute_edges(src, s, n, &p, dst))?;
    drop(w);
    Ok(out)
}

macro_rules! with_meta_dtype {
    ($arr:expr, $name:expr, |$t:ident| $body:expr) => {{
        let py = $arr.py();
        let d = $arr.dtype();
        if d.is_equiv_to(&dtype::<f32>(py)) {
            type $t = f32;
            $body
        } else if d.is_equiv_to(&dtype::<f64>(py)) {
            type $t = f64;
            $body
        } else {
            with_int_dtype!($arr, $name, "an integer or float", |$t| $body)
        }
    }};
}

/// Node metadata `[S, N]` (integer or float) relabelled per sample:
/// `out[s, i] = m[s, permutations[s, i]]`, same dtype.
#[pyfunction]
#[pyo3(signature = (meta, permutations, out=None))]
fn permute_node_meta<'py>(
    py: Python<'py>,
    meta: &Bound<'py, PyAny>,
    permutations: &Bound<'py, PyAny>,
    out: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let arr = untyped(meta, "meta")?;
    check_ndim(arr, "meta", "S,N")?;
    let (s, n) = (arr.shape()[0], arr.shape()[1]);
    let p = self::permutations(Some(permutations), s, n)?.expect("given");
    let result: Bound<'py, PyAny> = with_meta_dtype!(arr, "meta", |T| {
        let m = typed::<T>(meta, "meta", "S,N", "numeric")?;
        let out = output::<T>(py, out, "out", &[s, n], &dtype_name(arr))?;
        let mut w = out
            .try_readwrite()
            .map_err(|e| value_err(format!("out: {e}")))?;
        let (src, dst) = (m.as_slice()?, w.as_slice_mut()?);
        py.detach(|| permute::permute_nodes(src, [s, 1, n, 1], &p, dst))?;
        drop(w);
        out.into_any()
    });
    Ok(result)
}

/// A batch of windows in the model layout: positions `[S, T, N, D]` and actions `[S, T, F]`
/// (float32) with `samples[b]`, `starts[b]` and `length` L give `(positions [B, N, L, D],
/// actions [B, L, F])`, nodes relabelled by `permutations` `[B, N]` when given.
#[pyfunction]
#[pyo3(signature = (positions, actions, samples, starts, length, permutations=None,
                    out_positions=None, out_actions=None))]
#[allow(clippy::too_many_arguments)]
fn gather<'py>(
    py: Python<'py>,
    positions: &Bound<'py, PyAny>,
    actions: &Bound<'py, PyAny>,
    samples: &Bound<'py, PyAny>,
    starts: &Bound<'py, PyAny>,
    length: i128,
    permutations: Option<&Bound<'py, PyAny>>,
    out_positions: Option<&Bound<'py, PyAny>>,
    out_actions: Option<&Bound<'py, PyAny>>,
) -> PyResult<(F32Array<'py>, F32Array<'py>)> {
    let length = size("length", length)?;
    let pos = typed::<f32>(positions, "positions", "S,T,N,D", "float32")?;
    let act = typed::<f32>(actions, "actions", "S,T,F", "float32")?;
    let (ps, as_) = (pos.shape(), act.shape());
    if ps[..2] != as_[..2] {
        return Err(PyValueError::new_err(format!(
            "positions [S, T, N, D] = {ps:?} and actions [S, T, F] = {as_:?} disagree on S, T"
        )));
    }
    let layout = Layout {
        samples: ps[0],
        frames: ps[1],
        nodes: ps[2],
        dim: ps[3],
        features: as_[2],
    };
    let (samples, _) = indices(samples, "samples", "B")?;
    let (starts, _) = indices(starts, "starts", "B")?;
    let b = samples.len();
    if starts.len() != b {
        return Err(PyValueError::new_err(format!(
            "samples and starts must have the same length, got {b} and {}",
            starts.len()
        )));
    }
    let perms = self::permutations(permutations, b, layout.nodes)?;
    let out_p = output::<f32>(
        py,
        out_positions,
        "out_positions",
        &[b, layout.nodes, length, layout.dim],
        "float32",
    )?;
    let out_a = output::<f32>(
        py,
        out_actions,
        "out_actions",
        &[b, length, layout.features],
        "float32",
    )?;
    let mut wp = out_p
        .try_readwrite()
        .map_err(|e| value_err(format!("out_positions: {e}")))?;
    let mut wa = out_a
        .try_readwrite()
        .map_err(|e| value_err(format!("out_actions: {e}")))?;
    let (src_p, src_a) = (pos.as_slice()?, act.as_slice()?);
    let (dst_p, dst_a) = (wp.as_slice_mut()?, wa.as_slice_mut()?);
    py.detach(|| {
        core_gather::gather_windows(
            src_p,
            src_a,
            &layout,
            &samples,
            &starts,
            length,
            perms.as_deref(),
            dst_p,
            dst_a,
        )
    })?;
    drop((wp, wa));
    Ok((out_p, out_a))
}

/// Edge labels `[S, N, N]` uint8 of the batch's samples `[B]` as `[B, N, N]`,
/// relabelled by `permutations` `[B, N]` when given (`out[b, i, j] = e[s_b, p_b[i], p_b[j]]`).
#[pyfunction]
#[pyo3(signature = (edges, samples, permutations=None, out=None))]
fn gather_edges<'py>(
    py: Python<'py>,
    edges: &Bound<'py, PyAny>,
    samples: &Bound<'py, PyAny>,
    permutations: Option<&Bound<'py, PyAny>>,
    out: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyArrayDyn<u8>>> {
    let e = typed::<u8>(edges, "edges", "S,N,N", "uint8")?;
    let shape = e.shape().to_vec();
    let (s_total, n) = (shape[0], shape[1]);
    if shape[2] != n {
        return Err(PyValueError::new_err(format!(
            "edges must be square [S, N, N], got {shape:?}"
        )));
    }
    let (samples, _) = indices(samples, "samples", "B")?;
    let b = samples.len();
    let perms = self::permutations(permutations, b, n)?;
    let out = output::<u8>(py, out, "out", &[b, n, n], "uint8")?;
    let mut w = out
        .try_readwrite()
        .map_err(|e| value_err(format!("out: {e}")))?;
    let (src, dst) = (e.as_slice()?, w.as_slice_mut()?);
    py.detach(|| core_gather::gather_edges(src, s_total, n, &samples, perms.as_deref(), dst))?;
    drop(w);
    Ok(out)
}

/// The number of threads the parallel kernels use (rayon's global pool;
/// `RAYON_NUM_THREADS` sets it before the first call).
#[pyfunction]
fn num_threads() -> usize {
    rayon::current_num_threads()
}

/// Which path the int8 products take in this process: ``"amx"``, ``"avx512-vnni"`` or
/// ``"portable"`` (the same integers on each). Chosen once: the fastest the CPU has, or
/// a slower one named by the environment variable ``SMGRAPH_INT8_PATH``.
#[pyfunction]
fn int8_path() -> &'static str {
    crate::qgemm::gemm_path().name()
}

/// The eval-mode rollout of an NRI GRU decoder with int8 products, in one call
/// (``smgraph.models.nri_inference.NativeRollout`` builds and drives it).
///
/// ``Int8GruRollout(fused_w [H, (2t+1)H], fused_b [(2t+1)H], second_w [t, H, H],
/// second_b [t, H], gates_w [H, 3H], fc2_w [H, H], fc2_b [H], fc3_w [H, D],
/// fc3_b [D], w_state [S, 3H], velocity)``, all float32; the weights are
/// quantised per output channel and packed once.
#[pyclass(frozen, module = "smgraph._native")]
struct Int8GruRollout {
    inner: GruRollout,
}

#[pymethods]
impl Int8GruRollout {
    #[new]
    #[pyo3(signature = (fused_w, fused_b, second_w, second_b, gates_w, fc2_w, fc2_b, fc3_w,
                        fc3_b, w_state, velocity))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        fused_w: &Bound<'_, PyAny>,
        fused_b: &Bound<'_, PyAny>,
        second_w: &Bound<'_, PyAny>,
        second_b: &Bound<'_, PyAny>,
        gates_w: &Bound<'_, PyAny>,
        fc2_w: &Bound<'_, PyAny>,
        fc2_b: &Bound<'_, PyAny>,
        fc3_w: &Bound<'_, PyAny>,
        fc3_b: &Bound<'_, PyAny>,
        w_state: &Bound<'_, PyAny>,
        velocity: bool,
    ) -> PyResult<Self> {
        let f32s = |obj, name, axes| typed::<f32>(obj, name, axes, "float32");
        let fw = f32s(fused_w, "fused_w", "H,W")?;
        let (h, width) = (fw.shape()[0], fw.shape()[1]);
        if h == 0 || width % h != 0 || (width / h) % 2 != 1 {
            return Err(PyValueError::new_err(format!(
                "fused_w must be [H, (2t + 1) H] (t message-carrying edge types), got {:?}",
                fw.shape()
            )));
        }
        let types = (width / h - 1) / 2;
        let f3 = f32s(fc3_w, "fc3_w", "H,D")?;
        let dims = f3.shape()[1];
        let (fb, sw, sb) = (
            f32s(fused_b, "fused_b", "W")?,
            f32s(second_w, "second_w", "T,H,H")?,
            f32s(second_b, "second_b", "T,H")?,
        );
        let (gw, w2, b2, b3, ws) = (
            f32s(gates_w, "gates_w", "H,G")?,
            f32s(fc2_w, "fc2_w", "H,H")?,
            f32s(fc2_b, "fc2_b", "H")?,
            f32s(fc3_b, "fc3_b", "D")?,
            f32s(w_state, "w_state", "S,G")?,
        );
        let weights = GruWeights {
            fused_w: fw.as_slice()?,
            fused_b: fb.as_slice()?,
            second_w: sw.as_slice()?,
            second_b: sb.as_slice()?,
            gates_w: gw.as_slice()?,
            fc2_w: w2.as_slice()?,
            fc2_b: b2.as_slice()?,
            fc3_w: f3.as_slice()?,
            fc3_b: b3.as_slice()?,
            w_state: ws.as_slice()?,
        };
        Ok(Int8GruRollout {
            inner: GruRollout::new(&weights, h, types, dims, velocity)?,
        })
    }

    /// Hidden size H.
    #[getter]
    fn hid(&self) -> usize {
        self.inner.hid
    }

    /// Message-carrying edge types t.
    #[getter]
    fn types(&self) -> usize {
        self.inner.types
    }

    /// Position dimensions D.
    #[getter]
    fn dims(&self) -> usize {
        self.inner.dims
    }

    /// ``run(frames [burn_in, BN, D], gi_act [total, B, 3H], agg0 [BN, H], send [M],
    /// recv [M], starts [t + 1], nodes, steps) -> predictions [BN, steps, D]`` float32:
    /// the given frames, the action part of the input gates (with their bias) per step
    /// and graph, the zero state's messages, the message edges sorted by type (type k
    /// is ``starts[k]:starts[k + 1]``), n nodes per graph (total = burn_in - 1 + steps).
    /// ``threads`` > 1 rolls out groups of graphs in parallel (rayon's pool; the same
    /// predictions bit for bit; within a type the edges must then be in graph order).
    #[pyo3(signature = (frames, gi_act, agg0, send, recv, starts, nodes, steps, threads=1))]
    #[allow(clippy::too_many_arguments)]
    fn run<'py>(
        &self,
        py: Python<'py>,
        frames: &Bound<'py, PyAny>,
        gi_act: &Bound<'py, PyAny>,
        agg0: &Bound<'py, PyAny>,
        send: &Bound<'py, PyAny>,
        recv: &Bound<'py, PyAny>,
        starts: Vec<usize>,
        nodes: i128,
        steps: i128,
        threads: i128,
    ) -> PyResult<F32Array<'py>> {
        let (nodes, steps) = (size("nodes", nodes)?, size("steps", steps)?);
        let threads = size("threads", threads)?;
        let fr = typed::<f32>(frames, "frames", "L,BN,D", "float32")?;
        let gi = typed::<f32>(gi_act, "gi_act", "S,B,G", "float32")?;
        let a0 = typed::<f32>(agg0, "agg0", "BN,H", "float32")?;
        let (burn_in, bn) = (fr.shape()[0], fr.shape()[1]);
        let (send, _) = indices(send, "send", "M")?;
        let (recv, _) = indices(recv, "recv", "M")?;
        let (f, g, a) = (fr.as_slice()?, gi.as_slice()?, a0.as_slice()?);
        let inp = RolloutInput {
            frames: f,
            burn_in,
            bn,
            nodes,
            gi_act: g,
            agg0: a,
            edges: RolloutEdges {
                send: &send,
                recv: &recv,
                starts: &starts,
            },
            steps,
        };
        let inner = &self.inner;
        let preds = py.detach(|| inner.run_parallel(&inp, threads))?;
        preds.into_pyarray(py).reshape(vec![bn, steps, inner.dims])
    }
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_function(wrap_pyfunction!(windows, m)?)?;
    m.add_function(wrap_pyfunction!(epoch_order, m)?)?;
    m.add_function(wrap_pyfunction!(node_permutations, m)?)?;
    m.add_function(wrap_pyfunction!(pcg64_raw, m)?)?;
    m.add_function(wrap_pyfunction!(invert_permutations, m)?)?;
    m.add_function(wrap_pyfunction!(permute_positions, m)?)?;
    m.add_function(wrap_pyfunction!(permute_edges, m)?)?;
    m.add_function(wrap_pyfunction!(permute_node_meta, m)?)?;
    m.add_function(wrap_pyfunction!(gather, m)?)?;
    m.add_function(wrap_pyfunction!(gather_edges, m)?)?;
    m.add_function(wrap_pyfunction!(num_threads, m)?)?;
    m.add_function(wrap_pyfunction!(int8_path, m)?)?;
    m.add_class::<Int8GruRollout>()?;
    Ok(())
}
