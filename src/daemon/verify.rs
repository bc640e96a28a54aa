//! Verification without writing: every object the commissioning plan would write (the
//! same `drive_plan::plan`), read from each drive and compared, difference by difference.
//! It sends SDO uploads only: no download, no NMT command, no CiA 402 controlword, so a
//! drive's state is what it was (`morphd verify`, and `run --no-commission` before it
//! enables anything).

use super::plan::{DrivePlan, PlanError, holds, plan};
use crate::bus::BusHandle;
use crate::canopen::pdo::COB_ID_INVALID;
use crate::canopen::{NodeId, ObjectIndex};
use crate::config::Config;
use crate::gains::{GainRow, gain_table};
use crate::od::{ObjectDictionary, Value, objects};

pub use super::verification::{Difference, DriveVerification, GainSi, Verification};

/// What a drive must hold at one object.
#[derive(Debug, Clone, PartialEq)]
enum Rule {
    /// The plan's value (`drive_plan::holds`).
    Holds(Value),
    /// A switched-off PDO: its COB-ID has the invalid bit; the rest is the drive's.
    Invalid,
}

/// Every object of `p` to read, with what it must hold and the plan's name for it.
fn checks(config: &Config, p: &DrivePlan) -> Vec<(ObjectIndex, Rule, String)> {
    let id = &config.identity;
    let mut out = vec![
        (objects::VENDOR_ID, Rule::Holds(Value::Unsigned(id.vendor_id.into())), "identity: vendor id".to_string()),
        (objects::PRODUCT_CODE, Rule::Holds(Value::Unsigned(id.product_code.into())), "identity: product code".into()),
    ];
    out.extend(p.params.iter().map(|x| (x.object, Rule::Holds(x.value.clone()), x.what.to_string())));
    out.extend(p.disabled.iter().map(|&(at, _)| (at, Rule::Invalid, "PDO switched off".to_string())));
    for pdo in &p.pdos {
        let kind = if pdo.direction == crate::canopen::pdo::Direction::Tpdo { "TPDO" } else { "RPDO" };
        let what = format!("{kind}{} configuration", pdo.number);
        out.extend(pdo.final_values().into_iter().map(|(at, v)| (at, Rule::Holds(v), what.clone())));
    }
    out
}

/// Verifies the configured drives of `nodes` (all when empty), concurrently.
pub async fn verify(
    h: &BusHandle,
    config: &Config,
    od: &ObjectDictionary,
    nodes: &[NodeId],
) -> Result<Verification, PlanError> {
    let rows = gain_table(&config.gains.resolve(&config.motor), &config.factors, od)?;
    let mut plans = Vec::new();
    for d in &config.drives {
        if nodes.is_empty() || nodes.contains(&d.node_id) {
            plans.push(plan(config, od, d)?);
        }
    }
    let jobs = plans.iter().map(|p| verify_drive(h, config, od, &rows, p));
    let drives = futures_util::future::join_all(jobs).await;
    Ok(Verification { drives })
}

async fn verify_drive(
    h: &BusHandle,
    config: &Config,
    od: &ObjectDictionary,
    rows: &[GainRow],
    p: &DrivePlan,
) -> DriveVerification {
    let mut out = DriveVerification { node: p.node, name: p.name.clone(), checked: 0, differences: Vec::new() };
    for (at, rule, what) in checks(config, p) {
        let name = od.entry(at).map_or(what, |e| e.name.clone());
        let planned = match &rule {
            Rule::Holds(v) => Some(v.clone()),
            Rule::Invalid => None,
        };
        let gain = rows.iter().find(|r| r.object == at);
        let si = |drive: Option<&Value>| {
            gain.map(|r| GainSi {
                drive: drive
                    .and_then(Value::as_i128)
                    .and_then(|e| i32::try_from(e).ok())
                    .map(|e| f64::from(e) * r.drive_factor),
                planned: r.si_applied,
                unit: r.si_unit,
            })
        };
        let read = match od.entry(at) {
            Some(e) => h.read_entry(p.node, e).await,
            None => Err(crate::bus::RequestError::Access {
                node: p.node,
                object: at,
                what: "an object the plan writes but the dictionary lacks".into(),
                access: "absent",
            }),
        };
        out.checked += 1;
        match read {
            Err(e) => {
                let absent = matches!(&e, crate::bus::RequestError::Sdo(crate::canopen::sdo::SdoError::Timeout { .. }));
                out.differences.push(Difference {
                    object: at,
                    name,
                    drive: None,
                    planned,
                    si: si(None),
                    error: Some(e.to_string()),
                });
                if absent {
                    // A drive that does not answer: one line, not one per object.
                    break;
                }
            }
            Ok(got) => {
                let ok = match &rule {
                    Rule::Holds(v) => holds(at, &got, v),
                    Rule::Invalid => got.as_i128().is_some_and(|c| c & i128::from(COB_ID_INVALID) != 0),
                };
                if !ok {
                    let si = si(Some(&got));
                    out.differences.push(Difference { object: at, name, drive: Some(got), planned, si, error: None });
                }
            }
        }
    }
    out
}
