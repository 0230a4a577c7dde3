//! The experience novelty gate (Churchill & Newman, "Experience-based navigation for long-term
//! localisation", IJRR 2013): a place keeps several *experiences* (distinct appearances); a new
//! keyframe becomes a new experience only when the place's stored experiences fail to localise it.
//!
//! **Storage rule (bounded growth).** A keyframe that one of its place's experiences verifies adds
//! no appearance the map lacks. If that experience already has `keyframes_per_experience`
//! keyframes the gate answers [`NoveltyDecision::Revisit`]: the adapter records a visit and does
//! **not** store the keyframe's descriptors, observations or postings (it may keep the pose on the
//! session's trajectory). So the stored keyframes are bounded by places × experiences ×
//! `keyframes_per_experience`, however often the robot passes — the point of a lifelong map.
//! A keyframe is stored only for [`NoveltyDecision::NewPlace`], [`NoveltyDecision::NewExperience`]
//! and [`NoveltyDecision::Extend`].

use serde::{Deserialize, Serialize};

use super::error::LifelongError;
use crate::model::KeyframeId;

pub use crate::model::ExperienceId;

/// One appearance of a place and the keyframes that represent it.
#[derive(Debug, Clone, PartialEq)]
pub struct Experience {
    pub id: ExperienceId,
    /// Never empty for a stored experience; the verifier relocalizes against these.
    pub keyframes: Vec<KeyframeId>,
}

/// The relocalization pipeline's verdict on a new keyframe against one experience.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Verification {
    /// The pipeline's own statistical gate accepted the pose.
    pub verified: bool,
    pub inliers: u32,
    /// Probability that this many inliers arise by chance (the pipeline's gate statistic).
    pub false_accept_probability: f64,
}

/// The relocalization pipeline, as the gate sees it (`service::novelty` supplies it). `K` is whatever the
/// pipeline needs of the new keyframe (features, camera, prior pose).
pub trait ExperienceVerifier<K: ?Sized> {
    type Error;
    fn verifies(&self, new_kf: &K, experience: &Experience) -> Result<Verification, Self::Error>;
}

/// What to do with a keyframe that arrives at a place.
#[derive(Debug, Clone, PartialEq)]
pub enum NoveltyDecision {
    /// The map has no experience of this place: store the keyframe as its first experience.
    NewPlace,
    /// Fewer than `min_verified` experiences verified it: store it as a new experience.
    NewExperience {
        /// How many experiences were tried (all of them).
        tried: usize,
        /// How many verified (less than `min_verified`).
        verified: usize,
    },
    /// `experience` verified it but has fewer than `keyframes_per_experience` keyframes: store the
    /// keyframe and add it to that experience.
    Extend { experience: ExperienceId, verification: Verification },
    /// `experience` verified it and is fully represented: record a visit, do not store it.
    Revisit { experience: ExperienceId, verification: Verification },
}

impl NoveltyDecision {
    /// Whether the keyframe's descriptors and observations should be stored.
    pub fn stores_keyframe(&self) -> bool {
        !matches!(self, NoveltyDecision::Revisit { .. })
    }

    /// Whether the decision creates an experience (`novel_experiences` in a batch outcome).
    pub fn adds_experience(&self) -> bool {
        matches!(self, NoveltyDecision::NewPlace | NoveltyDecision::NewExperience { .. })
    }
}

/// The gate's per-map settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoveltyPolicy {
    /// Churchill & Newman's N: the keyframe adds no experience when at least this many of the
    /// place's experiences verify it (1: any one suffices).
    pub min_verified: usize,
    /// Keyframes an experience keeps before further verified visits stop being stored.
    pub keyframes_per_experience: usize,
}

impl Default for NoveltyPolicy {
    fn default() -> Self {
        NoveltyPolicy { min_verified: 1, keyframes_per_experience: 1 }
    }
}

/// The novelty gate.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct NoveltyGate {
    policy: NoveltyPolicy,
}

impl NoveltyGate {
    pub fn new(policy: NoveltyPolicy) -> Result<NoveltyGate, LifelongError> {
        if policy.min_verified == 0 || policy.keyframes_per_experience == 0 {
            return Err(LifelongError::InvalidParameter(
                "min_verified and keyframes_per_experience must be at least 1".into(),
            ));
        }
        Ok(NoveltyGate { policy })
    }

    pub fn policy(&self) -> &NoveltyPolicy {
        &self.policy
    }

    /// Decide for `new_kf` arriving at a place whose stored experiences are `place_experiences`
    /// (empty: a place never seen).
    ///
    /// Experiences are tried in the given order (pass the most recently visited first) and the
    /// search stops as soon as `min_verified` have verified, because each try is a full
    /// relocalization. Of the verified ones the most confident (lowest false-accept
    /// probability, then most inliers, then earliest) is the one revisited.
    pub fn decide<K: ?Sized, V: ExperienceVerifier<K>>(
        &self,
        place_experiences: &[Experience],
        verifier: &V,
        new_kf: &K,
    ) -> Result<NoveltyDecision, V::Error> {
        if place_experiences.is_empty() {
            return Ok(NoveltyDecision::NewPlace);
        }
        let mut verified: Vec<(&Experience, Verification)> = Vec::new();
        for experience in place_experiences {
            let v = verifier.verifies(new_kf, experience)?;
            if v.verified {
                verified.push((experience, v));
                if verified.len() >= self.policy.min_verified {
                    break;
                }
            }
        }
        if verified.len() < self.policy.min_verified {
            return Ok(NoveltyDecision::NewExperience {
                tried: place_experiences.len(),
                verified: verified.len(),
            });
        }
        let best = verified.iter().min_by(|a, b| {
            a.1.false_accept_probability
                .total_cmp(&b.1.false_accept_probability)
                .then(b.1.inliers.cmp(&a.1.inliers))
        });
        let Some(&(experience, verification)) = best else {
            // min_verified >= 1 guarantees a verified experience here.
            return Ok(NoveltyDecision::NewExperience {
                tried: place_experiences.len(),
                verified: 0,
            });
        };
        Ok(if experience.keyframes.len() < self.policy.keyframes_per_experience {
            NoveltyDecision::Extend { experience: experience.id, verification }
        } else {
            NoveltyDecision::Revisit { experience: experience.id, verification }
        })
    }
}
