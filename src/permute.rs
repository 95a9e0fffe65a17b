//! Relabelling the N nodes of each sample by a permutation.
//!
//! Convention, everywhere in smgraph: a permutation `p` of `0..N` says where
//! each new node comes from, `new[..., i, :] = old[..., p[i], :]`. Node
//! metadata follows the same rule (`new[i] = old[p[i]]`) and edge labels are
//! relabelled on both axes, `E' = P E P^T`, i.e. `E'[i, j] = E[p[i], p[j]]`,
//! so that an edge `a -> b` of the old labelling is the edge
//! `inv[a] -> inv[b]` of the new one.

use rayon::prelude::*;

use crate::error::{check_len, PipelineError};

/// `Ok` if every row of the flat `[rows, n]` array `perms` is a bijection of
/// `0..n` (and its length is a multiple of `n`: `rows * n`).
pub fn check_permutations(
    name: &'static str,
    perms: &[u32],
    rows: usize,
    n: usize,
) -> Result<(), PipelineError> {
    check_len(name, perms.len(), &[rows, n])?;
    if n <= 64 {
        // The common case (a hand has 9 or 12 nodes), branch-free: `n` values, all
        // below `n`, whose bits cover `0..n` are exactly a bijection.
        let full = if n == 64 { u64::MAX } else { (1u64 << n) - 1 };
        for (row, p) in perms.chunks(n.max(1)).enumerate().take(rows) {
            let (mut mask, mut big) = (0u64, false);
            for &v in p {
                big |= v as usize >= n;
                mask |= 1u64.wrapping_shl(v);
            }
            if big || mask != full {
                return Err(PipelineError::NotAPermutation { name, row, n });
            }
        }
        return Ok(());
    }
    let mut seen = vec![u32::MAX; n];
    for (row, p) in perms.chunks(n.max(1)).enumerate().take(rows) {
        for &v in p {
            let v = v as usize;
            // `seen[v] == row` marks a repeat within this row; no clearing needed.
            if v >= n || seen[v] == row as u32 {
                return Err(PipelineError::NotAPermutation { name, row, n });
            }
            seen[v] = row as u32;
        }
    }
    Ok(())
}

/// The inverse of one permutation: `inv[p[i]] = i`. `p` must be a bijection.
pub fn invert(p: &[u32]) -> Vec<u32> {
    let mut inv = vec![0u32; p.len()];
    for (i, &v) in p.iter().enumerate() {
        inv[v as usize] = i as u32;
    }
    inv
}

/// The inverse of every row of the flat `[rows, n]` array `perms`.
pub fn invert_permutations(
    perms: &[u32],
    rows: usize,
    n: usize,
) -> Result<Vec<u32>, PipelineError> {
    check_permutations("permutations", perms, rows, n)?;
    let mut out = vec![0u32; rows * n];
    if n > 0 {
        out.par_chunks_mut(n)
            .zip(perms.par_chunks(n))
            .with_min_len(256)
            .for_each(|(o, p)| {
                for (i, &v) in p.iter().enumerate() {
                    o[v as usize] = i as u32;
                }
            });
    }
    Ok(out)
}

/// Nodes of `x` `[samples, frames, nodes, dim]` relabelled per sample by
/// `perms` `[samples, nodes]` into `out` (same shape):
/// `out[s, t, i, :] = x[s, t, perms[s, i], :]`.
/// Node metadata `[samples, nodes]` is the case `frames = dim = 1`.
pub fn permute_nodes<T: Copy + Send + Sync>(
    x: &[T],
    shape: [usize; 4],
    perms: &[u32],
    out: &mut [T],
) -> Result<(), PipelineError> {
    let [samples, frames, nodes, dim] = shape;
    let per_sample = check_len("x", x.len(), &shape)? / samples.max(1);
    check_len("out", out.len(), &shape)?;
    check_permutations("permutations", perms, samples, nodes)?;
    if per_sample == 0 {
        return Ok(());
    }
    out.par_chunks_mut(per_sample)
        .zip(x.par_chunks(per_sample))
        .zip(perms.par_chunks(nodes))
        .for_each(|((o, src), p)| {
            for t in 0..frames {
                let base = t * nodes * dim;
                for (i, &pi) in p.iter().enumerate() {
                    let from = base + pi as usize * dim;
                    o[base + i * dim..base + (i + 1) * dim].copy_from_slice(&src[from..from + dim]);
                }
            }
        });
    Ok(())
}

/// Edge labels `e` `[samples, nodes, nodes]` relabelled per sample by `perms`
/// `[samples, nodes]` into `out` (same shape): `out[s, i, j] = e[s, p[i], p[j]]`
/// with `p = perms[s]`.
pub fn permute_edges<T: Copy + Send + Sync>(
    e: &[T],
    samples: usize,
    nodes: usize,
    perms: &[u32],
    out: &mut [T],
) -> Result<(), PipelineError> {
    let shape = [samples, nodes, nodes];
    check_len("edges", e.len(), &shape)?;
    check_len("out", out.len(), &shape)?;
    check_permutations("permutations", perms, samples, nodes)?;
    let nn = nodes * nodes;
    if nn == 0 {
        return Ok(());
    }
    out.par_chunks_mut(nn)
        .zip(e.par_chunks(nn))
        .zip(perms.par_chunks(nodes))
        .for_each(|((o, src), p)| relabel_matrix(src, nodes, p, o));
    Ok(())
}

/// `o[i, j] = src[p[i], p[j]]` for one `[n, n]` matrix; `p` is a valid permutation.
#[inline]
pub(crate) fn relabel_matrix<T: Copy>(src: &[T], n: usize, p: &[u32], o: &mut [T]) {
    for (i, &pi) in p.iter().enumerate() {
        let row = &src[pi as usize * n..(pi as usize + 1) * n];
        for (dst, &pj) in o[i * n..(i + 1) * n].iter_mut().zip(p) {
            *dst = row[pj as usize];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shuffle::node_permutations;
    use proptest::prelude::*;

    fn perms_strategy(rows: usize, n: usize) -> impl Strategy<Value = Vec<u32>> {
        any::<u64>().prop_map(move |seed| node_permutations(rows, n, seed, 0, 0))
    }

    #[test]
    fn rejects_non_permutations() {
        assert!(check_permutations("p", &[0, 1, 2, 2, 0, 1], 2, 3).is_ok());
        assert_eq!(
            check_permutations("p", &[0, 1, 2, 0, 0, 1], 2, 3),
            Err(PipelineError::NotAPermutation {
                name: "p",
                row: 1,
                n: 3
            })
        );
        assert_eq!(
            check_permutations("p", &[0, 3, 1], 1, 3),
            Err(PipelineError::NotAPermutation {
                name: "p",
                row: 0,
                n: 3
            })
        );
        assert!(matches!(
            check_permutations("p", &[0, 1], 1, 3),
            Err(PipelineError::Length { .. })
        ));
        let mut out = vec![0.0f32; 6];
        assert!(permute_nodes(&[0.0f32; 6], [1, 1, 3, 2], &[0, 0, 1], &mut out).is_err());
        assert!(permute_nodes(&[0.0f32; 5], [1, 1, 3, 2], &[0, 2, 1], &mut out).is_err());
    }

    #[test]
    fn checks_large_permutations_too() {
        // n > 64 takes the table path; n <= 64 the bitmask path.
        for n in [63usize, 64, 65, 200] {
            let mut p = node_permutations(3, n, 1, 0, 0);
            assert!(check_permutations("p", &p, 3, n).is_ok());
            p[n + 5] = p[n + 6];
            assert_eq!(
                check_permutations("p", &p, 3, n),
                Err(PipelineError::NotAPermutation {
                    name: "p",
                    row: 1,
                    n
                })
            );
            p[n + 5] = n as u32;
            assert!(check_permutations("p", &p, 3, n).is_err());
        }
    }

    #[test]
    fn edge_a_to_b_becomes_inv_a_to_inv_b() {
        // One edge 0 -> 2 among 3 nodes; p = [2, 0, 1] so inv = [1, 2, 0]: edge 1 -> 0.
        let mut e = vec![0u8; 9];
        e[2] = 1;
        let mut out = vec![0u8; 9];
        permute_edges(&e, 1, 3, &[2, 0, 1], &mut out).unwrap();
        assert_eq!(invert(&[2, 0, 1]), vec![1, 2, 0]);
        let mut want = vec![0u8; 9];
        want[3] = 1;
        assert_eq!(out, want);
    }

    proptest! {
        #[test]
        fn inverse_composes_to_identity(rows in 0usize..20, n in 1usize..30, seed: u64) {
            let perms = node_permutations(rows, n, seed, 1, 0);
            let inv = invert_permutations(&perms, rows, n).unwrap();
            for (p, q) in perms.chunks(n).zip(inv.chunks(n)) {
                prop_assert_eq!(invert(p), q.to_vec());
                for i in 0..n {
                    prop_assert_eq!(p[q[i] as usize] as usize, i);
                    prop_assert_eq!(q[p[i] as usize] as usize, i);
                }
            }
        }

        #[test]
        fn permute_nodes_matches_loops(
            (s, t, n, d, perms) in (0usize..5, 1usize..5, 1usize..10, 1usize..4)
                .prop_flat_map(|(s, t, n, d)| (Just(s), Just(t), Just(n), Just(d), perms_strategy(s, n))),
        ) {
            let x: Vec<f32> = (0..s * t * n * d).map(|v| v as f32).collect();
            let mut out = vec![-1.0f32; x.len()];
            permute_nodes(&x, [s, t, n, d], &perms, &mut out).unwrap();
            for a in 0..s { for b in 0..t { for i in 0..n { for c in 0..d {
                let p = perms[a * n + i] as usize;
                prop_assert_eq!(out[((a * t + b) * n + i) * d + c], x[((a * t + b) * n + p) * d + c]);
            }}}}
            // Permuting by the inverse undoes it.
            let inv = invert_permutations(&perms, s, n).unwrap();
            let mut back = vec![-1.0f32; x.len()];
            permute_nodes(&out, [s, t, n, d], &inv, &mut back).unwrap();
            prop_assert_eq!(back, x);
        }

        #[test]
        fn permute_edges_is_p_e_pt(
            (s, n, perms, seed) in (0usize..5, 1usize..12)
                .prop_flat_map(|(s, n)| (Just(s), Just(n), perms_strategy(s, n), any::<u64>())),
        ) {
            let e: Vec<u8> = (0..s * n * n).map(|v| ((v as u64 ^ seed) % 3) as u8).collect();
            let mut out = vec![9u8; e.len()];
            permute_edges(&e, s, n, &perms, &mut out).unwrap();
            for a in 0..s {
                // P as a matrix: P[i, k] = 1 iff k = p[i]; E' = P E P^T.
                let p = &perms[a * n..(a + 1) * n];
                let pm: Vec<u32> = (0..n * n).map(|ik| (p[ik / n] as usize == ik % n) as u32).collect();
                let em: Vec<u32> = e[a * n * n..(a + 1) * n * n].iter().map(|&v| v as u32).collect();
                let mut pe = vec![0u32; n * n];
                for i in 0..n { for j in 0..n { for k in 0..n { pe[i * n + j] += pm[i * n + k] * em[k * n + j]; }}}
                for i in 0..n { for j in 0..n {
                    let mut v = 0u32;
                    for k in 0..n { v += pe[i * n + k] * pm[j * n + k]; }
                    prop_assert_eq!(out[(a * n + i) * n + j] as u32, v);
                }}
            }
        }
    }
}
