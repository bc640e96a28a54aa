//! Conversion of SI gains to EPOS units, checked against the object dictionary's limits.
//! Values are rounded to the nearest integer and the rounding is reported; a value out
//! of range is an error, never clamped.

use std::fmt;

use serde::Serialize;

use super::{Factors, SiGains};
use crate::canopen::ObjectIndex;
use crate::od::objects::{CURRENT_GAINS, POSITION_GAINS, SPEED_GAINS};
use crate::od::{DataType, ObjectDictionary, Value};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Loop {
    Current,
    Speed,
    Position,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Term {
    P,
    I,
    D,
    /// Velocity feedforward.
    Vff,
    /// Acceleration feedforward.
    Aff,
}

impl fmt::Display for Loop {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Loop::Current => "current",
            Loop::Speed => "speed",
            Loop::Position => "position",
        })
    }
}

impl Term {
    /// The table column's label.
    pub fn short(&self) -> &'static str {
        match self {
            Term::P => "P",
            Term::I => "I",
            Term::D => "D",
            Term::Vff => "VFF",
            Term::Aff => "AFF",
        }
    }
}

impl fmt::Display for Term {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Term::P => "P",
            Term::I => "I",
            Term::D => "D",
            Term::Vff => "velocity FF",
            Term::Aff => "acceleration FF",
        })
    }
}

/// One gain: its SI value, the EPOS value it converts to, and where that goes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GainRow {
    #[serde(rename = "loop")]
    pub loop_: Loop,
    pub term: Term,
    pub si: f64,
    pub si_unit: &'static str,
    /// SI value of one EPOS unit, as configured (what morphd converts with).
    pub factor: f64,
    /// SI value of one EPOS unit on the drive: `Factors::EPOS2`, whatever is configured.
    pub drive_factor: f64,
    /// `si / factor` before rounding.
    pub epos_exact: f64,
    /// Rounded to the nearest integer (halves away from zero).
    pub epos: i64,
    /// `epos - epos_exact`, in EPOS units.
    pub rounding_error: f64,
    /// The SI gain the drive will really apply, `epos * drive_factor`.
    pub si_applied: f64,
    #[serde(serialize_with = "ser_object")]
    pub object: ObjectIndex,
    /// The object's type in the dictionary (the value to write takes it).
    #[serde(skip)]
    pub data_type: DataType,
    pub low: f64,
    pub high: f64,
    pub in_range: bool,
    /// The SI values that convert exactly to the object's limits.
    pub si_min_fit: f64,
    pub si_max_fit: f64,
}

fn ser_object<S: serde::Serializer>(o: &ObjectIndex, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&o.to_string())
}

impl GainRow {
    pub fn name(&self) -> String {
        format!("{} {} gain", self.loop_, self.term)
    }
}

/// The gain objects of an EPOS2 and their SI units. The position regulator's output is
/// a current, so its gains are in A per rad (and per rad/s, rad/s^2).
/// This is the one gain map: the gain engine, the commissioning plan and the simulated
/// drive all read it.
pub const GAIN_OBJECTS: [GainObject; 9] = [
    GainObject::new(Loop::Current, Term::P, CURRENT_GAINS, 1, "V/A", "current P gain"),
    GainObject::new(Loop::Current, Term::I, CURRENT_GAINS, 2, "V/(A s)", "current I gain"),
    GainObject::new(Loop::Speed, Term::P, SPEED_GAINS, 1, "A s/rad", "speed P gain"),
    GainObject::new(Loop::Speed, Term::I, SPEED_GAINS, 2, "A/rad", "speed I gain"),
    GainObject::new(Loop::Position, Term::P, POSITION_GAINS, 1, "A/rad", "position P gain"),
    GainObject::new(Loop::Position, Term::I, POSITION_GAINS, 2, "A/(rad s)", "position I gain"),
    GainObject::new(Loop::Position, Term::D, POSITION_GAINS, 3, "A s/rad", "position D gain"),
    GainObject::new(Loop::Position, Term::Vff, POSITION_GAINS, 4, "A s/rad", "position velocity feedforward"),
    GainObject::new(Loop::Position, Term::Aff, POSITION_GAINS, 5, "A s^2/rad", "position acceleration feedforward"),
];

/// One regulator gain on the drive: which loop and term, where, in which SI unit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct GainObject {
    pub loop_: Loop,
    pub term: Term,
    pub object: ObjectIndex,
    pub si_unit: &'static str,
    pub what: &'static str,
}

impl GainObject {
    const fn new(loop_: Loop, term: Term, index: u16, sub: u8, si_unit: &'static str, what: &'static str) -> Self {
        GainObject { loop_, term, object: ObjectIndex::new(index, sub), si_unit, what }
    }
}

/// SI value of one EPOS unit of a gain.
pub fn factor_of(factors: &Factors, loop_: Loop, term: Term) -> f64 {
    match (loop_, term) {
        (Loop::Current, Term::P) => factors.current_p,
        (Loop::Current, _) => factors.current_i,
        (Loop::Speed, Term::P) => factors.speed_p,
        (Loop::Speed, _) => factors.speed_i,
        (Loop::Position, Term::P) => factors.position_p,
        (Loop::Position, Term::I) => factors.position_i,
        (Loop::Position, Term::D) => factors.position_d,
        (Loop::Position, Term::Vff) => factors.position_velocity_ff,
        (Loop::Position, Term::Aff) => factors.position_acceleration_ff,
    }
}

/// Why a gain table cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GainError {
    #[error("the object dictionary has no {object} ({what}): it cannot hold the {what}")]
    MissingObject { object: ObjectIndex, what: String },
    #[error("{object} ({what}) is {data_type}, not an integer type a gain can be written to")]
    NotInteger { object: ObjectIndex, what: String, data_type: crate::od::DataType },
}

/// Every gain that does not fit its object.
#[derive(Debug, Clone, PartialEq)]
pub struct OutOfRange {
    pub rows: Vec<GainRow>,
}

impl fmt::Display for OutOfRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, r) in self.rows.iter().enumerate() {
            if i > 0 {
                writeln!(f)?;
            }
            write!(f, "{}", describe_out_of_range(r))?;
        }
        Ok(())
    }
}

/// "0x60F9:01 (speed P gain) would get 65355 EPOS units, above its high limit 32767; ..."
pub fn describe_out_of_range(r: &GainRow) -> String {
    let (side, limit, fit_word, fit) = if (r.epos as f64) > r.high {
        ("above its high limit", r.high, "largest", r.si_max_fit)
    } else {
        ("below its low limit", r.low, "smallest", r.si_min_fit)
    };
    format!(
        "{} ({}) would get {} EPOS units ({} {} / factor {}), {} {}; the {} {} that fits is {} {}",
        r.object,
        r.name(),
        r.epos,
        r.si,
        r.si_unit,
        r.factor,
        side,
        limit,
        fit_word,
        r.name(),
        fmt_si(fit),
        r.si_unit
    )
}

fn fmt_si(x: f64) -> String {
    let s = format!("{x:.6e}");
    // Prefer plain notation where it is short.
    let plain = format!("{x}");
    if plain.len() <= 12 { plain } else { s }
}

/// Converts every gain and checks it against the dictionary. Out-of-range gains are
/// marked `in_range = false`; use [`checked_values`] to refuse them.
pub fn gain_table(si: &SiGains, factors: &Factors, od: &ObjectDictionary) -> Result<Vec<GainRow>, GainError> {
    let mut rows = Vec::with_capacity(GAIN_OBJECTS.len());
    for GainObject { loop_, term, object, si_unit, .. } in GAIN_OBJECTS {
        let l = match loop_ {
            Loop::Current => si.current,
            Loop::Speed => si.speed,
            Loop::Position => si.position,
        };
        let value = match term {
            Term::P => l.kp,
            Term::I => l.ki,
            Term::D => l.kd,
            Term::Vff => l.velocity_ff,
            Term::Aff => l.acceleration_ff,
        };
        let factor = factor_of(factors, loop_, term);
        let drive_factor = factor_of(&Factors::EPOS2, loop_, term);
        let what = format!("{loop_} {term} gain");
        let entry = od.entry(object).ok_or_else(|| GainError::MissingObject { object, what: what.clone() })?;
        if entry.data_type.integer_range().is_none() {
            return Err(GainError::NotInteger { object, what, data_type: entry.data_type });
        }
        let (low, high) = entry.numeric_range().expect("integer type has a range");
        // morphd's own rule, whatever the dictionary allows (the EPOS2 declares its gains
        // INTEGER16): a regulator gain is never negative.
        let low = low.max(0.0);
        let epos_exact = value / factor;
        // Saturating cast only for display of absurd values; such a value is out of range.
        let epos = epos_exact.round() as i64;
        rows.push(GainRow {
            loop_,
            term,
            si: value,
            si_unit,
            factor,
            drive_factor,
            epos_exact,
            epos,
            rounding_error: epos as f64 - epos_exact,
            si_applied: epos as f64 * drive_factor,
            object,
            data_type: entry.data_type,
            low,
            high,
            in_range: epos_exact.is_finite() && (epos as f64) >= low && (epos as f64) <= high,
            si_min_fit: low * factor,
            si_max_fit: high * factor,
        });
    }
    Ok(rows)
}

/// The values to write, only if every gain fits; else every one that does not.
pub fn checked_values(rows: &[GainRow]) -> Result<Vec<(ObjectIndex, Value)>, OutOfRange> {
    let bad: Vec<GainRow> = rows.iter().filter(|r| !r.in_range).cloned().collect();
    if !bad.is_empty() {
        return Err(OutOfRange { rows: bad });
    }
    Ok(rows
        .iter()
        .map(|r| {
            let v = if r.data_type.is_signed() { Value::Signed(r.epos) } else { Value::Unsigned(r.epos as u64) };
            (r.object, v)
        })
        .collect())
}

#[cfg(test)]
mod tests;
