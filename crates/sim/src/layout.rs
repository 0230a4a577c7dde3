//! Floor plan of the warehouse: where the aisles, rack rows and walls are.
//!
//! World frame: x along the aisles, y across them, z up; the floor is z = 0. A *block* is a set of
//! `n` parallel aisles separated by rack rows: a single-depth row on each outside and back-to-back
//! double rows between aisles. The mapped block starts at the origin; the annex (same racks, never
//! visited by a mapping session) lies beyond the mapped block's east end wall.

use super::config::WorldConfig;

/// Which part of the building.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BlockKind {
    /// The area every mapping session drives through.
    Mapped,
    /// The unvisited area of out-of-map queries, built from the same rack template.
    Annex,
}

/// One block of aisles.
#[derive(Debug, Clone, PartialEq)]
pub struct Block {
    pub kind: BlockKind,
    /// x of the west end of the racks.
    pub x0: f64,
    pub aisles: usize,
}

/// An axis-aligned box a line of sight cannot pass through (one rack row).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Slab {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Slab {
    /// Whether the open segment `a → b` passes through the box (slab method).
    pub fn blocks(&self, a: &[f64; 3], b: &[f64; 3]) -> bool {
        // Fast reject: both ends on the same outer side of one of the box's faces.
        for k in 0..3 {
            if (a[k] <= self.min[k] && b[k] <= self.min[k])
                || (a[k] >= self.max[k] && b[k] >= self.max[k])
            {
                return false;
            }
        }
        let (mut t0, mut t1) = (1e-9, 1.0 - 1e-9);
        for k in 0..3 {
            let d = b[k] - a[k];
            if d.abs() < 1e-15 {
                if a[k] <= self.min[k] || a[k] >= self.max[k] {
                    return false;
                }
                continue;
            }
            let (mut ta, mut tb) = ((self.min[k] - a[k]) / d, (self.max[k] - a[k]) / d);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            t0 = f64::max(t0, ta);
            t1 = f64::min(t1, tb);
            if t0 >= t1 {
                return false;
            }
        }
        true
    }
}

/// Derived dimensions of the floor plan.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    pub bay_width: f64,
    pub aisle_width: f64,
    pub rack_depth: f64,
    pub rack_height: f64,
    pub cross_aisle_width: f64,
    pub bays: usize,
    pub blocks: Vec<Block>,
}

impl Layout {
    pub fn new(c: &WorldConfig) -> Layout {
        // The goods on the top level stand up to 0.85 m above its beam; the box covers them.
        let rack_height = c.shelf_heights.iter().cloned().fold(0.0, f64::max) + 0.9;
        let length = c.bays as f64 * c.bay_width;
        let mut blocks = vec![Block { kind: BlockKind::Mapped, x0: 0.0, aisles: c.aisles }];
        if c.annex_aisles > 0 {
            let x0 = length + 2.0 * c.cross_aisle_width + c.annex_gap;
            blocks.push(Block { kind: BlockKind::Annex, x0, aisles: c.annex_aisles });
        }
        Layout {
            bay_width: c.bay_width,
            aisle_width: c.aisle_width,
            rack_depth: c.rack_depth,
            rack_height,
            cross_aisle_width: c.cross_aisle_width,
            bays: c.bays,
            blocks,
        }
    }

    /// Length of the racks along x.
    pub fn length(&self) -> f64 {
        self.bays as f64 * self.bay_width
    }

    /// Distance between the centre lines of neighbouring aisles.
    pub fn aisle_pitch(&self) -> f64 {
        self.aisle_width + 2.0 * self.rack_depth
    }

    pub fn mapped(&self) -> &Block {
        &self.blocks[0]
    }

    pub fn annex(&self) -> Option<&Block> {
        self.blocks.iter().find(|b| b.kind == BlockKind::Annex)
    }

    /// y of the south (lower-y) rack face of aisle `a`.
    pub fn aisle_south_y(&self, a: usize) -> f64 {
        self.rack_depth + a as f64 * self.aisle_pitch()
    }

    pub fn aisle_centre_y(&self, a: usize) -> f64 {
        self.aisle_south_y(a) + 0.5 * self.aisle_width
    }

    /// y-range of rack row `j` (0 ..= aisles) of a block with `aisles` aisles.
    pub fn row_y_range(&self, j: usize, aisles: usize) -> (f64, f64) {
        if j == 0 {
            return (0.0, self.rack_depth);
        }
        let lo = self.aisle_south_y(j - 1) + self.aisle_width;
        let depth = if j == aisles { self.rack_depth } else { 2.0 * self.rack_depth };
        (lo, lo + depth)
    }

    /// Total y extent of a block.
    pub fn block_width(&self, aisles: usize) -> f64 {
        self.row_y_range(aisles, aisles).1
    }

    /// The rack rows of every block as occluding boxes, with a stable index per row.
    pub fn slabs(&self) -> Vec<Slab> {
        let mut out = Vec::new();
        for b in &self.blocks {
            for j in 0..=b.aisles {
                let (y0, y1) = self.row_y_range(j, b.aisles);
                out.push(Slab {
                    min: [b.x0, y0, 0.0],
                    max: [b.x0 + self.length(), y1, self.rack_height],
                });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_and_aisles_tile_the_block() {
        let c = WorldConfig::default();
        let l = Layout::new(&c);
        let n = c.aisles;
        for a in 0..n {
            let (_, row_hi) = l.row_y_range(a, n);
            let (next_lo, _) = l.row_y_range(a + 1, n);
            assert!((row_hi - l.aisle_south_y(a)).abs() < 1e-12);
            assert!((next_lo - row_hi - c.aisle_width).abs() < 1e-12);
        }
        assert!(
            (l.block_width(n) - (2.0 * n as f64 * c.rack_depth + n as f64 * c.aisle_width)).abs()
                < 1e-12
        );
    }

    #[test]
    fn slab_blocks_only_crossing_segments() {
        let s = Slab { min: [0.0, 1.0, 0.0], max: [10.0, 3.0, 3.0] };
        assert!(s.blocks(&[5.0, 0.0, 1.0], &[5.0, 4.0, 1.0]));
        assert!(!s.blocks(&[5.0, 0.0, 1.0], &[5.0, 0.9, 1.0]));
        assert!(!s.blocks(&[-1.0, 0.0, 1.0], &[-1.0, 4.0, 1.0]));
        assert!(!s.blocks(&[5.0, 0.0, 4.0], &[5.0, 4.0, 4.0]));
    }
}
