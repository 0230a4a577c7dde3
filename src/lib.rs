//! lifemap: a shared, persistent visual map service for robot fleets. See `ARCHITECTURE.md`.

pub use lifemap_geometry::{features, geometry, rng};
pub use lifemap_graph as graph;
pub use lifemap_pipeline::{fixtures, lifelong, merge, reloc};
pub use lifemap_vision::{estimation, loop_detection, matching, orb, retrieval, vocab};

pub mod api;
pub mod auth;
pub mod background;
pub mod bench;
pub mod cli;
pub mod client;
pub mod codec;
pub mod dashboard;
pub mod demo;
pub mod export;
pub mod generic_vocabulary;
pub mod indexes;
pub mod model;
pub mod server;
pub mod service;
pub mod shutdown;
pub mod sim;
pub mod store;
pub mod tasks;
pub mod transfer;
