//! lifemap's base layer: rigid-body geometry and the camera model, binary feature descriptors and
//! the deterministic PRNG. Depends on nothing of lifemap; everything else depends on it.

pub mod features;
pub mod geometry;
pub mod rng;
