//! The simulator's own pseudo-random number generator.
//!
//! Every test and benchmark of lifemap runs on simulated data, so a seed must produce the *same
//! bytes* forever: a regression in relocalization accuracy has to be a regression of lifemap, not of
//! a dependency. Crates like `rand` explicitly reserve the right to change their generators' output
//! between versions (`StdRng` is documented as not reproducible across releases), and their normal
//! samplers have changed algorithm before. So the simulator owns its generator:
//!
//! - **xoshiro256\*\*** (Blackman & Vigna, 2018) for the stream: fast, 256-bit state, passes BigCrush.
//! - **splitmix64** to expand a 64-bit seed into the state (the seeding its authors recommend) and to
//!   derive independent sub-streams from `(seed, tag, index)`, so that e.g. keyframe 17 of session 2
//!   draws the same numbers whatever else is simulated, and sessions can run on separate threads.
//! - **Box–Muller** for normal variates (both outputs used), uniforms from the top 53 bits.
//!
//! Only integer arithmetic and IEEE-754 basic operations plus `ln`, `sqrt`, `sin`, `cos` are used; the
//! output is bit-identical on every platform whose libm rounds those the same (all tier-1 targets).

use lifemap_geometry::features::Descriptor;

pub use lifemap_geometry::rng::splitmix64;

/// Mix a seed with a stream tag and an index into a new, decorrelated 64-bit seed.
pub fn derive_seed(seed: u64, tag: Stream, index: u64) -> u64 {
    let mut s = seed;
    let a = splitmix64(&mut s);
    let mut t = a ^ (tag as u64).wrapping_mul(0xD1B5_4A32_D192_ED03);
    let b = splitmix64(&mut t);
    let mut u = b ^ index.wrapping_mul(0x8CB9_2BA7_2F3D_8DD7);
    splitmix64(&mut u)
}

/// The named random streams of the simulator. Each consumer draws from its own stream so that
/// changing how many numbers one part consumes does not shift the numbers of another.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    World = 1,
    Appearance = 2,
    Drift = 3,
    Frame = 4,
    Points = 5,
    Queries = 6,
    QueryFrame = 7,
    SessionStart = 8,
}

/// xoshiro256** generator with a Box–Muller normal sampler.
#[derive(Debug, Clone)]
pub struct SimRng {
    s: [u64; 4],
    spare_normal: Option<f64>,
}

impl SimRng {
    /// Seed the 256-bit state from a 64-bit seed with splitmix64 (never all-zero).
    pub fn new(seed: u64) -> SimRng {
        let mut sm = seed;
        let s =
            [splitmix64(&mut sm), splitmix64(&mut sm), splitmix64(&mut sm), splitmix64(&mut sm)];
        SimRng { s, spare_normal: None }
    }

    /// A generator for sub-stream `(tag, index)` of `seed`.
    pub fn stream(seed: u64, tag: Stream, index: u64) -> SimRng {
        SimRng::new(derive_seed(seed, tag, index))
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1) with 53 random bits.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    #[inline]
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// Uniform integer in [0, n) (Lemire's multiply-shift; the tiny bias for huge `n` is irrelevant here).
    #[inline]
    pub fn below(&mut self, n: usize) -> usize {
        ((self.next_u64() as u128 * n as u128) >> 64) as usize
    }

    /// True with probability `p`.
    #[inline]
    pub fn chance(&mut self, p: f64) -> bool {
        self.uniform() < p
    }

    /// Standard normal variate by the Box–Muller transform.
    pub fn normal(&mut self) -> f64 {
        if let Some(z) = self.spare_normal.take() {
            return z;
        }
        // 1 - u lies in (0, 1], so the logarithm is finite.
        let u1 = 1.0 - self.uniform();
        let u2 = self.uniform();
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * u2).sin_cos();
        self.spare_normal = Some(r * s);
        r * c
    }

    /// Normal variate with standard deviation `sigma` (zero sigma draws nothing and returns 0,
    /// so noise-free configurations consume no randomness for that noise source).
    #[inline]
    pub fn gaussian(&mut self, sigma: f64) -> f64 {
        if sigma == 0.0 { 0.0 } else { sigma * self.normal() }
    }

    /// A uniformly random 256-bit descriptor.
    pub fn descriptor(&mut self) -> Descriptor {
        Descriptor::from_words([self.next_u64(), self.next_u64(), self.next_u64(), self.next_u64()])
    }

    /// A 64-bit word whose bits are independently 1 with probability `p` (rounded to a multiple of
    /// 2⁻¹⁶). Built from the binary expansion `p = 0.b₁b₂…b₁₆`: starting from the last digit, a fresh
    /// random word is OR-ed in for a 1 digit and AND-ed for a 0 digit, which halves-and-shifts the
    /// probability exactly. Costs at most 16 draws for 64 bits and has no branches on the data.
    pub fn bernoulli_mask(&mut self, p: f64) -> u64 {
        let q = (p.clamp(0.0, 1.0) * 65536.0).round() as u32;
        if q == 0 {
            return 0;
        }
        if q >= 65536 {
            return u64::MAX;
        }
        let mut mask = 0u64;
        // Digits below the lowest set digit would AND into an all-zero word: skip them.
        for digit in q.trailing_zeros()..16 {
            let r = self.next_u64();
            mask = if (q >> digit) & 1 == 1 { mask | r } else { mask & r };
        }
        mask
    }

    /// Flip each of the 256 bits independently with probability `p` (to 2⁻¹⁶, see [`Self::bernoulli_mask`]).
    pub fn flip_bits(&mut self, d: &mut Descriptor, p: f64) {
        if p <= 0.0 {
            return;
        }
        let mut w = d.words();
        for word in &mut w {
            *word ^= self.bernoulli_mask(p);
        }
        *d = Descriptor::from_words(w);
    }

    /// Fisher–Yates shuffle.
    pub fn shuffle<T>(&mut self, v: &mut [T]) {
        for i in (1..v.len()).rev() {
            let j = self.below(i + 1);
            v.swap(i, j);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn xoshiro_matches_reference_vector() {
        // Reference: xoshiro256** with state {1, 2, 3, 4} (from the authors' C code) yields
        // 11520, 0, 1509978240, 1215971899390074240 as its first outputs.
        let mut r = SimRng { s: [1, 2, 3, 4], spare_normal: None };
        assert_eq!(r.next_u64(), 11520);
        assert_eq!(r.next_u64(), 0);
        assert_eq!(r.next_u64(), 1509978240);
        assert_eq!(r.next_u64(), 1215971899390074240);
    }

    #[test]
    fn normal_has_unit_moments() {
        let mut r = SimRng::new(7);
        let n = 200_000;
        let (mut m, mut m2) = (0.0, 0.0);
        for _ in 0..n {
            let z = r.normal();
            m += z;
            m2 += z * z;
        }
        let mean = m / n as f64;
        let var = m2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.01, "var {var}");
    }

    #[test]
    fn flip_rate_matches_probability() {
        let mut r = SimRng::new(11);
        let base = Descriptor([0; 32]);
        for &p in &[0.03, 0.2, 0.5, 0.123457] {
            let trials = 4000;
            let mut total = 0u64;
            for _ in 0..trials {
                let mut d = base;
                r.flip_bits(&mut d, p);
                total += u64::from(d.distance(&base));
            }
            let mean = total as f64 / trials as f64;
            let expected = 256.0 * (p * 65536.0f64).round() / 65536.0;
            assert!((mean - expected).abs() < 0.03 * expected + 0.2, "p {p}: {mean} vs {expected}");
        }
    }

    #[test]
    fn streams_are_independent_and_reproducible() {
        let a = SimRng::stream(5, Stream::Frame, 3).next_u64();
        assert_eq!(a, SimRng::stream(5, Stream::Frame, 3).next_u64());
        assert_ne!(a, SimRng::stream(5, Stream::Frame, 4).next_u64());
        assert_ne!(a, SimRng::stream(5, Stream::Drift, 3).next_u64());
        assert_ne!(a, SimRng::stream(6, Stream::Frame, 3).next_u64());
    }
}
