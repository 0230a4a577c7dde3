//! The lifelong growth harness behind `lifemap bench lifelong`: drive the patrol lap after lap,
//! feed every keyframe to a map (the caller's: novelty gate + store + cull), relocalize a sample
//! of them against the map as it is, and report how the map grows.
//!
//! The harness owns no map logic; [`LifelongMap`] is the seam. [`ReferenceLifelongMap`] is an
//! in-memory implementation with an *oracle* verifier (an experience verifies a keyframe iff it
//! was recorded under the same appearance), which gives the growth the gate should produce with
//! a perfect relocalizer — the yardstick for the real one.

use std::collections::HashMap;
use std::fmt;

use serde::{Deserialize, Serialize};

use super::cull::plan_cull;
use super::error::LifelongError;
use super::experiences::ExperienceBook;
use super::memory::InMemoryMap;
use super::novelty::{Experience, ExperienceId, ExperienceVerifier, NoveltyGate, Verification};
use super::patrol::PatrolLoop;
use super::place::{PlaceGrid, PlaceKey};
use super::points::PointSet;
use super::policy::CullPolicy;
use super::stats::{
    CountHistogram, GrowthCurve, GrowthSample, RegionSuccess, RelocAttempt, experiences_per_place,
    keyframes_vs_distance, region_success,
};
use super::view::WitnessKey;
use crate::geometry::Pose;
use crate::model::{KeyframeId, PointId};
use crate::sim::{Appearance, SimKeyframe};

/// One patrol keyframe as the map sees it.
#[derive(Debug, Clone)]
pub struct PatrolKeyframe<'a> {
    pub lap: usize,
    /// Index within the lap.
    pub index: usize,
    pub appearance: Appearance,
    /// Distance driven since the start of lap 0, metres.
    pub distance_m: f64,
    /// `T_map←camera` (ground truth; equals the reported pose, the patrol is drift-free).
    pub map_pose: Pose,
    /// The simulated keyframe (features, reported pose, ground truth).
    pub keyframe: &'a SimKeyframe,
    /// Map-wide point id per keypoint (laps are sessions: their points never share ids).
    pub points: Vec<Option<PointId>>,
}

/// What the map did with an inserted keyframe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct InsertOutcome {
    pub stored: bool,
    pub new_experience: bool,
    /// Keyframes culled as a consequence.
    pub culled: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct MapSize {
    pub keyframes: u64,
    pub points: u64,
    pub places: u64,
    pub experiences: u64,
}

/// The map under test.
pub trait LifelongMap {
    type Error: fmt::Display + fmt::Debug;
    fn insert(&mut self, kf: &PatrolKeyframe<'_>) -> Result<InsertOutcome, Self::Error>;
    /// Kidnapped relocalization of `kf` against the current map: `true` if it succeeded
    /// (the caller decides what counts, e.g. verified and within 0.5 m / 5° of `kf.map_pose`).
    fn relocalize(&mut self, kf: &PatrolKeyframe<'_>) -> Result<bool, Self::Error>;
    fn size(&self) -> MapSize;
    /// Experiences per place, for the histogram (empty if the map does not track them).
    fn experiences_per_place(&self) -> Vec<u32> {
        Vec::new()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GrowthOptions {
    pub laps: usize,
    /// Relocalize every n-th keyframe of laps ≥ 1 before inserting it (0: never).
    pub relocalize_every: usize,
    /// Region size of the success map, metres.
    pub region_size_m: f64,
    /// Points of the growth curve.
    pub curve_points: usize,
}

impl Default for GrowthOptions {
    fn default() -> Self {
        GrowthOptions {
            laps: 10,
            relocalize_every: 10,
            region_size_m: super::stats::DEFAULT_REGION_SIZE_M,
            curve_points: 200,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LapReport {
    pub lap: usize,
    pub appearance: String,
    pub keyframes_seen: u64,
    pub stored: u64,
    pub new_experiences: u64,
    pub culled: u64,
    pub reloc_attempts: u64,
    pub reloc_successes: u64,
    pub size_after: MapSize,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GrowthReport {
    pub lap_length_m: f64,
    pub laps: Vec<LapReport>,
    pub growth: GrowthCurve,
    pub regions: Vec<RegionSuccess>,
    pub experiences_per_place: CountHistogram,
}

#[derive(Debug, thiserror::Error)]
pub enum HarnessError<E: fmt::Display + fmt::Debug> {
    #[error(transparent)]
    Lifelong(#[from] LifelongError),
    #[error("map under test: {0}")]
    Map(E),
}

/// Drive `options.laps` laps of `patrol` into `map`.
pub fn run_growth<M: LifelongMap>(
    patrol: &PatrolLoop,
    map: &mut M,
    options: &GrowthOptions,
) -> Result<GrowthReport, HarnessError<M::Error>> {
    let mut laps = Vec::with_capacity(options.laps);
    let mut samples = vec![GrowthSample { distance_m: 0.0, keyframes: map.size().keyframes }];
    let mut attempts = Vec::new();
    let mut point_offset: u64 = 0;
    let mut lap_start_distance = 0.0;
    for lap_index in 0..options.laps {
        let lap = patrol.lap(lap_index)?;
        let mut report = LapReport {
            lap: lap_index,
            appearance: lap.appearance.label().to_string(),
            keyframes_seen: 0,
            stored: 0,
            new_experiences: 0,
            culled: 0,
            reloc_attempts: 0,
            reloc_successes: 0,
            size_after: MapSize::default(),
        };
        for (index, (kf, pose)) in lap.session.keyframes.iter().zip(&lap.map_poses).enumerate() {
            let points = kf
                .landmarks
                .iter()
                .map(|l| l.map(|local| map_point_id(point_offset, local)).transpose())
                .collect::<Result<Vec<_>, _>>()?;
            let pk = PatrolKeyframe {
                lap: lap_index,
                index,
                appearance: lap.appearance,
                distance_m: lap_start_distance + kf.distance,
                map_pose: *pose,
                keyframe: kf,
                points,
            };
            if lap_index > 0
                && options.relocalize_every > 0
                && index % options.relocalize_every == 0
            {
                let success = map.relocalize(&pk).map_err(HarnessError::Map)?;
                report.reloc_attempts += 1;
                report.reloc_successes += u64::from(success);
                let t = pose.translation.vector;
                attempts.push(RelocAttempt { x: t.x, y: t.y, success });
            }
            let outcome = map.insert(&pk).map_err(HarnessError::Map)?;
            report.keyframes_seen += 1;
            report.stored += u64::from(outcome.stored);
            report.new_experiences += u64::from(outcome.new_experience);
            report.culled += u64::from(outcome.culled);
            samples
                .push(GrowthSample { distance_m: pk.distance_m, keyframes: map.size().keyframes });
        }
        point_offset += lap.session.points.len() as u64;
        lap_start_distance += lap.session.keyframes.last().map_or(0.0, |k| k.distance);
        report.size_after = map.size();
        laps.push(report);
    }
    Ok(GrowthReport {
        lap_length_m: patrol.lap_length(),
        laps,
        growth: keyframes_vs_distance(&samples, options.curve_points)?,
        regions: region_success(&attempts, options.region_size_m)?,
        experiences_per_place: experiences_per_place(map.experiences_per_place()),
    })
}

/// Map-wide id of a lap's local point: offset + local + 1 (0 means "no point").
fn map_point_id(offset: u64, local: u64) -> Result<PointId, LifelongError> {
    offset
        .checked_add(local)
        .and_then(|v| v.checked_add(1))
        .and_then(|v| PointId::try_from(v).ok())
        .ok_or_else(|| LifelongError::InvalidInput("map point ids exceed u32".into()))
}

/// Verifies iff the experience was recorded under the keyframe's appearance.
struct AppearanceOracle<'a> {
    appearance_of: &'a HashMap<ExperienceId, Appearance>,
}

impl ExperienceVerifier<Appearance> for AppearanceOracle<'_> {
    type Error = LifelongError;
    fn verifies(
        &self,
        new_kf: &Appearance,
        experience: &Experience,
    ) -> Result<Verification, LifelongError> {
        let verified = self.appearance_of.get(&experience.id) == Some(new_kf);
        Ok(Verification {
            verified,
            inliers: if verified { 100 } else { 0 },
            false_accept_probability: if verified { 0.0 } else { 1.0 },
        })
    }
}

/// In-memory map with the novelty gate, an appearance oracle as verifier, and a cull pass over
/// the place's keyframes after each stored keyframe (witness = place × experience).
#[derive(Debug, Clone)]
pub struct ReferenceLifelongMap {
    pub grid: PlaceGrid,
    pub gate: NoveltyGate,
    pub cull: CullPolicy,
    map: InMemoryMap,
    book: ExperienceBook,
    appearance_of: HashMap<ExperienceId, Appearance>,
    place_keyframes: HashMap<PlaceKey, Vec<KeyframeId>>,
    next_keyframe: i64,
}

impl ReferenceLifelongMap {
    pub fn new(grid: PlaceGrid, gate: NoveltyGate, cull: CullPolicy) -> ReferenceLifelongMap {
        ReferenceLifelongMap {
            grid,
            gate,
            cull,
            map: InMemoryMap::new(),
            book: ExperienceBook::new(),
            appearance_of: HashMap::new(),
            place_keyframes: HashMap::new(),
            next_keyframe: 0,
        }
    }

    pub fn map(&self) -> &InMemoryMap {
        &self.map
    }

    pub fn book(&self) -> &ExperienceBook {
        &self.book
    }
}

impl LifelongMap for ReferenceLifelongMap {
    type Error = LifelongError;

    fn insert(&mut self, kf: &PatrolKeyframe<'_>) -> Result<InsertOutcome, LifelongError> {
        let place = self.grid.place_of(&kf.map_pose)?;
        let oracle = AppearanceOracle { appearance_of: &self.appearance_of };
        let decision =
            self.gate.decide(self.book.experiences_at(&place), &oracle, &kf.appearance)?;
        if !decision.stores_keyframe() {
            self.book.record(place, KeyframeId(-1), &decision);
            return Ok(InsertOutcome::default());
        }
        let id = KeyframeId(self.next_keyframe);
        self.next_keyframe += 1;
        let experience = self.book.record(place, id, &decision);
        if let Some(e) = experience {
            self.appearance_of.insert(e, kf.appearance);
        }
        let witness = WitnessKey { place, experience };
        self.map.add_keyframe(id, PointSet::from_observations(&kf.points), Some(witness))?;
        let members = self.place_keyframes.entry(place).or_default();
        members.push(id);
        let plan = plan_cull(&self.map, members, &self.cull)?;
        self.map.apply(&plan)?;
        members.retain(|k| !plan.remove.contains(k));
        for removed in &plan.remove {
            self.book.remove_keyframe(&place, *removed);
        }
        Ok(InsertOutcome {
            stored: true,
            new_experience: decision.adds_experience(),
            culled: plan.remove.len() as u32,
        })
    }

    fn relocalize(&mut self, kf: &PatrolKeyframe<'_>) -> Result<bool, LifelongError> {
        let place = self.grid.place_of(&kf.map_pose)?;
        Ok(self
            .book
            .experiences_at(&place)
            .iter()
            .any(|e| self.appearance_of.get(&e.id) == Some(&kf.appearance)))
    }

    fn size(&self) -> MapSize {
        MapSize {
            keyframes: self.map.keyframe_count() as u64,
            points: self.map.point_count() as u64,
            places: self.book.place_count() as u64,
            experiences: self.book.experience_count() as u64,
        }
    }

    fn experiences_per_place(&self) -> Vec<u32> {
        self.book.experiences_per_place().collect()
    }
}
