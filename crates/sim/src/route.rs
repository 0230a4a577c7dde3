//! The robot's route: a closed lawn-mower loop through all aisles of the mapped block, driven as
//! small steps of constant curvature (the form wheel odometry reports motion in).

use std::f64::consts::{FRAC_PI_2, PI};

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::layout::Layout;
use lifemap_geometry::geometry::Pose;
use lifemap_geometry::geometry::se3::from_se2;

/// A planar pose of the robot base: position on the floor and heading (x forward, y left, z up).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose2 {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

impl Pose2 {
    pub fn new(x: f64, y: f64, theta: f64) -> Pose2 {
        Pose2 { x, y, theta }
    }

    /// Drive `ds` metres while turning by `dtheta` at constant curvature (exact arc integration, so
    /// the drift of a constant heading bias has its closed form).
    pub fn advance(&self, ds: f64, dtheta: f64) -> Pose2 {
        let (x, y, t) = (self.x, self.y, self.theta);
        if dtheta.abs() < 1e-12 {
            return Pose2::new(x + ds * t.cos(), y + ds * t.sin(), t);
        }
        let r = ds / dtheta;
        let t1 = t + dtheta;
        Pose2::new(x + r * (t1.sin() - t.sin()), y - r * (t1.cos() - t.cos()), t1)
    }

    /// Move `lateral` metres to the left of the heading.
    pub fn shifted_left(&self, lateral: f64) -> Pose2 {
        Pose2::new(
            self.x - lateral * self.theta.sin(),
            self.y + lateral * self.theta.cos(),
            self.theta,
        )
    }

    pub fn to_pose(&self) -> Pose {
        from_se2(self.x, self.y, self.theta)
    }
}

/// One piece of the route.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Segment {
    Straight {
        length: f64,
    },
    /// Circular arc; positive `angle` turns left.
    Arc {
        radius: f64,
        angle: f64,
    },
    /// Rotation in place (differential drive); positive turns left.
    Turn {
        angle: f64,
    },
}

/// One motion increment as the wheels see it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    pub ds: f64,
    pub dtheta: f64,
}

/// A straight drive along an aisle of the route (where in-map queries are taken).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AisleSpan {
    pub start: Pose2,
    pub length: f64,
    pub aisle: usize,
}

/// One lap of the loop, starting and ending at `start`.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    pub start: Pose2,
    pub segments: Vec<Segment>,
    pub aisle_spans: Vec<AisleSpan>,
}

impl Route {
    /// Lawn-mower loop: up aisle 0, U-turn through the cross-aisle into aisle 1, down aisle 1, ...,
    /// then back to the dock at the west mouth of aisle 0 (through the cross-aisle, and for an odd
    /// number of aisles back down aisle 0 with a turn in place at the end).
    pub fn lawn_mower(layout: &Layout, aisles: usize, turn_radius: f64) -> Route {
        let l = layout.length();
        let pitch = layout.aisle_pitch();
        let r = turn_radius;
        let start = Pose2::new(0.0, layout.aisle_centre_y(0), 0.0);
        let mut segments = Vec::new();
        let mut spans = Vec::new();
        let mut at = start;
        let mut push = |s: Segment, at: &mut Pose2, aisle: Option<usize>| {
            if let (Segment::Straight { length }, Some(aisle)) = (s, aisle) {
                spans.push(AisleSpan { start: *at, length, aisle });
            }
            for st in steps_of(&s, f64::INFINITY, f64::INFINITY) {
                *at = at.advance(st.ds, st.dtheta);
            }
            segments.push(s);
        };
        for a in 0..aisles {
            push(Segment::Straight { length: l }, &mut at, Some(a));
            if a + 1 < aisles {
                let side = if a % 2 == 0 { 1.0 } else { -1.0 };
                push(Segment::Arc { radius: r, angle: side * FRAC_PI_2 }, &mut at, None);
                push(Segment::Straight { length: pitch - 2.0 * r }, &mut at, None);
                push(Segment::Arc { radius: r, angle: side * FRAC_PI_2 }, &mut at, None);
            }
        }
        let back = (aisles - 1) as f64 * pitch;
        if aisles.is_multiple_of(2) {
            push(Segment::Arc { radius: r, angle: FRAC_PI_2 }, &mut at, None);
            push(Segment::Straight { length: back - 2.0 * r }, &mut at, None);
            push(Segment::Arc { radius: r, angle: FRAC_PI_2 }, &mut at, None);
        } else {
            if aisles == 1 {
                push(Segment::Turn { angle: PI }, &mut at, None);
            } else {
                push(Segment::Arc { radius: r, angle: -FRAC_PI_2 }, &mut at, None);
                push(Segment::Straight { length: back - 2.0 * r }, &mut at, None);
                push(Segment::Arc { radius: r, angle: -FRAC_PI_2 }, &mut at, None);
            }
            push(Segment::Straight { length: l }, &mut at, Some(0));
            push(Segment::Turn { angle: PI }, &mut at, None);
        }
        Route { start, segments, aisle_spans: spans }
    }

    /// The lap as steps of at most `max_ds` metres and `max_dtheta` radians.
    pub fn steps(&self, max_ds: f64, max_dtheta: f64) -> Vec<Step> {
        self.segments.iter().flat_map(|s| steps_of(s, max_ds, max_dtheta)).collect()
    }

    /// Path length of one lap.
    pub fn length(&self) -> f64 {
        self.segments
            .iter()
            .map(|s| match *s {
                Segment::Straight { length } => length,
                Segment::Arc { radius, angle } => radius * angle.abs(),
                Segment::Turn { .. } => 0.0,
            })
            .sum()
    }
}

/// Split a segment into equal steps no longer than the limits.
fn steps_of(s: &Segment, max_ds: f64, max_dtheta: f64) -> Vec<Step> {
    let (ds, dtheta) = match *s {
        Segment::Straight { length } => (length, 0.0),
        Segment::Arc { radius, angle } => (radius * angle.abs(), angle),
        Segment::Turn { angle } => (0.0, angle),
    };
    let n = f64::max((ds / max_ds).ceil(), (dtheta.abs() / max_dtheta).ceil()).max(1.0) as usize;
    vec![Step { ds: ds / n as f64, dtheta: dtheta / n as f64 }; n]
}

/// `T_base←camera` of a camera `height` above the floor, yawed `yaw` (radians, left positive) from
/// the robot's forward axis, optical axis horizontal and image rows level with the floor.
pub fn camera_mount(height: f64, yaw: f64) -> Pose {
    // Camera axes in the base frame when looking forward: x_cam = −y_base (right), y_cam = −z_base
    // (down), z_cam = x_base (forward).
    let forward = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[
        -Vector3::y(),
        -Vector3::z(),
        Vector3::x(),
    ]));
    let yawed = Rotation3::from_axis_angle(&Vector3::z_axis(), yaw) * forward;
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, height),
        UnitQuaternion::from_rotation_matrix(&yawed),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::WorldConfig;
    use nalgebra::Point3;

    fn end_of_lap(aisles: usize) -> (Pose2, Pose2) {
        let c = WorldConfig { aisles, ..WorldConfig::default() };
        let layout = Layout::new(&c);
        let route = Route::lawn_mower(&layout, aisles, 1.0);
        let mut p = route.start;
        for s in route.steps(0.05, 0.05) {
            p = p.advance(s.ds, s.dtheta);
        }
        (route.start, p)
    }

    #[test]
    fn the_lap_is_closed_for_even_and_odd_aisle_counts() {
        for aisles in [1, 2, 3, 4, 5] {
            let (s, e) = end_of_lap(aisles);
            assert!(
                (s.x - e.x).abs() < 1e-9 && (s.y - e.y).abs() < 1e-9,
                "{aisles}: {s:?} vs {e:?}"
            );
            let dt = (e.theta - s.theta).rem_euclid(std::f64::consts::TAU);
            assert!(dt < 1e-9 || (std::f64::consts::TAU - dt) < 1e-9, "{aisles}: heading {dt}");
        }
    }

    #[test]
    fn arc_integration_is_exact() {
        // A quarter circle of radius 2 to the left ends at (2, 2) heading +y.
        let p = Pose2::new(0.0, 0.0, 0.0).advance(std::f64::consts::PI, FRAC_PI_2);
        assert!((p.x - 2.0).abs() < 1e-12 && (p.y - 2.0).abs() < 1e-12);
    }

    #[test]
    fn camera_mount_looks_left_of_forward() {
        let m = camera_mount(1.0, 60f64.to_radians());
        let axis = m.rotation * Vector3::z();
        assert!((axis - Vector3::new(0.5, 3f64.sqrt() / 2.0, 0.0)).norm() < 1e-12);
        let down = m.rotation * Vector3::y();
        assert!((down + Vector3::z()).norm() < 1e-12);
        assert!(((m * Point3::origin()).z - 1.0).abs() < 1e-12);
    }
}
