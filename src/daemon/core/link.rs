//! The bus link under the drives: its failure is a fault of every drive and of the bus.
//! While it is down nothing is sent (nothing could be), setpoints and resets are refused
//! with the reason, an E-stop is latched. When it is back: a quick stop goes to every
//! drive at once (RPDO and SDO: nobody knows what they did meanwhile), they are
//! re-commissioned (a drive may have rebooted unseen), and the operator's reset enables
//! them again. As after a reboot, no drive moves before it is referenced again.

use std::time::Instant;

use super::repeats::Cause;
use super::{Core, Job};
use crate::canopen::master::LinkEvent;
use crate::daemon::events::{Event, Kind, Severity};
use crate::daemon::request::Refusal;
use crate::daemon::status::{Mode, describe_link};

impl Core {
    /// Whether the bus is up (as last reported by its driver).
    pub fn bus_up(&self) -> bool {
        self.bus.up
    }

    /// The bus as the status shows it.
    pub fn status_bus(&self) -> &crate::daemon::status::BusStatus {
        &self.bus
    }

    /// The refusal for a request that needs the bus, while it is down.
    pub(super) fn bus_refusal(&self) -> Option<Refusal> {
        (!self.bus.up).then(|| Refusal::BusDown {
            bus: self.bus.name.clone(),
            reason: self.bus.down_reason.clone().unwrap_or_default(),
        })
    }

    pub(super) fn link_event(&mut self, ev: LinkEvent, now: Instant) {
        let severity = match &ev {
            LinkEvent::Down { .. } => Severity::Error,
            LinkEvent::Up { .. } => Severity::Warn,
            LinkEvent::KernelDrops { .. } => Severity::Warn,
        };
        let e = Event::new(severity, Kind::Bus, describe_link(&ev));
        match &ev {
            // Drops come in bursts (an EMCY storm: 59,000 frames told 442 times): the
            // first at once, the rest as sums with the total (the status has it always).
            LinkEvent::KernelDrops { total, .. } => self.note_repeating(Cause::KernelDrops, *total, e, now),
            _ => self.note(e),
        }
        match ev {
            LinkEvent::Down { bus, reason } => {
                self.bus.name = bus;
                self.bus.up = false;
                self.bus.down_reason = Some(reason.clone());
                self.bus.outages += 1;
                let text = format!("bus {} down: {reason}", self.bus.name);
                for d in &mut self.drives {
                    d.forget_heard();
                    if d.fault.is_none() {
                        d.fault = Some(text.clone());
                    }
                }
                let all = self.all_nodes();
                self.needs_commission.extend(all.iter().copied());
                self.unreferenced.extend(all.iter().copied());
                // Whatever the configured reaction: every drive is cut off.
                self.estop(&text);
            }
            LinkEvent::Up { bus, .. } => {
                self.bus.name = bus;
                self.bus.up = true;
                self.bus.down_reason = None;
                // First of all, stop whatever may still be moving.
                let all = self.all_nodes();
                self.quick_stop(&all, "the bus is back after an outage");
                self.mode = Mode::Estop;
                if self.job.is_none() {
                    let nodes: Vec<_> = std::mem::take(&mut self.needs_commission).into_iter().collect();
                    self.note(
                        Event::warn(
                            Kind::Job,
                            "re-commissioning every drive after the bus outage; POST /api/reset enables them",
                        )
                        .nodes(&nodes),
                    );
                    self.start(Job::Recommission(nodes));
                }
                self.watch.restart(now);
            }
            LinkEvent::KernelDrops { bus, total } => {
                self.bus.name = bus;
                self.bus.kernel_drops = total;
            }
        }
    }
}
