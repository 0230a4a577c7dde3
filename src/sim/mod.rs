//! The warehouse simulator (`lifemap-sim`, re-exported whole) and what lifemap does with its
//! output: session and query files in the upload schema ([`mod@file`]), `lifemap sim` ([`run()`],
//! writing `session-<i>.json` and `queries.json`) and its speed measurement ([`bench`]).

pub use lifemap_sim::*;

pub mod bench;
pub mod file;
pub mod run;

#[cfg(test)]
mod tests;

pub use bench::{SimBench, bench_simulate};
pub use file::{FileError, FileOptions, QueriesFile, SessionFile};
pub use run::{Preset, RunError, SimArgs, SimSummary, run};
