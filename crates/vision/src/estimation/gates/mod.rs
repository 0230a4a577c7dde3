//! Statistical acceptance gates for a relocalization answer.
//!
//! * [`InlierGate`]: is the inlier count more than chance? (binomial false-accept probability)
//! * [`PriorGate`]: is the answer consistent with a pose prior? (Mahalanobis vs χ² quantile)
//! * [`AmbiguityTest`]: when another, different place also passes, is the best clearly better?

pub mod ambiguity;
pub mod inlier_gate;
pub mod prior_gate;

pub use ambiguity::{AmbiguityDecision, AmbiguityTest, PoseHypothesis};
pub use inlier_gate::{GateDecision, InlierGate};
pub use prior_gate::{PriorGate, PriorGateDecision};
