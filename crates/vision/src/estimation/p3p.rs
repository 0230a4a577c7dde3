//! P3P by Lambda Twist (Persson & Nordberg, "Lambda Twist: An Accurate Fast Robust Perspective
//! Three Point (P3P) Solver", ECCV 2018).
//!
//! Unknown depths `Λ = (λ₁, λ₂, λ₃)` along unit bearings `yᵢ` must reproduce the world triangle:
//! `λᵢ² + λⱼ² − 2 λᵢλⱼ yᵢ·yⱼ = |xᵢ − xⱼ|²`, three quadrics `ΛᵀMᵢⱼΛ = aᵢⱼ`. Eliminating the
//! right-hand sides gives two homogeneous quadrics `ΛᵀD₁Λ = ΛᵀD₂Λ = 0`; a real root `γ` of the
//! cubic `det(D₁ + γD₂) = 0` makes `D₀ = D₁ + γD₂` degenerate, so its null cone is a pair of planes
//! (the "twist"). On each plane the remaining quadric is a homogeneous quadratic in two unknowns:
//! up to 2 × 2 = 4 solutions. Each is scaled by one of the original equations, polished by
//! Gauss–Newton on all three, and turned into a pose from the two triangles.
//!
//! Numerics differ from the paper's code in two places, in favour of robustness: the 2-D
//! eigen-decomposition of `D₀` on the complement of its null vector is a Jacobi rotation (exact for
//! repeated eigenvalues), and among the cubic's real roots the one whose `D₀` is most clearly
//! indefinite is taken. Degenerate inputs (coincident or collinear points, parallel bearings)
//! produce no solutions, never NaN.

use nalgebra::{Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use lifemap_geometry::geometry::Pose;

/// All poses `T_camera←world` with `λᵢ yᵢ = T · xᵢ`, `λᵢ > 0`, appended to `out` (at most 4).
/// `bearings` must be unit vectors in the camera frame.
pub fn p3p(bearings: &[Vector3<f64>; 3], points: &[Point3<f64>; 3], out: &mut Vec<Pose>) {
    let [y1, y2, y3] = bearings;
    let [x1, x2, x3] = points;
    let all_finite = bearings.iter().all(|b| b.iter().all(|v| v.is_finite()))
        && points.iter().all(|p| p.coords.iter().all(|v| v.is_finite()));
    if !all_finite {
        return;
    }
    let (d12, d13, d23) = (x1 - x2, x1 - x3, x2 - x3);
    let (a12, a13, a23) = (d12.norm_squared(), d13.norm_squared(), d23.norm_squared());
    let scale = a12.max(a13).max(a23);
    // Coincident or collinear world points, or (nearly) parallel bearings: no isolated solutions.
    if scale <= 0.0 || d12.cross(&d13).norm_squared() <= 1e-14 * a12 * a13 {
        return;
    }
    if y1.cross(y2).norm_squared() < 1e-20
        || y1.cross(y3).norm_squared() < 1e-20
        || y2.cross(y3).norm_squared() < 1e-20
    {
        return;
    }
    // Work with distances relative to the largest one: every coefficient is then O(1).
    let (a12, a13, a23) = (a12 / scale, a13 / scale, a23 / scale);
    let (b12, b13, b23) = (-2.0 * y1.dot(y2), -2.0 * y1.dot(y3), -2.0 * y2.dot(y3));

    let m12 = Matrix3::new(1.0, 0.5 * b12, 0.0, 0.5 * b12, 1.0, 0.0, 0.0, 0.0, 0.0);
    let m13 = Matrix3::new(1.0, 0.0, 0.5 * b13, 0.0, 0.0, 0.0, 0.5 * b13, 0.0, 1.0);
    let m23 = Matrix3::new(0.0, 0.0, 0.0, 0.0, 1.0, 0.5 * b23, 0.0, 0.5 * b23, 1.0);
    let d1 = a23 * m12 - a12 * m23;
    let d2 = a23 * m13 - a13 * m23;

    let Some(d0) = degenerate_combination(&d1, &d2) else {
        return;
    };
    let Some(twist) = Twist::of(&d0) else { return };

    let equations = Equations { a: [a12, a13, a23], b: [b12, b13, b23] };
    let mut lambdas: [Vector3<f64>; 4] = [Vector3::zeros(); 4];
    let mut count = 0;
    for normal in twist.plane_normals() {
        let Some(normal) = normal else { continue };
        for dir in directions_on_plane(&normal, &twist.null, &d1, &d2) {
            let Some(dir) = dir else { continue };
            if let Some(l) = equations.scale_and_polish(&dir) {
                // The two planes can share a solution in degenerate configurations.
                if count < 4 && !lambdas[..count].iter().any(|p| (p - l).norm() < 1e-9 * l.norm()) {
                    lambdas[count] = l;
                    count += 1;
                }
            }
        }
    }
    let scale_len = scale.sqrt();
    for l in &lambdas[..count] {
        if let Some(pose) = pose_from_depths(&(l * scale_len), bearings, points) {
            out.push(pose);
        }
    }
}

/// `D₀ = D₁ + γD₂` with `det D₀ = 0`; among real roots, the `γ` whose `D₀` is most clearly
/// indefinite (its null cone is then a well-separated pair of planes).
fn degenerate_combination(d1: &Matrix3<f64>, d2: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    // det(A + γB) = det A + γ tr(adj(A) B) + γ² tr(adj(B) A) + γ³ det B.
    let c0 = d1.determinant();
    let c1 = cofactor(d1).component_mul(d2).sum();
    let c2 = cofactor(d2).component_mul(d1).sum();
    let c3 = d2.determinant();
    let mut candidates: [Option<Matrix3<f64>>; 4] = [None; 4];
    let cmax = c0.abs().max(c1.abs()).max(c2.abs()).max(c3.abs());
    if cmax == 0.0 || !cmax.is_finite() {
        return None;
    }
    if c3.abs() < 1e-12 * cmax {
        candidates[3] = Some(*d2); // the root at infinity
    }
    for (i, g) in real_cubic_roots(c3, c2, c1, c0).into_iter().enumerate() {
        candidates[i] = g.map(|g| d1 + g * d2);
    }
    let mut best: Option<(f64, Matrix3<f64>)> = None;
    for d0 in candidates.into_iter().flatten() {
        let Some(t) = Twist::of(&d0) else { continue };
        let q = t.indefiniteness();
        if best.is_none_or(|(bq, _)| q > bq) {
            best = Some((q, d0));
        }
    }
    best.map(|(_, d)| d)
}

/// Cofactor matrix: rows are cross products of the other two rows.
fn cofactor(m: &Matrix3<f64>) -> Matrix3<f64> {
    let r0 = m.row(0).transpose();
    let r1 = m.row(1).transpose();
    let r2 = m.row(2).transpose();
    Matrix3::from_rows(&[
        r1.cross(&r2).transpose(),
        r2.cross(&r0).transpose(),
        r0.cross(&r1).transpose(),
    ])
}

/// Real roots of `c3 x³ + c2 x² + c1 x + c0` (≤ 3; lower degree when leading terms vanish),
/// each polished by two Newton steps.
fn real_cubic_roots(c3: f64, c2: f64, c1: f64, c0: f64) -> [Option<f64>; 3] {
    let cmax = c0.abs().max(c1.abs()).max(c2.abs()).max(c3.abs());
    let mut roots = [None; 3];
    if c3.abs() < 1e-12 * cmax {
        // Quadratic (or linear).
        if c2.abs() < 1e-12 * cmax {
            if c1.abs() > 0.0 {
                roots[0] = Some(-c0 / c1);
            }
            return roots;
        }
        let disc = c1 * c1 - 4.0 * c2 * c0;
        if disc >= 0.0 {
            let q = -0.5 * (c1 + c1.signum() * disc.sqrt());
            roots[0] = Some(q / c2);
            if q != 0.0 {
                roots[1] = Some(c0 / q);
            }
        }
        return roots;
    }
    let (a, b, c) = (c2 / c3, c1 / c3, c0 / c3);
    let q = (a * a - 3.0 * b) / 9.0;
    let r = (2.0 * a * a * a - 9.0 * a * b + 27.0 * c) / 54.0;
    let q3 = q * q * q;
    if r * r < q3 {
        let theta = (r / q3.sqrt()).clamp(-1.0, 1.0).acos();
        let sq = -2.0 * q.sqrt();
        for (k, root) in roots.iter_mut().enumerate() {
            *root = Some(sq * ((theta + std::f64::consts::TAU * k as f64) / 3.0).cos() - a / 3.0);
        }
    } else {
        let big = -r.signum() * (r.abs() + (r * r - q3).sqrt()).cbrt();
        let small = if big != 0.0 { q / big } else { 0.0 };
        roots[0] = Some(big + small - a / 3.0);
    }
    for x in roots.iter_mut().flatten() {
        for _ in 0..2 {
            let f = ((*x + a) * *x + b) * *x + c;
            let df = (3.0 * *x + 2.0 * a) * *x + b;
            if df != 0.0 {
                let next = *x - f / df;
                if next.is_finite() {
                    *x = next;
                }
            }
        }
    }
    roots
}

/// Eigen-structure of a degenerate symmetric `D₀`: null vector and the two other eigenpairs.
struct Twist {
    null: Vector3<f64>,
    e1: Vector3<f64>,
    e2: Vector3<f64>,
    s1: f64,
    s2: f64,
}

impl Twist {
    fn of(d0: &Matrix3<f64>) -> Option<Twist> {
        // Null vector: the largest cross product of two rows.
        let r = [d0.row(0).transpose(), d0.row(1).transpose(), d0.row(2).transpose()];
        let crosses = [r[0].cross(&r[1]), r[0].cross(&r[2]), r[1].cross(&r[2])];
        let null = *crosses.iter().max_by(|a, b| a.norm_squared().total_cmp(&b.norm_squared()))?;
        let n = null.norm();
        if !n.is_finite() || n <= 1e-300 {
            return None;
        }
        let null = null / n;
        // Orthonormal basis (p, q) of null⊥, then a Jacobi rotation diagonalises D₀ there.
        let helper = if null.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
        let p = null.cross(&helper).normalize();
        let q = null.cross(&p);
        let (bpp, bpq, bqq) = ((d0 * p).dot(&p), (d0 * p).dot(&q), (d0 * q).dot(&q));
        let theta = 0.5 * (2.0 * bpq).atan2(bpp - bqq);
        let (c, s) = (theta.cos(), theta.sin());
        let e1 = c * p + s * q;
        let e2 = -s * p + c * q;
        let (s1, s2) = ((d0 * e1).dot(&e1), (d0 * e2).dot(&e2));
        if !(s1.is_finite() && s2.is_finite()) {
            return None;
        }
        Some(Twist { null, e1, e2, s1, s2 })
    }

    /// `−σ₁σ₂ / (σ₁² + σ₂²)` ∈ [−½, ½]: positive iff the null cone is a pair of real planes.
    fn indefiniteness(&self) -> f64 {
        let d = self.s1 * self.s1 + self.s2 * self.s2;
        if d > 0.0 { -self.s1 * self.s2 / d } else { -1.0 }
    }

    /// Normals of the (up to two) planes whose union is `{Λ : ΛᵀD₀Λ = 0}`.
    fn plane_normals(&self) -> [Option<Vector3<f64>>; 2] {
        let (mut s1, mut s2, mut e1, mut e2) = (self.s1, self.s2, self.e1, self.e2);
        if s1.abs() < s2.abs() {
            std::mem::swap(&mut s1, &mut s2);
            std::mem::swap(&mut e1, &mut e2);
        }
        if s1 == 0.0 {
            return [None, None];
        }
        let ratio = -s2 / s1;
        if ratio < -1e-12 {
            // Definite: only the null line satisfies the quadric; a plane through it containing e2
            // catches it (the second quadric then picks the null direction or rejects).
            return [Some(e1), None];
        }
        let t = ratio.max(0.0).sqrt();
        // σ₁p² + σ₂q² = σ₁(p − t q)(p + t q) with p = e₁ᵀΛ, q = e₂ᵀΛ.
        if t == 0.0 { [Some(e1), None] } else { [Some(e1 - t * e2), Some(e1 + t * e2)] }
    }
}

/// Directions `Λ̂` in the plane `normalᵀΛ = 0` (which contains `null`) on which the remaining
/// quadric vanishes. Uses whichever of `D₁`, `D₂` is better conditioned on the plane.
fn directions_on_plane(
    normal: &Vector3<f64>,
    null: &Vector3<f64>,
    d1: &Matrix3<f64>,
    d2: &Matrix3<f64>,
) -> [Option<Vector3<f64>>; 2] {
    let u1 = *null;
    let u2 = normal.cross(null);
    let n2 = u2.norm();
    if n2.is_nan() || n2 <= 1e-12 {
        return [None, None];
    }
    let u2 = u2 / n2;
    let form = |d: &Matrix3<f64>| ((d * u1).dot(&u1), (d * u1).dot(&u2), (d * u2).dot(&u2));
    let f1 = form(d1);
    let f2 = form(d2);
    let norm = |f: &(f64, f64, f64)| f.0 * f.0 + 2.0 * f.1 * f.1 + f.2 * f.2;
    let (a, b, c) = if norm(&f1) >= norm(&f2) { f1 } else { f2 };
    let fnorm = norm(&(a, b, c)).sqrt();
    if fnorm.is_nan() || fnorm <= 1e-14 {
        return [None, None];
    }
    // a α² + 2b αβ + c β² = 0.
    let disc = b * b - a * c;
    if disc < -1e-12 * fnorm * fnorm {
        return [None, None];
    }
    let sd = disc.max(0.0).sqrt();
    // Roots of a r² + 2b r + c = 0 in the stable form q/a, c/q (and the mirrored form when |c| > |a|);
    // an infinite ratio means the direction is the other basis vector.
    let q = -(b + b.signum() * sd);
    let along = |ratio: f64, main: &Vector3<f64>, other: &Vector3<f64>| {
        if ratio.is_finite() { Some((ratio * main + other).normalize()) } else { Some(*main) }
    };
    let mut out = if a.abs() >= c.abs() {
        [along(q / a, &u1, &u2), along(c / q, &u1, &u2)]
    } else {
        [along(q / c, &u2, &u1), along(a / q, &u2, &u1)]
    };
    if sd == 0.0 {
        out[1] = None;
    }
    out
}

/// The three original equations `λᵢ² + λⱼ² + bᵢⱼλᵢλⱼ = aᵢⱼ`.
struct Equations {
    a: [f64; 3],
    b: [f64; 3],
}

impl Equations {
    const PAIRS: [(usize, usize); 3] = [(0, 1), (0, 2), (1, 2)];

    fn residuals(&self, l: &Vector3<f64>) -> Vector3<f64> {
        let mut r = Vector3::zeros();
        for (k, &(i, j)) in Self::PAIRS.iter().enumerate() {
            r[k] = l[i] * l[i] + l[j] * l[j] + self.b[k] * l[i] * l[j] - self.a[k];
        }
        r
    }

    /// Scale a unit direction onto the solution set, require positive depths, polish with
    /// Gauss–Newton (the Lambda Twist paper's accuracy step).
    fn scale_and_polish(&self, dir: &Vector3<f64>) -> Option<Vector3<f64>> {
        // Scale from the equation with the largest quadratic-form value (best conditioned).
        let mut best = (0.0, 0usize);
        for (k, &(i, j)) in Self::PAIRS.iter().enumerate() {
            let q = dir[i] * dir[i] + dir[j] * dir[j] + self.b[k] * dir[i] * dir[j];
            if q > best.0 {
                best = (q, k);
            }
        }
        if best.0 <= 1e-14 {
            return None;
        }
        let mut l = dir * (self.a[best.1] / best.0).sqrt();
        if l.sum() < 0.0 {
            l = -l;
        }
        if l.iter().any(|&v| v.is_nan() || v <= 1e-12) {
            return None;
        }
        let mut r = self.residuals(&l);
        for _ in 0..5 {
            let rn = r.norm_squared();
            if rn < 1e-30 {
                break;
            }
            let (b12, b13, b23) = (self.b[0], self.b[1], self.b[2]);
            let j = Matrix3::new(
                2.0 * l[0] + b12 * l[1],
                2.0 * l[1] + b12 * l[0],
                0.0,
                2.0 * l[0] + b13 * l[2],
                0.0,
                2.0 * l[2] + b13 * l[0],
                0.0,
                2.0 * l[1] + b23 * l[2],
                2.0 * l[2] + b23 * l[1],
            );
            let Some(step) = j.lu().solve(&r) else { break };
            let cand = l - step;
            let rc = self.residuals(&cand);
            if rc.norm_squared().is_nan() || rc.norm_squared() >= rn {
                break;
            }
            l = cand;
            r = rc;
        }
        // Reject spurious directions: a real solution satisfies all three equations.
        if r.norm().is_nan() || r.norm() > 1e-6 || l.iter().any(|&v| v.is_nan() || v <= 0.0) {
            return None;
        }
        Some(l)
    }
}

/// `T_camera←world` mapping the world triangle onto the camera-frame points `λᵢ yᵢ`.
fn pose_from_depths(l: &Vector3<f64>, y: &[Vector3<f64>; 3], x: &[Point3<f64>; 3]) -> Option<Pose> {
    let c = [y[0] * l[0], y[1] * l[1], y[2] * l[2]];
    let (c12, c13) = (c[0] - c[1], c[0] - c[2]);
    let (w12, w13) = (x[0] - x[1], x[0] - x[2]);
    let yc = Matrix3::from_columns(&[c12, c13, c12.cross(&c13)]);
    let xw = Matrix3::from_columns(&[w12, w13, w12.cross(&w13)]);
    let r = yc * xw.try_inverse()?;
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let q = UnitQuaternion::new_normalize(*q.quaternion());
    let cw = (x[0].coords + x[1].coords + x[2].coords) / 3.0;
    let cc = (c[0] + c[1] + c[2]) / 3.0;
    let t = cc - q * cw;
    if !(t.iter().all(|v| v.is_finite()) && q.quaternion().coords.iter().all(|v| v.is_finite())) {
        return None;
    }
    Some(Pose::from_parts(Translation3::from(t), q))
}

#[cfg(test)]
mod tests {
    use super::*;
    use lifemap_geometry::geometry::se3;
    use lifemap_geometry::rng::SplitMix64;

    fn random_pose(rng: &mut SplitMix64) -> Pose {
        let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal());
        let angle = rng.range(0.0, 3.1);
        se3::exp(&nalgebra::Vector6::new(
            rng.range(-5.0, 5.0),
            rng.range(-5.0, 5.0),
            rng.range(-5.0, 5.0),
            axis.x * angle / axis.norm(),
            axis.y * angle / axis.norm(),
            axis.z * angle / axis.norm(),
        ))
    }

    /// A random exact problem: camera-from-world pose, bearings, world points.
    fn random_problem(rng: &mut SplitMix64) -> (Pose, [Vector3<f64>; 3], [Point3<f64>; 3]) {
        let t_cw = random_pose(rng);
        let t_wc = t_cw.inverse();
        let mut y = [Vector3::zeros(); 3];
        let mut x = [Point3::origin(); 3];
        for i in 0..3 {
            let pc = Point3::new(rng.range(-0.6, 0.6), rng.range(-0.45, 0.45), 1.0)
                * rng.range(2.0, 20.0);
            y[i] = pc.coords.normalize();
            x[i] = t_wc * pc;
        }
        (t_cw, y, x)
    }

    #[test]
    fn random_exact_problems_recover_truth_and_all_solutions_are_valid() {
        let mut rng = SplitMix64::new(42);
        let mut out = Vec::new();
        let mut total_solutions = 0;
        for trial in 0..2000 {
            let (truth, y, x) = random_problem(&mut rng);
            out.clear();
            p3p(&y, &x, &mut out);
            assert!(!out.is_empty() && out.len() <= 4, "trial {trial}: {} solutions", out.len());
            total_solutions += out.len();
            for pose in &out {
                for i in 0..3 {
                    let pc = pose * x[i];
                    let ang = pc.coords.normalize().dot(&y[i]).clamp(-1.0, 1.0).acos();
                    assert!(
                        pc.z > 0.0 && ang < 1e-7,
                        "trial {trial}: invalid solution, angle {ang}"
                    );
                }
            }
            let best = out
                .iter()
                .map(|p| {
                    let (dr, dt) = se3::pose_error(p, &truth);
                    dr.max(dt)
                })
                .fold(f64::INFINITY, f64::min);
            assert!(best < 1e-6, "trial {trial}: closest solution is {best} away");
        }
        // Lambda Twist typically finds 1–2 positive solutions; 4 occur rarely.
        assert!(total_solutions >= 2000);
    }

    proptest::proptest! {
        /// The solution set does not depend on the order of the three correspondences.
        #[test]
        fn solutions_are_permutation_invariant(seed in 0u64..10_000) {
            let mut rng = SplitMix64::new(seed);
            let (_, y, x) = random_problem(&mut rng);
            let (mut a, mut b) = (Vec::new(), Vec::new());
            p3p(&y, &x, &mut a);
            p3p(&[y[2], y[0], y[1]], &[x[2], x[0], x[1]], &mut b);
            proptest::prop_assert_eq!(a.len(), b.len());
            for p in &a {
                let closest = b.iter().map(|q| { let (dr, dt) = se3::pose_error(p, q); dr.max(dt) }).fold(f64::INFINITY, f64::min);
                proptest::prop_assert!(closest < 1e-6, "{}", closest);
            }
        }
    }

    #[test]
    fn degenerate_inputs_give_no_solutions() {
        let mut out = Vec::new();
        let y = [
            Vector3::new(0.1, 0.0, 1.0).normalize(),
            Vector3::new(-0.1, 0.1, 1.0).normalize(),
            Vector3::z(),
        ];
        // Collinear world points.
        let collinear =
            [Point3::new(0.0, 0.0, 5.0), Point3::new(1.0, 1.0, 5.0), Point3::new(2.0, 2.0, 5.0)];
        p3p(&y, &collinear, &mut out);
        // Coincident world points.
        let same = [Point3::new(1.0, 2.0, 3.0); 3];
        p3p(&y, &same, &mut out);
        // Identical bearings.
        let good =
            [Point3::new(0.0, 0.0, 5.0), Point3::new(1.0, 0.0, 5.0), Point3::new(0.0, 1.0, 6.0)];
        p3p(&[Vector3::z(); 3], &good, &mut out);
        // NaN input.
        p3p(&[Vector3::new(f64::NAN, 0.0, 1.0), y[1], y[2]], &good, &mut out);
        assert!(out.is_empty(), "{out:?}");
    }
}
