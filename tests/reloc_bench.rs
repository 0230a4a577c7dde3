//! Runs the relocalization benchmark (`lifemap bench reloc` calls the same function):
//! `cargo test --release --test reloc_bench -- --ignored --nocapture`.

use lifemap::bench::reloc::{RelocBenchConfig, bench_reloc};

#[test]
#[ignore = "benchmark: minutes in release, run by hand"]
fn reloc_benchmark() {
    let mut config = RelocBenchConfig::default();
    if let Ok(n) = std::env::var("RELOC_BENCH_QUERIES") {
        config.sim.queries.count = n.parse().expect("query count");
    }
    if let Ok(s) = std::env::var("RELOC_BENCH_SIZES") {
        config.map_sizes = s.split(',').map(|x| x.parse().expect("size")).collect();
    }
    if let Ok(k) = std::env::var("RELOC_BENCH_TOP_K") {
        config.reloc.top_k = k.parse().expect("top_k");
    }
    if let Ok(k) = std::env::var("RELOC_BENCH_NEIGHBOURS") {
        config.reloc.group_neighbours = k.parse().expect("neighbours");
    }
    let report = bench_reloc(&config).expect("bench runs");
    println!("{report}");
}
