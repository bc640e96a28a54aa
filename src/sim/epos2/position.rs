//! The EPOS2 position regulator (position modes): a PID with velocity and acceleration
//! feedforward sampled every 1 ms, whose output is the current demand (there is no speed
//! loop in this path), limited to the output current limit; one-sample delay. Sans-I/O.
//!
//! At sample k, with e_k = demand_k - measured_k (rad, from encoder counts):
//!   i_k = K_P e_k + K_I Ts sum_{j<k} e_j + K_D (e_k - e_{k-1}) / Ts + K_w w_demand + K_a a_demand
//! and i_k is the current demand from sample k + 1 on. The sum stops growing while the
//! output is limited and the error would push it further (conditional integration).

use super::MOTION_PERIOD_S;
use super::gains::PositionGains;
use crate::sim::control::{pi_step, pi_step_winding};

#[derive(Debug, Clone, Default)]
pub struct PositionRegulator {
    pub gains: PositionGains,
    integral_a: f64,
    previous_error_rad: Option<f64>,
    pending_a: f64,
    /// Integrate through the current limit (no anti-windup): not what the simulated
    /// drive does (ASSUMPTION: an EPOS2 has anti-windup), the gain check's counterfactual.
    pub winding: bool,
}

impl PositionRegulator {
    pub fn new(gains: PositionGains) -> PositionRegulator {
        PositionRegulator { gains, ..PositionRegulator::default() }
    }

    pub fn reset(&mut self) {
        self.integral_a = 0.0;
        self.previous_error_rad = None;
        self.pending_a = 0.0;
    }

    /// One sample: the position demand with its velocity and acceleration (rad, rad/s,
    /// rad/s^2), the measured position (rad), the current limit (A). Returns the current
    /// demand for the next 1 ms.
    pub fn sample(
        &mut self,
        demand_rad: f64,
        velocity_rad_s: f64,
        acceleration_rad_s2: f64,
        measured_rad: f64,
        limit_a: f64,
    ) -> f64 {
        let g = self.gains;
        let e = demand_rad - measured_rad;
        let de = self.previous_error_rad.map_or(0.0, |p| (e - p) / MOTION_PERIOD_S);
        self.previous_error_rad = Some(e);
        let extra = g.kd_a_s_per_rad * de
            + g.velocity_ff_a_s_per_rad * velocity_rad_s
            + g.acceleration_ff_a_s2_per_rad * acceleration_rad_s2;
        let step = if self.winding { pi_step_winding } else { pi_step };
        let out = step(&mut self.integral_a, g.kp_a_per_rad, g.ki_a_per_rad_s * MOTION_PERIOD_S, e, extra, limit_a);
        std::mem::replace(&mut self.pending_a, out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The PID-with-feedforward formula evaluated by hand for an error sequence.
    #[test]
    fn output_matches_the_pid_with_feedforward_formula_at_1_ms() {
        let g = PositionGains {
            kp_a_per_rad: 1.5,
            ki_a_per_rad_s: 30.0,
            kd_a_s_per_rad: 0.025,
            velocity_ff_a_s_per_rad: 1.25e-4,
            acceleration_ff_a_s2_per_rad: 1.5e-4,
        };
        let mut r = PositionRegulator::new(g);
        let errors = [0.01, 0.02, 0.015, -0.005, 0.0];
        let (w, a) = (12.0, 50.0);
        let mut outputs = Vec::new();
        for e in errors {
            // demand = measured + e, measured arbitrary.
            outputs.push(r.sample(3.0 + e, w, a, 3.0, 10.0));
        }
        assert_eq!(outputs[0], 0.0, "the first output appears one sample late");
        let ff = 1.25e-4 * w + 1.5e-4 * a;
        let mut sum = 0.0;
        for k in 0..errors.len() - 1 {
            let d = if k == 0 { 0.0 } else { (errors[k] - errors[k - 1]) / 1e-3 };
            let expect = 1.5 * errors[k] + 30.0 * 1e-3 * sum + 0.025 * d + ff;
            sum += errors[k];
            assert!((outputs[k + 1] - expect).abs() < 1e-9, "sample {k}: {} vs {expect}", outputs[k + 1]);
        }
    }

    #[test]
    fn a_reset_forgets_the_integral_and_the_derivative_memory() {
        let g = PositionGains { kp_a_per_rad: 1.0, ki_a_per_rad_s: 1000.0, kd_a_s_per_rad: 0.01, ..Default::default() };
        let mut r = PositionRegulator::new(g);
        for _ in 0..5 {
            r.sample(0.1, 0.0, 0.0, 0.0, 10.0);
        }
        r.reset();
        r.sample(0.1, 0.0, 0.0, 0.0, 10.0);
        // Only K_P e: no integral, no derivative kick from the remembered error.
        assert!((r.sample(0.1, 0.0, 0.0, 0.0, 10.0) - 0.1).abs() < 1e-12);
    }
}
