//! Chordal initialisation (Carlone, Tron, Daniilidis & Dellaert, ICRA 2015).
//!
//! 1. Rotations: relax each `R_v ∈ SO(d)` to an arbitrary `d×d` matrix and minimise
//!    `Σ κ_ij ‖R_j − R_i R̃_ij‖²_F` with the anchor's rotation fixed. The cost separates by matrix
//!    row: row `r` of `R_j` must equal row `r` of `R_i` times `R̃_ij`, so with `x_v^r` the `r`-th
//!    row as a column vector the residual is `x_j^r − R̃_ijᵀ x_i^r`. All `d` rows share one sparse
//!    SPD system (a connection Laplacian with `d×d` blocks) and differ only in the right-hand
//!    side, so one Cholesky solves all of them. Each solution is projected to SO(d) by SVD.
//! 2. Translations: with rotations fixed, `Σ τ_ij ‖t_j − t_i − R_i t̃_ij‖²` is linear least
//!    squares whose matrix is the scalar weighted graph Laplacian (the weights are isotropic), so
//!    again one factorisation serves the `d` coordinates.
//!
//! Weights are SE-Sync's isotropic `κ`, `τ`. The anchor is the first prior's variable, placed at
//! the prior's value. In 2-D this is the same relaxation on SO(2).

use faer::Mat;
use nalgebra::{Matrix2, Matrix3, SMatrix, SVector, Vector2};

use super::error::GraphError;
use super::factor_graph::PoseGraph;
use super::isotropic::ChordalPose;
use super::lie::{Pose2, Pose3};
use super::sparse::BlockSparseSystem;

/// A pose with a `R×R` rotation block and an `R`-vector translation.
pub trait RotationalPose<const R: usize>: Sized {
    fn rotation_matrix(&self) -> SMatrix<f64, R, R>;
    fn translation_vector(&self) -> SVector<f64, R>;
    /// Builds a pose from the rotation nearest (Frobenius) to `m` and translation `t`.
    fn from_nearest_rotation(m: &SMatrix<f64, R, R>, t: &SVector<f64, R>) -> Self;
}

impl RotationalPose<2> for Pose2 {
    fn rotation_matrix(&self) -> Matrix2<f64> {
        let (s, c) = self.theta.sin_cos();
        Matrix2::new(c, -s, s, c)
    }
    fn translation_vector(&self) -> Vector2<f64> {
        Vector2::new(self.x, self.y)
    }
    fn from_nearest_rotation(m: &Matrix2<f64>, t: &Vector2<f64>) -> Self {
        // argmax_θ tr(R(θ)ᵀ M) in closed form.
        Pose2::new(t.x, t.y, (m[(1, 0)] - m[(0, 1)]).atan2(m[(0, 0)] + m[(1, 1)]))
    }
}

impl RotationalPose<3> for Pose3 {
    fn rotation_matrix(&self) -> Matrix3<f64> {
        self.rotation.to_rotation_matrix().into_inner()
    }
    fn translation_vector(&self) -> nalgebra::Vector3<f64> {
        self.translation.vector
    }
    fn from_nearest_rotation(m: &Matrix3<f64>, t: &nalgebra::Vector3<f64>) -> Self {
        let svd = m.svd(true, true);
        let rot = match (svd.u, svd.v_t) {
            (Some(u), Some(vt)) => {
                let mut d = Matrix3::identity();
                d[(2, 2)] = (u * vt).determinant().signum();
                u * d * vt
            }
            _ => Matrix3::identity(),
        };
        let r = nalgebra::Rotation3::from_matrix_unchecked(rot);
        Pose3::from_parts(
            nalgebra::Translation3::from(*t),
            nalgebra::UnitQuaternion::from_rotation_matrix(&r),
        )
    }
}

/// Chordal initial estimate for every variable of a well-posed graph.
pub fn chordal_initialization<G, const D: usize, const R: usize>(
    graph: &PoseGraph<G, D>,
) -> Result<Vec<G>, GraphError>
where
    G: ChordalPose<D> + RotationalPose<R>,
{
    graph.check_well_posed()?;
    let prior = graph.priors()[0];
    let anchor = prior.var;
    let n = graph.len();
    if n == 1 {
        return Ok(vec![prior.value]);
    }
    let unknown = |v: usize| {
        if v < anchor {
            Some(v)
        } else if v == anchor {
            None
        } else {
            Some(v - 1)
        }
    };
    let factors = graph.between_factors();
    let pairs: Vec<(usize, usize)> =
        factors.iter().filter_map(|f| Some((unknown(f.i)?, unknown(f.j)?))).collect();
    let kappa_tau: Vec<_> =
        factors.iter().map(|f| G::isotropic_weights(f.information.matrix())).collect();

    // --- rotations
    let mut sys = BlockSparseSystem::<R>::new(n - 1, pairs.iter().copied(), R)?;
    let mut rhs = Mat::<f64>::zeros((n - 1) * R, R);
    let eye = SMatrix::<f64, R, R>::identity();
    let x_anchor = prior.value.rotation_matrix().transpose();
    let add_rhs = |rhs: &mut Mat<f64>, v: usize, m: &SMatrix<f64, R, R>| {
        for a in 0..R {
            for c in 0..R {
                rhs[(v * R + a, c)] += m[(a, c)];
            }
        }
    };
    for (f, w) in factors.iter().zip(&kappa_tau) {
        let rz = f.measured.rotation_matrix();
        let k = w.kappa;
        match (unknown(f.i), unknown(f.j)) {
            (Some(ui), Some(uj)) => {
                sys.add_diagonal(ui, &(eye * k));
                sys.add_diagonal(uj, &(eye * k));
                if let Some(slot) = sys.slot(ui, uj) {
                    sys.add_coupling(slot, uj, &(rz.transpose() * -k));
                }
            }
            (None, Some(uj)) => {
                sys.add_diagonal(uj, &(eye * k));
                add_rhs(&mut rhs, uj, &(rz.transpose() * x_anchor * k));
            }
            (Some(ui), None) => {
                sys.add_diagonal(ui, &(eye * k));
                add_rhs(&mut rhs, ui, &(rz * x_anchor * k));
            }
            (None, None) => {}
        }
    }
    sys.factorize(|_, _| 0.0)?;
    sys.solve_in_place(rhs.as_mut());
    let mut rotations = Vec::with_capacity(n);
    for v in 0..n {
        let m = match unknown(v) {
            None => prior.value.rotation_matrix(),
            // Column r of the solution block is row r of R_v.
            Some(u) => SMatrix::<f64, R, R>::from_fn(|row, col| rhs[(u * R + col, row)]),
        };
        let projected = G::from_nearest_rotation(&m, &SVector::zeros());
        rotations.push(projected.rotation_matrix());
    }

    // --- translations
    let mut lap = BlockSparseSystem::<1>::new(n - 1, pairs.iter().copied(), R)?;
    let mut rhs = Mat::<f64>::zeros(n - 1, R);
    let t_anchor = prior.value.translation_vector();
    let one = |x: f64| SMatrix::<f64, 1, 1>::new(x);
    for (f, w) in factors.iter().zip(&kappa_tau) {
        let d = rotations[f.i] * f.measured.translation_vector();
        let tau = w.tau;
        let (ui, uj) = (unknown(f.i), unknown(f.j));
        if let Some(ui) = ui {
            lap.add_diagonal(ui, &one(tau));
            for c in 0..R {
                rhs[(ui, c)] -= tau * d[c];
            }
        }
        if let Some(uj) = uj {
            lap.add_diagonal(uj, &one(tau));
            for c in 0..R {
                rhs[(uj, c)] += tau * d[c];
            }
        }
        match (ui, uj) {
            (Some(ui), Some(uj)) => {
                if let Some(slot) = lap.slot(ui, uj) {
                    lap.add_coupling(slot, ui, &one(-tau));
                }
            }
            (None, Some(uj)) => {
                for c in 0..R {
                    rhs[(uj, c)] += tau * t_anchor[c];
                }
            }
            (Some(ui), None) => {
                for c in 0..R {
                    rhs[(ui, c)] += tau * t_anchor[c];
                }
            }
            (None, None) => {}
        }
    }
    lap.factorize(|_, _| 0.0)?;
    lap.solve_in_place(rhs.as_mut());
    Ok((0..n)
        .map(|v| match unknown(v) {
            None => prior.value,
            Some(u) => {
                let t = SVector::<f64, R>::from_fn(|c, _| rhs[(u, c)]);
                G::from_nearest_rotation(&rotations[v], &t)
            }
        })
        .collect())
}
