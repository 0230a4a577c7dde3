//! ORB-SLAM's keyframe redundancy (Mur-Artal et al., T-RO 2015, §VI.E): the share of a keyframe's
//! map points that enough *other* keyframes also observe.

use super::points::{ObserverCounts, PointSet};
use super::policy::CullPolicy;

/// How redundant one keyframe's points are.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Redundancy {
    /// Distinct map points of the keyframe.
    pub points: usize,
    /// Of those, the points seen by at least `min_other_observers` other keyframes.
    pub redundant: usize,
}

impl Redundancy {
    /// `redundant / points`; 0 for a keyframe without map points (nothing shows it is redundant,
    /// and it still serves retrieval).
    pub fn fraction(&self) -> f64 {
        if self.points == 0 { 0.0 } else { self.redundant as f64 / self.points as f64 }
    }

    /// "At least `threshold` of its points": compared in counts with a 1e-9 slack so that e.g.
    /// 9 of 10 points meets 0.9 whatever the rounding of 0.9 · 10.
    pub fn is_redundant(&self, policy: &CullPolicy) -> bool {
        self.points > 0
            && self.redundant as f64 + 1e-9 >= policy.redundancy_threshold * self.points as f64
    }
}

/// Count the redundant points of a keyframe. `counts` includes the keyframe itself (it is
/// stored), so "others" is `observers − 1`. Cost: one count lookup per point.
pub fn measure_redundancy(
    points: &PointSet,
    counts: &impl ObserverCounts,
    policy: &CullPolicy,
) -> Redundancy {
    let redundant = points
        .iter()
        .filter(|&p| counts.observers(p).saturating_sub(1) >= policy.min_other_observers)
        .count();
    Redundancy { points: points.len(), redundant }
}

/// The redundancy fraction of a keyframe's points (see [`measure_redundancy`]).
pub fn redundancy(points: &PointSet, counts: &impl ObserverCounts, policy: &CullPolicy) -> f64 {
    measure_redundancy(points, counts, policy).fraction()
}
