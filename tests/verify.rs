//! Verifying the drives against the commissioning plan without writing (`morphd verify`,
//! `run --no-commission`), on the in-process bus with four simulated drives.

use std::sync::Arc;
use std::time::Duration;

use morphd::bus::{self, BusHandle, BusPort, MemoryBus, TapDirection};
use morphd::canopen::sdo::SdoConfig;
use morphd::canopen::{NodeId, ObjectIndex};
use morphd::cia402::State;
use morphd::daemon::commission::{Options, commission};
use morphd::daemon::status::{Mode, Status};
use morphd::daemon::supervisor::{self, Request, StartOptions, SupervisorHandle};
use morphd::daemon::verify::verify;
use morphd::od::{DataType, Value};
use morphd::sim::runner;

fn n(x: u8) -> NodeId {
    NodeId::new(x).unwrap()
}

const SPEED_P: ObjectIndex = ObjectIndex::new(0x60F9, 1);

/// Four simulated drives (of `present`) and a master's handle on the in-process bus.
fn rig(present: &[u8]) -> (BusHandle, Vec<runner::SimHandle>) {
    let bus = MemoryBus::new();
    let config = morphd::config::builtin();
    let od = Arc::new(morphd::od::epos2());
    let sims = present
        .iter()
        .map(|&k| runner::spawn(BusPort::Memory(bus.port()), &config, Arc::clone(&od), &[n(k)]).0)
        .collect();
    let sdo = SdoConfig { timeout: Duration::from_millis(100), upload_retries: 1, ..SdoConfig::default() };
    (bus::spawn(BusPort::Memory(bus.port()), sdo).0, sims)
}

/// Every SDO download, NMT command or RPDO the master sent since `tap` was opened.
fn writes_sent(tap: &mut tokio::sync::mpsc::UnboundedReceiver<bus::Tapped>) -> Vec<String> {
    let mut out = Vec::new();
    while let Ok(t) = tap.try_recv() {
        let Some(f) = t.canopen() else { continue };
        if t.direction != TapDirection::Tx {
            continue;
        }
        let id = f.raw_id();
        let sdo_download = (0x601..=0x67F).contains(&id) && f.data().first().is_some_and(|b| b >> 5 <= 1);
        if sdo_download || id == 0 || (0x200..0x580).contains(&id) {
            out.push(format!("{f:?}"));
        }
    }
    out
}

#[tokio::test(start_paused = true)]
async fn verify_matches_after_commissioning_and_names_a_value_changed_behind_its_back() {
    let (h, _sims) = rig(&[1, 2, 3, 4]);
    let config = morphd::config::builtin();
    let od = Arc::new(morphd::od::epos2());
    // Fresh drives hold their defaults: every one differs.
    let before = verify(&h, &config, &od, &[]).await.unwrap();
    assert!(before.drives.iter().all(|d| !d.matches()), "{before}");
    let report = commission(&h, &config, &od, &Options::default(), &[]).await.unwrap();
    assert!(report.all_ok(), "{report}");
    let mut tap = h.tap().unwrap();
    let after = verify(&h, &config, &od, &[]).await.unwrap();
    assert!(after.all_match(), "{after}");
    assert!(after.drives.iter().all(|d| d.checked > 40), "every planned object is read: {after}");
    assert_eq!(writes_sent(&mut tap), Vec::<String>::new(), "verify writes nothing, sends no NMT and no RPDO");
    // Someone changes node 3's speed P gain behind morphd's back.
    h.write(n(3), SPEED_P, &Value::Signed(1000), DataType::Integer16).await.unwrap();
    let _ = writes_sent(&mut tap);
    let changed = verify(&h, &config, &od, &[]).await.unwrap();
    assert_eq!(writes_sent(&mut tap), Vec::<String>::new());
    assert!(!changed.all_match());
    let node3 = changed.drives.iter().find(|d| d.node == n(3)).unwrap();
    assert_eq!(node3.differences.len(), 1, "{changed}");
    let d = &node3.differences[0];
    assert_eq!(
        (d.object, d.drive.clone(), d.planned.clone()),
        (SPEED_P, Some(Value::Signed(1000)), Some(Value::Signed(1458)))
    );
    let si = d.si.expect("a gain is shown in SI too");
    assert!(si.unit.contains("A s/rad") && si.planned > si.drive.unwrap(), "{si:?}");
    let text = changed.to_string();
    assert!(text.contains("node 3 act3: 1 difference(s)") && text.contains("0x60F9:01"), "{text}");
    assert!(changed.drives.iter().filter(|d| d.node != n(3)).all(|d| d.matches()), "{changed}");
    let json = serde_json::to_value(&changed).unwrap();
    assert_eq!(json["drives"][2]["differences"][0]["object"], "0x60F9:01", "{json}");
}

#[tokio::test(start_paused = true)]
async fn a_tpdo_keeps_bit_30_and_a_drive_that_clears_it_still_matches() {
    let (h, _sims) = rig(&[1, 2, 3, 4]);
    let config = morphd::config::builtin();
    let od = Arc::new(morphd::od::epos2());
    let report = commission(&h, &config, &od, &Options::default(), &[]).await.unwrap();
    assert!(report.all_ok(), "{report}");
    let tpdo1 = ObjectIndex::new(0x1800, 1);
    // maxon's default and what morphd writes: 0x40000180 + node (no RTR on this PDO).
    assert_eq!(h.read(n(2), tpdo1, DataType::Unsigned32).await.unwrap(), Value::Unsigned(0x4000_0182));
    // A drive that keeps bit 30 clear holds the same PDO: bit 30 is not the plan's.
    h.write(n(2), tpdo1, &Value::Unsigned(0x182), DataType::Unsigned32).await.unwrap();
    let v = verify(&h, &config, &od, &[n(2)]).await.unwrap();
    assert!(v.all_match(), "{v}");
    assert_eq!(v.drives.len(), 1, "--nodes 2 verifies node 2 alone");
    // A TPDO switched off (bit 31) is a difference.
    h.write(n(2), tpdo1, &Value::Unsigned(0x8000_0182), DataType::Unsigned32).await.unwrap();
    let v = verify(&h, &config, &od, &[n(2)]).await.unwrap();
    assert_eq!(v.drives[0].differences.iter().map(|d| d.object).collect::<Vec<_>>(), vec![tpdo1], "{v}");
}

#[tokio::test(start_paused = true)]
async fn a_drive_that_does_not_answer_is_one_line_not_one_per_object() {
    let (h, _sims) = rig(&[1, 2, 3]);
    let config = morphd::config::builtin();
    let od = Arc::new(morphd::od::epos2());
    let v = verify(&h, &config, &od, &[]).await.unwrap();
    let node4 = v.drives.iter().find(|d| d.node == n(4)).unwrap();
    assert_eq!(node4.differences.len(), 1, "{v}");
    assert!(node4.differences[0].error.as_deref().unwrap().contains("no answer"), "{v}");
}

async fn wait_for(sup: &SupervisorHandle, secs: f64, cond: impl Fn(&Status) -> bool) -> Status {
    for _ in 0..(secs * 20.0) as usize {
        let s = sup.status();
        if cond(&s) {
            return s;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("condition not met in {secs} s: {:?}", sup.status());
}

fn start_options(accept_unverified: bool) -> StartOptions {
    StartOptions { commission: false, record: None, stop: None, wait_for_reset: false, accept_unverified }
}

#[tokio::test(start_paused = true)]
async fn run_without_commissioning_enables_nothing_while_a_drive_differs_and_the_reset_commissions_it() {
    let (h, _sims) = rig(&[1, 2, 3, 4]);
    let config = Arc::new(morphd::config::builtin());
    let od = Arc::new(morphd::od::epos2());
    let report = commission(&h, &config, &od, &Options::default(), &[]).await.unwrap();
    assert!(report.all_ok(), "{report}");
    h.write(n(2), SPEED_P, &Value::Signed(1000), DataType::Integer16).await.unwrap();
    let sup = supervisor::start(h.clone(), Arc::clone(&config), Arc::clone(&od), start_options(false)).await.unwrap();
    let s = sup.status();
    assert_eq!(s.mode, Mode::Estop);
    let cause = s.estop_cause.clone().unwrap();
    assert!(cause.contains("node(s) 2 differ from the commissioning plan"), "{cause}");
    let fault = s.drives[1].fault.clone().unwrap();
    assert!(fault.contains("0x60F9:01") && fault.contains("= 1000, plan 1458"), "{fault}");
    assert!(s.drives.iter().enumerate().all(|(i, d)| i == 1 || d.fault.is_none()), "{s:?}");
    // The verified drives run their feedback, none is enabled; the unverified one is
    // not even started (its PDOs may not be morphd's).
    let s = wait_for(&sup, 2.0, |s| s.drives.iter().filter(|d| d.feedback_samples > 0).count() == 3).await;
    assert!(s.drives.iter().all(|d| d.state != Some(State::OperationEnabled)), "{s:?}");
    assert_eq!(s.drives[1].feedback_samples, 0);
    assert!(sup.request(Request::Setpoint(vec![0.5; 4])).await.is_err(), "no set-point in E-stop");
    // The reset commissions node 2 with the plan, then enables every drive.
    sup.request(Request::Reset).await.unwrap();
    wait_for(&sup, 5.0, |s| {
        s.mode == Mode::Manual && s.drives.iter().all(|d| d.state == Some(State::OperationEnabled))
    })
    .await;
    assert_eq!(h.read(n(2), SPEED_P, DataType::Integer16).await.unwrap(), Value::Signed(1458));
}

#[tokio::test(start_paused = true)]
async fn accept_unverified_enables_a_drive_that_differs_and_says_so() {
    let (h, _sims) = rig(&[1, 2, 3, 4]);
    let config = Arc::new(morphd::config::builtin());
    let od = Arc::new(morphd::od::epos2());
    assert!(commission(&h, &config, &od, &Options::default(), &[]).await.unwrap().all_ok());
    h.write(n(4), SPEED_P, &Value::Signed(1000), DataType::Integer16).await.unwrap();
    let sup = supervisor::start(h.clone(), Arc::clone(&config), Arc::clone(&od), start_options(true)).await.unwrap();
    let s = wait_for(&sup, 2.0, |s| s.drives.iter().all(|d| d.state == Some(State::OperationEnabled))).await;
    assert_eq!(s.mode, Mode::Manual);
    assert!(
        s.events.iter().any(|e| e.message.contains("node 4: differs from the commissioning plan, enabled anyway")),
        "{:?}",
        s.events
    );
}

#[tokio::test(start_paused = true)]
async fn run_without_commissioning_on_drives_that_match_starts_as_before() {
    let (h, _sims) = rig(&[1, 2, 3, 4]);
    let config = Arc::new(morphd::config::builtin());
    let od = Arc::new(morphd::od::epos2());
    assert!(commission(&h, &config, &od, &Options::default(), &[]).await.unwrap().all_ok());
    let sup = supervisor::start(h.clone(), Arc::clone(&config), Arc::clone(&od), start_options(false)).await.unwrap();
    let s = wait_for(&sup, 2.0, |s| s.drives.iter().all(|d| d.state == Some(State::OperationEnabled))).await;
    assert_eq!(s.mode, Mode::Manual);
    assert!(s.events.iter().any(|e| e.message.starts_with("every drive verified against the commissioning plan")));
}

/// Commissioning writes what decides how the actuator moves and stops, and verify checks
/// it: the sensor polarity, the fault reaction, the lost-master reaction, the inputs.
#[tokio::test(start_paused = true)]
async fn commissioning_writes_and_verify_checks_the_sensor_the_reactions_and_the_inputs() {
    let (h, _sims) = rig(&[1, 2, 3, 4]);
    let mut config = morphd::config::builtin();
    config.mechanism.sensors.encoder = morphd::config::Polarity::Inverted;
    config.supervision.drive_on_master_lost = morphd::config::MasterLost::QuickStop;
    config.digital_inputs = vec![morphd::config::DigitalInput {
        pin: 5,
        function: morphd::config::InputFunction::PositiveLimitSwitch,
        active_low: true,
    }];
    let od = Arc::new(morphd::od::epos2());
    let at = ObjectIndex::new;
    let read = |node, index, sub, t| {
        let h = h.clone();
        async move { h.read(n(node), at(index, sub), t).await.unwrap().as_i128().unwrap() }
    };
    // A fresh drive has maxon's defaults: functions enabled 0xE3C7, executed 0x0008.
    assert_eq!(read(2, 0x2071, 2, DataType::Unsigned16).await, 0xE3C7);
    let report = commission(&h, &config, &od, &Options::default(), &[]).await.unwrap();
    assert!(report.all_ok(), "{report}");
    for node in 1..=4 {
        assert_eq!(read(node, 0x2210, 4, DataType::Unsigned16).await, 1, "encoder inverted");
        assert_eq!(read(node, 0x605E, 0, DataType::Integer16).await, 2, "fault reaction: quick stop ramp");
        assert_eq!(read(node, 0x6007, 0, DataType::Integer16).await, 3, "lost master: quick stop");
        assert_eq!(read(node, 0x2070, 5, DataType::Unsigned16).await, 1, "input 5: positive limit switch");
        for sub in [2, 3, 4] {
            assert_eq!(read(node, 0x2071, sub, DataType::Unsigned16).await, 0b10, "0x2071:{sub}");
        }
    }
    assert!(verify(&h, &config, &od, &[]).await.unwrap().all_match());
    // The same drives against the default configuration: the polarity, the reaction and
    // the inputs differ, each named.
    let default = morphd::config::builtin();
    let v = verify(&h, &default, &od, &[n(1)]).await.unwrap();
    let objects: Vec<String> = v.drives[0].differences.iter().map(|d| d.object.to_string()).collect();
    for o in ["0x2210:04", "0x6007:00", "0x2071:02", "0x2071:03", "0x2071:04"] {
        assert!(objects.iter().any(|x| x == o), "{o} not in {objects:?}");
    }
}
