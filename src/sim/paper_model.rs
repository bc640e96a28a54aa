//! The paper's model, kept by name as a reference: the continuous cascade of Fig. 7
//! (position P(ID) -> speed PI -> current PI) with voltage saturation and anti-windup, on
//! the plant of `sim::plant`. This is NOT what an EPOS2 runs (see `sim::epos2`): it
//! reproduces the paper's Figs. 10-11 and its locked-rotor time constant 1/w_c, and
//! `morphd simulate --model paper` runs it. Pure and deterministic: fixed steps.

use std::time::Duration;

use super::control::pi_step;
pub use super::plant::Plant;
use super::plant::{Motion, Physics};
use crate::gains::SiLoop;

/// The paper's position P gain K_Pp (Eq. 25), in 1/s: a speed reference per position
/// error. It belongs to this model only; an EPOS2's position regulator has no such gain.
pub const PAPER_POSITION_KP_PER_S: f64 = 2.0;

/// The paper's three loops' gains in SI units. Not `model::SiGains`: there the position
/// loop is the EPOS2's PID whose output is a current (A/rad); here it is the paper's P(ID)
/// whose output is a speed reference (K_Pp in 1/s, Eq. 25), a quantity no EPOS2 has.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PaperGains {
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

/// The cascade's signals and memory (the physics is in `physics.motion`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct State {
    pub current_ref_a: f64,
    pub speed_ref_rad_s: f64,
    current_integral: f64,
    speed_integral: f64,
    position_integral: f64,
    previous_position_error: Option<f64>,
}

/// The paper's Fig. 7 cascade on the plant, in continuous time (integrated at `dt`).
#[derive(Debug, Clone)]
pub struct PaperModel {
    pub physics: Physics,
    pub gains: PaperGains,
    pub state: State,
}

impl PaperModel {
    pub fn new(plant: Plant, gains: PaperGains, time_step: Duration) -> PaperModel {
        PaperModel { physics: Physics::new(plant, time_step.as_secs_f64()), gains, state: State::default() }
    }

    pub fn plant(&self) -> &Plant {
        &self.physics.plant
    }

    pub fn motion(&self) -> &Motion {
        &self.physics.motion
    }

    pub fn time_step(&self) -> Duration {
        Duration::from_secs_f64(self.physics.dt_s())
    }

    pub fn position_mm(&self) -> f64 {
        self.physics.position_mm()
    }

    pub fn skin_mm(&self) -> f64 {
        self.physics.skin_mm()
    }

    pub fn angle_for_mm(&self, mm: f64) -> f64 {
        mm / self.physics.plant.travel_mm_per_rad
    }

    /// One fixed step.
    pub fn step(&mut self, reference: Reference) {
        let p = &self.physics.plant;
        let m = self.physics.motion;
        let g = self.gains;
        let dt = self.physics.dt_s();
        let s = &mut self.state;
        let current_ref = match reference {
            Reference::Off => {
                s.current_ref_a = 0.0;
                s.speed_ref_rad_s = 0.0;
                self.physics.off();
                return;
            }
            Reference::Current(i) => i,
            Reference::Position(target) => {
                let e = target - m.angle_rad;
                let de = s.previous_position_error.map_or(0.0, |prev| (e - prev) / dt);
                s.previous_position_error = Some(e);
                let w_ref = pi_step(
                    &mut s.position_integral,
                    g.position.kp,
                    g.position.ki * dt,
                    e,
                    g.position.kd * de,
                    p.max_speed_rad_s,
                );
                s.speed_ref_rad_s = w_ref;
                // Speed PI; its output is the current reference (paper, Fig. 7).
                pi_step(&mut s.speed_integral, g.speed.kp, g.speed.ki * dt, w_ref - m.speed_rad_s, 0.0, p.max_current_a)
            }
        };
        s.current_ref_a = current_ref;
        // Current PI; its output is the bridge voltage, limited by the supply.
        let u = pi_step(
            &mut s.current_integral,
            g.current.kp,
            g.current.ki * dt,
            current_ref - m.current_a,
            0.0,
            p.motor.supply_v,
        );
        self.physics.step(u);
    }
}

#[cfg(test)]
mod tests;
