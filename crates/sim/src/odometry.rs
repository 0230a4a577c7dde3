//! Wheel-odometry drift: what the robot believes it drove, step by step.
//!
//! Each true step `(ds, dθ)` is measured as
//! `ds_m = ds · (1 + scale) + N(0, σ_d² ds)` and
//! `dθ_m = dθ + bias · ds + N(0, σ_h² ds) + N(0, σ_t² |dθ|)`,
//! with `bias` in rad per metre of *true* travel. Integrating the measured steps from the session's
//! start gives the reported (drifted) poses. A straight run of length L with only the heading bias k
//! ends `(1 − cos kL) / k` to the side (2.79 m after 40 m at 0.2°/m); with the scale error s too,
//! `(1 + s)(1 − cos kL) / k`.

use super::config::DriftConfig;
use super::rng::SimRng;
use super::route::{Pose2, Step};

/// One session's realisation of the drift model (signs drawn, noise stream owned).
#[derive(Debug, Clone)]
pub struct Odometry {
    /// Heading bias, rad per metre.
    pub heading_bias: f64,
    /// Relative distance error.
    pub scale_error: f64,
    heading_sigma: f64,
    turn_sigma: f64,
    distance_sigma: f64,
    rng: SimRng,
}

impl Odometry {
    pub fn new(c: &DriftConfig, mut rng: SimRng) -> Odometry {
        let (mut bias_sign, mut scale_sign) = (1.0, 1.0);
        if c.random_signs {
            bias_sign = if rng.chance(0.5) { 1.0 } else { -1.0 };
            scale_sign = if rng.chance(0.5) { 1.0 } else { -1.0 };
        }
        Odometry {
            heading_bias: bias_sign * c.heading_bias_deg_per_m.to_radians(),
            scale_error: scale_sign * c.scale_error,
            heading_sigma: c.heading_noise_deg_per_sqrt_m.to_radians(),
            turn_sigma: c.turn_noise_deg_per_sqrt_rad.to_radians(),
            distance_sigma: c.distance_noise_per_sqrt_m,
            rng,
        }
    }

    /// The measured version of a true step.
    pub fn measure(&mut self, s: &Step) -> Step {
        let ds =
            s.ds * (1.0 + self.scale_error) + self.rng.gaussian(self.distance_sigma * s.ds.sqrt());
        let dtheta = s.dtheta
            + self.heading_bias * s.ds
            + self.rng.gaussian(self.heading_sigma * s.ds.sqrt())
            + self.rng.gaussian(self.turn_sigma * s.dtheta.abs().sqrt());
        Step { ds, dtheta }
    }

    /// Integrate the measured steps from `start` (all intermediate poses, `start` first).
    pub fn integrate(&mut self, start: Pose2, steps: &[Step]) -> Vec<Pose2> {
        let mut out = Vec::with_capacity(steps.len() + 1);
        let mut p = start;
        out.push(p);
        for s in steps {
            let m = self.measure(s);
            p = p.advance(m.ds, m.dtheta);
            out.push(p);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn straight(length: f64, c: &DriftConfig) -> Pose2 {
        let n = (length / 0.05).round() as usize;
        let steps = vec![Step { ds: length / n as f64, dtheta: 0.0 }; n];
        let mut odo = Odometry::new(c, SimRng::new(1));
        *odo.integrate(Pose2::new(0.0, 0.0, 0.0), &steps).last().unwrap()
    }

    fn bias_only() -> DriftConfig {
        DriftConfig { heading_bias_deg_per_m: 0.2, ..DriftConfig::none() }
    }

    #[test]
    fn heading_bias_gives_the_textbook_lateral_error() {
        // lateral = (1 − cos kL)/k with k = 0.2°/m: 2.787 m after 40 m, 6.256 m after 60 m.
        let e40 = straight(40.0, &bias_only());
        let e60 = straight(60.0, &bias_only());
        assert!((e40.y - 2.787).abs() < 0.005, "{}", e40.y);
        assert!((e60.y - 6.256).abs() < 0.005, "{}", e60.y);
        let k = 0.2f64.to_radians();
        assert!((e40.y - (1.0 - (k * 40.0).cos()) / k).abs() < 1e-9);
        assert!((e40.theta - 8f64.to_radians()).abs() < 1e-12);
    }

    #[test]
    fn scale_error_stretches_the_run() {
        // With +2 % scale error as well, the run is 2 % longer and the lateral error 2 % larger.
        let c = DriftConfig { scale_error: 0.02, ..bias_only() };
        let e = straight(40.0, &c);
        let k = 0.2f64.to_radians();
        assert!((e.y - 1.02 * (1.0 - (k * 40.0).cos()) / k).abs() < 1e-9, "{}", e.y);
        assert!((e.x - 1.02 * (k * 40.0).sin() / k).abs() < 1e-9, "{}", e.x);
        let plain = straight(40.0, &DriftConfig { scale_error: 0.02, ..DriftConfig::none() });
        assert!((plain.x - 40.8).abs() < 1e-9 && plain.y.abs() < 1e-12);
    }

    #[test]
    fn no_drift_reproduces_the_truth() {
        let p = straight(25.0, &DriftConfig::none());
        assert!((p.x - 25.0).abs() < 1e-9 && p.y.abs() < 1e-12 && p.theta.abs() < 1e-15);
    }
}
