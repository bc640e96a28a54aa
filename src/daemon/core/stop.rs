//! Stops: the quick stop of some drives, the E-stop of all, their confirmation (by the
//! feedback, else by SDO), the fault reaction, and the shutdown.

use std::time::Instant;

use super::{Action, Core, Job, policy};
use crate::canopen::NodeId;
use crate::canopen::nmt::{NmtCommand, NmtState};
use crate::canopen::sync::sync_frame;
use crate::cia402::{State, controlword as cw};
use crate::daemon::events::{Event, Kind, Severity};
use crate::daemon::failure::ProcedureError;
use crate::daemon::status::Mode;

/// SDO quick stops a drive not seen stopping gets before morphd says it gave up.
pub(super) const SDO_STOP_ATTEMPTS: u8 = 5;

/// Whether a drive in `state` has taken a quick stop: stopping (quick stop active) or
/// out of the states a single controlword turns into torque (switched on, operation
/// enabled). A drive seen switched on after a stop has not taken it yet: a procedure's
/// "switch on" may still be ahead of the stop on the bus.
pub(super) fn stop_confirmed_by(state: State) -> bool {
    !matches!(state, State::SwitchedOn | State::OperationEnabled)
}

impl Core {
    pub(super) fn quick_stop(&mut self, nodes: &[NodeId], why: &str) {
        self.quick_stop_noted(nodes, why, Event::warn(Kind::Stop, String::new()));
    }

    /// A quick stop, said by `template` (its kind and source) with the nodes and why.
    pub(super) fn quick_stop_noted(&mut self, nodes: &[NodeId], why: &str, template: Event) {
        if !self.bus.up {
            // Nothing can be sent: the stop goes out when the bus is back (`link_event`).
            self.forget_set_points(nodes);
            for &node in nodes {
                if let Some(i) = self.index_of(node) {
                    self.drives[i].stopping = None;
                    self.drives[i].stop_unconfirmed = true;
                }
            }
            let list: Vec<String> = nodes.iter().map(ToString::to_string).collect();
            let text = format!(
                "quick stop on node(s) {} NOT sent ({why}): bus {} is down; it goes out when the bus is back",
                list.join(","),
                self.bus.name
            );
            return self.note(Event { severity: Severity::Error, message: text, ..template }.nodes(nodes));
        }
        let mut frames =
            self.rpdo_frames(cw::QUICK_STOP_CMD | cw::SWITCH_ON | cw::ENABLE_OPERATION, &self.sent(), Some(nodes));
        frames.push(sync_frame());
        self.actions.push_back(Action::Send(frames));
        self.forget_set_points(nodes);
        let list: Vec<String> = nodes.iter().map(ToString::to_string).collect();
        let text = format!("quick stop on node(s) {}: {why}", list.join(","));
        self.note(Event { message: text, ..template }.nodes(nodes));
        // A drive outside NMT operational ignores its RPDOs: the controlword goes by SDO
        // too, at once; any other not seen stopping within a SYNC period gets it too.
        let now = self.now;
        let mut by_sdo = Vec::new();
        for &node in nodes {
            let Some(i) = self.index_of(node) else { continue };
            // A running job (a reset enabling the drives) may have powered it since its
            // last feedback, and a drive outside NMT operational sends none: only a stop
            // confirmed after this one counts then. So does one that ended a moment ago:
            // the last feedback may predate its last enable (`heard_since_job`).
            let operational = self.drives[i].nmt == Some(NmtState::Operational);
            let d = &self.drives[i];
            let stopped =
                self.job.is_none() && d.heard_since_job && operational && d.state.is_some_and(stop_confirmed_by);
            if self.drives[i].nmt == Some(NmtState::Stopped) {
                // A stopped node serves no SDO (and ignores RPDOs): pre-operational first.
                self.actions.push_back(Action::Nmt(NmtCommand::PreOperational, node));
            }
            if !operational {
                by_sdo.push(node);
            }
            self.drives[i].stopping = (!stopped).then_some((now, u8::from(!operational)));
            self.drives[i].stop_unconfirmed = !stopped;
        }
        if !by_sdo.is_empty() {
            self.actions.push_back(Action::QuickStopBySdo(by_sdo));
        }
    }

    /// Once per input: a drive sent a quick stop and not seen stopping within one SYNC
    /// period gets the controlword by SDO too.
    pub(super) fn confirm_stops(&mut self, now: Instant) {
        let period = self.config.network.sync_period;
        let mut by_sdo = Vec::new();
        for d in &mut self.drives {
            if let Some((sent, 0)) = d.stopping
                && now >= sent + period
            {
                d.stopping = Some((sent, 1));
                by_sdo.push(d.node);
            }
        }
        if !by_sdo.is_empty() {
            let list: Vec<String> = by_sdo.iter().map(ToString::to_string).collect();
            let text = format!("node(s) {} not seen stopping: quick stop by SDO", list.join(","));
            self.note(Event::warn(Kind::Stop, text).nodes(&by_sdo));
            self.actions.push_back(Action::QuickStopBySdo(by_sdo));
        }
    }

    /// The SDO quick stop of `node`: its statusword read after it, or why it failed.
    pub fn handle_sdo_stop(&mut self, node: NodeId, result: Result<u16, ProcedureError>) {
        let Some(i) = self.index_of(node) else { return };
        match result {
            Ok(word) if stop_confirmed_by(State::from_statusword(word)) => {
                self.drives[i].stop_confirmed();
                self.note(
                    Event::info(Kind::Stop, format!("node {node}: stop confirmed over SDO (statusword 0x{word:04X})"))
                        .node(node),
                );
            }
            Ok(word) => {
                let text = format!("node {node} did not confirm the quick stop: statusword 0x{word:04X}");
                self.note(Event::warn(Kind::Stop, text).node(node));
                self.retry_sdo_stop(i);
            }
            Err(e) => {
                // The error names the node already when it is not the SDO's own.
                let why = match &e {
                    ProcedureError::Sdo { error, .. } => error.to_string(),
                    other => other.to_string(),
                };
                self.note(
                    Event::warn(Kind::Stop, format!("node {node} did not confirm the quick stop: {why}")).node(node),
                );
                self.retry_sdo_stop(i);
            }
        }
    }

    /// A drive still not seen stopping after an SDO quick stop gets it again, after an
    /// NMT pre-operational (a node that another master put in NMT stopped, unseen by its
    /// heartbeat yet, serves no SDO), up to `SDO_STOP_ATTEMPTS` times; then it is said.
    pub(super) fn retry_sdo_stop(&mut self, i: usize) {
        let node = self.drives[i].node;
        let Some((sent, attempts)) = self.drives[i].stopping else { return };
        if attempts >= SDO_STOP_ATTEMPTS {
            // Given up: no longer in flight (a reset may be tried again), still shown as
            // unconfirmed.
            self.drives[i].stopping = None;
            let text = format!(
                "node {node}: quick stop NOT confirmed after {attempts} SDO attempts: check the drive (its own watch of the master's heartbeat is the last stop)"
            );
            return self.note(Event::error(Kind::Stop, text).node(node));
        }
        self.drives[i].stopping = Some((sent, attempts + 1));
        self.actions.push_back(Action::Nmt(NmtCommand::PreOperational, node));
        self.actions.push_back(Action::QuickStopBySdo(vec![node]));
    }

    /// A reset failed: the E-stop stands again, so the drives it did enable are stopped
    /// again; each is confirmed by a feedback after this stop (one enabled just before
    /// may not have been seen powered yet).
    pub(super) fn reset_failed(&mut self) {
        let all = self.all_nodes();
        self.quick_stop(&all, "the reset failed: the E-stop stands");
        if self.bus.up {
            let now = self.now;
            for d in &mut self.drives {
                d.stopping = Some(d.stopping.unwrap_or((now, 0)));
                d.stop_unconfirmed = true;
            }
        }
    }

    /// E-stop: a quick stop on every drive, and a running job stops at once. Already in
    /// E-stop (a second drive's fault, say), the stop goes out again, said at INFO: the
    /// journal's warnings hold one line per E-stop.
    pub(super) fn estop(&mut self, why: &str) {
        let kind = if self.mode == Mode::Estop { Event::info(Kind::Stop, "") } else { Event::warn(Kind::Estop, "") };
        self.estop_noted(why, kind);
    }

    /// The operator's E-stop, and who sent it: always an E-stop event.
    pub(super) fn estop_from(&mut self, why: &str, source: Option<&str>) {
        let mut template = Event::warn(Kind::Estop, "");
        template.source = source.map(str::to_string);
        self.estop_noted(why, template);
    }

    pub(super) fn estop_noted(&mut self, why: &str, template: Event) {
        if self.mode != Mode::Estop || self.estop_cause.is_none() {
            self.estop_cause = Some(why.to_string());
        }
        let all = self.all_nodes();
        let template = template.mode(Mode::Estop);
        self.quick_stop_noted(&all, why, template);
        self.mode = Mode::Estop;
        if let Some(job) = self.job.take() {
            if let Job::Reset { recommission, .. } | Job::Recommission(recommission) = &job {
                self.needs_commission.extend(recommission.iter().copied());
            }
            self.actions.push_back(Action::Cancel);
            self.note(Event::warn(Kind::Job, format!("{} stopped by the E-stop", job.name())).mode(Mode::Estop));
        }
    }

    pub(super) fn fault(&mut self, node: NodeId, text: String) {
        self.fault_coded(node, text, None);
    }

    /// A fault with an EMCY error code (the log's and the recording's `code`).
    pub(super) fn fault_coded(&mut self, node: NodeId, text: String, code: Option<u32>) {
        let Some(i) = self.index_of(node) else { return };
        // The first fault is the cause; later ones (the CiA 402 fault bit that follows an
        // EMCY, say) are logged but do not replace it.
        let first = self.drives[i].fault.is_none();
        if first {
            self.drives[i].fault = Some(text.clone());
        }
        let severity = if first { Severity::Error } else { Severity::Warn };
        self.note(Event::new(severity, Kind::Fault, format!("node {node}: {text}")).node(node).code_opt(code));
        if !first {
            return;
        }
        let r = policy::reaction(self.config.supervision.fault_reaction, node, &self.all_nodes());
        if r.estop {
            self.estop(&text);
        } else if !r.stop.is_empty() {
            self.quick_stop(&r.stop, &text);
        }
    }

    /// Shutdown, first half: a quick stop on every drive.
    pub fn begin_shutdown(&mut self) {
        self.shutting_down = true;
        let all = self.all_nodes();
        self.quick_stop_noted(&all, "shutdown", Event::info(Kind::Stop, ""));
    }

    /// Shutdown, second half (after the drives had time to stop): power stages off.
    pub fn finish_shutdown(&mut self) {
        if !self.bus.up {
            let text = format!("shutdown: bus {} is down: no stop or disable could be sent", self.bus.name);
            return self.note(Event::error(Kind::Service, text));
        }
        let mut frames = self.rpdo_frames(cw::DISABLE_VOLTAGE, &self.sent(), None);
        frames.push(sync_frame());
        self.actions.push_back(Action::Send(frames));
        self.note(Event::info(Kind::Service, "shutdown: quick stop and disable sent"));
    }

    /// After the shutdown: whether the stop reached the drives, said without claiming
    /// what did not happen.
    pub fn shutdown_outcome(&self) -> Result<(), String> {
        if !self.bus.up {
            return Err(format!(
                "bus {} is down ({}): no quick stop or disable reached the drives; only their own watch of the master's heartbeat (0x1016) stops them",
                self.bus.name,
                self.bus.down_reason.clone().unwrap_or_default()
            ));
        }
        Ok(())
    }
}
