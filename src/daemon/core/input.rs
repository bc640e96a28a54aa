//! What the bus says: heartbeats, EMCYs, link events and each drive's feedback TPDO.

use std::time::Instant;

use super::Core;
use super::stop::stop_confirmed_by;
use crate::canopen::Frame;
use crate::canopen::heartbeat::HeartbeatEvent;
use crate::canopen::master::MasterEvent;
use crate::canopen::nmt::NmtState;
use crate::cia402::{State, statusword as sw};
use crate::daemon::core::Action;
use crate::daemon::events::{Event, Kind};

impl Core {
    pub fn handle_event(&mut self, ev: MasterEvent, now: Instant) {
        self.now = now;
        match ev {
            MasterEvent::Pdo { frame, .. } => self.feedback(&frame, now),
            MasterEvent::Heartbeat(HeartbeatEvent::State { node, state }) => {
                let Some(i) = self.index_of(node) else { return };
                self.drives[i].nmt = Some(state);
                if state == NmtState::Operational {
                    self.drives[i].armed_nmt = true;
                } else if std::mem::take(&mut self.drives[i].armed_nmt) && self.supervising() {
                    // Stopped or sent to pre-operational by someone else (another NMT
                    // master): it ignores its RPDOs now, and the skin would twist.
                    self.fault(node, format!("left NMT operational without morphd asking (now {state})"));
                }
            }
            MasterEvent::Heartbeat(HeartbeatEvent::Lost { node, silent }) => {
                self.counters.heartbeat_losses += 1;
                if let Some(i) = self.index_of(node) {
                    self.drives[i].nmt = None;
                }
                self.fault(node, format!("heartbeat lost (silent for {} ms)", silent.as_millis()));
            }
            MasterEvent::Heartbeat(HeartbeatEvent::NeverHeard { node, waited }) => {
                self.fault(node, format!("no heartbeat within {} ms of the start", waited.as_millis()));
            }
            MasterEvent::Heartbeat(HeartbeatEvent::BootUp(node)) => {
                let Some(i) = self.index_of(node) else {
                    // Another device on the bus: none of ours to commission.
                    return self.note(
                        Event::warn(Kind::Drive, format!("node {node} (not a configured drive) booted")).node(node),
                    );
                };
                self.needs_commission.insert(node);
                self.unreferenced.insert(node);
                self.drives[i].nmt = Some(NmtState::PreOperational);
                self.fault(
                    node,
                    "the drive rebooted: it is commissioned again at the next reset, and must be homed before it moves"
                        .into(),
                );
            }
            MasterEvent::Heartbeat(HeartbeatEvent::Recovered(node)) => {
                self.note(Event::info(Kind::Drive, format!("node {node}: heartbeat back")).node(node))
            }
            MasterEvent::Heartbeat(HeartbeatEvent::Malformed { node, data }) => {
                let bytes: Vec<String> = data.iter().map(|b| format!("{b:02X}")).collect();
                let text = format!("node {node}: malformed heartbeat [{}]", bytes.join(" "));
                self.note(Event::warn(Kind::Drive, text).node(node))
            }
            MasterEvent::Emcy(e) => {
                self.counters.emcy += 1;
                self.emcy(e, now)
            }
            MasterEvent::BadEmcy(e) => {
                let node = e.node;
                self.note(Event::warn(Kind::Drive, e.to_string()).node(node))
            }
            MasterEvent::Link(ev) => self.link_event(ev, now),
            MasterEvent::Sdo { .. } | MasterEvent::Other(_) => {}
        }
    }

    /// A drive's TPDO1 is not the mapping morphd wrote: it rebooted unseen (its boot-up
    /// lost) or someone reconfigured it. Like a reboot: a fault, commissioned again at the
    /// next reset, and its position zero is not trusted. Said once, not per frame.
    pub(super) fn foreign_mapping(&mut self, frame: &Frame, error: String) {
        let node = crate::canopen::cob::classify(frame.id());
        let crate::canopen::cob::CobKind::Tpdo(_, node) = node else {
            return self.note(Event::warn(Kind::Drive, error));
        };
        if self.index_of(node).is_none() || self.needs_commission.contains(&node) {
            return;
        }
        self.needs_commission.insert(node);
        self.unreferenced.insert(node);
        self.fault(
            node,
            format!(
                "{error}: not the mapping morphd wrote (a reboot whose boot-up was lost, or another master): it is commissioned again at the next reset, and must be re-referenced or homed before it moves"
            ),
        );
    }

    pub(super) fn feedback(&mut self, frame: &Frame, now: Instant) {
        let Some(decoded) = self.decoder.decode(frame) else { return };
        let f = match decoded {
            Ok(f) => f,
            Err(e) => return self.foreign_mapping(frame, e),
        };
        self.actions.push_back(Action::RecordFeedback { t_s: self.t_s(now), feedback: f });
        let Some(i) = self.index_of(f.node) else { return };
        self.handshake_step(i, f.statusword, now);
        let d = &mut self.drives[i];
        let was = d.statusword.is_some_and(|w| w & sw::FAULT != 0);
        d.statusword = Some(f.statusword);
        d.state = Some(State::from_statusword(f.statusword));
        d.position_mm = Some(f.position_mm);
        d.lvdt_mm = Some(f.lvdt_mm);
        d.target_reached = f.statusword & sw::TARGET_REACHED != 0;
        d.feedback_samples += 1;
        d.heard_since_job = true;
        self.watch.seen(i, now);
        self.verify_reference(i);
        let state = State::from_statusword(f.statusword);
        if self.drives[i].stopping.is_some() && stop_confirmed_by(state) {
            self.drives[i].stop_confirmed();
        }
        if !was && f.statusword & sw::FAULT != 0 {
            self.fault(f.node, format!("CiA 402 fault (statusword 0x{:04X})", f.statusword));
        } else if state == State::OperationEnabled {
            self.drives[i].armed_402 = true;
        } else if f.statusword & sw::FAULT == 0 && std::mem::take(&mut self.drives[i].armed_402) && self.supervising() {
            self.fault(
                f.node,
                format!("left operation enabled without a fault (now {state}, statusword 0x{:04X})", f.statusword),
            );
        }
        self.check_foreign(i);
        self.host_step(i);
    }
}
