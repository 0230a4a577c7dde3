//! ORB-SLAM's quadtree keypoint distribution (`ORBextractor::DistributeOctTree`).
//!
//! Taking the N strongest corners clusters features on a few highly textured objects, which
//! starves pose estimation and place recognition elsewhere. The quadtree instead splits the
//! level into cells breadth-first until there are about N non-empty cells, then keeps the
//! strongest corner of each cell — spatially uniform features with locally strong corners.
//! When a full breadth-first round would overshoot N, the remaining splits go to the most
//! populated cells first (ORB-SLAM's final phase).

use std::collections::BinaryHeap;

/// A candidate to distribute: level pixel position and ranking response (higher is better).
#[derive(Debug, Clone, Copy)]
pub struct Candidate {
    pub x: f32,
    pub y: f32,
    pub response: f32,
}

/// Axis-aligned region `[x0, x1) × [y0, y1)`.
#[derive(Debug, Clone, Copy)]
pub struct Region {
    pub x0: f32,
    pub y0: f32,
    pub x1: f32,
    pub y1: f32,
}

#[derive(Debug)]
struct Node {
    region: Region,
    members: Vec<u32>,
}

impl Node {
    /// A node can be split while it holds ≥ 2 points and is wider or taller than a pixel
    /// (candidates sit on distinct integer pixels, so this always separates them eventually;
    /// the size guard only protects against duplicated input).
    fn splittable(&self) -> bool {
        self.members.len() > 1
            && (self.region.x1 - self.region.x0 > 1.0 || self.region.y1 - self.region.y0 > 1.0)
    }

    fn split(self, cands: &[Candidate]) -> impl Iterator<Item = Node> {
        let r = self.region;
        let mx = r.x0 + ((r.x1 - r.x0) / 2.0).ceil();
        let my = r.y0 + ((r.y1 - r.y0) / 2.0).ceil();
        let quads = [
            Region { x0: r.x0, y0: r.y0, x1: mx, y1: my },
            Region { x0: mx, y0: r.y0, x1: r.x1, y1: my },
            Region { x0: r.x0, y0: my, x1: mx, y1: r.y1 },
            Region { x0: mx, y0: my, x1: r.x1, y1: r.y1 },
        ];
        let mut children: [Vec<u32>; 4] = Default::default();
        for &m in &self.members {
            let c = cands[m as usize];
            let q = usize::from(c.x >= mx) + 2 * usize::from(c.y >= my);
            children[q].push(m);
        }
        quads
            .into_iter()
            .zip(children)
            .filter(|(_, m)| !m.is_empty())
            .map(|(region, members)| Node { region, members })
    }

    fn best(&self, cands: &[Candidate]) -> Option<u32> {
        self.members
            .iter()
            .copied()
            .max_by(|&a, &b| cands[a as usize].response.total_cmp(&cands[b as usize].response))
    }
}

/// Max-heap entry for the final "largest cell first" phase.
struct BySize(Node);
impl PartialEq for BySize {
    fn eq(&self, o: &Self) -> bool {
        self.0.members.len() == o.0.members.len()
    }
}
impl Eq for BySize {}
impl PartialOrd for BySize {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for BySize {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        self.0.members.len().cmp(&o.0.members.len())
    }
}

/// Indices into `cands` of the kept corners (one per final cell, at most ~`target`).
/// Candidates outside `region` are assigned to the nearest initial column/row cell.
pub fn distribute_quadtree(cands: &[Candidate], region: Region, target: usize) -> Vec<usize> {
    if cands.is_empty() || target == 0 {
        return Vec::new();
    }
    let (w, h) = (region.x1 - region.x0, region.y1 - region.y0);
    // Start from roughly square cells: round(w / h) columns (ORB-SLAM's nIni).
    let n_ini = ((w / h.max(1.0)).round() as usize).max(1);
    let col_w = w / n_ini as f32;
    let mut roots: Vec<Vec<u32>> = vec![Vec::new(); n_ini];
    for (i, c) in cands.iter().enumerate() {
        let col = (((c.x - region.x0) / col_w).floor().max(0.0) as usize).min(n_ini - 1);
        roots[col].push(i as u32);
    }
    let mut nodes: Vec<Node> = roots
        .into_iter()
        .enumerate()
        .filter(|(_, m)| !m.is_empty())
        .map(|(i, members)| Node {
            region: Region {
                x0: region.x0 + col_w * i as f32,
                x1: region.x0 + col_w * (i + 1) as f32,
                y0: region.y0,
                y1: region.y1,
            },
            members,
        })
        .collect();

    loop {
        let before = nodes.len();
        let expandable = nodes.iter().filter(|n| n.splittable()).count();
        if nodes.len() >= target || expandable == 0 {
            break;
        }
        if nodes.len() + 3 * expandable > target {
            // A full round would overshoot: split the most populated cells one at a time.
            let (mut done, todo): (Vec<Node>, Vec<Node>) =
                nodes.into_iter().partition(|n| !n.splittable());
            let mut heap: BinaryHeap<BySize> = todo.into_iter().map(BySize).collect();
            while done.len() + heap.len() < target {
                let Some(BySize(node)) = heap.pop() else {
                    break;
                };
                for child in node.split(cands) {
                    if child.splittable() { heap.push(BySize(child)) } else { done.push(child) }
                }
            }
            done.extend(heap.into_iter().map(|b| b.0));
            nodes = done;
            break;
        }
        nodes = nodes
            .into_iter()
            .flat_map(|n| -> Box<dyn Iterator<Item = Node>> {
                if n.splittable() { Box::new(n.split(cands)) } else { Box::new(std::iter::once(n)) }
            })
            .collect();
        if nodes.len() == before {
            break;
        }
    }
    nodes.iter().filter_map(|n| n.best(cands)).map(|i| i as usize).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_cands(n: usize, step: f32) -> Vec<Candidate> {
        (0..n * n)
            .map(|i| Candidate {
                x: (i % n) as f32 * step + 0.5,
                y: (i / n) as f32 * step + 0.5,
                response: i as f32,
            })
            .collect()
    }

    #[test]
    fn keeps_about_target_and_each_index_once() {
        let c = grid_cands(40, 10.0);
        let region = Region { x0: 0.0, y0: 0.0, x1: 400.0, y1: 400.0 };
        for target in [1, 7, 100, 333, 1600, 5000] {
            let kept = distribute_quadtree(&c, region, target);
            let mut s = kept.clone();
            s.sort_unstable();
            s.dedup();
            assert_eq!(s.len(), kept.len());
            let expect = target.min(c.len());
            assert!(
                kept.len() >= expect && kept.len() <= expect + 3,
                "target {target}: {}",
                kept.len()
            );
        }
    }

    #[test]
    fn dense_cluster_does_not_take_all_features() {
        // 1000 strong points packed in one corner, 100 weak ones spread out.
        let mut c: Vec<Candidate> = (0..1000)
            .map(|i| Candidate { x: (i % 40) as f32, y: (i / 40) as f32, response: 100.0 })
            .collect();
        c.extend((0..100).map(|i| Candidate {
            x: 100.0 + (i % 10) as f32 * 30.0,
            y: 100.0 + (i / 10) as f32 * 30.0,
            response: 1.0,
        }));
        let region = Region { x0: 0.0, y0: 0.0, x1: 400.0, y1: 400.0 };
        let kept = distribute_quadtree(&c, region, 100);
        let weak = kept.iter().filter(|&&i| i >= 1000).count();
        // Strongest-first selection would keep none of them.
        assert!(weak >= 30, "only {weak} of the spread-out corners kept");
    }

    #[test]
    fn best_response_wins_inside_a_cell() {
        let c = vec![
            Candidate { x: 1.0, y: 1.0, response: 0.5 },
            Candidate { x: 2.0, y: 2.0, response: 2.0 },
            Candidate { x: 3.0, y: 1.0, response: 1.0 },
        ];
        let kept = distribute_quadtree(&c, Region { x0: 0.0, y0: 0.0, x1: 100.0, y1: 100.0 }, 1);
        assert_eq!(kept, vec![1]);
    }
}
