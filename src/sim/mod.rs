//! The simulated EPOS2 drive: the paper's actuator (`actuator`), the LVDT, and the
//! CANopen node around them. The physics and the node are sans-I/O; `runner` puts
//! nodes on a bus.

pub mod actuator;
pub mod drive;
pub mod faults;
pub mod lvdt;
pub mod node;
pub mod offline;
pub mod pdo_rules;
pub mod plot;
pub mod profile;
pub mod runner;
pub mod store;
