//! The batch gather: copy a batch of windows out of the stored trajectories
//! into contiguous buffers in the model's layout, optionally relabelling the
//! nodes of each item on the way, in parallel over batch items.
//!
//! Shapes (all C order, row-major):
//! - positions `[S, T, N, D]`, actions `[S, T, F]`, edges `[S, N, N]`;
//! - a batch of `B` windows: `samples[b]`, `starts[b]`, a common `length` L;
//! - outputs positions `[B, N, L, D]`, actions `[B, L, F]`, edges `[B, N, N]`:
//!   `out_pos[b, i, l, :] = pos[samples[b], starts[b] + l, p_b[i], :]`,
//!   `out_act[b, l, :] = act[samples[b], starts[b] + l, :]`,
//!   `out_edges[b, i, j] = edges[samples[b], p_b[i], p_b[j]]`,
//!   with `p_b = perms[b]` (the identity without `perms`).

use rayon::prelude::*;

use crate::error::{check_len, PipelineError};
use crate::permute::{check_permutations, relabel_matrix};

/// Items below this many output bytes per rayon task are not split further:
/// small batches run on one thread instead of paying for the fork.
const MIN_TASK_BYTES: usize = 256 * 1024;

/// The shape of the stored trajectories.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Layout {
    /// S: trajectories.
    pub samples: usize,
    /// T: frames per trajectory.
    pub frames: usize,
    /// N: nodes.
    pub nodes: usize,
    /// D: coordinates per node.
    pub dim: usize,
    /// F: action channels per frame.
    pub features: usize,
}

/// Check every window of the batch against the layout.
pub fn check_windows(
    layout: &Layout,
    samples: &[u32],
    starts: &[u32],
    length: usize,
) -> Result<(), PipelineError> {
    check_len("starts", starts.len(), &[samples.len()])?;
    for (item, (&s, &t)) in samples.iter().zip(starts).enumerate() {
        if s as usize >= layout.samples {
            return Err(PipelineError::SampleOutOfRange {
                item,
                sample: s as usize,
                samples: layout.samples,
            });
        }
        if t as usize + length > layout.frames {
            return Err(PipelineError::WindowOutOfRange {
                item,
                start: t as usize,
                length,
                frames: layout.frames,
            });
        }
    }
    Ok(())
}

/// `f(k, chunk)` for every `item`-sized chunk `k` of `out`: on the calling thread
/// when the buffer holds less than two tasks' worth (rayon would hand the one task
/// to a pool thread and wait), else in parallel, tasks of at least `MIN_TASK_BYTES`.
fn for_each_item<T: Send, F>(out: &mut [T], item: usize, f: F)
where
    F: Fn(usize, &mut [T]) + Sync + Send,
{
    let min = (MIN_TASK_BYTES / (item * std::mem::size_of::<T>()).max(1)).max(1);
    if out.len() / item < 2 * min {
        out.chunks_mut(item).enumerate().for_each(|(k, c)| f(k, c));
    } else {
        out.par_chunks_mut(item)
            .with_min_len(min)
            .enumerate()
            .for_each(|(k, c)| f(k, c));
    }
}

/// One item's positions for `D = 3`, the common case: `dst[i, l, :] =
/// all[base + ((start + l) * nodes + p[i]) * 3 ..][..3]`, where `all` is the
/// whole positions buffer and `base` the offset of the item's trajectory.
///
/// Each 3-float element moves as one 16-byte load and store: the store's
/// fourth float lands in the next element's slot, which is written right
/// after (addresses only increase), so only the item's last element is
/// stored exactly; the load's fourth float must exist in `all`, so the one
/// window that ends at the very end of `all` takes the exact path.
#[inline(always)]
fn gather_item_d3(
    all: &[f32],
    base: usize,
    nodes: usize,
    start: usize,
    length: usize,
    perm: Option<&[u32]>,
    dst: &mut [f32],
) {
    let row = nodes * 3;
    let first = base + start * row;
    let end = first + length * row;
    assert!(end <= all.len() && dst.len() == nodes * length * 3);
    if let Some(p) = perm {
        assert!(p.len() == nodes && p.iter().all(|&v| (v as usize) < nodes));
    }
    if end == all.len() || dst.is_empty() {
        return gather_item_fixed::<3>(&all[base..], nodes, start, length, perm, dst);
    }
    let src = all.as_ptr();
    let out = dst.as_mut_ptr();
    // Every element but the item's last takes the 4-wide store.
    let copy_node = |i: usize, wide: usize| {
        let node = perm.map_or(i, |p| p[i] as usize);
        let from = first + node * 3;
        let o = i * length * 3;
        for l in 0..wide {
            // SAFETY: node < nodes and l < length give `from + l * row + 3 <= end`,
            // and `end < all.len()`, so the 4-float read is in bounds; the write
            // ends at `o + 3 * l + 4 <= dst.len()` because it is not the last element.
            unsafe {
                let v = std::ptr::read_unaligned(src.add(from + l * row) as *const [f32; 4]);
                std::ptr::write_unaligned(out.add(o + 3 * l) as *mut [f32; 4], v);
            }
        }
    };
    for i in 0..nodes - 1 {
        copy_node(i, length);
    }
    copy_node(nodes - 1, length - 1);
    let node = perm.map_or(nodes - 1, |p| p[nodes - 1] as usize);
    let from = first + (length - 1) * row + node * 3;
    let o = dst.len() - 3;
    dst[o..].copy_from_slice(&all[from..from + 3]);
}

/// One item's positions for a compile-time `D`: `dst[i, l, :] = src[(t + l), p[i], :]`
/// where `src` is one trajectory `[T, N, D]`.
#[inline(always)]
fn gather_item_fixed<const D: usize>(
    src: &[f32],
    nodes: usize,
    start: usize,
    length: usize,
    perm: Option<&[u32]>,
    dst: &mut [f32],
) {
    let row = nodes * D;
    let win = &src[start * row..(start + length) * row];
    for (i, node_dst) in dst.chunks_exact_mut(length * D).enumerate() {
        let node = perm.map_or(i, |p| p[i] as usize);
        for (l, d) in node_dst.chunks_exact_mut(D).enumerate() {
            let from = l * row + node * D;
            let s: &[f32; D] = win[from..from + D].try_into().unwrap();
            let d: &mut [f32; D] = d.try_into().unwrap();
            *d = *s;
        }
    }
}

fn gather_item_dyn(
    src: &[f32],
    nodes: usize,
    dim: usize,
    start: usize,
    length: usize,
    perm: Option<&[u32]>,
    dst: &mut [f32],
) {
    let row = nodes * dim;
    let win = &src[start * row..(start + length) * row];
    for (i, node_dst) in dst.chunks_exact_mut(length * dim).enumerate() {
        let node = perm.map_or(i, |p| p[i] as usize);
        for (l, d) in node_dst.chunks_exact_mut(dim).enumerate() {
            let from = l * row + node * dim;
            d.copy_from_slice(&win[from..from + dim]);
        }
    }
}

/// Gather positions `[S, T, N, D]` of a batch of windows into `out` `[B, N, L, D]`.
pub fn gather_positions(
    positions: &[f32],
    layout: &Layout,
    samples: &[u32],
    starts: &[u32],
    length: usize,
    perms: Option<&[u32]>,
    out: &mut [f32],
) -> Result<(), PipelineError> {
    let Layout {
        samples: s_count,
        frames,
        nodes,
        dim,
        ..
    } = *layout;
    let b = samples.len();
    check_len("positions", positions.len(), &[s_count, frames, nodes, dim])?;
    check_len("out_positions", out.len(), &[b, nodes, length, dim])?;
    check_windows(layout, samples, starts, length)?;
    if let Some(p) = perms {
        check_permutations("permutations", p, b, nodes)?;
    }
    let item = nodes * length * dim;
    let traj = frames * nodes * dim;
    if item == 0 {
        return Ok(());
    }
    for_each_item(out, item, |k, dst| {
        let s = samples[k] as usize;
        let src = &positions[s * traj..(s + 1) * traj];
        let t = starts[k] as usize;
        let p = perms.map(|p| &p[k * nodes..(k + 1) * nodes]);
        match dim {
            1 => gather_item_fixed::<1>(src, nodes, t, length, p, dst),
            2 => gather_item_fixed::<2>(src, nodes, t, length, p, dst),
            3 => gather_item_d3(positions, s * traj, nodes, t, length, p, dst),
            4 => gather_item_fixed::<4>(src, nodes, t, length, p, dst),
            _ => gather_item_dyn(src, nodes, dim, t, length, p, dst),
        }
    });
    Ok(())
}

/// Gather actions `[S, T, F]` of a batch of windows into `out` `[B, L, F]`
/// (one contiguous copy per item).
pub fn gather_actions(
    actions: &[f32],
    layout: &Layout,
    samples: &[u32],
    starts: &[u32],
    length: usize,
    out: &mut [f32],
) -> Result<(), PipelineError> {
    let Layout {
        samples: s_count,
        frames,
        features,
        ..
    } = *layout;
    check_len("actions", actions.len(), &[s_count, frames, features])?;
    check_len("out_actions", out.len(), &[samples.len(), length, features])?;
    check_windows(layout, samples, starts, length)?;
    let item = length * features;
    if item == 0 {
        return Ok(());
    }
    for_each_item(out, item, |k, dst| {
        let from = (samples[k] as usize * frames + starts[k] as usize) * features;
        dst.copy_from_slice(&actions[from..from + item]);
    });
    Ok(())
}

/// Positions and actions of a batch of windows (see the module docs).
#[allow(clippy::too_many_arguments)]
pub fn gather_windows(
    positions: &[f32],
    actions: &[f32],
    layout: &Layout,
    samples: &[u32],
    starts: &[u32],
    length: usize,
    perms: Option<&[u32]>,
    out_positions: &mut [f32],
    out_actions: &mut [f32],
) -> Result<(), PipelineError> {
    // Validate both before writing either, so an error leaves both untouched.
    let Layout {
        samples: s_count,
        frames,
        features,
        ..
    } = *layout;
    check_len("actions", actions.len(), &[s_count, frames, features])?;
    check_len(
        "out_actions",
        out_actions.len(),
        &[samples.len(), length, features],
    )?;
    gather_positions(
        positions,
        layout,
        samples,
        starts,
        length,
        perms,
        out_positions,
    )?;
    gather_actions(actions, layout, samples, starts, length, out_actions)
}

/// Gather edge labels `[S, N, N]` of the batch's samples into `out` `[B, N, N]`,
/// relabelled by `perms` `[B, N]` when given.
pub fn gather_edges<T: Copy + Send + Sync>(
    edges: &[T],
    samples_total: usize,
    nodes: usize,
    samples: &[u32],
    perms: Option<&[u32]>,
    out: &mut [T],
) -> Result<(), PipelineError> {
    let b = samples.len();
    check_len("edges", edges.len(), &[samples_total, nodes, nodes])?;
    check_len("out_edges", out.len(), &[b, nodes, nodes])?;
    for (item, &s) in samples.iter().enumerate() {
        if s as usize >= samples_total {
            return Err(PipelineError::SampleOutOfRange {
                item,
                sample: s as usize,
                samples: samples_total,
            });
        }
    }
    if let Some(p) = perms {
        check_permutations("permutations", p, b, nodes)?;
    }
    let nn = nodes * nodes;
    if nn == 0 {
        return Ok(());
    }
    for_each_item(out, nn, |k, dst| {
        let s = samples[k] as usize;
        let src = &edges[s * nn..(s + 1) * nn];
        match perms {
            Some(p) => relabel_matrix(src, nodes, &p[k * nodes..(k + 1) * nodes], dst),
            None => dst.copy_from_slice(src),
        }
    });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shuffle::node_permutations;
    use proptest::prelude::*;

    #[derive(Debug, Clone)]
    struct Case {
        layout: Layout,
        samples: Vec<u32>,
        starts: Vec<u32>,
        length: usize,
        perms: Option<Vec<u32>>,
    }

    fn case() -> impl Strategy<Value = Case> {
        (
            1usize..6,
            1usize..12,
            1usize..8,
            1usize..6,
            0usize..5,
            0usize..10,
            any::<bool>(),
            any::<u64>(),
        )
            .prop_flat_map(|(s, t, n, d, f, b, permute, seed)| {
                (Just((s, t, n, d, f, b, permute, seed)), 1usize..=t)
            })
            .prop_flat_map(|((s, t, n, d, f, b, permute, seed), length)| {
                let items = proptest::collection::vec((0..s as u32, 0..=(t - length) as u32), b);
                (Just((s, t, n, d, f, permute, seed, length)), items)
            })
            .prop_map(|((s, t, n, d, f, permute, seed, length), items)| Case {
                layout: Layout {
                    samples: s,
                    frames: t,
                    nodes: n,
                    dim: d,
                    features: f,
                },
                samples: items.iter().map(|w| w.0).collect(),
                starts: items.iter().map(|w| w.1).collect(),
                length,
                perms: permute.then(|| node_permutations(items.len(), n, seed, 0, 0)),
            })
    }

    fn data(len: usize) -> Vec<f32> {
        (0..len).map(|v| v as f32 * 0.5 - 3.0).collect()
    }

    proptest! {
        #[test]
        fn gather_equals_nested_loops(c in case()) {
            let Layout { samples: s, frames: t, nodes: n, dim: d, features: f } = c.layout;
            let (b, l) = (c.samples.len(), c.length);
            let pos = data(s * t * n * d);
            let act = data(s * t * f);
            let mut out_p = vec![f32::NAN; b * n * l * d];
            let mut out_a = vec![f32::NAN; b * l * f];
            gather_windows(&pos, &act, &c.layout, &c.samples, &c.starts, l, c.perms.as_deref(),
                &mut out_p, &mut out_a).unwrap();
            for k in 0..b {
                let (sk, tk) = (c.samples[k] as usize, c.starts[k] as usize);
                for i in 0..n {
                    let pi = c.perms.as_ref().map_or(i, |p| p[k * n + i] as usize);
                    for ll in 0..l { for dd in 0..d {
                        prop_assert_eq!(out_p[((k * n + i) * l + ll) * d + dd],
                            pos[((sk * t + tk + ll) * n + pi) * d + dd]);
                    }}
                }
                for ll in 0..l { for ff in 0..f {
                    prop_assert_eq!(out_a[(k * l + ll) * f + ff], act[(sk * t + tk + ll) * f + ff]);
                }}
            }
        }

        #[test]
        fn gather_edges_equals_loops(c in case()) {
            let (s, n) = (c.layout.samples, c.layout.nodes);
            let b = c.samples.len();
            let e: Vec<u8> = (0..s * n * n).map(|v| (v % 251) as u8).collect();
            let mut out = vec![255u8; b * n * n];
            gather_edges(&e, s, n, &c.samples, c.perms.as_deref(), &mut out).unwrap();
            for k in 0..b {
                let sk = c.samples[k] as usize;
                for i in 0..n { for j in 0..n {
                    let (pi, pj) = c.perms.as_ref()
                        .map_or((i, j), |p| (p[k * n + i] as usize, p[k * n + j] as usize));
                    prop_assert_eq!(out[(k * n + i) * n + j], e[(sk * n + pi) * n + pj]);
                }}
            }
        }
    }

    #[test]
    fn bad_batches_are_rejected_before_writing() {
        let layout = Layout {
            samples: 2,
            frames: 5,
            nodes: 3,
            dim: 2,
            features: 1,
        };
        let pos = data(2 * 5 * 3 * 2);
        let act = data(2 * 5);
        let mut out_p = vec![7.0f32; 2 * 3 * 2 * 2];
        let mut out_a = vec![7.0f32; 2 * 2];
        let run = |samples: &[u32],
                   starts: &[u32],
                   perms: Option<&[u32]>,
                   op: &mut [f32],
                   oa: &mut [f32]| {
            gather_windows(&pos, &act, &layout, samples, starts, 2, perms, op, oa)
        };
        assert_eq!(
            run(&[0, 2], &[0, 0], None, &mut out_p, &mut out_a),
            Err(PipelineError::SampleOutOfRange {
                item: 1,
                sample: 2,
                samples: 2
            })
        );
        assert_eq!(
            run(&[0, 1], &[3, 4], None, &mut out_p, &mut out_a),
            Err(PipelineError::WindowOutOfRange {
                item: 1,
                start: 4,
                length: 2,
                frames: 5
            })
        );
        assert!(matches!(
            run(&[0, 1], &[0], None, &mut out_p, &mut out_a),
            Err(PipelineError::Length { name: "starts", .. })
        ));
        assert!(matches!(
            run(
                &[0, 1],
                &[0, 0],
                Some(&[0, 1, 2, 0, 0, 1]),
                &mut out_p,
                &mut out_a
            ),
            Err(PipelineError::NotAPermutation { row: 1, .. })
        ));
        assert!(matches!(
            run(&[0, 1], &[0, 0], None, &mut out_p[1..], &mut out_a),
            Err(PipelineError::Length {
                name: "out_positions",
                ..
            })
        ));
        assert!(matches!(
            run(&[0, 1], &[0, 0], None, &mut out_p, &mut out_a[1..]),
            Err(PipelineError::Length {
                name: "out_actions",
                ..
            })
        ));
        assert!(out_p.iter().chain(&out_a).all(|&v| v == 7.0));
        let mut out_e = vec![0u8; 9];
        assert!(matches!(
            gather_edges(&[0u8; 18], 2, 3, &[5], None, &mut out_e),
            Err(PipelineError::SampleOutOfRange { .. })
        ));
    }

    #[test]
    fn windows_at_the_very_end_of_the_buffer() {
        // The last window of the last sample ends at the end of `positions`:
        // the D = 3 kernel must not read past it (checked against loops).
        for nodes in [1usize, 2, 5] {
            let layout = Layout {
                samples: 2,
                frames: 6,
                nodes,
                dim: 3,
                features: 1,
            };
            let pos = data(2 * 6 * nodes * 3);
            let act = data(2 * 6);
            let (samples, starts) = (vec![1u32, 0, 1], vec![2u32, 2, 0]);
            let perms = node_permutations(3, nodes, 9, 0, 0);
            for p in [None, Some(&perms[..])] {
                let mut out_p = vec![0.0f32; 3 * nodes * 4 * 3];
                let mut out_a = vec![0.0f32; 3 * 4];
                gather_windows(
                    &pos, &act, &layout, &samples, &starts, 4, p, &mut out_p, &mut out_a,
                )
                .unwrap();
                for k in 0..3 {
                    for i in 0..nodes {
                        let pi = p.map_or(i, |p| p[k * nodes + i] as usize);
                        for l in 0..4 {
                            for d in 0..3 {
                                let t = starts[k] as usize + l;
                                let want =
                                    pos[((samples[k] as usize * 6 + t) * nodes + pi) * 3 + d];
                                assert_eq!(out_p[((k * nodes + i) * 4 + l) * 3 + d], want);
                            }
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn large_batches_split_across_threads_agree_with_one_thread() {
        let layout = Layout {
            samples: 40,
            frames: 30,
            nodes: 12,
            dim: 3,
            features: 4,
        };
        let pos = data(40 * 30 * 12 * 3);
        let act = data(40 * 30 * 4);
        let b = 2000;
        let samples: Vec<u32> = (0..b as u32).map(|k| k % 40).collect();
        let starts: Vec<u32> = (0..b as u32).map(|k| k % 16).collect();
        let perms = node_permutations(b, 12, 3, 0, 0);
        let run = |threads| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            let mut op = vec![0.0f32; b * 12 * 15 * 3];
            let mut oa = vec![0.0f32; b * 15 * 4];
            pool.install(|| {
                gather_windows(
                    &pos,
                    &act,
                    &layout,
                    &samples,
                    &starts,
                    15,
                    Some(&perms),
                    &mut op,
                    &mut oa,
                )
            })
            .unwrap();
            (op, oa)
        };
        assert_eq!(run(1), run(3));
    }
}
