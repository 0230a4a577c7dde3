//! ORB extraction timings on one image (single thread), for `lifemap bench`.

use std::time::{Duration, Instant};

use crate::orb::GrayImage;
use crate::orb::OrbExtractor;

/// Wall-clock timings of repeated extraction on one image (single thread).
#[derive(Debug, Clone, PartialEq)]
pub struct ExtractionTiming {
    pub iterations: usize,
    pub features: usize,
    pub min: Duration,
    pub median: Duration,
    pub mean: Duration,
}

impl std::fmt::Display for ExtractionTiming {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        write!(
            f,
            "{} runs: min {:.2} ms, median {:.2} ms, mean {:.2} ms",
            self.iterations,
            ms(self.min),
            ms(self.median),
            ms(self.mean)
        )
    }
}

/// Extracts `iterations` (≥ 1) times after one warm-up run and reports the timings.
pub fn bench_extraction(
    extractor: &OrbExtractor,
    image: &GrayImage,
    iterations: usize,
) -> ExtractionTiming {
    let iterations = iterations.max(1);
    let features = std::hint::black_box(extractor.extract(image)).len();
    let mut times: Vec<Duration> = (0..iterations)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(extractor.extract(std::hint::black_box(image)));
            t.elapsed()
        })
        .collect();
    times.sort_unstable();
    let total: Duration = times.iter().sum();
    ExtractionTiming {
        iterations,
        features,
        min: times[0],
        median: times[iterations / 2],
        mean: total / iterations as u32,
    }
}
