//! What the driver counts, for `/metrics`: frames by COB-ID class and direction, SDO
//! requests and how they ended, the SYNC producer's intervals. Shared with the handle
//! (`BusHandle::stats`); the driver is the only writer.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use crate::canopen::cob::{CobKind, classify};
use crate::canopen::{Frame, sdo::SdoError};

/// The COB-ID classes counted, in the order of `BusCounters::frames`.
pub const CLASSES: [&str; 10] =
    ["nmt", "sync", "emcy", "tpdo", "rpdo", "sdo_tx", "sdo_rx", "heartbeat", "other", "foreign"];

fn class_index(f: &Frame) -> usize {
    match classify(f.id()) {
        CobKind::Nmt => 0,
        CobKind::Sync => 1,
        CobKind::Emcy(_) => 2,
        CobKind::Tpdo(..) => 3,
        CobKind::Rpdo(..) => 4,
        CobKind::SdoTx(_) => 5,
        CobKind::SdoRx(_) => 6,
        CobKind::Heartbeat(_) => 7,
        CobKind::Other => 8,
    }
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct BusCounters {
    /// [class][0 = received, 1 = sent]
    pub frames: [[u64; 2]; CLASSES.len()],
    pub sdo_requests: u64,
    pub sdo_timeouts: u64,
    /// Aborted by the drive.
    pub sdo_aborts: u64,
    /// Ended by a protocol error on our side (abort sent).
    pub sdo_protocol_errors: u64,
    /// Powering controlwords refused by the closed power gate (an E-stop stood).
    pub sdo_gated: u64,
    pub sdo_stale_replies: u64,
    pub sync_sent: u64,
    /// The latest interval between two SYNCs sent, and the largest deviation from the
    /// period seen so far.
    pub sync_last_interval: Option<Duration>,
    pub sync_max_deviation: Duration,
    pub sync_period: Option<Duration>,
    #[doc(hidden)]
    pub last_sync: Option<Instant>,
}

impl BusCounters {
    pub fn frame(&mut self, f: &Frame, sent: bool, now: Instant) {
        let i = class_index(f);
        self.frames[i][usize::from(sent)] += 1;
        if sent && i == 1 {
            self.sync_sent += 1;
            if let Some(last) = self.last_sync {
                let d = now - last;
                self.sync_last_interval = Some(d);
                if let Some(p) = self.sync_period {
                    let dev = d.abs_diff(p);
                    self.sync_max_deviation = self.sync_max_deviation.max(dev);
                }
            }
            self.last_sync = Some(now);
        }
    }

    pub fn foreign(&mut self) {
        self.frames[CLASSES.len() - 1][0] += 1;
    }

    pub fn sdo_done(&mut self, result: &Result<(), &SdoError>) {
        match result {
            Ok(()) => {}
            Err(SdoError::Timeout { .. }) => self.sdo_timeouts += 1,
            Err(SdoError::Aborted { .. }) => self.sdo_aborts += 1,
            Err(SdoError::Protocol { .. }) => self.sdo_protocol_errors += 1,
            Err(SdoError::Gated { .. }) => self.sdo_gated += 1,
            // Refused before anything went on the bus: no bus event to count.
            Err(SdoError::TooLarge { .. }) => {}
        }
    }
}

pub type SharedCounters = Arc<Mutex<BusCounters>>;
