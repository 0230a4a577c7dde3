//! g2o pose-graph text (`lifemap graph optimize`, `bench graph`): parse, build the problem,
//! and run a few LM iterations on small graphs (typed errors, never a panic).
#![no_main]

use libfuzzer_sys::fuzz_target;
use lifemap::graph::{DEFAULT_PRIOR_SIGMA, G2oGraph, LmOptions, optimize, parse_g2o};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let Ok(graph) = parse_g2o(text) else { return };
    let options = LmOptions { max_iterations: 5, ..LmOptions::default() };
    match graph {
        G2oGraph::Planar(file) => {
            if let Ok((problem, initial)) = file.to_problem(DEFAULT_PRIOR_SIGMA)
                && problem.len() <= 64
            {
                let _ = optimize(&problem, &initial, &options);
            }
        }
        G2oGraph::Spatial(file) => {
            if let Ok((problem, initial)) = file.to_problem(DEFAULT_PRIOR_SIGMA)
                && problem.len() <= 64
            {
                let _ = optimize(&problem, &initial, &options);
            }
        }
    }
});
