//! Factors: the measurements that constrain pose variables.

use nalgebra::{SMatrix, SVector};
use serde::Serialize;

use super::lie::{PoseVariable, between_residual, prior_residual};

/// A symmetric positive-definite information matrix `Ω = Σ⁻¹` in the tangent order of the
/// variable type (translation first). Only constructible through a check, so every factor in a
/// graph has a valid one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Information<const D: usize>(SMatrix<f64, D, D>);

impl<const D: usize> Information<D> {
    /// Accepts `m` if it is finite, symmetric (to 1e-9 relative) and positive definite.
    pub fn new(m: SMatrix<f64, D, D>) -> Option<Self> {
        if m.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let scale = m.abs().max().max(f64::MIN_POSITIVE);
        if (m - m.transpose()).abs().max() > 1e-9 * scale {
            return None;
        }
        let sym = (m + m.transpose()) * 0.5;
        sym.cholesky().map(|_| Information(sym))
    }

    /// The SPD matrix nearest to `m` in the Frobenius norm, up to a floor: `m` symmetrised, its
    /// eigenvalues below `1e-9 · λ_max` raised to that floor. For files whose information
    /// matrices are not positive definite. `None` when `m` is not finite or no eigenvalue is
    /// positive (nothing to keep).
    pub fn nearest_spd(m: SMatrix<f64, D, D>) -> Option<Self> {
        if m.iter().any(|v| !v.is_finite()) {
            return None;
        }
        // Dynamic size: nalgebra's static eigensolver needs a typenum bound a const generic lacks.
        let sym = (m + m.transpose()) * 0.5;
        let eigen = nalgebra::DMatrix::from_column_slice(D, D, sym.as_slice()).symmetric_eigen();
        let top = eigen.eigenvalues.max();
        if !(top.is_finite() && top > 0.0) {
            return None;
        }
        let floor = top * 1e-9;
        let raised = eigen.eigenvalues.map(|l| l.max(floor));
        let spd = &eigen.eigenvectors
            * nalgebra::DMatrix::from_diagonal(&raised)
            * eigen.eigenvectors.transpose();
        let spd = SMatrix::<f64, D, D>::from_column_slice(spd.as_slice());
        Self::new((spd + spd.transpose()) * 0.5)
    }

    /// The block-diagonal part of `m` (axes `..split` and `split..`, e.g. translation and
    /// rotation) if it is SPD. SE-Sync reads only these two blocks of a g2o matrix.
    pub fn block_diagonal(m: &SMatrix<f64, D, D>, split: usize) -> Option<Self> {
        let mut b = *m;
        for r in 0..D {
            for c in 0..D {
                if (r < split) != (c < split) {
                    b[(r, c)] = 0.0;
                }
            }
        }
        Self::new(b)
    }

    /// `σ⁻² · I`: an isotropic measurement with standard deviation `sigma` on every axis.
    pub fn isotropic(sigma: f64) -> Option<Self> {
        if !(sigma.is_finite() && sigma > 0.0) {
            return None;
        }
        Some(Information(SMatrix::<f64, D, D>::identity() / (sigma * sigma)))
    }

    /// `diag(σ)⁻²`.
    pub fn from_sigmas(sigmas: &[f64; D]) -> Option<Self> {
        if sigmas.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return None;
        }
        let mut m = SMatrix::<f64, D, D>::zeros();
        for (k, s) in sigmas.iter().enumerate() {
            m[(k, k)] = 1.0 / (s * s);
        }
        Some(Information(m))
    }

    pub fn matrix(&self) -> &SMatrix<f64, D, D> {
        &self.0
    }
}

/// Whether a relative measurement comes from odometry (sequential, trusted) or from place
/// recognition (a loop closure, which may be false and is the one robust kernels act on).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum EdgeKind {
    Odometry,
    Loop,
}

/// A relative-pose measurement `Z ≈ T_i⁻¹ T_j`.
#[derive(Debug, Clone, Copy)]
pub struct BetweenFactor<G, const D: usize> {
    pub i: usize,
    pub j: usize,
    pub measured: G,
    pub information: Information<D>,
    pub kind: EdgeKind,
}

/// An absolute measurement of one variable; one of them fixes the graph's gauge.
#[derive(Debug, Clone, Copy)]
pub struct PriorFactor<G, const D: usize> {
    pub var: usize,
    pub value: G,
    pub information: Information<D>,
}

/// A factor's contribution to the normal equations at one linearisation point:
/// `χ² = rᵀWr`, `H_ab = J_aᵀ W J_b`, `g_a = J_aᵀ W r`.
#[derive(Debug, Clone, Copy)]
pub struct BlockTerms<const D: usize> {
    pub chi2: f64,
    pub h_ii: SMatrix<f64, D, D>,
    pub h_ij: SMatrix<f64, D, D>,
    pub h_jj: SMatrix<f64, D, D>,
    pub g_i: SVector<f64, D>,
    pub g_j: SVector<f64, D>,
}

impl<G: PoseVariable<D>, const D: usize> BetweenFactor<G, D> {
    /// Geodesic residual `Log(Z⁻¹ T_i⁻¹ T_j)`.
    pub fn residual(&self, ti: &G, tj: &G) -> SVector<f64, D> {
        self.measured.inverse().compose(&ti.between(tj)).log()
    }

    /// `rᵀΩr` with the file's information.
    pub fn chi2(&self, ti: &G, tj: &G) -> f64 {
        let r = self.residual(ti, tj);
        (r.transpose() * self.information.matrix() * r)[(0, 0)]
    }

    /// `rᵀWr` with another weight matrix `W` (the isotropic warm start of `lm.rs`).
    pub fn chi2_weighted(&self, ti: &G, tj: &G, w: &SMatrix<f64, D, D>) -> f64 {
        let r = self.residual(ti, tj);
        (r.transpose() * w * r)[(0, 0)]
    }

    pub fn linearize(&self, ti: &G, tj: &G) -> BlockTerms<D> {
        self.linearize_weighted(ti, tj, self.information.matrix())
    }

    /// [`Self::linearize`] with another weight matrix `W` in place of the file's information.
    pub fn linearize_weighted(&self, ti: &G, tj: &G, w: &SMatrix<f64, D, D>) -> BlockTerms<D> {
        let (r, ji, jj) = between_residual(ti, tj, &self.measured);
        let wji = w * ji;
        let wjj = w * jj;
        let wr = w * r;
        BlockTerms {
            chi2: r.dot(&wr),
            h_ii: ji.transpose() * wji,
            h_ij: ji.transpose() * wjj,
            h_jj: jj.transpose() * wjj,
            g_i: ji.transpose() * wr,
            g_j: jj.transpose() * wr,
        }
    }
}

impl<G: PoseVariable<D>, const D: usize> PriorFactor<G, D> {
    pub fn chi2(&self, t: &G) -> f64 {
        let r = self.value.between(t).log();
        (r.transpose() * self.information.matrix() * r)[(0, 0)]
    }

    /// `(χ², H, g)`.
    pub fn linearize(&self, t: &G) -> (f64, SMatrix<f64, D, D>, SVector<f64, D>) {
        let (r, j) = prior_residual(t, &self.value);
        let wj = self.information.matrix() * j;
        let wr = self.information.matrix() * r;
        (r.dot(&wr), j.transpose() * wj, j.transpose() * wr)
    }
}
