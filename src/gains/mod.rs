//! The gain engine: IMC tuning of the three loops, and SI <-> EPOS unit conversion
//! checked against the object dictionary. Pure: no I/O, no clock.

pub mod imc;
pub mod margins;
pub mod table;

/// The gain specification and factor types live a layer down, in `crate::model`, so
/// that `config` (which holds them) and `gains` (which computes with them) do not import
/// each other.
pub use crate::model::factors;
pub use crate::model::{Factors, GainsSpec, LoopSpec, SiGains, SiLoop};
pub use table::{GainError, GainRow, Loop, OutOfRange, Term, gain_table};

use crate::model::Motor;

impl GainsSpec {
    /// Resolves IMC specifications against the motor model.
    /// The configuration validates which method each loop may use; a method a loop
    /// does not have falls back to that loop's own design with the same bandwidth.
    pub fn resolve(&self, motor: &Motor) -> SiGains {
        let pick = |spec: LoopSpec, design: fn(&Motor, f64) -> SiLoop| match spec {
            LoopSpec::Imc { bandwidth_rad_s } | LoopSpec::PolePlacement { bandwidth_rad_s } => {
                design(motor, bandwidth_rad_s)
            }
            LoopSpec::InnerLoop { bandwidth_rad_s } => imc::speed_inner_loop(motor, bandwidth_rad_s),
            LoopSpec::Explicit(g) => g,
        };
        SiGains {
            current: pick(self.current, imc::current_loop),
            speed: pick(self.speed, imc::speed_loop),
            position: pick(self.position, imc::position_pid),
        }
    }
}
