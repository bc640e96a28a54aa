//! The timers: the feedback watch, the stops to confirm, the set-point acknowledge and
//! the LVDT trim.

use std::time::{Duration, Instant};

use super::repeats::Cause;
use super::watch::Lateness;
use super::{Action, Core, TICK, trim};
use crate::canopen::NodeId;
use crate::cia402::controlword as cw;
use crate::config::FeedbackSource;
use crate::daemon::events::{Event, Kind};
use crate::daemon::status::Mode;

impl Core {
    /// How long a drive's feedback may be missing before it is a fault. `host_cascade`:
    /// `control.host_feedback_timeout_ms` (the host closes the loop and holds the drive
    /// at once). `drive_position`: the drives close their own loops, so the budget is
    /// theirs: the master heartbeat consumer time they were given (0x1016: period x loss
    /// factor), after which they stop by themselves; without a master heartbeat, the
    /// drives' own heartbeat loss time.
    pub fn feedback_budget(&self) -> Duration {
        let n = &self.config.network;
        if self.host() {
            self.config.control.host_feedback_timeout
        } else {
            n.master_heartbeat.unwrap_or(n.heartbeat_period) * n.heartbeat_loss_factor
        }
    }

    /// The feedback watch, once per SYNC period (both strategies): a drive whose feedback
    /// is late is held at once (the host's loop) or shown stale (its values carry their
    /// age), and a fault with the configured reaction once it is late by the budget.
    pub(super) fn watch_feedback(&mut self, now: Instant) {
        let budget = self.feedback_budget();
        let found = self.watch.check(now, budget);
        if found.is_empty() || !self.supervising() {
            return;
        }
        let hold = self.host_loop_active();
        let (mut held, mut stale) = (Vec::new(), Vec::new());
        for lateness in found {
            match lateness {
                Lateness::Overdue { index, behind } => {
                    let node = self.drives[index].node;
                    let key = if self.host() {
                        "control.host_feedback_timeout_ms"
                    } else {
                        "the drives' master heartbeat consumer time"
                    };
                    let text = format!(
                        "feedback lost: no feedback TPDO for {} ms (budget {} ms, {key})",
                        behind.as_millis(),
                        budget.as_millis()
                    );
                    self.fault(node, text);
                }
                Lateness::Late { index, behind } if hold => {
                    // Hold: velocity 0 until the feedback comes back.
                    let node = self.drives[index].node;
                    let frames = self.frames(cw::ENABLE_OPERATION_CMD, &vec![0; self.drives.len()], Some(&[node]));
                    self.actions.push_back(Action::Send(frames));
                    held.push((node, behind));
                }
                Lateness::Late { index, behind } => stale.push((self.drives[index].node, behind)),
            }
        }
        // One line per stall, naming every drive it concerns; the stalls within
        // `repeats::REPEAT_EVERY` of the one told are told as one sum (counted all).
        for (list, holding) in [(held, true), (stale, false)] {
            if list.is_empty() {
                continue;
            }
            self.counters.feedback_late += list.len() as u64;
            let nodes: Vec<NodeId> = list.iter().map(|(n, _)| *n).collect();
            let ms = list.iter().map(|(_, b)| b.as_millis()).max().unwrap_or(0);
            let names: Vec<String> = nodes.iter().map(ToString::to_string).collect();
            let what = if holding { "holding" } else { "values stale" };
            let e = Event::info(
                Kind::Drive,
                format!("node(s) {}: feedback TPDO late (up to {ms} ms): {what}", names.join(",")),
            )
            .nodes(&nodes);
            self.note_repeating(Cause::FeedbackLate { holding }, u64::try_from(ms).unwrap_or(u64::MAX), e, now);
        }
    }

    /// The timers: stops to confirm, the feedback watch and the set-point acknowledge
    /// (once per SYNC period), the LVDT trim (each tick).
    pub fn handle_timeout(&mut self, now: Instant) {
        self.now = now;
        self.confirm_stops(now);
        self.tell_emcy_repeats(now);
        self.tell_repeats(now);
        self.watch_feedback(now);
        self.handshake_overdue(now);
        if now < self.next_tick {
            return;
        }
        while self.next_tick <= now {
            self.next_tick += TICK;
        }
        self.trim_step(now);
    }

    /// The LVDT trim, once per tick: each drive that reached the target of the set-point
    /// last raised gets its trim moved by the skin's error, and new targets go out when
    /// any moved by a count.
    fn trim_step(&mut self, now: Instant) {
        if !self.handshake.ready() || self.pending.is_some() {
            // The trim waits for the set-point in flight.
            return;
        }
        let per_s = self.config.supervision.lvdt_trim_per_s;
        // A host loop on the LVDT already closes on the skin: no trim on top of it.
        if self.host() && self.config.control.feedback == FeedbackSource::Lvdt {
            return;
        }
        let (Some(desired), true) = (self.desired.clone(), per_s > 0.0) else { return };
        if !matches!(self.mode, Mode::Manual | Mode::FlightCase) {
            return;
        }
        let max = self.config.supervision.lvdt_trim_max_mm;
        let sent = self.sent();
        let mut targets = sent.clone();
        for i in 0..self.drives.len() {
            // "Target reached" counts once the drive has acknowledged the set-point last
            // raised (it is about that set-point, however many TPDOs were missed since).
            let about_this = self.handshake.acked(i) && !self.handshake.excluded(i);
            let (Some(lvdt), true) = (self.drives[i].lvdt_mm, self.drives[i].target_reached && about_this) else {
                continue;
            };
            let (t, at_limit) = trim::step(self.drives[i].trim_mm, desired[i], lvdt, per_s, TICK.as_secs_f64(), max);
            let d = &self.config.drives[i];
            targets[i] = trim::target(desired[i], t, d.travel_min_mm, d.travel_max_mm);
            let newly_at_limit = at_limit && !self.drives[i].trim_at_limit;
            self.drives[i].trim_mm = t;
            self.drives[i].trim_at_limit = at_limit;
            if newly_at_limit {
                let node = self.drives[i].node;
                let text = format!("node {node}: LVDT trim at its limit {max} mm (supervision.lvdt_trim_max_mm)");
                self.note(Event::warn(Kind::Drive, text).node(node));
            }
        }
        let cpm = self.config.mechanism.counts_per_mm();
        if targets.iter().zip(&sent).any(|(a, b)| ((a - b) * cpm).abs() >= 1.0) {
            self.send_targets(targets, now);
        }
    }
}
