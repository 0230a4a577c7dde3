//! g2o pose-graph files: `VERTEX_SE2`, `EDGE_SE2`, `VERTEX_SE3:QUAT`, `EDGE_SE3:QUAT`, `FIX`.
//!
//! Information matrices are stored as the upper triangle, row by row, in g2o's order — for SE(2)
//! `(x, y, θ)`, for SE(3) `(x, y, z, qx, qy, qz)`: translation first. Our SE(3) tangent is also
//! translation first, so the matrix is used as is. This is exactly GTSAM's reading: `readG2o`
//! permutes the same matrix into Pose3's `(rotation, translation)` order and applies the
//! rotation block to the rotation vector of `Log` (g2o's own error uses the quaternion's vector
//! part ≈ θ/2; GTSAM, and we, ignore that factor so that costs match GTSAM's).
//!
//! Edges with consecutive ids (`|to − from| = 1`) are odometry; all others are loop closures.
//! `FIX id` marks the vertex that carries the gauge prior (default: the lowest id).
//! Vertices missing from the file start on the odometry chain (composition of consecutive edges
//! from the first vertex), then, for anything still unreached, a breadth-first spanning tree.

use std::collections::{HashMap, VecDeque};
use std::fmt::Write as _;
use std::path::Path;

use nalgebra::SMatrix;

use super::error::{G2oError, GraphError};
use super::factor::{EdgeKind, Information};
use super::factor_graph::PoseGraph;
use super::lie::{Pose2, Pose3, PoseVariable};
use lifemap_geometry::geometry::se3;

/// One relative-pose record.
#[derive(Debug, Clone, Copy)]
pub struct G2oEdge<G, const D: usize> {
    pub from: u64,
    pub to: u64,
    pub measured: G,
    /// The file's matrix, or its nearest SPD matrix when the file's is not positive definite.
    pub information: Information<D>,
    /// The file's matrix when it was not positive definite (and `information` is a projection).
    pub repaired: Option<SMatrix<f64, D, D>>,
}

/// The contents of a g2o file of one dimension.
#[derive(Debug, Clone)]
pub struct G2oFile<G, const D: usize> {
    /// `(id, estimate)` in file order.
    pub vertices: Vec<(u64, G)>,
    pub edges: Vec<G2oEdge<G, D>>,
    /// Ids named on `FIX` lines.
    pub fixed: Vec<u64>,
}

/// A parsed g2o file.
#[derive(Debug, Clone)]
pub enum G2oGraph {
    Planar(G2oFile<Pose2, 3>),
    Spatial(G2oFile<Pose3, 6>),
}

/// Per-type record syntax.
pub trait G2oRecord<const D: usize>: PoseVariable<D> {
    const VERTEX_TAG: &'static str;
    const EDGE_TAG: &'static str;
    /// Number of numbers encoding a pose.
    const POSE_FIELDS: usize;
    /// Leading translation axes of the tangent (the rest are rotation).
    const TRANSLATION_AXES: usize;
    fn parse_pose(v: &[f64], line: usize) -> Result<Self, G2oError>;
    fn format_pose(&self) -> String;
}

impl G2oRecord<3> for Pose2 {
    const VERTEX_TAG: &'static str = "VERTEX_SE2";
    const EDGE_TAG: &'static str = "EDGE_SE2";
    const POSE_FIELDS: usize = 3;
    const TRANSLATION_AXES: usize = 2;
    fn parse_pose(v: &[f64], _: usize) -> Result<Self, G2oError> {
        Ok(Pose2::new(v[0], v[1], v[2]))
    }
    fn format_pose(&self) -> String {
        format!("{} {} {}", self.x, self.y, self.theta)
    }
}

impl G2oRecord<6> for Pose3 {
    const VERTEX_TAG: &'static str = "VERTEX_SE3:QUAT";
    const EDGE_TAG: &'static str = "EDGE_SE3:QUAT";
    const POSE_FIELDS: usize = 7;
    const TRANSLATION_AXES: usize = 3;
    fn parse_pose(v: &[f64], line: usize) -> Result<Self, G2oError> {
        let n = (v[3] * v[3] + v[4] * v[4] + v[5] * v[5] + v[6] * v[6]).sqrt();
        if !(n.is_finite() && n > 1e-12) {
            return Err(G2oError::BadQuaternion { line });
        }
        Ok(se3::from_position_quaternion([v[0], v[1], v[2]], [v[3], v[4], v[5], v[6]]))
    }
    fn format_pose(&self) -> String {
        let (p, q) = se3::to_position_quaternion(self);
        format!("{} {} {} {} {} {} {}", p[0], p[1], p[2], q[0], q[1], q[2], q[3])
    }
}

fn numbers(fields: &[&str], line: usize, first_field: usize) -> Result<Vec<f64>, G2oError> {
    fields
        .iter()
        .enumerate()
        .map(|(k, s)| {
            s.parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| G2oError::BadNumber {
                line,
                field: first_field + k,
                text: (*s).to_string(),
            })
        })
        .collect()
}

fn parse_id(s: &str, line: usize, field: usize) -> Result<u64, G2oError> {
    s.parse::<u64>().map_err(|_| G2oError::BadNumber { line, field, text: s.to_string() })
}

fn check_fields(tokens: &[&str], expected: usize, line: usize) -> Result<(), G2oError> {
    if tokens.len() != expected {
        return Err(G2oError::FieldCount {
            line,
            tag: tokens[0].to_string(),
            expected: expected - 1,
            found: tokens.len() - 1,
        });
    }
    Ok(())
}

fn parse_vertex<G: G2oRecord<D>, const D: usize>(
    t: &[&str],
    line: usize,
) -> Result<(u64, G), G2oError> {
    check_fields(t, 2 + G::POSE_FIELDS, line)?;
    let id = parse_id(t[1], line, 1)?;
    let v = numbers(&t[2..], line, 2)?;
    Ok((id, G::parse_pose(&v, line)?))
}

fn parse_edge<G: G2oRecord<D>, const D: usize>(
    t: &[&str],
    line: usize,
    index: usize,
) -> Result<G2oEdge<G, D>, G2oError> {
    let n_info = D * (D + 1) / 2;
    check_fields(t, 3 + G::POSE_FIELDS + n_info, line)?;
    let from = parse_id(t[1], line, 1)?;
    let to = parse_id(t[2], line, 2)?;
    let v = numbers(&t[3..], line, 3)?;
    let measured = G::parse_pose(&v[..G::POSE_FIELDS], line)?;
    let upper = &v[G::POSE_FIELDS..];
    let mut m = SMatrix::<f64, D, D>::zeros();
    let mut k = 0;
    for r in 0..D {
        for c in r..D {
            m[(r, c)] = upper[k];
            m[(c, r)] = upper[k];
            k += 1;
        }
    }
    let invalid =
        G2oError::Graph { line, source: GraphError::InvalidInformation { factor: index } };
    let (information, repaired) = match Information::new(m) {
        Some(information) => (information, None),
        None => (Information::nearest_spd(m).ok_or(invalid)?, Some(m)),
    };
    Ok(G2oEdge { from, to, measured, information, repaired })
}

#[derive(PartialEq, Clone, Copy)]
enum Dim {
    Unknown,
    Two,
    Three,
}

/// Parses g2o text. Blank lines and `#` comments are skipped; unknown record types are errors.
pub fn parse_g2o(text: &str) -> Result<G2oGraph, G2oError> {
    let mut dim = Dim::Unknown;
    let mut planar =
        G2oFile::<Pose2, 3> { vertices: Vec::new(), edges: Vec::new(), fixed: Vec::new() };
    let mut spatial =
        G2oFile::<Pose3, 6> { vertices: Vec::new(), edges: Vec::new(), fixed: Vec::new() };
    let mut fixed = Vec::new();
    for (k, raw) in text.lines().enumerate() {
        let line = k + 1;
        let content = raw.split('#').next().unwrap_or("");
        let t: Vec<&str> = content.split_whitespace().collect();
        let Some(&tag) = t.first() else { continue };
        let want = match tag {
            "VERTEX_SE2" | "EDGE_SE2" => Dim::Two,
            "VERTEX_SE3:QUAT" | "EDGE_SE3:QUAT" => Dim::Three,
            "FIX" => {
                for (f, s) in t.iter().enumerate().skip(1) {
                    fixed.push(parse_id(s, line, f)?);
                }
                continue;
            }
            _ => {
                return Err(G2oError::UnsupportedTag { line, tag: tag.to_string() });
            }
        };
        if dim != Dim::Unknown && dim != want {
            return Err(G2oError::MixedDimensions { line });
        }
        dim = want;
        match tag {
            "VERTEX_SE2" => planar.vertices.push(parse_vertex(&t, line)?),
            "EDGE_SE2" => {
                let e = parse_edge(&t, line, planar.edges.len())?;
                planar.edges.push(e);
            }
            "VERTEX_SE3:QUAT" => spatial.vertices.push(parse_vertex(&t, line)?),
            _ => {
                let e = parse_edge(&t, line, spatial.edges.len())?;
                spatial.edges.push(e);
            }
        }
    }
    match dim {
        Dim::Unknown => Err(G2oError::Empty),
        Dim::Two => {
            planar.fixed = fixed;
            Ok(G2oGraph::Planar(planar))
        }
        Dim::Three => {
            spatial.fixed = fixed;
            Ok(G2oGraph::Spatial(spatial))
        }
    }
}

/// Reads and parses a g2o file.
pub fn read_g2o(path: &Path) -> Result<G2oGraph, G2oError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| G2oError::Io { path: path.display().to_string(), message: e.to_string() })?;
    parse_g2o(&text)
}

impl<G: G2oRecord<D>, const D: usize> G2oFile<G, D> {
    /// Edges whose file matrix was not positive definite.
    pub fn repaired(&self) -> usize {
        self.edges.iter().filter(|e| e.repaired.is_some()).count()
    }

    /// For isotropic weights: each repaired edge takes the block-diagonal part of its file
    /// matrix (translation, rotation) where that is SPD, so its weights are the ones SE-Sync
    /// reads from the file, which uses only those blocks. Returns the edges whose blocks are
    /// not SPD either (they keep the projection).
    pub fn read_diagonal_blocks_of_repaired(&mut self) -> usize {
        let mut kept = 0;
        for e in &mut self.edges {
            if let Some(m) = &e.repaired {
                match Information::block_diagonal(m, G::TRANSLATION_AXES) {
                    Some(blocks) => e.information = blocks,
                    None => kept += 1,
                }
            }
        }
        kept
    }

    /// All vertex ids (declared or referenced by an edge), sorted.
    fn all_ids(&self) -> Vec<u64> {
        let mut ids: Vec<u64> = self.vertices.iter().map(|v| v.0).collect();
        ids.extend(self.edges.iter().flat_map(|e| [e.from, e.to]));
        ids.sort_unstable();
        ids.dedup();
        ids
    }

    /// The pose graph (variables in increasing id order, gauge prior with standard deviation
    /// `prior_sigma` on the `FIX` vertex or the lowest id) and the file's initial estimate.
    pub fn to_problem(&self, prior_sigma: f64) -> Result<(PoseGraph<G, D>, Vec<G>), G2oError> {
        let ids = self.all_ids();
        let mut graph = PoseGraph::<G, D>::new();
        let mut known: HashMap<u64, G> = HashMap::new();
        for (line, (id, pose)) in self.vertices.iter().enumerate() {
            if known.insert(*id, *pose).is_some() {
                return Err(G2oError::DuplicateVertex { line: line + 1, id: *id });
            }
        }
        for &id in &ids {
            graph.add_variable(id).map_err(|source| G2oError::Graph { line: 0, source })?;
        }
        for (k, e) in self.edges.iter().enumerate() {
            let kind = if e.from.abs_diff(e.to) == 1 { EdgeKind::Odometry } else { EdgeKind::Loop };
            graph
                .add_between(e.from, e.to, e.measured, e.information, kind)
                .map_err(|source| G2oError::Graph { line: k + 1, source })?;
        }
        let initial = self.initial_estimate(&ids, known);
        if let Some(&anchor) = self.fixed.first().or(ids.first()) {
            let index = graph
                .index_of(anchor)
                .ok_or(G2oError::Graph { line: 0, source: GraphError::UnknownVariable(anchor) })?;
            let info = Information::isotropic(prior_sigma).ok_or(G2oError::Graph {
                line: 0,
                source: GraphError::InvalidInformation { factor: 0 },
            })?;
            graph
                .add_prior(anchor, initial[index], info)
                .map_err(|source| G2oError::Graph { line: 0, source })?;
        }
        Ok((graph, initial))
    }

    fn initial_estimate(&self, ids: &[u64], mut known: HashMap<u64, G>) -> Vec<G> {
        if let Some(first) = ids.first() {
            known.entry(*first).or_insert_with(G::identity);
        }
        // Directed lookup of edges for the odometry chain: T_b = T_a · Z or T_a · Z⁻¹.
        let mut by_pair: HashMap<(u64, u64), G> = HashMap::new();
        let mut adjacency: HashMap<u64, Vec<(u64, G)>> = HashMap::new();
        for e in &self.edges {
            by_pair.entry((e.from, e.to)).or_insert(e.measured);
            by_pair.entry((e.to, e.from)).or_insert(e.measured.inverse());
            adjacency.entry(e.from).or_default().push((e.to, e.measured));
            adjacency.entry(e.to).or_default().push((e.from, e.measured.inverse()));
        }
        for w in ids.windows(2) {
            if known.contains_key(&w[1]) {
                continue;
            }
            if let (Some(a), Some(z)) = (known.get(&w[0]).copied(), by_pair.get(&(w[0], w[1]))) {
                known.insert(w[1], a.compose(z));
            }
        }
        let mut queue: VecDeque<u64> =
            ids.iter().copied().filter(|i| known.contains_key(i)).collect();
        while let Some(a) = queue.pop_front() {
            let Some(ta) = known.get(&a).copied() else {
                continue;
            };
            for (b, z) in adjacency.get(&a).map(Vec::as_slice).unwrap_or(&[]) {
                if !known.contains_key(b) {
                    known.insert(*b, ta.compose(z));
                    queue.push_back(*b);
                }
            }
        }
        ids.iter().map(|i| known.get(i).copied().unwrap_or_else(G::identity)).collect()
    }
}

/// Writes a graph and its values as g2o text (vertices, then edges, then `FIX` for priors).
/// Numbers use Rust's shortest round-trip formatting, so reading the file back is lossless.
pub fn write_g2o<G: G2oRecord<D>, const D: usize>(graph: &PoseGraph<G, D>, values: &[G]) -> String {
    let mut out = String::new();
    let ids = graph.ids();
    for (id, v) in ids.iter().zip(values) {
        let _ = writeln!(out, "{} {} {}", G::VERTEX_TAG, id, v.format_pose());
    }
    for f in graph.between_factors() {
        let m = f.information.matrix();
        let _ =
            write!(out, "{} {} {} {}", G::EDGE_TAG, ids[f.i], ids[f.j], f.measured.format_pose());
        for r in 0..D {
            for c in r..D {
                let _ = write!(out, " {}", m[(r, c)]);
            }
        }
        out.push('\n');
    }
    for p in graph.priors() {
        let _ = writeln!(out, "FIX {}", ids[p.var]);
    }
    out
}
