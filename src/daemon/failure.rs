//! Why a job on the drives failed, as data: the procedure errors of each drive, the
//! commissioning report, the plan that could not be made. The core carries them from the
//! job's end to the reply (`Refusal::Failed`); the CLI and the API print them, once.

use crate::bus::RequestError;
use crate::canopen::NodeId;
use crate::cia402::{EnableError, HomingError};
use crate::drive_plan::PlanError;

use super::commission_report::Report;

/// Why a procedure on one drive did not finish.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProcedureError {
    #[error("node {node}: {error}")]
    Enable { node: NodeId, error: EnableError },
    #[error("node {node}: {error}")]
    Homing { node: NodeId, error: HomingError, sdo: Option<RequestError> },
    #[error("node {node}: {error}")]
    Sdo { node: NodeId, error: RequestError },
    #[error("node {node}: after re-referencing its position reads {actual} counts, not the {wanted} given")]
    Reference { node: NodeId, wanted: i32, actual: i64 },
    #[error(
        "node {node}: the E-stop's quick stop, delivered first by the reset, is not confirmed (statusword 0x{statusword:04X}): nothing was enabled"
    )]
    StopNotConfirmed { node: NodeId, statusword: u16 },
}

/// Every drive's error of a procedure run on all of them.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}", .0.iter().map(ToString::to_string).collect::<Vec<_>>().join("; "))]
pub struct ProcedureErrors(pub Vec<ProcedureError>);

/// How a job (`core::Job`) failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JobFailure {
    /// Commissioning ran and some drive did not pass: the whole run's report.
    #[error("a drive was not commissioned:\n{0}")]
    Commissioning(Box<Report>),
    /// No commissioning plan could be made (the configuration against the dictionary).
    #[error("no commissioning plan: {0}")]
    Plan(PlanError),
    /// A procedure on the drives (NMT start, enable, homing, re-referencing) failed.
    #[error("{0}")]
    Procedure(ProcedureErrors),
}
