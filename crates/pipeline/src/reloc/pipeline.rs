//! The relocalizer: retrieval → per-place matching and PnP → gates → one answer.

use std::time::Instant;

use nalgebra::Matrix6;

use super::config::{RelocConfig, RelocError};
use super::group::{GroupUnion, UnionMatches, correspondences};
use super::map::MapView;
use super::outcome::{RansacSummary, RelocOutcome, RelocStatus, RetrievalSummary, StageTimings};
use crate::estimation::{
    AbsolutePoseEstimator, AmbiguityDecision, Estimator, InlierGate, PoseHypothesis, PriorGate,
    Ransac, RansacOptions, RefineOptions, RobustLoss, pose_covariance, refine_pose,
};
use crate::features::{Descriptor, Keypoint};
use crate::geometry::{Camera, Pose};
use crate::retrieval::{GroupCandidate, InvertedIndex, KeyframeId, QueryScratch};
use crate::vocab::{FeatureVector, Vocabulary};

/// How the correspondence search finds candidates: within the query's vocabulary nodes (brute
/// force below `RelocConfig::brute_force_below` matches), or by brute force over every point.
#[derive(Clone, Copy)]
enum Matching<'a> {
    Nodes { vocab: &'a Vocabulary, query_fv: &'a FeatureVector },
    BruteForce,
}

/// Lambda Twist returns at most 4 poses per minimal sample; each is a hypothesis the gate must
/// account for.
const MAX_P3P_SOLUTIONS: usize = 4;

/// A pose prior `T_map←camera` with its 6×6 covariance (left perturbation, `(x,y,z,rx,ry,rz)`).
#[derive(Debug, Clone, PartialEq)]
pub struct PosePrior {
    pub t_map_camera: Pose,
    pub covariance: Matrix6<f64>,
}

/// One query frame: raw-pixel keypoints and their descriptors (index-aligned).
#[derive(Debug, Clone)]
pub struct Query<'a> {
    pub camera: Camera,
    pub keypoints: &'a [Keypoint],
    pub descriptors: &'a [Descriptor],
    pub prior: Option<PosePrior>,
}

/// Reusable per-thread buffers: the retrieval accumulators (sized to the index) and the
/// correspondence search's point union (sized to the largest query so far). Keep one per
/// worker thread: after the first few queries a relocalization allocates almost nothing.
#[derive(Debug, Default)]
pub struct RelocScratch {
    retrieval: QueryScratch,
    members: Vec<Vec<KeyframeId>>,
    union: GroupUnion,
}

/// A verified place.
#[derive(Debug, Clone)]
struct Hypothesis {
    keyframe: KeyframeId,
    t_map_camera: Pose,
    inliers: usize,
    correspondences: usize,
    iterations: usize,
    budget: usize,
    covariance: Option<Matrix6<f64>>,
}

impl Hypothesis {
    fn as_pose_hypothesis(&self) -> PoseHypothesis {
        PoseHypothesis {
            t_world_camera: self.t_map_camera,
            num_inliers: self.inliers,
            num_correspondences: self.correspondences,
        }
    }
}

/// What [`Relocalizer::relocalize_retrieved`] takes from a retrieval run outside it: the
/// vocabulary and the query's direct index under it, the grouped candidates, and the stage
/// times (`started`: when the relocalization began, for the total).
#[derive(Debug, Clone, Copy)]
pub struct Retrieved<'a> {
    pub vocab: &'a Vocabulary,
    pub query_fv: &'a FeatureVector,
    pub groups: &'a [GroupCandidate],
    pub bow_us: u64,
    pub retrieve_us: u64,
    pub started: Instant,
}

#[derive(Debug, Clone)]
pub struct Relocalizer {
    pub config: RelocConfig,
}

fn micros(t: Instant) -> u64 {
    t.elapsed().as_micros() as u64
}

impl Relocalizer {
    pub fn new(config: RelocConfig) -> Result<Relocalizer, RelocError> {
        config.validate()?;
        Ok(Relocalizer { config })
    }

    /// [`Relocalizer::relocalize_with_scratch`] with fresh buffers.
    pub fn relocalize(
        &self,
        map: &impl MapView,
        index: &InvertedIndex,
        vocab: &Vocabulary,
        query: &Query,
    ) -> Result<RelocOutcome, RelocError> {
        self.relocalize_with_scratch(map, index, vocab, query, &mut RelocScratch::default())
    }

    /// Localize `query` in the map frame. `Err` only for malformed input; every "no answer" is
    /// an `Ok` outcome with a status and a reason.
    pub fn relocalize_with_scratch(
        &self,
        map: &impl MapView,
        index: &InvertedIndex,
        vocab: &Vocabulary,
        query: &Query,
        scratch: &mut RelocScratch,
    ) -> Result<RelocOutcome, RelocError> {
        let start = Instant::now();
        let c = &self.config;
        // 1. Bag of words and direct index of the query.
        let t = Instant::now();
        let (bow, query_fv) = vocab.transform_with_features(query.descriptors, c.levels_up);
        let bow_us = micros(t);
        // 2. Grouped retrieval (the best groups and the best single keyframes' groups).
        let t = Instant::now();
        let grouped = index.query_grouped(&bow, &c.grouping, map, &mut scratch.retrieval);
        let retrieved = Retrieved {
            vocab,
            query_fv: &query_fv,
            groups: &grouped.groups,
            bow_us,
            retrieve_us: micros(t),
            started: start,
        };
        self.relocalize_retrieved(map, retrieved, query, scratch)
    }

    /// Steps 3 on of [`Relocalizer::relocalize_with_scratch`], for a caller that ran the
    /// query's BoW and the grouped retrieval itself (the server does, to know which keyframes
    /// to load): only places in the map frame may answer.
    pub fn relocalize_retrieved(
        &self,
        map: &impl MapView,
        retrieved: Retrieved<'_>,
        query: &Query,
        scratch: &mut RelocScratch,
    ) -> Result<RelocOutcome, RelocError> {
        let Retrieved { vocab, query_fv, groups, bow_us, retrieve_us, started } = retrieved;
        let c = &self.config;
        let (prior_gate, mut outcome) = self.begin(query)?;
        let mut timings = StageTimings { bow: bow_us, ..StageTimings::default() };
        let t = Instant::now();
        let places = c.choose_places(groups, |k| map.keyframe(k).is_some_and(|k| k.in_map_frame()));
        timings.retrieve = retrieve_us + micros(t);
        outcome.retrieval = RetrievalSummary {
            score: places.first().map_or(0.0, |p| p.score),
            margin: match places.as_slice() {
                [] => 0.0,
                [only] => only.score,
                [a, b, ..] => a.score - b.score,
            },
            candidates: places.len(),
            exhaustive: false,
        };
        if places.is_empty() {
            outcome.reason =
                "no keyframe in the map frame shares enough words with the query".into();
            return Ok(finish(outcome, timings, started));
        }
        let places: Vec<KeyframeId> = places.iter().map(|p| p.keyframe).collect();
        let matching = Matching::Nodes { vocab, query_fv };
        self.verify(map, &places, matching, query, prior_gate, outcome, timings, started, scratch)
    }

    /// Localize `query` in a small map without retrieval: every keyframe of `keyframes` that is
    /// in the map frame is a place (with its covisible neighbours), matched by brute force over
    /// the union of all their points and verified, under the same gates as
    /// [`Relocalizer::relocalize_with_scratch`] (the Bonferroni factor counts every place's
    /// RANSAC samples, and the spatially aware ratio test sees every point of the map).
    /// Needs no vocabulary: for maps too new to have one (`lifemap bench small-maps` measured
    /// it dearer than retrieval at every size, so it is not a speed-up).
    pub fn relocalize_exhaustive(
        &self,
        map: &impl MapView,
        keyframes: &[KeyframeId],
        query: &Query,
        scratch: &mut RelocScratch,
    ) -> Result<RelocOutcome, RelocError> {
        let start = Instant::now();
        let (prior_gate, mut outcome) = self.begin(query)?;
        let timings = StageTimings::default();
        let mut places: Vec<KeyframeId> = keyframes
            .iter()
            .copied()
            .filter(|&k| map.keyframe(k).is_some_and(|v| v.in_map_frame()))
            .collect();
        places.sort_unstable();
        places.dedup();
        outcome.retrieval =
            RetrievalSummary { candidates: places.len(), exhaustive: true, ..Default::default() };
        if places.is_empty() {
            outcome.reason = "the map has no keyframe in the map frame".into();
            return Ok(finish(outcome, timings, start));
        }
        self.verify(
            map,
            &places,
            Matching::BruteForce,
            query,
            prior_gate,
            outcome,
            timings,
            start,
            scratch,
        )
    }

    /// Validation, the prior gate and an empty outcome.
    fn begin(&self, query: &Query) -> Result<(Option<PriorGate>, RelocOutcome), RelocError> {
        let c = &self.config;
        c.validate()?;
        validate_query(query)?;
        let prior_gate = query
            .prior
            .as_ref()
            .map(|p| {
                PriorGate::new(p.t_map_camera, p.covariance)
                    .and_then(|g| g.with_confidence(c.prior_confidence))
                    .map_err(RelocError::InvalidPrior)
            })
            .transpose()?;
        let outcome = RelocOutcome {
            status: RelocStatus::NotLocalized,
            reason: String::new(),
            pose: None,
            covariance: None,
            keyframe: None,
            inliers: 0,
            correspondences: 0,
            inlier_threshold: c.threshold_px,
            false_accept_probability: 1.0,
            retrieval: RetrievalSummary::default(),
            ransac: RansacSummary::default(),
            timings_us: StageTimings::default(),
        };
        Ok((prior_gate, outcome))
    }

    /// Stages 3–7 over `places` (each with its covisible neighbours): correspondences, per-place
    /// LO-RANSAC and refinement, the inlier gate, the ambiguity test and the prior gate.
    #[allow(clippy::too_many_arguments)]
    fn verify(
        &self,
        map: &impl MapView,
        places: &[KeyframeId],
        matching: Matching<'_>,
        query: &Query,
        prior_gate: Option<PriorGate>,
        mut outcome: RelocOutcome,
        mut timings: StageTimings,
        start: Instant,
        scratch: &mut RelocScratch,
    ) -> Result<RelocOutcome, RelocError> {
        let c = &self.config;
        let angles: Vec<f32> = query.keypoints.iter().map(|k| k.angle).collect();
        let empty_fv = FeatureVector::default();
        let (vocab, query_fv) = match matching {
            Matching::Nodes { vocab, query_fv } => (Some(vocab), query_fv),
            Matching::BruteForce => (None, &empty_fv),
        };

        // 3. Correspondences: one spatially aware search over the union of all places' points.
        let tau2 = c.threshold_px * c.threshold_px;
        let t = Instant::now();
        if scratch.members.len() < places.len() {
            scratch.members.resize_with(places.len(), Vec::new);
        }
        for (&place, m) in places.iter().zip(scratch.members.iter_mut()) {
            m.clear();
            m.push(place);
            map.best_covisible(place, c.group_neighbours, m);
        }
        let union = &mut scratch.union;
        let sources =
            union.gather(map, &scratch.members[..places.len()], vocab, c.levels_up, query_fv);
        let brute_force_below = match matching {
            Matching::BruteForce => usize::MAX,
            Matching::Nodes { .. } if union.len() <= c.brute_force_max_points => {
                c.brute_force_below
            }
            Matching::Nodes { .. } => 0,
        };
        let UnionMatches { matches: all_matches, vetoed_by_copies } = union.match_query(
            &sources,
            query.descriptors,
            query_fv,
            &c.matching,
            c.separation_m,
            brute_force_below,
        );
        timings.matching += micros(t);

        // 4. Verify every place: LO-RANSAC, refinement, covariance.
        let mut hypotheses: Vec<Hypothesis> = Vec::with_capacity(places.len());
        let mut samples_drawn = 0usize;
        for (i, &place) in places.iter().enumerate() {
            let t = Instant::now();
            let matches =
                union.matches_of_place(&all_matches, i, &angles, c.matching.check_orientation);
            let (xyz, uv) = correspondences(&matches, query.keypoints, union);
            timings.matching += micros(t);
            if xyz.len() < c.min_inliers {
                continue;
            }

            let t = Instant::now();
            let estimator = AbsolutePoseEstimator::new(&query.camera, &xyz, &uv)?;
            let ransac = Ransac::new(RansacOptions {
                threshold: c.threshold_px,
                confidence: c.ransac_confidence,
                min_iterations: c.min_iterations,
                max_iterations: c.max_iterations,
                local_optimization: true,
                seed: c.seed ^ (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15),
            });
            let Some(found) = ransac.run(&estimator) else {
                samples_drawn += c.max_iterations;
                timings.ransac += micros(t);
                continue;
            };
            samples_drawn += found.iterations;
            timings.ransac += micros(t);

            let t = Instant::now();
            let ransac_inliers: Vec<usize> =
                found.inliers.iter().enumerate().filter_map(|(k, &b)| b.then_some(k)).collect();
            let refine = RefineOptions {
                loss: RobustLoss::Cauchy(0.5 * c.threshold_px),
                ..RefineOptions::default()
            };
            let t_cam_map = refine_pose(&estimator, &ransac_inliers, &found.model, &refine).pose;
            let mut inliers = Vec::with_capacity(xyz.len());
            estimator.collect_inliers(&t_cam_map, tau2, &mut inliers);
            let covariance = pose_covariance(&estimator, &inliers, &t_cam_map).map(|(cov, _)| cov);
            timings.refine += micros(t);
            hypotheses.push(Hypothesis {
                keyframe: place,
                t_map_camera: t_cam_map.inverse(),
                inliers: inliers.len(),
                correspondences: xyz.len(),
                iterations: found.iterations,
                budget: found.budget,
                covariance,
            });
        }

        // 5. Inlier gate, Bonferroni-corrected over every pose hypothesis of every place.
        let gate = InlierGate::from_camera(&query.camera, c.threshold_px)?
            .with_alpha(c.alpha)?
            .with_minimal_sample(3)
            .with_hypotheses(samples_drawn.saturating_mul(MAX_P3P_SOLUTIONS));
        let fap: Vec<f64> = hypotheses
            .iter()
            .map(|h| gate.false_accept_probability(h.correspondences, h.inliers))
            .collect();
        let passes_gate = |k: usize| fap[k] < c.alpha;
        let accepted = |k: usize| passes_gate(k) && hypotheses[k].inliers >= c.min_inliers;
        let strongest = |filter: &dyn Fn(usize) -> bool| {
            (0..hypotheses.len()).filter(|&k| filter(k)).max_by(|&a, &b| {
                hypotheses[a].inliers.cmp(&hypotheses[b].inliers).then(fap[b].total_cmp(&fap[a]))
            })
        };
        let Some(best) = strongest(&accepted) else {
            if vetoed_by_copies >= c.min_inliers {
                // The evidence exists but is repeated: the query's features match copies at
                // different places equally well (aliased structure, or a map that holds one
                // place twice). Saying "ambiguous" tells the robot to move, not that it is lost.
                if let Some(k) = strongest(&|_| true) {
                    report(&mut outcome, &hypotheses[k], fap[k]);
                }
                outcome.status = RelocStatus::Ambiguous;
                outcome.reason = format!(
                    "{vetoed_by_copies} query features match points repeated at different places \
                     (≥ {:.1} m apart) equally well; no place has {} distinctive inliers",
                    c.separation_m, c.min_inliers
                );
                return Ok(finish(outcome, timings, start));
            }
            if let Some(k) = strongest(&|_| true) {
                report(&mut outcome, &hypotheses[k], fap[k]);
                outcome.reason = format!(
                    "best of {} places: {} inliers of {} correspondences (false-accept probability {:.2e}); \
                     need < {:.0e} and at least {} inliers",
                    places.len(),
                    hypotheses[k].inliers,
                    hypotheses[k].correspondences,
                    fap[k],
                    c.alpha,
                    c.min_inliers
                );
            } else {
                outcome.reason = format!(
                    "none of {} places gave {} correspondences and a pose",
                    places.len(),
                    c.min_inliers
                );
            }
            return Ok(finish(outcome, timings, start));
        };
        let h = &hypotheses[best];
        report(&mut outcome, h, fap[best]);

        // 6. Ambiguity: the strongest *different* place that passes the statistical gate (the
        //    floor is not applied to the competitor: a 14-inlier rival is still a rival).
        let best_place = h.as_pose_hypothesis();
        let rival = strongest(&|k| {
            k != best
                && passes_gate(k)
                && c.ambiguity
                    .are_different_places(&best_place.t_world_camera, &hypotheses[k].t_map_camera)
        });
        let rival_place = rival.map(|k| hypotheses[k].as_pose_hypothesis());
        if let AmbiguityDecision::Ambiguous { p_value } =
            c.ambiguity.decide(&best_place, rival_place.as_ref())
        {
            let r = rival_place.as_ref().map_or(0, |r| r.num_inliers);
            outcome.status = RelocStatus::Ambiguous;
            outcome.reason = format!(
                "two different places fit: {} vs {} inliers (p = {p_value:.2e} ≥ β = {:.0e})",
                h.inliers, r, c.ambiguity.beta
            );
            return Ok(finish(outcome, timings, start));
        }

        // 7. Prior.
        if let Some(gate) = prior_gate {
            let d = gate
                .evaluate(&h.t_map_camera, h.covariance.as_ref())
                .map_err(RelocError::InvalidPrior)?;
            if !d.accepted {
                outcome.status = RelocStatus::RejectedByPrior;
                outcome.reason = format!(
                    "pose found ({} inliers) but {:.1} from the prior (Mahalanobis², χ²({}) {:.0} % bound {:.1})",
                    h.inliers,
                    d.mahalanobis_sq,
                    d.dof,
                    c.prior_confidence * 100.0,
                    d.threshold
                );
                return Ok(finish(outcome, timings, start));
            }
        }

        outcome.status = RelocStatus::Localized;
        outcome.pose = Some(h.t_map_camera);
        outcome.covariance = h.covariance.map(|m| {
            let mut a = [0.0; 36];
            for r in 0..6 {
                for col in 0..6 {
                    a[r * 6 + col] = m[(r, col)];
                }
            }
            a
        });
        outcome.reason = format!(
            "{} inliers of {} correspondences at keyframe {} (false-accept probability {:.1e})",
            h.inliers, h.correspondences, h.keyframe, fap[best]
        );
        Ok(finish(outcome, timings, start))
    }
}

fn report(outcome: &mut RelocOutcome, h: &Hypothesis, fap: f64) {
    outcome.keyframe = Some(h.keyframe);
    outcome.inliers = h.inliers;
    outcome.correspondences = h.correspondences;
    outcome.false_accept_probability = fap;
    outcome.ransac = RansacSummary { iterations: h.iterations, budget: h.budget };
}

fn finish(mut outcome: RelocOutcome, mut timings: StageTimings, start: Instant) -> RelocOutcome {
    timings.total = micros(start);
    outcome.timings_us = timings;
    outcome
}

fn validate_query(q: &Query) -> Result<(), RelocError> {
    if q.keypoints.len() != q.descriptors.len() {
        return Err(RelocError::LengthMismatch {
            keypoints: q.keypoints.len(),
            descriptors: q.descriptors.len(),
        });
    }
    let cam = &q.camera;
    let finite = [cam.fx, cam.fy, cam.cx, cam.cy].iter().all(|v| v.is_finite());
    if !(finite && cam.fx > 0.0 && cam.fy > 0.0 && cam.width > 0 && cam.height > 0) {
        return Err(RelocError::InvalidCamera(
            "focal lengths and image size must be positive and finite".into(),
        ));
    }
    if q.keypoints.iter().any(|k| !(k.x.is_finite() && k.y.is_finite())) {
        return Err(RelocError::InvalidCamera("non-finite keypoint".into()));
    }
    Ok(())
}
