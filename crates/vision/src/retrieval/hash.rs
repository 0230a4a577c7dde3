//! A fast hasher for integer ids (map points, keyframes). The std SipHash defends against
//! adversarial keys, which server-chosen ids are not; gathering a place touches ~10⁵ ids per
//! query, and rebuilding the covisibility graph inserts one entry per map point, where SipHash
//! alone costs milliseconds (seconds at start-up).

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

/// Multiply-rotate hasher (FxHash's mixing step) for `u64` keys.
#[derive(Debug, Default, Clone, Copy)]
pub struct IdHasher(u64);

pub const K: u64 = 0xF135_7AEA_2E62_A9C5;

impl Hasher for IdHasher {
    #[inline]
    fn finish(&self) -> u64 {
        self.0.rotate_left(26)
    }

    #[inline]
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ b as u64).wrapping_mul(K);
        }
    }

    #[inline]
    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0 ^ v).wrapping_mul(K);
    }

    #[inline]
    fn write_u32(&mut self, v: u32) {
        self.write_u64(v as u64);
    }

    #[inline]
    fn write_usize(&mut self, v: usize) {
        self.write_u64(v as u64);
    }
}

pub type IdHashMap<K, V> = HashMap<K, V, BuildHasherDefault<IdHasher>>;
