//! The crate's one small deterministic PRNG: SplitMix64 (Steele, Lea & Flood 2014).
//!
//! Relocalization must be reproducible (the same query gives the same answer, tests are exact),
//! vocabulary training must give the same tree for a seed on every platform, and the RANSAC
//! sampler sits in an inner loop: one add and three xor-shift-multiplies per draw, full 2⁶⁴
//! period, passes BigCrush. Owning it (rather than `rand`) means a seed's stream never changes
//! under a dependency upgrade. The simulator's xoshiro256** (`sim::rng`) is seeded with
//! [`splitmix64`].

/// One step of splitmix64: advances `state` and returns a mixed value.
#[inline]
pub fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// SplitMix64 generator; `seed` fully determines the stream.
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    pub fn new(seed: u64) -> SplitMix64 {
        SplitMix64 { state: seed }
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        splitmix64(&mut self.state)
    }

    /// Uniform integer in `0..bound` (`bound > 0`), Lemire's multiply-shift.
    #[inline]
    pub fn below_u64(&mut self, bound: u64) -> u64 {
        debug_assert!(bound > 0);
        ((u128::from(self.next_u64()) * u128::from(bound)) >> 64) as u64
    }

    /// Seed of the child stream `index` of a stream seeded with `seed`: children (e.g. the
    /// nodes of a vocabulary tree) get their own streams, so they can be processed in any order
    /// or in parallel and still give the same result.
    pub fn derive(seed: u64, index: u64) -> u64 {
        SplitMix64::new(seed ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03)).next_u64()
    }

    /// Uniform integer in `0..n` (Lemire's multiply-shift; the bias is < n / 2⁶⁴). `n > 0`.
    #[inline]
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }

    /// Uniform `f64` in `[0, 1)` with 53 random bits.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform `f64` in `[lo, hi)`.
    #[inline]
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Standard normal draw (Box–Muller; the second value is discarded for simplicity).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // (0, 1]: log is finite
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Fill `out` with `k` distinct indices drawn uniformly from `0..n` (`k ≤ n`).
    /// Rejection is cheap because minimal samples are tiny compared to `n`.
    pub fn sample_distinct(&mut self, n: usize, k: usize, out: &mut Vec<usize>) {
        out.clear();
        debug_assert!(k <= n);
        while out.len() < k {
            let i = self.below(n);
            if !out.contains(&i) {
                out.push(i);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_first_output() {
        // Reference value of SplitMix64 seeded with 0 (Vigna's reference C implementation).
        assert_eq!(SplitMix64::new(0).next_u64(), 0xE220_A839_7B1D_CDAF);
    }

    #[test]
    fn same_seed_same_stream_and_distinct_samples() {
        let (mut a, mut b) = (SplitMix64::new(7), SplitMix64::new(7));
        for _ in 0..100 {
            assert_eq!(a.next_u64(), b.next_u64());
        }
        let mut s = Vec::new();
        for _ in 0..1000 {
            a.sample_distinct(5, 3, &mut s);
            assert_eq!(s.len(), 3);
            assert!(s[0] != s[1] && s[0] != s[2] && s[1] != s[2] && s.iter().all(|&i| i < 5));
        }
    }

    #[test]
    fn uniform_and_normal_moments() {
        let mut r = SplitMix64::new(1);
        let n = 20_000;
        let (mut m, mut v) = (0.0, 0.0);
        for _ in 0..n {
            let x = r.normal();
            m += x;
            v += x * x;
        }
        m /= n as f64;
        v = v / n as f64 - m * m;
        assert!(m.abs() < 0.03 && (v - 1.0).abs() < 0.05, "mean {m} var {v}");
        let mut counts = [0usize; 4];
        for _ in 0..n {
            counts[r.below(4)] += 1;
        }
        assert!(counts.iter().all(|&c| (c as f64 - n as f64 / 4.0).abs() < 300.0), "{counts:?}");
    }
}
