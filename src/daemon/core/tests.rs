//! The supervisor core without tokio: a fake clock, events and frames by hand.

use std::time::{Duration, Instant};

use super::*;
use crate::canopen::emcy::Emcy;
use crate::canopen::heartbeat::HeartbeatEvent;
use crate::canopen::master::MasterEvent;
use crate::canopen::nmt::NmtState;
use crate::canopen::pdo::PdoConfig;
use crate::cia402::{State, controlword as cw, statusword as sw};
use crate::config::FaultReaction;
use crate::daemon::plan;
use crate::daemon::request::{Refusal, Request};
use crate::daemon::setpoints;

fn n(x: u8) -> NodeId {
    NodeId::new(x).unwrap()
}

struct Bench {
    core: Core,
    t: Instant,
    tpdos: Vec<PdoConfig>,
    config: Arc<Config>,
}

fn bench_with(edit: impl FnOnce(&mut Config)) -> Bench {
    let mut config = crate::config::builtin();
    // These tests send feedback only where it matters to them: the feedback watch and
    // the set-point acknowledge are given room (the tests of each set them back).
    config.control.host_feedback_timeout = Duration::from_secs(1);
    config.network.master_heartbeat = Some(Duration::from_millis(400));
    config.network.heartbeat_loss_factor = 3;
    config.control.setpoint_ack_timeout = Duration::from_secs(1);
    edit(&mut config);
    let config = Arc::new(config);
    let od = crate::od::epos2();
    let decoder = FeedbackDecoder::new(&config, plan::feedback_map(&od).unwrap());
    let rpdos =
        config.drives.iter().map(|d| plan::setpoint_pdo(&od, d.node_id, config.control.strategy).unwrap()).collect();
    let tpdos = config.drives.iter().map(|d| plan::feedback_pdo(&od, d.node_id).unwrap()).collect();
    let table = Arc::new(FlightCaseTable::for_config(&config).unwrap());
    let t = Instant::now();
    Bench { core: Core::new(Arc::clone(&config), decoder, rpdos, table, t), t, tpdos, config }
}

fn bench() -> Bench {
    bench_with(|_| {})
}

impl Bench {
    fn request(&mut self, r: Request) -> Result<Admitted, Refusal> {
        self.core.handle_request(r, self.t)
    }

    /// The actions queued, less the events for the recording (`events()` has those).
    fn actions(&mut self) -> Vec<Action> {
        std::iter::from_fn(|| self.core.poll_action()).filter(|a| !matches!(a, Action::RecordEvent(_))).collect()
    }

    /// The frames of every `Send` now queued.
    fn sent(&mut self) -> Vec<Frame> {
        self.actions()
            .into_iter()
            .filter_map(|a| if let Action::Send(f) = a { Some(f) } else { None })
            .flatten()
            .collect()
    }

    /// Feedback TPDO1 of drive `i`: statusword, position in mm, LVDT in mm.
    fn feedback(&mut self, i: usize, statusword: u16, position_mm: f64, lvdt_mm: f64) {
        let cpm = self.config.mechanism.counts_per_mm();
        let l = self.config.drives[i].lvdt;
        let mv = l.offset_mv + lvdt_mm * l.mv_per_mm;
        let frame = self.tpdos[i]
            .frame(&[
                Value::Unsigned(statusword.into()),
                Value::Signed((position_mm * cpm).round() as i64),
                Value::Signed(mv.round() as i64),
            ])
            .unwrap();
        let node = self.config.drives[i].node_id;
        self.core.handle_event(MasterEvent::Pdo { node, number: 1, frame }, self.t);
    }

    fn advance(&mut self, d: Duration) {
        self.t += d;
        self.core.handle_timeout(self.t);
    }

    /// One SYNC period: feedback from every drive but `silent` (after the first period
    /// `k` = 0), then the timers.
    fn sync_period(&mut self, k: u32, silent: usize, statusword: u16, mm: f64) {
        self.t += self.config.network.sync_period;
        for i in 0..self.drives() {
            if i != silent || k == 0 {
                self.feedback(i, statusword, mm, mm);
            }
        }
        self.core.handle_timeout(self.t);
    }

    fn drives(&self) -> usize {
        self.config.drives.len()
    }
}

/// The controlword in an RPDO1 frame (its first two bytes); none in a SYNC.
/// A homing that failed on one drive, as the shell reports it.
fn homing_failed(node: u8) -> JobFailure {
    let error = crate::cia402::HomingError::Error(0x3437);
    JobFailure::Procedure(crate::daemon::failure::ProcedureErrors(vec![
        crate::daemon::failure::ProcedureError::Homing { node: n(node), error, sdo: None },
    ]))
}

fn controlword(f: &Frame) -> u16 {
    match f.data() {
        [a, b, ..] => u16::from_le_bytes([*a, *b]),
        _ => 0xFFFF,
    }
}

const ENABLED: u16 = 0x0237;
const ENABLED_REACHED: u16 = 0x0637;

const ACKED: u16 = ENABLED | sw::SET_POINT_ACKNOWLEDGE;

#[test]
fn a_setpoint_goes_out_as_one_rpdo_per_drive_with_no_extra_sync_and_each_bit_drops_at_its_acknowledge() {
    let mut b = bench();
    assert_eq!(b.request(Request::Setpoint(vec![0.5, 0.4, 0.5, 0.4])), Ok(Admitted::Done));
    let frames = b.sent();
    let ids: Vec<u16> = frames.iter().map(|f| f.raw_id()).collect();
    assert_eq!(ids, vec![0x201, 0x202, 0x203, 0x204], "no SYNC of our own: the producer's next one takes them");
    assert!(frames.iter().all(|f| controlword(f) == 0x003F), "new set-point + change immediately");
    // 0.5 mm at 4096 counts/mm.
    assert_eq!(i32::from_le_bytes(frames[0].data()[2..6].try_into().unwrap()), 2048);
    // No timer drops the bit: only the drive's acknowledge (statusword bit 12) does.
    b.advance(TICK);
    assert!(b.sent().is_empty());
    b.feedback(1, ACKED, 0.0, 0.0);
    let frames = b.sent();
    assert_eq!(frames.len(), 1);
    assert_eq!((frames[0].raw_id(), controlword(&frames[0])), (0x202, 0x002F));
    b.feedback(1, ACKED, 0.0, 0.0);
    assert!(b.sent().is_empty(), "an acknowledge is answered once");
    for i in [0, 2, 3] {
        b.feedback(i, ACKED, 0.0, 0.0);
    }
    let frames = b.sent();
    assert_eq!(frames.iter().map(|f| f.raw_id()).collect::<Vec<_>>(), vec![0x201, 0x203, 0x204]);
    assert!(frames.iter().all(|f| controlword(f) == 0x002F));
    assert_eq!(b.core.status().drives[1].setpoint_mm, Some(0.4));
}

#[test]
fn a_drive_that_does_not_acknowledge_its_set_point_in_time_is_a_fault() {
    let mut b = bench_with(|c| c.control.setpoint_ack_timeout = Duration::from_millis(40));
    b.request(Request::Setpoint(vec![0.5; 4])).unwrap();
    b.sent();
    for _ in 0..3 {
        b.t += b.config.network.sync_period;
        for i in 0..3 {
            b.feedback(i, ACKED, 0.1, 0.1);
        }
        b.feedback(3, ENABLED, 0.0, 0.0);
        b.core.handle_timeout(b.t);
    }
    assert_eq!(b.core.mode(), Mode::Manual, "30 ms: still within the timeout");
    b.t += b.config.network.sync_period;
    for i in 0..4 {
        b.feedback(i, if i == 3 { ENABLED } else { ACKED }, 0.1, 0.1);
    }
    b.core.handle_timeout(b.t);
    let s = b.core.status();
    let fault = s.drives[3].fault.as_deref().unwrap_or_default();
    assert!(
        fault.contains("set-point not acknowledged (statusword bit 12) within 40 ms (control.setpoint_ack_timeout_ms)"),
        "{fault}"
    );
    assert!(s.drives[..3].iter().all(|d| d.fault.is_none()));
    assert_eq!(b.core.mode(), Mode::Estop, "the fault reaction (quick stop all)");
}

/// Drives as they really take set-points, frame by frame: at each SYNC a drive first
/// samples its TPDO, then applies the last RPDO1 it received since the previous SYNC
/// (bit 4 rising: a new target, set-point acknowledge high; bit 4 low: acknowledge low).
/// Frames the core sends in answer to a TPDO arrive after that SYNC.
struct Drives402 {
    b: Bench,
    /// Per drive: its RPDO1s since the last SYNC.
    inbox: Vec<Vec<Frame>>,
    last_cw: Vec<u16>,
    ack: Vec<bool>,
    /// The targets each drive took, in counts.
    taken: Vec<Vec<i32>>,
    /// A drive that never lowers its acknowledge / never raises it.
    keeps_ack: Vec<bool>,
    never_acks: Vec<bool>,
}

impl Drives402 {
    fn new(b: Bench) -> Drives402 {
        let n = b.drives();
        Drives402 {
            b,
            inbox: vec![Vec::new(); n],
            last_cw: vec![0x000F; n],
            ack: vec![false; n],
            taken: vec![Vec::new(); n],
            keeps_ack: vec![false; n],
            never_acks: vec![false; n],
        }
    }

    /// Whatever the core sent since, into the drives' inboxes.
    fn deliver(&mut self) {
        for f in self.b.sent() {
            if let Some(i) = (0..self.b.drives()).find(|&i| f.raw_id() == 0x201 + i as u16) {
                self.inbox[i].push(f);
            }
        }
    }

    fn request(&mut self, r: Request) -> Result<Admitted, Refusal> {
        let out = self.b.request(r);
        self.deliver();
        out
    }

    /// One SYNC period: SYNC (sample, then apply), the TPDOs to the core, the timers.
    fn sync(&mut self) {
        self.sync_losing(&[]);
    }

    /// One SYNC period whose TPDOs from the drives in `lost` never reach the core.
    fn sync_losing(&mut self, lost: &[usize]) {
        self.b.t += self.b.config.network.sync_period;
        let mut words = Vec::new();
        for i in 0..self.b.drives() {
            words.push(ENABLED | if self.ack[i] { sw::SET_POINT_ACKNOWLEDGE } else { 0 });
            assert!(self.inbox[i].len() <= 1, "drive {i} got {} RPDO1s between two SYNCs", self.inbox[i].len());
            if let Some(f) = self.inbox[i].pop() {
                let word = controlword(&f);
                let target = i32::from_le_bytes(f.data()[2..6].try_into().unwrap());
                let rising = word & cw::NEW_SET_POINT != 0 && self.last_cw[i] & cw::NEW_SET_POINT == 0;
                if rising && !self.never_acks[i] {
                    self.taken[i].push(target);
                    self.ack[i] = true;
                }
                if word & cw::NEW_SET_POINT == 0 && !self.keeps_ack[i] {
                    self.ack[i] = false;
                }
                self.last_cw[i] = word;
            }
        }
        for (i, w) in words.into_iter().enumerate() {
            if !lost.contains(&i) {
                self.b.feedback(i, w, 0.0, 0.0);
            }
        }
        self.b.core.handle_timeout(self.b.t);
        self.deliver();
    }

    fn counts(&self, mm: f64) -> i32 {
        (mm * self.b.config.mechanism.counts_per_mm()).round() as i32
    }
}

#[test]
fn two_set_points_a_sync_and_a_half_apart_are_both_taken_by_every_drive() {
    let mut d = Drives402::new(bench());
    d.sync();
    d.request(Request::Setpoint(vec![0.5; 4])).unwrap();
    // 15 ms later (more than the bus budget's 10 ms interval): the second one.
    d.sync();
    d.b.t += Duration::from_millis(5);
    assert_eq!(d.request(Request::Setpoint(vec![0.7; 4])), Ok(Admitted::Done));
    for _ in 0..8 {
        d.sync();
    }
    let (a, b) = (d.counts(0.5), d.counts(0.7));
    for i in 0..4 {
        assert_eq!(d.taken[i], vec![a, b], "drive {i} took both set-points, in order");
    }
    assert!(d.b.core.handshake.ready(), "the handshake is over");
    assert_eq!(d.b.core.mode(), Mode::Manual, "no fault");
}

#[test]
fn a_set_point_that_comes_during_a_handshake_waits_for_bit_12_low_and_the_latest_wins() {
    let mut d = Drives402::new(bench());
    d.sync();
    d.request(Request::Setpoint(vec![0.5; 4])).unwrap();
    // Taken at the next SYNC; its TPDO was sampled before it: acknowledge still low.
    d.sync();
    assert!(d.inbox.iter().all(Vec::is_empty), "a TPDO sampled before the SYNC took bit 4 changes nothing");
    d.b.t += Duration::from_millis(10);
    d.request(Request::Setpoint(vec![0.6; 4])).unwrap();
    d.b.t += Duration::from_millis(10);
    d.request(Request::Setpoint(vec![0.7; 4])).unwrap();
    assert!(d.inbox.iter().all(Vec::is_empty), "nothing goes while bit 4 is high");
    // The acknowledge: bit 4 goes low; then bit 12 low; only then the edge.
    d.sync();
    assert!(d.inbox.iter().all(|f| f.len() == 1 && controlword(&f[0]) == 0x002F));
    d.sync();
    assert!(d.inbox.iter().all(Vec::is_empty), "bit 12 still reads high: bit 4 stays low");
    d.sync();
    assert!(d.inbox.iter().all(|f| f.len() == 1 && controlword(&f[0]) == 0x003F), "now the edge");
    for _ in 0..4 {
        d.sync();
    }
    let (a, c) = (d.counts(0.5), d.counts(0.7));
    assert!(d.taken.iter().all(|t| *t == vec![a, c]), "{:?}", d.taken);
    let s = d.b.core.status();
    assert_eq!(s.counters.setpoints_superseded, 1, "0.6 mm was replaced before any drive took it");
    assert!(s.log.iter().any(|l| l.contains("superseded by [0.7, 0.7, 0.7, 0.7] mm")), "{:?}", s.log);
}

#[test]
fn a_set_point_waiting_when_a_homing_starts_is_dropped_and_said_never_sent_after_it() {
    let mut d = Drives402::new(bench());
    d.sync();
    d.request(Request::Setpoint(vec![0.5; 4])).unwrap();
    d.sync();
    d.b.t += Duration::from_millis(10);
    // Waits: bit 4 is still high for 0.5 mm.
    d.request(Request::Setpoint(vec![0.6; 4])).unwrap();
    assert_eq!(d.request(Request::Mode(Mode::Homing)), Ok(Admitted::Started));
    assert!(d.b.core.status().log.iter().any(|l| l.contains("[0.6, 0.6, 0.6, 0.6] mm dropped by the homing")));
    d.b.core.handle_job_done(Ok(()), d.b.t).unwrap();
    for _ in 0..6 {
        d.sync();
    }
    let six = d.counts(0.6);
    assert!(
        d.taken.iter().all(|t| !t.contains(&six)),
        "0.6 mm of the old zero went out after the homing: {:?}",
        d.taken
    );
}

#[test]
fn a_drive_that_keeps_bit_12_high_or_never_raises_it_is_a_fault_and_nothing_else_goes_to_it() {
    for keeps in [true, false] {
        let mut d = Drives402::new(bench_with(|c| c.control.setpoint_ack_timeout = Duration::from_millis(100)));
        if keeps {
            d.keeps_ack[2] = true;
        } else {
            d.never_acks[2] = true;
        }
        d.sync();
        d.request(Request::Setpoint(vec![0.5; 4])).unwrap();
        d.sync();
        d.sync();
        d.b.t += Duration::from_millis(2);
        d.request(Request::Setpoint(vec![0.7; 4])).unwrap();
        for _ in 0..12 {
            d.sync();
        }
        let s = d.b.core.status();
        let fault = s.drives[2].fault.clone().unwrap_or_default();
        let expected =
            if keeps { "still high 100 ms after new set-point (bit 4) went low" } else { "not acknowledged" };
        assert!(fault.contains(expected), "keeps {keeps}: {fault}");
        assert_eq!(d.b.core.mode(), Mode::Estop);
        // The waiting set-point was dropped by the stop, and said so; no drive took it.
        assert!(s.log.iter().any(|l| l.contains("dropped by the quick stop")), "{:?}", s.log);
        assert!(d.taken.iter().all(|t| !t.contains(&d.counts(0.7))));
    }
}

#[test]
fn a_set_point_while_standing_still_is_always_taken_even_after_missed_feedback() {
    let mut d = Drives402::new(bench());
    d.sync();
    for k in 0..20 {
        let mm = 0.1 * f64::from(k % 5);
        d.request(Request::Setpoint(vec![mm; 4])).unwrap();
        // TPDOs lost at every phase of the handshake (dropped frames), by turns.
        for p in 0..5 {
            if (k + p) % 3 == 0 {
                d.sync_losing(&[k as usize % 4, (k as usize + 1) % 4]);
            } else {
                d.sync();
            }
        }
        for _ in 0..3 {
            d.sync();
        }
        assert!(d.taken.iter().all(|t| t.last() == Some(&d.counts(mm))), "set-point {k}: {:?}", d.taken);
    }
}

#[test]
fn every_mode_transition() {
    let mut b = bench();
    assert_eq!(b.core.mode(), Mode::Manual);
    assert_eq!(b.request(Request::Mode(Mode::FlightCase)), Ok(Admitted::Done));
    assert_eq!(b.core.mode(), Mode::FlightCase);
    assert_eq!(b.request(Request::Mode(Mode::Manual)), Ok(Admitted::Done));
    // Homing: a job; the mode is homing until it ends, then manual (success or not).
    assert_eq!(b.request(Request::Mode(Mode::Homing)), Ok(Admitted::Started));
    assert_eq!(b.core.mode(), Mode::Homing);
    assert!(b.actions().contains(&Action::Start(Job::Homing(vec![n(1), n(2), n(3), n(4)]))));
    assert_eq!(b.core.handle_job_done(Ok(()), b.t), Ok(()));
    assert_eq!(b.core.mode(), Mode::Manual);
    b.request(Request::Mode(Mode::Homing)).unwrap();
    let failure = homing_failed(2);
    let e = b.core.handle_job_done(Err(failure.clone()), b.t);
    assert_eq!(e, Err(Refusal::Failed { job: "homing", failure }));
    assert_eq!(
        e.unwrap_err().to_string(),
        "homing failed: node 2: homing error (statusword 0x3437)",
        "said once, at the edge"
    );
    assert_eq!(b.core.mode(), Mode::Manual);
    // E-stop, then reset (a job) back to manual.
    b.request(Request::Mode(Mode::FlightCase)).unwrap();
    assert_eq!(b.request(Request::Estop), Ok(Admitted::Done));
    assert_eq!(b.core.mode(), Mode::Estop);
    assert_eq!(b.request(Request::Reset), Ok(Admitted::Started));
    assert_eq!(b.core.handle_job_done(Ok(()), b.t), Ok(()));
    assert_eq!(b.core.mode(), Mode::Manual);
}

#[test]
fn every_refusal_variant() {
    let mut b = bench();
    let e = b.request(Request::Setpoint(vec![3.5, 0.0, 0.0, 0.0])).unwrap_err();
    assert!(matches!(e, Refusal::Setpoint(setpoints::SetpointError::Travel { .. })), "{e}");
    let e = b.request(Request::Setpoint(vec![0.0; 3])).unwrap_err();
    assert!(matches!(e, Refusal::Setpoint(setpoints::SetpointError::Count { given: 3, drives: 4, .. })), "{e}");
    assert_eq!(
        b.request(Request::FlightCase(19)),
        Err(Refusal::WrongMode { what: "flight cases", needed: Mode::FlightCase, actual: Mode::Manual })
    );
    assert_eq!(b.request(Request::Mode(Mode::Estop)), Err(Refusal::EstopIsNotAMode));
    b.request(Request::Mode(Mode::FlightCase)).unwrap();
    assert!(matches!(b.request(Request::FlightCase(999)), Err(Refusal::UnknownFlightCase { id: 999, .. })));
    assert_eq!(
        b.request(Request::Setpoint(vec![0.0; 4])),
        Err(Refusal::WrongMode { what: "setpoints", needed: Mode::Manual, actual: Mode::FlightCase })
    );
    b.request(Request::Mode(Mode::Manual)).unwrap();
    b.request(Request::Mode(Mode::Homing)).unwrap();
    assert_eq!(b.request(Request::Setpoint(vec![0.0; 4])), Err(Refusal::Busy { running: "homing" }));
    assert_eq!(b.request(Request::Reset), Err(Refusal::Busy { running: "homing" }));
    b.core.handle_job_done(Ok(()), b.t).unwrap();
    b.request(Request::Estop).unwrap();
    assert_eq!(b.request(Request::Setpoint(vec![0.0; 4])), Err(Refusal::InEstop));
    assert_eq!(b.request(Request::Mode(Mode::Manual)), Err(Refusal::InEstop));
    // A job that ends after an E-stop cancelled it has nobody to answer.
    assert_eq!(b.core.handle_job_done(Ok(()), b.t), Err(Refusal::Cancelled { what: "the procedure" }));
}

#[test]
fn estop_from_every_mode_stops_every_drive_and_a_running_job() {
    for setup in [None, Some(Mode::FlightCase), Some(Mode::Homing), Some(Mode::Estop)] {
        let mut b = bench();
        match setup {
            Some(Mode::Estop) => {
                b.request(Request::Estop).unwrap();
            }
            Some(m) => {
                b.request(Request::Mode(m)).unwrap();
            }
            None => {}
        }
        b.actions();
        assert_eq!(b.request(Request::Estop), Ok(Admitted::Done));
        assert_eq!(b.core.mode(), Mode::Estop);
        let actions = b.actions();
        let frames: Vec<&Frame> =
            actions.iter().filter_map(|a| if let Action::Send(f) = a { Some(f) } else { None }).flatten().collect();
        let stops = frames.iter().filter(|f| (0x201..=0x204).contains(&f.raw_id()) && controlword(f) == 0x000B);
        assert_eq!(stops.count(), 4, "{setup:?}: a quick stop for each drive");
        assert_eq!(frames.last().map(|f| f.raw_id()), Some(0x080), "then SYNC");
        assert_eq!(actions.contains(&Action::Cancel), setup == Some(Mode::Homing), "{setup:?}");
    }
}

#[test]
fn estop_during_a_reset_keeps_the_rebooted_drive_marked_for_commissioning() {
    let mut b = bench();
    b.core.handle_event(MasterEvent::Heartbeat(HeartbeatEvent::BootUp(n(3))), b.t);
    assert_eq!(b.core.mode(), Mode::Estop, "a reboot is a fault: quick stop all");
    b.request(Request::Reset).unwrap();
    assert!(b.actions().contains(&Action::Start(Job::Reset {
        recommission: vec![n(3)],
        enable: vec![n(1), n(2), n(3), n(4)],
        stop_first: vec![n(1), n(2), n(3), n(4)]
    })));
    b.request(Request::Estop).unwrap();
    assert!(b.actions().contains(&Action::Cancel));
    b.request(Request::Reset).unwrap();
    assert!(b.actions().contains(&Action::Start(Job::Reset {
        recommission: vec![n(3)],
        enable: vec![n(1), n(2), n(3), n(4)],
        stop_first: vec![n(1), n(2), n(3), n(4)]
    })));
    // A failed re-commissioning keeps it marked too.
    let report = crate::daemon::commission_report::Report {
        drives: Vec::new(),
        gain_check: None,
        unchecked_gains_written: None,
    };
    let e = b.core.handle_job_done(Err(JobFailure::Commissioning(Box::new(report))), b.t).unwrap_err();
    assert!(e.to_string().starts_with("a reset failed: a drive was not commissioned:\n"), "{e}");
    b.request(Request::Reset).unwrap();
    assert!(
        b.actions()
            .iter()
            .any(|a| matches!(a, Action::Start(Job::Reset { recommission, .. }) if recommission == &vec![n(3)]))
    );
}

#[test]
fn fault_policy_by_reaction_and_only_the_first_fault_reacts() {
    let emcy = |node| MasterEvent::Emcy(Emcy { node: n(node), code: 0x8611, register: 0x21, manufacturer: [0; 5] });
    // quick_stop_all: every drive, and E-stop.
    let mut b = bench();
    b.core.handle_event(emcy(2), b.t);
    assert_eq!(b.core.mode(), Mode::Estop);
    assert_eq!(b.sent().iter().filter(|f| controlword(f) == 0x000B).count(), 4);
    assert!(b.core.status().drives[1].fault.as_deref().unwrap().contains("0x8611"));
    // The CiA 402 fault bit that follows is logged, not reacted to again.
    b.feedback(1, 0x0208, 0.0, 0.0);
    assert!(b.sent().is_empty());
    assert!(b.core.status().drives[1].fault.as_deref().unwrap().contains("0x8611"), "the first fault is the cause");
    // quick_stop_faulty: only that drive, no E-stop.
    let mut b = bench_with(|c| c.supervision.fault_reaction = FaultReaction::QuickStopFaulty);
    b.core.handle_event(emcy(2), b.t);
    assert_eq!(b.core.mode(), Mode::Manual);
    let frames = b.sent();
    assert_eq!(frames.iter().filter(|f| controlword(f) == 0x000B).map(|f| f.raw_id()).collect::<Vec<_>>(), vec![0x202]);
    // none: logged, nothing sent.
    let mut b = bench_with(|c| c.supervision.fault_reaction = FaultReaction::None);
    b.core.handle_event(
        MasterEvent::Heartbeat(HeartbeatEvent::Lost { node: n(4), silent: Duration::from_millis(300) }),
        b.t,
    );
    assert!(b.sent().is_empty());
    assert!(b.core.status().drives[3].fault.as_deref().unwrap().contains("heartbeat lost (silent for 300 ms)"));
    assert!(b.core.status().log.iter().any(|l| l.contains("node 4: heartbeat lost")));
}

#[test]
fn the_trim_moves_the_target_until_the_lvdt_reads_the_setpoint() {
    let mut b = bench();
    b.request(Request::Setpoint(vec![2.5; 4])).unwrap();
    b.actions();
    // Moving (set-point acknowledged), then arrived with the skin 0.073 mm short (the compliance).
    for i in 0..4 {
        b.feedback(i, ACKED, 1.0, 1.0);
        b.feedback(i, ENABLED_REACHED, 2.5, 2.427);
    }
    b.actions();
    b.advance(TICK);
    let s = b.core.status();
    let expected = 1.0 * (2.5 - 2.427) * TICK.as_secs_f64();
    assert!(s.drives.iter().all(|d| (d.trim_mm - expected).abs() < 1e-3), "{:?}", s.drives[0].trim_mm);
    // Only whole counts go out: 0.00365 mm is 15 counts, so a new set-point does.
    let frames = b.sent();
    assert_eq!(frames.len(), 4, "four RPDOs, no SYNC");
    assert!(frames[..4].iter().all(|f| i32::from_le_bytes(f.data()[2..6].try_into().unwrap()) > 10240));
    // A trim at its limit says so.
    let mut b = bench_with(|c| c.supervision.lvdt_trim_max_mm = 0.001);
    b.request(Request::Setpoint(vec![2.5; 4])).unwrap();
    for i in 0..4 {
        b.feedback(i, ACKED, 1.0, 1.0);
        b.feedback(i, ENABLED_REACHED, 2.5, 2.0);
    }
    b.advance(TICK);
    let s = b.core.status();
    assert!(s.drives.iter().all(|d| d.trim_at_limit && d.trim_mm == 0.001));
    assert!(s.log.iter().any(|l| l.contains("LVDT trim at its limit 0.001 mm")));
}

/// A 2-count trim move can be over between two TPDOs, and a TPDO can be lost: the trim
/// goes on from the set-point's acknowledge, not from a "moving" phase it may never see
/// (it used to stay frozen for good after one missed feedback).
#[test]
fn the_trim_resumes_when_the_moving_phase_was_never_seen() {
    let mut b = bench();
    b.request(Request::Setpoint(vec![2.5; 4])).unwrap();
    b.actions();
    for i in 0..4 {
        // The first TPDO after the SYNC that took it already shows it reached (and acknowledged).
        b.feedback(i, ENABLED_REACHED | sw::SET_POINT_ACKNOWLEDGE, 2.5, 2.427);
        b.feedback(i, ENABLED_REACHED, 2.5, 2.427);
    }
    b.actions();
    for round in 0..3 {
        b.advance(TICK);
        let frames = b.sent();
        assert_eq!(frames.len(), 4, "round {round}: a trimmed set-point for every drive");
        // The acknowledge of the trim's own set-point is lost; the next TPDOs show it,
        // the actuator at its trimmed target, the skin still short.
        b.advance(b.config.network.sync_period * 3);
        for i in 0..4 {
            let at = b.core.status().drives[i].target_mm.unwrap();
            b.feedback(i, ENABLED_REACHED | sw::SET_POINT_ACKNOWLEDGE, at, 2.427);
            b.feedback(i, ENABLED_REACHED, at, 2.427);
        }
        b.actions();
    }
    let s = b.core.status();
    // The LVDT reads 2.427 mm to its mV resolution.
    let lvdt = s.drives[0].lvdt_mm.unwrap();
    let expected = 3.0 * (2.5 - lvdt) * TICK.as_secs_f64();
    assert!(s.drives.iter().all(|d| (d.trim_mm - expected).abs() < 1e-9), "{} {expected}", s.drives[0].trim_mm);
}

#[test]
fn no_trim_before_the_drive_has_moved_nor_in_estop() {
    let mut b = bench();
    b.request(Request::Setpoint(vec![1.0; 4])).unwrap();
    b.advance(TICK);
    // "Target reached" from before the set-point (never seen moving): no trim.
    for i in 0..4 {
        b.feedback(i, ENABLED_REACHED, 0.0, 0.0);
    }
    b.advance(TICK);
    assert!(b.core.status().drives.iter().all(|d| d.trim_mm == 0.0));
    b.request(Request::Estop).unwrap();
    for i in 0..4 {
        b.feedback(i, ENABLED, 0.5, 0.5);
        b.feedback(i, ENABLED_REACHED, 0.9, 0.9);
    }
    b.actions();
    b.advance(TICK);
    assert!(b.sent().is_empty(), "E-stop forgets the setpoints: nothing to trim");
}

#[test]
fn feedback_is_recorded_and_shown_and_a_flight_case_names_itself() {
    let mut b = bench();
    b.feedback(0, ENABLED_REACHED, 0.25, 0.2);
    let actions = b.actions();
    assert!(matches!(&actions[..], [Action::RecordFeedback { feedback, .. }] if feedback.node == n(1)));
    let s = b.core.status();
    assert_eq!(s.drives[0].position_mm, Some(0.25));
    assert_eq!(s.drives[0].state, Some(State::OperationEnabled));
    b.request(Request::Mode(Mode::FlightCase)).unwrap();
    b.request(Request::FlightCase(19)).unwrap();
    let s = b.core.status();
    assert_eq!(s.flight_case, Some(19));
    assert!(s.log.iter().any(|l| l.contains("s] flight case 19: Ma 0.15")), "{:?}", s.log);
    let recorded = b.actions().into_iter().find_map(|a| match a {
        Action::RecordSetpoint { mode, desired, .. } => Some((mode, desired)),
        _ => None,
    });
    assert_eq!(recorded.map(|r| r.0), Some(Mode::FlightCase));
}

#[test]
fn the_next_timeout_is_the_feedback_watch_or_the_tick() {
    let mut b = bench();
    let sync = b.config.network.sync_period;
    assert_eq!(b.core.poll_timeout(), b.t + sync, "the watch checks once per SYNC period");
    b.core.supervision_started(b.t + Duration::from_millis(3));
    assert_eq!(b.core.poll_timeout(), b.t + Duration::from_millis(3) + sync, "counted from the start");
    b.advance(Duration::from_millis(200));
    assert!(b.core.poll_timeout() > b.t);
    assert!(b.core.poll_timeout() <= b.t + sync);
}

#[test]
fn shutdown_stops_then_disables() {
    let mut b = bench();
    b.core.begin_shutdown();
    assert!(b.sent().iter().filter(|f| f.raw_id() != 0x080).all(|f| controlword(f) == 0x000B));
    b.core.finish_shutdown();
    let frames = b.sent();
    assert!(frames.iter().filter(|f| f.raw_id() != 0x080).all(|f| controlword(f) == 0x0000));
    assert_eq!(frames.len(), 5);
}

fn host_bench() -> Bench {
    bench_with(|c| c.control.strategy = crate::config::Strategy::HostCascade)
}

/// The velocity (rpm) in an RPDO1 frame of the host's loop (bytes 2..6).
fn rpm(f: &Frame) -> i32 {
    i32::from_le_bytes(f.data()[2..6].try_into().unwrap())
}

#[test]
fn host_cascade_closes_k_pp_on_the_lvdt_at_every_feedback() {
    let mut b = host_bench();
    // No setpoint yet: feedback sends nothing.
    b.feedback(0, ENABLED, 0.0, 0.0);
    assert!(b.sent().is_empty());
    b.request(Request::Setpoint(vec![1.0, 0.5, 1.0, 0.5])).unwrap();
    assert!(b.sent().is_empty(), "no RPDO at the request: the loop answers the next feedback");
    // Drive 1: the skin 0.5 mm short: 2 1/s x 0.5 mm = 1 mm/s = 120 rpm at 0.5 mm/rev.
    b.feedback(0, ENABLED, 0.6, 0.5);
    let frames = b.sent();
    assert_eq!(frames.len(), 1);
    assert_eq!((frames[0].raw_id(), controlword(&frames[0]), rpm(&frames[0])), (0x201, 0x000F, 120));
    // Drive 2 past its target: negative; the LVDT, not the encoder, is what counts.
    b.feedback(1, ENABLED, 0.0, 0.6);
    let frames = b.sent();
    assert_eq!((frames[0].raw_id(), rpm(&frames[0])), (0x202, -24));
    // Not limited to the profile velocity: 2 x 3 mm = 6 mm/s = 720 rpm (the motor's
    // 20000 rpm is the limit).
    b.feedback(2, ENABLED, -2.0, -2.0);
    assert_eq!(rpm(&b.sent()[0]), 720);
}

#[test]
fn host_cascade_on_the_encoder() {
    let mut b = bench_with(|c| {
        c.control.strategy = crate::config::Strategy::HostCascade;
        c.control.feedback = crate::config::FeedbackSource::Encoder;
    });
    b.request(Request::Setpoint(vec![1.0; 4])).unwrap();
    b.feedback(0, ENABLED, 0.75, 0.0);
    assert_eq!(rpm(&b.sent()[0]), 60, "2 x 0.25 mm = 0.5 mm/s = 60 rpm");
}

#[test]
fn host_cascade_holds_a_drive_whose_feedback_stops_then_quick_stops_after_the_limit() {
    let mut b = bench_with(|c| {
        c.control.strategy = crate::config::Strategy::HostCascade;
        c.control.host_feedback_timeout = Duration::from_millis(30);
    });
    b.request(Request::Setpoint(vec![1.0; 4])).unwrap();
    // Every drive reports each period, but drive 3 goes silent after the first.
    for k in 0..6 {
        b.sync_period(k, 2, ENABLED, 0.5);
        let frames = b.sent();
        let holds: Vec<&Frame> = frames.iter().filter(|f| f.raw_id() == 0x203).collect();
        match k {
            0 => assert_eq!(holds.len(), 1, "its feedback came: a velocity"),
            // One period behind is within the TPDO's latency (1.5 periods): no verdict yet.
            1 => assert!(holds.is_empty()),
            2 => {
                assert_eq!(holds.len(), 1, "period {k}: held");
                assert_eq!(rpm(holds[0]), 0, "a hold is velocity 0");
                assert_eq!(b.core.mode(), Mode::Manual);
            }
            3 => {
                // 30 ms without feedback (control.host_feedback_timeout_ms): a fault, quick stop all.
                assert_eq!(b.core.mode(), Mode::Estop);
                assert!(holds.iter().any(|f| controlword(f) == 0x000B), "quick stop");
                let fault = b.core.status().drives[2].fault.clone().unwrap();
                assert!(
                    fault.contains(
                        "feedback lost: no feedback TPDO for 30 ms (budget 30 ms, control.host_feedback_timeout_ms)"
                    ),
                    "{fault}"
                );
            }
            _ => assert!(holds.is_empty(), "after the E-stop nothing more is sent"),
        }
    }
    assert!(b.core.status().log.iter().any(|l| l.contains("node(s) 3: feedback TPDO late (up to 20 ms): holding")));
}

#[test]
fn host_cascade_estop_and_shutdown_carry_velocity_zero() {
    let mut b = host_bench();
    b.request(Request::Setpoint(vec![1.0; 4])).unwrap();
    b.request(Request::Estop).unwrap();
    let frames = b.sent();
    let stops: Vec<&Frame> = frames.iter().filter(|f| f.raw_id() != 0x080).collect();
    assert_eq!(stops.len(), 4);
    assert!(stops.iter().all(|f| controlword(f) == 0x000B && rpm(f) == 0));
    // After the E-stop the loop is off: feedback sends nothing.
    b.feedback(0, ENABLED, 0.0, 0.0);
    assert!(b.sent().is_empty());
    b.core.finish_shutdown();
    assert!(b.sent().iter().filter(|f| f.raw_id() != 0x080).all(|f| controlword(f) == 0 && rpm(f) == 0));
}

#[test]
fn a_boot_up_of_a_node_that_is_not_a_drive_is_logged_not_queued_for_commissioning() {
    let mut b = bench();
    b.core.handle_event(MasterEvent::Heartbeat(HeartbeatEvent::BootUp(n(9))), b.t);
    assert_eq!(b.core.mode(), Mode::Manual, "not a fault of ours");
    assert!(b.core.status().log.iter().any(|l| l.contains("node 9 (not a configured drive) booted")));
    b.request(Request::Estop).unwrap();
    b.request(Request::Reset).unwrap();
    let started = b.actions().into_iter().find_map(|a| if let Action::Start(j) = a { Some(j) } else { None });
    // No drive was seen stopping: the reset delivers every stop before it enables.
    assert_eq!(
        started,
        Some(Job::Reset {
            recommission: vec![],
            enable: vec![n(1), n(2), n(3), n(4)],
            stop_first: vec![n(1), n(2), n(3), n(4)]
        })
    );
}

#[test]
fn drive_position_late_feedback_is_stale_first_and_a_fault_only_after_the_drives_own_budget() {
    // The drives watch the master's heartbeat for 100 ms x 3: that is their budget, and ours.
    let mut b = bench_with(|c| c.network.master_heartbeat = Some(Duration::from_millis(100)));
    assert_eq!(b.core.feedback_budget(), Duration::from_millis(300));
    b.sync_period(0, 1, ENABLED_REACHED, 0.0);
    // A 200 ms host stall: the check comes late, sees drive 2 (and every other) late, and
    // does not fault: the drives close their own loops.
    b.t += Duration::from_millis(200);
    b.core.handle_timeout(b.t);
    assert_eq!(b.core.mode(), Mode::Manual);
    let s = b.core.status();
    assert!(s.drives.iter().all(|d| d.fault.is_none()));
    assert!((s.drives[1].feedback_age_s.unwrap() - 0.2).abs() < 1e-9, "the age of the values is shown");
    assert!(
        s.log.iter().any(|l| l.contains("node(s) 1,2,3,4: feedback TPDO late (up to 200 ms): values stale")),
        "{:?}",
        s.log
    );
    // The others come back; drive 2 stays silent past the budget: a fault.
    for k in 1..11 {
        b.sync_period(k, 1, ENABLED_REACHED, 0.0);
    }
    assert_eq!(b.core.mode(), Mode::Estop);
    let fault = b.core.status().drives[1].fault.clone().unwrap();
    assert!(fault.contains("feedback lost: no feedback TPDO for 300 ms (budget 300 ms"), "{fault}");
    assert!(b.core.status().drives.iter().enumerate().all(|(i, d)| i == 1 || d.fault.is_none()));
}

#[test]
fn a_drive_leaving_nmt_operational_or_operation_enabled_unasked_is_a_fault() {
    let state = |node, state| MasterEvent::Heartbeat(HeartbeatEvent::State { node: n(node), state });
    // Before it was seen operational (the start), a pre-operational report is no fault.
    let mut b = bench();
    b.core.handle_event(state(3, NmtState::PreOperational), b.t);
    assert_eq!(b.core.mode(), Mode::Manual);
    b.core.handle_event(state(3, NmtState::Operational), b.t);
    // Another NMT master sends it to pre-operational (000#8003): a fault, quick stop all.
    b.core.handle_event(state(3, NmtState::PreOperational), b.t);
    assert_eq!(b.core.mode(), Mode::Estop);
    let fault = b.core.status().drives[2].fault.clone().unwrap();
    assert!(fault.contains("left NMT operational without morphd asking (now pre-operational)"), "{fault}");
    // Operation enabled, then switch on disabled with no fault bit: a fault too.
    let mut b = bench();
    b.feedback(0, ENABLED, 0.0, 0.0);
    b.feedback(0, 0x0240, 0.0, 0.0);
    assert_eq!(b.core.mode(), Mode::Estop);
    let fault = b.core.status().drives[0].fault.clone().unwrap();
    assert!(fault.contains("left operation enabled without a fault (now switch on disabled"), "{fault}");
    // ... but not while a job (homing, a reset) changes the states itself, nor in E-stop.
    let mut b = bench();
    b.feedback(0, ENABLED, 0.0, 0.0);
    b.request(Request::Mode(Mode::Homing)).unwrap();
    b.feedback(0, 0x0240, 0.0, 0.0);
    b.core.handle_event(state(1, NmtState::PreOperational), b.t);
    assert!(b.core.status().drives[0].fault.is_none());
}

#[test]
fn estop_reaches_a_drive_outside_operational_by_sdo_and_says_which_did_not_confirm() {
    let mut b = bench();
    let state = |node, state| MasterEvent::Heartbeat(HeartbeatEvent::State { node: n(node), state });
    for k in 1..=4 {
        b.core.handle_event(state(k, NmtState::Operational), b.t);
        b.feedback(usize::from(k) - 1, ENABLED, 0.0, 0.0);
    }
    // Drive 4 reports pre-operational (a fault in itself); drive 2 will not show stopping.
    b.core.handle_event(state(4, NmtState::PreOperational), b.t);
    let actions = b.actions();
    assert!(actions.contains(&Action::QuickStopBySdo(vec![n(4)])), "at once for the one outside operational");
    for i in [0, 2] {
        b.feedback(i, 0x0217, 0.0, 0.0); // quick stop active
    }
    b.feedback(1, ENABLED, 0.0, 0.0);
    assert!(b.core.status().drives[1].stop_unconfirmed);
    b.advance(b.config.network.sync_period);
    assert!(b.actions().contains(&Action::QuickStopBySdo(vec![n(2)])), "a SYNC period later for the one not stopping");
    assert!(b.core.status().log.iter().any(|l| l.contains("node(s) 2 not seen stopping: quick stop by SDO")));
    b.core.handle_sdo_stop(n(2), Ok(0x0237));
    assert!(b.core.status().log.iter().any(|l| l.contains("node 2 did not confirm the quick stop")));
    assert!(b.core.status().drives[1].stop_unconfirmed, "still shown");
    b.core.handle_sdo_stop(n(4), Ok(0x0240));
    let s = b.core.status();
    assert!(!s.drives[3].stop_unconfirmed && !s.drives[0].stop_unconfirmed, "{:?}", s.drives);
}

#[test]
fn a_rebooted_drive_is_not_moved_before_it_is_homed() {
    let mut b = bench();
    b.core.handle_event(MasterEvent::Heartbeat(HeartbeatEvent::BootUp(n(3))), b.t);
    let fault = b.core.status().drives[2].fault.clone().unwrap();
    assert!(fault.contains("must be homed before it moves"), "{fault}");
    b.request(Request::Reset).unwrap();
    b.actions();
    b.core.handle_job_done(Ok(()), b.t).unwrap();
    assert_eq!(b.core.mode(), Mode::Manual);
    // Re-commissioned and enabled, but its encoder zero is where it stood at power-on.
    let e = b.request(Request::Setpoint(vec![0.3; 4])).unwrap_err();
    assert_eq!(e, Refusal::NotReferenced { nodes: "3".into() });
    assert!(e.to_string().contains("home them (mode homing"), "{e}");
    assert!(b.sent().is_empty(), "nothing reaches the drives");
    b.request(Request::Mode(Mode::FlightCase)).unwrap();
    assert!(matches!(b.request(Request::FlightCase(19)), Err(Refusal::NotReferenced { .. })));
    // A failed homing leaves it unreferenced; a homing that succeeds clears it.
    b.request(Request::Mode(Mode::Homing)).unwrap();
    b.actions();
    assert!(b.core.handle_job_done(Err(homing_failed(3)), b.t).is_err());
    assert!(matches!(b.request(Request::Setpoint(vec![0.3; 4])), Err(Refusal::NotReferenced { .. })));
    b.request(Request::Mode(Mode::Homing)).unwrap();
    b.actions();
    b.core.handle_job_done(Ok(()), b.t).unwrap();
    assert_eq!(b.request(Request::Setpoint(vec![0.3; 4])), Ok(Admitted::Done));
}

#[test]
fn a_bus_down_faults_every_drive_sends_nothing_and_the_return_stops_and_recommissions_all() {
    use crate::canopen::master::LinkEvent;
    let mut b = bench();
    for i in 0..b.drives() {
        b.feedback(i, ENABLED, 0.1, 0.1);
    }
    assert_eq!(b.request(Request::Setpoint(vec![0.5; 4])), Ok(Admitted::Done));
    b.actions();
    let down = LinkEvent::Down { bus: "can0".into(), reason: "Network is down (os error 100)".into() };
    b.core.handle_event(MasterEvent::Link(down), b.t);
    let actions = b.actions();
    assert!(
        actions.iter().all(|a| !matches!(a, Action::Send(_) | Action::QuickStopBySdo(_))),
        "nothing can be sent on a bus that is down: {actions:?}"
    );
    let s = b.core.status();
    assert_eq!((s.mode, s.bus.up, s.bus.outages), (Mode::Estop, false, 1));
    assert!(s.drives.iter().all(|d| d.fault.as_deref() == Some("bus can0 down: Network is down (os error 100)")));
    assert!(s.drives.iter().all(|d| d.position_mm.is_none() && d.stop_unconfirmed));
    assert!(matches!(b.request(Request::Mode(Mode::Manual)), Err(Refusal::BusDown { .. })));
    assert!(matches!(b.request(Request::Estop), Err(Refusal::EstopNotSent { .. })));
    // The feedback watch does not pile up faults while the bus is down.
    b.advance(Duration::from_secs(2));
    assert!(b.sent().is_empty());

    b.core.handle_event(MasterEvent::Link(LinkEvent::Up { bus: "can0".into(), outage: Duration::from_secs(2) }), b.t);
    let actions = b.actions();
    let all = vec![n(1), n(2), n(3), n(4)];
    let stop: Vec<&Frame> =
        actions.iter().filter_map(|a| if let Action::Send(f) = a { Some(f) } else { None }).flatten().collect();
    assert_eq!(stop.len(), 5, "an RPDO per drive and a SYNC: {actions:?}");
    assert!(stop[..4].iter().all(|f| controlword(f) & 0x0004 == 0), "quick stop (bit 2 low)");
    assert!(actions.contains(&Action::QuickStopBySdo(all.clone())), "their NMT state is unknown: by SDO too");
    assert!(actions.contains(&Action::Start(Job::Recommission(all.clone()))));
    assert_eq!(b.core.status().mode, Mode::Estop);
    assert_eq!(b.core.handle_job_done(Ok(()), b.t), Ok(()));
    assert_eq!(b.request(Request::Reset), Ok(Admitted::Started));
    assert_eq!(
        b.actions(),
        vec![Action::Start(Job::Reset { recommission: vec![], enable: all.clone(), stop_first: all })],
        "the stops of the bus's return not seen to land: the reset delivers them first"
    );
    assert_eq!(b.core.handle_job_done(Ok(()), b.t), Ok(()));
    assert!(matches!(b.request(Request::Setpoint(vec![0.1; 4])), Err(Refusal::NotReferenced { .. })));
}

#[test]
fn kernel_drops_reach_the_status_and_the_recording_counts_say_incomplete() {
    use crate::canopen::master::LinkEvent;
    let mut b = bench();
    b.core.handle_event(MasterEvent::Link(LinkEvent::KernelDrops { bus: "can0".into(), total: 17 }), b.t);
    let s = b.core.status();
    assert_eq!((s.bus.kernel_drops, s.bus.up), (17, true), "drops are not a link failure");
    assert!(s.log.iter().any(|l| l.contains("dropped received frames (17 so far)")));
    let counts = Counts { frames_received: 10, frames_written: 10, kernel_drops: 17, ..Counts::default() };
    assert!(!counts.complete());
    assert!(Counts { kernel_drops: 0, ..counts }.complete());
}

#[test]
fn setpoints_faster_than_the_bus_budget_are_refused_with_the_reason_and_send_nothing() {
    let mut b = bench();
    let interval = budget::setpoint_interval(&b.config);
    assert_eq!(interval, b.config.network.sync_period, "the builtin rig: one per SYNC period");
    assert_eq!(b.request(Request::Setpoint(vec![0.5; 4])), Ok(Admitted::Done));
    b.sent();
    b.t += interval / 2;
    let e = b.request(Request::Setpoint(vec![0.6; 4])).unwrap_err();
    assert!(matches!(e, Refusal::TooFast { .. }), "{e:?}");
    assert!(e.to_string().contains("this one was not sent"), "{e}");
    assert!(b.sent().is_empty());
    assert_eq!(b.core.status().drives[0].setpoint_mm, Some(0.5), "the refused one changed nothing");
    // A refused setpoint does not use the budget: at the interval the next is taken.
    b.t += interval / 2;
    assert_eq!(b.request(Request::Setpoint(vec![0.6; 4])), Ok(Admitted::Done));
    // 2,000 requests in one second: at most one per interval is taken.
    let mut taken = 0;
    for _ in 0..2000 {
        b.t += Duration::from_micros(500);
        if b.request(Request::Setpoint(vec![0.5; 4])).is_ok() {
            taken += 1;
        }
    }
    let per_s = 1.0 / interval.as_secs_f64();
    assert!(f64::from(taken) <= per_s + 1.0, "{taken} taken in 1 s, at most {per_s}");
}

#[test]
fn after_homing_the_status_shows_what_stands_no_stale_setpoint() {
    let mut b = bench();
    assert_eq!(b.request(Request::Setpoint(vec![0.5; 4])), Ok(Admitted::Done));
    assert_eq!(b.core.status().drives[0].setpoint_mm, Some(0.5));
    b.t += Duration::from_secs(1);
    assert_eq!(b.request(Request::Mode(Mode::Homing)), Ok(Admitted::Started));
    assert_eq!(b.core.handle_job_done(Ok(()), b.t), Ok(()));
    let s = b.core.status();
    assert!(s.drives.iter().all(|d| d.setpoint_mm.is_none() && d.target_mm == Some(0.0) && d.trim_mm == 0.0));
    assert!(s.log.iter().any(|l| l.contains("homing done")));
}

/// Another master enables a drive during an E-stop: once its own stop was confirmed, a
/// drive seen powered again is a fault with that cause and gets a quick stop again.
#[test]
fn a_drive_enabled_by_someone_else_during_an_estop_is_stopped_again_and_reported() {
    let mut b = bench();
    for i in 0..4 {
        b.feedback(i, ENABLED, 0.5, 0.5);
    }
    b.request(Request::Estop).unwrap();
    b.actions();
    // The TPDO sampled before the quick stop applied still shows it enabled: expected.
    b.feedback(2, ENABLED, 0.5, 0.5);
    assert!(b.sent().is_empty(), "our own stop is still under way");
    for i in 0..4 {
        b.feedback(i, 0x0240, 0.5, 0.5); // switch on disabled: stopped
    }
    b.actions();
    // Now node 3 shows operation enabled: nobody here asked.
    b.feedback(2, ENABLED, 0.6, 0.6);
    let frames = b.sent();
    assert!(frames.iter().any(|f| f.raw_id() == 0x203 && controlword(f) == 0x000B), "a quick stop again: {frames:?}");
    // Its first fault: the configured reaction (quick stop all) stops every drive again.
    assert!(frames.iter().all(|f| f.raw_id() == 0x080 || controlword(f) == 0x000B), "only stops: {frames:?}");
    let s = b.core.status();
    assert!(
        s.log.iter().any(|l| l.contains("node 3: operation enabled during a stop without morphd's command")),
        "{:?}",
        s.log
    );
    // No RPDO that powers a drive leaves the core while the E-stop stands.
    b.feedback(2, ENABLED, 0.7, 0.7);
    assert!(b.sent().iter().all(|f| !crate::cia402::Command::powers(controlword(f))));
}

/// A foreign set-point (an SDO or a spoofed RPDO) moves a drive: standing at "target
/// reached" away from morphd's target is a fault; so are neighbours measured further
/// apart than the skin allows, although no setpoint asked for it.
#[test]
fn a_drive_standing_away_from_its_target_or_stretching_the_skin_is_a_fault() {
    let mut d = Drives402::new(bench());
    d.sync();
    d.request(Request::Setpoint(vec![0.5; 4])).unwrap();
    for _ in 0..4 {
        d.sync();
    }
    assert_eq!(d.b.core.mode(), Mode::Manual);
    // Node 2 now reports standing at 2.0 mm (someone else's set-point).
    d.b.feedback(1, ENABLED_REACHED, 2.0, 2.0);
    let s = d.b.core.status();
    let fault = s.drives[1].fault.clone().unwrap_or_default();
    assert!(fault.contains("stands at 2.0000 mm, not at its target 0.5000 mm"), "{fault}");
    assert_eq!(d.b.core.mode(), Mode::Estop, "the configured reaction");

    let mut b = bench();
    b.feedback(0, ENABLED, 0.0, 0.0);
    b.feedback(1, ENABLED, 4.2, 4.2);
    let s = b.core.status();
    let fault = s.drives[1].fault.clone().unwrap_or_default();
    assert!(fault.contains("act1 and act2 stand 4.200 mm apart, more than the 4 mm the skin allows"), "{fault}");
}

/// A drive another master put in NMT Stopped serves no SDO: the E-stop brings it to
/// pre-operational first, then stops it by SDO; the reset clears what was unconfirmed.
#[test]
fn an_estop_reaches_a_drive_in_nmt_stopped_through_pre_operational() {
    let mut b = bench_with(|c| c.supervision.fault_reaction = FaultReaction::None);
    let state = |node, state| MasterEvent::Heartbeat(HeartbeatEvent::State { node: n(node), state });
    for k in 1..=4 {
        b.core.handle_event(state(k, NmtState::Operational), b.t);
        b.feedback(usize::from(k) - 1, ENABLED, 0.0, 0.0);
    }
    b.core.handle_event(state(3, NmtState::Stopped), b.t);
    b.actions();
    b.request(Request::Estop).unwrap();
    let actions = b.actions();
    let nmt = actions.iter().position(|a| *a == Action::Nmt(crate::canopen::nmt::NmtCommand::PreOperational, n(3)));
    let sdo = actions.iter().position(|a| *a == Action::QuickStopBySdo(vec![n(3)]));
    assert!(matches!((nmt, sdo), (Some(a), Some(b)) if a < b), "pre-operational, then the SDO stop: {actions:?}");
    assert!(b.core.status().drives[2].stop_unconfirmed);
    b.request(Request::Reset).unwrap();
    b.actions();
    b.core.handle_job_done(Ok(()), b.t).unwrap();
    assert!(b.core.status().drives.iter().all(|d| !d.stop_unconfirmed), "the reset enabled them: nothing unconfirmed");
}

/// The events of the queue (`Action::RecordEvent`), in order; other actions dropped.
fn events(b: &mut Bench) -> Vec<crate::daemon::events::Event> {
    std::iter::from_fn(|| b.core.poll_action())
        .filter_map(|a| if let Action::RecordEvent(e) = a { Some(e) } else { None })
        .collect()
}

#[test]
fn an_emcy_storm_is_one_fault_and_a_count_once_a_second() {
    use crate::daemon::events::{Kind, Severity};
    let emcy = MasterEvent::Emcy(Emcy { node: n(2), code: 0x8611, register: 0x21, manufacturer: [0; 5] });
    let mut b = bench_with(|c| c.supervision.fault_reaction = FaultReaction::QuickStopFaulty);
    events(&mut b);
    for _ in 0..200 {
        b.t += Duration::from_millis(2);
        b.core.handle_event(emcy.clone(), b.t);
    }
    let e = events(&mut b);
    let faults: Vec<_> = e.iter().filter(|e| e.kind == Kind::Fault).collect();
    assert_eq!(faults.len(), 1, "200 EMCYs in 0.4 s: the fault once, no repeat line yet: {e:#?}");
    assert_eq!((faults[0].severity, faults[0].code, faults[0].nodes.clone()), (Severity::Error, Some(0x8611), vec![2]));
    assert_eq!(b.core.status().counters.emcy, 200, "every one counted");
    // A second after the first: the repeats told in one line, then nothing until more come.
    b.advance(Duration::from_millis(700));
    // (No feedback in this bench: the late-feedback lines are not what is counted here.)
    let e: Vec<_> = events(&mut b).into_iter().filter(|e| e.kind == Kind::Fault).collect();
    assert_eq!(e.len(), 1, "{e:#?}");
    assert!(e[0].message.contains("EMCY 0x8611 repeated 199 more time(s): 200 since"), "{}", e[0].message);
    assert_eq!(e[0].severity, Severity::Warn);
    b.advance(Duration::from_secs(5));
    assert!(events(&mut b).iter().all(|e| e.code != Some(0x8611)), "nothing more to tell");
}

#[test]
fn an_estop_is_one_warn_line_naming_every_drive_and_who_sent_it_and_a_refusal_is_an_event() {
    use crate::daemon::events::{Kind, Severity};
    let mut b = bench();
    events(&mut b);
    b.core.handle_request_from(Request::Estop, Some("10.0.0.7:51234, LabVIEW".into()), b.t).unwrap();
    let e = events(&mut b);
    assert_eq!(e.len(), 1, "one line for the E-stop and its quick stop: {e:#?}");
    assert_eq!((e[0].kind, e[0].severity, e[0].nodes.clone()), (Kind::Estop, Severity::Warn, vec![1, 2, 3, 4]));
    assert_eq!(e[0].source.as_deref(), Some("10.0.0.7:51234, LabVIEW"));
    // A fault during the E-stop stops again, said at INFO (not a second E-stop line).
    b.core.handle_event(MasterEvent::Emcy(Emcy { node: n(3), code: 0x8611, register: 0, manufacturer: [0; 5] }), b.t);
    let e = events(&mut b);
    assert!(e.iter().all(|e| e.kind != Kind::Estop), "{e:#?}");
    assert!(e.iter().any(|e| e.kind == Kind::Fault && e.severity == Severity::Error && e.nodes == vec![3]), "{e:#?}");
    assert_eq!(b.request(Request::Setpoint(vec![0.1; 4])), Err(Refusal::InEstop));
    let e = events(&mut b);
    assert_eq!((e[0].kind, e[0].severity), (Kind::Refusal, Severity::Info), "{e:#?}");
    assert!(e[0].message.starts_with("set-point [0.1, 0.1, 0.1, 0.1] mm refused: in E-stop"), "{}", e[0].message);
}

/// A reset never overtakes a stop (world seed 199): drives not yet seen stopping when a
/// reset is accepted get their stop from the reset, first; the core sends them no more.
#[test]
fn a_reset_right_after_an_estop_delivers_the_stops_not_yet_seen_first() {
    let mut b = bench_with(|c| c.supervision.fault_reaction = FaultReaction::None);
    let state = |node, state| MasterEvent::Heartbeat(HeartbeatEvent::State { node: n(node), state });
    for k in 1..=4 {
        b.core.handle_event(state(k, NmtState::Operational), b.t);
        b.feedback(usize::from(k) - 1, ENABLED, 0.0, 0.0);
    }
    b.actions();
    b.request(Request::Estop).unwrap();
    b.actions();
    // Drives 1-3 are seen stopping (quick stop active); node 4 says nothing.
    for i in 0..3 {
        b.feedback(i, 0x0217, 0.0, 0.0);
    }
    b.request(Request::Reset).unwrap();
    let started = b.actions().into_iter().find_map(|a| if let Action::Start(j) = a { Some(j) } else { None });
    assert_eq!(
        started,
        Some(Job::Reset { recommission: vec![], enable: vec![n(1), n(2), n(3), n(4)], stop_first: vec![n(4)] })
    );
    // A SYNC period later the core's own SDO fallback does not fire: the reset owns it.
    b.t += Duration::from_millis(50);
    b.feedback(0, 0x0217, 0.0, 0.0);
    assert!(!b.actions().iter().any(|a| matches!(a, Action::QuickStopBySdo(_))));
}

/// A host that stalls every 200 ms for 30 s (feedback late 150 times on every drive):
/// the first stall is told at once, the rest in one sum per 10 s with the count, the
/// drives and the worst lateness; the counter has every one; a fault after it (a drive
/// silent past its budget, while the sum of its first lateness is held) is told at once.
#[test]
fn late_feedback_of_a_busy_host_is_told_once_then_in_sums_and_a_fault_is_never_held() {
    use crate::daemon::events::{Kind, Severity};
    let mut b = bench_with(|c| c.network.master_heartbeat = Some(Duration::from_millis(100)));
    let period = b.config.network.sync_period;
    b.sync_period(0, 9, ENABLED_REACHED, 0.0);
    events(&mut b);
    let mut log = Vec::new();
    let stalls = 150u64;
    for k in 1..=stalls {
        // 180 ms of feedback on time, then a stall of 30 ms (40 ms at every tenth).
        for _ in 0..18 {
            b.sync_period(1, 9, ENABLED_REACHED, 0.0);
        }
        b.t += if k % 10 == 0 { 4 * period } else { 3 * period };
        b.core.handle_timeout(b.t);
        log.extend(events(&mut b));
    }
    let late: Vec<_> = log.iter().filter(|e| e.message.contains("feedback TPDO late")).collect();
    // The first at once (t = 0.2 s), then sums at about 10, 20 and 30 s.
    assert_eq!(late.len(), 4, "{late:#?}");
    assert!(late[0].message.starts_with("node(s) 1,2,3,4: feedback TPDO late (up to 30 ms)"), "{:?}", late[0]);
    let sum = late[1];
    assert!(
        sum.message.contains(
            " more time(s) in 10 s, node(s) 1,2,3,4, worst 40 ms late; the latest: node(s) 1,2,3,4: feedback TPDO late"
        ),
        "{}",
        sum.message
    );
    assert_eq!((sum.severity, sum.nodes.clone()), (Severity::Info, vec![1, 2, 3, 4]));
    let told: u64 = late[1..].iter().map(|e| e.message.split(' ').next().unwrap().parse::<u64>().unwrap()).sum();
    assert!(told < stalls && told + 1 >= stalls - 10, "the sums add up to the stalls held: {told} + 1 of {stalls}");
    assert_eq!(b.core.status().counters.feedback_late, 4 * stalls, "every drive at every stall counted");
    // Drive 2 goes silent past its budget (300 ms): its lateness joins the sum, the
    // fault is told at once.
    for _ in 0..31 {
        b.sync_period(1, 1, ENABLED_REACHED, 0.0);
    }
    let e = events(&mut b);
    let faults: Vec<_> = e.iter().filter(|e| e.kind == Kind::Fault).collect();
    assert_eq!(faults.len(), 1, "{e:#?}");
    assert!(faults[0].message.contains("feedback lost: no feedback TPDO for 300 ms"), "{:?}", faults[0]);
    assert!(!e.iter().any(|e| e.message.contains("feedback TPDO late")), "held in the sum: {e:#?}");
}

/// Kernel drops in a burst (an EMCY storm overflowing the socket): the first total at
/// once, the later totals as one sum, the status always with the latest total.
#[test]
fn kernel_drops_in_a_burst_are_one_line_then_a_sum() {
    use crate::canopen::master::LinkEvent;
    let mut b = bench();
    events(&mut b);
    for k in 1..=500u64 {
        b.t += Duration::from_millis(25);
        b.core.handle_event(MasterEvent::Link(LinkEvent::KernelDrops { bus: "can0".into(), total: k * 150 }), b.t);
    }
    let lines: Vec<_> = events(&mut b).into_iter().filter(|e| e.message.contains("dropped received frames")).collect();
    assert_eq!(lines.len(), 1 + 1, "the first, then one sum at 10 s (the rest held): {lines:#?}");
    assert!(lines[0].message.contains("(150 so far)"), "{}", lines[0].message);
    assert!(
        lines[1].message.starts_with("400 more time(s) in 10 s, 60150 frames dropped so far"),
        "{}",
        lines[1].message
    );
    assert_eq!(b.core.status().bus.kernel_drops, 75_000, "the status has the latest total, held or not");
}
