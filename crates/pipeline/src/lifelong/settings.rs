//! Per-map lifelong settings (`maps.settings`, `GET/PUT /v1/maps/{map}/settings`): culling
//! thresholds, the place grid, the novelty gate and the dashboard's query budget. Every field has
//! a default, so `{}` is a valid settings object and old maps keep working when fields are added.

use serde::{Deserialize, Serialize};

use super::error::LifelongError;
use super::novelty::NoveltyPolicy;
use super::place::PlaceGrid;
use super::policy::CullPolicy;
use super::stats::{DEFAULT_QUERY_BUDGET_SECONDS, DEFAULT_REGION_SIZE_M};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapSettings {
    /// ORB-SLAM's redundancy rule and which points survive a removal.
    pub cull: CullPolicy,
    /// Run a cull pass over the covisible neighbours of every uploaded batch.
    pub cull_on_upload: bool,
    /// Places: floor cell × heading bin of `T_map←camera`.
    pub places: PlaceGrid,
    /// Churchill & Newman's experience rule.
    pub novelty: NoveltyPolicy,
    /// Run the novelty gate on uploads from sessions in the map frame.
    pub novelty_gate: bool,
    /// An experience verifies a keyframe when the relocalization pipeline localizes it against
    /// the experience's keyframes (binomial inlier gate) with at least this fraction of the
    /// keyframe's features as inliers. The gate alone is too permissive for *novelty*: a night
    /// frame that keeps 10 % of its features still localizes (the pipeline is built to), yet a
    /// map without a night experience answers later night queries with a fraction of the
    /// inliers and far less accurately.
    pub novelty_min_inlier_fraction: f64,
    /// Experiences a place may hold (0: no limit). Some frames never verify — a view of a bare
    /// wall at a turn, too few features for the inlier gate against anything — and without a
    /// cap every pass would add one more experience there. At the cap an unverified keyframe
    /// is dropped (reported as `saturated`) instead of growing the place.
    pub max_experiences_per_place: usize,
    /// S in the break-even size M = S / c_q (seconds a query may take).
    pub query_budget_seconds: f64,
    /// Side of the floor-plan grid cells that relocalization attempts are grouped by (metres).
    pub region_size_m: f64,
}

/// A 2 m cell passed at ORB-SLAM-like keyframe spacing (0.5 m) holds about four keyframes per
/// heading: that many per experience keep a first mapping pass whole, while every later pass
/// under a known appearance verifies against them and adds nothing.
pub const DEFAULT_KEYFRAMES_PER_EXPERIENCE: usize = 4;

/// See [`MapSettings::novelty_min_inlier_fraction`] (measured in `lifemap bench lifelong`).
pub const DEFAULT_NOVELTY_MIN_INLIER_FRACTION: f64 = 0.10;

/// See [`MapSettings::max_experiences_per_place`]: room for day, night and two more.
pub const DEFAULT_MAX_EXPERIENCES_PER_PLACE: usize = 4;

impl Default for MapSettings {
    fn default() -> Self {
        MapSettings {
            cull: CullPolicy::default(),
            cull_on_upload: true,
            places: PlaceGrid::default(),
            novelty: NoveltyPolicy {
                keyframes_per_experience: DEFAULT_KEYFRAMES_PER_EXPERIENCE,
                ..NoveltyPolicy::default()
            },
            novelty_gate: true,
            novelty_min_inlier_fraction: DEFAULT_NOVELTY_MIN_INLIER_FRACTION,
            max_experiences_per_place: DEFAULT_MAX_EXPERIENCES_PER_PLACE,
            query_budget_seconds: DEFAULT_QUERY_BUDGET_SECONDS,
            region_size_m: DEFAULT_REGION_SIZE_M,
        }
    }
}

impl MapSettings {
    pub fn validate(&self) -> Result<(), LifelongError> {
        self.cull.validate()?;
        super::novelty::NoveltyGate::new(self.novelty)?;
        for (name, v) in [
            ("query_budget_seconds", self.query_budget_seconds),
            ("region_size_m", self.region_size_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(LifelongError::InvalidParameter(format!(
                    "{name} must be finite and positive, got {v}"
                )));
            }
        }
        if !(0.0..=1.0).contains(&self.novelty_min_inlier_fraction) {
            return Err(LifelongError::InvalidParameter(format!(
                "novelty_min_inlier_fraction must lie in [0, 1], got {}",
                self.novelty_min_inlier_fraction
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Parse settings as the store and the API do (`{}` gives the defaults), then validate.
    fn from_json(text: &str) -> Result<MapSettings, String> {
        let s: MapSettings = serde_json::from_str(text).map_err(|e| e.to_string())?;
        s.validate().map_err(|e| e.to_string())?;
        Ok(s)
    }

    #[test]
    fn empty_object_gives_defaults_and_round_trips() {
        let s = from_json("{}").unwrap();
        assert_eq!(s, MapSettings::default());
        let text = serde_json::to_string(&s).unwrap();
        assert_eq!(from_json(&text).unwrap(), s);
    }

    #[test]
    fn bad_values_are_rejected() {
        assert!(from_json(r#"{"cull": {"redundancy_threshold": 1.5}}"#).is_err());
        assert!(from_json(r#"{"query_budget_seconds": 0}"#).is_err());
        assert!(from_json(r#"{"places": {"cell_size": -1, "heading_bins": 8}}"#).is_err());
        assert!(from_json(r#"{"no_such_field": 1}"#).is_err());
    }
}
