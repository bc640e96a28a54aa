//! The master's protocol core, sans I/O: it routes every received frame by COB-ID to
//! the state machine it belongs to (the SDO client of node N, the heartbeat consumer,
//! the EMCY decoder, TPDO delivery) and merges what they want to send. The bus driver
//! task feeds it frames and timeouts and drains `poll_transmit`/`poll_event`.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use super::cob::{self, CobKind};
use super::emcy::{BadEmcy, Emcy};
use super::heartbeat::{HeartbeatConsumer, HeartbeatEvent, HeartbeatProducer, HeartbeatRule};
use super::nmt::{NmtCommand, NmtState};
use super::sdo::{RequestId, SdoClient, SdoCompletion, SdoConfig, SdoRequest};
use super::sync::SyncProducer;
use super::{Frame, NodeId};

/// What the master reports.
#[derive(Debug, Clone, PartialEq)]
pub enum MasterEvent {
    Sdo {
        node: NodeId,
        completion: SdoCompletion,
    },
    Heartbeat(HeartbeatEvent),
    Emcy(Emcy),
    BadEmcy(BadEmcy),
    /// A TPDO of a node, raw; the consumer decodes it with the mapping it configured.
    Pdo {
        node: NodeId,
        number: u8,
        frame: Frame,
    },
    /// Any other frame on the bus (other SDO channels, RPDOs, NMT of another master).
    Other(Frame),
    /// The bus link itself (never from the protocol core: the bus driver reports it).
    Link(LinkEvent),
}

/// What happened to the link under the master: the interface went down (or bus-off, or
/// its transmit queue stayed full) and came back, or the kernel dropped received frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkEvent {
    /// Nothing can be sent or received; every request in progress has failed.
    Down { bus: String, reason: String },
    /// Open again after `outage`: nothing sent or received in between reached anyone.
    Up { bus: String, outage: std::time::Duration },
    /// The kernel's receive queue overflowed: `total` frames lost on this bus so far.
    KernelDrops { bus: String, total: u64 },
}

/// The master's protocol state for one bus.
#[derive(Debug)]
pub struct Master {
    sdo_config: SdoConfig,
    clients: Vec<Option<SdoClient>>,
    heartbeat: HeartbeatConsumer,
    sync: Option<SyncProducer>,
    producer: Option<HeartbeatProducer>,
    next_request: u64,
    /// Stale replies counted by clients since abandoned.
    stale_before: u64,
    transmit: VecDeque<Frame>,
    events: VecDeque<MasterEvent>,
    /// Closed while an E-stop stands: no SDO download of a controlword that powers a
    /// drive leaves the master (`SdoError::Gated`).
    power_gate_closed: bool,
    /// Per node: a powering controlword was on the wire when the gate closed. A drive
    /// may apply it after a quick stop RPDO of the same SYNC period (the last written
    /// controlword wins), so once it is answered a quick stop follows it by SDO.
    restop: Vec<bool>,
    /// Quick stops sent after such a write (`restop`).
    pub restops: u64,
}

impl Master {
    pub fn new(sdo_config: SdoConfig) -> Self {
        Master {
            sdo_config,
            clients: (0..=127).map(|_| None).collect(),
            heartbeat: HeartbeatConsumer::default(),
            sync: None,
            producer: None,
            next_request: 0,
            stale_before: 0,
            transmit: VecDeque::new(),
            events: VecDeque::new(),
            power_gate_closed: false,
            restop: vec![false; 128],
            restops: 0,
        }
    }

    /// After a transfer of `node` ended: the quick stop that follows a powering write
    /// answered while the gate is closed (`restop`).
    fn restop_if_due(&mut self, node: NodeId, now: Instant) {
        let i = usize::from(node.get());
        let in_flight = self.clients[i].as_ref().is_some_and(SdoClient::powering_in_flight);
        if !self.restop[i] || in_flight {
            return;
        }
        self.restop[i] = false;
        if !self.power_gate_closed {
            return;
        }
        self.restops += 1;
        self.next_request += 1;
        let id = RequestId(self.next_request);
        let word = crate::cia402::controlword::QUICK_STOP_CMD.to_le_bytes().to_vec();
        self.client(node).submit(id, SdoRequest::Download(crate::od::objects::CONTROLWORD, word), now);
        self.collect_client(node);
    }

    fn client(&mut self, node: NodeId) -> &mut SdoClient {
        let cfg = self.sdo_config;
        self.clients[usize::from(node.get())].get_or_insert_with(|| SdoClient::new(node, cfg))
    }

    /// Drains one client's output into the master's queues.
    fn collect_client(&mut self, node: NodeId) {
        let Some(c) = self.clients[usize::from(node.get())].as_mut() else { return };
        while let Some(f) = c.poll_transmit() {
            self.transmit.push_back(f);
        }
        while let Some(completion) = c.poll_completion() {
            self.events.push_back(MasterEvent::Sdo { node, completion });
        }
    }

    fn collect_heartbeat(&mut self) {
        while let Some(e) = self.heartbeat.poll_event() {
            self.events.push_back(MasterEvent::Heartbeat(e));
        }
    }

    /// Queues an SDO request; requests to different nodes proceed concurrently.
    pub fn sdo(&mut self, node: NodeId, request: SdoRequest, now: Instant) -> RequestId {
        self.next_request += 1;
        let id = RequestId(self.next_request);
        match request.powering_controlword() {
            Some(word) if self.power_gate_closed => self.client(node).refuse(id, &request, word),
            _ => self.client(node).submit(id, request, now),
        }
        self.collect_client(node);
        id
    }

    /// Opens or closes the power gate. Closing it fails every queued request that would
    /// power a drive; while closed, such requests fail at once and nothing is sent.
    pub fn set_power_gate(&mut self, open: bool) {
        self.power_gate_closed = !open;
        if open {
            return;
        }
        for i in 1..=127u8 {
            if let Some(c) = self.clients[usize::from(i)].as_mut() {
                if c.powering_in_flight() {
                    self.restop[usize::from(i)] = true;
                }
                c.fail_queued_powering();
                self.collect_client(NodeId::new(i).expect("1..=127"));
            }
        }
    }

    pub fn power_gate_open(&self) -> bool {
        !self.power_gate_closed
    }

    /// The link went down: every SDO transfer in progress is forgotten (its requester is
    /// told by the driver); a reply that comes after the link is back is then stale.
    pub fn abandon_sdo(&mut self) {
        self.stale_before = self.stale_sdo_replies();
        for c in self.clients.iter_mut() {
            *c = None;
        }
    }

    /// SDO replies dropped on every channel because they answered no request in progress.
    pub fn stale_sdo_replies(&self) -> u64 {
        self.stale_before + self.clients.iter().flatten().map(SdoClient::stale_replies).sum::<u64>()
    }

    pub fn nmt(&mut self, command: NmtCommand, target: Option<NodeId>) {
        self.transmit.push_back(command.frame(target));
    }

    /// Queues frames to send as they are, in order (RPDOs, a SYNC, ...).
    pub fn send(&mut self, frame: Frame) {
        self.transmit.push_back(frame);
    }

    pub fn watch_heartbeat(&mut self, node: NodeId, rule: HeartbeatRule, now: Instant) {
        self.heartbeat.watch(node, rule, now);
    }

    pub fn unwatch_heartbeat(&mut self, node: NodeId) {
        self.heartbeat.unwatch(node);
    }

    pub fn heartbeat_state(&self, node: NodeId) -> Option<NmtState> {
        self.heartbeat.state(node)
    }

    pub fn start_sync(&mut self, period: Duration, now: Instant) {
        let mut s = SyncProducer::new(period);
        s.start(now);
        self.sync = Some(s);
        self.handle_timeout(now);
    }

    pub fn stop_sync(&mut self) {
        self.sync = None;
    }

    /// The driver put a SYNC on the bus at `now` (see [`SyncProducer::sent`]).
    pub fn sync_sent(&mut self, now: Instant) {
        if let Some(s) = self.sync.as_mut() {
            s.sent(now);
        }
    }

    /// Produces the master's own heartbeat as `node` every `period`.
    pub fn start_heartbeat(&mut self, node: NodeId, period: Duration, now: Instant) {
        self.producer = Some(HeartbeatProducer::new(node, period, now));
        self.handle_timeout(now);
    }

    pub fn stop_heartbeat(&mut self) {
        self.producer = None;
    }

    /// Routes one received frame.
    pub fn handle_frame(&mut self, frame: Frame, now: Instant) {
        match cob::classify(frame.id()) {
            CobKind::SdoTx(node) if self.clients[usize::from(node.get())].is_some() => {
                self.client(node).handle_frame(frame.data(), now);
                self.collect_client(node);
                self.restop_if_due(node, now);
            }
            CobKind::Tpdo(number, node) => self.events.push_back(MasterEvent::Pdo { node, number, frame }),
            CobKind::Heartbeat(node) if !frame.is_remote() => {
                self.heartbeat.handle_heartbeat(node, frame.data(), now);
                self.collect_heartbeat();
                if frame.data() == [0x00] && self.heartbeat.state(node).is_none() {
                    // Boot-up of a node nobody watches is still worth knowing.
                    self.events.push_back(MasterEvent::Heartbeat(HeartbeatEvent::BootUp(node)));
                }
            }
            CobKind::Emcy(node) => self.events.push_back(match Emcy::decode(node, frame.data()) {
                Ok(e) => MasterEvent::Emcy(e),
                Err(e) => MasterEvent::BadEmcy(e),
            }),
            _ => self.events.push_back(MasterEvent::Other(frame)),
        }
    }

    /// Call when `now` has reached `poll_timeout()` (calling early is harmless).
    pub fn handle_timeout(&mut self, now: Instant) {
        for i in 1..=127u8 {
            let Some(c) = self.clients[usize::from(i)].as_mut() else { continue };
            if c.poll_timeout().is_some_and(|d| d <= now) {
                c.handle_timeout(now);
                let node = NodeId::new(i).expect("1..=127");
                self.collect_client(node);
                self.restop_if_due(node, now);
            }
        }
        self.heartbeat.handle_timeout(now);
        self.collect_heartbeat();
        if let Some(p) = self.producer.as_mut() {
            p.handle_timeout(now);
            if let Some(f) = p.poll_transmit() {
                self.transmit.push_back(f);
            }
        }
        if let Some(s) = self.sync.as_mut() {
            s.handle_timeout(now);
            while let Some(f) = s.poll_transmit() {
                self.transmit.push_back(f);
            }
        }
    }

    pub fn poll_transmit(&mut self) -> Option<Frame> {
        self.transmit.pop_front()
    }

    pub fn poll_event(&mut self) -> Option<MasterEvent> {
        self.events.pop_front()
    }

    pub fn poll_timeout(&self) -> Option<Instant> {
        let sdo = self.clients.iter().flatten().filter_map(SdoClient::poll_timeout).min();
        [
            sdo,
            self.heartbeat.poll_timeout(),
            self.sync.as_ref().and_then(SyncProducer::poll_timeout),
            self.producer.as_ref().map(HeartbeatProducer::poll_timeout),
        ]
        .into_iter()
        .flatten()
        .min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canopen::ObjectIndex;
    use crate::canopen::sdo::{SdoError, SdoReply};

    fn n(x: u8) -> NodeId {
        NodeId::new(x).unwrap()
    }

    #[test]
    fn routes_by_cob_id_and_keeps_sdo_channels_apart() {
        let t = Instant::now();
        let mut m = Master::new(SdoConfig::default());
        let o = ObjectIndex::new(0x1000, 0);
        let a = m.sdo(n(1), SdoRequest::Upload(o), t);
        let b = m.sdo(n(2), SdoRequest::Upload(o), t);
        let sent: Vec<u16> = std::iter::from_fn(|| m.poll_transmit()).map(|f| f.raw_id()).collect();
        assert_eq!(sent, [0x601, 0x602], "both nodes asked at once");
        // TPDO, EMCY, heartbeat between the SDO replies are not swallowed.
        m.handle_frame(Frame::internal(0x181, &[1, 2]), t);
        m.handle_frame(Frame::internal(0x582, &[0x4F, 0x00, 0x10, 0x00, 2, 0, 0, 0]), t);
        m.handle_frame(Frame::internal(0x081, &[0x11, 0x86, 0x20, 0, 0, 0, 0, 0]), t);
        m.handle_frame(Frame::internal(0x581, &[0x4F, 0x00, 0x10, 0x00, 1, 0, 0, 0]), t);
        m.handle_frame(Frame::internal(0x703, &[0x00]), t);
        m.handle_frame(Frame::internal(0x7E5, &[0x00]), t);
        let ev: Vec<MasterEvent> = std::iter::from_fn(|| m.poll_event()).collect();
        assert_eq!(ev.len(), 6, "{ev:?}");
        assert!(matches!(&ev[0], MasterEvent::Pdo { node, number: 1, .. } if *node == n(1)));
        assert!(matches!(&ev[1], MasterEvent::Sdo { node, completion } if *node == n(2) && completion.id == b
            && completion.result == Ok(SdoReply::Uploaded(vec![2]))));
        assert!(matches!(&ev[2], MasterEvent::Emcy(e) if e.code == 0x8611));
        assert!(matches!(&ev[3], MasterEvent::Sdo { node, completion } if *node == n(1) && completion.id == a));
        assert_eq!(ev[4], MasterEvent::Heartbeat(HeartbeatEvent::BootUp(n(3))));
        assert!(matches!(ev[5], MasterEvent::Other(_)));
    }

    #[test]
    fn a_powering_write_on_the_wire_when_the_gate_closes_is_followed_by_a_quick_stop() {
        let t = Instant::now();
        let mut m = Master::new(SdoConfig::default());
        let cw = crate::od::objects::CONTROLWORD;
        let switch_on = m.sdo(n(3), SdoRequest::Download(cw, 0x0007u16.to_le_bytes().to_vec()), t);
        assert_eq!(std::iter::from_fn(|| m.poll_transmit()).count(), 1, "0x07 is on the wire");
        m.set_power_gate(false);
        assert_eq!(m.poll_transmit(), None, "nothing while it is in flight");
        // The drive answers it: it may have applied it after the quick stop RPDO.
        let reply = Frame::new(crate::canopen::CobId::new(0x583).unwrap(), &[0x60, 0x40, 0x60, 0, 0, 0, 0, 0]).unwrap();
        m.handle_frame(reply, t);
        let sent: Vec<(u16, Vec<u8>)> =
            std::iter::from_fn(|| m.poll_transmit()).map(|f| (f.raw_id(), f.data().to_vec())).collect();
        assert_eq!(sent, vec![(0x603, vec![0x2B, 0x40, 0x60, 0x00, 0x02, 0x00, 0, 0])], "a quick stop follows");
        assert_eq!(m.restops, 1);
        let ev: Vec<MasterEvent> = std::iter::from_fn(|| m.poll_event()).collect();
        assert!(ev.iter().any(|e| matches!(e, MasterEvent::Sdo { completion, .. } if completion.id == switch_on)));
        // With the gate open, a powering write's answer is followed by nothing.
        m.set_power_gate(true);
        m.sdo(n(4), SdoRequest::Download(cw, 0x000Fu16.to_le_bytes().to_vec()), t);
        let _ = std::iter::from_fn(|| m.poll_transmit()).count();
        let reply = Frame::new(crate::canopen::CobId::new(0x584).unwrap(), &[0x60, 0x40, 0x60, 0, 0, 0, 0, 0]).unwrap();
        m.handle_frame(reply, t);
        assert_eq!(m.poll_transmit(), None);
    }

    #[test]
    fn a_closed_power_gate_fails_powering_controlwords_queued_or_new_and_passes_the_rest() {
        let t = Instant::now();
        let mut m = Master::new(SdoConfig::default());
        let cw = crate::od::objects::CONTROLWORD;
        let word = |w: u16| SdoRequest::Download(cw, w.to_le_bytes().to_vec());
        // Node 1 busy with a read: its enable write waits in the queue behind it.
        m.sdo(n(1), SdoRequest::Upload(ObjectIndex::new(0x6041, 0)), t);
        let queued = m.sdo(n(1), word(0x000F), t);
        let stop_queued = m.sdo(n(1), word(0x0002), t);
        assert_eq!(std::iter::from_fn(|| m.poll_transmit()).count(), 1, "only the read is on the wire");
        m.set_power_gate(false);
        let refused = m.sdo(n(2), word(0x0007), t);
        let stop = m.sdo(n(2), word(0x0002), t);
        let ev: Vec<MasterEvent> = std::iter::from_fn(|| m.poll_event()).collect();
        let failed: Vec<RequestId> = ev
            .iter()
            .filter_map(|e| match e {
                MasterEvent::Sdo { completion, .. } if matches!(completion.result, Err(SdoError::Gated { .. })) => {
                    Some(completion.id)
                }
                _ => None,
            })
            .collect();
        assert_eq!(failed, vec![queued, refused], "{ev:?}");
        // The quick stop to node 2 goes out at once; node 1's waits for its read.
        let sent: Vec<(u16, Vec<u8>)> =
            std::iter::from_fn(|| m.poll_transmit()).map(|f| (f.raw_id(), f.data().to_vec())).collect();
        assert_eq!(sent, vec![(0x602, vec![0x2B, 0x40, 0x60, 0x00, 0x02, 0x00, 0, 0])]);
        assert!(!m.power_gate_open());
        let _ = (stop_queued, stop);
        m.set_power_gate(true);
        m.sdo(n(3), word(0x000F), t);
        assert_eq!(m.poll_transmit().map(|f| f.raw_id()), Some(0x603), "open again: sent");
    }

    #[test]
    fn deadlines_cover_sdo_heartbeat_and_sync() {
        let t = Instant::now();
        let mut m = Master::new(SdoConfig { timeout: Duration::from_millis(50), ..SdoConfig::default() });
        assert_eq!(m.poll_timeout(), None);
        m.start_sync(Duration::from_millis(10), t);
        assert_eq!(m.poll_transmit().map(|f| f.raw_id()), Some(0x080));
        assert_eq!(m.poll_timeout(), Some(t + Duration::from_millis(10)));
        m.sdo(n(4), SdoRequest::Upload(ObjectIndex::new(0x1000, 0)), t);
        m.poll_transmit();
        m.stop_sync();
        assert_eq!(m.poll_timeout(), Some(t + Duration::from_millis(50)));
        m.handle_timeout(t + Duration::from_millis(50));
        let abort = m.poll_transmit().unwrap();
        assert_eq!((abort.raw_id(), abort.data()[0]), (0x604, 0x80));
    }
}
