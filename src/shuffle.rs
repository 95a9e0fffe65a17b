//! Seeded, portable shuffles: the order of windows in an epoch and per-row
//! random node permutations.
//!
//! The generator is PCG64 (PCG-XSL-RR 128/64: a 128-bit LCG with the
//! xorshift-low + random-rotation output), bit-for-bit the generator of
//! numpy's `numpy.random.PCG64` and of the PCG reference `pcg64_random_r`
//! (advance the state, then output from the new state). Every stream is keyed
//! by SplitMix64 hashes of `(seed, domain, a, b)`, so any epoch (and, for node
//! permutations, any row of an epoch) is produced directly without running
//! the earlier ones: a run can resume mid-epoch, and the result does not
//! depend on the machine or the number of threads.
//!
//! Bounded integers use Lemire's multiply-and-reject method (unbiased);
//! permutations are Fisher-Yates shuffles drawing `j` in `0..=i` for
//! `i = n-1 .. 1`.

use rayon::prelude::*;

/// The 128-bit LCG multiplier of PCG64 (`PCG_DEFAULT_MULTIPLIER_128`).
const PCG_MULT: u128 = 0x2360_ED05_1FC6_5DA4_4385_DF64_9FCC_F645;
/// The golden-ratio increment of SplitMix64.
const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;
/// Domain tags: distinct streams for epoch orders and node permutations.
const DOMAIN_EPOCH_ORDER: u64 = 0x6570_6f63_685f_6f72; // "epoch_or"
const DOMAIN_NODE_PERM: u64 = 0x6e6f_6465_5f70_6572; // "node_per"

/// The SplitMix64 finaliser (Steele, Lea and Flood 2014): a bijection of u64
/// with good avalanche.
#[inline]
pub fn splitmix64_mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// SplitMix64: `state += GOLDEN; return mix(state)`.
#[derive(Clone, Debug)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN);
        splitmix64_mix(self.state)
    }
}

/// PCG64 (XSL-RR 128/64), identical to numpy's `PCG64` bit generator.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Pcg64 {
    state: u128,
    inc: u128,
}

impl Pcg64 {
    /// From a raw state and increment (the increment is forced odd), as in
    /// numpy's `PCG64().state = {"state": {"state": state, "inc": inc}}`.
    pub fn from_state(state: u128, inc: u128) -> Self {
        Self {
            state,
            inc: inc | 1,
        }
    }

    /// The reference seeding `pcg_setseq_128_srandom_r(initstate, initseq)`.
    pub fn new(initstate: u128, initseq: u128) -> Self {
        let mut rng = Self {
            state: 0,
            inc: (initseq << 1) | 1,
        };
        rng.step();
        rng.state = rng.state.wrapping_add(initstate);
        rng.step();
        rng
    }

    /// The stream keyed by `(seed, domain, a, b)` through SplitMix64.
    pub fn keyed(seed: u64, domain: u64, a: u64, b: u64) -> Self {
        let h0 = splitmix64_mix(seed ^ domain);
        let h1 = splitmix64_mix(h0.wrapping_add(GOLDEN) ^ a);
        let h2 = splitmix64_mix(h1.wrapping_add(GOLDEN) ^ b);
        let mut sm = SplitMix64::new(h2);
        let w: [u64; 4] = std::array::from_fn(|_| sm.next_u64());
        let initstate = ((w[0] as u128) << 64) | w[1] as u128;
        let initseq = ((w[2] as u128) << 64) | w[3] as u128;
        Self::new(initstate, initseq)
    }

    /// `(state, inc)`, for checking against other implementations.
    pub fn state(&self) -> (u128, u128) {
        (self.state, self.inc)
    }

    #[inline]
    fn step(&mut self) {
        self.state = self.state.wrapping_mul(PCG_MULT).wrapping_add(self.inc);
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.step();
        let s = self.state;
        let rot = (s >> 122) as u32;
        (((s >> 64) as u64) ^ (s as u64)).rotate_right(rot)
    }

    /// A uniform integer in `0..n` (Lemire's method, unbiased). `n >= 1`.
    #[inline]
    pub fn below(&mut self, n: u64) -> u64 {
        debug_assert!(n > 0);
        let mut m = (self.next_u64() as u128) * (n as u128);
        if (m as u64) < n {
            let threshold = n.wrapping_neg() % n;
            while (m as u64) < threshold {
                m = (self.next_u64() as u128) * (n as u128);
            }
        }
        (m >> 64) as u64
    }

    /// Fisher-Yates shuffle in place.
    pub fn shuffle<T>(&mut self, xs: &mut [T]) {
        for i in (1..xs.len()).rev() {
            let j = self.below(i as u64 + 1) as usize;
            xs.swap(i, j);
        }
    }
}

/// The order in which an epoch visits `n` items: a permutation of `0..n`,
/// a function of `(seed, epoch)` only.
pub fn epoch_order(n: u32, seed: u64, epoch: u64) -> Vec<u32> {
    let mut order: Vec<u32> = (0..n).collect();
    Pcg64::keyed(seed, DOMAIN_EPOCH_ORDER, epoch, 0).shuffle(&mut order);
    order
}

/// One random permutation of `0..n_nodes` for each of `rows` rows, flat
/// `[rows, n_nodes]`. Row `r` is keyed by `(seed, epoch, first_row + r)`, so
/// a slice of an epoch's rows is produced without the others, and the result
/// is the same for any thread count.
pub fn node_permutations(
    rows: usize,
    n_nodes: usize,
    seed: u64,
    epoch: u64,
    first_row: u64,
) -> Vec<u32> {
    let mut out = vec![0u32; rows * n_nodes];
    if n_nodes == 0 {
        return out;
    }
    let fill = |r: usize, row: &mut [u32]| {
        for (k, v) in row.iter_mut().enumerate() {
            *v = k as u32;
        }
        Pcg64::keyed(seed, DOMAIN_NODE_PERM, epoch, first_row + r as u64).shuffle(row);
    };
    // A row costs about 40 ns: below ~4096 rows a pool hand-off costs more than it saves.
    if rows < 4096 {
        out.chunks_mut(n_nodes)
            .enumerate()
            .for_each(|(r, row)| fill(r, row));
    } else {
        out.par_chunks_mut(n_nodes)
            .with_min_len(1024)
            .enumerate()
            .for_each(|(r, row)| fill(r, row));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn is_permutation(p: &[u32]) -> bool {
        let mut seen = vec![false; p.len()];
        p.iter()
            .all(|&v| (v as usize) < p.len() && !std::mem::replace(&mut seen[v as usize], true))
    }

    #[test]
    fn splitmix64_reference_values() {
        // The first outputs of SplitMix64 seeded with 1234567 (reference C code by Vigna).
        let mut sm = SplitMix64::new(1234567);
        let got: Vec<u64> = (0..3).map(|_| sm.next_u64()).collect();
        assert_eq!(
            got,
            vec![
                6457827717110365317,
                3203168211198807973,
                9817491932198370423
            ]
        );
    }

    #[test]
    fn pcg64_matches_numpy() {
        // numpy 2.4: g = np.random.PCG64(); st = g.state;
        //   st["state"] = {"state": S, "inc": I}; g.state = st; g.random_raw(3)
        let mut rng = Pcg64::from_state(1, 3);
        let got: Vec<u64> = (0..3).map(|_| rng.next_u64()).collect();
        assert_eq!(
            got,
            vec![
                17032865795262122667,
                4538252121932288626,
                374400414067454932
            ]
        );
        let mut rng = Pcg64::from_state(
            0x0123_4567_89ab_cdef_0123_4567_89ab_cdef,
            0xfedc_ba98_7654_3211,
        );
        let got: Vec<u64> = (0..3).map(|_| rng.next_u64()).collect();
        assert_eq!(
            got,
            vec![
                11677726308823805421,
                5230140410756012209,
                11366300647069127575
            ]
        );
    }

    #[test]
    fn below_stays_in_range_and_covers_it() {
        let mut rng = Pcg64::keyed(7, 0, 0, 0);
        let mut hits = [0usize; 5];
        for _ in 0..5000 {
            let v = rng.below(5) as usize;
            hits[v] += 1;
        }
        assert!(hits.iter().all(|&h| h > 800 && h < 1200), "{hits:?}");
        assert_eq!(rng.below(1), 0);
    }

    #[test]
    fn shuffle_is_uniform_over_three_items() {
        // All 6 orders of 3 items appear about equally often.
        let mut counts = std::collections::HashMap::new();
        let mut rng = Pcg64::keyed(1, 2, 3, 4);
        for _ in 0..6000 {
            let mut xs = [0u8, 1, 2];
            rng.shuffle(&mut xs);
            *counts.entry(xs).or_insert(0usize) += 1;
        }
        assert_eq!(counts.len(), 6);
        assert!(counts.values().all(|&c| c > 850 && c < 1150), "{counts:?}");
    }

    #[test]
    fn empty_and_single() {
        assert!(epoch_order(0, 1, 2).is_empty());
        assert_eq!(epoch_order(1, 1, 2), vec![0]);
        assert_eq!(node_permutations(3, 0, 0, 0, 0), Vec::<u32>::new());
        assert_eq!(node_permutations(0, 4, 0, 0, 0), Vec::<u32>::new());
    }

    #[test]
    fn thread_count_does_not_change_node_permutations() {
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let four = rayon::ThreadPoolBuilder::new()
            .num_threads(4)
            .build()
            .unwrap();
        let a = one.install(|| node_permutations(10_000, 12, 5, 6, 0));
        let b = four.install(|| node_permutations(10_000, 12, 5, 6, 0));
        assert_eq!(a, b);
        // The parallel path (>= 4096 rows) agrees row by row with the serial one.
        assert_eq!(
            &a[12 * 9000..],
            &node_permutations(1000, 12, 5, 6, 9000)[..]
        );
    }

    proptest! {
        #[test]
        fn epoch_order_is_a_reproducible_bijection(n in 0u32..2000, seed: u64, epoch in 0u64..1000) {
            let a = epoch_order(n, seed, epoch);
            prop_assert!(is_permutation(&a));
            prop_assert_eq!(&a, &epoch_order(n, seed, epoch));
        }

        #[test]
        fn epochs_and_seeds_give_different_orders(n in 20u32..500, seed: u64, epoch in 0u64..1000) {
            // 20! orders: a collision would be a bug, not chance.
            let a = epoch_order(n, seed, epoch);
            prop_assert_ne!(&a, &epoch_order(n, seed, epoch + 1));
            prop_assert_ne!(&a, &epoch_order(n, seed.wrapping_add(1), epoch));
        }

        #[test]
        fn node_permutations_are_bijections_and_resumable(
            rows in 0usize..50, n in 1usize..20, seed: u64, epoch in 0u64..100, split in 0usize..50,
        ) {
            let all = node_permutations(rows, n, seed, epoch, 0);
            prop_assert_eq!(all.len(), rows * n);
            for row in all.chunks(n) {
                prop_assert!(is_permutation(row));
            }
            // Rows split..rows computed on their own equal the tail.
            let split = split.min(rows);
            let tail = node_permutations(rows - split, n, seed, epoch, split as u64);
            prop_assert_eq!(&all[split * n..], &tail[..]);
            prop_assert_eq!(&all, &node_permutations(rows, n, seed, epoch, 0));
        }
    }
}
