//! `lifemap bench reloc`: precision, recall and latency on the warehouse simulator.
//!
//! The map is session 0 (day) of the default warehouse, in its own reported (drifting) frame,
//! which defines the map frame. Bigger maps replicate it as extra sessions in the map frame
//! with every descriptor bit flipped with probability `replica_flip_probability` (ANCHORS.md's
//! lifelong-map model: places repeat many times, posting lists grow), with fresh point ids.
//! Queries: the simulator's kidnapped frames (day / night / pallets moved, 20 % out of map in an
//! annex built from the same rack template).
//!
//! The mapping session drives one lap (a second lap of raw, drifting odometry would hold every
//! place twice at different map positions; a real map would have closed that loop).
//!
//! Scoring against the truth expressed locally at the answering keyframe (see
//! `tests::local_error`): `T_kf←camera` estimated vs true, because the map frame is a drifted
//! copy of the world. A *wrong* answer is `localized` with > 0.5 m or > 5° error, or any
//! `localized` out-of-map query. A *correct* answer is < 10 cm and < 2°.

use std::collections::HashMap;
use std::fmt;
use std::time::Instant;

use super::thread_cpu_ns;
use crate::estimation::SplitMix64;
use crate::features::Descriptor;
use crate::fixtures::reloc::add_sim_session;
use crate::geometry::{Pose, se3};
use crate::reloc::{
    InMemoryMap, KeyframeInput, Query, RelocConfig, RelocScratch, RelocStatus, Relocalizer,
    StageTimings, keyframe_id, point_id,
};
use crate::retrieval::{InvertedIndex, KeyframeId, Scoring};
use crate::sim::{Appearance, SimConfig, simulate};
use crate::vocab::{TrainParams, Vocabulary, train};

#[derive(Debug, Clone)]
pub struct RelocBenchConfig {
    pub sim: SimConfig,
    /// Map sizes (keyframes) to measure; sizes below session 0's keyframe count use session 0.
    pub map_sizes: Vec<usize>,
    pub replica_flip_probability: f64,
    pub vocab: TrainParams,
    pub reloc: RelocConfig,
}

impl Default for RelocBenchConfig {
    fn default() -> Self {
        let mut sim = SimConfig::default();
        sim.queries.count = 2000;
        // One lap: raw odometry without loop closure would otherwise put every place into the
        // map twice, metres apart (drift), which is a genuinely ambiguous map.
        sim.route.laps = 1;
        RelocBenchConfig {
            sim,
            map_sizes: vec![1_000, 10_000],
            replica_flip_probability: 1.0 / 8.0,
            vocab: TrainParams::default(),
            reloc: RelocConfig::default(),
        }
    }
}

/// Counts per query class.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ClassCounts {
    pub queries: usize,
    pub localized: usize,
    /// Localized within 10 cm and 2°.
    pub correct: usize,
    /// Localized with > 0.5 m or > 5° (or out of map).
    pub wrong: usize,
    pub ambiguous: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SizeReport {
    pub keyframes: usize,
    pub day: ClassCounts,
    pub night: ClassCounts,
    pub pallets_moved: ClassCounts,
    pub out_of_map: ClassCounts,
    /// Wrong answers / localized answers.
    pub precision: f64,
    /// End-to-end latency (µs, wall clock).
    pub p50_us: u64,
    pub p99_us: u64,
    /// The same per query in CPU time of the calling thread (µs; 64-bit Linux, `None`
    /// elsewhere). On a shared machine the wall-clock tail is largely time spent waiting for a
    /// core, which this excludes (it still includes slowdowns from shared caches and
    /// hyperthreads).
    pub cpu_p50_us: Option<u64>,
    pub cpu_p99_us: Option<u64>,
    /// Median per stage (µs).
    pub median_stages: StageTimings,
    /// 99th percentile per stage (µs), each stage sorted on its own.
    pub p99_stages: StageTimings,
    pub mean_stages: StageTimings,
    pub seconds: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct RelocBenchReport {
    pub session0_keyframes: usize,
    pub vocabulary_words: usize,
    pub setup_seconds: f64,
    pub sizes: Vec<SizeReport>,
}

fn percentile(sorted: &[u64], p: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn flip_randomly(d: &Descriptor, p: f64, rng: &mut SplitMix64) -> Descriptor {
    let mut out = *d;
    for b in 0..256 {
        if rng.uniform() < p {
            out.flip(b);
        }
    }
    out
}

/// Run the benchmark (release build: ~1–3 minutes for the default 2000 queries at 1k and 10k).
pub fn bench_reloc(config: &RelocBenchConfig) -> Result<RelocBenchReport, String> {
    let t_setup = Instant::now();
    let sim = simulate(&config.sim).map_err(|e| e.to_string())?;
    let s0 = sim.sessions.first().ok_or("no session")?;
    let docs: Vec<&[Descriptor]> = s0.keyframes.iter().map(|k| k.descriptors.as_slice()).collect();
    let vocab = train(&docs, &config.vocab).map_err(|e| e.to_string())?;
    let setup_seconds = t_setup.elapsed().as_secs_f64();
    let reloc = Relocalizer::new(config.reloc.clone()).map_err(|e| e.to_string())?;

    // Keyframe id → (reported T_map←kf, GT T_world←kf), for local scoring.
    let mut frames: HashMap<KeyframeId, (Pose, Pose)> = HashMap::new();
    let mut sizes = Vec::new();
    let mut map = InMemoryMap::new(config.reloc.levels_up);
    add_sim_session(&mut map, s0, Some(Pose::identity()), &vocab).map_err(|e| e.to_string())?;
    for (i, k) in s0.keyframes.iter().enumerate() {
        frames.insert(keyframe_id(0, i), (k.pose, k.ground_truth));
    }
    let mut rng = SplitMix64::new(0xBE7C);
    let mut replica = 0usize;
    let mut sorted_sizes = config.map_sizes.clone();
    sorted_sizes.sort_unstable();
    for &target in &sorted_sizes {
        // Grow by whole or partial replicas of session 0.
        while map.num_keyframes() < target {
            replica += 1;
            let s = map.add_session(Some(Pose::identity()));
            let sid = replica; // replica sessions use id space `replica`
            for p in &s0.points {
                map.add_point(s, point_id(sid, p.id), p.position).map_err(|e| e.to_string())?;
            }
            for (i, k) in s0.keyframes.iter().enumerate() {
                if map.num_keyframes() >= target {
                    break;
                }
                let id = keyframe_id(sid, i);
                map.add_keyframe(
                    s,
                    KeyframeInput {
                        id,
                        t_session_keyframe: k.pose,
                        keypoints: k.keypoints.clone(),
                        descriptors: k
                            .descriptors
                            .iter()
                            .map(|d| flip_randomly(d, config.replica_flip_probability, &mut rng))
                            .collect(),
                        points: k.landmarks.iter().map(|l| l.map(|p| point_id(sid, p))).collect(),
                    },
                    &vocab,
                )
                .map_err(|e| e.to_string())?;
                frames.insert(id, (k.pose, k.ground_truth));
            }
        }
        let index = map.build_index(Scoring::L1).map_err(|e| e.to_string())?;
        sizes.push(run_size(&reloc, &map, &index, &vocab, &sim.queries, &frames));
    }
    Ok(RelocBenchReport {
        session0_keyframes: s0.keyframes.len(),
        vocabulary_words: vocab.num_words(),
        setup_seconds,
        sizes,
    })
}

/// Reads / writes one stage of [`StageTimings`].
type Getter = fn(&StageTimings) -> u64;
type Setter = fn(&mut StageTimings) -> &mut u64;

fn run_size(
    reloc: &Relocalizer,
    map: &InMemoryMap,
    index: &crate::retrieval::InvertedIndex,
    vocab: &Vocabulary,
    queries: &[crate::sim::SimQuery],
    frames: &HashMap<KeyframeId, (Pose, Pose)>,
) -> SizeReport {
    let t = Instant::now();
    let mut scratch = RelocScratch::default();
    let (mut day, mut night, mut moved, mut out) = Default::default();
    let mut stages: Vec<StageTimings> = Vec::with_capacity(queries.len());
    let mut cpu_us: Vec<u64> = Vec::with_capacity(queries.len());
    for q in queries {
        let cpu_before = thread_cpu_ns();
        let result = reloc.relocalize_with_scratch(
            map,
            index,
            vocab,
            &Query {
                camera: q.camera,
                keypoints: &q.keypoints,
                descriptors: &q.descriptors,
                prior: None,
            },
            &mut scratch,
        );
        if let (Some(a), Some(b)) = (cpu_before, thread_cpu_ns()) {
            cpu_us.push(b.saturating_sub(a) / 1000);
        }
        let Ok(o) = result else {
            continue;
        };
        stages.push(o.timings_us);
        let class: &mut ClassCounts = match (q.in_map, q.appearance) {
            (false, _) => &mut out,
            (true, Appearance::Day) => &mut day,
            (true, Appearance::Night) => &mut night,
            (true, Appearance::PalletsMoved) => &mut moved,
        };
        class.queries += 1;
        class.ambiguous += usize::from(o.status == RelocStatus::Ambiguous);
        if o.status != RelocStatus::Localized {
            continue;
        }
        class.localized += 1;
        let (Some(pose), Some(kf)) = (o.pose, o.keyframe) else {
            continue;
        };
        let Some((reported, truth_kf)) = frames.get(&kf) else {
            class.wrong += 1;
            continue;
        };
        let (rot, dist) =
            se3::pose_error(&(reported.inverse() * pose), &(truth_kf.inverse() * q.ground_truth));
        let deg = rot.to_degrees();
        if !q.in_map || dist > crate::fixtures::WRONG_M || deg > crate::fixtures::WRONG_DEG {
            class.wrong += 1;
        } else if dist < 0.1 && deg < 2.0 {
            class.correct += 1;
        }
    }
    cpu_us.sort_unstable();
    let localized = day.localized + night.localized + moved.localized + out.localized;
    let wrong = day.wrong + night.wrong + moved.wrong + out.wrong;
    let field = |f: fn(&StageTimings) -> u64| {
        let mut v: Vec<u64> = stages.iter().map(f).collect();
        v.sort_unstable();
        let mean = if v.is_empty() { 0 } else { v.iter().sum::<u64>() / v.len() as u64 };
        (v, mean)
    };
    let mut median = StageTimings::default();
    let mut p99 = StageTimings::default();
    let mut mean = StageTimings::default();
    let getters: [(Getter, Setter); 6] = [
        (|s| s.bow, |s| &mut s.bow),
        (|s| s.retrieve, |s| &mut s.retrieve),
        (|s| s.matching, |s| &mut s.matching),
        (|s| s.ransac, |s| &mut s.ransac),
        (|s| s.refine, |s| &mut s.refine),
        (|s| s.total, |s| &mut s.total),
    ];
    let mut totals = Vec::new();
    for (get, set) in getters {
        let (v, m) = field(get);
        *set(&mut median) = percentile(&v, 0.5);
        *set(&mut p99) = percentile(&v, 0.99);
        *set(&mut mean) = m;
        totals = v;
    }
    SizeReport {
        keyframes: map.num_keyframes(),
        day,
        night,
        pallets_moved: moved,
        out_of_map: out,
        precision: if localized == 0 { 1.0 } else { 1.0 - wrong as f64 / localized as f64 },
        p50_us: percentile(&totals, 0.5),
        p99_us: percentile(&totals, 0.99),
        cpu_p50_us: (!cpu_us.is_empty()).then(|| percentile(&cpu_us, 0.5)),
        cpu_p99_us: (!cpu_us.is_empty()).then(|| percentile(&cpu_us, 0.99)),
        median_stages: median,
        p99_stages: p99,
        mean_stages: mean,
        seconds: t.elapsed().as_secs_f64(),
    }
}

fn rate(c: &ClassCounts, n: usize) -> String {
    if c.queries == 0 {
        return "-".into();
    }
    format!("{:.1} %", 100.0 * n as f64 / c.queries as f64)
}

impl fmt::Display for RelocBenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "reloc bench: session 0 = {} keyframes, vocabulary {} words, setup {:.1} s",
            self.session0_keyframes, self.vocabulary_words, self.setup_seconds
        )?;
        for s in &self.sizes {
            writeln!(
                f,
                "M = {} keyframes ({:.1} s): precision {:.4}, wrong {}; p50 {:.2} ms, p99 {:.2} ms",
                s.keyframes,
                s.seconds,
                s.precision,
                s.day.wrong + s.night.wrong + s.pallets_moved.wrong + s.out_of_map.wrong,
                s.p50_us as f64 / 1e3,
                s.p99_us as f64 / 1e3
            )?;
            if let (Some(c50), Some(c99)) = (s.cpu_p50_us, s.cpu_p99_us) {
                writeln!(
                    f,
                    "  thread CPU time per query: p50 {:.2} ms, p99 {:.2} ms",
                    c50 as f64 / 1e3,
                    c99 as f64 / 1e3
                )?;
            }
            for (name, c) in [
                ("day", &s.day),
                ("night", &s.night),
                ("pallets_moved", &s.pallets_moved),
                ("out_of_map", &s.out_of_map),
            ] {
                writeln!(
                    f,
                    "  {name:<14} n={:<5} localized {:<8} correct(<10cm,<2°) {:<8} wrong {} ambiguous {}",
                    c.queries,
                    rate(c, c.localized),
                    rate(c, c.correct),
                    c.wrong,
                    c.ambiguous
                )?;
            }
            let (m, a) = (&s.median_stages, &s.mean_stages);
            writeln!(
                f,
                "  stages µs median/mean: bow {}/{} retrieve {}/{} match {}/{} ransac {}/{} refine {}/{} total {}/{}",
                m.bow,
                a.bow,
                m.retrieve,
                a.retrieve,
                m.matching,
                a.matching,
                m.ransac,
                a.ransac,
                m.refine,
                a.refine,
                m.total,
                a.total
            )?;
            let p = &s.p99_stages;
            writeln!(
                f,
                "  stages µs p99: bow {} retrieve {} match {} ransac {} refine {} total {}",
                p.bow, p.retrieve, p.matching, p.ransac, p.refine, p.total
            )?;
        }
        Ok(())
    }
}

/// `lifemap bench small-maps`: relocalization cost against map size for the two ways of
/// choosing what to verify — retrieval (BoW top-K places) and the exhaustive search of every
/// keyframe ([`Relocalizer::relocalize_exhaustive`]) — with their precision on the same
/// kidnapped queries. The break-even is the largest size at which the exhaustive search's
/// median CPU time is no more than retrieval's.
///
/// Maps: the first `n` keyframes of session 0 (replicas with bit flips, as in
/// [`bench_reloc`], beyond its length); the vocabulary is trained on all of session 0.
#[derive(Debug, Clone)]
pub struct SmallMapsConfig {
    pub sim: SimConfig,
    pub map_sizes: Vec<usize>,
    /// Queries per size (the simulator's first ones: every appearance, in and out of map).
    pub queries: usize,
    pub vocab: TrainParams,
    pub reloc: RelocConfig,
}

impl Default for SmallMapsConfig {
    fn default() -> Self {
        let mut sim = SimConfig::default();
        sim.route.laps = 1;
        sim.queries.count = 300;
        SmallMapsConfig {
            sim,
            map_sizes: vec![1, 10, 25, 50, 75, 100, 150, 200, 300, 400],
            queries: 300,
            vocab: TrainParams::default(),
            reloc: RelocConfig::default(),
        }
    }
}

/// One path at one size.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PathReport {
    /// Thread CPU time per query (µs; wall time where thread CPU time is unavailable).
    pub p50_us: u64,
    pub p99_us: u64,
    pub mean_us: u64,
    pub localized: usize,
    /// Localized within 10 cm and 2° of the truth (local error at the answering keyframe).
    pub correct: usize,
    /// Localized > 0.5 m or > 5° off, or localized out of the map.
    pub wrong: usize,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmallMapSize {
    pub keyframes: usize,
    pub queries: usize,
    /// Retrieval under a vocabulary trained on session 0.
    pub retrieval: PathReport,
    /// Retrieval under the shipped generic vocabulary.
    pub generic_retrieval: PathReport,
    pub exhaustive: PathReport,
}

#[derive(Debug, Clone, PartialEq)]
pub struct SmallMapsReport {
    pub features_per_keyframe: usize,
    pub session0_keyframes: usize,
    pub sizes: Vec<SmallMapSize>,
}

impl SmallMapsReport {
    /// Largest measured size at which the exhaustive search's median is ≤ retrieval's (every
    /// smaller size too); `None` when it is dearer already at the smallest.
    pub fn break_even(&self) -> Option<usize> {
        self.sizes
            .iter()
            .take_while(|s| s.exhaustive.p50_us <= s.retrieval.p50_us)
            .last()
            .map(|s| s.keyframes)
    }
}

/// Keyframe id → (reported `T_map←kf`, true `T_world←kf`).
type KeyframeFrames = HashMap<KeyframeId, (Pose, Pose)>;

/// The map of session 0's first `n` keyframes (replicas beyond), with each keyframe's
/// (reported, true) pose.
fn map_of_size(
    s0: &crate::sim::SimSession,
    n: usize,
    vocab: &Vocabulary,
    levels_up: u32,
) -> Result<(InMemoryMap, KeyframeFrames), String> {
    let mut map = InMemoryMap::new(levels_up);
    let mut frames = HashMap::new();
    let mut rng = SplitMix64::new(0x5A11);
    let mut replica = 0usize;
    while map.num_keyframes() < n {
        let s = map.add_session(Some(Pose::identity()));
        for p in &s0.points {
            map.add_point(s, point_id(replica, p.id), p.position).map_err(|e| e.to_string())?;
        }
        for (i, k) in s0.keyframes.iter().enumerate() {
            if map.num_keyframes() >= n {
                break;
            }
            let id = keyframe_id(replica, i);
            let descriptors = if replica == 0 {
                k.descriptors.clone()
            } else {
                k.descriptors.iter().map(|d| flip_randomly(d, 1.0 / 8.0, &mut rng)).collect()
            };
            let input = KeyframeInput {
                id,
                t_session_keyframe: k.pose,
                keypoints: k.keypoints.clone(),
                descriptors,
                points: k.landmarks.iter().map(|l| l.map(|p| point_id(replica, p))).collect(),
            };
            map.add_keyframe(s, input, vocab).map_err(|e| e.to_string())?;
            frames.insert(id, (k.pose, k.ground_truth));
        }
        replica += 1;
    }
    Ok((map, frames))
}

/// Run `lifemap bench small-maps` (release build).
pub fn bench_small_maps(config: &SmallMapsConfig) -> Result<SmallMapsReport, String> {
    let sim = simulate(&config.sim).map_err(|e| e.to_string())?;
    let s0 = sim.sessions.first().ok_or("no session")?;
    let docs: Vec<&[Descriptor]> = s0.keyframes.iter().map(|k| k.descriptors.as_slice()).collect();
    let vocab = train(&docs, &config.vocab).map_err(|e| e.to_string())?;
    let generic = crate::generic_vocabulary::shipped();
    let reloc = Relocalizer::new(config.reloc.clone()).map_err(|e| e.to_string())?;
    let queries = &sim.queries[..config.queries.min(sim.queries.len())];
    let mut sizes = Vec::new();
    for &n in &config.map_sizes {
        let (trained_map, frames) = map_of_size(s0, n, &vocab, config.reloc.levels_up)?;
        let (generic_map, _) = map_of_size(s0, n, &generic, config.reloc.levels_up)?;
        let trained_index = trained_map.build_index(Scoring::L1).map_err(|e| e.to_string())?;
        let generic_index = generic_map.build_index(Scoring::L1).map_err(|e| e.to_string())?;
        let all: Vec<KeyframeId> = frames.keys().copied().collect();
        let mut scratch = RelocScratch::default();
        let mut run = |(map, index): (&InMemoryMap, &InvertedIndex),
                       vocab: &Vocabulary,
                       exhaustive: bool|
         -> PathReport {
            let mut report = PathReport::default();
            let mut times = Vec::with_capacity(queries.len());
            for q in queries {
                let query = Query {
                    camera: q.camera,
                    keypoints: &q.keypoints,
                    descriptors: &q.descriptors,
                    prior: None,
                };
                let (cpu, wall) = (thread_cpu_ns(), Instant::now());
                let result = if exhaustive {
                    reloc.relocalize_exhaustive(map, &all, &query, &mut scratch)
                } else {
                    reloc.relocalize_with_scratch(map, index, vocab, &query, &mut scratch)
                };
                let us = match (cpu, thread_cpu_ns()) {
                    (Some(a), Some(b)) => b.saturating_sub(a) / 1000,
                    _ => wall.elapsed().as_micros() as u64,
                };
                times.push(us);
                let Ok(o) = result else { continue };
                if o.status != RelocStatus::Localized {
                    continue;
                }
                report.localized += 1;
                let (Some(pose), Some(kf)) = (o.pose, o.keyframe) else { continue };
                let Some((reported, truth_kf)) = frames.get(&kf) else {
                    report.wrong += 1;
                    continue;
                };
                let (rot, dist) = se3::pose_error(
                    &(reported.inverse() * pose),
                    &(truth_kf.inverse() * q.ground_truth),
                );
                let deg = rot.to_degrees();
                if !q.in_map || dist > crate::fixtures::WRONG_M || deg > crate::fixtures::WRONG_DEG
                {
                    report.wrong += 1;
                } else if dist < 0.1 && deg < 2.0 {
                    report.correct += 1;
                }
            }
            times.sort_unstable();
            report.p50_us = percentile(&times, 0.5);
            report.p99_us = percentile(&times, 0.99);
            report.mean_us = times.iter().sum::<u64>() / times.len().max(1) as u64;
            report
        };
        let retrieval = run((&trained_map, &trained_index), &vocab, false);
        let generic_retrieval = run((&generic_map, &generic_index), &generic, false);
        let exhaustive = run((&trained_map, &trained_index), &vocab, true);
        sizes.push(SmallMapSize {
            keyframes: trained_map.num_keyframes(),
            queries: queries.len(),
            retrieval,
            generic_retrieval,
            exhaustive,
        });
    }
    Ok(SmallMapsReport {
        features_per_keyframe: config.sim.observation.max_features,
        session0_keyframes: s0.keyframes.len(),
        sizes,
    })
}

impl fmt::Display for SmallMapsReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "small-maps bench: ≤ {} features per keyframe, session 0 = {} keyframes; CPU ms per query",
            self.features_per_keyframe, self.session0_keyframes
        )?;
        writeln!(
            f,
            "{:>9} {:>7} | {:>26} | {:>26} | {:>26}",
            "keyframes",
            "queries",
            "retrieval p50/p99/mean  loc/ok/wrong",
            "generic vocabulary, same",
            "exhaustive p50/p99/mean  loc/ok/wrong"
        )?;
        let ms = |us: u64| us as f64 / 1e3;
        for s in &self.sizes {
            write!(f, "{:>9} {:>7}", s.keyframes, s.queries)?;
            for p in [&s.retrieval, &s.generic_retrieval, &s.exhaustive] {
                write!(
                    f,
                    " | {:>6.2} {:>6.2} {:>6.2}  {:>4} {:>4} {:>3}",
                    ms(p.p50_us),
                    ms(p.p99_us),
                    ms(p.mean_us),
                    p.localized,
                    p.correct,
                    p.wrong
                )?;
            }
            writeln!(f)?;
        }
        match self.break_even() {
            Some(n) => {
                writeln!(f, "break-even: exhaustive median ≤ retrieval median up to {n} keyframes")
            }
            None => writeln!(f, "break-even: exhaustive is dearer at every measured size"),
        }
    }
}
