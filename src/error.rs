//! The errors of the native kernels (permute, gather, the int8 rollout): every
//! input they reject, with the numbers needed to explain why.

/// An input the native kernels reject. Checked before any work, so the kernels
/// never panic on bad input.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum PipelineError {
    /// A buffer's length does not match the shape it is used with.
    Length {
        name: &'static str,
        expected: usize,
        got: usize,
    },
    /// Row `row` of a `[rows, n]` permutation array is not a bijection of `0..n`.
    NotAPermutation {
        name: &'static str,
        row: usize,
        n: usize,
    },
    /// Item `item` names trajectory `sample`, but there are only `samples`.
    SampleOutOfRange {
        item: usize,
        sample: usize,
        samples: usize,
    },
    /// Item `item`'s window `start..start + length` runs past `frames` frames.
    WindowOutOfRange {
        item: usize,
        start: usize,
        length: usize,
        frames: usize,
    },
    /// A shape's element count overflows `usize`.
    TooLarge { name: &'static str },
    /// `name[item] = index`, but it must be below `bound`.
    IndexOutOfRange {
        name: &'static str,
        item: usize,
        index: usize,
        bound: usize,
    },
    /// A size or a list of offsets that cannot describe the data (`detail` says why).
    Shape { name: &'static str, detail: String },
}

impl std::fmt::Display for PipelineError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PipelineError::Length { name, expected, got } => {
                write!(f, "{name} has {got} elements, expected {expected} from the shape")
            }
            PipelineError::NotAPermutation { name, row, n } => {
                write!(f, "{name} row {row} is not a permutation of 0..{n} (each index exactly once)")
            }
            PipelineError::SampleOutOfRange { item, sample, samples } => write!(
                f,
                "samples[{item}] = {sample} is out of range: there are {samples} samples (0..={})",
                samples.saturating_sub(1)
            ),
            PipelineError::WindowOutOfRange { item, start, length, frames } => write!(
                f,
                "starts[{item}] = {start} with window length {length} runs past the {frames} frames \
                 (need start + length <= {frames})"
            ),
            PipelineError::TooLarge { name } => write!(f, "{name} is too large to index"),
            PipelineError::IndexOutOfRange { name, item, index, bound } => write!(
                f,
                "{name}[{item}] = {index} is out of range (must be below {bound})"
            ),
            PipelineError::Shape { name, detail } => write!(f, "{name}: {detail}"),
        }
    }
}

impl std::error::Error for PipelineError {}

/// The product of `dims`, or `TooLarge` on overflow.
pub(crate) fn numel(name: &'static str, dims: &[usize]) -> Result<usize, PipelineError> {
    dims.iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or(PipelineError::TooLarge { name })
}

/// `Ok` if `buf_len == product(dims)`.
pub(crate) fn check_len(
    name: &'static str,
    buf_len: usize,
    dims: &[usize],
) -> Result<usize, PipelineError> {
    let expected = numel(name, dims)?;
    if buf_len != expected {
        return Err(PipelineError::Length {
            name,
            expected,
            got: buf_len,
        });
    }
    Ok(expected)
}
