//! The wire vocabulary every layer shares, at the bottom of the crate: node ids, object
//! indices and COB-IDs (`ids`), and CANopen data types with their values (`value`). It
//! imports nothing of the crate, so `canopen` and `od` both build on it without a cycle.

pub mod ids;
pub mod value;

pub use ids::{CobId, CobIdError, NodeId, NodeIdError, ObjectIndex, is_interface_name};
pub use value::{DataType, Value, ValueError};
