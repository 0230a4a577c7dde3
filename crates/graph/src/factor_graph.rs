//! The factor graph: variables (by external id) and the factors between them. Values (the
//! current estimate) live outside, as a `Vec<G>` indexed like the variables, so one graph can be
//! optimised from several initial estimates.

use std::collections::HashMap;

use super::error::GraphError;
use super::factor::{BetweenFactor, EdgeKind, Information, PriorFactor};
use super::lie::{Line1, Pose2, Pose3, PoseVariable};

/// A pose graph over variables of type `G` with tangent dimension `D`.
#[derive(Debug, Clone)]
pub struct PoseGraph<G, const D: usize> {
    ids: Vec<u64>,
    index: HashMap<u64, usize>,
    between: Vec<BetweenFactor<G, D>>,
    priors: Vec<PriorFactor<G, D>>,
}

/// A planar (SE(2)) pose graph.
pub type PoseGraph2 = PoseGraph<Pose2, 3>;
/// A spatial (SE(3)) pose graph.
pub type PoseGraph3 = PoseGraph<Pose3, 6>;
/// A 1-D graph (positions on a line), for textbook examples.
pub type PoseGraph1 = PoseGraph<Line1, 1>;

/// The default gauge prior's standard deviation (GTSAM benchmark convention).
pub const DEFAULT_PRIOR_SIGMA: f64 = 1e-3;

impl<G: PoseVariable<D>, const D: usize> Default for PoseGraph<G, D> {
    fn default() -> Self {
        Self { ids: Vec::new(), index: HashMap::new(), between: Vec::new(), priors: Vec::new() }
    }
}

impl<G: PoseVariable<D>, const D: usize> PoseGraph<G, D> {
    pub fn new() -> Self {
        Self::default()
    }

    /// Declares a variable; returns its dense index.
    pub fn add_variable(&mut self, id: u64) -> Result<usize, GraphError> {
        if self.index.contains_key(&id) {
            return Err(GraphError::DuplicateVariable(id));
        }
        let k = self.ids.len();
        self.ids.push(id);
        self.index.insert(id, k);
        Ok(k)
    }

    fn lookup(&self, id: u64) -> Result<usize, GraphError> {
        self.index.get(&id).copied().ok_or(GraphError::UnknownVariable(id))
    }

    /// Adds `Z ≈ T_from⁻¹ · T_to`.
    pub fn add_between(
        &mut self,
        from: u64,
        to: u64,
        measured: G,
        information: Information<D>,
        kind: EdgeKind,
    ) -> Result<usize, GraphError> {
        if from == to {
            return Err(GraphError::SelfLoop(from));
        }
        let (i, j) = (self.lookup(from)?, self.lookup(to)?);
        self.between.push(BetweenFactor { i, j, measured, information, kind });
        Ok(self.between.len() - 1)
    }

    pub fn add_prior(
        &mut self,
        id: u64,
        value: G,
        information: Information<D>,
    ) -> Result<(), GraphError> {
        let var = self.lookup(id)?;
        self.priors.push(PriorFactor { var, value, information });
        Ok(())
    }

    pub fn len(&self) -> usize {
        self.ids.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    pub fn ids(&self) -> &[u64] {
        &self.ids
    }

    pub fn index_of(&self, id: u64) -> Option<usize> {
        self.index.get(&id).copied()
    }

    pub fn between_factors(&self) -> &[BetweenFactor<G, D>] {
        &self.between
    }

    pub fn priors(&self) -> &[PriorFactor<G, D>] {
        &self.priors
    }

    /// Checks that the problem is well posed before any numerics: non-empty, at least one prior
    /// (gauge), and every variable connected to a prior through between factors (union-find).
    /// A graph that fails this has a rank-deficient information matrix.
    pub fn check_well_posed(&self) -> Result<(), GraphError> {
        if self.ids.is_empty() {
            return Err(GraphError::Empty);
        }
        let Some(first_prior) = self.priors.first() else {
            return Err(GraphError::NoGauge);
        };
        let mut uf = UnionFind::new(self.ids.len());
        for f in &self.between {
            uf.union(f.i, f.j);
        }
        let mut anchored = vec![false; self.ids.len()];
        for p in &self.priors {
            let root = uf.find(p.var);
            anchored[root] = true;
        }
        let components = uf.components();
        for v in 0..self.ids.len() {
            let root = uf.find(v);
            if !anchored[root] {
                return Err(GraphError::Disconnected { components, example: self.ids[v] });
            }
        }
        let _ = first_prior;
        Ok(())
    }
}

/// Disjoint-set forest with path halving and union by size.
struct UnionFind {
    parent: Vec<usize>,
    size: Vec<usize>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        Self { parent: (0..n).collect(), size: vec![1; n] }
    }

    fn find(&mut self, mut x: usize) -> usize {
        while self.parent[x] != x {
            self.parent[x] = self.parent[self.parent[x]];
            x = self.parent[x];
        }
        x
    }

    fn union(&mut self, a: usize, b: usize) {
        let (mut ra, mut rb) = (self.find(a), self.find(b));
        if ra == rb {
            return;
        }
        if self.size[ra] < self.size[rb] {
            std::mem::swap(&mut ra, &mut rb);
        }
        self.parent[rb] = ra;
        self.size[ra] += self.size[rb];
    }

    fn components(&mut self) -> usize {
        (0..self.parent.len()).filter(|&x| self.find(x) == x).count()
    }
}
