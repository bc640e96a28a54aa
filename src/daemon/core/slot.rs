//! One drive's record in the core: what it last showed, what morphd gave it, and the
//! core's watch on it (a stop in flight, a reference to verify, the states it may not
//! leave unasked). The status's `DriveStatus` is built from it, in `Core::status` only.

use std::time::Instant;

use crate::canopen::NodeId;
use crate::canopen::nmt::NmtState;
use crate::cia402::State;
use crate::daemon::status::DriveStatus;

#[derive(Debug, Clone)]
pub(super) struct DriveSlot {
    pub(super) node: NodeId,
    pub(super) name: String,

    // What the drive last showed (its heartbeat, its feedback TPDO).
    pub(super) nmt: Option<NmtState>,
    pub(super) state: Option<State>,
    pub(super) statusword: Option<u16>,
    pub(super) position_mm: Option<f64>,
    /// The real skin displacement, dY_real.
    pub(super) lvdt_mm: Option<f64>,
    pub(super) target_reached: bool,
    pub(super) feedback_samples: u64,

    // What morphd gave it.
    /// The operator's setpoint (dY_opt) that stands for it, as shown.
    pub(super) setpoint_mm: Option<f64>,
    /// The target shown: setpoint plus trim (after a homing its zero, after a
    /// re-reference its position).
    pub(super) target_mm: Option<f64>,
    /// What was last sent to it: every later RPDO carries it.
    pub(super) sent_mm: f64,
    /// The LVDT trim added to the setpoint.
    pub(super) trim_mm: f64,
    pub(super) trim_at_limit: bool,

    // The core's watch on it.
    /// Its first fault since the last reset: the cause.
    pub(super) fault: Option<String>,
    /// Sent a quick stop and not yet seen stopping: when, and how many SDO fallbacks went.
    pub(super) stopping: Option<(Instant, u8)>,
    /// A quick stop was sent (or could not be) and the drive has not shown it stopping.
    pub(super) stop_unconfirmed: bool,
    /// Re-referenced from its LVDT to this position (mm): its next feedback must agree
    /// with its LVDT (`reference::verify`).
    pub(super) verify_reference: Option<f64>,
    /// Seen in NMT operational since supervision (re)started: leaving it unasked is a fault.
    pub(super) armed_nmt: bool,
    /// Seen in operation enabled since supervision (re)started: likewise.
    pub(super) armed_402: bool,
    /// A feedback came since the last job ended (its state is not older than what the
    /// job did to the drive).
    pub(super) heard_since_job: bool,
    /// Its error history 0x1003 as last read, newest first (`None` before the first read).
    pub(super) error_history: Option<Vec<u32>>,
    /// A read of 0x1003 is under way.
    pub(super) history_reading: bool,
}

/// An entry of 0x1003 as the status shows it: `0xIIIICCCC (text of the code)`.
pub(super) fn describe_history_entry(e: u32) -> String {
    let code = u16::try_from(e & 0xFFFF).expect("16 bits");
    format!("0x{e:08X} ({})", crate::canopen::emcy::describe_epos2(code))
}

impl DriveSlot {
    pub(super) fn new(node: NodeId, name: String) -> DriveSlot {
        DriveSlot {
            node,
            name,
            nmt: None,
            state: None,
            statusword: None,
            position_mm: None,
            lvdt_mm: None,
            target_reached: false,
            feedback_samples: 0,
            setpoint_mm: None,
            target_mm: None,
            sent_mm: 0.0,
            trim_mm: 0.0,
            trim_at_limit: false,
            fault: None,
            stopping: None,
            stop_unconfirmed: false,
            verify_reference: None,
            armed_nmt: false,
            armed_402: false,
            heard_since_job: true,
            error_history: None,
            history_reading: false,
        }
    }

    /// What the status shows of it; `feedback_age_s` is the watch's to say.
    pub(super) fn status(&self, feedback_age_s: Option<f64>) -> DriveStatus {
        DriveStatus {
            node: self.node,
            name: self.name.clone(),
            nmt: self.nmt,
            state: self.state,
            statusword: self.statusword,
            setpoint_mm: self.setpoint_mm,
            target_mm: self.target_mm,
            position_mm: self.position_mm,
            lvdt_mm: self.lvdt_mm,
            trim_mm: self.trim_mm,
            trim_at_limit: self.trim_at_limit,
            target_reached: self.target_reached,
            fault: self.fault.clone(),
            stop_unconfirmed: self.stop_unconfirmed,
            feedback_samples: self.feedback_samples,
            feedback_age_s,
            error_history: self.error_history.as_ref().map(|h| h.iter().map(|&e| describe_history_entry(e)).collect()),
        }
    }

    /// No trim: the setpoint is the target (a new setpoint, a homing, a reset).
    pub(super) fn clear_trim(&mut self) {
        self.trim_mm = 0.0;
        self.trim_at_limit = false;
    }

    /// Its stop is confirmed (seen stopping, or enabled again by a reset).
    pub(super) fn stop_confirmed(&mut self) {
        self.stopping = None;
        self.stop_unconfirmed = false;
    }

    /// Nothing is heard from it any more (the bus went down): what was heard before
    /// must not look live, and the states it was watched in are no longer known.
    pub(super) fn forget_heard(&mut self) {
        self.nmt = None;
        self.state = None;
        self.statusword = None;
        self.position_mm = None;
        self.lvdt_mm = None;
        self.target_reached = false;
        self.armed_nmt = false;
        self.armed_402 = false;
    }
}
