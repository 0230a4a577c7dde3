//! Two-view verification of an image pair: ratio-test matches → fundamental-matrix LO-RANSAC.

use nalgebra::Point2;

use super::LoopDetectionError;
use super::sequence::Similarity;
use crate::estimation::{FundamentalEstimator, Ransac, RansacOptions};
use crate::matching::{DescriptorSet, MatchOptions, match_brute_force};
use lifemap_geometry::features::{Descriptor, Keypoint};

/// One image's features: keypoints (pixels, ORB angle in degrees) and their descriptors, paired
/// by index.
#[derive(Debug, Clone, Copy)]
pub struct ImageFeatures<'a> {
    keypoints: &'a [Keypoint],
    descriptors: &'a [Descriptor],
}

impl<'a> ImageFeatures<'a> {
    pub fn new(
        keypoints: &'a [Keypoint],
        descriptors: &'a [Descriptor],
    ) -> Result<ImageFeatures<'a>, LoopDetectionError> {
        if keypoints.len() != descriptors.len() {
            return Err(LoopDetectionError::FeatureCountMismatch {
                keypoints: keypoints.len(),
                descriptors: descriptors.len(),
            });
        }
        Ok(ImageFeatures { keypoints, descriptors })
    }

    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }
}

impl<'a> From<&'a crate::orb::Features> for ImageFeatures<'a> {
    fn from(f: &'a crate::orb::Features) -> Self {
        // `orb::Features` pairs keypoints and descriptors by construction.
        ImageFeatures { keypoints: &f.keypoints, descriptors: &f.descriptors }
    }
}

/// What verifying one pair found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PairVerification {
    /// Ratio-test matches from the first image to the second.
    pub matches: usize,
    /// Matches consistent with the best fundamental matrix. 0 below 8 matches (the 7-point
    /// solver fits any 7 exactly); from 8 on, at least the 7 of the sample that made the model,
    /// so unrelated pairs with many matches sit at a floor of 7–15 and true revisits above it.
    /// Ranking and sequence means compare pairs, so the floor shifts scores without reordering
    /// them much; a significance test would use the crate's `InlierGate`.
    pub inliers: usize,
}

/// Scores an image pair by its fundamental-matrix inliers.
///
/// A fundamental matrix, not a homography: a revisit seen from a slightly different path is a
/// general two-view geometry (corridor walls, floor and far end are not one plane); on the
/// corridor set, re-ranking the BoW order by homography inliers put the partner first for
/// 66 % of the queries against 77 % by F inliers (the experiment on branch `geo-verify`; ranking
/// by F inliers alone, ties to the lowest index, gives 82 %). Intrinsics are not needed, which
/// is the point: this is the check for image sets that come without calibration or depth.
#[derive(Debug, Clone, PartialEq)]
pub struct TwoViewVerifier {
    pub matching: MatchOptions,
    /// Keypoint noise σ (pixels); the inlier threshold is √3.84·σ on the point-to-epipolar-line
    /// distance (the 95 % quantile of χ² with one degree of freedom).
    pub sigma_px: f64,
    pub ransac: RansacOptions,
}

impl Default for TwoViewVerifier {
    /// Ratio 0.8, Hamming distance ≤ 64 (a quarter of the bits; between ORB-SLAM's 50 for BoW
    /// matching and 100 for projection), ORB-SLAM's rotation histogram; σ = 1 px; at most 2000
    /// RANSAC samples at 99 % confidence.
    fn default() -> Self {
        TwoViewVerifier {
            matching: MatchOptions { ratio: 0.8, max_distance: 64, check_orientation: true },
            sigma_px: 1.0,
            ransac: RansacOptions { max_iterations: 2000, ..RansacOptions::default() },
        }
    }
}

impl TwoViewVerifier {
    /// Matches `a` → `b` and counts the inliers of the best fundamental matrix.
    pub fn verify(&self, a: &ImageFeatures, b: &ImageFeatures) -> PairVerification {
        let angles = |f: &ImageFeatures| f.keypoints.iter().map(|k| k.angle).collect::<Vec<_>>();
        let (angles_a, angles_b) = (angles(a), angles(b));
        // Lengths were checked when the `ImageFeatures` were made, so these cannot fail.
        let (Ok(set_a), Ok(set_b)) = (
            DescriptorSet::with_angles(a.descriptors, &angles_a),
            DescriptorSet::with_angles(b.descriptors, &angles_b),
        ) else {
            return PairVerification::default();
        };
        let matches = match_brute_force(&set_a, &set_b, &self.matching);
        if matches.len() < 8 {
            return PairVerification { matches: matches.len(), inliers: 0 };
        }
        let pixel = |k: &Keypoint| Point2::new(f64::from(k.x), f64::from(k.y));
        let x1: Vec<Point2<f64>> =
            matches.iter().map(|m| pixel(&a.keypoints[m.query as usize])).collect();
        let x2: Vec<Point2<f64>> =
            matches.iter().map(|m| pixel(&b.keypoints[m.map as usize])).collect();
        let options =
            RansacOptions { threshold: 3.84f64.sqrt() * self.sigma_px, ..self.ransac.clone() };
        // One point per match in each view, so the lengths always agree.
        let Ok(estimator) = FundamentalEstimator::new(&x1, &x2) else {
            return PairVerification { matches: matches.len(), inliers: 0 };
        };
        let inliers = Ransac::new(options).run(&estimator).map_or(0, |outcome| outcome.num_inliers);
        PairVerification { matches: matches.len(), inliers }
    }
}

/// Verified inliers of every (query, reference) pair: row `q`, column `r`. Rows are split over
/// the machine's cores (each pair is independent, so the result does not depend on the split).
pub fn similarity_matrix(
    verifier: &TwoViewVerifier,
    queries: &[ImageFeatures],
    references: &[ImageFeatures],
) -> Similarity {
    let cols = references.len();
    let mut values = vec![0.0f32; queries.len() * cols];
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let rows_per_thread = queries.len().div_ceil(threads).max(1);
    if cols > 0 {
        std::thread::scope(|scope| {
            for (chunk, block) in values.chunks_mut(rows_per_thread * cols).enumerate() {
                let first = chunk * rows_per_thread;
                scope.spawn(move || {
                    for (i, row) in block.chunks_mut(cols).enumerate() {
                        let query = &queries[first + i];
                        for (value, reference) in row.iter_mut().zip(references) {
                            *value = verifier.verify(query, reference).inliers as f32;
                        }
                    }
                });
            }
        });
    }
    Similarity::from_counts(queries.len(), cols, values)
}

#[cfg(test)]
mod tests {
    use super::*;
    use lifemap_geometry::rng::SplitMix64;
    use nalgebra::{Rotation3, Vector3};

    fn random_descriptor(rng: &mut SplitMix64) -> Descriptor {
        let mut bytes = [0u8; 32];
        for chunk in bytes.chunks_mut(8) {
            chunk.copy_from_slice(&rng.next_u64().to_le_bytes());
        }
        Descriptor(bytes)
    }

    /// An image's keypoints and descriptors.
    type Image = (Vec<Keypoint>, Vec<Descriptor>);

    fn keypoint(x: f64, y: f64) -> Keypoint {
        Keypoint { x: x as f32, y: y as f32, octave: 0, angle: 0.0 }
    }

    /// `n` 3-D points seen by two cameras (0.5 m apart, 5° of yaw), each point with one
    /// descriptor shared by its two observations; plus `clutter` unmatched random features per
    /// image. Returns the two images' (keypoints, descriptors).
    fn two_views(n: usize, clutter: usize, seed: u64) -> (Image, Image) {
        let mut rng = SplitMix64::new(seed);
        let (f, c) = (500.0, (320.0, 240.0));
        let r = Rotation3::from_euler_angles(0.0, 5f64.to_radians(), 0.0);
        let t = Vector3::new(0.5, 0.0, 0.1);
        let (mut a, mut b) = ((Vec::new(), Vec::new()), (Vec::new(), Vec::new()));
        while a.0.len() < n {
            let p = Vector3::new(rng.range(-3.0, 3.0), rng.range(-2.0, 2.0), rng.range(4.0, 12.0));
            let q = r * p + t;
            let (u1, v1) = (f * p.x / p.z + c.0, f * p.y / p.z + c.1);
            let (u2, v2) = (f * q.x / q.z + c.0, f * q.y / q.z + c.1);
            let inside = |u: f64, v: f64| (0.0..640.0).contains(&u) && (0.0..480.0).contains(&v);
            if q.z <= 0.0 || !inside(u1, v1) || !inside(u2, v2) {
                continue;
            }
            let d = random_descriptor(&mut rng);
            a.0.push(keypoint(u1, v1));
            a.1.push(d);
            b.0.push(keypoint(u2, v2));
            b.1.push(d);
        }
        for image in [&mut a, &mut b] {
            for _ in 0..clutter {
                image.0.push(keypoint(rng.range(0.0, 640.0), rng.range(0.0, 480.0)));
                image.1.push(random_descriptor(&mut rng));
            }
        }
        (a, b)
    }

    #[test]
    fn a_rigid_pair_verifies_all_its_correspondences() {
        let (a, b) = two_views(120, 200, 1);
        let (fa, fb) =
            (ImageFeatures::new(&a.0, &a.1).unwrap(), ImageFeatures::new(&b.0, &b.1).unwrap());
        let v = TwoViewVerifier::default().verify(&fa, &fb);
        assert_eq!(v.matches, 120, "identical descriptors match, random ones do not");
        assert_eq!(v.inliers, 120);
    }

    #[test]
    fn matches_without_a_common_geometry_do_not_verify() {
        // Same descriptors, but the second image's keypoints are shuffled positions: every
        // match is a descriptor match with no two-view geometry behind it.
        let (a, mut b) = two_views(120, 0, 2);
        let mut rng = SplitMix64::new(9);
        for k in &mut b.0 {
            *k = keypoint(rng.range(0.0, 640.0), rng.range(0.0, 480.0));
        }
        let (fa, fb) =
            (ImageFeatures::new(&a.0, &a.1).unwrap(), ImageFeatures::new(&b.0, &b.1).unwrap());
        let v = TwoViewVerifier::default().verify(&fa, &fb);
        assert_eq!(v.matches, 120);
        // A fundamental matrix constrains one dimension only, so random points still fall
        // within √3.84 px of some epipolar lines; far fewer than the 120 of a real pair.
        assert!(v.inliers < 40, "{} inliers", v.inliers);
    }

    #[test]
    fn fewer_than_eight_matches_verify_nothing_and_mismatched_features_are_an_error() {
        let (a, b) = two_views(7, 0, 3);
        let (fa, fb) =
            (ImageFeatures::new(&a.0, &a.1).unwrap(), ImageFeatures::new(&b.0, &b.1).unwrap());
        assert_eq!(
            TwoViewVerifier::default().verify(&fa, &fb),
            PairVerification { matches: 7, inliers: 0 }
        );
        assert_eq!(
            ImageFeatures::new(&a.0, &a.1[..3]).unwrap_err(),
            LoopDetectionError::FeatureCountMismatch { keypoints: 7, descriptors: 3 }
        );
    }

    #[test]
    fn the_matrix_holds_every_pair_in_row_major_order() {
        let pairs: Vec<_> = (0..3).map(|s| two_views(40, 20, 10 + s)).collect();
        let queries: Vec<ImageFeatures> =
            pairs.iter().map(|(a, _)| ImageFeatures::new(&a.0, &a.1).unwrap()).collect();
        let refs: Vec<ImageFeatures> =
            pairs.iter().map(|(_, b)| ImageFeatures::new(&b.0, &b.1).unwrap()).collect();
        let verifier = TwoViewVerifier::default();
        let m = similarity_matrix(&verifier, &queries, &refs);
        assert_eq!((m.rows(), m.cols()), (3, 3));
        for (q, query) in queries.iter().enumerate() {
            for (r, reference) in refs.iter().enumerate() {
                let expected = verifier.verify(query, reference).inliers as f32;
                assert_eq!(m.get(q, r), expected, "({q}, {r})");
            }
            assert_eq!(m.get(q, q), 40.0, "each query's own partner verifies fully");
        }
        let empty = similarity_matrix(&verifier, &queries, &[]);
        assert_eq!((empty.rows(), empty.cols()), (3, 0));
    }
}
