//! placeholder
pub struct RelocBenchConfig;
pub struct RelocBenchReport;
pub fn bench_reloc(_c: &RelocBenchConfig) -> RelocBenchReport {
    RelocBenchReport
}
