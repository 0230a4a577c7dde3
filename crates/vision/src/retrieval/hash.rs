//! Hash maps keyed by integer ids (map points, keyframes): `rustc-hash`'s FxHash. The std
//! SipHash defends against adversarial keys, which server-chosen ids are not; gathering a place
//! touches ~10⁵ ids per query, and rebuilding the covisibility graph inserts one entry per map
//! point, where SipHash alone costs milliseconds (seconds at start-up).

pub type IdHashMap<K, V> = rustc_hash::FxHashMap<K, V>;
