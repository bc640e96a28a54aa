//! The heartbeat consumer: per node, lost after a multiple of its period without a
//! heartbeat, and reported missing when never heard within a boot timeout.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use super::NodeId;
use super::nmt::NmtState;

/// What the consumer noticed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HeartbeatEvent {
    /// The node sent its boot-up message: it (re)started.
    BootUp(NodeId),
    /// The reported NMT state changed (the first heartbeat counts as a change).
    State { node: NodeId, state: NmtState },
    /// No heartbeat for `period * factor`.
    Lost { node: NodeId, silent: Duration },
    /// Heard again after being lost or missing.
    Recovered(NodeId),
    /// Never heard within the boot timeout.
    NeverHeard { node: NodeId, waited: Duration },
    /// A heartbeat frame that is not one byte of a known state.
    Malformed { node: NodeId, data: Vec<u8> },
}

/// How a node's heartbeat is judged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HeartbeatRule {
    pub period: Duration,
    pub loss_factor: u32,
    pub boot_timeout: Duration,
}

impl HeartbeatRule {
    pub fn loss_after(&self) -> Duration {
        self.period * self.loss_factor
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Status {
    Waiting { since: Instant },
    Alive { last: Instant },
    Lost,
    NeverHeard,
}

#[derive(Debug)]
struct Watch {
    rule: HeartbeatRule,
    status: Status,
    state: Option<NmtState>,
}

/// Watches the heartbeats of a set of nodes.
#[derive(Debug, Default)]
pub struct HeartbeatConsumer {
    nodes: BTreeMap<NodeId, Watch>,
    events: VecDeque<HeartbeatEvent>,
}

impl HeartbeatConsumer {
    /// Starts (or restarts) watching a node from `now`.
    pub fn watch(&mut self, node: NodeId, rule: HeartbeatRule, now: Instant) {
        self.nodes.insert(node, Watch { rule, status: Status::Waiting { since: now }, state: None });
    }

    pub fn unwatch(&mut self, node: NodeId) {
        self.nodes.remove(&node);
    }

    /// The last state a node reported, if watched and heard.
    pub fn state(&self, node: NodeId) -> Option<NmtState> {
        self.nodes.get(&node)?.state
    }

    pub fn is_alive(&self, node: NodeId) -> bool {
        matches!(self.nodes.get(&node).map(|w| w.status), Some(Status::Alive { .. }))
    }

    /// A frame on 0x700 + node.
    pub fn handle_heartbeat(&mut self, node: NodeId, data: &[u8], now: Instant) {
        let Some(w) = self.nodes.get_mut(&node) else { return };
        let Some(state) = NmtState::from_heartbeat(data) else {
            self.events.push_back(HeartbeatEvent::Malformed { node, data: data.to_vec() });
            return;
        };
        if matches!(w.status, Status::Lost | Status::NeverHeard) {
            self.events.push_back(HeartbeatEvent::Recovered(node));
        }
        w.status = Status::Alive { last: now };
        if state == NmtState::BootUp {
            // A boot-up message is followed by pre-operational (CiA 301).
            self.events.push_back(HeartbeatEvent::BootUp(node));
            w.state = Some(NmtState::PreOperational);
            return;
        }
        if w.state != Some(state) {
            w.state = Some(state);
            self.events.push_back(HeartbeatEvent::State { node, state });
        }
    }

    pub fn handle_timeout(&mut self, now: Instant) {
        for (&node, w) in self.nodes.iter_mut() {
            match w.status {
                Status::Waiting { since } if now >= since + w.rule.boot_timeout => {
                    w.status = Status::NeverHeard;
                    self.events.push_back(HeartbeatEvent::NeverHeard { node, waited: now - since });
                }
                Status::Alive { last } if now >= last + w.rule.loss_after() => {
                    w.status = Status::Lost;
                    w.state = None;
                    self.events.push_back(HeartbeatEvent::Lost { node, silent: now - last });
                }
                _ => {}
            }
        }
    }

    pub fn poll_event(&mut self) -> Option<HeartbeatEvent> {
        self.events.pop_front()
    }

    pub fn poll_timeout(&self) -> Option<Instant> {
        self.nodes
            .values()
            .filter_map(|w| match w.status {
                Status::Waiting { since } => Some(since + w.rule.boot_timeout),
                Status::Alive { last } => Some(last + w.rule.loss_after()),
                _ => None,
            })
            .min()
    }
}

/// A heartbeat producer (the master's own, so drives can tell when the host dies).
#[derive(Debug)]
pub struct HeartbeatProducer {
    node: NodeId,
    period: Duration,
    next: Instant,
    pending: bool,
}

impl HeartbeatProducer {
    /// Produces from `now` on, reporting operational.
    pub fn new(node: NodeId, period: Duration, now: Instant) -> Self {
        HeartbeatProducer { node, period, next: now, pending: false }
    }

    pub fn handle_timeout(&mut self, now: Instant) {
        if now >= self.next {
            self.pending = true;
            while self.next <= now {
                self.next += self.period;
            }
        }
    }

    pub fn poll_transmit(&mut self) -> Option<super::Frame> {
        std::mem::take(&mut self.pending).then(|| NmtState::Operational.heartbeat_frame(self.node))
    }

    pub fn poll_timeout(&self) -> Instant {
        self.next
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const RULE: HeartbeatRule =
        HeartbeatRule { period: Duration::from_millis(100), loss_factor: 3, boot_timeout: Duration::from_secs(1) };

    fn drain(c: &mut HeartbeatConsumer) -> Vec<HeartbeatEvent> {
        std::iter::from_fn(|| c.poll_event()).collect()
    }

    #[test]
    fn loss_after_factor_times_period_then_recovery() {
        let t0 = Instant::now();
        let n = NodeId::new(1).unwrap();
        let mut c = HeartbeatConsumer::default();
        c.watch(n, RULE, t0);
        c.handle_heartbeat(n, &[0x7F], t0);
        assert_eq!(drain(&mut c), vec![HeartbeatEvent::State { node: n, state: NmtState::PreOperational }]);
        c.handle_heartbeat(n, &[0x7F], t0 + Duration::from_millis(100));
        assert!(drain(&mut c).is_empty(), "no change, no event");
        assert_eq!(c.poll_timeout(), Some(t0 + Duration::from_millis(400)));
        c.handle_timeout(t0 + Duration::from_millis(399));
        assert!(drain(&mut c).is_empty());
        c.handle_timeout(t0 + Duration::from_millis(400));
        assert_eq!(drain(&mut c), vec![HeartbeatEvent::Lost { node: n, silent: Duration::from_millis(300) }]);
        assert!(!c.is_alive(n));
        assert_eq!(c.poll_timeout(), None);
        c.handle_timeout(t0 + Duration::from_secs(5));
        assert!(drain(&mut c).is_empty(), "lost is reported once");
        c.handle_heartbeat(n, &[0x05], t0 + Duration::from_secs(6));
        assert_eq!(
            drain(&mut c),
            vec![HeartbeatEvent::Recovered(n), HeartbeatEvent::State { node: n, state: NmtState::Operational }]
        );
    }

    #[test]
    fn producer_sends_one_frame_per_period() {
        let t0 = Instant::now();
        let mut p = HeartbeatProducer::new(NodeId::new(127).unwrap(), Duration::from_millis(100), t0);
        p.handle_timeout(t0);
        let f = p.poll_transmit().unwrap();
        assert_eq!((f.raw_id(), f.data()), (0x77F, &[0x05][..]));
        assert_eq!(p.poll_transmit(), None);
        assert_eq!(p.poll_timeout(), t0 + Duration::from_millis(100));
        p.handle_timeout(t0 + Duration::from_millis(350));
        assert!(p.poll_transmit().is_some());
        assert_eq!(p.poll_transmit(), None, "late polls do not bunch frames");
        assert_eq!(p.poll_timeout(), t0 + Duration::from_millis(400));
    }

    #[test]
    fn boot_timeout_for_a_node_never_heard() {
        let t0 = Instant::now();
        let n = NodeId::new(4).unwrap();
        let mut c = HeartbeatConsumer::default();
        c.watch(n, RULE, t0);
        assert_eq!(c.poll_timeout(), Some(t0 + Duration::from_secs(1)));
        c.handle_timeout(t0 + Duration::from_secs(1));
        assert_eq!(drain(&mut c), vec![HeartbeatEvent::NeverHeard { node: n, waited: Duration::from_secs(1) }]);
        c.handle_heartbeat(n, &[0x00], t0 + Duration::from_secs(2));
        assert_eq!(drain(&mut c), vec![HeartbeatEvent::Recovered(n), HeartbeatEvent::BootUp(n)]);
        assert_eq!(c.state(n), Some(NmtState::PreOperational));
    }

    #[test]
    fn reboot_and_malformed_and_unwatched() {
        let t0 = Instant::now();
        let n = NodeId::new(2).unwrap();
        let mut c = HeartbeatConsumer::default();
        c.watch(n, RULE, t0);
        c.handle_heartbeat(n, &[0x05], t0);
        drain(&mut c);
        c.handle_heartbeat(n, &[0x00], t0 + Duration::from_millis(50));
        assert_eq!(drain(&mut c), vec![HeartbeatEvent::BootUp(n)]);
        c.handle_heartbeat(n, &[0x05, 0x00], t0);
        assert!(matches!(drain(&mut c)[..], [HeartbeatEvent::Malformed { .. }]));
        c.handle_heartbeat(NodeId::new(9).unwrap(), &[0x05], t0);
        assert!(drain(&mut c).is_empty(), "unwatched nodes are not reported");
    }
}
