//! The HTTP client used by `lifemap upload`, the operator CLI, the demo, the benches and the
//! integration tests: the `lifemap-client` crate (`crates/client`), re-exported under its old
//! path so `lifemap::client::Client` keeps working.

pub use lifemap_client::*;
