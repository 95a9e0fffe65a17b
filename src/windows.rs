//! Windows over trajectories: the `(sample, start)` pairs of every window of
//! `length` frames whose start lies in an allowed range.

/// One window: trajectory index and first frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Window {
    pub sample: u32,
    pub start: u32,
}

/// Errors of window enumeration.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum WindowError {
    ZeroLength,
    ZeroStride,
    /// `start_min..=start_max` is empty or a window from `start_max` runs past the end.
    OutOfRange {
        start_min: usize,
        start_max: usize,
        length: usize,
        frames: usize,
    },
}

impl std::fmt::Display for WindowError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            WindowError::ZeroLength => write!(f, "window length must be >= 1"),
            WindowError::ZeroStride => write!(f, "stride must be >= 1"),
            WindowError::OutOfRange { start_min, start_max, length, frames } => write!(
                f,
                "window starts {start_min}..={start_max} of length {length} do not fit in {frames} frames \
                 (need start_min <= start_max and start_max + length <= frames)"
            ),
        }
    }
}

impl std::error::Error for WindowError {}

/// Every window of `length` frames starting at `start_min, start_min + stride, ..` up to
/// `start_max` (inclusive), for each of `samples` trajectories of `frames` frames.
/// Ordered by sample, then start.
pub fn windows(
    samples: usize,
    frames: usize,
    length: usize,
    stride: usize,
    start_min: usize,
    start_max: usize,
) -> Result<Vec<Window>, WindowError> {
    if length == 0 {
        return Err(WindowError::ZeroLength);
    }
    if stride == 0 {
        return Err(WindowError::ZeroStride);
    }
    if start_min > start_max || start_max + length > frames {
        return Err(WindowError::OutOfRange {
            start_min,
            start_max,
            length,
            frames,
        });
    }
    let per_sample = (start_max - start_min) / stride + 1;
    let mut out = Vec::with_capacity(samples * per_sample);
    for s in 0..samples {
        for k in 0..per_sample {
            out.push(Window {
                sample: s as u32,
                start: (start_min + k * stride) as u32,
            });
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn enumerates_in_order() {
        let w = windows(2, 10, 4, 3, 0, 6).unwrap();
        let got: Vec<(u32, u32)> = w.iter().map(|w| (w.sample, w.start)).collect();
        assert_eq!(got, vec![(0, 0), (0, 3), (0, 6), (1, 0), (1, 3), (1, 6)]);
    }

    #[test]
    fn rejects_windows_past_the_end() {
        assert!(matches!(
            windows(1, 10, 5, 1, 0, 6),
            Err(WindowError::OutOfRange { .. })
        ));
        assert_eq!(windows(1, 10, 0, 1, 0, 0), Err(WindowError::ZeroLength));
        assert_eq!(windows(1, 10, 1, 0, 0, 0), Err(WindowError::ZeroStride));
    }
}
