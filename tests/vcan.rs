//! The SocketCAN lane: the same scenarios on a real kernel vcan interface, in separate
//! processes, with can-utils and python-canopen as independent peers. Needs the `vcan`
//! feature and vcan0/vcan1 up; `scripts/vcan-test.sh` provides both (natively, or in a
//! VM). Run with `--test-threads=1`: the tests share the interfaces.
#![cfg(feature = "vcan")]

#[path = "common/stop_trials.rs"]
mod stop_trials;

use stop_trials::http;

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

fn iface() -> String {
    std::env::var("MORPHD_VCAN").unwrap_or_else(|_| "vcan0".into())
}

fn iface2() -> String {
    std::env::var("MORPHD_VCAN2").unwrap_or_else(|_| "vcan1".into())
}

fn exe() -> &'static str {
    env!("CARGO_BIN_EXE_morphd")
}

/// A child process that is killed when the test ends, pass or fail.
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// The lane's configuration: configs/wing.toml with the timing relaxed for a software-
/// emulated VM (a slow guest must not look like a lost heartbeat or a dead drive).
fn lane_config() -> &'static str {
    static PATH: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    PATH.get_or_init(|| {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let text = morphd::config::WING_TOML
            // A software-emulated guest on a noisy host stalls for over a second at times
            // (seen: 1.0-1.2 s, every peer at once): 3 s budgets.
            .replace("heartbeat_loss_factor = 3", "heartbeat_loss_factor = 30")
            .replace("sdo_timeout_ms = 200", "sdo_timeout_ms = 3000")
            .replace("host_feedback_timeout_ms = 100", "host_feedback_timeout_ms = 1000")
            .replace("setpoint_ack_timeout_ms = 250", "setpoint_ack_timeout_ms = 2000")
            .replace(
                "flight_cases = \"flight-cases.csv\"",
                &format!("flight_cases = {:?}", root.join("configs/flight-cases.csv")),
            );
        let path = std::env::temp_dir().join(format!("morphd-lane-{}.toml", std::process::id()));
        std::fs::write(&path, text).unwrap();
        morphd::config::load(&path).expect("the lane's configuration is valid");
        path.to_string_lossy().into_owned()
    })
}

/// `morphd SUBCOMMAND --config LANE ARGS...`
fn with_config<'a>(args: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec![args[0], "--config", lane_config()];
    v.extend_from_slice(&args[1..]);
    v
}

fn morphd(args: &[&str]) -> Output {
    Command::new(exe()).args(with_config(args)).output().unwrap()
}

fn spawn_morphd(args: &[&str], dir: &Path) -> Proc {
    spawn(exe(), &with_config(args), dir)
}

fn spawn(program: &str, args: &[&str], dir: &Path) -> Proc {
    let child = Command::new(program).args(args).current_dir(dir).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn();
    Proc(child.unwrap_or_else(|e| panic!("starting {program}: {e}")))
}

/// Reads a child's stderr to its end on a thread of its own: a pipe nobody reads fills
/// (64 KiB) and then blocks the child's next log line, and with it the child.
fn drain_stderr(p: &mut Proc) {
    if let Some(mut e) = p.0.stderr.take() {
        std::thread::spawn(move || std::io::copy(&mut e, &mut std::io::sink()));
    }
}

fn sim(nodes: &str, dir: &Path) -> Proc {
    let mut p = spawn_morphd(&["sim", "--bus", &iface(), "--nodes", nodes], dir);
    drain_stderr(&mut p);
    std::thread::sleep(Duration::from_millis(500));
    p
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn signal(p: &Proc, sig: &str) {
    let status = Command::new("kill").args([&format!("-{sig}"), &p.0.id().to_string()]).status().unwrap();
    assert!(status.success());
}

/// Starts `morphd run` on the lane's interface; returns it and its API address.
fn start_run(extra: &[&str], dir: &Path) -> (Proc, String) {
    start_run_with(lane_config(), extra, dir)
}

/// As `start_run`, with the configuration `config`.
fn start_run_with(config: &str, extra: &[&str], dir: &Path) -> (Proc, String) {
    start_run_env(config, extra, dir, &[])
}

/// As `start_run_with`, with these environment variables set.
fn start_run_env(config: &str, extra: &[&str], dir: &Path, env: &[(&str, &str)]) -> (Proc, String) {
    let bus = iface();
    let mut args = vec!["run", "--config", config, "--bus", bus.as_str(), "--listen", "127.0.0.1:0"];
    args.extend_from_slice(extra);
    let child = Command::new(exe())
        .args(&args)
        .envs(env.iter().copied())
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn();
    let mut run = Proc(child.unwrap_or_else(|e| panic!("starting morphd run: {e}")));
    drain_stderr(&mut run);
    let mut lines = BufReader::new(run.0.stdout.take().unwrap()).lines();
    let addr = loop {
        let line = lines.next().expect("run printed its API address").unwrap();
        if let Some(rest) = line.strip_prefix("control API on http://") {
            break rest.trim_end_matches("/api/status").to_string();
        }
    };
    // Keep reading, so the daemon never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    (run, addr)
}

/// Flight-case mode, case 19, and every LVDT within 0.05 mm of it (90 s at most).
fn flight_case_19_converges(addr: &str) {
    let (code, body) = http(addr, "POST", "/api/mode", Some(r#"{"mode": "flight_case"}"#));
    assert_eq!(code, 200, "{body}: {}", http(addr, "GET", "/api/status", None).1);
    assert_eq!(http(addr, "POST", "/api/flight-case", Some(r#"{"id": 19}"#)).0, 200);
    let (_, table) = http(addr, "GET", "/api/flight-cases", None);
    let case = table["cases"].as_array().unwrap().iter().find(|c| c["id"] == 19).unwrap().clone();
    let dy: Vec<f64> = case["dy_mm"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
    wait_json(addr, 90, |s| {
        s["drives"].as_array().is_some_and(|d| {
            d.iter().zip(&dy).all(|(d, want)| d["lvdt_mm"].as_f64().is_some_and(|l| (l - want).abs() <= 0.05))
        })
    });
}

fn wait_json(addr: &str, secs: u64, cond: impl Fn(&serde_json::Value) -> bool) -> serde_json::Value {
    stop_trials::wait_status(addr, secs, "the awaited status", cond)
}

#[test]
fn commission_and_sdo_against_a_sim_process_with_candump_capture() {
    let dir = tempfile::tempdir().unwrap();
    let _sim = sim("1,2,3,4", dir.path());
    let dump = spawn("candump", &["-l", &iface()], dir.path());
    std::thread::sleep(Duration::from_millis(200));
    let o = morphd(&["commission", "--bus", &iface(), "--json"]);
    assert!(o.status.success(), "{}\n{}", text(&o.stdout), text(&o.stderr));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(report["drives"].as_array().unwrap().iter().all(|d| d["outcome"]["status"] == "ok"), "{report}");
    let o = morphd(&["commission", "--bus", &iface(), "--json"]);
    let again: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(
        again["drives"].as_array().unwrap().iter().all(|d| d["written"] == 0),
        "second run changes nothing: {again}"
    );
    let o = morphd(&["sdo", "--bus", &iface(), "--node", "2", "read", "0x60F9", "1"]);
    assert!(text(&o.stdout).contains("= 1458"), "{}", text(&o.stdout));
    let o = morphd(&["sdo", "--bus", &iface(), "--node", "2", "write", "0x6410", "5", "u16", "6000"]);
    assert!(text(&o.stderr).contains("above the high limit"), "{}", text(&o.stderr));
    std::thread::sleep(Duration::from_millis(200));
    signal(&dump, "INT");
    std::thread::sleep(Duration::from_millis(300));
    // candump -l wrote candump-<date>.log; the project's reader reads all of it.
    let log = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .find(|p| p.file_name().unwrap().to_string_lossy().starts_with("candump-"))
        .expect("a candump log");
    let records =
        morphd::bus::candump::read_all(BufReader::new(std::fs::File::open(&log).unwrap()), &log.display().to_string())
            .unwrap();
    let sdo_requests = records.iter().filter(|r| (0x601..=0x604).contains(&r.frame.raw_id())).count();
    let sdo_replies = records.iter().filter(|r| (0x581..=0x584).contains(&r.frame.raw_id())).count();
    // Retries and aborts after a slow reply (a loaded VM) make the counts differ a little;
    // what matters is that the capture holds the whole exchange with every drive.
    assert!(sdo_requests > 100 && sdo_replies > 100, "{sdo_requests} requests, {sdo_replies} replies");
    for node in 1..=4u16 {
        let acks = records
            .iter()
            .filter(|r| r.frame.raw_id() == 0x580 + node && r.frame.data().first() == Some(&0x60))
            .count();
        assert!(acks > 10, "node {node}: {acks} download acknowledgements captured");
    }
    let lines = std::fs::read_to_string(&log).unwrap().lines().filter(|l| !l.trim().is_empty()).count();
    assert_eq!(records.len(), lines, "every candump line read");
}

#[test]
fn flight_case_end_to_end_then_a_killed_sim_is_detected_and_the_run_replays() {
    let dir = tempfile::tempdir().unwrap();
    let record = dir.path().join("rec");
    let sim = sim("1,2,3,4", dir.path());
    let (mut run, addr) = start_run(&["--record", record.to_str().unwrap()], dir.path());
    flight_case_19_converges(&addr);
    // One master per interface: while run holds it, another morphd is refused by name,
    // and goes ahead with --force (a read: run itself sends no SDO while supervising).
    let o = morphd(&["sdo", "--bus", &iface(), "--node", "2", "read", "0x1000", "0"]);
    assert!(!o.status.success(), "{}", text(&o.stdout));
    assert!(text(&o.stderr).contains("is in use by another morphd"), "{}", text(&o.stderr));
    assert!(text(&o.stderr).contains(": morphd run"), "{}", text(&o.stderr));
    let o = morphd(&["sdo", "--bus", &iface(), "--force", "--node", "2", "read", "0x1000", "0"]);
    assert!(o.status.success(), "{}", text(&o.stderr));
    // The sim process dies: the daemon sees the feedback TPDOs stop or the heartbeats
    // stop (30 periods in the lane, 3 s), or the handshake of a trim set-point in flight
    // stall (2 s in the lane), whichever comes first, and quick-stops.
    drop(sim);
    // The first drive's fault stands the E-stop; the others' come within a heartbeat
    // period or a feedback check of it: wait for every drive's.
    let s = wait_json(&addr, 30, |s| {
        s["mode"] == "estop" && s["drives"].as_array().unwrap().iter().all(|d| d["fault"].is_string())
    });
    assert!(
        s["drives"].as_array().unwrap().iter().all(|d| d["fault"]
            .as_str()
            .is_some_and(|f| f.contains("heartbeat lost") || f.contains("feedback lost") || f.contains("set-point"))),
        "{s}"
    );
    signal(&run, "TERM");
    let status = run.0.wait().unwrap();
    assert!(status.success(), "SIGTERM ends the run cleanly");
    // canplayer accepts the project's own log and replays it onto the second interface,
    // where the daemon's decoder (morphd monitor) reads it back.
    let log = record.join("bus.log");
    let recorded =
        morphd::bus::candump::read_all(BufReader::new(std::fs::File::open(&log).unwrap()), "bus.log").unwrap();
    let tpdos = recorded.iter().filter(|r| (0x181..=0x184).contains(&r.frame.raw_id())).count();
    assert!(tpdos > 100);
    let count = recorded.len().to_string();
    let mut monitor = spawn_morphd(&["monitor", "--bus", &iface2(), "--seconds", "120", "--count", &count], dir.path());
    let mut ready = String::new();
    let mut monitor_err = BufReader::new(monitor.0.stderr.take().unwrap());
    monitor_err.read_line(&mut ready).unwrap();
    assert!(ready.contains("listening on"), "{ready}");
    // Read the monitor's output as it comes: a full pipe would stall it and the kernel
    // would drop frames from its socket's receive queue.
    let mut stdout = monitor.0.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut out = String::new();
        stdout.read_to_string(&mut out).unwrap();
        out
    });
    let map = format!("{}={}", iface2(), iface());
    let play = Command::new("canplayer").args(["-I", log.to_str().unwrap(), &map]).output().unwrap();
    assert!(play.status.success(), "canplayer refused our log: {}", text(&play.stderr));
    // The replay is over: give the monitor a moment for the last frames, then stop it
    // (it would wait for --count frames, and a burst of commissioning frames can overflow
    // its socket's queue in a slow guest: its stderr then says how many the kernel dropped).
    std::thread::sleep(Duration::from_secs(2));
    // (It may have ended by itself, having seen every frame.)
    let _ = Command::new("kill").args(["-TERM", &monitor.0.id().to_string()]).status();
    let out = reader.join().unwrap();
    let status = monitor.0.wait().unwrap();
    let mut rest = String::new();
    let _ = monitor_err.read_to_string(&mut rest);
    let decoded = out.lines().filter(|l| l.contains(" TPDO1: ")).count();
    assert_eq!(
        decoded,
        tpdos,
        "every recorded TPDO replayed and decoded; monitor {status}, stderr: {rest}\nstdout (head): {}",
        out.lines().take(20).collect::<Vec<_>>().join("\n")
    );
}

/// The paper's Fig. 7 over a real kernel's CAN: the drives (sim processes) in velocity
/// mode, the position loop closed by `morphd run` on the LVDT at every SYNC.
#[test]
fn flight_case_19_in_host_cascade_over_socketcan() {
    let dir = tempfile::tempdir().unwrap();
    let _sim = sim("1,2,3,4", dir.path());
    let (run, addr) = start_run(&["--strategy", "host_cascade"], dir.path());
    flight_case_19_converges(&addr);
    let (_, s) = http(&addr, "GET", "/api/status", None);
    assert!(s["drives"].as_array().unwrap().iter().all(|d| d["fault"].is_null()), "{s}");
    signal(&run, "TERM");
}

#[test]
fn python_canopen_talks_to_the_simulated_drive() {
    let python = std::env::var("MORPHD_PYTHON")
        .expect("MORPHD_PYTHON: a python with python-canopen (scripts/vcan-test.sh makes one)");
    let dir = tempfile::tempdir().unwrap();
    let _sim = sim("5", dir.path());
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let o = Command::new(python)
        .arg(root.join("tests/peer/canopen_peer.py"))
        .args([&iface(), root.join("od/epos2.eds").to_str().unwrap(), "5"])
        .output()
        .unwrap();
    println!("{}", text(&o.stdout));
    assert!(o.status.success(), "{}\n{}", text(&o.stdout), text(&o.stderr));
    assert!(text(&o.stdout).contains("all checks passed"));
}

/// The first number after `= ` in a `morphd sdo read` line.
fn read_value(node: u8, index: &str, sub: &str) -> u64 {
    let o = morphd(&["sdo", "--bus", &iface(), "--node", &node.to_string(), "read", index, sub]);
    let out = text(&o.stdout);
    assert!(o.status.success(), "{out}{}", text(&o.stderr));
    out.split("= ")
        .nth(1)
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("{out}"))
}

#[test]
fn the_drives_stop_by_themselves_when_the_daemon_is_killed() {
    let dir = tempfile::tempdir().unwrap();
    let _sim = sim("1,2,3,4", dir.path());
    let (mut run, addr) = start_run(&[], dir.path());
    assert_eq!(http(&addr, "POST", "/api/setpoint", Some(r#"{"dy_mm": [1.0, 1.0, 1.0, 1.0]}"#)).0, 200);
    std::thread::sleep(Duration::from_millis(500));
    signal(&run, "KILL");
    let _ = run.0.wait();
    // Consumer time: 100 ms x 30 in the lane's configuration; then the drives fault
    // with a heartbeat error. Waited for (an event, up to 30 s), not slept.
    for node in 1..=4u8 {
        let t0 = std::time::Instant::now();
        let sw = loop {
            let sw = read_value(node, "0x6041", "0");
            if sw & 0x0008 != 0 || t0.elapsed() > Duration::from_secs(30) {
                break sw;
            }
            std::thread::sleep(Duration::from_millis(200));
        };
        assert!(sw & 0x0008 != 0, "node {node} not in fault: statusword 0x{sw:04X}");
        assert_eq!(read_value(node, "0x1003", "1") & 0xFFFF, 0x8130, "node {node}: last error");
    }
}

fn ip_link(state: &str) {
    let o = Command::new("ip").args(["link", "set", &iface(), state]).output().unwrap();
    assert!(o.status.success(), "ip link set {} {state}: {}", iface(), text(&o.stderr));
}

/// Brings vcan0 back up whatever the test does, so later tests find it up.
struct LinkUp;

impl Drop for LinkUp {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["link", "set", &iface(), "up"]).status();
    }
}

/// `ip link set vcan0 down` under `morphd run` (and under the sim process), then up:
/// the daemon shows the bus and every drive faulted and refuses setpoints while it is
/// down, reopens the interface by itself, re-commissions the drives, waits for a reset,
/// and wants them homed before they move.
#[test]
fn vcan0_taken_down_under_morphd_run_and_brought_back() {
    let dir = tempfile::tempdir().unwrap();
    let _sim = sim("1,2,3,4", dir.path());
    let (mut run, addr) = start_run(&[], dir.path());
    let _up = LinkUp;
    wait_json(&addr, 30, |s| s["drives"].as_array().unwrap().iter().all(|d| d["state"] == "operation_enabled"));
    ip_link("down");
    let s = wait_json(&addr, 5, |s| s["bus"]["up"] == false);
    assert_eq!(s["mode"], "estop", "{s}");
    assert!(s["bus"]["down_reason"].as_str().unwrap().contains("os error 100"), "{s}");
    assert!(
        s["drives"]
            .as_array()
            .unwrap()
            .iter()
            .all(|d| d["fault"].as_str().unwrap().contains("down") && d["state"].is_null()),
        "{s}"
    );
    let (code, body) = http(&addr, "POST", "/api/setpoint", Some(r#"{"dy_mm": [0.2, 0.2, 0.2, 0.2]}"#));
    assert_eq!(code, 503, "{body}");
    assert!(body["error"].as_str().unwrap().contains("is down"), "{body}");
    std::thread::sleep(Duration::from_secs(1));
    ip_link("up");
    let s = wait_json(&addr, 10, |s| s["bus"]["up"] == true);
    assert_eq!(s["bus"]["outages"], 1, "{s}");
    wait_json(&addr, 60, |s| {
        s["log"].as_array().unwrap().iter().any(|l| l.as_str().unwrap().contains("they stay disabled until"))
    });
    let (code, body) = http(&addr, "POST", "/api/reset", Some("{}"));
    assert_eq!(code, 200, "{body}");
    wait_json(&addr, 30, |s| s["drives"].as_array().unwrap().iter().all(|d| d["state"] == "operation_enabled"));
    let (code, body) = http(&addr, "POST", "/api/setpoint", Some(r#"{"dy_mm": [0.2, 0.2, 0.2, 0.2]}"#));
    assert_eq!(code, 409, "not referenced after an outage: {body}");
    assert_eq!(http(&addr, "POST", "/api/mode", Some(r#"{"mode": "homing"}"#)).0, 200);
    let (code, body) = http(&addr, "POST", "/api/setpoint", Some(r#"{"dy_mm": [0.2, 0.2, 0.2, 0.2]}"#));
    assert_eq!(code, 200, "{body}");
    signal(&run, "TERM");
    assert!(run.0.wait().unwrap().success());
}

/// The kernel's drop counter (SO_RXQ_OVFL): a socket with a small receive buffer that
/// is not read during a flood loses frames in the kernel; morphd counts exactly those
/// (received + dropped = sent), and its link reports them as an event.
#[test]
fn frames_dropped_in_the_kernel_are_counted() {
    use morphd::bus::link::{Input, Link};
    use morphd::bus::socketcan::SocketCanPort;
    use morphd::canopen::{CobId, Frame};
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    rt.block_on(async {
        let rx = SocketCanPort::open(&iface()).unwrap();
        rx.set_receive_buffer(4096).unwrap();
        let tx = SocketCanPort::open(&iface()).unwrap();
        let sent = 3000u32;
        for k in 0..sent {
            tx.send(Frame::new(CobId::new(0x181).unwrap(), &k.to_le_bytes()).unwrap()).await.unwrap();
        }
        let mut link = Link::new(morphd::bus::BusPort::SocketCan(rx));
        let mut received = 0u32;
        let mut reported = None;
        let mut marker_sent = false;
        loop {
            match tokio::time::timeout(Duration::from_millis(300), link.recv()).await {
                Ok(input) => match input.unwrap() {
                    Input::Frame(f) if f.raw_id() == 0x7FF => break,
                    Input::Frame(_) => received += 1,
                    Input::Link(morphd::bus::LinkEvent::KernelDrops { total, .. }) => reported = Some(total),
                    other => panic!("{other:?}"),
                },
                // Drained: the count comes with the next frame queued after the drops.
                Err(_) if !marker_sent => {
                    marker_sent = true;
                    tx.send(Frame::new(CobId::new(0x7FF).unwrap(), &[]).unwrap()).await.unwrap();
                }
                Err(_) => panic!("the marker frame did not arrive"),
            }
        }
        let dropped = link.kernel_drops();
        eprintln!("flood of {sent}: {received} received, {dropped} dropped in the kernel");
        assert!(dropped > 0, "a 4 KiB receive buffer cannot hold {sent} frames");
        assert_eq!(u64::from(received) + dropped, u64::from(sent));
        assert_eq!(reported, Some(dropped));
    });
}

/// The last line of a command's stdout, as JSON.
fn last_json(out: &[u8]) -> serde_json::Value {
    let text = text(out);
    serde_json::from_str(text.lines().last().unwrap_or("")).unwrap_or_else(|e| panic!("{e}: {text}"))
}

/// `morphd bench sdo` against python-canopen's `sdo.upload`, the same simulated drive in
/// the same guest: a benchmark, not a timed test (it fails only if either cannot run).
/// The figures go to the lane's output (MORPHD_LANE_OUT/sdo-bench.txt) and stderr.
#[test]
fn sdo_round_trips_morphd_against_python_canopen() {
    let python = std::env::var("MORPHD_PYTHON").expect("MORPHD_PYTHON (scripts/vcan-test.sh makes one)");
    let dir = tempfile::tempdir().unwrap();
    let _sim = sim("1", dir.path());
    // Wait for the drive to answer (an event, not a fixed time: a busy guest starts it late).
    let answers = || morphd(&["sdo", "--bus", &iface(), "--node", "1", "read", "0x1000", "0"]).status.success();
    assert!((0..10).any(|_| answers()), "the simulated drive never answered");
    let count = "2000";
    let o = Command::new(exe())
        .args(["bench", "sdo", "--config", lane_config(), "--bus", &iface(), "--node", "1", "--count", count])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let ours = last_json(&o.stdout)["round_trips_per_s"].as_f64().unwrap();
    let ours_cpu = last_json(&o.stdout)["cpu_us_per_round_trip"].as_f64().unwrap();
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let o =
        Command::new(&python).arg(root.join("tests/peer/sdo_rate.py")).args([&iface(), "1", count]).output().unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let theirs = last_json(&o.stdout)["round_trips_per_s"].as_f64().unwrap();
    let theirs_cpu = last_json(&o.stdout)["cpu_us_per_round_trip"].as_f64().unwrap();
    // Where the time goes: morphd's client against python-canopen's own server (node 9).
    let mut server =
        spawn(&python, &[root.join("tests/peer/sdo_server.py").to_str().unwrap(), &iface(), "9", "120"], dir.path());
    let mut ready = String::new();
    BufReader::new(server.0.stdout.take().unwrap()).read_line(&mut ready).unwrap();
    assert!(ready.contains("serving"), "{ready}");
    let o = Command::new(exe())
        .args(["bench", "sdo", "--config", lane_config(), "--bus", &iface(), "--node", "9", "--count", count])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let ours_vs_python_server = last_json(&o.stdout)["round_trips_per_s"].as_f64().unwrap();
    let o =
        Command::new(&python).arg(root.join("tests/peer/sdo_rate.py")).args([&iface(), "9", count]).output().unwrap();
    assert!(o.status.success(), "{}", text(&o.stderr));
    let python_vs_python_server = last_json(&o.stdout)["round_trips_per_s"].as_f64().unwrap();
    drop(server);
    let line = format!(
        "SDO expedited reads of 0x1000, {count} each, same simulated drive: morphd bench sdo {ours:.0}/s, python-canopen sdo.upload {theirs:.0}/s, ratio {:.1} (goal 10); client CPU per round trip: morphd {ours_cpu:.1} us, python-canopen {theirs_cpu:.1} us; against python-canopen's own server: morphd {ours_vs_python_server:.0}/s, python-canopen {python_vs_python_server:.0}/s",
        ours / theirs
    );
    eprintln!("{line}");
    if let Ok(out) = std::env::var("MORPHD_LANE_OUT") {
        std::fs::write(Path::new(&out).join("sdo-bench.txt"), format!("{line}\n")).unwrap();
    }
    assert!(ours > 0.0 && theirs > 0.0);
}

/// E-stops during a reset and a homing of `morphd run` over SocketCAN, the drives in
/// another process: 30 of 30 leave every drive disabled (the same trials as
/// tests/stop_trials.rs against the demo).
#[test]
fn an_estop_during_a_reset_or_a_homing_over_socketcan_leaves_every_drive_disabled_30_of_30() {
    let dir = tempfile::tempdir().unwrap();
    let _sim = sim("1,2,3,4", dir.path());
    let (_run, addr) = start_run(&[], dir.path());
    wait_json(&addr, 60, stop_trials::all_enabled);
    let mut lines = Vec::new();
    for p in [&stop_trials::RESET, &stop_trials::HOMING] {
        let o = stop_trials::estop_during(&addr, p, 30);
        lines.push(format!(
            "{}: {} of {} left every drive disabled, {} cut it short (alone it took {:.0} ms)",
            p.name,
            o.trials,
            o.trials,
            o.cut_short,
            o.duration.as_secs_f64() * 1e3
        ));
        assert_eq!(o.trials, 30);
        assert!(o.cut_short > 0, "{}: no E-stop came during the procedure ({o:?})", p.name);
    }
    if let Ok(out) = std::env::var("MORPHD_LANE_OUT") {
        std::fs::write(Path::new(&out).join("stop-trials.txt"), format!("{}\n", lines.join("; "))).unwrap();
    }
}

fn foreign_master(args: &[&str]) {
    let python = std::env::var("MORPHD_PYTHON").expect("MORPHD_PYTHON (scripts/vcan-test.sh makes one)");
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let o = Command::new(python)
        .arg(root.join("tests/peer/foreign_master.py"))
        .args([&iface(), root.join("od/epos2.eds").to_str().unwrap()])
        .args(args)
        .output()
        .unwrap();
    println!("{}", text(&o.stdout));
    assert!(o.status.success(), "{}\n{}", text(&o.stdout), text(&o.stderr));
}

fn drive(s: &serde_json::Value, node: u64) -> &serde_json::Value {
    s["drives"].as_array().unwrap().iter().find(|d| d["node"] == node).unwrap()
}

/// python-canopen as another master: it moves node 2 away from its target over SDO while
/// morphd holds it still, then, during the E-stop that followed, enables node 3. Each is
/// a fault with that cause, and the drive is stopped again.
#[test]
fn a_drive_moved_or_enabled_by_python_canopen_behind_morphd_is_stopped_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    let _sim = sim("1,2,3,4", dir.path());
    // The LVDT trim off: with it on, morphd's own trim set-points keep the handshake
    // busy, and a foreign set-point that lands during one is taken for its acknowledge
    // and then undone by morphd's next set-point, unreported (a known limit: the
    // handshake sees no SYNC numbers). With the drives held still, it is always seen.
    let text =
        std::fs::read_to_string(lane_config()).unwrap().replace("lvdt_trim_per_s = 1.0", "lvdt_trim_per_s = 0.0");
    assert!(text.contains("lvdt_trim_per_s = 0.0"), "the configuration's trim line moved");
    let config = dir.path().join("no-trim.toml");
    std::fs::write(&config, text).unwrap();
    let (_run, addr) = start_run_with(config.to_str().unwrap(), &[], dir.path());
    wait_json(&addr, 60, stop_trials::all_enabled);
    assert_eq!(http(&addr, "POST", "/api/setpoint", Some(r#"{"dy_mm": [0.5, 0.5, 0.5, 0.5]}"#)).0, 200);
    wait_json(&addr, 60, |s| {
        s["drives"]
            .as_array()
            .unwrap()
            .iter()
            .all(|d| d["target_reached"] == true && d["target_mm"].as_f64().is_some_and(|t| (t - 0.5).abs() < 0.1))
    });
    // About 0.5 mm more (the lane's drives: 4,096 counts per mm), well inside the
    // drive's own software limits (20,000 counts was refused by the drive: EMCY 0xFF09).
    foreign_master(&["2", "move", "2000"]);
    let s = wait_json(&addr, 60, |s| {
        drive(s, 2)["fault"].as_str().is_some_and(|f| f.contains("without morphd's command")) && s["mode"] == "estop"
    });
    println!("moved: {}", drive(&s, 2));
    wait_json(&addr, 60, stop_trials::all_disabled);
    // During that E-stop, another master enables node 3.
    foreign_master(&["3", "enable"]);
    let s = wait_json(&addr, 60, |s| {
        drive(s, 3)["fault"].as_str().is_some_and(|f| f.contains("during a stop without morphd's command"))
            || s["log"].as_array().unwrap().iter().any(|l| {
                l.as_str().is_some_and(|l| l.contains("node 3") && l.contains("during a stop without morphd's command"))
            })
    });
    println!("enabled: {}", drive(&s, 3));
    // And it is stopped again.
    wait_json(&addr, 60, stop_trials::all_disabled);
}

/// The service's interface lock (packaging/morphd.service: `RuntimeDirectory=morphd`,
/// mode 1777, `MORPHD_LOCK_DIR=/run/morphd`): `morphd run` with the unit's environment
/// holds the interface, and an engineer's `morphd sdo` from a shell (no MORPHD_LOCK_DIR, a
/// runtime folder and /tmp of its own, as the service's PrivateTmp= is) is refused. The
/// unit used to leave the lock in the service's private /tmp, and a second master ran.
#[test]
fn a_second_master_is_refused_while_the_service_holds_the_interface() {
    let unit = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/packaging/morphd.service")).unwrap();
    let lock_dir = unit
        .lines()
        .find_map(|l| l.strip_prefix("Environment=MORPHD_LOCK_DIR="))
        .expect("the unit sets MORPHD_LOCK_DIR")
        .to_string();
    assert!(unit.contains("RuntimeDirectory=morphd") && unit.contains("RuntimeDirectoryMode=1777"), "{unit}");
    assert_eq!(lock_dir, morphd::bus::lock::SYSTEM_LOCK_DIR, "the unit's folder is where every morphd looks");
    // What systemd does for RuntimeDirectory= at the service's start.
    std::fs::create_dir_all(&lock_dir).unwrap();
    std::fs::set_permissions(&lock_dir, std::os::unix::fs::PermissionsExt::from_mode(0o1777)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let service_tmp = tempfile::tempdir().unwrap();
    let shell_tmp = tempfile::tempdir().unwrap();
    let _sim = sim("1,2,3,4", dir.path());
    let st = service_tmp.path().to_str().unwrap();
    let (_run, _addr) = start_run_env(
        lane_config(),
        &[],
        dir.path(),
        &[("MORPHD_LOCK_DIR", &lock_dir), ("TMPDIR", st), ("XDG_RUNTIME_DIR", st)],
    );
    let o = Command::new(exe())
        .args(with_config(&["sdo", "--bus", &iface(), "--node", "2", "read", "0x1000", "0"]))
        .env_remove("MORPHD_LOCK_DIR")
        .env("TMPDIR", shell_tmp.path())
        .env("XDG_RUNTIME_DIR", shell_tmp.path())
        .output()
        .unwrap();
    let _ = std::fs::remove_dir_all(&lock_dir);
    assert!(!o.status.success(), "a second master ran: {}", text(&o.stdout));
    let err = text(&o.stderr);
    assert!(err.contains("is in use by another morphd") && err.contains(": morphd run"), "{err}");
    assert!(err.contains(&format!("{lock_dir}/morphd-")), "{err}");
}

/// First contact over a real kernel's CAN (issue 21; named to run last: a test that ran after it once found its simulated drive slow to answer, not yet understood): `scan` lists the four simulated
/// drives and a node that is no drive (python-canopen's LocalNode at node 9); `verify`
/// matches right after `commission` and sends no SDO download meanwhile (candump), then
/// names the node and object python-canopen changed behind morphd's back (exit 3); and
/// `run --no-commission` keeps every drive disabled, naming that object.
/// `verify --json`'s differences as (node, object).
fn differences(v: &serde_json::Value) -> Vec<(u64, String)> {
    v["drives"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|d| {
            let node = d["node"].as_u64().unwrap();
            d["differences"].as_array().unwrap().iter().map(move |x| (node, x["object"].as_str().unwrap().to_string()))
        })
        .collect()
}

#[test]
fn verify_scan_and_a_run_without_commissioning_against_a_drive_changed_behind_morphds_back() {
    let python = std::env::var("MORPHD_PYTHON").expect("MORPHD_PYTHON (scripts/vcan-test.sh makes one)");
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let _sim = sim("1,2,3,4", dir.path());
    let mut stranger =
        spawn(&python, &[root.join("tests/peer/sdo_server.py").to_str().unwrap(), &iface(), "9", "300"], dir.path());
    let mut ready = String::new();
    BufReader::new(stranger.0.stdout.take().unwrap()).read_line(&mut ready).unwrap();
    assert!(ready.contains("serving"), "{ready}");
    // A slow guest answers late: 3 s per request (the lane's SDO budget).
    let o = morphd(&["scan", "--bus", &iface(), "--json", "--timeout-ms", "3000"]);
    assert!(o.status.success(), "{}\n{}", text(&o.stdout), text(&o.stderr));
    let found: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let status: Vec<(u64, String)> = found
        .as_array()
        .unwrap()
        .iter()
        .map(|n| (n["node"].as_u64().unwrap(), n["status"].as_str().unwrap().to_string()))
        .collect();
    let want: Vec<(u64, String)> =
        [(1, "configured"), (2, "configured"), (3, "configured"), (4, "configured"), (9, "unexpected")]
            .iter()
            .map(|(n, s)| (*n, s.to_string()))
            .collect();
    assert_eq!(status, want, "{found}");
    assert_eq!(found[4]["device_type"], 0x0002_0192, "the LocalNode's own 0x1000: {found}");
    let o = morphd(&["commission", "--bus", &iface()]);
    assert!(o.status.success(), "{}\n{}", text(&o.stdout), text(&o.stderr));
    let dump = spawn("candump", &["-l", &iface()], dir.path());
    std::thread::sleep(Duration::from_millis(300));
    let o = morphd(&["verify", "--bus", &iface()]);
    assert_eq!(o.status.code(), Some(0), "{}\n{}", text(&o.stdout), text(&o.stderr));
    std::thread::sleep(Duration::from_millis(300));
    signal(&dump, "INT");
    std::thread::sleep(Duration::from_millis(300));
    let log = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .find(|p| p.file_name().unwrap().to_string_lossy().starts_with("candump-"))
        .expect("a candump log");
    let records =
        morphd::bus::candump::read_all(BufReader::new(std::fs::File::open(&log).unwrap()), "candump").unwrap();
    let requests: Vec<_> = records.iter().filter(|r| (0x601..=0x604).contains(&r.frame.raw_id())).collect();
    assert!(requests.len() > 150, "verify read every planned object: {} requests", requests.len());
    let downloads = requests.iter().filter(|r| r.frame.data().first().is_some_and(|b| b >> 5 <= 1)).count();
    assert_eq!(downloads, 0, "verify sends uploads only");
    assert!(!records.iter().any(|r| r.frame.raw_id() == 0), "and no NMT command");
    // python-canopen, another master, changes node 3's speed P gain.
    foreign_master(&["3", "write", "60F9", "1", "1000"]);
    let o = morphd(&["verify", "--bus", &iface(), "--json"]);
    assert_eq!(o.status.code(), Some(3), "{}\n{}", text(&o.stdout), text(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(differences(&v), vec![(3, "0x60F9:01".to_string())], "{v}");
    // A run that does not commission verifies first: nothing enabled, the object named.
    let (run, addr) = start_run(&["--no-commission"], dir.path());
    let s = wait_json(&addr, 30, |s| s["mode"] == "estop" && drive(s, 3)["fault"].is_string());
    assert!(s["estop_cause"].as_str().unwrap().contains("node(s) 3 differ"), "{s}");
    assert!(drive(&s, 3)["fault"].as_str().unwrap().contains("0x60F9:01"), "{s}");
    std::thread::sleep(Duration::from_secs(1));
    let (_, s) = http(&addr, "GET", "/api/status", None);
    assert!(s["drives"].as_array().unwrap().iter().all(|d| d["state"] != "operation_enabled"), "{s}");
    assert_eq!(drive(&s, 3)["nmt"], "pre_operational", "the unverified drive is not even started: {s}");
    signal(&run, "TERM");
    drop(stranger);
}

/// Issue 21's "done when" with drives we did not write: python-canopen LocalNodes on
/// od/epos2.eds stand in for the four drives, beside a stranger. `scan --json` lists all
/// five and marks the stranger; `verify` exits 0 right after `commission`, and the
/// LocalNodes' own write log shows no SDO download while it runs; a value changed behind
/// morphd's back makes it exit 3 naming that node and object.
#[test]
fn verify_with_python_canopen_local_nodes_as_the_drives() {
    let python = std::env::var("MORPHD_PYTHON").expect("MORPHD_PYTHON (scripts/vcan-test.sh makes one)");
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let peer = root.join("tests/peer/local_drives.py");
    let eds = root.join("od/epos2.eds");
    let mut nodes =
        spawn(&python, &[peer.to_str().unwrap(), &iface(), eds.to_str().unwrap(), "300", "1,2,3,4", "9"], dir.path());
    // The peer's log, read on a thread of its own: "download NODE INDEX SUB" per write.
    let (tx, rx) = std::sync::mpsc::channel::<String>();
    let stdout = nodes.0.stdout.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    // An event (its "serving" line), bounded generously: python-canopen reading the EDS
    // for four nodes in the emulated guest took over 30 s beside 4 busy loops (issue 35).
    let first = rx.recv_timeout(Duration::from_secs(180)).expect("the LocalNodes start");
    assert_eq!(first, "serving");
    let downloads = |rx: &std::sync::mpsc::Receiver<String>| -> Vec<String> {
        std::thread::sleep(Duration::from_millis(500));
        rx.try_iter().filter(|l| l.starts_with("download")).collect()
    };
    let o = morphd(&["scan", "--bus", &iface(), "--json", "--timeout-ms", "3000"]);
    assert!(o.status.success(), "{}\n{}", text(&o.stdout), text(&o.stderr));
    let found: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let status: Vec<(u64, &str)> = found
        .as_array()
        .unwrap()
        .iter()
        .map(|n| (n["node"].as_u64().unwrap(), n["status"].as_str().unwrap()))
        .collect();
    assert_eq!(
        status,
        vec![(1, "configured"), (2, "configured"), (3, "configured"), (4, "configured"), (9, "unexpected")],
        "{found}"
    );
    assert_eq!(found[0]["nmt"], "pre-operational", "from the LocalNode's heartbeat: {found}");
    assert!(downloads(&rx).is_empty(), "scan writes nothing");
    let o = morphd(&["commission", "--bus", &iface()]);
    assert!(o.status.success(), "{}\n{}", text(&o.stdout), text(&o.stderr));
    let written = downloads(&rx);
    for node in 1..=4 {
        assert!(written.iter().any(|l| l.starts_with(&format!("download {node} 60FB 01"))), "{written:?}");
    }
    let o = morphd(&["verify", "--bus", &iface()]);
    assert_eq!(o.status.code(), Some(0), "{}\n{}", text(&o.stdout), text(&o.stderr));
    assert_eq!(downloads(&rx), Vec::<String>::new(), "no SDO download during verify, by the LocalNodes' own log");
    foreign_master(&["2", "write", "2210", "4", "1"]);
    assert_eq!(downloads(&rx), vec!["download 2 2210 04".to_string()], "the change behind morphd's back");
    let o = morphd(&["verify", "--bus", &iface(), "--json"]);
    assert_eq!(o.status.code(), Some(3), "{}\n{}", text(&o.stdout), text(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(differences(&v), vec![(2, "0x2210:04".to_string())], "{v}");
    assert!(downloads(&rx).is_empty(), "verify wrote nothing");
    drop(nodes);
}
