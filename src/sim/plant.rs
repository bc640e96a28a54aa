//! The actuator's physics, with no controller: the BLDC line model of the paper (Eqs 8-18),
//! the rotation-to-travel mechanism, a skin load that grows with displacement and an
//! actuator-to-skin compliance. Both the simulated EPOS2 (`sim::epos2`) and the paper's
//! continuous cascade (`sim::paper_model`) drive this plant with a bridge voltage.
//! Pure and deterministic: it advances by fixed steps.

use std::f64::consts::TAU;

use crate::config::{Config, Mechanism, Motor};

/// Physical parameters, SI.
#[derive(Debug, Clone, PartialEq)]
pub struct Plant {
    /// The motor's line model (Eqs 8-18) and supply.
    pub motor: Motor,
    pub max_current_a: f64,
    pub max_speed_rad_s: f64,
    /// Linear travel per radian of the motor, in mm.
    pub travel_mm_per_rad: f64,
    pub skin_stiffness_n_per_mm: f64,
    /// 0 = rigid.
    pub mechanism_stiffness_n_per_mm: f64,
    /// Dry friction at the motor shaft, N m (the model has none; `[sim.plant]`).
    pub coulomb_friction_nm: f64,
}

impl Plant {
    pub fn new(motor: &Motor, mechanism: &Mechanism, sim: &crate::config::Sim) -> Plant {
        Plant {
            motor: motor.clone(),
            max_current_a: f64::from(motor.max_current_ma) / 1000.0,
            max_speed_rad_s: f64::from(motor.max_speed_rpm) * TAU / 60.0,
            travel_mm_per_rad: mechanism.travel_mm_per_rev / TAU,
            skin_stiffness_n_per_mm: sim.skin_stiffness_n_per_mm,
            mechanism_stiffness_n_per_mm: sim.mechanism_stiffness_n_per_mm,
            coulomb_friction_nm: 0.0,
        }
    }

    /// The model the gains are designed on (and the gain check runs).
    pub fn from_config(c: &Config) -> Plant {
        Plant::new(&c.motor, &c.mechanism, &c.sim)
    }

    /// What the simulated drives' physics are: the model with `[sim.plant]` over it. A
    /// torque constant given there scales the back-EMF constant with it (in SI they are
    /// one constant of the motor).
    pub fn true_of(c: &Config) -> Plant {
        let t = &c.sim.plant;
        let mut p = Plant::from_config(c);
        if let Some(j) = t.inertia_kg_m2 {
            p.motor.inertia_kg_m2 = j;
        }
        if let Some(b) = t.friction_nm_s_per_rad {
            p.motor.friction_nm_s_per_rad = b;
        }
        if let Some(kt) = t.torque_constant_nm_per_a {
            p.motor.back_emf_v_s_per_rad *= kt / p.motor.torque_constant_nm_per_a;
            p.motor.torque_constant_nm_per_a = kt;
        }
        if let Some(mm) = t.travel_mm_per_rev {
            p.travel_mm_per_rad = mm / TAU;
        }
        if let Some(k) = t.skin_stiffness_n_per_mm {
            p.skin_stiffness_n_per_mm = k;
        }
        p.coulomb_friction_nm = t.coulomb_friction_nm.unwrap_or(0.0);
        p
    }

    /// Skin displacement for an actuator displacement: the compliance and the skin
    /// form a divider, y = x k_m / (k_m + k_s).
    pub fn skin_mm(&self, actuator_mm: f64) -> f64 {
        if self.mechanism_stiffness_n_per_mm <= 0.0 {
            return actuator_mm;
        }
        actuator_mm * self.mechanism_stiffness_n_per_mm
            / (self.mechanism_stiffness_n_per_mm + self.skin_stiffness_n_per_mm)
    }

    /// The skin's load torque on the motor at an actuator displacement.
    pub fn load_torque_nm(&self, actuator_mm: f64) -> f64 {
        let force_n = self.skin_stiffness_n_per_mm * self.skin_mm(actuator_mm);
        // Work balance: F dx = T dtheta, dx in m = travel_mm_per_rad / 1000 per rad.
        force_n * self.travel_mm_per_rad / 1000.0
    }
}

/// The motor's physical state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Motion {
    pub current_a: f64,
    pub speed_rad_s: f64,
    pub angle_rad: f64,
    /// The bridge voltage applied during the last step.
    pub voltage_v: f64,
}

/// The plant with its state, advanced in fixed steps of `dt`.
#[derive(Debug, Clone)]
pub struct Physics {
    pub plant: Plant,
    pub motion: Motion,
    /// Rotor held still (a jam, or the locked-rotor test).
    pub locked: bool,
    /// A load torque on the shaft besides the skin's, N m (the gain check's load step).
    pub external_torque_nm: f64,
    dt: f64,
    elec_decay: f64,
}

impl Physics {
    pub fn new(plant: Plant, dt_s: f64) -> Physics {
        let elec_decay = (-dt_s * plant.motor.resistance_ohm / plant.motor.inductance_h).exp();
        Physics { plant, motion: Motion::default(), locked: false, external_torque_nm: 0.0, dt: dt_s, elec_decay }
    }

    pub fn dt_s(&self) -> f64 {
        self.dt
    }

    pub fn position_mm(&self) -> f64 {
        self.motion.angle_rad * self.plant.travel_mm_per_rad
    }

    pub fn skin_mm(&self) -> f64 {
        self.plant.skin_mm(self.position_mm())
    }

    /// Power stage off: no current; the (self-locking) mechanism holds still.
    pub fn off(&mut self) {
        self.motion.current_a = 0.0;
        self.motion.speed_rad_s = 0.0;
        self.motion.voltage_v = 0.0;
    }

    /// One step of `dt` with the bridge voltage `u` (limited to the supply here, as the
    /// bridge cannot give more).
    pub fn step(&mut self, u: f64) {
        self.steps(u, 1);
    }

    /// `n` steps of `dt` with the same bridge voltage `u` (a current regulator's sample):
    /// the plant's constants are worked out once for them, not at every step (a third of
    /// the simulated drive's time went to their divisions).
    pub fn steps(&mut self, u: f64, n: usize) {
        let p = &self.plant;
        let m = &p.motor;
        let dt = self.dt;
        let u = u.clamp(-m.supply_v, m.supply_v);
        let per_ohm = 1.0 / m.resistance_ohm;
        // The skin's torque per radian of the motor: its force per mm of actuator (the
        // divider's share) times mm per radian, twice, N m per rad (F dx = T dtheta).
        let divider = if p.mechanism_stiffness_n_per_mm <= 0.0 {
            1.0
        } else {
            p.mechanism_stiffness_n_per_mm / (p.mechanism_stiffness_n_per_mm + p.skin_stiffness_n_per_mm)
        };
        let load_per_rad = p.skin_stiffness_n_per_mm * divider * p.travel_mm_per_rad * p.travel_mm_per_rad / 1000.0;
        let dt_per_inertia = dt / m.inertia_kg_m2;
        let damping = 1.0 / (1.0 + dt * m.friction_nm_s_per_rad / m.inertia_kg_m2);
        // Dry friction: it takes up to its torque's worth of speed per step, and holds a
        // shaft it can stop (stiction).
        let dry = p.coulomb_friction_nm * dt_per_inertia;
        let s = &mut self.motion;
        s.voltage_v = u;
        for _ in 0..n {
            // Electrical part, exact for a step of constant u and w: L di/dt = u - r i - k_e w.
            let i_inf = (u - m.back_emf_v_s_per_rad * s.speed_rad_s) * per_ohm;
            s.current_a = i_inf + (s.current_a - i_inf) * self.elec_decay;
            if self.locked {
                s.speed_rad_s = 0.0;
                continue;
            }
            // Mechanical part: J dw/dt = k_t i - B w - T_l (semi-implicit Euler, stable for any B).
            let torque =
                m.torque_constant_nm_per_a * s.current_a - load_per_rad * s.angle_rad - self.external_torque_nm;
            s.speed_rad_s = (s.speed_rad_s + torque * dt_per_inertia) * damping;
            if dry > 0.0 {
                s.speed_rad_s =
                    if s.speed_rad_s.abs() <= dry { 0.0 } else { s.speed_rad_s - dry * s.speed_rad_s.signum() };
            }
            s.angle_rad += s.speed_rad_s * dt;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locked_rotor_current_follows_the_electrical_time_constant() {
        let c = crate::config::builtin();
        let mut p = Physics::new(Plant::from_config(&c), 1e-5);
        p.locked = true;
        let tau = c.motor.inductance_h / c.motor.resistance_ohm;
        let steps = (tau / 1e-5).round() as usize;
        for _ in 0..steps {
            p.step(c.motor.resistance_ohm); // a final current of 1 A
        }
        // After one time constant, 1 - 1/e of the final value (the electrical step is exact).
        assert!((p.motion.current_a - (1.0 - (-1.0f64).exp())).abs() < 0.01, "{}", p.motion.current_a);
        assert_eq!(p.motion.speed_rad_s, 0.0);
    }

    /// Dry friction holds a shaft whose torque it exceeds and slows one that turns by its
    /// torque over the inertia.
    #[test]
    fn coulomb_friction_holds_below_its_torque_and_brakes_above() {
        let mut c = crate::config::builtin();
        c.sim.plant.coulomb_friction_nm = Some(0.005);
        c.sim.skin_stiffness_n_per_mm = 0.0;
        let plant = Plant::true_of(&c);
        let mut p = Physics::new(plant.clone(), 1e-5);
        // 0.1 A x k_t is below 5 mN m: no motion.
        let kt = c.motor.torque_constant_nm_per_a;
        let i = 0.004 / kt;
        p.motion.current_a = i;
        for _ in 0..1000 {
            p.step(i * c.motor.resistance_ohm);
        }
        assert_eq!(p.motion.speed_rad_s, 0.0, "held by stiction");
        // Spinning free (no current), it stops at 5 mN m / J.
        let mut p = Physics::new(plant, 1e-5);
        p.motion.speed_rad_s = 100.0;
        let steps = 100;
        for _ in 0..steps {
            p.motion.current_a = 0.0;
            p.step(c.motor.back_emf_v_s_per_rad * p.motion.speed_rad_s);
        }
        let dry = 0.005 / c.motor.inertia_kg_m2 * steps as f64 * 1e-5;
        let viscous = 100.0 * c.motor.friction_nm_s_per_rad / c.motor.inertia_kg_m2 * steps as f64 * 1e-5;
        let lost = 100.0 - p.motion.speed_rad_s;
        assert!((lost - dry - viscous).abs() < 0.05 * dry, "lost {lost} rad/s, dry {dry} + viscous {viscous}");
        // With none given, the true plant is the model.
        assert_eq!(Plant::true_of(&crate::config::builtin()), Plant::from_config(&crate::config::builtin()));
    }

    #[test]
    fn the_bridge_cannot_exceed_the_supply() {
        let c = crate::config::builtin();
        let mut p = Physics::new(Plant::from_config(&c), 1e-5);
        p.step(1000.0);
        assert_eq!(p.motion.voltage_v, c.motor.supply_v);
    }
}
