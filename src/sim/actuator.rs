//! The paper's actuator in software: the BLDC line model (Eqs 8-18) with the cascade of
//! Fig. 7 (position P(ID) -> speed PI -> current PI), voltage saturation, anti-windup,
//! the rotation-to-travel mechanism, a skin load that grows with displacement and an
//! actuator-to-skin compliance. Pure and deterministic: it advances by fixed steps.

use std::f64::consts::TAU;
use std::time::Duration;

use crate::config::{Config, Mechanism, Motor};
use crate::gains::SiLoop;

/// Physical parameters, SI.
#[derive(Debug, Clone, PartialEq)]
pub struct Plant {
    pub resistance_ohm: f64,
    pub inductance_h: f64,
    pub torque_constant_nm_per_a: f64,
    pub back_emf_v_s_per_rad: f64,
    pub inertia_kg_m2: f64,
    pub friction_nm_s_per_rad: f64,
    pub supply_v: f64,
    pub max_current_a: f64,
    pub max_speed_rad_s: f64,
    /// Linear travel per radian of the motor, in mm.
    pub travel_mm_per_rad: f64,
    pub skin_stiffness_n_per_mm: f64,
    /// 0 = rigid.
    pub mechanism_stiffness_n_per_mm: f64,
}

impl Plant {
    pub fn new(motor: &Motor, mechanism: &Mechanism, sim: &crate::config::Sim) -> Plant {
        Plant {
            resistance_ohm: motor.resistance_ohm,
            inductance_h: motor.inductance_h,
            torque_constant_nm_per_a: motor.torque_constant_nm_per_a,
            back_emf_v_s_per_rad: motor.back_emf_v_s_per_rad,
            inertia_kg_m2: motor.inertia_kg_m2,
            friction_nm_s_per_rad: motor.friction_nm_s_per_rad,
            supply_v: motor.supply_v,
            max_current_a: f64::from(motor.max_current_ma) / 1000.0,
            max_speed_rad_s: f64::from(motor.max_speed_rpm) * TAU / 60.0,
            travel_mm_per_rad: mechanism.travel_mm_per_rev / TAU,
            skin_stiffness_n_per_mm: sim.skin_stiffness_n_per_mm,
            mechanism_stiffness_n_per_mm: sim.mechanism_stiffness_n_per_mm,
        }
    }

    pub fn from_config(c: &Config) -> Plant {
        Plant::new(&c.motor, &c.mechanism, &c.sim)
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

/// The three loops' gains in SI units, as the drive would apply them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopGains {
    pub current: SiLoop,
    pub speed: SiLoop,
    pub position: SiLoop,
}

/// What the cascade is asked to follow.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Reference {
    /// Power stage off: no current, the (self-locking) mechanism holds still.
    Off,
    /// Motor angle in rad: the full cascade.
    Position(f64),
    /// Current in A: the current loop alone (for the locked-rotor test).
    Current(f64),
}

/// The actuator's state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct State {
    pub current_a: f64,
    pub speed_rad_s: f64,
    pub angle_rad: f64,
    pub voltage_v: f64,
    pub current_ref_a: f64,
    pub speed_ref_rad_s: f64,
    current_integral: f64,
    speed_integral: f64,
    position_integral: f64,
    previous_position_error: Option<f64>,
}

#[derive(Debug, Clone)]
pub struct Actuator {
    pub plant: Plant,
    pub gains: LoopGains,
    dt: f64,
    /// Rotor held still (a jam, or the locked-rotor test).
    pub locked: bool,
    pub state: State,
    elec_decay: f64,
}

/// One PI(D) step: `kp e + integral + extra`, saturated at +-limit. `integral` holds the
/// integral of `ki e`; it integrates only when that does not push further into the
/// saturation (anti-windup by conditional integration).
fn pi(integral: &mut f64, g: SiLoop, e: f64, extra: f64, limit: f64, dt: f64) -> f64 {
    let unsat = g.kp * e + *integral + extra;
    let (out, sat) = saturate(unsat, limit);
    if !sat || unsat.signum() != e.signum() {
        *integral += g.ki * e * dt;
    }
    out
}

/// Saturates `x` to +-limit; reports whether it did.
fn saturate(x: f64, limit: f64) -> (f64, bool) {
    if x > limit {
        (limit, true)
    } else if x < -limit {
        (-limit, true)
    } else {
        (x, false)
    }
}

impl Actuator {
    pub fn new(plant: Plant, gains: LoopGains, time_step: Duration) -> Actuator {
        let dt = time_step.as_secs_f64();
        let elec_decay = (-dt * plant.resistance_ohm / plant.inductance_h).exp();
        Actuator { plant, gains, dt, locked: false, state: State::default(), elec_decay }
    }

    pub fn time_step(&self) -> Duration {
        Duration::from_secs_f64(self.dt)
    }

    pub fn position_mm(&self) -> f64 {
        self.state.angle_rad * self.plant.travel_mm_per_rad
    }

    pub fn skin_mm(&self) -> f64 {
        self.plant.skin_mm(self.position_mm())
    }

    pub fn angle_for_mm(&self, mm: f64) -> f64 {
        mm / self.plant.travel_mm_per_rad
    }

    /// Clears the controllers' memory (on enable, after a fault).
    pub fn reset_controllers(&mut self) {
        let s = &mut self.state;
        s.current_integral = 0.0;
        s.speed_integral = 0.0;
        s.position_integral = 0.0;
        s.previous_position_error = None;
    }

    /// One fixed step.
    pub fn step(&mut self, reference: Reference) {
        let p = &self.plant;
        let g = self.gains;
        let dt = self.dt;
        let s = &mut self.state;
        let current_ref = match reference {
            Reference::Off => {
                s.current_a = 0.0;
                s.speed_rad_s = 0.0;
                s.voltage_v = 0.0;
                s.current_ref_a = 0.0;
                s.speed_ref_rad_s = 0.0;
                return;
            }
            Reference::Current(i) => i,
            Reference::Position(target) => {
                let e = target - s.angle_rad;
                let de = s.previous_position_error.map_or(0.0, |prev| (e - prev) / dt);
                s.previous_position_error = Some(e);
                let w_ref = pi(&mut s.position_integral, g.position, e, g.position.kd * de, p.max_speed_rad_s, dt);
                s.speed_ref_rad_s = w_ref;
                // Speed PI; its output is the current reference (paper, Fig. 7).
                pi(&mut s.speed_integral, g.speed, w_ref - s.speed_rad_s, 0.0, p.max_current_a, dt)
            }
        };
        s.current_ref_a = current_ref;
        // Current PI; its output is the bridge voltage, limited by the supply.
        let u = pi(&mut s.current_integral, g.current, current_ref - s.current_a, 0.0, p.supply_v, dt);
        s.voltage_v = u;
        // Electrical part, exact for a step of constant u and w: L di/dt = u - r i - k_e w.
        let i_inf = (u - p.back_emf_v_s_per_rad * s.speed_rad_s) / p.resistance_ohm;
        s.current_a = i_inf + (s.current_a - i_inf) * self.elec_decay;
        if self.locked {
            s.speed_rad_s = 0.0;
            return;
        }
        // Mechanical part: J dw/dt = k_t i - B w - T_l (semi-implicit Euler, stable for any B).
        let load = p.load_torque_nm(s.angle_rad * p.travel_mm_per_rad);
        let torque = p.torque_constant_nm_per_a * s.current_a - load;
        s.speed_rad_s =
            (s.speed_rad_s + dt * torque / p.inertia_kg_m2) / (1.0 + dt * p.friction_nm_s_per_rad / p.inertia_kg_m2);
        s.angle_rad += s.speed_rad_s * dt;
    }
}

#[cfg(test)]
mod tests;
