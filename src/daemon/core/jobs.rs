//! Jobs: the long procedures the shell runs (homing, reset, re-commissioning,
//! re-referencing), started here and ended by `handle_job_done`.

use std::time::Instant;

use super::{Action, Core, emcy};
use crate::canopen::NodeId;
use crate::daemon::events::{Event, Kind};
use crate::daemon::failure::JobFailure;
use crate::daemon::request::Refusal;
use crate::daemon::status::Mode;

/// A long procedure the shell runs on the drives (SDO sequences); its end comes back
/// through `handle_job_done`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Job {
    /// Homing (method 35) on these drives.
    Homing(Vec<NodeId>),
    /// Commission `recommission` again (they rebooted), then bring up `enable`. First, the
    /// drives in `stop_first` (a stop was sent to them and not yet seen to land when the
    /// reset was accepted) get it by SDO, after an NMT pre-operational: a reset never
    /// overtakes a stop (world seed 199: a reset 4 ms after an E-stop found a drive that
    /// another master had put in NMT stopped, deaf to the stop RPDO, still enabled, and
    /// took it as enabled again).
    Reset { recommission: Vec<NodeId>, enable: Vec<NodeId>, stop_first: Vec<NodeId> },
    /// Commission these again and leave them disabled (after a bus outage): the
    /// operator's reset enables them.
    Recommission(Vec<NodeId>),
    /// Make each drive's position these counts (its LVDT's reading): home position
    /// 0x2081, then homing method 35; no motion.
    Rereference(Vec<(NodeId, i32)>),
}

impl Job {
    pub(super) fn name(&self) -> &'static str {
        self.names().1
    }

    /// Its name in the status (`Status::job`).
    pub(super) fn code(&self) -> &'static str {
        self.names().0
    }

    /// (its code in the status, its name in a sentence), in one table.
    fn names(&self) -> (&'static str, &'static str) {
        match self {
            Job::Homing(_) => ("homing", "homing"),
            Job::Reset { .. } => ("reset", "a reset"),
            Job::Recommission(_) => ("recommissioning", "re-commissioning"),
            Job::Rereference(_) => ("rereferencing", "re-referencing"),
        }
    }
}

impl Core {
    pub(super) fn start(&mut self, job: Job) {
        // The job changes the drives' states itself: watched again once they are back.
        for d in &mut self.drives {
            d.armed_nmt = false;
            d.armed_402 = false;
        }
        self.job = Some(job.clone());
        self.actions.push_back(Action::Start(job));
    }

    /// The running job ended (a cancelled job never reports). Returns the reply to the
    /// request that started it.
    pub fn handle_job_done(&mut self, result: Result<(), JobFailure>, now: Instant) -> Result<(), Refusal> {
        let Some(job) = self.job.take() else {
            return Err(Refusal::Cancelled { what: "the procedure" });
        };
        self.watch.restart(now);
        // What the drives last showed may predate what the job did to them.
        self.drives.iter_mut().for_each(|d| d.heard_since_job = false);
        let name = job.name();
        let failed = |failure| Refusal::Failed { job: name, failure };
        match (job, result) {
            (Job::Homing(nodes), result) => {
                self.mode = Mode::Manual;
                if let Err(failure) = result {
                    // Which of them took its new zero before the failure is not known
                    // (world seed 612: node 1's homing timed out, node 2's homed): each is
                    // unreferenced, with no target to stand at, until homed again or
                    // re-referenced; setpoints are refused until then.
                    self.unreferenced.extend(nodes.iter().copied());
                    self.desired = None;
                    self.handshake.reset();
                    for d in self.drives.iter_mut().filter(|d| nodes.contains(&d.node)) {
                        d.setpoint_mm = None;
                        d.target_mm = None;
                        d.clear_trim();
                    }
                    let text = format!(
                        "homing failed: which drives took their new zero is not known; they are unreferenced until homed again or re-referenced: {failure}"
                    );
                    self.note(Event::error(Kind::Job, text).nodes(&nodes).mode(Mode::Manual));
                    return Err(failed(failure));
                }
                self.desired = None;
                self.unreferenced.clear();
                // The homing's own controlwords (bit 4 is its start) went by SDO.
                self.handshake.reset();
                // What is shown must be what stands: no operator setpoint, each drive
                // holding its (new) zero.
                for d in self.drives.iter_mut() {
                    d.sent_mm = 0.0;
                    d.setpoint_mm = None;
                    d.target_mm = Some(0.0);
                    d.clear_trim();
                }
                self.note(
                    Event::info(Kind::Job, "homing done: every actuator's present position is its zero (method 35)")
                        .mode(Mode::Manual),
                );
                Ok(())
            }
            (Job::Reset { recommission, .. }, Err(failure)) => {
                // After a procedure's failure, which of its drives were commissioned is not
                // known here: the next reset commissions them all again (the writes are
                // idempotent).
                self.needs_commission.extend(recommission);
                self.reset_failed();
                Err(failed(failure))
            }
            (Job::Recommission(nodes), Err(failure)) => {
                self.needs_commission.extend(nodes.iter().copied());
                let text = format!("re-commissioning after the bus outage failed; a reset tries again: {failure}");
                self.note(Event::error(Kind::Job, text).nodes(&nodes));
                Err(failed(failure))
            }
            (Job::Rereference(_), Err(failure)) => Err(failed(failure)),
            (Job::Rereference(done), Ok(())) => {
                self.handshake.reset();
                self.rereferenced(&done);
                Ok(())
            }
            (Job::Recommission(nodes), Ok(())) => {
                let list: Vec<String> = nodes.iter().map(ToString::to_string).collect();
                let text = format!(
                    "re-commissioned node(s) {} after the bus outage; they stay disabled until POST /api/reset",
                    list.join(",")
                );
                self.note(Event::info(Kind::Job, text).nodes(&nodes));
                Ok(())
            }
            (Job::Reset { recommission, .. }, Ok(())) => {
                if !recommission.is_empty() {
                    let list: Vec<String> = recommission.iter().map(ToString::to_string).collect();
                    let text = format!("re-commissioned node(s) {} after their reboot", list.join(","));
                    self.note(Event::info(Kind::Job, text).nodes(&recommission));
                }
                self.desired = None;
                self.rejoin_set_points();
                // The reset enabled every drive: no stop is pending any more.
                self.mode = Mode::Manual;
                self.flight_case = None;
                for d in self.drives.iter_mut() {
                    d.stop_confirmed();
                    d.fault = None;
                    d.clear_trim();
                    d.setpoint_mm = None;
                    d.target_mm = None;
                }
                self.watch.restart(now);
                self.estop_cause = None;
                // Told what is left of an EMCY storm; a new one after the reset is a fault again.
                self.tell_emcy_repeats(now + emcy::REPEAT_EVERY);
                self.emcy_seen.clear();
                self.note(Event::info(Kind::Job, "reset: drives enabled again, mode manual").mode(Mode::Manual));
                Ok(())
            }
        }
    }
}
