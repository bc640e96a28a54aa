//! The gain engine: IMC tuning of the three loops, and SI <-> EPOS unit conversion
//! checked against the object dictionary. Pure: no I/O, no clock.

pub mod factors;
pub mod imc;
pub mod table;

pub use factors::Factors;
pub use table::{GainError, GainRow, Loop, OutOfRange, Term, gain_table};

use crate::config::Motor;

/// How one loop's gains are obtained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LoopSpec {
    /// Internal Model Control with closed-loop bandwidth `w_c`.
    Imc { bandwidth_rad_s: f64 },
    /// Gains written in SI units.
    Explicit { kp: f64, ki: f64, kd: f64 },
}

/// The gain specification of the three loops.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainsSpec {
    pub current: LoopSpec,
    pub speed: LoopSpec,
    pub position: LoopSpec,
}

/// Gains of one loop in SI units (kd only for the position loop).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SiLoop {
    pub kp: f64,
    pub ki: f64,
    pub kd: f64,
}

/// The SI gains of the cascade: current PI (V/A, V/(A s)), speed PI (A s/rad, A/rad),
/// position PID (P in 1/s in the paper's cascade).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SiGains {
    pub current: SiLoop,
    pub speed: SiLoop,
    pub position: SiLoop,
}

impl GainsSpec {
    /// Resolves IMC specifications against the motor model.
    pub fn resolve(&self, motor: &Motor) -> SiGains {
        let pick = |spec: LoopSpec, imc: fn(&Motor, f64) -> SiLoop| match spec {
            LoopSpec::Imc { bandwidth_rad_s } => imc(motor, bandwidth_rad_s),
            LoopSpec::Explicit { kp, ki, kd } => SiLoop { kp, ki, kd },
        };
        SiGains {
            current: pick(self.current, imc::current_loop),
            speed: pick(self.speed, imc::speed_loop),
            position: pick(self.position, |_, w| imc::position_loop(w)),
        }
    }
}
