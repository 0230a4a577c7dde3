//! Vocabulary training: hierarchical k-medians in Hamming space (DBoW2's `create`).
//!
//! Per node: k-means++-style seeding (DBoW2's variant: the next seed is drawn with probability
//! proportional to its Hamming distance D(x) to the nearest seed, not D²), then alternate
//! nearest-centroid assignment and bitwise-majority centroids until no assignment changes (or
//! `max_iterations`). Children are created for the clusters, and every child holding more than
//! one descriptor is split again until depth L. Nodes are numbered exactly as DBoW2 numbers them
//! (a node's children consecutively, then each child's subtree in order), so word ids and the
//! text format match DBoW2's.
//!
//! Differences from DBoW2, all deliberate:
//! - Deterministic: each node draws from its own SplitMix64 stream derived from the seed and its
//!   path, so the result does not depend on thread scheduling.
//! - Clusters that become empty during the iterations keep their previous centroid and, if still
//!   empty at the end, get no child node (DBoW2 would compute the mean of an empty set).
//! - A cap on iterations (DBoW2 has none) guards against assignment cycles.
//! - Speed: descriptors are physically partitioned per cluster (each subtree works on a
//!   contiguous slice), majority uses bit-sliced counters, the root's assignment step runs on
//!   all threads and the root's subtrees are spread over the threads (largest first).
//!
//! idf weights: idf_i = ln(N / n_i) with N the number of training documents and n_i the number
//! of documents in which some descriptor is *transformed* to word i (as DBoW2 computes them);
//! n_i = 0 gives weight 0.

use std::ops::Range;

use thiserror::Error;

use super::majority::MajorityAccumulator;
use super::tree::{DbowScoring, DbowWeighting, RawNode, TreeError, Vocabulary, hamming};
use lifemap_geometry::features::Descriptor;
use lifemap_geometry::rng::SplitMix64;

/// Training parameters. Defaults: k = 10, L = 6 (ORB-SLAM's vocabulary shape), seed 0,
/// at most 100 k-medians iterations per node, all available threads.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainParams {
    pub branching: u32,
    pub depth: u32,
    pub seed: u64,
    pub max_iterations: u32,
    pub threads: usize,
}

impl Default for TrainParams {
    fn default() -> Self {
        Self {
            branching: 10,
            depth: 6,
            seed: 0,
            max_iterations: 100,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }
}

/// Fewest training images (documents with at least one descriptor) [`train`] accepts. idf is
/// ln(N / n_i): with N = 1 it is 0 for every word, so the vocabulary could rank nothing. From
/// N = 2 on, a word missing from some image gets a positive weight; whether any does is checked
/// on the trained weights ([`TrainError::DegenerateWeights`], e.g. two identical images).
pub const MIN_TRAINING_DOCUMENTS: usize = 2;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum TrainError {
    #[error("no training descriptors")]
    NoDescriptors,
    #[error(
        "{documents} training image(s) with descriptors: idf = ln(N / n) needs at least {min} \
         (with one image every word's weight is 0)"
    )]
    TooFewDocuments { documents: usize, min: usize },
    #[error(
        "every word's idf weight is 0 (each word occurs in every training image): the \
         vocabulary cannot rank images; train on more varied images"
    )]
    DegenerateWeights,
    #[error("max_iterations must be at least 1")]
    NoIterations,
    #[error("invalid tree shape: {0}")]
    Tree(#[from] TreeError),
}

/// Below this many descriptors a node's assignment step is not worth spawning threads for.
const PARALLEL_ASSIGN_MIN: usize = 32 * 1024;

/// Trains a vocabulary from training documents (one descriptor set per image).
pub fn train<D: AsRef<[Descriptor]> + Sync>(
    documents: &[D],
    params: &TrainParams,
) -> Result<Vocabulary, TrainError> {
    if !(2..=255).contains(&params.branching) {
        return Err(TreeError::BadBranching(params.branching).into());
    }
    if !(1..=16).contains(&params.depth) {
        return Err(TreeError::BadDepth(params.depth).into());
    }
    if params.max_iterations == 0 {
        return Err(TrainError::NoIterations);
    }
    let mut data: Vec<[u64; 4]> =
        documents.iter().flat_map(|d| d.as_ref().iter().map(Descriptor::words)).collect();
    if data.is_empty() {
        return Err(TrainError::NoDescriptors);
    }
    let documents_with_descriptors = documents.iter().filter(|d| !d.as_ref().is_empty()).count();
    if documents_with_descriptors < MIN_TRAINING_DOCUMENTS {
        return Err(TrainError::TooFewDocuments {
            documents: documents_with_descriptors,
            min: MIN_TRAINING_DOCUMENTS,
        });
    }
    let nodes = build_root(&mut data, params);
    let mut vocab = Vocabulary::from_raw(
        params.branching,
        params.depth,
        DbowScoring::L1,
        DbowWeighting::TfIdf,
        &nodes,
    )?;
    let idf = idf_weights(&vocab, documents, params.threads.max(1));
    vocab.set_word_weights(&idf);
    if !vocab.has_discriminative_weights() {
        return Err(TrainError::DegenerateWeights);
    }
    Ok(vocab)
}

/// A root child to split: its index and its descriptors.
type SubtreeTask<'a> = (usize, &'a mut [[u64; 4]]);

struct Shape {
    k: usize,
    depth: u32,
    max_iterations: u32,
}

/// Builds the whole tree; the root's subtrees are trained in parallel.
fn build_root(data: &mut [[u64; 4]], params: &TrainParams) -> Vec<RawNode> {
    let shape = Shape {
        k: params.branching as usize,
        depth: params.depth,
        max_iterations: params.max_iterations,
    };
    let threads = params.threads.max(1);
    let clusters = cluster(data, &shape, params.seed, threads);
    let mut nodes: Vec<RawNode> = clusters
        .iter()
        .map(|c| RawNode { parent: 0, is_leaf: true, centroid: c.centroid, weight: 0.0 })
        .collect();
    if shape.depth <= 1 {
        return nodes;
    }
    // Split `data` into the children's disjoint slices.
    let mut slices: Vec<&mut [[u64; 4]]> = Vec::with_capacity(clusters.len());
    let mut rest = data;
    for c in &clusters {
        let (head, tail) = rest.split_at_mut(c.range.len());
        slices.push(head);
        rest = tail;
    }
    // Longest-processing-time-first static assignment of subtrees to threads: deterministic
    // (each subtree's result depends only on its data and seed) and well balanced.
    let mut order: Vec<usize> = (0..slices.len()).filter(|&i| slices[i].len() > 1).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(slices[i].len()));
    let mut loads = vec![0usize; threads];
    let mut bins: Vec<Vec<SubtreeTask<'_>>> = (0..threads).map(|_| Vec::new()).collect();
    let mut slots: Vec<Option<&mut [[u64; 4]]>> = slices.into_iter().map(Some).collect();
    for i in order {
        let t = (0..threads).min_by_key(|&t| loads[t]).unwrap_or(0);
        if let Some(s) = slots[i].take() {
            loads[t] += s.len();
            bins[t].push((i, s));
        }
    }
    let root_centroids: Vec<[u64; 4]> = clusters.iter().map(|c| c.centroid).collect();
    let mut subtrees: Vec<Option<Vec<RawNode>>> = vec![None; clusters.len()];
    std::thread::scope(|scope| {
        let handles: Vec<_> = bins
            .into_iter()
            .map(|bin| {
                let shape = &shape;
                let seed = params.seed;
                let root_centroids = &root_centroids;
                scope.spawn(move || {
                    bin.into_iter()
                        .map(|(i, slice)| {
                            let mut local = Vec::new();
                            build_subtree(
                                &mut local,
                                0,
                                slice,
                                &[PathStep { siblings: root_centroids, chosen: i }],
                                SplitMix64::derive(seed, i as u64),
                                shape,
                            );
                            (i, local)
                        })
                        .collect::<Vec<_>>()
                })
            })
            .collect();
        for h in handles {
            // A panic in a worker is a bug in this module, not an input error: propagate it.
            for (i, local) in h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)) {
                subtrees[i] = Some(local);
            }
        }
    });
    // Concatenate in DBoW2 order: children block, then each child's subtree in child order.
    for (i, sub) in subtrees.into_iter().enumerate() {
        let Some(sub) = sub else { continue };
        if sub.is_empty() {
            continue;
        }
        let child_global = (i + 1) as u32;
        nodes[i].is_leaf = false;
        let offset = nodes.len() as u32; // global id of local node 1 is offset + 1
        for mut n in sub {
            n.parent = if n.parent == 0 { child_global } else { offset + n.parent };
            nodes.push(n);
        }
    }
    nodes
}

/// Splits the node with local id `local_root` (at depth `level`) whose descriptors are `data`,
/// appending its descendants to `out` (local id of `out[j]` is `j + 1`).
fn build_subtree(
    out: &mut Vec<RawNode>,
    local_root: u32,
    data: &mut [[u64; 4]],
    path: &[PathStep<'_>],
    seed: u64,
    shape: &Shape,
) {
    let level = path.len() as u32;
    let mut clusters = cluster(data, shape, seed, 1);
    if level + 1 >= shape.depth {
        make_leaf_centroids_reachable(&mut clusters, data, path);
    }
    let first = out.len();
    out.extend(clusters.iter().map(|c| RawNode {
        parent: local_root,
        is_leaf: true,
        centroid: c.centroid,
        weight: 0.0,
    }));
    if level + 1 >= shape.depth {
        return;
    }
    let centroids: Vec<[u64; 4]> = clusters.iter().map(|c| c.centroid).collect();
    for (i, c) in clusters.iter().enumerate() {
        if c.range.len() > 1 {
            out[first + i].is_leaf = false;
            let mut child_path = path.to_vec();
            child_path.push(PathStep { siblings: &centroids, chosen: i });
            build_subtree(
                out,
                (first + i + 1) as u32,
                &mut data[c.range.clone()],
                &child_path,
                SplitMix64::derive(seed, i as u64),
                shape,
            );
        }
    }
}

/// One level of the path from the root to a node: the centroids of the node's ancestor and its
/// siblings at that level, and which of them is on the path.
#[derive(Clone, Copy)]
struct PathStep<'a> {
    siblings: &'a [[u64; 4]],
    chosen: usize,
}

/// Whether the greedy descent of `d` follows `path`.
fn follows(d: &[u64; 4], path: &[PathStep<'_>]) -> bool {
    path.iter().all(|s| nearest(d, s.siblings) as usize == s.chosen)
}

/// Makes every leaf's centroid descend to its own leaf (so a descriptor equal to a word's
/// centroid is that word). Every training descriptor descends along its training path (the
/// final centroids are the ones it was assigned with), but a bitwise-majority centroid need
/// not: it can be nearer to an uncle than to its own ancestor. Such a leaf's centroid is
/// replaced by its member nearest to the majority (a medoid-like representative). This touches
/// only the deepest level and a small fraction of leaves; internal centroids stay DBoW2's.
fn make_leaf_centroids_reachable(
    clusters: &mut [Cluster],
    data: &[[u64; 4]],
    path: &[PathStep<'_>],
) {
    for c in clusters.iter_mut() {
        if follows(&c.centroid, path) {
            continue;
        }
        let members = &data[c.range.clone()];
        if let Some(best) = members.iter().min_by_key(|m| hamming(m, &c.centroid)) {
            c.centroid = *best;
        }
    }
}

struct Cluster {
    centroid: [u64; 4],
    range: Range<usize>,
}

/// k-medians on `data`; on return `data` is reordered so each cluster's members are contiguous
/// (`range`), clusters in centroid order, empty clusters dropped.
fn cluster(data: &mut [[u64; 4]], shape: &Shape, seed: u64, threads: usize) -> Vec<Cluster> {
    let n = data.len();
    if n <= shape.k {
        // DBoW2's trivial case: one cluster per descriptor, except that identical descriptors
        // share one cluster (DBoW2 makes duplicate leaves, and all but the first are
        // unreachable words).
        let mut distinct: Vec<[u64; 4]> = Vec::with_capacity(n);
        let assign: Vec<u8> = data
            .iter()
            .map(|d| match distinct.iter().position(|c| c == d) {
                Some(j) => j as u8,
                None => {
                    distinct.push(*d);
                    (distinct.len() - 1) as u8
                }
            })
            .collect();
        return partition(data, &distinct, &assign);
    }
    let mut rng = SplitMix64::new(seed);
    let mut centroids = seed_centroids(data, shape.k, &mut rng);
    let mut assign = vec![0u8; n];
    let mut iteration = 0;
    loop {
        let changed = assign_all(data, &centroids, &mut assign, threads);
        iteration += 1;
        if (iteration > 1 && !changed) || iteration >= shape.max_iterations {
            break;
        }
        let mut acc = vec![MajorityAccumulator::new(); centroids.len()];
        for (d, &a) in data.iter().zip(&assign) {
            acc[a as usize].add(d);
        }
        for (c, a) in centroids.iter_mut().zip(&acc) {
            if let Some(m) = a.majority() {
                *c = m;
            }
        }
    }
    partition(data, &centroids, &assign)
}

/// DBoW2's seeding: first seed uniform, next seeds with probability ∝ D(x).
fn seed_centroids(data: &[[u64; 4]], k: usize, rng: &mut SplitMix64) -> Vec<[u64; 4]> {
    let first = data[rng.below_u64(data.len() as u64) as usize];
    let mut centroids = vec![first];
    let mut min_dist: Vec<u32> = data.iter().map(|d| hamming(d, &first)).collect();
    while centroids.len() < k {
        let total: u64 = min_dist.iter().map(|&d| u64::from(d)).sum();
        if total == 0 {
            break; // fewer distinct descriptors than k
        }
        let cut = 1 + rng.below_u64(total);
        let mut cumulative = 0u64;
        let mut chosen = data.len() - 1;
        for (i, &d) in min_dist.iter().enumerate() {
            cumulative += u64::from(d);
            if cumulative >= cut {
                chosen = i;
                break;
            }
        }
        let c = data[chosen];
        centroids.push(c);
        for (m, d) in min_dist.iter_mut().zip(data) {
            *m = (*m).min(hamming(d, &c));
        }
    }
    centroids
}

#[inline]
fn nearest(d: &[u64; 4], centroids: &[[u64; 4]]) -> u8 {
    let mut best = 0u8;
    let mut best_d = u32::MAX;
    for (j, c) in centroids.iter().enumerate() {
        let dist = hamming(d, c);
        if dist < best_d {
            best_d = dist;
            best = j as u8;
        }
    }
    best
}

fn assign_chunk(data: &[[u64; 4]], centroids: &[[u64; 4]], assign: &mut [u8]) -> bool {
    let mut changed = false;
    for (d, a) in data.iter().zip(assign.iter_mut()) {
        let b = nearest(d, centroids);
        changed |= b != *a;
        *a = b;
    }
    changed
}

/// Nearest-centroid assignment; returns whether any assignment changed.
fn assign_all(
    data: &[[u64; 4]],
    centroids: &[[u64; 4]],
    assign: &mut [u8],
    threads: usize,
) -> bool {
    if threads <= 1 || data.len() < PARALLEL_ASSIGN_MIN {
        return assign_chunk(data, centroids, assign);
    }
    let chunk = data.len().div_ceil(threads);
    std::thread::scope(|scope| {
        let handles: Vec<_> = data
            .chunks(chunk)
            .zip(assign.chunks_mut(chunk))
            .map(|(d, a)| scope.spawn(move || assign_chunk(d, centroids, a)))
            .collect();
        handles
            .into_iter()
            .fold(false, |acc, h| acc | h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
    })
}

/// Counting sort of `data` by cluster; drops empty clusters.
fn partition(data: &mut [[u64; 4]], centroids: &[[u64; 4]], assign: &[u8]) -> Vec<Cluster> {
    let mut counts = vec![0usize; centroids.len()];
    for &a in assign {
        counts[a as usize] += 1;
    }
    let mut starts = vec![0usize; centroids.len()];
    let mut s = 0;
    for (st, &c) in starts.iter_mut().zip(&counts) {
        *st = s;
        s += c;
    }
    let mut sorted = vec![[0u64; 4]; data.len()];
    let mut cursor = starts.clone();
    for (d, &a) in data.iter().zip(assign) {
        sorted[cursor[a as usize]] = *d;
        cursor[a as usize] += 1;
    }
    data.copy_from_slice(&sorted);
    centroids
        .iter()
        .zip(starts.iter().zip(&counts))
        .filter(|(_, (_, c))| **c > 0)
        .map(|(centroid, (&st, &c))| Cluster { centroid: *centroid, range: st..st + c })
        .collect()
}

/// idf_i = ln(N / n_i) from the training documents, transformed through the final tree.
fn idf_weights<D: AsRef<[Descriptor]> + Sync>(
    vocab: &Vocabulary,
    documents: &[D],
    threads: usize,
) -> Vec<f64> {
    let n_words = vocab.num_words();
    let chunk = documents.len().div_ceil(threads).max(1);
    let df: Vec<u32> = std::thread::scope(|scope| {
        let handles: Vec<_> = documents
            .chunks(chunk)
            .map(|docs| {
                scope.spawn(move || {
                    let mut df = vec![0u32; n_words];
                    let mut words = Vec::new();
                    for doc in docs {
                        words.clear();
                        words.extend(doc.as_ref().iter().map(|d| vocab.word_of(d)));
                        words.sort_unstable();
                        words.dedup();
                        for &w in &words {
                            df[w as usize] += 1;
                        }
                    }
                    df
                })
            })
            .collect();
        let mut total = vec![0u32; n_words];
        for h in handles {
            let part = h.join().unwrap_or_else(|e| std::panic::resume_unwind(e));
            for (t, p) in total.iter_mut().zip(part) {
                *t += p;
            }
        }
        total
    });
    let n_docs = documents.len() as f64;
    df.iter().map(|&n| if n == 0 { 0.0 } else { (n_docs / f64::from(n)).ln() }).collect()
}
