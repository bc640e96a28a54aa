//! What verifying the drives against the commissioning plan found, as data: each drive's
//! differences (object, name, the drive's value, the planned one, gains in SI). No I/O:
//! `daemon::verify` fills it, the core takes it (`Core::verified`), the CLI prints it.

use std::fmt;

use serde::Serialize;

use crate::canopen::{NodeId, ObjectIndex};
use crate::od::Value;

/// One object whose value on the drive is not the plan's (or could not be read).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Difference {
    #[serde(serialize_with = "ser_object")]
    pub object: ObjectIndex,
    /// The dictionary's name for it, else the plan's.
    pub name: String,
    /// What the drive holds; `None` when it could not be read (`error` says why).
    #[serde(serialize_with = "ser_value")]
    pub drive: Option<Value>,
    /// What the plan has (for a switched-off PDO: the invalid bit, 0x80000000, alone
    /// counts).
    #[serde(serialize_with = "ser_value")]
    pub planned: Option<Value>,
    /// For a gain: both values in SI units, as the drive applies them.
    pub si: Option<GainSi>,
    pub error: Option<String>,
}

/// A gain's drive and planned values in SI units.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GainSi {
    pub drive: Option<f64>,
    pub planned: f64,
    pub unit: &'static str,
}

/// One drive's verification.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DriveVerification {
    pub node: NodeId,
    pub name: String,
    /// Objects read and compared.
    pub checked: usize,
    pub differences: Vec<Difference>,
}

impl DriveVerification {
    pub fn matches(&self) -> bool {
        self.differences.is_empty()
    }
}

/// Every drive's verification.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verification {
    pub drives: Vec<DriveVerification>,
}

impl Verification {
    pub fn all_match(&self) -> bool {
        self.drives.iter().all(DriveVerification::matches)
    }
}

fn ser_object<S: serde::Serializer>(o: &ObjectIndex, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&o.to_string())
}

fn ser_value<S: serde::Serializer>(v: &Option<Value>, s: S) -> Result<S::Ok, S::Error> {
    match v {
        Some(v) => s.serialize_str(&v.to_string()),
        None => s.serialize_none(),
    }
}

impl DriveVerification {
    /// Its differences in one line, for the status and the log: object, name and values.
    pub fn summary(&self) -> String {
        let one = |x: &Difference| match (&x.drive, &x.error) {
            (_, Some(e)) => format!("{} {} not read ({e})", x.object, x.name),
            (Some(v), None) => {
                let planned = x.planned.as_ref().map_or("invalid".to_string(), ToString::to_string);
                format!("{} {} = {v}, plan {planned}", x.object, x.name)
            }
            (None, None) => format!("{} {}", x.object, x.name),
        };
        self.differences.iter().map(one).collect::<Vec<_>>().join("; ")
    }
}

impl fmt::Display for Verification {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for d in &self.drives {
            if d.matches() {
                writeln!(f, "node {} {}: matches the plan ({} objects read)", d.node, d.name, d.checked)?;
                continue;
            }
            writeln!(
                f,
                "node {} {}: {} difference(s) in {} objects read",
                d.node,
                d.name,
                d.differences.len(),
                d.checked
            )?;
            for x in &d.differences {
                let planned = x.planned.as_ref().map_or("invalid (bit 31 set)".to_string(), ToString::to_string);
                match (&x.drive, &x.error) {
                    (_, Some(e)) => writeln!(f, "  {} {}: NOT READ: {e}", x.object, x.name)?,
                    (Some(v), None) => {
                        write!(f, "  {} {}: the drive holds {v}, the plan has {planned}", x.object, x.name)?
                    }
                    (None, None) => write!(f, "  {} {}: no value", x.object, x.name)?,
                }
                if x.error.is_none() {
                    match x.si {
                        Some(GainSi { drive: Some(d), planned, unit }) => {
                            writeln!(f, " ({d:.6} {unit} against {planned:.6} {unit})")?
                        }
                        _ => writeln!(f)?,
                    }
                }
            }
        }
        Ok(())
    }
}
