//! What the operator asks of the supervisor, and every reason it can say no. The HTTP
//! mapping of a refusal lives in `api`; here a refusal is a cause with its data.

use super::failure::JobFailure;
use super::setpoints::SetpointError;
use super::status::Mode;

#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    /// One displacement per configured drive, in mm, in the order of the configuration.
    Setpoint(Vec<f64>),
    FlightCase(u32),
    Mode(Mode),
    Estop,
    Reset,
    /// Re-reference every drive that lost its position zero from its LVDT: the skin's
    /// measured displacement becomes the drive's position, no motion.
    Rereference,
}

impl Request {
    /// What was asked, for the event log: "set-point [0.5, 0.5] mm", "mode homing".
    pub fn describe(&self) -> String {
        match self {
            Request::Setpoint(dy) => format!("set-point {dy:?} mm"),
            Request::FlightCase(id) => format!("flight case {id}"),
            Request::Mode(m) => format!("mode {m}"),
            Request::Estop => "E-stop".into(),
            Request::Reset => "reset".into(),
            Request::Rereference => "re-reference".into(),
        }
    }
}

/// Why a request was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Refusal {
    #[error("in E-stop: POST /api/reset first")]
    InEstop,
    #[error("{what} are taken in {needed} mode; the mode is {actual}")]
    WrongMode { what: &'static str, needed: Mode, actual: Mode },
    #[error("flight case {id} is not in {table}")]
    UnknownFlightCase { id: u32, table: String },
    #[error(transparent)]
    Setpoint(#[from] SetpointError),
    #[error("E-stop is POST /api/estop")]
    EstopIsNotAMode,
    #[error("{running} is running; wait for it to end (E-stop stops it)")]
    Busy { running: &'static str },
    #[error("{what} was stopped by an E-stop before it ended")]
    Cancelled { what: &'static str },
    /// The job a request started failed: which job, and how.
    #[error("{job} failed: {failure}")]
    Failed { job: &'static str, failure: JobFailure },
    #[error("the supervisor has stopped")]
    Stopped,
    #[error(
        "node(s) {nodes} lost their position reference (a reboot, or a bus outage during which one may have gone unseen; incremental encoder): re-reference them from their LVDTs (POST /api/rereference, no motion) or home them (mode homing: the present position becomes zero); no setpoint moves them before"
    )]
    NotReferenced { nodes: String },
    #[error(
        "bus {bus} is down ({reason}): nothing can reach the drives; morphd reopens it by itself, re-commissions the drives when it is back, then waits for a reset"
    )]
    BusDown { bus: String, reason: String },
    #[error(
        "setpoints come faster than the bus budget takes them: at most one every {interval_ms:.1} ms (the drives take one per SYNC period, each costs two frames per drive); this one was not sent, the next may come in {wait_ms:.1} ms"
    )]
    TooFast { interval_ms: f64, wait_ms: f64 },
    #[error("no drive needs re-referencing: every drive's position is referenced")]
    NothingToReference,
    #[error(
        "node {node} cannot be re-referenced from its LVDT now: {why} (it must be in operation enabled with fresh feedback)"
    )]
    CannotReference { node: String, why: &'static str },
    #[error(
        "E-stop latched, but bus {bus} is down ({reason}): no stop could be sent now. It goes out the moment the bus is back; until then only the drives' own watch of the master's heartbeat (0x1016) stops them"
    )]
    EstopNotSent { bus: String, reason: String },
}
