//! The supervisor core without tokio: a fake clock, events and frames by hand.

use std::time::{Duration, Instant};

use super::*;
use crate::canopen::emcy::Emcy;
use crate::canopen::pdo::PdoConfig;
use crate::config::FaultReaction;
use crate::daemon::plan;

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
    // These tests send feedback only where it matters to them: the feedback watch is
    // given room (the tests of the watch set it back).
    config.control.max_missed_feedback = 100;
    edit(&mut config);
    let config = Arc::new(config);
    let od = crate::od::epos2();
    let decoder = FeedbackDecoder::new(&config, plan::feedback_map(&od).unwrap());
    let rpdos =
        config.drives.iter().map(|d| plan::setpoint_pdo(&od, d.node_id, config.control.strategy).unwrap()).collect();
    let tpdos = config.drives.iter().map(|d| plan::feedback_pdo(&od, d.node_id).unwrap()).collect();
    let table = Arc::new(FlightCaseTable::load(&config.supervision.flight_cases, config.drives.len()).unwrap());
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

    fn actions(&mut self) -> Vec<Action> {
        std::iter::from_fn(|| self.core.poll_action()).collect()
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
fn controlword(f: &Frame) -> u16 {
    match f.data() {
        [a, b, ..] => u16::from_le_bytes([*a, *b]),
        _ => 0xFFFF,
    }
}

const ENABLED: u16 = 0x0237;
const ENABLED_REACHED: u16 = 0x0637;

const ACKED: u16 = ENABLED | sw::BIT12;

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
    // Timeout: (max_missed_feedback + 1) SYNC periods = 4 x 10 ms.
    let mut b = bench_with(|c| c.control.max_missed_feedback = 3);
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
    assert!(fault.contains("set-point not acknowledged (statusword bit 12) within 40 ms"), "{fault}");
    assert!(s.drives[..3].iter().all(|d| d.fault.is_none()));
    assert_eq!(b.core.mode(), Mode::Estop, "the fault reaction (quick stop all)");
}

#[test]
fn a_set_point_that_comes_during_a_handshake_waits_for_the_edge() {
    let mut b = bench();
    b.request(Request::Setpoint(vec![0.5; 4])).unwrap();
    b.sent();
    // One SYNC period later (the bus budget's interval), before any acknowledge.
    b.t += b.config.network.sync_period;
    b.request(Request::Setpoint(vec![0.7; 4])).unwrap();
    assert!(b.sent().is_empty(), "bit 4 is still high: a second high would be no edge");
    for i in 0..4 {
        b.feedback(i, ACKED, 0.1, 0.1);
    }
    let frames = b.sent();
    assert_eq!(frames.len(), 4);
    assert!(frames.iter().all(|f| controlword(f) == 0x002F), "bits low");
    // The next feedback comes after a SYNC has applied the low bits: now the edge.
    b.feedback(0, ENABLED, 0.2, 0.2);
    let frames = b.sent();
    assert_eq!(frames.len(), 4);
    assert!(frames.iter().all(|f| controlword(f) == 0x003F));
    let cpm = b.config.mechanism.counts_per_mm();
    assert_eq!(i32::from_le_bytes(frames[0].data()[2..6].try_into().unwrap()), (0.7 * cpm).round() as i32);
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
    let e = b.core.handle_job_done(Err(JobFailure::Procedure("node 2: homing error".into())), b.t);
    assert_eq!(e, Err(Refusal::Failed("node 2: homing error".into())));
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
    assert!(
        b.actions()
            .contains(&Action::Start(Job::Reset { recommission: vec![n(3)], enable: vec![n(1), n(2), n(3), n(4)] }))
    );
    b.request(Request::Estop).unwrap();
    assert!(b.actions().contains(&Action::Cancel));
    b.request(Request::Reset).unwrap();
    assert!(
        b.actions()
            .contains(&Action::Start(Job::Reset { recommission: vec![n(3)], enable: vec![n(1), n(2), n(3), n(4)] }))
    );
    // A failed re-commissioning keeps it marked too.
    let e = b.core.handle_job_done(Err(JobFailure::Commissioning("node 3: ...".into())), b.t).unwrap_err();
    assert!(e.to_string().starts_with("re-commissioning failed"), "{e}");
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
        c.control.feedback = crate::config::Feedback::Encoder;
    });
    b.request(Request::Setpoint(vec![1.0; 4])).unwrap();
    b.feedback(0, ENABLED, 0.75, 0.0);
    assert_eq!(rpm(&b.sent()[0]), 60, "2 x 0.25 mm = 0.5 mm/s = 60 rpm");
}

#[test]
fn host_cascade_holds_a_drive_whose_feedback_stops_then_quick_stops_after_the_limit() {
    let mut b = bench_with(|c| {
        c.control.strategy = crate::config::Strategy::HostCascade;
        c.control.max_missed_feedback = 3;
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
                // The third miss (control.max_missed_feedback = 3): a fault, quick stop all.
                assert_eq!(b.core.mode(), Mode::Estop);
                assert!(holds.iter().any(|f| controlword(f) == 0x000B), "quick stop");
                let fault = b.core.status().drives[2].fault.clone().unwrap();
                assert!(fault.contains("feedback lost: 3 feedback TPDOs missed in a row"), "{fault}");
            }
            _ => assert!(holds.is_empty(), "after the E-stop nothing more is sent"),
        }
    }
    assert!(b.core.status().log.iter().any(|l| l.contains("node 3: feedback TPDO missed (2 in a row): holding")));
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
    assert_eq!(started, Some(Job::Reset { recommission: vec![], enable: vec![n(1), n(2), n(3), n(4)] }));
}

#[test]
fn drive_position_a_drive_whose_feedback_stops_is_a_fault_after_the_limit() {
    let mut b = bench_with(|c| c.control.max_missed_feedback = 3);
    for k in 0..5 {
        b.sync_period(k, 1, ENABLED_REACHED, 0.0);
    }
    assert_eq!(b.core.mode(), Mode::Estop);
    let fault = b.core.status().drives[1].fault.clone().unwrap();
    assert!(fault.contains("feedback lost: 3 feedback TPDOs missed in a row"), "{fault}");
    assert!(b.core.status().log.iter().any(|l| l.contains("node 2: feedback TPDO missed (2 in a row)")));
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
    assert!(b.core.handle_job_done(Err(JobFailure::Procedure("node 3: homing timed out".into())), b.t).is_err());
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
    assert_eq!(b.actions(), vec![Action::Start(Job::Reset { recommission: vec![], enable: all })]);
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
