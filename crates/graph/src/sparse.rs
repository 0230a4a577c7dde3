//! Block-sparse symmetric normal equations behind faer's sparse Cholesky.
//!
//! The sparsity pattern of a pose graph's normal equations never changes between
//! Levenberg–Marquardt iterations, so the pattern, the fill-reducing (AMD) ordering and the
//! symbolic factorisation are computed once here; each iteration only rewrites the numeric
//! values in place and calls faer's numeric `LLᵀ` with preallocated buffers (no allocation in
//! the loop). Only the lower triangle is stored.
//!
//! Layout: scalar column `c = bc·B + a` of block column `bc` holds, in row order, the lower part
//! of the diagonal block (rows `c .. (bc+1)·B`, `B − a` entries) followed by one full `B`-row
//! strip for each lower off-diagonal block `(br, bc)`, `br > bc`, in increasing `br`. So an
//! entry's position is computable from `(bc, a, k, b)` without a search.

use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::cholesky::llt::factor::LltRegularization;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering,
    factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMat};
use faer::{Conj, MatMut, Par, Side};
use nalgebra::SMatrix;

use super::error::GraphError;

/// Where a lower off-diagonal block `(row_block, col_block)` lives in the value array.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct OffDiagonalSlot {
    row_block: usize,
    col_block: usize,
    /// Index of the block among the lower off-diagonal blocks of `col_block`.
    k: usize,
}

/// Symmetric positive (semi)definite matrix with `B×B` blocks and a fixed pattern, plus its
/// reusable Cholesky factorisation.
pub(crate) struct BlockSparseSystem<const B: usize> {
    n_blocks: usize,
    col_ptr: Vec<usize>,
    /// Per block column, the sorted block rows of its lower off-diagonal blocks (CSR-like).
    lower_ptr: Vec<usize>,
    lower_rows: Vec<usize>,
    pattern: SymbolicSparseColMat<usize>,
    /// Assembled (undamped) values.
    values: Vec<f64>,
    /// Values handed to the factorisation (damped copy).
    damped: Vec<f64>,
    symbolic: SymbolicCholesky<usize>,
    l_values: Vec<f64>,
    scratch: MemBuffer,
}

impl<const B: usize> BlockSparseSystem<B> {
    /// Builds the pattern from the list of coupled block pairs (order and duplicates
    /// irrelevant; diagonal blocks are always present) and runs the symbolic analysis.
    /// `max_rhs` is the largest number of right-hand sides solved at once.
    pub(crate) fn new(
        n_blocks: usize,
        pairs: impl IntoIterator<Item = (usize, usize)>,
        max_rhs: usize,
    ) -> Result<Self, GraphError> {
        let mut per_col: Vec<Vec<usize>> = vec![Vec::new(); n_blocks];
        for (a, b) in pairs {
            if a != b {
                let (r, c) = if a > b { (a, b) } else { (b, a) };
                per_col[c].push(r);
            }
        }
        let mut lower_ptr = Vec::with_capacity(n_blocks + 1);
        let mut lower_rows = Vec::new();
        lower_ptr.push(0);
        for rows in &mut per_col {
            rows.sort_unstable();
            rows.dedup();
            lower_rows.extend_from_slice(rows);
            lower_ptr.push(lower_rows.len());
        }
        let n = n_blocks * B;
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        col_ptr.push(0);
        for (bc, rows) in per_col.iter().enumerate() {
            for a in 0..B {
                row_idx.extend((a..B).map(|b| bc * B + b));
                for &br in rows {
                    row_idx.extend((0..B).map(|b| br * B + b));
                }
                col_ptr.push(row_idx.len());
            }
        }
        let nnz = row_idx.len();
        let pattern = SymbolicSparseColMat::new_checked(n, n, col_ptr.clone(), None, row_idx);
        let symbolic = factorize_symbolic_cholesky(
            pattern.as_ref(),
            Side::Lower,
            SymmetricOrdering::Amd,
            CholeskySymbolicParams::default(),
        )
        .map_err(|e| GraphError::Linalg(format!("{e:?}")))?;
        let req = StackReq::any_of(&[
            symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default()),
            symbolic.solve_in_place_scratch::<f64>(max_rhs.max(1), Par::Seq),
        ]);
        let scratch = MemBuffer::try_new(req).map_err(|e| GraphError::Linalg(format!("{e:?}")))?;
        let l_values = vec![0.0; symbolic.len_val()];
        Ok(Self {
            n_blocks,
            col_ptr,
            lower_ptr,
            lower_rows,
            pattern,
            values: vec![0.0; nnz],
            damped: vec![0.0; nnz],
            symbolic,
            l_values,
            scratch,
        })
    }

    pub(crate) fn dim(&self) -> usize {
        self.n_blocks * B
    }

    /// The slot of the off-diagonal block coupling blocks `a ≠ b`.
    pub(crate) fn slot(&self, a: usize, b: usize) -> Option<OffDiagonalSlot> {
        let (r, c) = if a > b { (a, b) } else { (b, a) };
        if a == b || c >= self.n_blocks {
            return None;
        }
        let rows = &self.lower_rows[self.lower_ptr[c]..self.lower_ptr[c + 1]];
        rows.binary_search(&r).ok().map(|k| OffDiagonalSlot { row_block: r, col_block: c, k })
    }

    pub(crate) fn clear(&mut self) {
        self.values.fill(0.0);
    }

    /// Adds the lower triangle of `m` to diagonal block `b`.
    pub(crate) fn add_diagonal(&mut self, b: usize, m: &SMatrix<f64, B, B>) {
        for a in 0..B {
            let start = self.col_ptr[b * B + a];
            for r in a..B {
                self.values[start + r - a] += m[(r, a)];
            }
        }
    }

    /// Adds `m = H[row_block, col_block]` (row block below the diagonal) to its slot.
    pub(crate) fn add_off_diagonal(&mut self, slot: OffDiagonalSlot, m: &SMatrix<f64, B, B>) {
        let _ = slot.row_block;
        for a in 0..B {
            let start = self.col_ptr[slot.col_block * B + a] + (B - a) + slot.k * B;
            for r in 0..B {
                self.values[start + r] += m[(r, a)];
            }
        }
    }

    /// Adds `H[i, j]` for any `i ≠ j` (transposing when `i < j`).
    pub(crate) fn add_coupling(
        &mut self,
        slot: OffDiagonalSlot,
        i: usize,
        m_ij: &SMatrix<f64, B, B>,
    ) {
        if i == slot.row_block {
            self.add_off_diagonal(slot, m_ij);
        } else {
            self.add_off_diagonal(slot, &m_ij.transpose());
        }
    }

    /// The assembled diagonal entry of scalar row `c`.
    pub(crate) fn diagonal(&self, c: usize) -> f64 {
        self.values[self.col_ptr[c]]
    }

    /// Factorises `H + diag(extra)` where `extra[c] = damping(c, H_cc)`.
    pub(crate) fn factorize(
        &mut self,
        damping: impl Fn(usize, f64) -> f64,
    ) -> Result<(), GraphError> {
        self.damped.copy_from_slice(&self.values);
        for c in 0..self.dim() {
            let p = self.col_ptr[c];
            self.damped[p] += damping(c, self.values[p]);
        }
        let mat = SparseColMatRef::new(self.pattern.as_ref(), &self.damped);
        self.symbolic
            .factorize_numeric_llt(
                &mut self.l_values,
                mat,
                Side::Lower,
                LltRegularization::default(),
                Par::Seq,
                MemStack::new(&mut self.scratch),
                Default::default(),
            )
            .map(|_| ())
            .map_err(|e| GraphError::NotPositiveDefinite(format!("{e:?}")))
    }

    /// Solves `(H + damping) x = rhs` in place with the last factorisation.
    pub(crate) fn solve_in_place(&mut self, rhs: MatMut<'_, f64>) {
        let llt = LltRef::new(&self.symbolic, &self.l_values);
        llt.solve_in_place_with_conj(Conj::No, rhs, Par::Seq, MemStack::new(&mut self.scratch));
    }

    /// The assembled matrix as a dense (full, symmetric) nalgebra matrix, for small diagnostics.
    pub(crate) fn to_dense(&self) -> nalgebra::DMatrix<f64> {
        let n = self.dim();
        let mut m = nalgebra::DMatrix::zeros(n, n);
        let rows = self.pattern.row_idx();
        for c in 0..n {
            for p in self.col_ptr[c]..self.col_ptr[c + 1] {
                m[(rows[p], c)] = self.values[p];
                m[(c, rows[p])] = self.values[p];
            }
        }
        m
    }
}
