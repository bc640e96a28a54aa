//! Motion morphd did not command: another master on the bus (NMT, SDO writes, RPDOs), a
//! spoofed frame, a drive that rebooted into a state. Judged on every feedback TPDO:
//! - a drive held stopped (an E-stop stands, or it was quick-stopped alone) that is seen
//!   powered again, once its own stop was confirmed;
//! - a drive standing at "target reached" away from the target morphd last gave it by
//!   more than its position window (someone else's set-point);
//! - neighbours whose measured positions differ by more than the skin allows (the limit
//!   setpoints are checked against, now on what the drives really do).
//!
//! Each is a fault with that cause, and the drive gets a quick stop again (RPDO and SDO),
//! whatever fault already stands.

use super::Core;
use crate::daemon::events::{Event, Kind};

/// Measured positions may exceed the neighbour limit by this much (the LVDT-free
/// encoder positions of two drives mid-profile) before it is a fault.
const NEIGHBOUR_MARGIN_MM: f64 = 0.05;

impl Core {
    /// Whether drive `i` is to stay unpowered now: an E-stop stands (and no reset is
    /// enabling it), or morphd quick-stopped it alone.
    fn held_stopped(&self, i: usize) -> bool {
        if matches!(self.job, Some(super::Job::Reset { .. })) {
            // The operator's reset is enabling them.
            return false;
        }
        !self.power_allowed() || self.handshake.excluded(i)
    }

    /// Drive `i`'s feedback just came: anything moving or powered without morphd.
    pub(super) fn check_foreign(&mut self, i: usize) {
        let d = &self.drives[i];
        let Some(state) = d.state else { return };
        let powered = !super::stop::stop_confirmed_by(state);
        if self.held_stopped(i) && d.stopping.is_none() && powered && self.bus.up {
            return self.foreign(
                i,
                format!("{state} during a stop without morphd's command (another master, a spoofed frame, or a reboot into a state)"),
            );
        }
        if !self.supervising() || self.host() || !self.handshake.ready() || self.pending.is_some() {
            return;
        }
        if self.unreferenced.contains(&d.node) {
            // Its position's zero is not known (a reboot, a failed homing): no target to
            // stand at.
            return;
        }
        let cpm = self.config.mechanism.counts_per_mm();
        let window_mm = f64::from(self.config.profile.position_window_counts.max(1)) / cpm;
        if let (Some(p), true) = (d.position_mm, d.target_reached && self.handshake.acked(i) && powered) {
            let target = d.sent_mm;
            if (p - target).abs() > 2.0 * window_mm + 1.0 / cpm {
                return self.foreign(
                    i,
                    format!("stands at {p:.4} mm, not at its target {target:.4} mm: moved without morphd's command"),
                );
            }
        }
        let max = self.config.supervision.max_neighbour_difference_mm;
        for &(a, b) in &self.config.supervision.neighbours {
            if a != i && b != i {
                continue;
            }
            let (Some(pa), Some(pb)) = (self.drives[a].position_mm, self.drives[b].position_mm) else { continue };
            if (pa - pb).abs() > max + NEIGHBOUR_MARGIN_MM {
                let (na, nb) = (self.drives[a].name.clone(), self.drives[b].name.clone());
                let text = format!(
                    "{na} and {nb} stand {:.3} mm apart, more than the {max} mm the skin allows (supervision.max_neighbour_difference_mm)",
                    (pa - pb).abs()
                );
                return self.foreign(i, text);
            }
        }
    }

    /// A fault with this cause, and a quick stop again on the drive, even if another
    /// fault already stands (then this one is logged beside it).
    pub(super) fn foreign(&mut self, i: usize, text: String) {
        let node = self.drives[i].node;
        if self.drives[i].fault.is_none() {
            self.fault(node, text.clone());
        } else {
            self.note(Event::warn(Kind::Fault, format!("node {node}: {text}")).node(node));
        }
        if self.drives[i].stopping.is_none() {
            self.quick_stop(&[node], &text);
        }
    }
}
