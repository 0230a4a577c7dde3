//! The prior gate: is the answer consistent with a pose prior (odometry, GNSS, last fix)?
//!
//! Both poses are `T_world←camera`. With the project's left perturbation
//! `T_est = Exp(δ) · T_prior`, the discrepancy is `δ = log(T_est · T_prior⁻¹)` in
//! `(x, y, z, rx, ry, rz)`, and `d² = δᵀ Σ⁻¹ δ` is χ²(dof)-distributed if the prior is right.
//! A subset of components can be gated (e.g. `x, y` for a planar prior); `Σ` is then the marginal
//! block. The estimate's own covariance can be added (`Σ = Σ_prior + Σ_est`, first order, both
//! expressed at nearby poses).

use nalgebra::{DMatrix, DVector, Matrix6};

use crate::estimation::error::EstimationError;
use crate::estimation::stats::chi_squared_quantile;
use lifemap_geometry::geometry::{Pose, se3};

#[derive(Debug, Clone, PartialEq)]
pub struct PriorGate {
    prior: Pose,
    covariance: Matrix6<f64>,
    components: Vec<usize>,
    confidence: f64,
}

#[derive(Debug, Clone, PartialEq)]
pub struct PriorGateDecision {
    pub accepted: bool,
    /// Squared Mahalanobis distance `δᵀ Σ⁻¹ δ`.
    pub mahalanobis_sq: f64,
    /// χ²(dof) quantile at the gate's confidence.
    pub threshold: f64,
    pub dof: usize,
    /// `δ = log(T_est · T_prior⁻¹)`, all six components.
    pub tangent: [f64; 6],
}

impl PriorGate {
    /// Gate all six components at 99 %.
    pub fn new(
        prior_world_camera: Pose,
        covariance: Matrix6<f64>,
    ) -> Result<PriorGate, EstimationError> {
        if covariance.iter().any(|v| !v.is_finite()) {
            return Err(EstimationError::InvalidInput("prior covariance is not finite".into()));
        }
        let gate = PriorGate {
            prior: prior_world_camera,
            covariance,
            components: (0..6).collect(),
            confidence: 0.99,
        };
        gate.marginal_cholesky(None)?;
        Ok(gate)
    }

    /// Confidence level of the χ² quantile, in (0, 1).
    pub fn with_confidence(mut self, confidence: f64) -> Result<PriorGate, EstimationError> {
        if !(confidence > 0.0 && confidence < 1.0) {
            return Err(EstimationError::InvalidInput(format!(
                "confidence must be in (0, 1), got {confidence}"
            )));
        }
        self.confidence = confidence;
        Ok(self)
    }

    /// Gate only these tangent components (indices into `(x, y, z, rx, ry, rz)`, distinct).
    pub fn with_components(mut self, components: &[usize]) -> Result<PriorGate, EstimationError> {
        let mut sorted = components.to_vec();
        sorted.sort_unstable();
        sorted.dedup();
        if sorted.is_empty() || sorted.len() != components.len() || sorted.iter().any(|&c| c > 5) {
            return Err(EstimationError::InvalidInput(format!(
                "bad component list {components:?}"
            )));
        }
        self.components = sorted;
        self.marginal_cholesky(None)?;
        Ok(self)
    }

    fn marginal_cholesky(
        &self,
        extra: Option<&Matrix6<f64>>,
    ) -> Result<nalgebra::Cholesky<f64, nalgebra::Dyn>, EstimationError> {
        let total = match extra {
            Some(e) => self.covariance + e,
            None => self.covariance,
        };
        let k = self.components.len();
        let m = DMatrix::from_fn(k, k, |r, c| total[(self.components[r], self.components[c])]);
        m.cholesky().ok_or_else(|| {
            EstimationError::InvalidInput("covariance is not positive definite".into())
        })
    }

    /// Judge an estimate `T_world←camera`, optionally with its own covariance.
    pub fn evaluate(
        &self,
        estimate_world_camera: &Pose,
        estimate_covariance: Option<&Matrix6<f64>>,
    ) -> Result<PriorGateDecision, EstimationError> {
        let delta = se3::log(&(estimate_world_camera * self.prior.inverse()));
        let chol = self.marginal_cholesky(estimate_covariance)?;
        let d = DVector::from_iterator(
            self.components.len(),
            self.components.iter().map(|&c| delta[c]),
        );
        let solved = chol.solve(&d);
        let d2 = d.dot(&solved);
        let dof = self.components.len();
        let threshold = chi_squared_quantile(self.confidence, dof as u32);
        Ok(PriorGateDecision {
            accepted: d2 <= threshold,
            mahalanobis_sq: d2,
            threshold,
            dof,
            tangent: [delta[0], delta[1], delta[2], delta[3], delta[4], delta[5]],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3, Vector6};

    fn planar_gate(confidence: f64) -> PriorGate {
        let cov = Matrix6::from_diagonal(&Vector6::new(0.01, 0.04, 1.0, 1.0, 1.0, 1.0));
        PriorGate::new(Pose::identity(), cov)
            .unwrap()
            .with_components(&[0, 1])
            .unwrap()
            .with_confidence(confidence)
            .unwrap()
    }

    #[test]
    fn two_dof_known_answers() {
        let est = Pose::from_parts(Translation3::new(0.18, 0.10, 0.0), UnitQuaternion::identity());
        let d = planar_gate(0.95).evaluate(&est, None).unwrap();
        assert!(
            (d.mahalanobis_sq - 3.49).abs() < 1e-9
                && (d.threshold - 5.99).abs() < 5e-3
                && d.accepted
        );
        let est = Pose::from_parts(Translation3::new(0.30, 0.45, 0.0), UnitQuaternion::identity());
        let d = planar_gate(0.99).evaluate(&est, None).unwrap();
        assert!(
            (d.mahalanobis_sq - 14.0625).abs() < 1e-9
                && (d.threshold - 9.21).abs() < 5e-3
                && !d.accepted
        );
        let full = PriorGate::new(Pose::identity(), Matrix6::identity()).unwrap();
        assert!((full.evaluate(&Pose::identity(), None).unwrap().threshold - 16.81).abs() < 5e-3);
    }

    #[test]
    fn left_convention_recovers_the_perturbation() {
        // Prior rotated and translated; estimate = Exp(δ)·prior must give back exactly δ.
        let prior = Pose::from_parts(
            Translation3::new(3.0, -1.0, 0.5),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 1.2),
        );
        let delta = Vector6::new(0.05, -0.02, 0.01, 0.002, -0.001, 0.03);
        let est = se3::exp(&delta) * prior;
        let sig = Vector6::new(0.1, 0.1, 0.1, 0.01, 0.01, 0.01);
        let cov = Matrix6::from_diagonal(&sig.component_mul(&sig));
        let d = PriorGate::new(prior, cov).unwrap().evaluate(&est, None).unwrap();
        let expected: f64 = (0..6).map(|i| (delta[i] / sig[i]).powi(2)).sum();
        assert!((d.mahalanobis_sq - expected).abs() < 1e-9, "{} vs {expected}", d.mahalanobis_sq);
        // Adding the estimate's covariance can only make the gate more lenient.
        let d2 = PriorGate::new(prior, cov).unwrap().evaluate(&est, Some(&cov)).unwrap();
        assert!((d2.mahalanobis_sq - expected / 2.0).abs() < 1e-9);
    }

    #[test]
    fn invalid_covariance_and_components_are_errors() {
        assert!(PriorGate::new(Pose::identity(), Matrix6::zeros()).is_err());
        let g = PriorGate::new(Pose::identity(), Matrix6::identity()).unwrap();
        assert!(g.clone().with_components(&[0, 0]).is_err() && g.with_components(&[6]).is_err());
    }
}
