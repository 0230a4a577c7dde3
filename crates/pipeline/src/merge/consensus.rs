//! Consensus over closures: an alignment is believed only when several independent closures
//! imply the same one.
//!
//! Each closure implies a *correction* `C = T_target←camera · (T_session←camera)⁻¹`: for an
//! inter-session closure that is a candidate `T_map←session`; for an intra-session one the
//! transform that would carry the reported later pass onto the earlier one. Two corrections
//! agree when they place both query keyframes within `max_translation_m` of each other and
//! differ by less than `max_rotation_deg` — evaluated *at the keyframes*, because a rotation
//! difference moves points far from the session origin more than near it.
//!
//! Clusters (maximum consensus, exhaustive): the seed is the closure with the most strictly
//! agreeing closures (≥ `min_support`, itself included). Because odometry drifts, a correction
//! is not constant along a session, so the cluster then grows along the path in both directions,
//! each next closure compared with the last accepted one with a tolerance that widens with the
//! metres travelled between them (`drift_*_per_m`), never across a gap > `max_bridge_m`. Seeding
//! repeats on what is left (a lap seam, a second overlap); closures in no cluster are
//! *rejected by consistency*. An isolated false closure (aliased rack, wrong aisle) implies a
//! correction metres or degrees away from its neighbours' and is rejected; a false one can only
//! survive by implying nearly the true correction, i.e. by being harmless.

use nalgebra::Point3;

use super::config::ConsensusConfig;
use crate::geometry::{Pose, se3};

/// One closure as consensus sees it.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Candidate {
    /// Index into the caller's closure list.
    pub closure: usize,
    /// Metres travelled along the query session to the query keyframe.
    pub s: f64,
    pub correction: Pose,
    /// Query keyframe position in the session frame.
    pub at: Point3<f64>,
}

/// A set of mutually consistent closures.
#[derive(Debug, Clone)]
pub(crate) struct Cluster {
    /// Caller's closure indices.
    pub members: Vec<usize>,
    /// Strict support of the seed (the consensus size).
    pub support: usize,
    /// The seed's correction averaged over its strict support (tangent-space mean).
    pub alignment: Pose,
}

/// `(translation m, rotation rad)` disagreement of two corrections at the keyframes `a`, `b`.
pub(crate) fn disagreement(ca: &Pose, cb: &Pose, a: &Point3<f64>, b: &Point3<f64>) -> (f64, f64) {
    let t = ((ca * a) - (cb * a)).norm().max(((ca * b) - (cb * b)).norm());
    (t, ca.rotation.angle_to(&cb.rotation))
}

fn agrees(c: &ConsensusConfig, x: &Candidate, y: &Candidate, travelled: f64) -> bool {
    let (t, r) = disagreement(&x.correction, &y.correction, &x.at, &y.at);
    t <= c.max_translation_m + c.drift_translation_per_m * travelled
        && r <= (c.max_rotation_deg + c.drift_rotation_deg_per_m * travelled).to_radians()
}

/// Partitions `candidates` into consistent clusters (largest consensus first) and the rest.
pub(crate) fn cluster(
    candidates: &[Candidate],
    config: &ConsensusConfig,
) -> (Vec<Cluster>, Vec<usize>) {
    let mut order: Vec<usize> = (0..candidates.len()).collect();
    order.sort_by(|&a, &b| candidates[a].s.total_cmp(&candidates[b].s));
    let sorted: Vec<Candidate> = order.iter().map(|&k| candidates[k]).collect();
    let mut assigned = vec![false; sorted.len()];
    let mut clusters = Vec::new();
    loop {
        let free: Vec<usize> = (0..sorted.len()).filter(|&k| !assigned[k]).collect();
        let support_of = |k: usize| -> Vec<usize> {
            free.iter().copied().filter(|&j| agrees(config, &sorted[k], &sorted[j], 0.0)).collect()
        };
        let Some((seed, support)) = free
            .iter()
            .map(|&k| (k, support_of(k)))
            .max_by(|a, b| a.1.len().cmp(&b.1.len()).then(b.0.cmp(&a.0)))
        else {
            break;
        };
        if support.len() < config.min_support {
            break;
        }
        let alignment =
            mean_correction(&sorted[seed].correction, support.iter().map(|&j| &sorted[j]));
        let mut members = support.clone();
        for &j in &support {
            assigned[j] = true;
        }
        grow(&sorted, &mut assigned, &mut members, config);
        members.sort_unstable();
        clusters.push(Cluster {
            members: members.iter().map(|&j| sorted[j].closure).collect(),
            support: support.len(),
            alignment,
        });
    }
    let rejected = (0..sorted.len()).filter(|&k| !assigned[k]).map(|k| sorted[k].closure).collect();
    (clusters, rejected)
}

/// Extends a cluster along the path from its last member forwards and its first backwards.
fn grow(
    sorted: &[Candidate],
    assigned: &mut [bool],
    members: &mut Vec<usize>,
    c: &ConsensusConfig,
) {
    let (Some(&first), Some(&last)) = (members.iter().min(), members.iter().max()) else {
        return;
    };
    let mut reference = last;
    for k in last + 1..sorted.len() {
        let travelled = sorted[k].s - sorted[reference].s;
        if travelled > c.max_bridge_m {
            break;
        }
        if !assigned[k] && agrees(c, &sorted[reference], &sorted[k], travelled) {
            assigned[k] = true;
            members.push(k);
            reference = k;
        }
    }
    let mut reference = first;
    for k in (0..first).rev() {
        let travelled = sorted[reference].s - sorted[k].s;
        if travelled > c.max_bridge_m {
            break;
        }
        if !assigned[k] && agrees(c, &sorted[reference], &sorted[k], travelled) {
            assigned[k] = true;
            members.push(k);
            reference = k;
        }
    }
}

/// `C_seed · Exp(mean_j Log(C_seed⁻¹ C_j))`: the support's average, robust enough because every
/// member already agrees with the seed to 0.5 m / 5°.
fn mean_correction<'a>(seed: &Pose, support: impl Iterator<Item = &'a Candidate>) -> Pose {
    let mut sum = nalgebra::Vector6::zeros();
    let mut n = 0.0;
    for c in support {
        sum += se3::log(&(seed.inverse() * c.correction));
        n += 1.0;
    }
    if n == 0.0 { *seed } else { seed * se3::exp(&(sum / n)) }
}
