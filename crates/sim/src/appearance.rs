//! Appearance changes between sessions, and the *scene*: the landmarks as they are under one
//! appearance, grouped for fast visibility culling.
//!
//! Changes are seeded by the world seed and the appearance alone, not by the session, so two
//! `night` sessions see the same night: the map can learn it as an experience.

use std::collections::HashMap;
use std::fmt;
use std::str::FromStr;

use nalgebra::{Point3, Vector3};

use super::config::{AppearanceConfig, WorldConfig};
use super::rng::{SimRng, Stream};
use super::world::{Landmark, LandmarkId, LandmarkKind, World, template_landmark};

/// The look of the building during a session, relative to the base.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Appearance {
    /// The base appearance.
    Day,
    /// Artificial light: a fraction of the landmarks' descriptors change strongly.
    Night,
    /// Goods were moved: some rack landmarks are displaced along the rack, some vanish, new ones appear.
    PalletsMoved,
}

impl Appearance {
    pub const ALL: [Appearance; 3] = [Appearance::Day, Appearance::Night, Appearance::PalletsMoved];

    /// The label used in files and on the command line.
    pub fn label(&self) -> &'static str {
        match self {
            Appearance::Day => "day",
            Appearance::Night => "night",
            Appearance::PalletsMoved => "pallets_moved",
        }
    }
}

impl fmt::Display for Appearance {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.label())
    }
}

/// The error of parsing an unknown appearance name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown appearance {0:?} (expected day, night or pallets_moved)")]
pub struct UnknownAppearance(pub String);

impl FromStr for Appearance {
    type Err = UnknownAppearance;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Appearance::ALL
            .into_iter()
            .find(|a| a.label() == s)
            .ok_or_else(|| UnknownAppearance(s.to_string()))
    }
}

/// A culling group: landmarks `start..end` of the scene lie within `radius` of `centre`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Group {
    pub centre: Point3<f64>,
    pub radius: f64,
    /// When all members share one surface normal `n`: `(n, min nᵀp)`. A camera at `c` with
    /// `nᵀc ≤ min nᵀp` is behind every member's surface and sees none of them.
    pub facing: Option<(Vector3<f64>, f64)>,
    pub start: usize,
    pub end: usize,
}

/// The landmarks as they are under one appearance.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    pub appearance: Appearance,
    /// Sorted by group.
    pub landmarks: Vec<Landmark>,
    pub groups: Vec<Group>,
}

impl Scene {
    /// Apply `appearance` to the base world.
    pub fn new(
        world: &World,
        appearance: Appearance,
        ac: &AppearanceConfig,
        wc: &WorldConfig,
        seed: u64,
    ) -> Scene {
        let landmarks = match appearance {
            Appearance::Day => world.landmarks.clone(),
            Appearance::Night => night(world, ac, seed),
            Appearance::PalletsMoved => pallets_moved(world, ac, wc, seed),
        };
        Scene::from_landmarks(appearance, landmarks)
    }

    fn from_landmarks(appearance: Appearance, mut landmarks: Vec<Landmark>) -> Scene {
        landmarks.sort_by_key(|l| (l.group, l.id));
        let mut groups = Vec::new();
        let mut start = 0;
        while start < landmarks.len() {
            let g = landmarks[start].group;
            let end = start + landmarks[start..].iter().take_while(|l| l.group == g).count();
            let members = &landmarks[start..end];
            let sum = members.iter().fold(Vector3::zeros(), |acc, l| acc + l.position.coords);
            let centre = Point3::from(sum / members.len() as f64);
            let radius = members.iter().map(|l| (l.position - centre).norm()).fold(0.0, f64::max);
            let n = members[0].normal;
            let facing = members.iter().all(|l| (l.normal - n).norm() < 1e-12).then(|| {
                (n, members.iter().map(|l| n.dot(&l.position.coords)).fold(f64::INFINITY, f64::min))
            });
            groups.push(Group { centre, radius, facing, start, end });
            start = end;
        }
        Scene { appearance, landmarks, groups }
    }

    /// The landmark with this id, if it exists under this appearance.
    pub fn find(&self, id: LandmarkId) -> Option<&Landmark> {
        self.landmarks.iter().find(|l| l.id == id)
    }

    /// Index from landmark id to position in `landmarks`.
    pub fn index(&self) -> HashMap<LandmarkId, usize> {
        self.landmarks.iter().enumerate().map(|(i, l)| (l.id, i)).collect()
    }
}

fn night(world: &World, ac: &AppearanceConfig, seed: u64) -> Vec<Landmark> {
    let mut rng = SimRng::stream(seed, Stream::Appearance, 1);
    let mut out = world.landmarks.clone();
    for l in &mut out {
        if rng.chance(ac.night_changed_fraction) {
            rng.flip_bits(&mut l.descriptor, ac.night_flip_probability);
        }
    }
    out
}

fn pallets_moved(
    world: &World,
    ac: &AppearanceConfig,
    wc: &WorldConfig,
    seed: u64,
) -> Vec<Landmark> {
    let mut rng = SimRng::stream(seed, Stream::Appearance, 2);
    let mut out = Vec::with_capacity(world.landmarks.len());
    let mut rack_group = HashMap::new();
    let mut rack_row = HashMap::new();
    let mut rack_landmarks = 0usize;
    for l in &world.landmarks {
        let Some(rack_id) = l.kind.rack() else {
            out.push(l.clone());
            continue;
        };
        rack_landmarks += 1;
        rack_group.entry(rack_id).or_insert(l.group);
        rack_row.entry(rack_id).or_insert(l.row);
        let u = rng.uniform();
        if u < ac.vanished_fraction {
            continue;
        }
        let mut moved = l.clone();
        if u < ac.vanished_fraction + ac.moved_fraction {
            // Along the rack (its local x), 0.5–1 m either way, kept inside the row.
            let rack = world.rack(rack_id);
            let along = rack.pose * Vector3::x();
            let shift = rng.range(0.5, 1.0) * if rng.chance(0.5) { 1.0 } else { -1.0 };
            let block_x0 =
                world.layout.blocks.iter().find(|b| b.kind == rack.block).map_or(0.0, |b| b.x0);
            let mut p = l.position + along * shift;
            p.x = p.x.clamp(block_x0 + 0.02, block_x0 + world.layout.length() - 0.02);
            moved.position = p;
        }
        out.push(moved);
    }
    let new_count = (ac.new_fraction * rack_landmarks as f64).round() as usize;
    let first_new = world.landmarks.len() as u32;
    for k in 0..new_count {
        let rack = &world.racks[rng.below(world.racks.len())];
        let t = template_landmark(wc, &mut rng);
        out.push(Landmark {
            id: LandmarkId(first_new + k as u32),
            kind: LandmarkKind::New,
            position: rack.pose * t.local,
            normal: rack.pose * Vector3::z(),
            reference_direction: rack.pose * t.reference_local,
            descriptor: t.descriptor,
            viewpoint_seed: t.viewpoint_seed,
            orientation_deg: t.orientation_deg,
            size: t.size,
            row: rack_row.get(&rack.id).copied().flatten(),
            group: rack_group.get(&rack.id).copied().unwrap_or(0),
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SimConfig;

    #[test]
    fn appearance_labels_round_trip() {
        for a in Appearance::ALL {
            assert_eq!(a.label().parse::<Appearance>(), Ok(a));
        }
        assert!("dusk".parse::<Appearance>().is_err());
    }

    #[test]
    fn night_changes_the_configured_fraction_strongly() {
        let c = SimConfig::small();
        let w = World::generate(&c.world, 3);
        let s = Scene::new(&w, Appearance::Night, &c.appearance, &c.world, 3);
        let idx = s.index();
        let mut changed = 0;
        for l in &w.landmarks {
            let d = l.descriptor.distance(&s.landmarks[idx[&l.id]].descriptor);
            if d > 0 {
                changed += 1;
                assert!(d > 60, "a night change must be strong, got {d} bits");
            }
        }
        let f = changed as f64 / w.landmarks.len() as f64;
        assert!((f - c.appearance.night_changed_fraction).abs() < 0.03, "{f}");
    }

    #[test]
    fn pallets_moved_moves_removes_and_adds() {
        let c = SimConfig::small();
        let w = World::generate(&c.world, 3);
        let s = Scene::new(&w, Appearance::PalletsMoved, &c.appearance, &c.world, 3);
        let idx = s.index();
        let (mut moved, mut gone, mut total) = (0, 0, 0);
        for l in w.landmarks.iter().filter(|l| l.kind.rack().is_some()) {
            total += 1;
            match idx.get(&l.id) {
                None => gone += 1,
                Some(&i) => {
                    let d = (s.landmarks[i].position - l.position).norm();
                    if d > 1e-9 {
                        moved += 1;
                        assert!(d <= 1.0 + 1e-9, "moved {d} m");
                    }
                }
            }
        }
        let new = s.landmarks.iter().filter(|l| l.kind == LandmarkKind::New).count();
        let f = |n: usize| n as f64 / total as f64;
        assert!((f(gone) - c.appearance.vanished_fraction).abs() < 0.03);
        assert!((f(moved) - c.appearance.moved_fraction).abs() < 0.04);
        assert!((f(new) - c.appearance.new_fraction).abs() < 0.01);
        for g in &s.groups {
            for l in &s.landmarks[g.start..g.end] {
                assert!((l.position - g.centre).norm() <= g.radius + 1e-9);
            }
        }
    }
}
