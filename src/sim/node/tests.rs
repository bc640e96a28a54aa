//! The simulated EPOS2 node alone, frame by frame with a fake clock: what it says at
//! power-on, how it answers SDO (and refuses what an EPOS2 refuses), NMT, heartbeat,
//! EMCY and PDO rules.

use std::sync::Arc;
use std::time::{Duration, Instant};

use super::*;

const N: u8 = 3;

struct Bench {
    node: SimNode,
    t: Instant,
}

fn bench() -> Bench {
    let t = Instant::now();
    let node = SimNode::new(NodeId::new(N).unwrap(), &crate::config::builtin(), Arc::new(crate::od::epos2()), t);
    Bench { node, t }
}

impl Bench {
    fn out(&mut self) -> Vec<Frame> {
        std::iter::from_fn(|| self.node.poll_transmit(self.t)).collect()
    }

    fn send(&mut self, id: u16, data: &[u8]) {
        self.node.handle_frame(Frame::new(CobId::new(id).unwrap(), data).unwrap(), self.t);
    }

    /// One SDO request; the single reply's bytes.
    fn sdo(&mut self, req: [u8; 8]) -> [u8; 8] {
        self.out();
        self.send(0x600 + u16::from(N), &req);
        let replies: Vec<Frame> = self.out().into_iter().filter(|f| f.raw_id() == 0x580 + u16::from(N)).collect();
        assert_eq!(replies.len(), 1, "{replies:?}");
        replies[0].data().try_into().unwrap()
    }

    fn advance(&mut self, d: Duration) {
        self.t += d;
        self.node.handle_timeout(self.t);
    }
}

fn abort_code(reply: &[u8; 8]) -> u32 {
    assert_eq!(reply[0], 0x80, "an abort: {reply:02X?}");
    u32::from_le_bytes([reply[4], reply[5], reply[6], reply[7]])
}

#[test]
fn power_on_sends_boot_up_then_heartbeats_once_0x1017_is_set() {
    let mut b = bench();
    let first = b.out();
    assert_eq!(first.len(), 1);
    assert_eq!((first[0].raw_id(), first[0].data()), (0x703, &[0u8][..]));
    // 0x1017 = 100 ms (expedited download of 2 bytes).
    assert_eq!(b.sdo([0x2B, 0x17, 0x10, 0x00, 100, 0, 0, 0])[0], 0x60);
    b.advance(Duration::from_millis(100));
    let hb = b.out();
    assert_eq!(hb.iter().filter(|f| f.raw_id() == 0x703 && f.data() == [0x7F]).count(), 1, "pre-operational");
    b.send(0x000, &[0x01, N]); // NMT start
    b.advance(Duration::from_millis(100));
    assert!(b.out().iter().any(|f| f.raw_id() == 0x703 && f.data() == [0x05]), "operational");
}

#[test]
fn sdo_answers_and_the_epos2s_refusals() {
    let mut b = bench();
    // Device type 0x1000 = 0x00020192.
    assert_eq!(b.sdo([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]), [0x43, 0x00, 0x10, 0x00, 0x92, 0x01, 0x02, 0x00]);
    // No 0x605A on an EPOS2.
    assert_eq!(abort_code(&b.sdo([0x40, 0x5A, 0x60, 0x00, 0, 0, 0, 0])), 0x0602_0000);
    // Block transfer: both initiates refused with 0x05040001.
    assert_eq!(abort_code(&b.sdo([0xA4, 0x08, 0x10, 0x00, 127, 0, 0, 0])), 0x0504_0001);
    assert_eq!(abort_code(&b.sdo([0xC6, 0xF6, 0x60, 0x01, 2, 0, 0, 0])), 0x0504_0001);
    // The current P gain is INTEGER16: 359 written, read back as 359.
    assert_eq!(b.sdo([0x2B, 0xF6, 0x60, 0x01, 0x67, 0x01, 0, 0])[0], 0x60);
    assert_eq!(b.sdo([0x40, 0xF6, 0x60, 0x01, 0, 0, 0, 0]), [0x4B, 0xF6, 0x60, 0x01, 0x67, 0x01, 0, 0]);
    // Motor data with the power stage on: 0x08000022; after disable voltage, accepted.
    for cw in [0x06u8, 0x07, 0x0F] {
        assert_eq!(b.sdo([0x2B, 0x40, 0x60, 0x00, cw, 0, 0, 0])[0], 0x60);
    }
    assert_eq!(abort_code(&b.sdo([0x2B, 0x10, 0x64, 0x02, 0xB8, 0x0B, 0, 0])), 0x0800_0022);
    assert_eq!(b.sdo([0x2B, 0x40, 0x60, 0x00, 0x00, 0, 0, 0])[0], 0x60);
    assert_eq!(b.sdo([0x2B, 0x10, 0x64, 0x02, 0xB8, 0x0B, 0, 0])[0], 0x60);
}

#[test]
fn an_rpdo_of_the_wrong_length_is_not_applied_and_is_reported_by_emcy_0x8210() {
    let mut b = bench();
    b.send(0x000, &[0x01, N]);
    b.out();
    // RPDO1 (0x203) is mapped by default to the controlword (2 bytes): send 3.
    b.send(0x203, &[0x0F, 0x00, 0x00]);
    let emcy: Vec<Frame> = b.out().into_iter().filter(|f| f.raw_id() == 0x083).collect();
    assert_eq!(emcy.len(), 1);
    assert_eq!(&emcy[0].data()[..2], &0x8210u16.to_le_bytes());
}

#[test]
fn quick_stop_ends_in_switch_on_disabled() {
    let mut b = bench();
    for cw in [0x06u8, 0x07, 0x0F] {
        b.sdo([0x2B, 0x40, 0x60, 0x00, cw, 0, 0, 0]);
    }
    assert_eq!(b.node.snapshot().state, State::OperationEnabled);
    b.sdo([0x2B, 0x40, 0x60, 0x00, 0x02, 0, 0, 0]);
    b.advance(Duration::from_millis(5));
    assert_eq!(b.node.snapshot().state, State::SwitchOnDisabled, "no 0x605A: always option 2");
}

/// Found by fuzzing (643 of 473,540 random sequences): an RPDO held for the SYNC, its
/// mapping lengthened before the SYNC came. The node panicked slicing past the data; now
/// the PDO is not applied and the length error is reported.
#[test]
fn a_held_rpdo_whose_mapping_grew_before_the_sync_is_refused_not_a_panic() {
    let mut b = bench();
    b.send(0x000, &[0x01, N]);
    // RPDO1 synchronous (transmission type 1), by default the controlword alone (2 bytes).
    assert_eq!(b.sdo([0x2F, 0x00, 0x14, 0x02, 1, 0, 0, 0])[0], 0x60);
    b.send(0x203, &[0x0F, 0x00]); // held for the SYNC
    // Remap RPDO1 to two objects (4 bytes: the current setting 0x2030 added): invalidate,
    // count 0, the second entry, count 2, valid again.
    let w32 = |b: &mut Bench, index: u16, sub: u8, v: u32| {
        let [i0, i1] = index.to_le_bytes();
        let d = v.to_le_bytes();
        b.sdo([0x23, i0, i1, sub, d[0], d[1], d[2], d[3]])
    };
    assert_eq!(w32(&mut b, 0x1400, 1, 0x8000_0203)[0], 0x60);
    assert_eq!(b.sdo([0x2F, 0x00, 0x16, 0x00, 0, 0, 0, 0])[0], 0x60);
    assert_eq!(w32(&mut b, 0x1600, 2, 0x2030_0010)[0], 0x60);
    let r = b.sdo([0x2F, 0x00, 0x16, 0x00, 2, 0, 0, 0]);
    assert_eq!(r[0], 0x60, "{:08X}", u32::from_le_bytes([r[4], r[5], r[6], r[7]]));
    assert_eq!(w32(&mut b, 0x1400, 1, 0x0000_0203)[0], 0x60);
    b.out();
    b.send(0x080, &[]);
    let emcy: Vec<Frame> = b.out().into_iter().filter(|f| f.raw_id() == 0x083).collect();
    assert_eq!(emcy.len(), 1, "the held PDO is refused with EMCY 0x8210");
    assert_eq!(&emcy[0].data()[..2], &0x8210u16.to_le_bytes());
}

#[test]
fn with_a_vendor_eds_that_leaves_the_identity_open_the_drive_takes_it_from_the_configuration() {
    // maxon's own EPOS2 EDS has no DefaultValue on 0x1018:01/02.
    let mut od = crate::od::epos2();
    for sub in [1, 2] {
        od.objects.get_mut(&0x1018).unwrap().entries.get_mut(&sub).unwrap().default = None;
    }
    let config = crate::config::builtin();
    let t = Instant::now();
    let mut b = Bench { node: SimNode::new(NodeId::new(N).unwrap(), &config, Arc::new(od), t), t };
    let id = config.identity;
    let read = |b: &mut Bench, sub: u8| {
        let r = b.sdo([0x40, 0x18, 0x10, sub, 0, 0, 0, 0]);
        u32::from_le_bytes([r[4], r[5], r[6], r[7]])
    };
    assert_eq!(read(&mut b, 1), id.vendor_id);
    assert_eq!(read(&mut b, 2), id.product_code);
    // After a power cycle too.
    b.node.inject(crate::sim::faults::Fault::Reboot, b.t);
    assert_eq!(read(&mut b, 1), id.vendor_id);
    // With the shipped EDS, its default stands (it is the same maxon id).
    let mut b = bench();
    let shipped = crate::od::epos2().entry(o::VENDOR_ID).unwrap().default.clone().unwrap().value;
    assert_eq!(u64::from(read(&mut b, 1)), shipped.as_i128().unwrap() as u64);
}

/// A starved host: 99 ms behind its next cycle (due 1 ms after the last) with 20 ms
/// allowed, the 79 ms before are dropped
/// (counted, whole milliseconds) and only the last 20 cycles run; behind by less than
/// the bound, nothing is dropped; an SDO request is still answered at once.
#[test]
fn regulation_far_behind_the_clock_is_dropped_and_counted_then_the_node_answers() {
    let mut b = bench();
    b.node.handle_timeout(b.t);
    b.t += Duration::from_millis(100);
    let max = Duration::from_millis(20);
    assert_eq!(b.node.drop_lag(b.t, max), Duration::from_millis(79));
    assert_eq!(b.node.snapshot().regulation_dropped, Duration::from_millis(79));
    assert!(b.node.poll_timeout() >= b.t - max, "only the last 20 ms are left to run");
    assert_eq!(b.node.drop_lag(b.t, max), Duration::ZERO, "nothing more behind than the bound");
    // The device type 0x1000:00 read: answered.
    let reply = b.sdo([0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0]);
    assert_eq!(reply[0], 0x43, "{reply:?}");
    b.t += Duration::from_millis(15);
    b.node.handle_timeout(b.t);
    assert_eq!(b.node.drop_lag(b.t, max), Duration::ZERO);
    assert_eq!(b.node.snapshot().regulation_dropped, Duration::from_millis(79));
}
