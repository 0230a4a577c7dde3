//! Integer-id hashing for relocalization: the id hasher (defined in `retrieval::hash`, which
//! the covisibility graph shares) and a reusable dedupe table.

pub use crate::retrieval::hash::IdHashMap;

/// FxHash's multiplier (the slot hash of [`IdSlots`]).
const K: u64 = 0xF135_7AEA_2E62_A9C5;

/// Reusable `u64 → u32` table for deduplicating the map points of one query's places.
///
/// Open addressing with linear probing; slots carry a generation stamp, so [`IdSlots::clear`]
/// is O(1) and a scratch table is reused across queries without touching its memory. A query
/// inserts ~6·10⁴ observations of ~2.5·10⁴ points: at ≤ 50 % load that is ~1 probe, i.e. one
/// cache line (key, value and stamp share a slot), per lookup.
#[derive(Debug, Clone, Default)]
pub struct IdSlots {
    slots: Vec<Slot>,
    generation: u32,
    len: usize,
}

#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    key: u64,
    value: u32,
    /// The slot is occupied iff `stamp == IdSlots::generation` (never 0 once in use).
    stamp: u32,
}

impl IdSlots {
    /// Forget every entry (O(1) except once per 2³² generations).
    pub fn clear(&mut self) {
        self.len = 0;
        self.generation = self.generation.wrapping_add(1);
        if self.generation == 0 {
            self.slots.iter_mut().for_each(|s| s.stamp = 0);
            self.generation = 1;
        }
    }

    #[inline]
    fn slot_of(key: u64, mask: usize) -> usize {
        ((key ^ (key >> 29)).wrapping_mul(K) >> 32) as usize & mask
    }

    /// The value stored for `key`, or insert `make()` and return it; `true` iff inserted.
    #[inline]
    pub fn get_or_insert(&mut self, key: u64, make: impl FnOnce() -> u32) -> (u32, bool) {
        if 2 * (self.len + 1) > self.slots.len() {
            self.grow();
        }
        let mask = self.slots.len() - 1;
        let mut i = Self::slot_of(key, mask);
        loop {
            let slot = &mut self.slots[i];
            if slot.stamp != self.generation {
                let value = make();
                *slot = Slot { key, value, stamp: self.generation };
                self.len += 1;
                return (value, true);
            }
            if slot.key == key {
                return (slot.value, false);
            }
            i = (i + 1) & mask;
        }
    }

    /// Double the capacity (at least 4096 slots), re-inserting the live entries.
    fn grow(&mut self) {
        // Generation 0 only exists before the first growth, when there is nothing to keep.
        let live = self.generation;
        let capacity = (self.slots.len() * 2).max(1 << 12);
        let old = std::mem::replace(&mut self.slots, vec![Slot::default(); capacity]);
        self.generation = 1;
        self.len = 0;
        let mask = capacity - 1;
        for slot in old.into_iter().filter(|s| live != 0 && s.stamp == live) {
            let mut i = Self::slot_of(slot.key, mask);
            while self.slots[i].stamp == self.generation {
                i = (i + 1) & mask;
            }
            self.slots[i] = Slot { stamp: self.generation, ..slot };
            self.len += 1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::IdSlots;

    #[test]
    fn id_slots_dedupe_across_growth_and_clear() {
        let mut t = IdSlots::default();
        for round in 0..3u64 {
            t.clear();
            // Enough keys to force several growths; keys collide in their low bits on purpose.
            for k in 0..20_000u64 {
                let key = (k << 40) | round;
                let (v, fresh) = t.get_or_insert(key, || k as u32);
                assert!(fresh, "key {key} seen before in round {round}");
                assert_eq!(v, k as u32);
            }
            for k in (0..20_000u64).step_by(7) {
                let (v, fresh) = t.get_or_insert((k << 40) | round, || u32::MAX);
                assert!(!fresh);
                assert_eq!(v, k as u32);
            }
            assert_eq!(t.len, 20_000);
        }
    }
}
