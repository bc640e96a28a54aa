//! The simulated EPOS2 drive: the actuator's physics (`plant`), the EPOS2's own sampled
//! regulation (`epos2`), its CiA 402 device (`drive`), the LVDT, and the CANopen node
//! around them. The paper's continuous cascade stays as a reference (`paper_model`). The
//! physics, the regulation and the node are sans-I/O; `runner` puts nodes on a bus.

pub mod check;
pub mod control;
pub mod drive;
pub mod epos2;
/// The faults the simulated drives take (defined in `model`, so the configuration can
/// name them without importing `sim`).
pub use crate::model::faults;
pub mod lvdt;
pub mod node;
pub mod offline;
pub mod paper_model;
pub mod pdo_rules;
pub mod plant;
pub mod plot;
pub mod profile;
pub mod runner;
pub mod store;
