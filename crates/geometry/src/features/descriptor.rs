//! 256-bit ORB/BRIEF descriptors and keypoints.
//!
//! A descriptor is stored as 32 bytes in the order the client sent them; Hamming distance XORs
//! four little-endian `u64` words and counts bits (one POPCNT each with `target-cpu=x86-64-v2`,
//! set in `.cargo/config.toml`).

/// One 256-bit binary descriptor, bytes as sent by the client (OpenCV's byte order).
#[derive(Clone, Copy, PartialEq, Eq, Hash, Default)]
#[repr(transparent)]
pub struct Descriptor(pub [u8; 32]);

impl std::fmt::Debug for Descriptor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        for b in &self.0[..8] {
            write!(f, "{b:02x}")?;
        }
        write!(f, "…")
    }
}

impl Descriptor {
    pub const BYTES: usize = 32;
    pub const BITS: u32 = 256;

    #[inline]
    pub fn words(&self) -> [u64; 4] {
        let mut w = [0u64; 4];
        for (i, chunk) in self.0.chunks_exact(8).enumerate() {
            w[i] = u64::from_le_bytes(chunk.try_into().expect("8-byte chunk"));
        }
        w
    }

    #[inline]
    pub fn from_words(w: [u64; 4]) -> Descriptor {
        let mut b = [0u8; 32];
        for (i, word) in w.iter().enumerate() {
            b[i * 8..i * 8 + 8].copy_from_slice(&word.to_le_bytes());
        }
        Descriptor(b)
    }

    /// Hamming distance (number of differing bits), 0..=256.
    #[inline]
    pub fn distance(&self, other: &Descriptor) -> u32 {
        let (a, b) = (self.words(), other.words());
        (a[0] ^ b[0]).count_ones()
            + (a[1] ^ b[1]).count_ones()
            + (a[2] ^ b[2]).count_ones()
            + (a[3] ^ b[3]).count_ones()
    }

    #[inline]
    pub fn bit(&self, i: usize) -> bool {
        self.0[i / 8] >> (i % 8) & 1 == 1
    }

    #[inline]
    pub fn flip(&mut self, i: usize) {
        self.0[i / 8] ^= 1 << (i % 8);
    }

    /// Reinterpret a byte slice of length `32 · n` as `n` descriptors.
    pub fn vec_from_bytes(bytes: &[u8]) -> Option<Vec<Descriptor>> {
        if !bytes.len().is_multiple_of(Self::BYTES) {
            return None;
        }
        Some(
            bytes
                .chunks_exact(Self::BYTES)
                .map(|c| Descriptor(c.try_into().expect("32-byte chunk")))
                .collect(),
        )
    }

    pub fn slice_to_bytes(d: &[Descriptor]) -> Vec<u8> {
        let mut out = Vec::with_capacity(d.len() * Self::BYTES);
        for x in d {
            out.extend_from_slice(&x.0);
        }
        out
    }
}

/// A detected keypoint in raw pixels. `angle` is in degrees, −1 when unknown (as OpenCV).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Keypoint {
    pub x: f32,
    pub y: f32,
    pub octave: u8,
    pub angle: f32,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hamming_counts_bits() {
        let a = Descriptor([0u8; 32]);
        let mut b = a;
        assert_eq!(a.distance(&b), 0);
        for i in [0, 7, 63, 64, 200, 255] {
            b.flip(i);
        }
        assert_eq!(a.distance(&b), 6);
        assert!(b.bit(200) && !b.bit(201));
        assert_eq!(Descriptor::from_words(b.words()), b);
    }
}
