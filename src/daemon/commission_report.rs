//! What commissioning found, as data: each drive's outcome, the failed step with its
//! object and abort code, the whole run's report (printed, or as JSON). No I/O: the
//! core carries a report in `JobFailure` and the CLI and API print it.

use std::fmt;
use std::path::PathBuf;

use serde::Serialize;

use crate::canopen::sdo::AbortCode;
use crate::canopen::{NodeId, ObjectIndex};
use crate::sim::check::GainCheck;

/// How commissioning of one drive ended.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "snake_case", tag = "status", content = "detail")]
pub enum Outcome {
    Ok,
    /// It does not answer.
    Absent(String),
    WrongIdentity(String),
    /// A step failed: where, on which object, with which abort code.
    Failed(CommissionError),
    /// The gain check refused the gain set: nothing was written to the drive.
    GainsRefused(Vec<String>),
    /// Stopped by a signal between two transfers: what was and was not done.
    Interrupted(String),
}

/// The step of commissioning that failed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Step {
    Identity,
    PreOperational,
    PowerStageOff,
    Read,
    Write,
    PdoSequence,
    ReadBack,
    Store,
    Dcf,
}

/// Why commissioning of one drive failed, with everything a report or JSON needs.
#[derive(Debug, Clone, PartialEq, Serialize, thiserror::Error)]
#[error("{message}")]
pub struct CommissionError {
    pub node: NodeId,
    pub step: Step,
    #[serde(serialize_with = "ser_object")]
    pub object: Option<ObjectIndex>,
    /// The value being written, as text.
    pub value: Option<String>,
    /// The SDO abort code involved (the drive's, or the one morphd sent on a timeout).
    #[serde(serialize_with = "ser_abort")]
    pub abort_code: Option<AbortCode>,
    /// The whole sentence, as the report prints it.
    pub message: String,
}

fn ser_object<S: serde::Serializer>(o: &Option<ObjectIndex>, s: S) -> Result<S::Ok, S::Error> {
    match o {
        Some(o) => s.serialize_str(&o.to_string()),
        None => s.serialize_none(),
    }
}

fn ser_abort<S: serde::Serializer>(c: &Option<AbortCode>, s: S) -> Result<S::Ok, S::Error> {
    match c {
        Some(c) => s.serialize_str(&format!("0x{:08X}", c.0)),
        None => s.serialize_none(),
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DriveReport {
    pub node: NodeId,
    pub name: String,
    pub outcome: Outcome,
    pub written: usize,
    pub unchanged: usize,
    pub verified: usize,
    pub stored: bool,
    pub dcf: Option<PathBuf>,
}

/// The whole run's report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub drives: Vec<DriveReport>,
    /// The simulation of the drive's loops with the gains of this run.
    pub gain_check: Option<GainCheck>,
    /// Set when gains that failed the check were written anyway: what failed.
    pub unchecked_gains_written: Option<Vec<String>>,
}

impl Report {
    pub fn all_ok(&self) -> bool {
        self.drives.iter().all(|d| d.outcome == Outcome::Ok)
    }

    /// The gain check refused the set: nothing was written to any drive.
    pub fn gains_refused(&self) -> bool {
        self.drives.iter().any(|d| matches!(d.outcome, Outcome::GainsRefused(_)))
    }

    pub fn interrupted(&self) -> bool {
        self.drives.iter().any(|d| matches!(d.outcome, Outcome::Interrupted(_)))
    }
}

impl fmt::Display for Outcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Outcome::Ok => f.write_str("ok"),
            Outcome::Absent(s) => write!(f, "ABSENT: {s}"),
            Outcome::WrongIdentity(s) => write!(f, "WRONG IDENTITY: {s}"),
            Outcome::Failed(e) => write!(f, "FAILED: {e}"),
            Outcome::GainsRefused(r) => write!(f, "REFUSED BY THE GAIN CHECK, nothing written: {}", r.join("; ")),
            Outcome::Interrupted(s) => write!(f, "INTERRUPTED: {s}"),
        }
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{:<5} {:<8} {:>7} {:>9} {:>8} {:<6} result",
            "node", "name", "written", "unchanged", "verified", "stored"
        )?;
        for d in &self.drives {
            let result = d.outcome.to_string();
            writeln!(
                f,
                "{:<5} {:<8} {:>7} {:>9} {:>8} {:<6} {result}",
                d.node.to_string(),
                d.name,
                d.written,
                d.unchanged,
                d.verified,
                if d.stored { "yes" } else { "no" }
            )?;
        }
        if let Some(failures) = &self.unchecked_gains_written {
            writeln!(f, "WARNING: gains that fail the gain check were written (--accept-unchecked-gains):")?;
            for line in failures {
                writeln!(f, "  {line}")?;
            }
        }
        Ok(())
    }
}
