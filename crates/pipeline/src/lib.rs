//! lifemap's pipelines over the core algorithms, free of HTTP, SQL and the async runtime:
//!
//! - [`model`]: the domain types the server's layers exchange (ids, upload batches, stored
//!   keyframes, sessions, places and experiences).
//! - [`reloc`]: relocalization of one frame against a map view.
//! - [`merge`]: session merging (closure search, consensus, pose graph).
//! - [`lifelong`]: the lifelong bounds (culling, places, the experience novelty gate).
//! - `fixtures` (feature `fixtures`): simulator-built inputs for tests and benches.

// The core crates under the paths the modules use.
use lifemap_geometry::{features, geometry};
use lifemap_graph as graph;
#[cfg(any(test, feature = "fixtures"))]
use lifemap_sim as sim;
use lifemap_vision::{estimation, matching, retrieval, vocab};

#[cfg(any(test, feature = "fixtures"))]
pub mod fixtures;
pub mod lifelong;
pub mod merge;
pub mod model;
pub mod reloc;
