//! Internal Model Control tuning (paper, Eqs 19-25): for a minimum-phase plant G,
//! k(s) = w_c G^-1(s) / s, so the loop is w_c/s and the closed loop w_c/(s + w_c).

use super::SiLoop;
use crate::config::Motor;

/// Current PI on G = 1/(L_a s + r_a): k(s) = w_c L_a + w_c r_a / s.
///
/// The paper's Eq. (22)-(23) print the labels the other way round (K_Pc = 2572.5,
/// K_Ic = 1.4025); expanding its own k(s) gives K_P = w_c L_a and K_I = w_c r_a, which
/// is what we compute. The tests show what the literal reading would do.
pub fn current_loop(motor: &Motor, bandwidth_rad_s: f64) -> SiLoop {
    SiLoop { kp: bandwidth_rad_s * motor.inductance_h, ki: bandwidth_rad_s * motor.resistance_ohm, kd: 0.0 }
}

/// Speed PI on G = k_t/(J s + B), the plant from current reference to speed with the
/// current loop taken as ideal: K_P = w_c J / k_t (A s/rad), K_I = w_c B / k_t (A/rad).
///
/// The zero of the PI cancels the mechanical pole, so K_I/K_P = B/J, which the paper's
/// Eq. (24) values satisfy (1.1203/1.3071 = 0.85709, B/J = 0.85714). The paper does not
/// publish the plant gain and w_c behind its 1.3071.
pub fn speed_loop(motor: &Motor, bandwidth_rad_s: f64) -> SiLoop {
    let k = bandwidth_rad_s / motor.torque_constant_nm_per_a;
    SiLoop { kp: k * motor.inertia_kg_m2, ki: k * motor.friction_nm_s_per_rad, kd: 0.0 }
}

/// Position P on the integrator 1/s (speed loop taken as ideal): K_P = w_c.
pub fn position_loop(bandwidth_rad_s: f64) -> SiLoop {
    SiLoop { kp: bandwidth_rad_s, ki: 0.0, kd: 0.0 }
}
