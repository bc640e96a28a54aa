//! Set-points to the drives: admission (referenced, checked, within the bus budget),
//! the handshake that makes each one an edge the drive takes (`handshake`), coalescing
//! while one is in flight, and what a quick stop leaves of them.

use std::time::Instant;

use super::handshake::{Late, Step};
use super::slot::DriveSlot;
use super::{Action, Core};
use crate::canopen::NodeId;
use crate::cia402::{controlword as cw, statusword as sw};
use crate::daemon::events::{Event, Kind};
use crate::daemon::request::Refusal;
use crate::daemon::setpoints;

impl Core {
    pub(super) fn apply_setpoints(&mut self, dy: Vec<f64>, now: Instant) -> Result<(), Refusal> {
        if !self.unreferenced.is_empty() {
            let nodes: Vec<String> = self.unreferenced.iter().map(ToString::to_string).collect();
            return Err(Refusal::NotReferenced { nodes: nodes.join(",") });
        }
        setpoints::check(&self.config, &dy)?;
        if let Err(wait) = self.budget.take(now) {
            return Err(Refusal::TooFast {
                interval_ms: self.budget.interval.as_secs_f64() * 1e3,
                wait_ms: wait.as_secs_f64() * 1e3,
            });
        }
        self.desired = Some(dy.clone());
        self.drives.iter_mut().for_each(DriveSlot::clear_trim);
        self.send_targets(dy, now);
        Ok(())
    }

    /// New targets for every drive: raised at once when every drive is idle, else kept
    /// until they are (the latest wins). The host's loop takes them at each feedback.
    pub(super) fn send_targets(&mut self, targets: Vec<f64>, now: Instant) {
        if self.host() {
            // The host's loop takes the new targets at the next feedback of each drive.
            self.watch.restart(now);
            self.set_sent(&targets);
        } else if self.handshake.ready() && self.pending.is_none() {
            self.new_set_point(targets.clone(), now);
        } else if let Some(old) = self.pending.replace(targets.clone()) {
            self.counters.setpoints_superseded += 1;
            let text = format!("set-point {old:?} mm superseded by {targets:?} mm before the drives took it");
            self.note(Event::warn(Kind::Setpoint, text).setpoint(&old, None));
        }
        let desired = self.desired.clone().unwrap_or_else(|| targets.clone());
        self.actions.push_back(Action::RecordSetpoint {
            t_s: self.t_s(now),
            mode: self.mode,
            desired: desired.clone(),
            targets: targets.clone(),
        });
        for (i, d) in self.drives.iter_mut().enumerate() {
            d.setpoint_mm = Some(desired[i]);
            d.target_mm = Some(targets[i]);
            d.target_reached = false;
        }
    }

    /// The targets with bit 4 high, one RPDO per drive, taken by every drive at the next
    /// SYNC of the SYNC producer (no extra SYNC: the period stays regular).
    fn new_set_point(&mut self, targets: Vec<f64>, now: Instant) {
        let frames =
            self.rpdo_frames(cw::ENABLE_OPERATION_CMD | cw::NEW_SET_POINT | cw::CHANGE_IMMEDIATELY, &targets, None);
        self.actions.push_back(Action::Send(frames));
        self.handshake.raise(now);
        self.set_sent(&targets);
    }

    /// Drive `i`'s statusword in a TPDO: the handshake's next step, then a set-point
    /// that waited goes out once every drive is idle.
    pub(super) fn handshake_step(&mut self, i: usize, statusword: u16, now: Instant) {
        if self.host() {
            return;
        }
        let step = self.handshake.observe(i, statusword & sw::SET_POINT_ACKNOWLEDGE != 0, now);
        if step != Step::Nothing {
            let node = self.drives[i].node;
            let frames =
                self.rpdo_frames(cw::ENABLE_OPERATION_CMD | cw::CHANGE_IMMEDIATELY, &self.sent(), Some(&[node]));
            self.actions.push_back(Action::Send(frames));
        }
        if step == Step::Foreign && self.supervising() && self.job.is_none() {
            self.foreign(
                i,
                "took a set-point without morphd's command (set-point acknowledge rose while morphd's bit 4 was low: another master or a spoofed RPDO)".into(),
            );
        }
        if self.handshake.ready()
            && let Some(targets) = self.pending.take()
        {
            self.new_set_point(targets, now);
        }
    }

    /// A drive late in the handshake, by `control.setpoint_ack_timeout_ms`, is a fault.
    pub(super) fn handshake_overdue(&mut self, now: Instant) {
        let budget = self.config.control.setpoint_ack_timeout;
        // Fresh: heard within two SYNC periods (a host stall that silenced every drive
        // for longer than this budget used to fault them all on their acknowledge).
        let fresh = 2 * self.config.network.sync_period;
        let watch = &self.watch;
        let heard = |i: usize| now.saturating_duration_since(watch.last_seen(i)) <= fresh;
        for (i, late) in self.handshake.overdue(now, budget, heard) {
            let node = self.drives[i].node;
            let ms = budget.as_millis();
            let text = match late {
                Late::NoAcknowledge => {
                    format!(
                        "set-point not acknowledged (statusword bit 12) within {ms} ms (control.setpoint_ack_timeout_ms)"
                    )
                }
                Late::KeepsAcknowledge => format!(
                    "set-point acknowledge (statusword bit 12) still high {ms} ms after new set-point (bit 4) went low (control.setpoint_ack_timeout_ms)"
                ),
            };
            self.fault(node, text);
        }
    }

    /// A quick stop on `nodes`: what was waiting is dropped (and said), the operator's
    /// setpoints no longer stand, and the stopped drives take no set-point (nor any
    /// RPDO that powers them) until a reset.
    pub(super) fn forget_set_points(&mut self, nodes: &[NodeId]) {
        if let Some(targets) = self.pending.take() {
            let text = format!("set-point {targets:?} mm dropped by the quick stop before the drives took it");
            self.note(Event::warn(Kind::Setpoint, text).setpoint(&targets, None));
        }
        self.desired = None;
        for &node in nodes {
            if let Some(i) = self.index_of(node) {
                self.handshake.exclude(i, true);
            }
        }
    }

    /// Every drive takes set-points again (a reset enabled them by SDO: bit 4 low).
    pub(super) fn rejoin_set_points(&mut self) {
        for i in 0..self.drives.len() {
            self.handshake.exclude(i, false);
        }
        self.pending = None;
    }
}
