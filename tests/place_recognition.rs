//! Place recognition on real revisit images: ORB features (`lifemap::orb`) → a vocabulary tree
//! (`lifemap::vocab`) → the keyframe database (`lifemap::retrieval::InvertedIndex`).
//!
//! Vocabulary: like ORB-SLAM's generic `ORBvoc.txt` (trained on Bovisa, used everywhere), the
//! vocabulary is trained on images that are NOT in the evaluated set — the TUM fr1/fr2/fr3
//! frames, slambook2 ch5 and ICL-NUIM living room (left out when ICL itself is evaluated;
//! 34 images, 32 385 descriptors; k = 10 with L = 5 for the 640×480 sets and L = 4 for the 160×120 corridor, see the functions below; a
//! 10⁶-word tree on a few dozen images would give most words a single training descriptor).
//! The fr2/desk `rgb/` frames show the ch11 desk from the side of `1.png`/`10.png`, but none
//! of them is an evaluated image. The slambook2 ch7 pair is excluded because its `1.png` is
//! byte-identical to the evaluated ch11 `1.png`; 7-Scenes is excluded because it is evaluated.
//!
//! Evaluated sets (see `shared/data/*/README.md`):
//! - slambook2 ch11 loop set (fr2/desk): `1.png` ↔ `10.png` is the loop-closure pair; each must
//!   rank the other first among the nine other frames.
//! - Corridor (Milford 2013, 160×120): database = the 111 reference frames, queries = the 111
//!   query frames; a query is correct at rank 1 when the top reference lies in its ground-truth
//!   list (`ground_truth.csv`: query i ↔ ref i−2 … i+2). BoW recall is reported with floors;
//!   every query ranks a partner first with `lifemap::loop_detection` (verified pairs, then
//!   sequences), asserted.
//! - ICL-NUIM living room (5 frames; excluded from the vocabulary for its own test): each
//!   frame's best non-adjacent frame overlaps it by the ground-truth depth, and 5 ranks 1 first.
//! - 7-Scenes stairs: cross-session revisits seq-01 ↔ seq-03, seq-02 ↔ seq-04 (reported only,
//!   see the test; self-retrieval is asserted). Its README: "Use it for depth/pose-level tests,
//!   not feature tests".
//!
//! The data must be present (`LIFEMAP_DATA` or `../shared/data`); a missing file fails the test.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

use lifemap::features::Descriptor;
use lifemap::loop_detection::{
    ImageFeatures, SequenceMatcher, SequenceParams, Similarity, TwoViewVerifier, similarity_matrix,
};
use lifemap::orb::{Features, GrayImage, OrbConfig, OrbExtractor};
use lifemap::retrieval::{InvertedIndex, KeyframeId, MinScore, QueryParams, QueryScratch, Scoring};
use lifemap::vocab::{BowVector, TrainParams, Vocabulary, train};

fn data_dir() -> PathBuf {
    let dir = std::env::var_os("LIFEMAP_DATA").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data"),
        PathBuf::from,
    );
    assert!(
        dir.join("SOURCES.md").is_file(),
        "shared data not found at {} (set LIFEMAP_DATA)",
        dir.display()
    );
    dir
}

/// Image files of `dir` (relative to the data directory) whose name ends with `suffix`, sorted.
fn images(dir: &str, suffix: &str) -> Vec<PathBuf> {
    let full = data_dir().join(dir);
    let mut out: Vec<PathBuf> = std::fs::read_dir(&full)
        .unwrap_or_else(|e| panic!("reading {}: {e}", full.display()))
        .map(|entry| entry.expect("directory entry").path())
        .filter(|p| p.to_string_lossy().ends_with(suffix))
        .collect();
    out.sort();
    assert!(!out.is_empty(), "no {suffix} images in {}", full.display());
    out
}

/// ORB features of each image, upsampled by an integer `factor` first (1 = as stored), on 2
/// threads.
fn features_of(paths: &[PathBuf], config: &OrbConfig, factor: usize) -> Vec<Features> {
    let extractor = OrbExtractor::new(config.clone()).expect("valid ORB config");
    let mut out: Vec<Features> = vec![Features::default(); paths.len()];
    let chunk = paths.len().div_ceil(2).max(1);
    std::thread::scope(|scope| {
        for (slots, inputs) in out.chunks_mut(chunk).zip(paths.chunks(chunk)) {
            let extractor = &extractor;
            scope.spawn(move || {
                for (slot, path) in slots.iter_mut().zip(inputs) {
                    let image = GrayImage::open(path)
                        .unwrap_or_else(|e| panic!("decoding {}: {e}", path.display()));
                    let image = if factor > 1 {
                        image
                            .resized(image.width() * factor, image.height() * factor)
                            .expect("non-empty image")
                    } else {
                        image
                    };
                    *slot = extractor.extract(&image);
                }
            });
        }
    });
    out
}

/// ORB descriptors of each image (default ORB-SLAM configuration, 1000 features), on 2 threads.
fn descriptors_of(paths: &[PathBuf]) -> Vec<Vec<Descriptor>> {
    features_of(paths, &OrbConfig::default(), 1).into_iter().map(|f| f.descriptors).collect()
}

/// The images the generic vocabulary is trained on (none of them is evaluated here).
fn training_images() -> Vec<PathBuf> {
    lifemap::generic_vocabulary::training_images(&data_dir()).expect("training images")
}

/// ORB descriptors of the training images, extracted once per test binary.
fn training_descriptors() -> &'static [Vec<Descriptor>] {
    static DESCRIPTORS: OnceLock<Vec<Vec<Descriptor>>> = OnceLock::new();
    DESCRIPTORS.get_or_init(|| {
        let started = Instant::now();
        let documents = descriptors_of(&training_images());
        println!(
            "training set: {} images, {} descriptors (ORB {:.2} s)",
            documents.len(),
            documents.iter().map(Vec::len).sum::<usize>(),
            started.elapsed().as_secs_f64()
        );
        documents
    })
}

/// k = 10 with `depth` levels (seed 0).
fn vocabulary_params(depth: u32) -> TrainParams {
    TrainParams { branching: 10, depth, ..TrainParams::default() }
}

fn train_generic(depth: u32) -> Vocabulary {
    let started = Instant::now();
    let vocabulary =
        train(training_descriptors(), &vocabulary_params(depth)).expect("training succeeds");
    println!(
        "generic vocabulary k10 L{depth}: {} words (train {:.2} s)",
        vocabulary.num_words(),
        started.elapsed().as_secs_f64()
    );
    vocabulary
}

/// Generic k = 10, L = 5 vocabulary (≈ 29 k words on ≈ 32 k descriptors): fine words, for the
/// 640×480 ch11 and 7-Scenes frames (1000 features each).
fn generic_vocabulary_l5() -> &'static Vocabulary {
    static VOCABULARY: OnceLock<Vocabulary> = OnceLock::new();
    VOCABULARY.get_or_init(|| train_generic(5))
}

/// The shipped generic vocabulary (k = 10, L = 4, ≈ 9.5 k words, trained on this training
/// set): coarser words, for the 160×120 corridor frames (~320 features each), where L = 5 words
/// are too specific to repeat across traversals (measured: recall@1 27.0 % at L = 5, 30.6 % at
/// L = 4).
fn generic_vocabulary_l4() -> &'static Vocabulary {
    static VOCABULARY: OnceLock<std::sync::Arc<Vocabulary>> = OnceLock::new();
    VOCABULARY.get_or_init(lifemap::generic_vocabulary::shipped)
}

/// The keyframe database over `bows`, keyed by position.
fn database(bows: &[BowVector]) -> InvertedIndex {
    InvertedIndex::rebuild(
        Scoring::L1,
        bows.iter().enumerate().map(|(i, b)| (KeyframeId(i as i64), b)),
    )
    .expect("unique ids")
}

/// All database keyframes by descending score (every keyframe, no minimum score).
fn ranking(
    index: &InvertedIndex,
    query: &BowVector,
    scratch: &mut QueryScratch,
) -> Vec<(usize, f32)> {
    let params = QueryParams { top_k: index.len(), min_score: MinScore::None };
    index
        .query(query, &params, scratch)
        .candidates
        .iter()
        .map(|c| (c.keyframe.0 as usize, c.score))
        .collect()
}

/// The best-ranked keyframe that `allowed` admits.
fn best_allowed(ranked: &[(usize, f32)], allowed: impl Fn(usize) -> bool) -> Option<(usize, f32)> {
    ranked.iter().copied().find(|(id, _)| allowed(*id))
}

fn ch11_paths() -> Vec<PathBuf> {
    let dir = data_dir().join("tum_fr2_desk/slambook2_ch11_loop");
    (1..=10).map(|i| dir.join(format!("{i}.png"))).collect()
}

/// Runs the ch11 check with a vocabulary; returns (best other frame, score, runner-up score) for
/// every frame (index 0 = `1.png`).
fn ch11_best_others(
    vocabulary: &Vocabulary,
    descriptors: &[Vec<Descriptor>],
) -> Vec<(usize, f32, f32)> {
    let bows: Vec<BowVector> = descriptors.iter().map(|d| vocabulary.transform(d)).collect();
    let index = database(&bows);
    let mut scratch = QueryScratch::default();
    bows.iter()
        .enumerate()
        .map(|(q, bow)| {
            let ranked = ranking(&index, bow, &mut scratch);
            let others: Vec<(usize, f32)> = ranked.into_iter().filter(|(id, _)| *id != q).collect();
            let (best, score) = others.first().copied().unwrap_or((usize::MAX, 0.0));
            let second = others.get(1).map_or(0.0, |o| o.1);
            (best, score, second)
        })
        .collect()
}

/// The requirement: the loop-closure pair 1.png ↔ 10.png ranks its partner first among
/// the nine other frames, in both directions, with a vocabulary that has never seen the scene's
/// frames (measured scores: 0.093 for the pair vs 0.069 / 0.076 for the runners-up).
#[test]
fn ch11_loop_pair_ranks_first_with_generic_vocabulary() {
    let vocabulary = generic_vocabulary_l5();
    let descriptors = descriptors_of(&ch11_paths());
    let best = ch11_best_others(vocabulary, &descriptors);
    for (q, (b, s, s2)) in best.iter().enumerate() {
        println!("ch11 {}.png → {}.png  score {s:.4} (next {s2:.4})", q + 1, b + 1);
    }
    assert_eq!(best[0].0, 9, "1.png must retrieve 10.png first: {best:?}");
    assert_eq!(best[9].0, 0, "10.png must retrieve 1.png first: {best:?}");
}

fn corridor_ground_truth() -> Vec<Vec<usize>> {
    let path = data_dir().join("vpr_corridor/ground_truth.csv");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let mut truth = Vec::new();
    for line in text.lines().filter(|l| !l.starts_with('#') && !l.trim().is_empty()) {
        let (query, refs) = line.split_once(',').unwrap_or_else(|| panic!("bad line {line:?}"));
        let query: usize = query.trim().parse().unwrap_or_else(|e| panic!("{line:?}: {e}"));
        assert_eq!(query, truth.len(), "ground truth rows in query order");
        truth.push(
            refs.split(';')
                .map(|r| r.trim().parse().unwrap_or_else(|e| panic!("{line:?}: {e}")))
                .collect(),
        );
    }
    truth
}

/// Recall@1 and @5 of the corridor queries against the reference traversal.
fn corridor_recall(
    vocabulary: &Vocabulary,
    refs: &[Vec<Descriptor>],
    queries: &[Vec<Descriptor>],
) -> (f64, f64) {
    let truth = corridor_ground_truth();
    assert_eq!(truth.len(), queries.len());
    let bows: Vec<BowVector> = refs.iter().map(|d| vocabulary.transform(d)).collect();
    let index = database(&bows);
    let mut scratch = QueryScratch::default();
    let (mut at1, mut at5) = (0, 0);
    for (q, descriptors) in queries.iter().enumerate() {
        let ranked = ranking(&index, &vocabulary.transform(descriptors), &mut scratch);
        let hit = |r: &(usize, f32)| truth[q].contains(&r.0);
        at1 += usize::from(ranked.first().is_some_and(hit));
        at5 += usize::from(ranked.iter().take(5).any(hit));
    }
    (at1 as f64 / queries.len() as f64, at5 as f64 / queries.len() as f64)
}

#[test]
fn corridor_recall_with_generic_vocabulary() {
    let vocabulary = generic_vocabulary_l4();
    let refs = descriptors_of(&images("vpr_corridor/ref", ".jpg"));
    let queries = descriptors_of(&images("vpr_corridor/query", ".jpg"));
    println!(
        "corridor: {} refs, {} queries, {:.0} descriptors per image",
        refs.len(),
        queries.len(),
        refs.iter().chain(&queries).map(Vec::len).sum::<usize>() as f64
            / (refs.len() + queries.len()) as f64
    );
    let (at1, at5) = corridor_recall(vocabulary, &refs, &queries);
    println!(
        "corridor generic vocabulary: recall@1 {:.1}%, recall@5 {:.1}%",
        100.0 * at1,
        100.0 * at5
    );

    let mut on_set: Vec<&[Descriptor]> = refs.iter().map(Vec::as_slice).collect();
    on_set.extend(queries.iter().map(Vec::as_slice));
    let own = train(&on_set, &vocabulary_params(4)).expect("training succeeds");
    let (own1, own5) = corridor_recall(&own, &refs, &queries);
    println!(
        "corridor vocabulary trained on the evaluated set ({} words): recall@1 {:.1}%, recall@5 {:.1}%",
        own.num_words(),
        100.0 * own1,
        100.0 * own5
    );
    // Deterministic pipeline (seeded, thread-count-independent training); floors a little
    // under the measured 30.6 % / 74.8 % (generic) and 52.3 % (trained on the evaluated set).
    // Chance at rank 1 is ≈ 4.5 %; a 32×24 thumbnail nearest neighbour gets 27.0 % (README).
    assert!(at1 >= 0.28, "generic recall@1 {at1}");
    assert!(at5 >= 0.70, "generic recall@5 {at5}");
    assert!(own1 >= 0.48, "on-set recall@1 {own1}");
}

/// Queries whose top reference, by sequences of `length` frames over `similarity`, is a partner.
fn sequence_rank1_hits(similarity: &Similarity, length: usize, truth: &[Vec<usize>]) -> usize {
    let params =
        SequenceParams { length, min_overlap: length.div_ceil(2), ..SequenceParams::default() };
    let matcher = SequenceMatcher::new(params).expect("valid parameters");
    (0..truth.len())
        .filter(|&query| {
            matcher.rank(similarity, query).first().is_some_and(|top| truth[query].contains(&top.0))
        })
        .count()
}

/// The revisit criterion on the corridor, met by loop detection over image sequences
/// (`lifemap::loop_detection`): every pair of frames is verified by fundamental-matrix inliers,
/// then each query ranks the references by the mean inliers along a 21-frame diagonal
/// (SeqSLAM). Single images cannot do it: BoW ranks the partner first for 30.6 % of the
/// queries (above) and verified inliers for 82.0 % (91 of 111), the misses ±3–6 frames from the
/// truth, where the next frames down the corridor look the same.
///
/// Features for the geometric stage: the 160×120 frames upsampled ×2 with FAST thresholds
/// 10 / 5 (~920 features per image instead of ~320; ORB's FAST ring and 31-pixel patches are
/// sized for VGA), σ = 2 px in the upsampled frame (1 px at the original resolution). Measured
/// with default features: 58.6 % single-frame, and sequences need 31 frames for 100 %.
#[test]
fn corridor_sequences_of_verified_pairs_rank_every_partner_first() {
    let config = OrbConfig { fast_threshold: 10, fast_min_threshold: 5, ..OrbConfig::default() };
    let refs = features_of(&images("vpr_corridor/ref", ".jpg"), &config, 2);
    let queries = features_of(&images("vpr_corridor/query", ".jpg"), &config, 2);
    let truth = corridor_ground_truth();
    assert_eq!((refs.len(), queries.len(), truth.len()), (111, 111, 111));
    let started = Instant::now();
    let verifier = TwoViewVerifier { sigma_px: 2.0, ..TwoViewVerifier::default() };
    let r: Vec<ImageFeatures> = refs.iter().map(ImageFeatures::from).collect();
    let q: Vec<ImageFeatures> = queries.iter().map(ImageFeatures::from).collect();
    let similarity = similarity_matrix(&verifier, &q, &r);
    println!(
        "corridor: {:.0} features per image, {} pairs verified in {:.1} s",
        refs.iter().chain(&queries).map(Features::len).sum::<usize>() as f64 / 222.0,
        111 * 111,
        started.elapsed().as_secs_f64()
    );

    let single_frame = (0..111)
        .filter(|&query| {
            let row = similarity.row(query);
            let best = (0..row.len()).fold(0, |b, i| if row[i] > row[b] { i } else { b });
            truth[query].contains(&best)
        })
        .count();
    println!("corridor single-frame verified inliers: rank-1 {single_frame}/111");
    let mut by_length = Vec::new();
    for length in [1, 5, 9, 13, 17, 21, 25] {
        let hits = sequence_rank1_hits(&similarity, length, &truth);
        println!("corridor sequence of {length:>2} frames: rank-1 {hits}/111");
        by_length.push((length, hits));
    }
    // Measured 91, 91, 101, 109, then 111 from 17 frames on; the default (21) is asserted
    // below with its misses listed, the lengths around it here.
    for (length, hits) in by_length.iter().filter(|(l, _)| *l >= 17) {
        assert_eq!(*hits, 111, "sequences of {length} frames");
    }

    // The same sequence search over BoW scores alone (generic vocabulary, default features).
    let vocabulary = generic_vocabulary_l4();
    let bow_refs: Vec<BowVector> = descriptors_of(&images("vpr_corridor/ref", ".jpg"))
        .iter()
        .map(|d| vocabulary.transform(d))
        .collect();
    let index = database(&bow_refs);
    let mut scratch = QueryScratch::default();
    let mut bow_scores = vec![0.0f32; 111 * 111];
    for (query, d) in descriptors_of(&images("vpr_corridor/query", ".jpg")).iter().enumerate() {
        for (r, score) in ranking(&index, &vocabulary.transform(d), &mut scratch) {
            bow_scores[query * 111 + r] = score;
        }
    }
    let bow_similarity = Similarity::from_values(111, 111, bow_scores).expect("111 × 111");
    for length in [1, 9, 17, 21, 31] {
        let hits = sequence_rank1_hits(&bow_similarity, length, &truth);
        println!("corridor sequence of {length:>2} frames of BoW scores: rank-1 {hits}/111");
    }

    let matcher = SequenceMatcher::new(SequenceParams::default()).expect("valid defaults");
    let mut misses = Vec::new();
    let mut closest = f32::INFINITY;
    for (query, partners) in truth.iter().enumerate() {
        let ranked = matcher.rank(&similarity, query);
        if !partners.contains(&ranked[0].0) {
            misses.push((query, ranked[0].0));
        }
        let best_of = |want: bool| {
            ranked.iter().find(|(r, _)| partners.contains(r) == want).map_or(0.0, |x| x.1)
        };
        closest = closest.min(best_of(true) / best_of(false));
    }
    println!("corridor, 21 frames: smallest best-partner / best-other score ratio {closest:.3}");
    assert!(misses.is_empty(), "queries whose top reference is not a partner: {misses:?}");
    // Measured 91 of 111 (82.0 %); deterministic (seeded RANSAC, rows split by thread only).
    assert!(single_frame >= 86, "single-frame rank-1 {single_frame}/111");
}

/// Vocabulary trained on the generic set minus the ICL-NUIM frames, for evaluating them.
fn generic_vocabulary_l5_without_icl() -> Vocabulary {
    let documents: Vec<&[Descriptor]> = training_images()
        .iter()
        .zip(training_descriptors())
        .filter(|(path, _)| !path.to_string_lossy().contains("icl_nuim"))
        .map(|(_, d)| d.as_slice())
        .collect();
    assert_eq!(documents.len(), training_descriptors().len() - 5);
    train(&documents, &vocabulary_params(5)).expect("training succeeds")
}

/// ICL-NUIM living room (README: 1 and 5 both see the lamp/plant corner; 1-2 and 4-5
/// overlap). Each frame's best non-adjacent frame (|i − j| > 1) by BoW score must really
/// overlap it, and 5 must rank 1 first. Frame 1 is the room's wide view: by the ground-truth
/// depth (lift, move by the GT poses, compare depths within 3 %) 23 % of its pixels are seen
/// in 3, 29 % in 4 and 27 % in 5 (and 42 %, 91 %, 91 % of theirs in 1), so all three are its
/// revisits; it ranks 3 first (the shared painting and sofa: 85 matches, 59 F inliers, where
/// the lamp and plant of 5 give 7 matches — the README's own ORB check found 6–38 matches on
/// these low-texture pairs).
#[test]
fn icl_living_room_frames_rank_an_overlapping_frame_first() {
    let vocabulary = generic_vocabulary_l5_without_icl();
    let dir = data_dir().join("icl_nuim_living_room_slambook2/color");
    let paths: Vec<PathBuf> = (1..=5).map(|i| dir.join(format!("{i}.png"))).collect();
    let descriptors = descriptors_of(&paths);
    let bows: Vec<BowVector> = descriptors.iter().map(|d| vocabulary.transform(d)).collect();
    let index = database(&bows);
    let mut scratch = QueryScratch::default();
    // Frame pairs (1-based, unordered) with ground-truth overlap ≥ 20 % one way or the other.
    let overlapping = [(1, 2), (1, 3), (1, 4), (1, 5), (2, 4), (2, 5), (4, 5)];
    let overlaps = |a: usize, b: usize| overlapping.contains(&(a.min(b), a.max(b)));
    let mut best = Vec::new();
    for (q, bow) in bows.iter().enumerate() {
        let ranked = ranking(&index, bow, &mut scratch);
        let (top, score) =
            best_allowed(&ranked, |r| r.abs_diff(q) > 1).expect("a non-adjacent frame");
        println!("ICL {}.png → {}.png (score {score:.3})", q + 1, top + 1);
        assert!(overlaps(q + 1, top + 1), "{}.png ranks {}.png first", q + 1, top + 1);
        best.push(top + 1);
    }
    // Every non-adjacent frame of 1, 2 and 4 overlaps them, so for those three the overlap
    // test above cannot fail; the measured answers are asserted too (the pipeline is
    // deterministic): 3 and 5 are the frames the test actually discriminates.
    assert_eq!(best, [3, 5, 1, 1, 1], "best non-adjacent frame of 1.png … 5.png");
}

#[test]
fn seven_scenes_cross_session_revisits() {
    let vocabulary = generic_vocabulary_l5();
    let dir = data_dir().join("7scenes_stairs");
    let mut paths = Vec::new();
    let mut session = Vec::new();
    for seq in 1..=4 {
        for frame in 0..3 {
            paths.push(dir.join(format!("seq-0{seq}/frame-00000{frame}.color.jpg")));
            session.push(seq);
        }
    }
    let descriptors = descriptors_of(&paths);
    let bows: Vec<BowVector> = descriptors.iter().map(|d| vocabulary.transform(d)).collect();
    let index = database(&bows);
    let mut scratch = QueryScratch::default();
    let partner = |s: usize| match s {
        1 => 3,
        3 => 1,
        2 => 4,
        _ => 2,
    };
    let (mut hits, mut within) = (0, 0);
    for (q, bow) in bows.iter().enumerate() {
        let ranked = ranking(&index, bow, &mut scratch);
        // Pipeline sanity: a frame retrieves itself (score ≈ 1) from ~900–1000 features.
        assert!(descriptors[q].len() >= 800, "frame {q}: {} features", descriptors[q].len());
        assert_eq!(ranked.first().map(|r| r.0), Some(q), "frame {q}: {ranked:?}");
        assert!(ranked[0].1 > 0.99, "frame {q}: self score {}", ranked[0].1);
        let nearest = best_allowed(&ranked, |id| id != q).map(|(id, _)| session[id]);
        within += usize::from(nearest == Some(session[q]));
        let best = best_allowed(&ranked, |id| session[id] != session[q]);
        let ok = best.is_some_and(|(id, _)| session[id] == partner(session[q]));
        hits += usize::from(ok);
        println!(
            "7-Scenes seq-0{} f{} ({} features) → {:?}",
            session[q],
            q % 3,
            descriptors[q].len(),
            best.map(|(id, s)| (format!("seq-0{} f{}", session[id], id % 3), s))
        );
    }
    // Not asserted: even the nearly identical frames 0–2 of one session score only ≈ 0.15 and
    // are not always each other's nearest (measured 10/12), and cross-session revisits are at
    // chance level (1/3 of the other-session frames
    // belong to the partner session; measured 5–6 of 12). The README explains why: the
    // re-compressed 2.5 KB JPEGs defeat local features (ORB/SIFT + PnP gets 0–8 inliers too).
    println!("7-Scenes within-session nearest other frame = same session: {within}/12");
    println!("7-Scenes cross-session top-1 = partner session: {hits}/12 (chance 4/12)");
}
