//! Re-referencing from the LVDTs. A drive that rebooted (or may have, unseen, during a
//! bus outage) counts its incremental encoder from wherever it stood at power-on, so its
//! position is in no known frame and the travel limits would not hold in the skin's.
//! Homing (method 35) makes the present position zero, which is right only with the
//! skin at zero; re-referencing instead gives each such drive its LVDT's reading (the
//! skin's displacement) as its position, without motion. Afterwards the drive's next
//! feedback must agree with its LVDT to within `supervision.reference_tolerance_mm`, or
//! it stays unreferenced with a fault.
//!
//! The tolerance covers the LVDT's own error and the skin's compliance between the
//! actuator and the sensor: re-reference with the wind off (no aerodynamic load), or the
//! skin's deflection under load is taken into the reference.

use super::{Core, Job};
use crate::canopen::NodeId;
use crate::cia402::State;
use crate::daemon::events::{Event, Kind};
use crate::daemon::request::Refusal;
use crate::daemon::status::Mode;

impl Core {
    /// `Request::Rereference`: the job for every unreferenced drive, or why not.
    pub(super) fn rereference(&mut self) -> Result<(), Refusal> {
        if self.mode != Mode::Manual {
            return Err(Refusal::WrongMode { what: "re-referencing", needed: Mode::Manual, actual: self.mode });
        }
        if self.unreferenced.is_empty() {
            return Err(Refusal::NothingToReference);
        }
        let cpm = self.config.mechanism.counts_per_mm();
        let mut job = Vec::new();
        for &node in &self.unreferenced {
            let Some(i) = self.index_of(node) else { continue };
            let d = &self.drives[i];
            let why = if d.state != Some(State::OperationEnabled) {
                Some("it is not in operation enabled")
            } else if d.lvdt_mm.is_none() {
                Some("no LVDT reading has come")
            } else {
                None
            };
            if let Some(why) = why {
                return Err(Refusal::CannotReference { node: node.to_string(), why });
            }
            let lvdt = d.lvdt_mm.expect("checked");
            let counts = (lvdt * cpm).round();
            if counts.abs() > f64::from(i32::MAX) {
                return Err(Refusal::CannotReference {
                    node: node.to_string(),
                    why: "its LVDT reading is out of range",
                });
            }
            #[allow(clippy::cast_possible_truncation, reason = "rounded, and within i32's range: checked above")]
            job.push((node, counts as i32));
        }
        self.start(Job::Rereference(job));
        Ok(())
    }

    /// The job is done: these drives hold their LVDT reading as position.
    pub(super) fn rereferenced(&mut self, done: &[(NodeId, i32)]) {
        let cpm = self.config.mechanism.counts_per_mm();
        self.desired = None;
        for &(node, counts) in done {
            let Some(i) = self.index_of(node) else { continue };
            let mm = f64::from(counts) / cpm;
            self.unreferenced.remove(&node);
            self.drives[i].verify_reference = Some(mm);
            // Hold where it stands: the next setpoint starts from here, and the status
            // shows that (no operator setpoint, the target is the present position).
            self.drives[i].sent_mm = mm;
            self.drives[i].setpoint_mm = None;
            self.drives[i].target_mm = Some(mm);
            let text = format!("node {node}: re-referenced from its LVDT: position := {mm:.4} mm");
            self.note(Event::info(Kind::Job, text).node(node));
        }
    }

    /// At drive `i`'s feedback: a fresh reference must agree with the LVDT.
    pub(super) fn verify_reference(&mut self, i: usize) {
        let Some(_) = self.drives[i].verify_reference else { return };
        let d = &mut self.drives[i];
        let (Some(pos), Some(lvdt)) = (d.position_mm, d.lvdt_mm) else { return };
        d.verify_reference = None;
        let tol = self.config.supervision.reference_tolerance_mm;
        let node = d.node;
        let off = pos - lvdt;
        if off.abs() <= tol {
            let text = format!("node {node}: reference checked: position - LVDT = {off:+.4} mm (tolerance {tol} mm)");
            self.note(Event::info(Kind::Drive, text).node(node));
        } else {
            self.unreferenced.insert(node);
            self.fault(
                node,
                format!(
                    "re-referenced position and LVDT disagree by {off:+.4} mm (supervision.reference_tolerance_mm = {tol}): still unreferenced"
                ),
            );
        }
    }
}
