//! What the operator sees: the mode, each drive's state and feedback, faults, the log.

use serde::Serialize;

use crate::canopen::NodeId;
use crate::canopen::nmt::NmtState;
use crate::cia402::State;

/// The operating modes of the paper's GUI.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    Manual,
    FlightCase,
    Homing,
    Estop,
}

impl std::fmt::Display for Mode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Mode::Manual => "manual",
            Mode::FlightCase => "flight_case",
            Mode::Homing => "homing",
            Mode::Estop => "estop",
        })
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DriveStatus {
    pub node: NodeId,
    pub name: String,
    pub nmt: Option<NmtState>,
    pub state: Option<State>,
    pub statusword: Option<u16>,
    /// The operator's setpoint (dY_opt).
    pub setpoint_mm: Option<f64>,
    /// What was sent to the drive: setpoint plus the LVDT trim.
    pub target_mm: Option<f64>,
    pub position_mm: Option<f64>,
    /// The real skin displacement, dY_real.
    pub lvdt_mm: Option<f64>,
    pub trim_mm: f64,
    pub trim_at_limit: bool,
    pub target_reached: bool,
    pub fault: Option<String>,
    /// A quick stop was sent and the drive has not shown it stopping (neither by its
    /// feedback nor by its statusword read over SDO).
    pub stop_unconfirmed: bool,
    pub feedback_samples: u64,
    /// Seconds since this drive's last feedback TPDO (as of the status's time).
    pub feedback_age_s: Option<f64>,
    /// Its error history (0x1003), newest first, as last read (at the start and after
    /// each EMCY): `0xIIIICCCC (text)`; `None` before the first read.
    pub error_history: Option<Vec<String>>,
}

/// What the supervisor counted since it started, for `/metrics`.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct Counters {
    pub heartbeat_losses: u64,
    pub emcy: u64,
    pub setpoints_accepted: u64,
    pub setpoints_refused: u64,
    /// Accepted set-points replaced by a later one before the drives took them.
    pub setpoints_superseded: u64,
    /// Drives found with late feedback TPDOs (each drive at each stall), whether the log
    /// told it alone or in a sum.
    pub feedback_late: u64,
}

/// The bus under the drives, as the supervisor last heard from its driver.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BusStatus {
    pub name: String,
    pub up: bool,
    /// Why it is down, while it is.
    pub down_reason: Option<String>,
    /// Times it went down since supervision started.
    pub outages: u32,
    /// Frames the kernel dropped before morphd read them (`SO_RXQ_OVFL`), all sockets.
    pub kernel_drops: u64,
}

/// One line for a link event (the status log, `morphd monitor`).
pub fn describe_link(ev: &crate::canopen::master::LinkEvent) -> String {
    use crate::canopen::master::LinkEvent;
    match ev {
        LinkEvent::Down { bus, reason } => format!("bus {bus} is down: {reason}"),
        LinkEvent::Up { bus, outage } => format!("bus {bus} is back after {} ms", outage.as_millis()),
        LinkEvent::KernelDrops { bus, total } => {
            format!("bus {bus}: the kernel dropped received frames ({total} so far): its receive queue was full")
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Status {
    /// Seconds since supervision started, as of the latest input (the recording's and
    /// the log's time base).
    pub t_s: f64,
    pub mode: Mode,
    /// While in E-stop: what entered it (the operator and who, a fault and its cause, a
    /// restart waiting for its reset, a bus outage).
    pub estop_cause: Option<String>,
    pub flight_case: Option<u32>,
    /// The procedure running on the drives, if any: `homing`, `reset`,
    /// `recommissioning`, `rereferencing` (an E-stop cancels it).
    pub job: Option<&'static str>,
    pub bus: BusStatus,
    pub counters: Counters,
    pub drives: Vec<DriveStatus>,
    /// The latest events as lines (`[t s] message`), newest last.
    pub log: Vec<String>,
    /// The same latest events with their fields (severity, kind, nodes, code, ...).
    pub events: Vec<crate::daemon::events::Event>,
    pub recording: Option<Counts>,
}

pub const LOG_LINES: usize = 50;

/// What the recorder wrote, for the status and the shutdown message.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Counts {
    pub frames_received: u64,
    pub frames_written: u64,
    pub feedback_rows: u64,
    pub setpoint_rows: u64,
    pub event_rows: u64,
    /// Frames the kernel dropped on the bus before morphd read them (`SO_RXQ_OVFL`):
    /// they are in no count above, and the recording is incomplete when this is not 0.
    pub kernel_drops: u64,
    /// Recording stopped at a failed write (disk full): the files end there.
    pub failed: bool,
}

impl Counts {
    /// Every frame that reached the interface is in `bus.log`.
    pub fn complete(&self) -> bool {
        self.kernel_drops == 0 && !self.failed && self.frames_written == self.frames_received
    }
}
