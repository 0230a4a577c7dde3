//! The landmarks of the warehouse in its base (`day`) appearance.
//!
//! Perceptual aliasing is built in on purpose: every rack bay is an instance of one *template* — the
//! same goods on the same shelves — so a fraction `1 − unique_fraction` of each rack's landmarks has
//! the same position in the rack's own frame and the same descriptor as in every other rack. Only the
//! unique fraction (labels, damage, odd boxes), the floor, the end walls and the aisle-end markers
//! tell places apart. That is the condition a warehouse relocalizer has to survive.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::config::WorldConfig;
use super::layout::{BlockKind, Layout, Slab};
use super::rng::{SimRng, Stream};
use lifemap_geometry::features::Descriptor;

/// Identity of a physical landmark across all sessions and appearances (ground truth only; the
/// robots' files carry their own session-local ids).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct LandmarkId(pub u32);

/// Index of a rack bay face in [`World::racks`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct RackId(pub u32);

/// Where a landmark comes from, which decides whether it is aliased.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LandmarkKind {
    /// Instance `index` of the shared rack template in `rack`: aliased with every other rack.
    Template { rack: RackId, index: u16 },
    /// Unique to `rack`.
    RackUnique { rack: RackId },
    /// Floor marking.
    Floor,
    /// On an end wall.
    Wall,
    /// Aisle-end sign on a rack row's end face.
    Marker,
    /// Appeared after the base appearance (`pallets_moved`).
    New,
}

impl LandmarkKind {
    pub fn rack(&self) -> Option<RackId> {
        match *self {
            LandmarkKind::Template { rack, .. } | LandmarkKind::RackUnique { rack } => Some(rack),
            _ => None,
        }
    }
}

/// A 3-D point feature with the appearance a detector would describe it by.
#[derive(Debug, Clone, PartialEq)]
pub struct Landmark {
    pub id: LandmarkId,
    pub kind: LandmarkKind,
    pub position: Point3<f64>,
    /// Outward normal of the surface it lies on; it is only visible from the front.
    pub normal: Vector3<f64>,
    /// Viewing direction (landmark → camera) at which `descriptor` is exact; the detector's bit
    /// flips grow with the angle from it.
    pub reference_direction: Vector3<f64>,
    pub descriptor: Descriptor,
    /// Seeds the landmark's per-bit viewpoint sensitivity (see `observe`); shared by all instances
    /// of a template landmark, so aliased landmarks also change alike with viewpoint.
    pub viewpoint_seed: u64,
    /// Dominant gradient orientation in the image when the camera is upright, degrees [0, 360).
    pub orientation_deg: f64,
    /// Physical size of the patch, metres (decides the ORB octave at a distance).
    pub size: f64,
    /// Rack row it sits in (exempt from that row's occlusion box), index into [`World::slabs`].
    pub row: Option<u16>,
    /// Culling group (one per rack face, floor cell, wall panel or row end).
    pub group: u32,
}

/// One rack bay face. Its frame has x to the right as seen from the aisle, y up, z the face normal
/// pointing into the aisle, origin at the bottom-left corner of the face.
#[derive(Debug, Clone, PartialEq)]
pub struct Rack {
    pub id: RackId,
    pub block: BlockKind,
    /// Aisle (within its block) the face looks into.
    pub aisle: usize,
    pub bay: usize,
    /// `T_world←rack`.
    pub pose: Isometry3<f64>,
}

/// A landmark of the rack template, in rack coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct TemplateLandmark {
    pub local: Point3<f64>,
    pub reference_local: Vector3<f64>,
    pub descriptor: Descriptor,
    pub viewpoint_seed: u64,
    pub orientation_deg: f64,
    pub size: f64,
}

/// The simulated building in its base appearance.
#[derive(Debug, Clone, PartialEq)]
pub struct World {
    pub layout: Layout,
    pub slabs: Vec<Slab>,
    pub racks: Vec<Rack>,
    pub template: Vec<TemplateLandmark>,
    pub landmarks: Vec<Landmark>,
    /// Number of culling groups (`group` < this).
    pub groups: u32,
}

impl World {
    pub fn rack(&self, id: RackId) -> &Rack {
        &self.racks[id.0 as usize]
    }

    /// Build the base world from the configuration and the seed.
    pub fn generate(c: &WorldConfig, seed: u64) -> World {
        let layout = Layout::new(c);
        let slabs = layout.slabs();
        let mut rng = SimRng::stream(seed, Stream::World, 0);
        let n_template = ((1.0 - c.unique_fraction) * c.landmarks_per_bay as f64).round() as usize;
        let n_unique = c.landmarks_per_bay - n_template;
        let template: Vec<TemplateLandmark> =
            (0..n_template).map(|_| template_landmark(c, &mut rng)).collect();

        let mut b = Builder { landmarks: Vec::new(), group: 0 };
        let mut racks = Vec::new();
        let mut slab_base = 0u16;
        for block in &layout.blocks {
            for a in 0..block.aisles {
                // South face of aisle a (row a's north face, normal +y) and north face (row a+1, normal −y).
                for (row, y, normal_y) in [
                    (a, layout.aisle_south_y(a), 1.0),
                    (a + 1, layout.aisle_south_y(a) + c.aisle_width, -1.0),
                ] {
                    for bay in 0..c.bays {
                        let id = RackId(racks.len() as u32);
                        let x_left = if normal_y > 0.0 {
                            block.x0 + (bay + 1) as f64 * c.bay_width
                        } else {
                            block.x0 + bay as f64 * c.bay_width
                        };
                        let right = Vector3::new(-normal_y, 0.0, 0.0);
                        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
                            right,
                            Vector3::z(),
                            Vector3::new(0.0, normal_y, 0.0),
                        ]));
                        let pose = Isometry3::from_parts(
                            Translation3::new(x_left, y, 0.0),
                            UnitQuaternion::from_rotation_matrix(&rot),
                        );
                        let rack = Rack { id, block: block.kind, aisle: a, bay, pose };
                        let row_index = Some(slab_base + row as u16);
                        for (index, t) in template.iter().enumerate() {
                            b.push(Landmark {
                                id: LandmarkId(0),
                                kind: LandmarkKind::Template { rack: id, index: index as u16 },
                                position: pose * t.local,
                                normal: pose * Vector3::z(),
                                reference_direction: pose * t.reference_local,
                                descriptor: t.descriptor,
                                viewpoint_seed: t.viewpoint_seed,
                                orientation_deg: t.orientation_deg,
                                size: t.size,
                                row: row_index,
                                group: 0,
                            });
                        }
                        for _ in 0..n_unique {
                            let t = template_landmark(c, &mut rng);
                            b.push(Landmark {
                                id: LandmarkId(0),
                                kind: LandmarkKind::RackUnique { rack: id },
                                position: pose * t.local,
                                normal: pose * Vector3::z(),
                                reference_direction: pose * t.reference_local,
                                descriptor: t.descriptor,
                                viewpoint_seed: t.viewpoint_seed,
                                orientation_deg: t.orientation_deg,
                                size: t.size,
                                row: row_index,
                                group: 0,
                            });
                        }
                        b.next_group();
                        racks.push(rack);
                    }
                }
            }
            add_fixtures(&mut b, &layout, block.x0, block.aisles, slab_base, c, &mut rng);
            slab_base += (block.aisles + 1) as u16;
        }
        let groups = b.group;
        World { layout, slabs, racks, template, landmarks: b.landmarks, groups }
    }
}

struct Builder {
    landmarks: Vec<Landmark>,
    group: u32,
}

impl Builder {
    fn push(&mut self, mut l: Landmark) {
        l.id = LandmarkId(self.landmarks.len() as u32);
        l.group = self.group;
        self.landmarks.push(l);
    }
    fn next_group(&mut self) {
        self.group += 1;
    }
}

/// A random landmark of a rack face in rack coordinates: goods standing on a shelf level (set back
/// up to 0.4 m into the rack) or a feature on a beam (on the face plane).
pub(crate) fn template_landmark(c: &WorldConfig, rng: &mut SimRng) -> TemplateLandmark {
    let levels = &c.shelf_heights;
    let level = rng.below(levels.len());
    let base = levels[level];
    let top = levels.get(level + 1).copied().unwrap_or(base + 0.85);
    let (v, w) = if rng.chance(0.25) {
        (base + rng.gaussian(0.03), 0.0)
    } else {
        (rng.range(base + 0.02, base + 0.9 * (top - base)), -rng.range(0.0, 0.4))
    };
    let u = rng.range(0.03, c.bay_width - 0.03);
    TemplateLandmark {
        local: Point3::new(u, v.max(0.01), w),
        reference_local: reference_direction(rng),
        descriptor: rng.descriptor(),
        viewpoint_seed: rng.next_u64(),
        orientation_deg: rng.range(0.0, 360.0),
        size: rng.range(0.04, 0.3),
    }
}

/// A direction within ±25° yaw and ±15° pitch of the local normal (0, 0, 1): the viewpoint the
/// descriptor was "learned" from is roughly, not exactly, head-on.
fn reference_direction(rng: &mut SimRng) -> Vector3<f64> {
    let yaw = rng.range(-25.0, 25.0f64).to_radians();
    let pitch = rng.range(-15.0, 15.0f64).to_radians();
    Vector3::new(yaw.sin() * pitch.cos(), pitch.sin(), yaw.cos() * pitch.cos())
}

/// A landmark on a planar fixture (floor, wall, marker) with a given normal.
fn fixture(
    kind: LandmarkKind,
    position: Point3<f64>,
    normal: Vector3<f64>,
    rng: &mut SimRng,
) -> Landmark {
    // Reference direction: the normal tilted by up to ~25° in a random direction.
    let tangent = if normal.z.abs() > 0.9 { Vector3::x() } else { Vector3::z() };
    let t1 = normal.cross(&tangent).normalize();
    let t2 = normal.cross(&t1);
    let a = rng.range(0.0, std::f64::consts::TAU);
    let tilt = rng.range(0.0, 25.0f64).to_radians();
    let reference = (normal * tilt.cos() + (t1 * a.cos() + t2 * a.sin()) * tilt.sin()).normalize();
    Landmark {
        id: LandmarkId(0),
        kind,
        position,
        normal,
        reference_direction: reference,
        descriptor: rng.descriptor(),
        viewpoint_seed: rng.next_u64(),
        orientation_deg: rng.range(0.0, 360.0),
        size: rng.range(0.05, 0.4),
        row: None,
        group: 0,
    }
}

/// Floor markings, end walls and aisle-end markers of one block (all unique).
fn add_fixtures(
    b: &mut Builder,
    layout: &Layout,
    x0: f64,
    aisles: usize,
    slab_base: u16,
    c: &WorldConfig,
    rng: &mut SimRng,
) {
    let length = layout.length();
    let width = layout.block_width(aisles);
    let cross = layout.cross_aisle_width;
    let cell = 2.0;
    // Floor: the aisles and the cross-aisles at both ends, in 2 m cells.
    let mut floor_areas: Vec<(f64, f64, f64, f64)> = (0..aisles)
        .map(|a| {
            (x0, x0 + length, layout.aisle_south_y(a), layout.aisle_south_y(a) + layout.aisle_width)
        })
        .collect();
    floor_areas.push((x0 - cross, x0, 0.0, width));
    floor_areas.push((x0 + length, x0 + length + cross, 0.0, width));
    for (xa, xb, ya, yb) in floor_areas {
        let nx = ((xb - xa) / cell).ceil().max(1.0) as usize;
        let ny = ((yb - ya) / cell).ceil().max(1.0) as usize;
        let (dx, dy) = ((xb - xa) / nx as f64, (yb - ya) / ny as f64);
        for i in 0..nx {
            for j in 0..ny {
                let count = poisson_count(c.floor_density * dx * dy, rng);
                for _ in 0..count {
                    let p = Point3::new(
                        rng.range(xa + i as f64 * dx, xa + (i + 1) as f64 * dx),
                        rng.range(ya + j as f64 * dy, ya + (j + 1) as f64 * dy),
                        0.0,
                    );
                    b.push(fixture(LandmarkKind::Floor, p, Vector3::z(), rng));
                }
                b.next_group();
            }
        }
    }
    // End walls at the far side of both cross-aisles, 4 m high, in 2 m panels.
    let wall_height = 4.0;
    for (x, nx) in [(x0 - cross, 1.0), (x0 + length + cross, -1.0)] {
        let panels = (width / cell).ceil().max(1.0) as usize;
        let dy = width / panels as f64;
        for j in 0..panels {
            let count = poisson_count(c.wall_density * dy * wall_height, rng);
            for _ in 0..count {
                let p = Point3::new(
                    x,
                    rng.range(j as f64 * dy, (j + 1) as f64 * dy),
                    rng.range(0.0, wall_height),
                );
                b.push(fixture(LandmarkKind::Wall, p, Vector3::new(nx, 0.0, 0.0), rng));
            }
            b.next_group();
        }
    }
    // Aisle-end signs on both end faces of every rack row.
    for j in 0..=aisles {
        let (y0, y1) = layout.row_y_range(j, aisles);
        for (x, nx) in [(x0, -1.0), (x0 + length, 1.0)] {
            for _ in 0..c.markers_per_row_end {
                let p = Point3::new(x, rng.range(y0, y1), rng.range(0.4, 2.4));
                let mut l = fixture(LandmarkKind::Marker, p, Vector3::new(nx, 0.0, 0.0), rng);
                l.row = Some(slab_base + j as u16);
                b.push(l);
            }
            b.next_group();
        }
    }
}

/// A Poisson variate by inversion (means here are small, < 100).
pub(crate) fn poisson_count(mean: f64, rng: &mut SimRng) -> usize {
    if mean <= 0.0 {
        return 0;
    }
    if mean > 200.0 {
        return (mean + mean.sqrt() * rng.normal()).round().max(0.0) as usize;
    }
    let limit = (-mean).exp();
    let mut k = 0;
    let mut p = rng.uniform();
    while p > limit {
        k += 1;
        p *= rng.uniform();
    }
    k
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    fn world() -> World {
        World::generate(&super::super::config::SimConfig::small().world, 42)
    }

    #[test]
    fn template_landmarks_are_shared_between_racks() {
        let w = world();
        let n_racks = w.racks.len();
        assert!(n_racks >= 4);
        // Template instance `index` in every rack: same descriptor, same bay-local position.
        let mut by_index: HashMap<u16, Vec<&Landmark>> = HashMap::new();
        for l in &w.landmarks {
            if let LandmarkKind::Template { index, .. } = l.kind {
                by_index.entry(index).or_default().push(l);
            }
        }
        assert_eq!(by_index.len(), w.template.len());
        for (index, ls) in &by_index {
            assert_eq!(ls.len(), n_racks, "template {index} must appear once in every rack");
            let t = &w.template[*index as usize];
            for l in ls {
                let rack = w.rack(l.kind.rack().unwrap());
                let local = rack.pose.inverse() * l.position;
                assert!((local - t.local).norm() < 1e-9, "bay-local position differs");
                assert_eq!(l.descriptor, t.descriptor);
            }
            // Different racks → different world positions (the aliasing is real, not duplication).
            assert!((ls[0].position - ls[1].position).norm() > 0.5);
        }
    }

    #[test]
    fn unique_fraction_is_respected_and_unique_descriptors_are_distinct() {
        let c = super::super::config::SimConfig::small().world;
        let w = World::generate(&c, 42);
        let rack0 = RackId(0);
        let unique: Vec<&Landmark> = w
            .landmarks
            .iter()
            .filter(|l| l.kind == LandmarkKind::RackUnique { rack: rack0 })
            .collect();
        let expected = c.landmarks_per_bay
            - ((1.0 - c.unique_fraction) * c.landmarks_per_bay as f64).round() as usize;
        assert_eq!(unique.len(), expected);
        let mut all: Vec<Descriptor> = w
            .landmarks
            .iter()
            .filter(|l| !matches!(l.kind, LandmarkKind::Template { .. }))
            .map(|l| l.descriptor)
            .collect();
        all.extend(w.template.iter().map(|t| t.descriptor));
        let n = all.len();
        all.sort_by_key(|d| d.0);
        all.dedup();
        assert_eq!(all.len(), n, "unique and template descriptors must all differ");
        // Random 256-bit descriptors are ~128 bits apart: no accidental near-aliases.
        let d = unique[0].descriptor.distance(&unique[1].descriptor);
        assert!(d > 80, "{d}");
    }

    #[test]
    fn rack_frames_are_right_handed_and_face_the_aisle() {
        let w = world();
        for r in &w.racks {
            let m = r.pose.rotation.to_rotation_matrix();
            assert!((m.matrix().determinant() - 1.0).abs() < 1e-12);
            let normal = r.pose * Vector3::z();
            let centre = r.pose * Point3::new(0.6, 1.0, 0.0);
            let aisle_y = w.layout.aisle_centre_y(r.aisle);
            assert!(
                normal.dot(&Vector3::new(0.0, aisle_y - centre.y, 0.0)) > 0.0,
                "rack {:?} faces away",
                r.id
            );
        }
    }

    #[test]
    fn groups_are_sorted() {
        let w = world();
        for pair in w.landmarks.windows(2) {
            assert!(pair[1].group >= pair[0].group);
        }
        assert!(w.landmarks.iter().all(|l| l.group < w.groups));
    }
}
