//! The CANopen protocol, sans I/O: wire types, COB-ID classification, and the state
//! machines (SDO client, NMT, heartbeat consumer, EMCY, SYNC, PDO). Nothing here reads
//! the clock, awaits, or touches a socket: inputs are frames and `now`, outputs are
//! frames, events and the next deadline.

// Numeric casts are checked (`try_from`) or allowed one by one with the reason they
// cannot truncate (issue 23): a value sent to a drive is never cut silently. Tests may
// cast freely.
#![cfg_attr(
    not(test),
    deny(
        clippy::cast_possible_truncation,
        clippy::cast_sign_loss,
        clippy::cast_possible_wrap,
        clippy::cast_precision_loss,
        clippy::cast_lossless
    )
)]

pub mod cob;
pub mod describe;
pub mod frame;
pub mod sdo;
/// The wire identifiers live a layer down, in `crate::wire`.
pub use crate::wire::ids as types;

pub use frame::Frame;
pub use types::{CobId, NodeId, ObjectIndex};
pub mod emcy;
pub mod heartbeat;
pub mod master;
pub mod nmt;
pub mod pdo;
pub mod sync;
