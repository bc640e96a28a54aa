//! Internal Model Control tuning (paper, Eqs 19-25): for a minimum-phase plant G,
//! k(s) = w_c G^-1(s) / s, so the loop is w_c/s and the closed loop w_c/(s + w_c).

use super::SiLoop;
use crate::model::Motor;

/// Current PI on G = 1/(L_a s + r_a): k(s) = w_c L_a + w_c r_a / s.
///
/// The paper's Eq. (22)-(23) print the labels the other way round (K_Pc = 2572.5,
/// K_Ic = 1.4025); expanding its own k(s) gives K_P = w_c L_a and K_I = w_c r_a, which
/// is what we compute. The tests show what the literal reading would do.
pub fn current_loop(motor: &Motor, bandwidth_rad_s: f64) -> SiLoop {
    SiLoop::pi(bandwidth_rad_s * motor.inductance_h, bandwidth_rad_s * motor.resistance_ohm)
}

/// Speed PI on G = k_t/(J s + B), the plant from current reference to speed with the
/// current loop taken as ideal: K_P = w_c J / k_t (A s/rad), K_I = w_c B / k_t (A/rad).
///
/// The zero of the PI cancels the mechanical pole, so K_I/K_P = B/J, which the paper's
/// Eq. (24) values satisfy (1.1203/1.3071 = 0.85709, B/J = 0.85714). The paper does not
/// publish the plant gain and w_c behind its 1.3071.
pub fn speed_loop(motor: &Motor, bandwidth_rad_s: f64) -> SiLoop {
    let k = bandwidth_rad_s / motor.torque_constant_nm_per_a;
    SiLoop::pi(k * motor.inertia_kg_m2, k * motor.friction_nm_s_per_rad)
}

/// The speed PI as the inner loop of a cascade: on k_t/(J s) its crossover at w_c needs
/// K_P = w_c J / k_t (as IMC's), and its zero goes a quarter of the crossover below it,
/// K_I = K_P w_c / 4 (integral time 4/w_c), instead of on the slow mechanical pole B/J:
/// a load is taken out in a few periods of the crossover, not in J/B seconds. The quarter
/// keeps the sampled loop's phase margin at 45 deg at w_c = 200 rad/s (`morphd gains`);
/// the zero at 0.43 w_c that the issue cites from maxon's example leaves 35 deg there.
pub fn speed_inner_loop(motor: &Motor, bandwidth_rad_s: f64) -> SiLoop {
    let kp = bandwidth_rad_s * motor.inertia_kg_m2 / motor.torque_constant_nm_per_a;
    SiLoop::pi(kp, kp * bandwidth_rad_s / 4.0)
}

/// The paper's position P on the integrator 1/s (speed loop taken as ideal): K_P = w_c,
/// in 1/s: a speed reference per position error (Eq. 25). Only a cascade with a speed
/// loop (the paper's model, or a position loop closed by the host over a drive in a
/// velocity mode) can use it; an EPOS2's position regulator cannot.
pub fn paper_position_p(bandwidth_rad_s: f64) -> f64 {
    bandwidth_rad_s
}

/// The EPOS2 position PID with feedforward, for its structure: the PID's output is the
/// current demand, on the plant theta/i = k_t / (s (J s + B)) (the current loop, 1500 rad/s,
/// taken as ideal). With C(s) = K_P + K_I/s + K_D s the closed loop's characteristic
/// polynomial is J s^3 + (B + k_t K_D) s^2 + k_t K_P s + k_t K_I; placing its three poles
/// at -w ((s + w)^3 = s^3 + 3w s^2 + 3w^2 s + w^3) gives
///   K_P = 3 w^2 J / k_t,  K_I = w^3 J / k_t,  K_D = (3 w J - B) / k_t.
/// The feedforwards cancel the model along a profiled demand: the velocity feedforward
/// supplies the friction current B w / k_t, the acceleration feedforward the inertia
/// current J a / k_t, so the PID only corrects what the model does not know (the skin
/// load, the sampling). w must stay well below the 1 ms sampling (w Ts << 1); the
/// configuration's 60 rad/s gives w Ts = 0.06.
pub fn position_pid(motor: &Motor, bandwidth_rad_s: f64) -> SiLoop {
    let (w, j, b, kt) =
        (bandwidth_rad_s, motor.inertia_kg_m2, motor.friction_nm_s_per_rad, motor.torque_constant_nm_per_a);
    SiLoop {
        kp: 3.0 * w * w * j / kt,
        ki: w * w * w * j / kt,
        kd: (3.0 * w * j - b) / kt,
        velocity_ff: b / kt,
        acceleration_ff: j / kt,
    }
}
