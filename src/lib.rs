//! lifemap: a shared, persistent visual map service for robot fleets. See `ARCHITECTURE.md`.

pub mod api;
pub mod bench;
pub mod client;
pub mod codec;
pub mod demo;
pub mod engine;
pub mod estimation;
pub mod features;
pub mod geometry;
pub mod graph;
pub mod lifelong;
pub mod loop_detection;
pub mod matching;
pub mod merge;
pub mod model;
pub mod orb;
pub mod reloc;
pub mod retrieval;
pub mod rng;
pub mod server;
pub mod sim;
pub mod store;
pub mod tasks;
pub mod upkeep;
pub mod vocab;
