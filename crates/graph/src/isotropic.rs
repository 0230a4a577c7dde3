//! SE-Sync's isotropic weights and its chordal objective
//!
//! `F = Σ κ_ij ‖R_j − R_i R̃_ij‖²_F + τ_ij ‖t_j − t_i − R_i t̃_ij‖²` (Rosen et al., IJRR 2019).
//!
//! The weights come from each factor's information matrix `Ω` (translation block `Ω_tt`,
//! rotation block `Ω_RR`): in 2-D `τ = 2 / tr(Ω_tt⁻¹)`, `κ = Ω_θθ`; in 3-D
//! `τ = 3 / tr(Ω_tt⁻¹)`, `κ = 3 / (2 tr(Ω_RR⁻¹))`.
//!
//! With `--weights isotropic` the solver minimises `F` itself (not a geodesic surrogate): the
//! rotation residual is the matrix difference `R_j − R_i R̃_ij` flattened to a 9-vector (4 in 2-D)
//! with weight `2κ`, the translation residual has weight `2τ`, so `½ Σ rᵀWr = F` exactly and the
//! optimum is SE-Sync's when the chordal start lands in its basin.

use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, Vector2, Vector3};

use super::factor::BlockTerms;
use super::lie::{Line1, Pose2, Pose3, PoseVariable};
use lifemap_geometry::geometry::se3::hat;

/// SE-Sync's scalar weights of one relative measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IsotropicWeights {
    /// Rotation weight κ.
    pub kappa: f64,
    /// Translation weight τ.
    pub tau: f64,
}

/// A pose type on which SE-Sync's chordal objective is defined.
pub trait ChordalPose<const D: usize>: PoseVariable<D> {
    /// SE-Sync's weights from a (translation-first) information matrix.
    fn isotropic_weights(info: &SMatrix<f64, D, D>) -> IsotropicWeights;
    /// The diagonal information that makes the geodesic `½ rᵀΩr` the small-residual
    /// approximation of the edge's term of `F`: `‖R_j − R_i R̃_ij‖²_F ≈ 2‖θ‖²` for a residual
    /// rotation of angle vector `θ`, so rotation `4κ`, translation `2τ` (GTSAM's isotropic
    /// noise model in `tests/sidebyside/graph_sidebyside.py`).
    fn geodesic_information(w: &IsotropicWeights) -> SMatrix<f64, D, D>;
    /// One edge's term of `F`.
    fn chordal_cost(ti: &Self, tj: &Self, measured: &Self, w: &IsotropicWeights) -> f64;
    /// Normal-equation blocks of the edge's term of `F` (χ² = 2·F_ij, so ½χ² = F_ij).
    fn chordal_terms(ti: &Self, tj: &Self, measured: &Self, w: &IsotropicWeights) -> BlockTerms<D>;
}

fn trace_of_inverse<const N: usize>(m: &SMatrix<f64, N, N>) -> f64 {
    m.try_inverse().map_or(f64::INFINITY, |inv| inv.trace())
}

/// Assembles `BlockTerms` from stacked residual `e`, Jacobians and diagonal weights.
fn terms_from_jacobians<const M: usize, const D: usize>(
    e: &SVector<f64, M>,
    ji: &SMatrix<f64, M, D>,
    jj: &SMatrix<f64, M, D>,
    w: &SVector<f64, M>,
) -> BlockTerms<D> {
    let mut wji = *ji;
    let mut wjj = *jj;
    for r in 0..M {
        for c in 0..D {
            wji[(r, c)] *= w[r];
            wjj[(r, c)] *= w[r];
        }
    }
    let we = e.component_mul(w);
    BlockTerms {
        chi2: e.dot(&we),
        h_ii: ji.transpose() * wji,
        h_ij: ji.transpose() * wjj,
        h_jj: jj.transpose() * wjj,
        g_i: ji.transpose() * we,
        g_j: jj.transpose() * we,
    }
}

fn rot2(theta: f64) -> Matrix2<f64> {
    let (s, c) = theta.sin_cos();
    Matrix2::new(c, -s, s, c)
}

impl ChordalPose<3> for Pose2 {
    fn geodesic_information(w: &IsotropicWeights) -> SMatrix<f64, 3, 3> {
        SMatrix::<f64, 3, 3>::from_diagonal(&Vector3::new(2.0 * w.tau, 2.0 * w.tau, 4.0 * w.kappa))
    }

    fn isotropic_weights(info: &SMatrix<f64, 3, 3>) -> IsotropicWeights {
        let tt: Matrix2<f64> = info.fixed_view::<2, 2>(0, 0).into_owned();
        IsotropicWeights { kappa: info[(2, 2)], tau: 2.0 / trace_of_inverse(&tt) }
    }

    fn chordal_cost(ti: &Self, tj: &Self, z: &Self, w: &IsotropicWeights) -> f64 {
        let (ri, rj, rz) = (rot2(ti.theta), rot2(tj.theta), rot2(z.theta));
        let et = Vector2::new(tj.x - ti.x, tj.y - ti.y) - ri * Vector2::new(z.x, z.y);
        w.kappa * (rj - ri * rz).norm_squared() + w.tau * et.norm_squared()
    }

    fn chordal_terms(ti: &Self, tj: &Self, z: &Self, w: &IsotropicWeights) -> BlockTerms<3> {
        let (ri, rj, rz) = (rot2(ti.theta), rot2(tj.theta), rot2(z.theta));
        let g = Matrix2::new(0.0, -1.0, 1.0, 0.0);
        let tz = Vector2::new(z.x, z.y);
        let er = rj - ri * rz;
        let et = Vector2::new(tj.x - ti.x, tj.y - ti.y) - ri * tz;
        let mut e = SVector::<f64, 6>::zeros();
        e.fixed_rows_mut::<4>(0).copy_from_slice(er.as_slice());
        e.fixed_rows_mut::<2>(4).copy_from(&et);
        let mut ji = SMatrix::<f64, 6, 3>::zeros();
        let mut jj = SMatrix::<f64, 6, 3>::zeros();
        let dri = -(ri * g * rz);
        let drj = rj * g;
        ji.fixed_view_mut::<4, 1>(0, 2).copy_from_slice(dri.as_slice());
        jj.fixed_view_mut::<4, 1>(0, 2).copy_from_slice(drj.as_slice());
        ji.fixed_view_mut::<2, 2>(4, 0).copy_from(&(-ri));
        jj.fixed_view_mut::<2, 2>(4, 0).copy_from(&rj);
        ji.fixed_view_mut::<2, 1>(4, 2).copy_from(&(-(ri * g * tz)));
        let mut wv = SVector::<f64, 6>::from_element(2.0 * w.kappa);
        wv.fixed_rows_mut::<2>(4).fill(2.0 * w.tau);
        terms_from_jacobians(&e, &ji, &jj, &wv)
    }
}

impl ChordalPose<6> for Pose3 {
    fn geodesic_information(w: &IsotropicWeights) -> SMatrix<f64, 6, 6> {
        let (t, r) = (2.0 * w.tau, 4.0 * w.kappa);
        SMatrix::<f64, 6, 6>::from_diagonal(&SVector::<f64, 6>::from([t, t, t, r, r, r]))
    }

    fn isotropic_weights(info: &SMatrix<f64, 6, 6>) -> IsotropicWeights {
        let tt: Matrix3<f64> = info.fixed_view::<3, 3>(0, 0).into_owned();
        let rr: Matrix3<f64> = info.fixed_view::<3, 3>(3, 3).into_owned();
        IsotropicWeights {
            kappa: 3.0 / (2.0 * trace_of_inverse(&rr)),
            tau: 3.0 / trace_of_inverse(&tt),
        }
    }

    fn chordal_cost(ti: &Self, tj: &Self, z: &Self, w: &IsotropicWeights) -> f64 {
        let ri = ti.rotation.to_rotation_matrix().into_inner();
        let rj = tj.rotation.to_rotation_matrix().into_inner();
        let rz = z.rotation.to_rotation_matrix().into_inner();
        let et = tj.translation.vector - ti.translation.vector - ri * z.translation.vector;
        w.kappa * (rj - ri * rz).norm_squared() + w.tau * et.norm_squared()
    }

    fn chordal_terms(ti: &Self, tj: &Self, z: &Self, w: &IsotropicWeights) -> BlockTerms<6> {
        let ri = ti.rotation.to_rotation_matrix().into_inner();
        let rj = tj.rotation.to_rotation_matrix().into_inner();
        let rz = z.rotation.to_rotation_matrix().into_inner();
        let tz = z.translation.vector;
        let er = rj - ri * rz;
        let et = tj.translation.vector - ti.translation.vector - ri * tz;
        let mut e = SVector::<f64, 12>::zeros();
        e.fixed_rows_mut::<9>(0).copy_from_slice(er.as_slice());
        e.fixed_rows_mut::<3>(9).copy_from(&et);
        let mut ji = SMatrix::<f64, 12, 6>::zeros();
        let mut jj = SMatrix::<f64, 12, 6>::zeros();
        for k in 0..3 {
            let gk = hat(&Vector3::ith(k, 1.0));
            let dri = -(ri * gk * rz);
            let drj = rj * gk;
            ji.fixed_view_mut::<9, 1>(0, 3 + k).copy_from_slice(dri.as_slice());
            jj.fixed_view_mut::<9, 1>(0, 3 + k).copy_from_slice(drj.as_slice());
        }
        ji.fixed_view_mut::<3, 3>(9, 0).copy_from(&(-ri));
        jj.fixed_view_mut::<3, 3>(9, 0).copy_from(&rj);
        ji.fixed_view_mut::<3, 3>(9, 3).copy_from(&(ri * hat(&tz)));
        let mut wv = SVector::<f64, 12>::from_element(2.0 * w.kappa);
        wv.fixed_rows_mut::<3>(9).fill(2.0 * w.tau);
        terms_from_jacobians(&e, &ji, &jj, &wv)
    }
}

impl ChordalPose<1> for Line1 {
    fn geodesic_information(w: &IsotropicWeights) -> SMatrix<f64, 1, 1> {
        SMatrix::<f64, 1, 1>::new(2.0 * w.tau)
    }

    fn isotropic_weights(info: &SMatrix<f64, 1, 1>) -> IsotropicWeights {
        IsotropicWeights { kappa: 0.0, tau: info[(0, 0)] }
    }

    fn chordal_cost(ti: &Self, tj: &Self, z: &Self, w: &IsotropicWeights) -> f64 {
        w.tau * (tj.0 - ti.0 - z.0).powi(2)
    }

    fn chordal_terms(ti: &Self, tj: &Self, z: &Self, w: &IsotropicWeights) -> BlockTerms<1> {
        let e = SVector::<f64, 1>::new(tj.0 - ti.0 - z.0);
        let ji = SMatrix::<f64, 1, 1>::new(-1.0);
        let jj = SMatrix::<f64, 1, 1>::new(1.0);
        terms_from_jacobians(&e, &ji, &jj, &SVector::<f64, 1>::new(2.0 * w.tau))
    }
}
