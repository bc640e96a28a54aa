//! `morphd identify` on simulated drives whose true plant is not the model ([sim.plant]):
//! what it finds, that it stays inside its window, that it stops when told to or when the
//! skin runs away, and what it refuses. The library tests run on tokio's paused clock
//! (the drives and the master on one runtime, every interval exact whatever the machine's
//! load); the command-line test runs one drive in real time.

use std::path::Path;
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use morphd::bus::{self, BusHandle, BusPort, MemoryBus, TapDirection};
use morphd::canopen::sdo::SdoConfig;
use morphd::canopen::{NodeId, ObjectIndex};
use morphd::cia402::State;
use morphd::config::Config;
use morphd::daemon::commission::{Options as CommissionOptions, commission};
use morphd::daemon::identify::{IdentifyError, RECORD_PERIOD, Referencing, identify_drive};
use morphd::ident::plan::Options;
use morphd::od::{DataType, ObjectDictionary};
use morphd::sim::runner::{self, SimHandle};

/// The plant: inertia x 1.7, pitch 0.4 mm/rev (the model says 0.5), skin 45 N/mm
/// (the model says 30).
fn plant_config() -> Config {
    let mut c = morphd::config::builtin();
    c.sim.plant.inertia_kg_m2 = Some(c.motor.inertia_kg_m2 * 1.7);
    c.sim.plant.travel_mm_per_rev = Some(0.4);
    c.sim.plant.skin_stiffness_n_per_mm = Some(45.0);
    c
}

async fn rig(config: &Config, commissioned: bool) -> (BusHandle, SimHandle, Arc<ObjectDictionary>) {
    let bus = MemoryBus::new();
    let od = Arc::new(morphd::od::epos2());
    let nodes: Vec<NodeId> = config.drives.iter().map(|d| d.node_id).collect();
    let (sims, _) = runner::spawn(BusPort::Memory(bus.port()), config, Arc::clone(&od), &nodes);
    let (h, _) = bus::spawn(BusPort::Memory(bus.port()), SdoConfig::default());
    if commissioned {
        let report = commission(&h, config, &od, &CommissionOptions::default(), &[]).await.unwrap();
        assert!(report.all_ok(), "{report}");
    }
    h.start_heartbeat(config.network.master_node_id, Duration::from_millis(100)).unwrap();
    h.start_sync(RECORD_PERIOD).unwrap();
    (h, sims, od)
}

fn within(got: f64, want: f64, share: f64) -> bool {
    (got - want).abs() <= share * want
}

/// The Done-when: pitch within 5 %, inertia and skin stiffness within 15 % on all four
/// drives, every sample of every recording inside the window, and the 95 % intervals
/// holding the truth for what the fits resolve (pitch, inertia).
#[tokio::test(start_paused = true)]
async fn identify_finds_the_true_plant_of_four_drives_and_stays_in_its_window() {
    let config = plant_config();
    let (h, _sims, od) = rig(&config, true).await;
    let opts = Options::defaults(&config);
    for d in &config.drives {
        let stop = Arc::new(AtomicBool::new(false));
        let got = identify_drive(&h, &config, &od, d, &opts, Referencing::HomeHere, stop).await.unwrap();
        let pitch = got.statics.travel_mm_per_rev.value;
        let skin = got.statics.skin_stiffness_n_per_mm.value;
        let inertia = got.dynamics.inertia_kg_m2.value;
        assert!(within(pitch, 0.4, 0.05), "node {}: pitch {pitch}", d.node_id);
        assert!(within(skin, 45.0, 0.15), "node {}: skin {skin}", d.node_id);
        assert!(within(inertia, 5.95e-6, 0.15), "node {}: inertia {inertia}", d.node_id);
        assert!(got.statics.travel_mm_per_rev.contains(0.4), "node {}: {:?}", d.node_id, got.statics);
        let skin0 = got.samples[0].skin_mm;
        let worst = got.samples.iter().map(|s| (s.skin_mm - skin0).abs()).fold(0.0, f64::max);
        assert!(worst <= opts.window_mm, "node {}: {worst} mm from the start", d.node_id);
        assert!(got.peak_current_a <= opts.max_current_a, "node {}: {} A", d.node_id, got.peak_current_a);
        assert!(got.samples.len() > 5000, "{}", got.samples.len());
    }
}

/// A stop signal in the first fast move, at speed: the drive is quick-stopped and
/// disabled, and what identify changed is given back (TPDO2 invalid as the plan has it,
/// profile position mode, the configured profile velocity).
#[tokio::test(start_paused = true)]
async fn a_stop_signal_quick_stops_the_drive_and_gives_back_what_was_changed() {
    let config = plant_config();
    let (h, sims, od) = rig(&config, true).await;
    let node = config.drives[0].node_id;
    let stop = Arc::new(AtomicBool::new(false));
    let mut tap = h.tap().unwrap();
    let flag = Arc::clone(&stop);
    // 50 ms into the first fast move: after the SDO write of a profile acceleration above
    // 5,000 rpm/s (the slow moves use 20 x 75 rpm/s), 50 TPDO2s.
    tokio::spawn(async move {
        let mut fast_from = None;
        let mut seen = 0u32;
        while let Some(t) = tap.recv().await {
            let Some(f) = t.canopen() else { continue };
            let (id, d) = (f.raw_id(), f.data());
            let sdo_to_node = t.direction == TapDirection::Tx && id == 0x600 + u16::from(node.get());
            if sdo_to_node && d.len() == 8 && d[0] == 0x23 && d[1..4] == [0x83, 0x60, 0] {
                let v = u32::from_le_bytes([d[4], d[5], d[6], d[7]]);
                if v > 5000 && fast_from.is_none() {
                    fast_from = Some(seen);
                }
            }
            if t.direction == TapDirection::Rx && id == 0x280 + u16::from(node.get()) {
                seen += 1;
                if fast_from.is_some_and(|f| seen == f + 50) {
                    flag.store(true, Ordering::SeqCst);
                }
            }
        }
    });
    let e =
        identify_drive(&h, &config, &od, &config.drives[0], &Options::defaults(&config), Referencing::HomeHere, stop)
            .await
            .unwrap_err();
    assert!(matches!(e, IdentifyError::Interrupted { .. }), "{e}");
    let snap = sims.snapshot(node).await.unwrap();
    assert_eq!(snap.state, State::SwitchOnDisabled, "{snap:?}");
    // Stopped from the fast moves' speed on a quick stop ramp matched to them: inside the
    // window (it was homed at 0, the skin at 0).
    assert!(snap.skin_mm.abs() <= 0.3, "{snap:?}");
    let read = |i, s, t| {
        let h = h.clone();
        async move { h.read(node, ObjectIndex::new(i, s), t).await.unwrap().as_i128().unwrap() }
    };
    assert_ne!(read(0x1801, 1, DataType::Unsigned32).await & 0x8000_0000, 0, "TPDO2 invalid again");
    assert_eq!(read(0x6060, 0, DataType::Integer8).await, 1);
    assert_eq!(read(0x6081, 0, DataType::Unsigned32).await, i128::from(config.profile.velocity_rpm));
    assert_eq!(read(0x6085, 0, DataType::Unsigned32).await, i128::from(config.profile.quick_stop_deceleration_rpm_s));
}

/// A hardware E-stop (a quick-stop input, as `[[digital_inputs]]` wires it) in the middle of
/// the slow moves: the drive stops by itself, identify sees it leave operation enabled,
/// names it and gives the drive back; it moves no more.
#[tokio::test(start_paused = true)]
async fn a_hardware_quick_stop_ends_the_identification_with_the_reason() {
    let mut config = plant_config();
    config.digital_inputs = vec![morphd::config::DigitalInput {
        pin: 6,
        function: morphd::config::InputFunction::QuickStop,
        active_low: false,
    }];
    let (h, sims, od) = rig(&config, true).await;
    let node = config.drives[3].node_id;
    let mut tap = h.tap().unwrap();
    let handle = sims.clone();
    // 1,500 TPDO2s in (the slow moves), the input goes high.
    tokio::spawn(async move {
        let mut seen = 0u32;
        while let Some(t) = tap.recv().await {
            if t.direction == TapDirection::Rx
                && t.canopen().is_some_and(|f| f.raw_id() == 0x280 + u16::from(node.get()))
            {
                seen += 1;
                if seen == 1500 {
                    handle.inject(node, morphd::model::faults::Fault::parse("input:6:high").unwrap());
                }
            }
        }
    });
    let stop = Arc::new(AtomicBool::new(false));
    let e =
        identify_drive(&h, &config, &od, &config.drives[3], &Options::defaults(&config), Referencing::HomeHere, stop)
            .await
            .unwrap_err();
    assert!(matches!(e, IdentifyError::DriveStopped { .. }), "{e}");
    assert!(e.to_string().contains("left operation enabled by itself"), "{e}");
    let before = sims.snapshot(node).await.unwrap();
    tokio::time::sleep(Duration::from_millis(500)).await;
    let after = sims.snapshot(node).await.unwrap();
    assert_ne!(after.state, State::OperationEnabled, "{after:?}");
    assert!((after.position_mm - before.position_mm).abs() < 1e-3, "{before:?} {after:?}");
    assert!(after.skin_mm.abs() <= 0.3, "{after:?}");
}

/// A pitch five times the configured one makes the probe's quarter window more than the
/// window: the guard stops the drive before the edge by its braking distance, and it
/// comes to rest inside the window.
#[tokio::test(start_paused = true)]
async fn a_skin_that_runs_past_the_window_is_stopped_inside_it() {
    let mut config = plant_config();
    config.sim.plant.travel_mm_per_rev = Some(2.5);
    let (h, sims, od) = rig(&config, true).await;
    let node = config.drives[1].node_id;
    let opts = Options::defaults(&config);
    let stop = Arc::new(AtomicBool::new(false));
    let e = identify_drive(&h, &config, &od, &config.drives[1], &opts, Referencing::HomeHere, stop).await.unwrap_err();
    assert!(e.to_string().contains("would brake") && e.to_string().contains("the window is 0.3 mm"), "{e}");
    // It stood at 0 (homed there): where the skin came to rest.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let snap = sims.snapshot(node).await.unwrap();
    assert!(snap.skin_mm.abs() <= opts.window_mm, "{snap:?}");
    assert_eq!(snap.state, State::SwitchOnDisabled, "{snap:?}");
}

/// Not referenced, in fault, or with no room for its window: refused with the reason,
/// and nothing enabled.
#[tokio::test(start_paused = true)]
async fn drives_that_cannot_be_identified_are_refused_with_the_reason() {
    let mut config = plant_config();
    config.drives[2].travel_min_mm = -0.5;
    let (h, sims, od) = rig(&config, true).await;
    let opts = Options::defaults(&config);
    let go = |i: usize, referencing| {
        let (h, config, od) = (h.clone(), config.clone(), Arc::clone(&od));
        async move {
            let stop = Arc::new(AtomicBool::new(false));
            identify_drive(&h, &config, &od, &config.drives[i], &opts, referencing, stop).await.unwrap_err().to_string()
        }
    };
    let e = go(0, Referencing::Require).await;
    assert!(e.contains("not referenced") && e.contains("--home"), "{e}");
    sims.inject(config.drives[1].node_id, morphd::model::faults::Fault::parse("emcy:0x8611").unwrap());
    tokio::time::sleep(Duration::from_millis(20)).await;
    let e = go(1, Referencing::HomeHere).await;
    assert!(e.contains("in fault"), "{e}");
    let e = go(2, Referencing::HomeHere).await;
    assert!(e.contains("outside its travel window") && e.contains("travel -0.5 .. 3 mm"), "{e}");
    for d in &config.drives[..3] {
        let snap = sims.snapshot(d.node_id).await.unwrap();
        assert_ne!(snap.state, State::OperationEnabled, "{snap:?}");
    }
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// The command as a user runs it, on one drive of the in-process bus: the JSON contract,
/// the recording inside the window, and a written configuration whose gains pass
/// `morphd gains`.
#[test]
fn the_command_measures_records_and_writes_a_configuration_that_passes_the_gain_check() {
    let dir = tempfile::tempdir().unwrap();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let text_of = std::fs::read_to_string(root.join("configs/wing.toml")).unwrap();
    let with_plant = text_of
        .replace("# [sim.plant]", "[sim.plant]")
        .replace("# inertia_kg_m2 = 5.95e-6", "inertia_kg_m2 = 5.95e-6")
        .replace("# travel_mm_per_rev = 0.4", "travel_mm_per_rev = 0.4")
        .replace("# skin_stiffness_n_per_mm = 45.0", "skin_stiffness_n_per_mm = 45.0");
    assert_ne!(with_plant, text_of);
    let config = dir.path().join("rig.toml");
    std::fs::write(&config, with_plant).unwrap();
    std::fs::copy(root.join("configs/flight-cases.csv"), dir.path().join("flight-cases.csv")).unwrap();
    let (rec, out) = (dir.path().join("rec"), dir.path().join("measured.toml"));
    let run = Command::new(env!("CARGO_BIN_EXE_morphd"))
        .args(["identify", "--bus", "mem", "--home", "--commission", "--nodes", "3", "--json"])
        .arg("--config")
        .arg(&config)
        .arg("--record")
        .arg(&rec)
        .arg("--write-config")
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(0), "{}", text(&run.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let list = doc.as_array().unwrap();
    assert_eq!(list.len(), 1);
    let d = &list[0];
    assert_eq!(d["node"], 3);
    for key in [
        "travel_mm_per_rev",
        "inertia_kg_m2",
        "friction_nm_s_per_rad",
        "skin_stiffness_n_per_mm",
        "coulomb_friction_nm",
    ] {
        let v = d[key]["value"].as_f64().unwrap_or_else(|| panic!("{key} in {d}"));
        let ci = d[key]["ci95"].as_array().unwrap();
        let (lo, hi) = (ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap());
        assert!(lo <= v && v <= hi, "{key}: {v} in {lo} .. {hi}");
    }
    assert!(within(d["travel_mm_per_rev"]["value"].as_f64().unwrap(), 0.4, 0.05), "{d}");
    assert!(within(d["inertia_kg_m2"]["value"].as_f64().unwrap(), 5.95e-6, 0.15), "{d}");
    assert!(within(d["skin_stiffness_n_per_mm"]["value"].as_f64().unwrap(), 45.0, 0.15), "{d}");
    // The recording: every row inside the window of the first.
    let csv = std::fs::read_to_string(rec.join("node-3.csv")).unwrap();
    let skin: Vec<f64> = csv.lines().skip(1).map(|l| l.rsplit(',').next().unwrap().parse().unwrap()).collect();
    assert!(skin.len() > 5000);
    assert!(
        skin.iter().all(|y| (y - skin[0]).abs() <= 0.3),
        "{:?}",
        skin.iter().fold(0.0f64, |m, y| m.max((y - skin[0]).abs()))
    );
    assert!(std::fs::read_to_string(rec.join("identify.html")).unwrap().contains("<svg"));
    // The written configuration: the measured pitch, and gains that pass.
    let written = morphd::config::load(&out).unwrap();
    assert!(within(written.mechanism.travel_mm_per_rev, 0.4, 0.05));
    assert!(within(written.motor.inertia_kg_m2, 5.95e-6, 0.15));
    let gains = Command::new(env!("CARGO_BIN_EXE_morphd")).arg("gains").arg("--config").arg(&out).output().unwrap();
    assert_eq!(gains.status.code(), Some(0), "{}{}", text(&gains.stdout), text(&gains.stderr));
    // Not over the configuration it reads.
    let same = Command::new(env!("CARGO_BIN_EXE_morphd"))
        .args(["identify", "--bus", "mem", "--write-config"])
        .arg(&config)
        .arg("--config")
        .arg(&config)
        .output()
        .unwrap();
    assert_ne!(same.status.code(), Some(0));
    assert!(text(&same.stderr).contains("that is the configuration being read"), "{}", text(&same.stderr));
}

/// Fresh simulated drives do not hold the configuration's commissioning: without
/// --commission every one is refused, nothing moved, exit 3.
#[test]
fn uncommissioned_drives_are_refused_and_the_exit_code_says_so() {
    let run = Command::new(env!("CARGO_BIN_EXE_morphd"))
        .args(["identify", "--bus", "mem", "--home", "--json"])
        .current_dir(std::env::temp_dir())
        .output()
        .unwrap();
    assert_eq!(run.status.code(), Some(3), "{}", text(&run.stderr));
    let doc: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    for d in doc.as_array().unwrap() {
        assert!(d["error"].as_str().unwrap().contains("commission it first, or give --commission"), "{d}");
    }
    assert_eq!(doc.as_array().unwrap().len(), 4);
}

/// SIGTERM to the command while a drive moves (waited for on its log, not on a clock):
/// exit 4, the drive named as quick-stopped and disabled.
#[test]
fn sigterm_stops_the_command_with_exit_4() {
    use std::io::{BufRead, BufReader};
    use std::process::Stdio;
    let mut child = Command::new(env!("CARGO_BIN_EXE_morphd"))
        .args(["identify", "--bus", "mem", "--home", "--commission", "--nodes", "2"])
        .current_dir(std::env::temp_dir())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut err = BufReader::new(child.stderr.take().unwrap());
    let mut seen = String::new();
    loop {
        let mut line = String::new();
        assert!(err.read_line(&mut line).unwrap() > 0, "the log ended before the probe: {seen}");
        seen.push_str(&line);
        if line.contains("probe: pitch") {
            break;
        }
    }
    let pid = i32::try_from(child.id()).unwrap();
    // SAFETY: kill(2) on our own child's pid.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut err, &mut rest).unwrap();
    let out = child.wait_with_output().unwrap();
    assert_eq!(out.status.code(), Some(4), "{seen}{rest}");
    assert!(
        text(&out.stdout).contains("interrupted by a stop signal: the drive was quick-stopped and disabled"),
        "{}",
        text(&out.stdout)
    );
}
