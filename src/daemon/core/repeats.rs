//! Notices of one cause told as a sum: the first goes out at once; the repeats within
//! [`REPEAT_EVERY`] are held, counted and told in one line at the end of the interval,
//! with how many, which drives and the worst value. A busy host makes feedback late
//! many times a second, and one line each drowned the faults a crew must see (501 of
//! 514 lines in 30 s of `demo` under load). Only notices a caller names a [`Cause`] are
//! held: faults, stops and anything new are noted at once as before, and the counters
//! (`Counters::feedback_late`) count every one.

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use super::Core;
use crate::canopen::NodeId;
use crate::daemon::events::Event;

/// At most one line per cause in this time (after the first).
pub const REPEAT_EVERY: Duration = Duration::from_secs(10);

/// What may repeat: one sum per cause.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub(super) enum Cause {
    /// Feedback TPDOs late, `holding` when the host's loop held the drives for it.
    FeedbackLate { holding: bool },
    /// The kernel dropped received frames.
    KernelDrops,
}

/// What a cause's held notices add up to.
#[derive(Debug, Clone)]
pub(super) struct Held {
    told_at: Instant,
    count: u64,
    worst: u64,
    nodes: BTreeSet<NodeId>,
    /// The latest held notice, told with the sum.
    latest: Option<Event>,
}

impl Cause {
    /// The worst of a sum, in words.
    fn worst(self, worst: u64) -> String {
        match self {
            Cause::FeedbackLate { .. } => format!("worst {worst} ms late"),
            Cause::KernelDrops => format!("{worst} frames dropped so far"),
        }
    }
}

pub(super) type Repeats = BTreeMap<Cause, Held>;

impl Core {
    /// Notes `e`, of `cause`, at once when its cause was not told in the last
    /// [`REPEAT_EVERY`]; otherwise holds it in the cause's sum (`worst`: the notice's
    /// figure, the largest is told).
    pub(super) fn note_repeating(&mut self, cause: Cause, worst: u64, e: Event, now: Instant) {
        match self.repeats.get_mut(&cause) {
            Some(held) if now < held.told_at + REPEAT_EVERY || held.count > 0 => {
                held.count += 1;
                held.worst = held.worst.max(worst);
                held.nodes.extend(e.nodes.iter().filter_map(|&n| NodeId::new(n).ok()));
                held.latest = Some(e);
            }
            _ => {
                let held = Held { told_at: now, count: 0, worst: 0, nodes: BTreeSet::new(), latest: None };
                self.repeats.insert(cause, held);
                self.note(e);
            }
        }
        self.tell_repeats(now);
    }

    /// The sums due: every cause with held notices told [`REPEAT_EVERY`] ago or more
    /// (called at each tick too, so the end of a burst is told).
    pub(super) fn tell_repeats(&mut self, now: Instant) {
        let mut lines = Vec::new();
        for (cause, held) in self.repeats.iter_mut() {
            if held.count == 0 || now < held.told_at + REPEAT_EVERY {
                continue;
            }
            let Some(mut e) = held.latest.take() else { continue };
            let secs = now.saturating_duration_since(held.told_at).as_secs_f64();
            let nodes: Vec<NodeId> = held.nodes.iter().copied().collect();
            let names: Vec<String> = nodes.iter().map(ToString::to_string).collect();
            e.message = format!(
                "{} more time(s) in {secs:.0} s{}, {}; the latest: {}",
                held.count,
                if names.is_empty() { String::new() } else { format!(", node(s) {}", names.join(",")) },
                cause.worst(held.worst),
                e.message
            );
            e = e.nodes(&nodes);
            lines.push(e);
            held.count = 0;
            held.worst = 0;
            held.nodes.clear();
            held.told_at = now;
        }
        for e in lines {
            self.note(e);
        }
    }
}
