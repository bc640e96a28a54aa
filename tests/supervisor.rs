//! The daemon on the in-process bus with four simulated drives: flight cases to within
//! 0.05 mm on the LVDTs, refusals, E-stop, every fault with its reaction, recording and
//! replay.

use std::sync::Arc;
use std::time::Duration;

use morphd::bus::{self, BusHandle, BusPort, LinkSwitch, MemoryBus};
use morphd::canopen::NodeId;
use morphd::canopen::sdo::SdoConfig;
use morphd::cia402::State;
use morphd::config::Config;
use morphd::daemon::failure::{JobFailure, ProcedureError};
use morphd::daemon::status::{Mode, Status};
use morphd::daemon::supervisor::{self, Refusal, Request, StartOptions, SupervisorHandle};
use morphd::sim::faults::Fault;
use morphd::sim::runner::{self, SimHandle};

fn n(x: u8) -> NodeId {
    NodeId::new(x).unwrap()
}

struct Rig {
    sup: SupervisorHandle,
    sims: SimHandle,
    #[allow(dead_code)]
    h: BusHandle,
    /// The master's link: taken down as `ip link set can0 down` would.
    link: LinkSwitch,
}

async fn rig_with(config: Config, record: Option<std::path::PathBuf>) -> Rig {
    let bus = MemoryBus::new();
    let od = Arc::new(morphd::od::epos2());
    let nodes: Vec<NodeId> = config.drives.iter().map(|d| d.node_id).collect();
    let (sims, _t) = runner::spawn(BusPort::Memory(bus.port()), &config, Arc::clone(&od), &nodes);
    let sdo = SdoConfig {
        timeout: config.network.sdo_timeout,
        upload_retries: config.network.sdo_retries,
        ..SdoConfig::default()
    };
    let port = bus.port();
    let link = port.link_switch();
    let (h, _d) = bus::spawn(BusPort::Memory(port), sdo);
    let sup = supervisor::start(
        h.clone(),
        Arc::new(config),
        od,
        StartOptions { commission: true, record, stop: None, wait_for_reset: false, accept_unverified: false },
    )
    .await
    .unwrap();
    Rig { sup, sims, h, link }
}

async fn rig() -> Rig {
    rig_with(morphd::config::builtin(), None).await
}

/// Waits (in simulated time) until `cond` holds, or panics with the last status.
async fn wait_for(sup: &SupervisorHandle, secs: f64, cond: impl Fn(&Status) -> bool) -> Status {
    let steps = (secs / 0.05) as usize;
    for _ in 0..steps {
        let s = sup.status();
        if cond(&s) {
            return s;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("condition not met in {secs} s: {}", brief(&sup.status()));
}

fn brief(s: &Status) -> String {
    let mut out = format!("mode {:?}, case {:?}\n", s.mode, s.flight_case);
    for d in &s.drives {
        out += &format!(
            "  {} {:?} sw {:?} nmt {:?} set {:?} target {:?} pos {:?} lvdt {:?} trim {:.4} reached {} fault {:?} samples {}\n",
            d.node,
            d.state,
            d.statusword,
            d.nmt,
            d.setpoint_mm,
            d.target_mm,
            d.position_mm,
            d.lvdt_mm,
            d.trim_mm,
            d.target_reached,
            d.fault,
            d.feedback_samples
        );
    }
    for l in s.log.iter().rev().take(8) {
        out += &format!("  log: {l}\n");
    }
    out
}

fn all_enabled(s: &Status) -> bool {
    s.drives.iter().all(|d| d.state == Some(State::OperationEnabled))
}

fn lvdt_within(s: &Status, dy: &[f64], tol: f64) -> bool {
    s.drives.iter().zip(dy).all(|(d, want)| d.lvdt_mm.is_some_and(|l| (l - want).abs() <= tol))
}

/// Every drive in operation enabled and NMT operational.
fn all_operational(s: &Status) -> bool {
    all_enabled(s) && s.drives.iter().all(|d| d.nmt == Some(morphd::canopen::nmt::NmtState::Operational))
}

fn with_strategy(strategy: morphd::config::Strategy) -> Config {
    let mut c = morphd::config::builtin();
    c.control.strategy = strategy;
    c
}

#[tokio::test(start_paused = true)]
async fn flight_case_19_reaches_the_lvdt_setpoints() {
    flight_case_19(rig().await).await;
}

/// The paper's Fig. 7 on the simulated EPOS2: velocity mode on the drives, the position P
/// loop closed by the host on the LVDT at every SYNC.
#[tokio::test(start_paused = true)]
async fn flight_case_19_in_host_cascade_reaches_the_lvdt_setpoints() {
    let r = rig_with(with_strategy(morphd::config::Strategy::HostCascade), None).await;
    let mode = r.h.read(n(1), morphd::od::objects::MODES_OF_OPERATION, morphd::od::DataType::Integer8).await.unwrap();
    assert_eq!(mode, morphd::od::Value::Signed(-2), "velocity mode");
    flight_case_19(r).await;
}

async fn flight_case_19(r: Rig) {
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.sup.request(Request::Mode(Mode::FlightCase)).await.unwrap();
    r.sup.request(Request::FlightCase(19)).await.unwrap();
    let dy = r.sup.table.get(19).unwrap().dy_mm.clone();
    let s = wait_for(&r.sup, 30.0, |s| lvdt_within(s, &dy, 0.05)).await;
    assert_eq!(s.flight_case, Some(19));
    // And it stays there: 5 s later still within 0.05 mm.
    tokio::time::sleep(Duration::from_secs(5)).await;
    let s = r.sup.status();
    assert!(lvdt_within(&s, &dy, 0.05), "{}", brief(&s));
    assert!(s.drives.iter().all(|d| d.fault.is_none()));
}

#[tokio::test(start_paused = true)]
async fn the_lvdt_trim_removes_the_skin_deflection() {
    // 2.5 mm on all four: the compliance leaves 2.5 * 30/1030 = 0.073 mm without the trim.
    let dy = [2.5; 4];
    let mut plain = morphd::config::builtin();
    plain.supervision.lvdt_trim_per_s = 0.0;
    let r = rig_with(plain, None).await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.sup.request(Request::Setpoint(dy.to_vec())).await.unwrap();
    let s = wait_for(&r.sup, 40.0, |s| lvdt_within(s, &dy, 0.09) && s.drives.iter().all(|d| d.target_reached)).await;
    tokio::time::sleep(Duration::from_secs(10)).await;
    let s2 = r.sup.status();
    assert!(!lvdt_within(&s2, &dy, 0.05), "without the trim the skin stays short: {s:#?}");
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.sup.request(Request::Setpoint(dy.to_vec())).await.unwrap();
    let s = wait_for(&r.sup, 60.0, |s| lvdt_within(s, &dy, 0.01)).await;
    assert!(s.drives.iter().all(|d| d.trim_mm > 0.05 && !d.trim_at_limit), "{}", brief(&s));
}

#[tokio::test(start_paused = true)]
async fn refusals_say_why() {
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    let e = r.sup.request(Request::Setpoint(vec![3.5, 0.0, 0.0, 0.0])).await.unwrap_err();
    assert!(matches!(&e, Refusal::Setpoint(_)) && e.to_string().contains("outside its travel"), "{e}");
    let e = r.sup.request(Request::Setpoint(vec![2.5, -2.5, 0.0, 0.0])).await.unwrap_err();
    assert!(matches!(&e, Refusal::Setpoint(_)) && e.to_string().contains("neighbours may differ"), "{e}");
    let e = r.sup.request(Request::FlightCase(19)).await.unwrap_err();
    assert!(matches!(e, Refusal::WrongMode { needed: Mode::FlightCase, actual: Mode::Manual, .. }), "{e}");
    r.sup.request(Request::Mode(Mode::FlightCase)).await.unwrap();
    let e = r.sup.request(Request::FlightCase(999)).await.unwrap_err();
    assert!(matches!(e, Refusal::UnknownFlightCase { id: 999, .. }), "{e}");
    let e = r.sup.request(Request::Setpoint(vec![0.1; 4])).await.unwrap_err();
    assert!(matches!(e, Refusal::WrongMode { needed: Mode::Manual, actual: Mode::FlightCase, .. }), "{e}");
}

#[tokio::test(start_paused = true)]
async fn estop_stops_every_drive_and_needs_a_reset() {
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.sup.request(Request::Setpoint(vec![1.0; 4])).await.unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    r.sup.request(Request::Estop).await.unwrap();
    let s = wait_for(&r.sup, 1.0, |s| s.drives.iter().all(|d| d.state.is_some_and(|st| !st.power_on()))).await;
    assert_eq!(s.mode, Mode::Estop);
    let moving = r.sims.snapshot(n(1)).await.unwrap().position_mm;
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert!((r.sims.snapshot(n(1)).await.unwrap().position_mm - moving).abs() < 1e-6, "stopped");
    assert!(matches!(r.sup.request(Request::Setpoint(vec![0.0; 4])).await, Err(Refusal::InEstop)));
    assert!(matches!(r.sup.request(Request::Mode(Mode::Manual)).await, Err(Refusal::InEstop)));
    r.sup.request(Request::Reset).await.unwrap();
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.sup.request(Request::Setpoint(vec![0.0; 4])).await.unwrap();
}

#[tokio::test(start_paused = true)]
async fn heartbeat_loss_quick_stops_all_within_one_period() {
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_operational).await;
    r.sims.inject(n(2), Fault::StopHeartbeat);
    let t0 = tokio::time::Instant::now();
    let s = wait_for(&r.sup, 2.0, |s| s.mode == Mode::Estop).await;
    let config = morphd::config::builtin();
    let budget = config.network.heartbeat_period * (config.network.heartbeat_loss_factor + 1);
    assert!(t0.elapsed() <= budget, "detected and reacted in {:?}", t0.elapsed());
    assert!(s.drives[1].fault.as_deref().unwrap().contains("heartbeat lost"), "{}", brief(&s));
    // The reaction reached every drive within one more heartbeat period.
    tokio::time::sleep(config.network.heartbeat_period).await;
    for k in 1..=4 {
        let st = r.sims.snapshot(n(k)).await.unwrap().state;
        assert!(!st.power_on(), "node {k} still {st}");
    }
}

#[tokio::test(start_paused = true)]
async fn emcy_and_cia402_fault_are_decoded_and_stop_all() {
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.sims.inject(n(3), Fault::Emcy { code: 0x4210, manufacturer: [0; 5] });
    let s = wait_for(&r.sup, 1.0, |s| s.mode == Mode::Estop).await;
    assert!(s.drives[2].fault.as_deref().unwrap().contains("over-temperature"), "{}", brief(&s));
    r.sup.request(Request::Reset).await.unwrap();
    wait_for(&r.sup, 2.0, |s| all_enabled(s) && s.mode == Mode::Manual).await;
    // A jammed actuator: following error, seen as EMCY 0x8611 and a CiA 402 fault.
    r.sims.inject(n(4), Fault::Jam(true));
    r.sup.request(Request::Setpoint(vec![0.0, 0.0, 0.0, 2.0])).await.unwrap();
    let s = wait_for(&r.sup, 10.0, |s| s.mode == Mode::Estop).await;
    let fault = s.drives[3].fault.clone().unwrap();
    assert!(fault.contains("following error") || fault.contains("CiA 402 fault"), "{fault}");
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(r.sup.status().log.iter().any(|l| l.contains("0x8611 (following error)")), "{:#?}", r.sup.status().log);
}

#[tokio::test(start_paused = true)]
async fn a_rebooted_drive_is_commissioned_again_before_it_moves() {
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.sims.inject(n(1), Fault::Reboot);
    let s = wait_for(&r.sup, 1.0, |s| s.mode == Mode::Estop).await;
    assert!(s.drives[0].fault.as_deref().unwrap().contains("rebooted"), "{}", brief(&s));
    // After the reboot node 1 holds its defaults again (nothing was stored).
    let gain =
        r.h.read(n(1), morphd::canopen::ObjectIndex::new(0x60F9, 1), morphd::od::DataType::Unsigned16).await.unwrap();
    assert_eq!(gain.as_i128(), Some(1000));
    r.sup.request(Request::Reset).await.unwrap();
    let gain =
        r.h.read(n(1), morphd::canopen::ObjectIndex::new(0x60F9, 1), morphd::od::DataType::Unsigned16).await.unwrap();
    assert_eq!(gain.as_i128(), Some(1458), "commissioned again");
    wait_for(&r.sup, 2.0, all_enabled).await;
    assert!(r.sup.status().log.iter().any(|l| l.contains("re-commissioned")));
}

#[tokio::test(start_paused = true)]
async fn recording_counts_every_frame_and_a_replay_gives_the_same_feedback() {
    let dir = tempfile::tempdir().unwrap();
    let r = rig_with(morphd::config::builtin(), Some(dir.path().to_path_buf())).await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.sup.request(Request::Setpoint(vec![0.5, 0.4, 0.5, 0.4])).await.unwrap();
    tokio::time::sleep(Duration::from_secs(3)).await;
    let counts = r.sup.shutdown().await.counts.expect("recording counts");
    assert!(counts.frames_received > 1000, "{counts:?}");
    assert_eq!(counts.frames_written, counts.frames_received);
    let log = std::fs::read_to_string(dir.path().join("bus.log")).unwrap();
    let records = morphd::bus::candump::read_all(log.as_bytes(), "bus.log").unwrap();
    assert_eq!(records.len() as u64, counts.frames_written);
    // Replay: the recorded frames through the daemon's decoder give the recorded feedback.
    let config = morphd::config::builtin();
    let decoder = morphd::daemon::feedback::FeedbackDecoder::new(
        &config,
        morphd::daemon::plan::feedback_map(&morphd::od::epos2()).unwrap(),
    );
    let replayed: Vec<String> = records
        .iter()
        .filter_map(|r| decoder.decode(&r.frame))
        .map(|f| {
            let f = f.unwrap();
            format!(
                "{},{},{},{:.5},{},{:.5}",
                f.node, f.statusword, f.position_counts, f.position_mm, f.lvdt_mv, f.lvdt_mm
            )
        })
        .collect();
    let csv = std::fs::read_to_string(dir.path().join("feedback.csv")).unwrap();
    let live: Vec<String> = csv.lines().skip(1).map(|l| l.split_once(',').unwrap().1.to_string()).collect();
    assert_eq!(live.len() as u64, counts.feedback_rows);
    assert!(!live.is_empty());
    assert_eq!(replayed.len(), live.len(), "replayed and live feedback differ in length");
    if let Some(k) = replayed.iter().zip(&live).position(|(a, b)| a != b) {
        panic!("first difference at row {k}: replayed {} live {}", replayed[k], live[k]);
    }
}

#[tokio::test(start_paused = true)]
async fn homing_makes_the_present_position_zero() {
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.sup.request(Request::Setpoint(vec![0.5, 0.4, 0.5, 0.4])).await.unwrap();
    wait_for(&r.sup, 20.0, |s| s.drives.iter().all(|d| d.position_mm.is_some_and(|p| p > 0.35))).await;
    r.sup.request(Request::Mode(Mode::Homing)).await.unwrap();
    let s = wait_for(&r.sup, 2.0, |s| s.drives.iter().all(|d| d.position_mm.is_some_and(|p| p.abs() < 0.01))).await;
    assert_eq!(s.mode, Mode::Manual, "homing returns to manual");
    assert!(s.log.iter().any(|l| l.contains("homing done")));
    // The skin did not move: only the reference did.
    assert!(r.sims.snapshot(n(1)).await.unwrap().skin_mm > 0.3);
}

#[tokio::test(start_paused = true)]
async fn the_drives_stop_by_themselves_when_the_master_heartbeat_stops() {
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.sup.request(Request::Setpoint(vec![1.0; 4])).await.unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    // The host "dies": its heartbeat stops (the supervisor cannot react any more).
    r.h.stop_heartbeat().unwrap();
    let config = morphd::config::builtin();
    let consumer = config.network.master_heartbeat.unwrap() * config.network.heartbeat_loss_factor;
    tokio::time::sleep(consumer + Duration::from_millis(20)).await;
    for k in 1..=4 {
        let s = r.sims.snapshot(n(k)).await.unwrap();
        assert_eq!(s.state, State::Fault, "node {k}: {s:?}");
        assert_eq!(s.fault, Some(0x8130), "heartbeat error");
    }
}

/// E-stop is never queued behind a long procedure: during homing and during a reset's
/// re-commissioning it is answered at once and reaches the drives within one SYNC period;
/// the procedure's own request is answered as stopped. (Before the sans-I/O core, the
/// E-stop waited for the procedure to end.)
#[tokio::test(start_paused = true)]
async fn estop_during_homing_and_during_a_reset_takes_effect_within_one_sync_period() {
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    let sync = morphd::config::builtin().network.sync_period;
    // Slow SDO replies make homing take seconds.
    r.sims.inject(n(2), Fault::DelaySdoReplies(Duration::from_millis(150)));
    let sup = r.sup.clone();
    let homing = tokio::spawn(async move { sup.request(Request::Mode(Mode::Homing)).await });
    tokio::time::sleep(Duration::from_millis(20)).await;
    assert_eq!(r.sup.status().mode, Mode::Homing);
    let t0 = tokio::time::Instant::now();
    r.sup.request(Request::Estop).await.unwrap();
    assert!(t0.elapsed() < sync, "E-stop answered after {:?}", t0.elapsed());
    assert_eq!(homing.await.unwrap(), Err(Refusal::Cancelled { what: "the procedure" }));
    tokio::time::sleep(sync).await;
    for k in [1, 3, 4] {
        let st = r.sims.snapshot(n(k)).await.unwrap().state;
        assert!(
            matches!(st, State::QuickStopActive | State::SwitchOnDisabled),
            "node {k} is {st} one SYNC after the E-stop"
        );
    }
    r.sims.inject(n(2), Fault::DelaySdoReplies(Duration::ZERO));
    r.sup.request(Request::Reset).await.unwrap();
    wait_for(&r.sup, 3.0, |s| all_enabled(s) && s.mode == Mode::Manual).await;
    // A reboot of drive 4: the reset re-commissions it (slowly), and an E-stop cuts in.
    r.sims.inject(n(4), Fault::Reboot);
    wait_for(&r.sup, 2.0, |s| s.mode == Mode::Estop).await;
    r.sims.inject(n(4), Fault::DelaySdoReplies(Duration::from_millis(50)));
    let sup = r.sup.clone();
    let reset = tokio::spawn(async move { sup.request(Request::Reset).await });
    tokio::time::sleep(Duration::from_millis(300)).await;
    let t0 = tokio::time::Instant::now();
    r.sup.request(Request::Estop).await.unwrap();
    assert!(t0.elapsed() < sync, "E-stop answered after {:?}", t0.elapsed());
    assert_eq!(reset.await.unwrap(), Err(Refusal::Cancelled { what: "the procedure" }));
    // The interrupted re-commissioning is done again at the next reset.
    r.sims.inject(n(4), Fault::DelaySdoReplies(Duration::ZERO));
    r.sup.request(Request::Reset).await.unwrap();
    let s = wait_for(&r.sup, 3.0, |s| all_enabled(s) && s.mode == Mode::Manual).await;
    assert!(s.log.iter().any(|l| l.contains("re-commissioned node(s) 4 after their reboot")), "{:?}", s.log);
}

/// Whether a simulated drive's motor may be powered (switched on or operation enabled).
fn powered(st: State) -> bool {
    matches!(st, State::SwitchedOn | State::OperationEnabled)
}

/// Every simulated drive's state, as the drives themselves hold it.
async fn sim_states(r: &Rig) -> Vec<State> {
    let mut out = Vec::new();
    for d in &morphd::config::builtin().drives {
        out.push(r.sims.snapshot(d.node_id).await.unwrap().state);
    }
    out
}

/// An E-stop during a reset's enabling (or a homing that follows it) is never undone:
/// every per-drive task of the procedure ends with it, and no powering controlword leaves
/// morphd while the E-stop stands. Tried at 12 instants across the procedures, each
/// checked 2 s after the E-stop (the enable tasks used to re-enable every drive 0.2-0.7 s
/// later).
#[tokio::test(start_paused = true)]
async fn an_estop_during_any_procedure_leaves_every_drive_unpowered_until_a_reset() {
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    let nodes: Vec<NodeId> = morphd::config::builtin().drives.iter().map(|d| d.node_id).collect();
    for k in 0..12u64 {
        r.sup.request(Request::Estop).await.unwrap();
        tokio::time::sleep(Duration::from_millis(200)).await;
        // Slow replies on every drive stretch the procedure over many SYNC periods.
        for &node in &nodes {
            r.sims.inject(node, Fault::DelaySdoReplies(Duration::from_millis(15 + 5 * (k % 3))));
        }
        let sup = r.sup.clone();
        let homing = k % 2 == 1;
        let procedure = tokio::spawn(async move {
            sup.request(Request::Reset).await?;
            if homing { sup.request(Request::Mode(Mode::Homing)).await } else { Ok(Mode::Manual) }
        });
        tokio::time::sleep(Duration::from_millis(10 + 17 * k)).await;
        r.sup.request(Request::Estop).await.unwrap();
        let _ = procedure.await.unwrap();
        tokio::time::sleep(Duration::from_secs(2)).await;
        let states = sim_states(&r).await;
        assert!(
            !states.iter().any(|&s| powered(s)),
            "try {k}: 2 s after an E-stop during a procedure the drives are {states:?}"
        );
        assert_eq!(r.sup.status().mode, Mode::Estop);
        for &node in &nodes {
            r.sims.inject(node, Fault::DelaySdoReplies(Duration::ZERO));
        }
    }
    // A reset still enables them.
    r.sup.request(Request::Reset).await.unwrap();
    wait_for(&r.sup, 3.0, |s| all_enabled(s) && s.mode == Mode::Manual).await;
    assert!(sim_states(&r).await.iter().all(|&s| s == State::OperationEnabled));
}

/// The built-in rig with the LVDT trim off (set-points are then exactly the targets),
/// every drive enabled.
async fn enabled_rig_without_trim() -> Rig {
    let mut config = morphd::config::builtin();
    config.supervision.lvdt_trim_per_s = 0.0;
    let r = rig_with(config, None).await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    r
}

/// An E-stop in the middle of a homing leaves the drives in homing mode (0x6060 = 6);
/// the reset puts the strategy's mode back before enabling, so the next set-point moves
/// the drives (in homing mode its bit 4 would home them again: no motion, the present
/// position made zero). Found by the world simulation (`tests/world.rs`, seed 20).
#[tokio::test(start_paused = true)]
async fn a_reset_after_an_estop_during_homing_moves_on_the_next_set_point() {
    let r = enabled_rig_without_trim().await;
    let nodes: Vec<NodeId> = morphd::config::builtin().drives.iter().map(|d| d.node_id).collect();
    r.sup.request(Request::Setpoint(vec![0.3; 4])).await.unwrap();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    for &node in &nodes {
        r.sims.inject(node, Fault::DelaySdoReplies(Duration::from_millis(20)));
    }
    let sup = r.sup.clone();
    let homing = tokio::spawn(async move { sup.request(Request::Mode(Mode::Homing)).await });
    // The mode write (0x6060 := 6) is answered after 20 ms; the E-stop comes after it.
    tokio::time::sleep(Duration::from_millis(30)).await;
    r.sup.request(Request::Estop).await.unwrap();
    let _ = homing.await.unwrap();
    for &node in &nodes {
        r.sims.inject(node, Fault::DelaySdoReplies(Duration::ZERO));
    }
    r.sup.request(Request::Reset).await.unwrap();
    wait_for(&r.sup, 3.0, |s| all_enabled(s) && s.mode == Mode::Manual).await;
    r.sup.request(Request::Setpoint(vec![0.6; 4])).await.unwrap();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    for &node in &nodes {
        let p = r.sims.snapshot(node).await.unwrap().position_mm;
        assert!((p - 0.6).abs() < 0.01, "node {node} at {p:.4} mm after a set-point of 0.6 mm");
    }
    assert_eq!(r.sup.status().mode, Mode::Manual);
}

/// Two manual set-points 15 ms apart (more than one SYNC period, so the bus budget admits
/// both) are both taken by every drive: the second is sent at the handshake's next edge.
/// It used to be lost in 9 of 10 trials (a stale set-point acknowledge taken for its own).
/// 10 trials with the trim off, each ending where the second set-point points.
#[tokio::test(start_paused = true)]
async fn two_set_points_15_ms_apart_are_both_taken_by_every_drive() {
    let r = enabled_rig_without_trim().await;
    for trial in 0..10u32 {
        let a = 0.2 + 0.1 * f64::from(trial % 4);
        let b = a + 0.3;
        r.sup.request(Request::Setpoint(vec![a; 4])).await.unwrap();
        tokio::time::sleep(Duration::from_millis(15)).await;
        r.sup.request(Request::Setpoint(vec![b; 4])).await.unwrap();
        tokio::time::sleep(Duration::from_millis(1500)).await;
        for d in &morphd::config::builtin().drives {
            let p = r.sims.snapshot(d.node_id).await.unwrap().position_mm;
            assert!(
                (p - b).abs() < 0.01,
                "trial {trial}: node {} at {p:.4} mm, the second set-point was {b}",
                d.node_id
            );
        }
        assert_eq!(r.sup.status().mode, Mode::Manual, "trial {trial}: no fault");
    }
}

/// host_cascade: an E-stop stops every drive (velocity 0 with the quick stop), and a host
/// whose heartbeat stops leaves the drives faulting by themselves (0x1016 watches it).
#[tokio::test(start_paused = true)]
async fn host_cascade_estop_and_a_silent_host_stop_the_drives() {
    let r = rig_with(with_strategy(morphd::config::Strategy::HostCascade), None).await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.sup.request(Request::Setpoint(vec![2.0; 4])).await.unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    r.sup.request(Request::Estop).await.unwrap();
    wait_for(&r.sup, 1.0, |s| s.drives.iter().all(|d| d.state.is_some_and(|st| !st.power_on()))).await;
    let here = r.sims.snapshot(n(1)).await.unwrap().position_mm;
    assert!(here > 0.1, "it was moving: {here} mm");
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert!((r.sims.snapshot(n(1)).await.unwrap().position_mm - here).abs() < 1e-6, "stopped");
    r.sup.request(Request::Reset).await.unwrap();
    wait_for(&r.sup, 2.0, |s| all_enabled(s) && s.mode == Mode::Manual).await;
    r.sup.request(Request::Setpoint(vec![1.0; 4])).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    // The host goes silent (its heartbeat stops): the drives' consumer (0x1016) faults them.
    r.h.stop_heartbeat().unwrap();
    let config = morphd::config::builtin();
    let budget = config.network.master_heartbeat.unwrap() * (config.network.heartbeat_loss_factor + 2);
    tokio::time::sleep(budget).await;
    for k in 1..=4 {
        let snap = r.sims.snapshot(n(k)).await.unwrap();
        assert_eq!((snap.state, snap.fault), (State::Fault, Some(0x8130)), "node {k}");
    }
}

/// A failed homing used to leave the drive in homing mode (0x6060 = 6), where a later
/// set-point would start a real homing search: every exit path puts the mode back.
#[tokio::test(start_paused = true)]
async fn a_failed_homing_puts_the_mode_of_operation_back() {
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.sims.inject(
        n(2),
        Fault::AbortNextWrite {
            object: morphd::od::objects::HOMING_METHOD,
            code: morphd::canopen::sdo::AbortCode::VALUE_RANGE,
        },
    );
    let e = r.sup.request(Request::Mode(Mode::Homing)).await.unwrap_err();
    // Typed to the edge: the homing's failure on node 2 with the abort it got.
    let Refusal::Failed { job: "homing", failure: JobFailure::Procedure(errors) } = &e else {
        panic!("not a failed homing: {e}")
    };
    assert!(matches!(errors.0.as_slice(), [ProcedureError::Homing { node, sdo: Some(_), .. }] if *node == n(2)), "{e}");
    assert!(e.to_string().starts_with("homing failed: node 2: "), "{e}");
    assert_eq!(r.sup.status().mode, Mode::Manual);
    for k in 1..=4 {
        let mode =
            r.h.read(n(k), morphd::od::objects::MODES_OF_OPERATION, morphd::od::DataType::Integer8).await.unwrap();
        assert_eq!(mode, morphd::od::Value::Signed(1), "node {k} back in profile position mode");
    }
}

/// Another NMT master sends one drive to pre-operational mid-move: it would ignore its
/// RPDOs while the others moved. It is a fault with the configured reaction (quick stop).
#[tokio::test(start_paused = true)]
async fn a_drive_sent_to_pre_operational_by_another_master_is_a_fault() {
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_operational).await;
    r.sup.request(Request::Setpoint(vec![1.0; 4])).await.unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    r.h.nmt(morphd::canopen::nmt::NmtCommand::PreOperational, Some(n(3))).await.unwrap();
    // Seen first by the feedback watch (its TPDOs stop) or by its heartbeat's state.
    let s = wait_for(&r.sup, 1.0, |s| s.mode == Mode::Estop).await;
    let fault = s.drives[2].fault.clone().unwrap_or_default();
    assert!(
        fault.contains("left NMT operational without morphd asking") || fault.contains("feedback lost"),
        "{}",
        brief(&s)
    );
    // The E-stop reaches it although it ignores its RPDOs: the controlword goes by SDO.
    tokio::time::sleep(Duration::from_millis(300)).await;
    for k in 1..=4 {
        let st = r.sims.snapshot(n(k)).await.unwrap().state;
        assert!(!st.power_on() || st == State::QuickStopActive, "node {k} still {st}");
    }
    let s = r.sup.status();
    assert!(s.log.iter().any(|l| l.contains("node 3: stop confirmed over SDO")), "{:?}", s.log);
    assert!(s.drives.iter().all(|d| !d.stop_unconfirmed), "{}", brief(&s));
}

/// The master's interface goes down under supervision (bus closed under the driver):
/// at once every drive and the bus show the fault, nothing live is shown, setpoints and
/// resets are refused with the reason, an E-stop is latched but said unsent; when the
/// link is back a quick stop goes to every drive, they are re-commissioned, a reset
/// enables them, and they must be homed before they move. (Before: the driver task
/// ended, the status kept four healthy drives, E-stop answered 500.)
#[tokio::test(start_paused = true)]
async fn the_bus_going_down_under_the_driver_is_a_fault_of_every_drive_until_it_is_back() {
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.sup.request(Request::Setpoint(vec![0.5; 4])).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    r.link.set_down();
    // Seen at once: the driver's next receive reports it (no timeout involved).
    tokio::time::sleep(Duration::from_millis(1)).await;
    let s = r.sup.status();
    assert!(!s.bus.up, "{:?}", s.bus);
    assert_eq!(s.mode, Mode::Estop);
    assert_eq!(s.bus.outages, 1);
    assert!(s.bus.down_reason.as_deref().unwrap().contains("os error 100"), "{:?}", s.bus);
    for d in &s.drives {
        assert!(d.fault.as_deref().unwrap().contains("bus mem down"), "{}", brief(&s));
        assert_eq!((d.state, d.nmt, d.position_mm, d.lvdt_mm), (None, None, None, None), "nothing stale shown");
        assert!(d.stop_unconfirmed);
    }
    match r.sup.request(Request::Setpoint(vec![0.1; 4])).await {
        Err(Refusal::BusDown { bus, reason }) => assert!(bus == "mem" && reason.contains("os error 100")),
        other => panic!("{other:?}"),
    }
    assert!(matches!(r.sup.request(Request::Reset).await, Err(Refusal::BusDown { .. })));
    let e = r.sup.request(Request::Estop).await.unwrap_err();
    assert!(matches!(e, Refusal::EstopNotSent { .. }), "{e:?}");
    assert!(e.to_string().contains("goes out the moment the bus is back"), "{e}");
    // The drives, cut off from their master, stop by themselves (heartbeat consumer).
    tokio::time::sleep(Duration::from_secs(2)).await;
    assert_eq!(r.sims.snapshot(n(1)).await.unwrap().state, State::Fault);
    assert!(!r.sup.status().bus.up, "still down while the link is");

    r.link.set_up();
    let s = wait_for(&r.sup, 2.0, |s| s.bus.up).await;
    assert_eq!(s.mode, Mode::Estop, "back, but waiting for a reset");
    assert!(s.log.iter().any(|l| l.contains("bus mem is back after")), "{}", brief(&s));
    assert!(
        s.log.iter().any(|l| l.contains("quick stop on node(s) 1,2,3,4: the bus is back after an outage")),
        "the first thing sent: {}",
        brief(&s)
    );
    wait_for(&r.sup, 20.0, |s| s.log.iter().any(|l| l.contains("after the bus outage; they stay disabled"))).await;
    r.sup.request(Request::Reset).await.unwrap();
    let s = wait_for(&r.sup, 5.0, all_operational).await;
    assert!(s.drives.iter().all(|d| d.fault.is_none()), "{}", brief(&s));
    match r.sup.request(Request::Setpoint(vec![0.2; 4])).await {
        Err(Refusal::NotReferenced { nodes }) => assert_eq!(nodes, "1,2,3,4"),
        other => panic!("a drive may have rebooted unseen: {other:?}"),
    }
    r.sup.request(Request::Mode(Mode::Homing)).await.unwrap();
    r.sup.request(Request::Setpoint(vec![0.2; 4])).await.unwrap();
    assert_eq!(r.sup.status().bus.outages, 1);
}

/// A shutdown while the bus is down says that nothing reached the drives.
#[tokio::test(start_paused = true)]
async fn a_shutdown_while_the_bus_is_down_does_not_claim_the_drives_stopped() {
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.link.set_down();
    wait_for(&r.sup, 1.0, |s| !s.bus.up).await;
    let report = r.sup.shutdown().await;
    let e = report.stopped.unwrap_err();
    assert!(e.contains("no quick stop or disable reached the drives"), "{e}");
}

/// A drive reboots with the skin displaced: its encoder restarts from 0 there. Homing
/// would make that displaced position the zero; re-referencing from the LVDT gives it
/// the skin's measured displacement instead, without motion, so a 0.3 mm setpoint puts
/// the LVDT at 0.3 mm (the field report: 1.15 mm in the old frame).
#[tokio::test(start_paused = true)]
async fn a_rebooted_drive_is_re_referenced_from_its_lvdt_and_moves_in_the_skin_frame() {
    let r = rig().await;
    wait_for(&r.sup, 2.0, all_enabled).await;
    r.sup.request(Request::Setpoint(vec![0.8; 4])).await.unwrap();
    wait_for(&r.sup, 20.0, |s| lvdt_within(s, &[0.8; 4], 0.05)).await;
    assert!(matches!(r.sup.request(Request::Rereference).await, Err(Refusal::NothingToReference)));
    r.sims.inject(n(1), Fault::Reboot);
    wait_for(&r.sup, 1.0, |s| s.mode == Mode::Estop).await;
    r.sup.request(Request::Reset).await.unwrap();
    let s = wait_for(&r.sup, 5.0, |s| all_enabled(s) && s.drives[0].lvdt_mm.is_some()).await;
    let lvdt = s.drives[0].lvdt_mm.unwrap();
    assert!(s.drives[0].position_mm.unwrap().abs() < 0.05, "the encoder restarted at 0: {}", brief(&s));
    assert!(lvdt > 0.6, "the skin is still displaced: {}", brief(&s));
    assert!(matches!(r.sup.request(Request::Setpoint(vec![0.3; 4])).await, Err(Refusal::NotReferenced { .. })));
    r.sup.request(Request::Rereference).await.unwrap();
    let s = wait_for(&r.sup, 2.0, |s| s.log.iter().any(|l| l.contains("node 1: reference checked"))).await;
    let d = &s.drives[0];
    assert!((d.position_mm.unwrap() - d.lvdt_mm.unwrap()).abs() <= 0.02, "{}", brief(&s));
    assert!(s.log.iter().any(|l| l.contains("node 1: re-referenced from its LVDT: position := 0.")), "{}", brief(&s));
    r.sup.request(Request::Setpoint(vec![0.3; 4])).await.unwrap();
    wait_for(&r.sup, 20.0, |s| lvdt_within(s, &[0.3; 4], 0.05)).await;
}

/// Two runs recorded into one folder: the second goes into a run folder of its own (the
/// first is untouched); each has meta.json, and bus.log starts with the commissioning
/// (identity reads and writes: SDO frames to and from every drive).
#[tokio::test(start_paused = true)]
async fn two_recordings_into_one_folder_never_overwrite_and_include_the_commissioning() {
    let dir = tempfile::tempdir().unwrap();
    let first = rig_with(morphd::config::builtin(), Some(dir.path().to_path_buf())).await;
    assert_eq!(first.sup.recording_dir.as_deref(), Some(dir.path()));
    tokio::time::sleep(Duration::from_millis(500)).await;
    first.sup.shutdown().await;
    let first_log = std::fs::read_to_string(dir.path().join("bus.log")).unwrap();
    let second = rig_with(morphd::config::builtin(), Some(dir.path().to_path_buf())).await;
    let run = second.sup.recording_dir.clone().unwrap();
    assert_ne!(run, dir.path());
    assert!(run.starts_with(dir.path()) && run.file_name().unwrap().to_str().unwrap().starts_with("run-"), "{run:?}");
    tokio::time::sleep(Duration::from_millis(500)).await;
    second.sup.shutdown().await;
    assert_eq!(std::fs::read_to_string(dir.path().join("bus.log")).unwrap(), first_log, "the first is untouched");
    for d in [dir.path().to_path_buf(), run] {
        let meta: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(d.join("meta.json")).unwrap()).unwrap();
        assert_eq!(meta["strategy"], "drive_position");
        let log = std::fs::read_to_string(d.join("bus.log")).unwrap();
        let records = morphd::bus::candump::read_all(log.as_bytes(), "bus.log").unwrap();
        for node in 1..=4u16 {
            let to = records.iter().position(|r| r.frame.raw_id() == 0x600 + node).expect("SDO requests recorded");
            let from = records.iter().filter(|r| r.frame.raw_id() == 0x580 + node).count();
            let first_tpdo = records.iter().position(|r| r.frame.raw_id() == 0x180 + node).unwrap();
            assert!(to < first_tpdo && from > 20, "node {node}: the commissioning comes first and is all there");
        }
    }
}

#[tokio::test(start_paused = true)]
async fn the_error_history_is_read_at_the_start_and_after_an_emcy() {
    let r = rig().await;
    let s = wait_for(&r.sup, 2.0, |s| s.drives.iter().all(|d| d.error_history.is_some())).await;
    assert!(s.drives.iter().all(|d| d.error_history.as_ref().is_some_and(Vec::is_empty)), "{}", brief(&s));
    r.sims.inject(n(3), Fault::Emcy { code: 0x8611, manufacturer: [0; 5] });
    let s = wait_for(&r.sup, 2.0, |s| {
        s.drives[2].error_history.as_ref().is_some_and(|h| h.first().is_some_and(|e| e.starts_with("0x00008611 (")))
    })
    .await;
    assert!(s.drives[2].fault.is_some(), "the EMCY is a fault too: {}", brief(&s));
}
