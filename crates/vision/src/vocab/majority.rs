//! Bitwise-majority centroid of binary descriptors (the "median" of k-medians in Hamming space).
//!
//! Counting 256 bit positions one by one costs 256 operations per descriptor. Instead the counts
//! are kept *bit-sliced*: plane `p` holds bit `p` of all 256 counters, so adding a descriptor is
//! a ripple-carry over four `u64` words that stops as soon as the carry is zero (about two plane
//! updates per word on average). Counts are only unpacked once, when the centroid is read.

/// Number of bit planes: counts up to 2³² − 1 descriptors per cluster.
const PLANES: usize = 32;

/// Accumulates descriptors (as four little-endian `u64` words) and yields their bitwise majority.
#[derive(Clone)]
pub(crate) struct MajorityAccumulator {
    planes: [[u64; 4]; PLANES],
    count: u32,
}

impl MajorityAccumulator {
    pub(crate) fn new() -> Self {
        Self { planes: [[0; 4]; PLANES], count: 0 }
    }

    #[inline]
    pub(crate) fn add(&mut self, d: &[u64; 4]) {
        for (w, &word) in d.iter().enumerate() {
            let mut carry = word;
            let mut p = 0;
            while carry != 0 && p < PLANES {
                let t = self.planes[p][w];
                self.planes[p][w] = t ^ carry;
                carry &= t;
                p += 1;
            }
        }
        self.count += 1;
    }

    #[cfg(test)]
    pub(crate) fn count(&self) -> u32 {
        self.count
    }

    /// Per-bit counts, bit `b` of word `w` at index `64·w + b`.
    pub(crate) fn bit_counts(&self) -> [u32; 256] {
        let mut counts = [0u32; 256];
        let top = (u32::BITS - self.count.leading_zeros()) as usize;
        for (p, plane) in self.planes.iter().enumerate().take(top) {
            for (w, &word) in plane.iter().enumerate() {
                let mut bits = word;
                while bits != 0 {
                    let b = bits.trailing_zeros() as usize;
                    counts[64 * w + b] += 1 << p;
                    bits &= bits - 1;
                }
            }
        }
        counts
    }

    /// Majority with DBoW2's tie rule: a bit is set when at least ⌈n/2⌉ descriptors have it
    /// (so an even split sets the bit). `None` when nothing was added.
    pub(crate) fn majority(&self) -> Option<[u64; 4]> {
        if self.count == 0 {
            return None;
        }
        Some(majority_from_counts(&self.bit_counts(), self.count))
    }
}

/// Majority from unpacked counts (used to merge per-thread accumulators).
pub(crate) fn majority_from_counts(counts: &[u32; 256], n: u32) -> [u64; 4] {
    let threshold = n / 2 + n % 2;
    let mut out = [0u64; 4];
    for (i, &c) in counts.iter().enumerate() {
        if c >= threshold {
            out[i / 64] |= 1 << (i % 64);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn naive_counts(ds: &[[u64; 4]]) -> [u32; 256] {
        let mut c = [0u32; 256];
        for d in ds {
            for (i, slot) in c.iter_mut().enumerate() {
                *slot += ((d[i / 64] >> (i % 64)) & 1) as u32;
            }
        }
        c
    }

    proptest! {
        #[test]
        fn bit_sliced_counts_match_naive(ds in proptest::collection::vec(any::<[u64; 4]>(), 0..300)) {
            let mut acc = MajorityAccumulator::new();
            ds.iter().for_each(|d| acc.add(d));
            prop_assert_eq!(acc.bit_counts(), naive_counts(&ds));
            prop_assert_eq!(acc.count() as usize, ds.len());
        }
    }

    #[test]
    fn even_split_sets_the_bit_like_dbow2() {
        let mut acc = MajorityAccumulator::new();
        acc.add(&[0b01, 0, 0, 0]);
        acc.add(&[0b10, 0, 0, 0]);
        assert_eq!(acc.majority(), Some([0b11, 0, 0, 0]));
        acc.add(&[0, 0, 0, 0]);
        assert_eq!(acc.majority(), Some([0, 0, 0, 0]));
        assert_eq!(MajorityAccumulator::new().majority(), None);
    }
}
