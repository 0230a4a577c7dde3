//! Image features as the server receives them: keypoints and 256-bit binary descriptors.

pub mod descriptor;

pub use descriptor::{Descriptor, Keypoint};
