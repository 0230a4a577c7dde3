//! Simulation parameters. Every default is a physically sensible value (cited where it comes from
//! a source) so that `SimConfig::default()` is a realistic warehouse and `SimConfig::small()` a fast one.

use super::appearance::Appearance;
use super::error::SimError;
use lifemap_geometry::geometry::Camera;

/// The building: a block of parallel aisles between rows of pallet racks, plus an *annex* with the
/// same racks that no mapping session visits (the out-of-map area for kidnapped queries).
#[derive(Debug, Clone, PartialEq)]
pub struct WorldConfig {
    /// Number of aisles of the mapped block (racks rows = aisles + 1).
    pub aisles: usize,
    /// Rack bays per row along each aisle.
    pub bays: usize,
    /// Width of one rack bay along the aisle, metres (the rack pitch).
    pub bay_width: f64,
    /// Free width of an aisle between rack faces, metres.
    pub aisle_width: f64,
    /// Depth of a single rack; rows between two aisles are back-to-back doubles.
    pub rack_depth: f64,
    /// Beam heights of the shelf levels, metres (the top one is also the rack height).
    pub shelf_heights: Vec<f64>,
    /// Free space at both ends of the aisles where the robot turns, metres.
    pub cross_aisle_width: f64,
    /// Landmarks on each rack face (one bay).
    pub landmarks_per_bay: usize,
    /// Fraction of every rack's landmarks that are unique to it; the rest repeat the template.
    pub unique_fraction: f64,
    /// Landmarks per square metre of floor (markings, stains; unique).
    pub floor_density: f64,
    /// Landmarks per square metre of the end walls (signs, doors, pipes; unique).
    pub wall_density: f64,
    /// Unique markers (aisle number signs) on each rack row's end faces.
    pub markers_per_row_end: usize,
    /// Aisles of the unvisited annex (0 disables out-of-map queries).
    pub annex_aisles: usize,
    /// Gap between the mapped block's end wall and the annex, metres (keep > max range).
    pub annex_gap: f64,
}

impl Default for WorldConfig {
    fn default() -> Self {
        WorldConfig {
            aisles: 4,
            bays: 20,
            bay_width: 1.2,
            aisle_width: 3.0,
            rack_depth: 1.1,
            shelf_heights: vec![0.15, 1.0, 1.85, 2.7],
            cross_aisle_width: 3.0,
            landmarks_per_bay: 600,
            unique_fraction: 0.2,
            floor_density: 4.0,
            wall_density: 12.0,
            markers_per_row_end: 12,
            annex_aisles: 1,
            annex_gap: 20.0,
        }
    }
}

/// The camera and the feature detector's behaviour.
#[derive(Debug, Clone, PartialEq)]
pub struct ObservationConfig {
    pub camera: Camera,
    /// Height of the optical centre above the floor, metres.
    pub camera_height: f64,
    /// Yaw of the optical axis from the robot's forward direction, degrees, positive to the left.
    /// 60° looks at the rack face on the left of the direction of travel at 27°–93° from forward,
    /// so a frame sees ~3 m of rack from 1.5–3.3 m away instead of only grazing views.
    pub camera_yaw_deg: f64,
    /// Landmarks farther than this are not detected, metres.
    pub max_range: f64,
    /// Landmarks nearer than this are not detected (out of focus, too large), metres.
    pub min_range: f64,
    /// Detection probability when seen head-on.
    pub detection_probability: f64,
    /// Detection falls linearly (in cos) from full at this angle off the surface normal ...
    pub grazing_start_deg: f64,
    /// ... to zero at this angle.
    pub grazing_end_deg: f64,
    /// Keypoint position noise at octave 0, pixels (scaled by 1.2^octave, as ORB-SLAM's σ model).
    pub pixel_sigma: f64,
    /// Independent per-observation bit-flip probability (image noise), also from the reference view.
    pub flip_base: f64,
    /// Viewpoint-dependent flips: per degree of viewpoint change, the probability that a bit differs
    /// (between the reference view and the current one, and likewise between any two views).
    pub flip_per_degree: f64,
    /// Noise on the keypoint angle, degrees.
    pub angle_sigma_deg: f64,
    /// Fraction of a frame's keypoints that are clutter (no landmark, random descriptor).
    pub clutter_fraction: f64,
    /// At most this many keypoints per frame (ORB-SLAM's default for 640×480 is 1000).
    pub max_features: usize,
    /// Depth is reported up to this range (RGB-D sensors), metres; farther keypoints get `None`.
    pub depth_max_range: f64,
    /// Depth noise σ = k · z² (Khoshelham & Elberink 2012, Kinect: k = 1.425e-3 /m).
    pub depth_sigma_k: f64,
}

impl Default for ObservationConfig {
    fn default() -> Self {
        ObservationConfig {
            camera: Camera::pinhole(500.0, 500.0, 319.5, 239.5, 640, 480),
            camera_height: 1.0,
            camera_yaw_deg: 60.0,
            max_range: 8.0,
            min_range: 0.3,
            detection_probability: 0.85,
            grazing_start_deg: 45.0,
            grazing_end_deg: 80.0,
            pixel_sigma: 1.0,
            flip_base: 0.03,
            flip_per_degree: 0.002,
            angle_sigma_deg: 2.0,
            clutter_fraction: 0.25,
            max_features: 1000,
            depth_max_range: 6.0,
            depth_sigma_k: 1.425e-3,
        }
    }
}

/// Wheel-odometry drift. Defaults: 0.2°/m heading bias and 2 % scale error, the textbook magnitudes
/// of systematic differential-drive odometry error (unequal wheel diameters and an uncertain wheel
/// base give a heading drift of a fraction of a degree per metre; tyre wear and load a few per
/// cent of scale), plus small white noise.
#[derive(Debug, Clone, PartialEq)]
pub struct DriftConfig {
    /// Heading error per metre of true travel, degrees.
    pub heading_bias_deg_per_m: f64,
    /// Relative error of measured distance (0.02 = odometry reads 2 % long).
    pub scale_error: f64,
    /// Draw the sign of bias and scale error per session (true) or use them as given (false).
    pub random_signs: bool,
    /// Heading random walk, degrees per √metre.
    pub heading_noise_deg_per_sqrt_m: f64,
    /// Heading random walk of in-place turns, degrees per √radian turned.
    pub turn_noise_deg_per_sqrt_rad: f64,
    /// Distance random walk, metres per √metre.
    pub distance_noise_per_sqrt_m: f64,
}

impl Default for DriftConfig {
    fn default() -> Self {
        DriftConfig {
            heading_bias_deg_per_m: 0.2,
            scale_error: 0.02,
            random_signs: true,
            heading_noise_deg_per_sqrt_m: 0.05,
            turn_noise_deg_per_sqrt_rad: 0.2,
            distance_noise_per_sqrt_m: 0.003,
        }
    }
}

impl DriftConfig {
    /// No drift at all: reported poses equal the truth in the session frame.
    pub fn none() -> DriftConfig {
        DriftConfig {
            heading_bias_deg_per_m: 0.0,
            scale_error: 0.0,
            random_signs: false,
            heading_noise_deg_per_sqrt_m: 0.0,
            turn_noise_deg_per_sqrt_rad: 0.0,
            distance_noise_per_sqrt_m: 0.0,
        }
    }
}

/// How the robot drives and when it takes keyframes.
#[derive(Debug, Clone, PartialEq)]
pub struct RouteConfig {
    /// Laps of the lawn-mower loop per session.
    pub laps: usize,
    /// A keyframe every this many metres travelled ...
    pub keyframe_spacing: f64,
    /// ... or every this many degrees turned, whichever comes first.
    pub keyframe_angle_deg: f64,
    /// Radius of the turns between aisles, metres.
    pub turn_radius: f64,
    /// Driving speed (for timestamps), m/s.
    pub speed: f64,
    /// Start session i at a seeded random point of the loop instead of the dock (session 0 always
    /// starts at the dock), so that session frames differ by more than drift.
    pub stagger_starts: bool,
}

impl Default for RouteConfig {
    fn default() -> Self {
        RouteConfig {
            laps: 2,
            keyframe_spacing: 0.5,
            keyframe_angle_deg: 20.0,
            turn_radius: 1.0,
            speed: 1.0,
            stagger_starts: true,
        }
    }
}

/// Strength of the appearance changes relative to the base (`day`) appearance.
#[derive(Debug, Clone, PartialEq)]
pub struct AppearanceConfig {
    /// `night`: fraction of landmarks whose descriptor changes strongly.
    pub night_changed_fraction: f64,
    /// `night`: bit-flip probability of a changed descriptor (0.4 → ~100 bits, far past any match threshold).
    pub night_flip_probability: f64,
    /// `pallets_moved`: fraction of rack landmarks displaced by 0.5–1 m along the rack.
    pub moved_fraction: f64,
    /// `pallets_moved`: fraction of rack landmarks that vanish.
    pub vanished_fraction: f64,
    /// `pallets_moved`: new landmarks, as a fraction of the rack landmarks.
    pub new_fraction: f64,
}

impl Default for AppearanceConfig {
    fn default() -> Self {
        AppearanceConfig {
            night_changed_fraction: 0.4,
            night_flip_probability: 0.4,
            moved_fraction: 0.15,
            vanished_fraction: 0.1,
            new_fraction: 0.1,
        }
    }
}

/// The 3-D points a robot's SLAM reports with its keyframes.
#[derive(Debug, Clone, PartialEq)]
pub struct PointConfig {
    /// Isotropic error of a session-frame point relative to its depth (0.003 = 3 mm at 1 m).
    pub relative_sigma: f64,
    /// A landmark not seen for this many metres of travel is no longer tracked; seeing it again
    /// creates a new session point (visual odometry without loop closure).
    pub track_gap: f64,
}

impl Default for PointConfig {
    fn default() -> Self {
        PointConfig { relative_sigma: 0.003, track_gap: 5.0 }
    }
}

/// Kidnapped-robot query frames.
#[derive(Debug, Clone, PartialEq)]
pub struct QueryConfig {
    /// Number of query frames (spread evenly over the session appearances).
    pub count: usize,
    /// Fraction of queries taken in the unvisited annex (`in_map = false`).
    pub out_of_map_fraction: f64,
    /// Lateral offset from the route, ± metres.
    pub lateral_jitter: f64,
    /// Heading offset from the route direction, ± degrees.
    pub heading_jitter_deg: f64,
}

impl Default for QueryConfig {
    fn default() -> Self {
        QueryConfig {
            count: 200,
            out_of_map_fraction: 0.2,
            lateral_jitter: 0.4,
            heading_jitter_deg: 10.0,
        }
    }
}

/// Everything [`super::simulate`] needs.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    pub seed: u64,
    pub world: WorldConfig,
    pub observation: ObservationConfig,
    pub drift: DriftConfig,
    pub route: RouteConfig,
    pub appearance: AppearanceConfig,
    pub points: PointConfig,
    pub queries: QueryConfig,
    /// One mapping session per entry, in order (`session-0` first; it defines the map frame).
    pub sessions: Vec<Appearance>,
    /// Unix time of session 0's first keyframe; session i starts i days later.
    pub start_time: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            seed: 1,
            world: WorldConfig::default(),
            observation: ObservationConfig::default(),
            drift: DriftConfig::default(),
            route: RouteConfig::default(),
            appearance: AppearanceConfig::default(),
            points: PointConfig::default(),
            queries: QueryConfig::default(),
            sessions: vec![Appearance::Day, Appearance::Night, Appearance::PalletsMoved],
            start_time: 1_767_225_600.0, // 2026-01-01T00:00:00Z
        }
    }
}

impl SimConfig {
    /// A small warehouse for unit tests and demos: 2 aisles × 6 bays, one lap, ~80 keyframes per
    /// session of ≤ 300 features; simulates in milliseconds.
    pub fn small() -> SimConfig {
        let mut c = SimConfig::default();
        c.world.aisles = 2;
        c.world.bays = 6;
        c.world.landmarks_per_bay = 150;
        c.route.laps = 1;
        c.observation.max_features = 300;
        c.queries.count = 24;
        c
    }

    /// Reject parameters that would produce an empty or meaningless simulation.
    pub fn validate(&self) -> Result<(), SimError> {
        let w = &self.world;
        let o = &self.observation;
        let r = &self.route;
        let bad = |what: &str| Err(SimError::InvalidConfig(what.to_string()));
        let fraction = |x: f64| (0.0..=1.0).contains(&x);
        if w.aisles == 0 || w.bays == 0 {
            return bad("aisles and bays must be at least 1");
        }
        if !(w.bay_width > 0.0 && w.aisle_width > 0.0 && w.rack_depth > 0.0) {
            return bad("bay_width, aisle_width and rack_depth must be positive");
        }
        if w.shelf_heights.is_empty() || w.shelf_heights.iter().any(|h| !non_negative(*h)) {
            return bad("shelf_heights must be a non-empty list of non-negative heights");
        }
        if !fraction(w.unique_fraction) {
            return bad("unique_fraction must lie in [0, 1]");
        }
        if !(w.floor_density >= 0.0 && w.wall_density >= 0.0) {
            return bad("floor_density and wall_density must be non-negative");
        }
        if w.annex_aisles > 0
            && w.annex_gap.partial_cmp(&o.max_range) != Some(std::cmp::Ordering::Greater)
        {
            return bad(
                "annex_gap must exceed max_range so that the annex is never seen while mapping",
            );
        }
        if !(r.keyframe_spacing > 0.0 && r.keyframe_angle_deg > 0.0 && r.speed > 0.0) {
            return bad("keyframe_spacing, keyframe_angle_deg and speed must be positive");
        }
        if !(r.turn_radius > 0.0
            && r.turn_radius < w.cross_aisle_width
            && 2.0 * r.turn_radius <= w.aisle_width + 2.0 * w.rack_depth)
        {
            return bad(
                "turn_radius must be positive, fit the cross-aisle, and fit between neighbouring aisles",
            );
        }
        if r.laps == 0 {
            return bad("laps must be at least 1");
        }
        if !(o.max_range > o.min_range && o.min_range >= 0.0) {
            return bad("max_range must exceed min_range >= 0");
        }
        if o.camera.width == 0 || o.camera.height == 0 || !(o.camera.fx > 0.0 && o.camera.fy > 0.0)
        {
            return bad("camera must have positive size and focal lengths");
        }
        if !(fraction(o.detection_probability) && fraction(o.flip_base) && o.flip_per_degree >= 0.0)
        {
            return bad(
                "detection_probability and flip_base must lie in [0, 1], flip_per_degree >= 0",
            );
        }
        if !(o.clutter_fraction >= 0.0 && o.clutter_fraction < 1.0) {
            return bad("clutter_fraction must lie in [0, 1)");
        }
        if o.grazing_start_deg >= o.grazing_end_deg || o.grazing_end_deg > 90.0 {
            return bad("grazing_start_deg < grazing_end_deg <= 90 required");
        }
        if !(o.pixel_sigma >= 0.0 && o.angle_sigma_deg >= 0.0 && o.depth_sigma_k >= 0.0) {
            return bad("noise levels must be non-negative");
        }
        let a = &self.appearance;
        if !(fraction(a.night_changed_fraction)
            && fraction(a.night_flip_probability)
            && fraction(a.moved_fraction)
            && fraction(a.vanished_fraction)
            && a.moved_fraction + a.vanished_fraction <= 1.0
            && a.new_fraction >= 0.0)
        {
            return bad("appearance fractions must lie in [0, 1] (moved + vanished <= 1)");
        }
        if !(non_negative(self.points.relative_sigma) && non_negative(self.points.track_gap)) {
            return bad("points.relative_sigma and points.track_gap must be non-negative");
        }
        if !fraction(self.queries.out_of_map_fraction) {
            return bad("queries.out_of_map_fraction must lie in [0, 1]");
        }
        if self.queries.out_of_map_fraction > 0.0 && self.queries.count > 0 && w.annex_aisles == 0 {
            return bad("out-of-map queries need an annex (annex_aisles >= 1)");
        }
        if self.sessions.is_empty() {
            return bad("at least one session is needed");
        }
        Ok(())
    }
}

/// `x >= 0`, false for NaN.
fn non_negative(x: f64) -> bool {
    x >= 0.0
}
