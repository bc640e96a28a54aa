//! EMCY frames as events: the first of each node and code is the fault (or the
//! reset note) it always was; repeats are counted and said at most once a second per
//! node and code, with how many, since when and the last time, so that an EMCY storm
//! cannot flood the journal.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use super::Core;
use crate::canopen::NodeId;
use crate::canopen::emcy::Emcy;
use crate::daemon::events::{Event, Kind};

/// At most one line per node and code in this time.
pub const REPEAT_EVERY: Duration = Duration::from_secs(1);

#[derive(Debug, Clone)]
pub(super) struct Tally {
    count: u64,
    first_s: f64,
    last_s: f64,
    /// How many of `count` the log has told.
    told: u64,
    told_at: Instant,
}

/// EMCYs seen since supervision started or the last reset, per node and code.
pub(super) type Tallies = BTreeMap<(NodeId, u16), Tally>;

impl Core {
    pub(super) fn emcy(&mut self, e: Emcy, now: Instant) {
        let t_s = self.t_s(now);
        let tally = self.emcy_seen.entry((e.node, e.code)).or_insert(Tally {
            count: 0,
            first_s: t_s,
            last_s: t_s,
            told: 0,
            told_at: now,
        });
        tally.count += 1;
        tally.last_s = t_s;
        if tally.count == 1 {
            tally.told = 1;
            if e.is_reset() {
                return self.note(Event::info(Kind::Drive, e.to_string()).node(e.node).code(0));
            }
            self.read_error_history(&[e.node]);
            return self.fault_coded(e.node, e.what(), Some(u32::from(e.code)));
        }
        // A repeat: the first one's fault stands; counted, and told now and then.
        self.tell_emcy_repeats(now);
    }

    /// The repeats not yet told, for every node and code last told a second ago or more
    /// (called at each EMCY and each tick, so the end of a storm is told too).
    pub(super) fn tell_emcy_repeats(&mut self, now: Instant) {
        let mut lines = Vec::new();
        for (&(node, code), tally) in self.emcy_seen.iter_mut() {
            if tally.count > tally.told && now >= tally.told_at + REPEAT_EVERY {
                let more = tally.count - tally.told;
                lines.push(
                    Event::warn(
                        Kind::Fault,
                        format!(
                            "node {node}: EMCY 0x{code:04X} repeated {more} more time(s): {} since {:.3} s, the last at {:.3} s",
                            tally.count, tally.first_s, tally.last_s
                        ),
                    )
                    .node(node)
                    .code(u32::from(code)),
                );
                tally.told = tally.count;
                tally.told_at = now;
            }
        }
        for e in lines {
            self.note(e);
        }
    }
}
