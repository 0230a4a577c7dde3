//! Relocalizer parameters and input errors.

use thiserror::Error;

use crate::estimation::{AmbiguityTest, EstimationError};
use crate::matching::{MatchOptions, MatchingError, TH_LOW};
use crate::retrieval::{GroupCandidate, GroupingParams, KeyframeId};
use crate::vocab::DEFAULT_LEVELS_UP;

/// Everything tunable. Defaults are precision-first (ORB-SLAM / COLMAP practice where they
/// exist; the reason is given per field).
#[derive(Debug, Clone, PartialEq)]
pub struct RelocConfig {
    /// Places (covisibility groups) verified geometrically, best group score first (12; with
    /// `top_by_keyframe_score` at most 64). Wider than ORB-SLAM on purpose: in aliased
    /// buildings the right place and its copies score alike, and the spatially aware matching
    /// can only veto copies it has seen. 12 + 4 against 16 + 4, `bench reloc` at 10 000
    /// keyframes: 0 wrong in both, correct day 97.4 / 96.6 %, night 79.2 / 78.4 %, CPU p50
    /// 8.4 / 10.7 ms (fewer rivals also leave fewer answers ambiguous).
    pub top_k: usize,
    /// Places verified besides those `top_k`: the groups whose best keyframe scores highest on
    /// its own (4). Group scores favour places with many covisible keyframes, so a query whose
    /// own keyframe has few neighbours can rank its place past `top_k` while that keyframe
    /// scores far above every other: `bench reloc-http` (1090 keyframes) answered 3 of 182
    /// perturbed queries ~6 m off at a rack copy in view of 9 neighbours (91 of 135 inliers),
    /// the query's own keyframe scoring 0.41 alone against the next 0.25, its place 22nd.
    pub top_by_keyframe_score: usize,
    /// Retrieval grouping. ORB-SLAM keeps candidates with ≥ 0.8 of the most common words and
    /// groups ≥ 0.75 of the best group score; we keep 0.5 / all groups and let `top_k` cut.
    /// 0.5, not retrieval's default 0 (which ranks the right place first more often, see
    /// [`GroupingParams::min_common_words_ratio`]): the relocalizer is precision-first, and
    /// without the filter `bench reloc` at 10 000 keyframes gave 17 wrong answers of 2000 (11
    /// night queries, 6 out-of-map) against 0 with it — keyframes sharing few of the query's
    /// words are more often the rack template's copies, and the filter keeps them out of the
    /// places the gates must judge. Not higher either: a filter removes the right place when
    /// copies share more words with the query than it does, and then nothing vetoes a copy's
    /// leftover matches. At 0.6 the 50-lap `bench lifelong` map answered one query 5.17 m off
    /// (16 of 33 inliers at the rack template's copy 5 m ahead): the keyframe at the query's own
    /// pose shared 71 words against the best copy's 122 (71 < 0.6 · 122); at 0.5 it is kept and
    /// answers (66 of 73 inliers, 7 mm off). `bench reloc` at 0.5 against 0.6, 10 000 keyframes:
    /// 0 wrong in both, day 96.1 / 95.9 %, night 76.9 / 75.4 %, pallets moved 88.4 / 88.4 %.
    pub grouping: GroupingParams,
    /// Covisible neighbours of a candidate whose map points join its correspondence search (10):
    /// one keyframe sees only part of what the query sees when the query is a metre away.
    /// Neighbours mostly re-observe the candidate's points, which the union gathers once, so
    /// going from 5 to 10 costs ~10 % more matching time and gains ~3 points of same-appearance
    /// recall on the simulator (`lifemap bench reloc`, 10 k keyframes: 92.9 % → 96.3 %).
    pub group_neighbours: usize,
    /// Direct-index level for feature-vector matching (DBoW2 / ORB-SLAM: 4 for a 6-level tree).
    pub levels_up: u32,
    /// Ratio test, distance cap (ORB-SLAM's TH_LOW = 50 bits) and rotation histogram.
    pub matching: MatchOptions,
    /// Match by brute force over the places' points when feature-vector matching found fewer
    /// correspondences than this (the node partition misses matches across node borders)...
    pub brute_force_below: usize,
    /// ... and only when the places hold at most this many points (latency bound).
    pub brute_force_max_points: usize,
    /// The ratio test's second neighbour must lie farther than this from the best (m): two ids
    /// of one physical point do not veto each other, copies of a template elsewhere do.
    pub separation_m: f64,
    /// Inlier radius in pixels (undistorted image). Also sets the gate's chance probability
    /// `p0 = π r² / (W·H)`.
    pub threshold_px: f64,
    /// Significance α of the inlier gate: the accepted answer's (Bonferroni-corrected)
    /// probability of being a chance alignment is below α.
    pub alpha: f64,
    /// RANSAC confidence P in the budget `k = ⌈log(1−P)/log(1−wˢ)⌉`.
    pub ransac_confidence: f64,
    pub min_iterations: usize,
    /// Cap per place. A wrong place has a low inlier ratio, hence a huge budget; the cap bounds
    /// latency (a correct place with ≥ 15 % inliers needs ≤ 1362 iterations at P = 0.99).
    pub max_iterations: usize,
    /// Absolute floor on inliers regardless of the gate (ORB-SLAM accepts at ≥ 50 after
    /// projection search, RTAB-Map at ≥ 20, maplab 10–20). The binomial gate is exact only for
    /// *random* wrong correspondences; aliased structure (identical racks) produces coherent
    /// wrong ones, and a floor guards against small coherent sets.
    pub min_inliers: usize,
    /// Best vs best different place (> 1 m or 10°), β = 1e-3.
    pub ambiguity: AmbiguityTest,
    /// Confidence of the χ²(6) prior gate (0.99).
    pub prior_confidence: f64,
    /// Seed of RANSAC's sampler (each place gets its own stream derived from it).
    pub seed: u64,
}

impl Default for RelocConfig {
    fn default() -> Self {
        RelocConfig {
            top_k: 12,
            top_by_keyframe_score: 4,
            grouping: GroupingParams {
                min_common_words_ratio: 0.5,
                min_group_score_ratio: 0.0,
                ..GroupingParams::default()
            },
            group_neighbours: 10,
            levels_up: DEFAULT_LEVELS_UP,
            matching: MatchOptions { ratio: 0.75, max_distance: TH_LOW, check_orientation: true },
            brute_force_below: 30,
            brute_force_max_points: 4000,
            separation_m: 0.5,
            threshold_px: 6.0,
            alpha: 1e-3,
            ransac_confidence: 0.99,
            min_iterations: 50,
            max_iterations: 1000,
            min_inliers: 15,
            ambiguity: AmbiguityTest::default(),
            prior_confidence: 0.99,
            seed: 0x5EED_F1A1,
        }
    }
}

impl RelocConfig {
    /// Reject parameters that make the gates meaningless.
    pub fn validate(&self) -> Result<(), RelocError> {
        let bad = |what: &str| Err(RelocError::InvalidConfig(what.to_string()));
        if self.top_k == 0 || self.top_k + self.top_by_keyframe_score > super::group::MAX_GROUPS {
            return bad("top_k must be at least 1 and top_k + top_by_keyframe_score at most 64");
        }
        if self.separation_m.is_nan() || self.separation_m < 0.0 {
            return bad("separation_m must be non-negative");
        }
        if !(self.threshold_px > 0.0 && self.threshold_px.is_finite()) {
            return bad("threshold_px must be positive");
        }
        if !(self.alpha > 0.0 && self.alpha < 1.0) {
            return bad("alpha must lie in (0, 1)");
        }
        if !(self.ransac_confidence > 0.0 && self.ransac_confidence < 1.0) {
            return bad("ransac_confidence must lie in (0, 1)");
        }
        if !(self.prior_confidence > 0.0 && self.prior_confidence < 1.0) {
            return bad("prior_confidence must lie in (0, 1)");
        }
        if self.max_iterations == 0 || self.min_iterations > self.max_iterations {
            return bad("need 0 < min_iterations <= max_iterations");
        }
        if self.min_inliers < 4 {
            return bad("min_inliers must be at least 4 (P3P sample + 1)");
        }
        Ok(())
    }
}

impl RelocConfig {
    /// The places a query verifies, of `groups` (grouped retrieval, best group first): the first
    /// `top_k` that are `eligible`, then the `top_by_keyframe_score` other eligible ones whose
    /// best keyframe scores highest alone. Shrinking `eligible` to any set that still holds the
    /// answer does not change it, so a view of just these places gives the same choice.
    pub fn choose_places(
        &self,
        groups: &[GroupCandidate],
        eligible: impl Fn(KeyframeId) -> bool,
    ) -> Vec<GroupCandidate> {
        pick(groups, self.top_k, self.top_by_keyframe_score, eligible)
    }

    /// The places whose keyframes to fetch before knowing which are in the map frame:
    /// [`RelocConfig::choose_places`] with three times the room (slack for places outside it).
    pub fn places_to_load(&self, groups: &[GroupCandidate]) -> Vec<GroupCandidate> {
        pick(groups, 3 * self.top_k, 3 * self.top_by_keyframe_score, |_| true)
    }
}

fn pick(
    groups: &[GroupCandidate],
    by_group: usize,
    by_score: usize,
    eligible: impl Fn(KeyframeId) -> bool,
) -> Vec<GroupCandidate> {
    let mut out: Vec<GroupCandidate> =
        groups.iter().filter(|g| eligible(g.keyframe)).take(by_group).copied().collect();
    if by_score == 0 {
        return out;
    }
    let mut by_keyframe: Vec<&GroupCandidate> = groups.iter().collect();
    by_keyframe
        .sort_unstable_by(|a, b| b.score.total_cmp(&a.score).then(a.keyframe.cmp(&b.keyframe)));
    let first_extra = out.len();
    for g in by_keyframe {
        if out.len() - first_extra == by_score {
            break;
        }
        if !out.iter().any(|o| o.keyframe == g.keyframe) && eligible(g.keyframe) {
            out.push(*g);
        }
    }
    out
}

/// Malformed input (HTTP 400 / 422 territory). "Not here" is never an error: it is a
/// [`super::RelocOutcome`] with a status.
#[derive(Debug, Error)]
pub enum RelocError {
    #[error("invalid relocalizer configuration: {0}")]
    InvalidConfig(String),
    #[error("query has {keypoints} keypoints but {descriptors} descriptors")]
    LengthMismatch { keypoints: usize, descriptors: usize },
    #[error("invalid camera: {0}")]
    InvalidCamera(String),
    #[error("invalid prior: {0}")]
    InvalidPrior(EstimationError),
    #[error("estimation: {0}")]
    Estimation(#[from] EstimationError),
    #[error("matching: {0}")]
    Matching(#[from] MatchingError),
}

#[cfg(test)]
mod tests {
    use super::*;

    fn group(id: i64, group_score: f32, score: f32) -> GroupCandidate {
        GroupCandidate { keyframe: KeyframeId(id), score, group_score, group_size: 1 }
    }

    fn ids(places: &[GroupCandidate]) -> Vec<i64> {
        places.iter().map(|p| p.keyframe.0).collect()
    }

    /// Best group first; keyframe 9's group ranks last but it scores highest alone.
    fn groups() -> Vec<GroupCandidate> {
        vec![
            group(1, 2.0, 0.20),
            group(2, 1.9, 0.25),
            group(3, 1.8, 0.21),
            group(4, 1.7, 0.22),
            group(5, 1.6, 0.19),
            group(9, 0.9, 0.41),
        ]
    }

    fn config(top_k: usize, extra: usize) -> RelocConfig {
        RelocConfig { top_k, top_by_keyframe_score: extra, ..RelocConfig::default() }
    }

    #[test]
    fn the_best_single_keyframe_is_verified_even_when_its_group_ranks_last() {
        let chosen = config(2, 1).choose_places(&groups(), |_| true);
        assert_eq!(ids(&chosen), [1, 2, 9]);
        let chosen = config(2, 2).choose_places(&groups(), |_| true);
        assert_eq!(ids(&chosen), [1, 2, 9, 4], "a group chosen by group score is not taken twice");
        assert_eq!(ids(&config(2, 0).choose_places(&groups(), |_| true)), [1, 2]);
    }

    #[test]
    fn ineligible_places_are_skipped_in_both_rankings() {
        let chosen = config(2, 1).choose_places(&groups(), |k| k.0 != 1 && k.0 != 9);
        assert_eq!(ids(&chosen), [2, 3, 4]);
    }

    #[test]
    fn the_choice_is_the_same_over_any_eligible_set_that_holds_it() {
        let all = groups();
        for (top_k, extra) in [(1, 1), (2, 1), (2, 2), (3, 2), (6, 4)] {
            let c = config(top_k, extra);
            let eligible = |k: KeyframeId| k.0 % 2 == 1 || k.0 == 4;
            let chosen = ids(&c.choose_places(&all, eligible));
            let within = |k: KeyframeId| chosen.contains(&k.0);
            assert_eq!(ids(&c.choose_places(&all, within)), chosen, "top_k {top_k}, extra {extra}");
        }
    }

    #[test]
    fn places_to_load_hold_every_choice_whatever_is_in_the_map_frame() {
        let c = config(1, 1);
        let loaded = ids(&c.places_to_load(&groups()));
        assert_eq!(loaded, [1, 2, 3, 9, 4, 5]);
        for outside in [1, 2, 3, 4, 5, 9] {
            for p in ids(&c.choose_places(&groups(), |k| k.0 != outside)) {
                assert!(loaded.contains(&p), "{p} not loaded with {outside} outside the frame");
            }
        }
        assert!(c.validate().is_ok());
        assert!(config(60, 5).validate().is_err(), "65 places exceed the union's 64");
    }
}
