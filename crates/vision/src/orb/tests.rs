//! Real-data tests on `shared/data` (located via `LIFEMAP_DATA`, else
//! `$CARGO_MANIFEST_DIR/../../../shared/data`, beside the checkout); they fail, not skip, when the data is missing.

use std::path::PathBuf;

use super::*;
use lifemap_geometry::features::Descriptor;

fn data_dir() -> PathBuf {
    let dir = std::env::var_os("LIFEMAP_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    assert!(dir.is_dir(), "shared data not found at {} (set LIFEMAP_DATA)", dir.display());
    dir
}

fn open(rel: &str) -> GrayImage {
    let p = data_dir().join(rel);
    GrayImage::open(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn extractor() -> OrbExtractor {
    OrbExtractor::new(OrbConfig::default()).unwrap()
}

const TUM_FRAME: &str = "tum_fr2_desk/rgb/1311868169.163498.png";

/// Nearest and second-nearest neighbour (index, distance) of `d` in `set`.
fn two_nearest(d: &Descriptor, set: &[Descriptor]) -> (usize, u32, u32) {
    let (mut bi, mut b1, mut b2) = (usize::MAX, u32::MAX, u32::MAX);
    for (i, e) in set.iter().enumerate() {
        let dist = d.distance(e);
        if dist < b1 {
            (b2, b1, bi) = (b1, dist, i);
        } else if dist < b2 {
            b2 = dist;
        }
    }
    (bi, b1, b2)
}

/// Brute-force Hamming matches `a[i] ↔ b[j]` that pass Lowe's ratio test (0.8) in both
/// directions and are mutual nearest neighbours.
fn mutual_ratio_matches(a: &[Descriptor], b: &[Descriptor]) -> Vec<(usize, usize, u32)> {
    let ratio_ok = |d1: u32, d2: u32| (d1 as f32) < 0.8 * d2 as f32;
    let back: Vec<(usize, u32, u32)> = b.iter().map(|d| two_nearest(d, a)).collect();
    a.iter()
        .enumerate()
        .filter_map(|(i, d)| {
            let (j, d1, d2) = two_nearest(d, b);
            let (i_back, e1, e2) = *back.get(j)?;
            (i_back == i && ratio_ok(d1, d2) && ratio_ok(e1, e2)).then_some((i, j, d1))
        })
        .collect()
}

#[test]
fn decodes_png_and_jpeg_and_rejects_depth_maps() {
    let png = open(TUM_FRAME);
    assert_eq!((png.width(), png.height()), (640, 480));
    let jpg = open("7scenes_stairs/seq-01/frame-000000.color.jpg");
    assert_eq!((jpg.width(), jpg.height()), (640, 480));
    let small = open("vpr_corridor/query/0000000.jpg");
    assert_eq!((small.width(), small.height()), (160, 120));
    // Real images are not constant.
    for img in [&png, &jpg] {
        let (lo, hi) = img.data().iter().fold((255u8, 0u8), |(l, h), &p| (l.min(p), h.max(p)));
        assert!(hi - lo > 100, "suspicious dynamic range {lo}..{hi}");
    }
    let depth =
        GrayImage::open(data_dir().join("tum_fr2_desk/slambook2_ch7_rgbd_pair/1_depth.png"));
    assert!(matches!(depth, Err(OrbError::NotEightBit { bits: 16, .. })), "{depth:?}");
    assert!(matches!(GrayImage::open(data_dir().join("no/such.png")), Err(OrbError::Io { .. })));
}

#[test]
fn about_1000_features_in_bounds_on_a_tum_frame() {
    let img = open(TUM_FRAME);
    let ex = extractor();
    let f = ex.extract(&img);
    assert_eq!(f.keypoints.len(), f.descriptors.len());
    assert!((950..=1000).contains(&f.len()), "{} features", f.len());
    let mut per_level = [0usize; 8];
    for k in &f.keypoints {
        assert!(k.x >= 0.0 && k.y >= 0.0 && k.x <= 639.0 && k.y <= 479.0, "{k:?}");
        // Detection margin at level 0 is EDGE_THRESHOLD pixels.
        assert!(
            k.x >= EDGE_THRESHOLD as f32 - 0.5 && k.x <= (640 - EDGE_THRESHOLD) as f32,
            "{k:?}"
        );
        assert!((0.0..360.0).contains(&k.angle), "{k:?}");
        per_level[usize::from(k.octave)] += 1;
    }
    for (l, (&got, &budget)) in per_level.iter().zip(ex.features_per_level()).enumerate() {
        assert!(got <= budget && got * 10 >= budget * 9, "level {l}: {got} of {budget}");
    }
    // Levels come out in order, as in ORB-SLAM.
    assert!(f.keypoints.windows(2).all(|w| w[0].octave <= w[1].octave));
    // Descriptors are informative: not constant, bits roughly balanced.
    let ones: u32 =
        f.descriptors.iter().map(|d| d.words().iter().map(|w| w.count_ones()).sum::<u32>()).sum();
    let frac = f64::from(ones) / (256.0 * f.len() as f64);
    assert!((0.35..0.65).contains(&frac), "bit balance {frac}");
    // Spatially spread: every quarter of the image holds ≥ 10 % of the features.
    for (qx, qy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
        let n = f
            .keypoints
            .iter()
            .filter(|k| (k.x >= 320.0) as i32 == qx && (k.y >= 240.0) as i32 == qy)
            .count();
        assert!(n * 10 >= f.len(), "quadrant ({qx},{qy}) has {n}");
    }
}

#[test]
fn descriptors_are_invariant_to_a_90_degree_rotation() {
    let img = open(TUM_FRAME);
    let rot = img.rotated_90_cw();
    let ex = extractor();
    let (fa, fb) = (ex.extract(&img), ex.extract(&rot));
    let h = img.height() as f32;
    let mut found = 0;
    let mut dists = Vec::new();
    for (ka, da) in fa.keypoints.iter().zip(&fa.descriptors) {
        // (x, y) -> (H − 1 − y, x); the pyramid is exactly rotation-equivariant.
        let (ex_x, ex_y) = (h - 1.0 - ka.y, ka.x);
        let hit = fb.keypoints.iter().zip(&fb.descriptors).find(|(kb, _)| {
            kb.octave == ka.octave && (kb.x - ex_x).abs() < 0.01 && (kb.y - ex_y).abs() < 0.01
        });
        if let Some((kb, db)) = hit {
            found += 1;
            let dang = (kb.angle - ka.angle - 90.0).rem_euclid(360.0);
            assert!(dang.min(360.0 - dang) < 0.5, "angle {} vs {}", ka.angle, kb.angle);
            dists.push(da.distance(db));
        }
    }
    // The quadtree cells differ between the two orientations, so only most keypoints recur.
    assert!(found * 2 >= fa.len(), "only {found} of {} keypoints recur", fa.len());
    dists.sort_unstable();
    let median = dists[dists.len() / 2];
    let p90 = dists[dists.len() * 9 / 10];
    eprintln!(
        "rotation: {found} common keypoints, Hamming median {median}, p90 {p90}, max {:?}",
        dists.last()
    );
    assert!(median <= 8 && p90 <= 25, "median {median}, p90 {p90}");
    // And they would be matched: most common keypoints are each other's nearest neighbour.
    let matches = mutual_ratio_matches(&fa.descriptors, &fb.descriptors);
    assert!(
        matches.len() * 2 >= found,
        "{} mutual matches for {found} common keypoints",
        matches.len()
    );
}

/// Mutual nearest neighbours within ORB-SLAM's `TH_LOW` = 50 bits.
fn mutual_close_matches(a: &[Descriptor], b: &[Descriptor]) -> usize {
    let back: Vec<usize> = b.iter().map(|d| two_nearest(d, a).0).collect();
    a.iter()
        .enumerate()
        .filter(|&(i, d)| {
            let (j, d1, _) = two_nearest(d, b);
            d1 <= 50 && back.get(j) == Some(&i)
        })
        .count()
}

// Reference numbers for the tests below, OpenCV 5.1 `cv::ORB` (1000 features) with the same
// matching: ch7 pair 190 mutual-ratio / 357 mutual-≤50; loop 1↔10 59 / 176, 1↔3 1 / 44.
// This extractor (quadtree): 123 / 222, 49 / 150, 6 / 55; with `Distribution::Strongest`
// 189 / 328, 56 / 170, 3 / 46. The quadtree spends features on weak texture for spatial
// coverage, which costs brute-force matches (ORB-SLAM's trade-off).

#[test]
fn consecutive_rgbd_frames_match_by_the_hundreds() {
    let ex = extractor();
    let a = ex.extract(&open("tum_fr2_desk/slambook2_ch7_rgbd_pair/1.png"));
    let b = ex.extract(&open("tum_fr2_desk/slambook2_ch7_rgbd_pair/2.png"));
    let m = mutual_ratio_matches(&a.descriptors, &b.descriptors);
    let close = mutual_close_matches(&a.descriptors, &b.descriptors);
    eprintln!("ch7 pair: {} mutual ratio matches, {close} mutual ≤ 50", m.len());
    assert!(m.len() >= 100 && close >= 200, "{} ratio / {close} close matches", m.len());
    // Motion between the frames is small (4° / 14 cm, see README): ratio-test matches move
    // consistently little, which random matches (median ≈ 250 px in a 640×480 image) do not.
    let mut shifts: Vec<f32> = m
        .iter()
        .map(|&(i, j, _)| {
            (a.keypoints[i].x - b.keypoints[j].x).hypot(a.keypoints[i].y - b.keypoints[j].y)
        })
        .collect();
    shifts.sort_by(f32::total_cmp);
    let median = shifts[shifts.len() / 2];
    eprintln!("ch7 pair: median shift {median} px");
    assert!(median < 60.0, "median image shift {median} px");
}

#[test]
fn loop_closure_pair_matches_far_better_than_unrelated_views() {
    let ex = extractor();
    let dir = "tum_fr2_desk/slambook2_ch11_loop";
    let f = |n: u32| ex.extract(&open(&format!("{dir}/{n}.png")));
    let (one, ten) = (f(1), f(10));
    let loop_matches = mutual_ratio_matches(&one.descriptors, &ten.descriptors).len();
    for other in [3, 7] {
        let unrelated = mutual_ratio_matches(&one.descriptors, &f(other).descriptors).len();
        eprintln!("1↔10: {loop_matches}, 1↔{other}: {unrelated}");
        assert!(
            loop_matches >= 30 && loop_matches >= 4 * unrelated,
            "1↔10 {loop_matches} vs 1↔{other} {unrelated}"
        );
    }
}

#[test]
fn dataset_helper_lists_intensity_images_only() {
    let dir = data_dir().join("tum_fr2_desk");
    let imgs = dataset_images(&dir).unwrap();
    // 20 rgb + 10 loop + 2 ch7 colour images; the two ch7 depth maps are excluded.
    assert_eq!(imgs.len(), 32, "{imgs:?}");
    let ex = OrbExtractor::new(OrbConfig { n_features: 100, ..OrbConfig::default() }).unwrap();
    let ch7 = descriptors_of_dataset(&ex, &[dir.join("slambook2_ch7_rgbd_pair")], 2).unwrap();
    assert_eq!(ch7.len(), 2);
    assert!(ch7.iter().all(|(_, f)| (90..=100).contains(&f.len())));
}

#[test]
fn resized_images_keep_constants_and_ramps() {
    let flat = GrayImage::filled(40, 30, 93);
    let up = flat.resized(80, 60).expect("non-zero size");
    assert_eq!((up.width(), up.height()), (80, 60));
    assert!(up.data().iter().all(|&v| v == 93));
    // A horizontal ramp stays a non-decreasing ramp over the same range.
    let ramp = GrayImage::from_raw(8, 2, (0..16).map(|i| (i % 8) as u8 * 30).collect()).unwrap();
    let up = ramp.resized(16, 4).expect("non-zero size");
    for y in 0..4 {
        let row = up.row(y);
        assert!(row.windows(2).all(|w| w[0] <= w[1]), "{row:?}");
        assert_eq!((row[0], row[15]), (0, 210));
    }
    assert!(flat.resized(0, 10).is_none());
    assert!(GrayImage::filled(0, 10, 0).resized(4, 4).is_none());
}
