//! The EPOS2 velocity regulator (velocity modes): a PI with velocity and acceleration
//! feedforward sampled every 1 ms, on the speed measured from the encoder, whose output is
//! the current demand, limited to the output current limit; one-sample delay. Sans-I/O.

use super::MOTION_PERIOD_S;
use super::gains::VelocityGains;
use crate::sim::control::{pi_step, pi_step_winding};

#[derive(Debug, Clone, Default)]
pub struct VelocityRegulator {
    pub gains: VelocityGains,
    integral_a: f64,
    pending_a: f64,
    /// Integrate through the current limit (no anti-windup): the gain check's
    /// counterfactual, as `PositionRegulator::winding`.
    pub winding: bool,
}

impl VelocityRegulator {
    pub fn new(gains: VelocityGains) -> VelocityRegulator {
        VelocityRegulator { gains, ..VelocityRegulator::default() }
    }

    pub fn reset(&mut self) {
        self.integral_a = 0.0;
        self.pending_a = 0.0;
    }

    /// One sample: the velocity demand and its acceleration, the measured speed (rad/s,
    /// rad/s^2), the current limit (A). Returns the current demand for the next 1 ms.
    pub fn sample(&mut self, demand_rad_s: f64, acceleration_rad_s2: f64, measured_rad_s: f64, limit_a: f64) -> f64 {
        let g = self.gains;
        let e = demand_rad_s - measured_rad_s;
        let ff = g.velocity_ff_a_s_per_rad * demand_rad_s + g.acceleration_ff_a_s2_per_rad * acceleration_rad_s2;
        let step = if self.winding { pi_step_winding } else { pi_step };
        let out = step(&mut self.integral_a, g.kp_a_s_per_rad, g.ki_a_per_rad * MOTION_PERIOD_S, e, ff, limit_a);
        std::mem::replace(&mut self.pending_a, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pi_plus_feedforward_one_period_late() {
        let g = VelocityGains {
            kp_a_s_per_rad: 0.01,
            ki_a_per_rad: 2.0, // 2 mA/rad per 1 ms sample
            velocity_ff_a_s_per_rad: 1e-3,
            acceleration_ff_a_s2_per_rad: 1e-4,
        };
        let mut r = VelocityRegulator::new(g);
        // Demand 10 rad/s accelerating at 100 rad/s^2; measured 0, then 4.
        assert_eq!(r.sample(10.0, 100.0, 0.0, 3.0), 0.0);
        let first = r.sample(10.0, 100.0, 4.0, 3.0);
        // Sample 0: 0.01*10 + 0 + 1e-3*10 + 1e-4*100 = 0.1 + 0.01 + 0.01 = 0.12; integral 0.02.
        assert!((first - 0.12).abs() < 1e-12, "{first}");
        let second = r.sample(10.0, 0.0, 10.0, 3.0);
        // Sample 1: 0.01*6 + 0.02 + 0.01 + 0.01 = 0.10; integral 0.02 + 0.012.
        assert!((second - 0.10).abs() < 1e-12, "{second}");
        let third = r.sample(10.0, 0.0, 10.0, 3.0);
        // Sample 2: 0 + 0.032 + 0.01 = 0.042.
        assert!((third - 0.042).abs() < 1e-12, "{third}");
    }

    #[test]
    fn current_demand_is_limited() {
        let mut r = VelocityRegulator::new(VelocityGains { kp_a_s_per_rad: 1.0, ..VelocityGains::default() });
        r.sample(1000.0, 0.0, 0.0, 3.0);
        assert_eq!(r.sample(1000.0, 0.0, 0.0, 3.0), 3.0);
        r.sample(-1000.0, 0.0, 0.0, 3.0);
        assert_eq!(r.sample(0.0, 0.0, 0.0, 3.0), -3.0);
    }
}
