//! Benchmarks behind `lifemap bench …`: they print what they measured. Speed targets live here,
//! never in timed unit tests.

pub mod lifelong;
pub mod rebuild;
pub mod upload;
