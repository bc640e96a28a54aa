//! The model types that the configuration describes and the engines compute with: the
//! motor, the gain specification and the SI gains, the SI-to-EPOS factor tables. Plain
//! data, no logic beyond constructors: `config` and `gains` both build on it, so neither
//! imports the other. `faults` are the simulated drive's injectable faults as the
//! configuration names them (`[sim] faults`), which `sim` carries out.

pub mod factors;
pub mod faults;
pub mod gains;
pub mod motor;

pub use factors::Factors;
pub use gains::{GainsSpec, LoopSpec, SiGains, SiLoop};
pub use motor::Motor;
