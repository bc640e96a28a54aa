//! The commissioning engineer's tools on the in-process bus (`--bus mem` simulates the
//! configured drives), and their errors.

use std::process::{Command, Output};

fn morphd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_morphd")).args(args).output().unwrap()
}

fn out(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn err(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn sdo_read_and_write() {
    let o = morphd(&["sdo", "--bus", "mem", "--node", "3", "read", "0x1000", "0"]);
    assert!(o.status.success(), "{}", err(&o));
    assert!(out(&o).contains("= 131474 (0x20192) (UNSIGNED32)"), "{}", out(&o));
    let o = morphd(&["sdo", "--bus", "mem", "--node", "1", "write", "0x60F6", "1", "i16", "359"]);
    assert!(o.status.success(), "{}", err(&o));
    assert!(out(&o).contains("<- 359"));
    // The gains are INTEGER16 on an EPOS2: another type is refused before anything is sent.
    let o = morphd(&["sdo", "--bus", "mem", "--node", "1", "write", "0x60F6", "1", "u16", "359"]);
    assert!(err(&o).contains("is INTEGER16 in the EDS, not UNSIGNED16"), "{}", err(&o));
}

#[test]
fn sdo_errors_are_named() {
    let o = morphd(&["sdo", "--bus", "mem", "--node", "1", "read", "0x5000", "0", "u8"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("0x06020000 (object does not exist"), "{}", err(&o));
    let o = morphd(&["sdo", "--bus", "mem", "--node", "1", "write", "0x6410", "5", "u16", "6000"]);
    assert!(err(&o).contains("above the high limit 5400"), "{}", err(&o));
    let o = morphd(&["sdo", "--bus", "mem", "--node", "1", "write", "0x60F9", "1", "i16", "65355"]);
    assert!(err(&o).contains("does not fit INTEGER16"), "{}", err(&o));
    let o = morphd(&["sdo", "--bus", "mem", "--node", "1", "write", "0x6040", "0", "u16", "70000"]);
    assert!(err(&o).contains("does not fit UNSIGNED16"), "{}", err(&o));
    let o = morphd(&["sdo", "--bus", "mem", "--node", "0", "read", "0x1000", "0"]);
    assert!(err(&o).contains("1..=127"), "{}", err(&o));
    let o = morphd(&["sdo", "--bus", "nosuchcan9", "--node", "1", "read", "0x1000", "0"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("nosuchcan9"), "{}", err(&o));
    // A node that is not there times out, with the abort sent.
    let o = morphd(&["sdo", "--bus", "mem", "--node", "9", "read", "0x1000", "0"]);
    assert!(err(&o).contains("no answer within"), "{}", err(&o));
}

#[test]
fn nmt_and_monitor() {
    let o = morphd(&["nmt", "--bus", "mem", "start", "--node", "2"]);
    assert!(o.status.success(), "{}", err(&o));
    assert!(out(&o).contains("NMT start sent to node 2"));
    let o = morphd(&["monitor", "--bus", "mem", "--count", "4"]);
    assert!(o.status.success(), "{}", err(&o));
    let text = out(&o);
    for n in 1..=4 {
        assert!(text.contains(&format!("70{n}#00  node {n} boot-up")), "{text}");
    }
}

#[test]
fn monitor_replays_a_candump_log_and_reports_bad_lines() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("run.log");
    std::fs::write(&log, "(1.000000) vcan0 601#40F6600100000000\n(1.000100) vcan0 581#4BF6600167010000\n(1.000200) vcan0 081#1186200000000000\n").unwrap();
    let o = morphd(&["monitor", "--replay", log.to_str().unwrap()]);
    assert!(o.status.success(), "{}", err(&o));
    let text = out(&o);
    assert!(text.contains("read 0x60F6:01 Current Regulator P-Gain = 359 (67 01)"), "{text}");
    assert!(text.contains("following error"), "{text}");
    // A foreign line and a last line cut short (a recording that ran out of disk): both
    // skipped and counted, with file:line; the records around them are replayed.
    std::fs::write(&log, "(1.000000) vcan0 601#40F6600100000000\nnot a candump line\n(1.000200) vcan0 081#1186200000000000\n(1.000300) vcan0 18").unwrap();
    let o = morphd(&["monitor", "--replay", log.to_str().unwrap()]);
    assert!(o.status.success(), "{}", err(&o));
    assert!(out(&o).contains("following error"), "{}", out(&o));
    let e = err(&o);
    assert!(e.contains("2 frames replayed") && e.contains("2 line(s) skipped"), "{e}");
    assert!(e.contains("run.log:2: ") && e.contains("run.log:4: "), "{e}");
}

#[test]
fn bench_sdo_prints_json_last() {
    let o = morphd(&["bench", "sdo", "--bus", "mem", "--node", "1", "--count", "200"]);
    assert!(o.status.success(), "{}", err(&o));
    let last = out(&o).lines().last().unwrap().to_string();
    let v: serde_json::Value = serde_json::from_str(&last).unwrap();
    assert!(v["round_trips_per_s"].as_f64().unwrap() > 0.0);
    // The client's CPU per round trip: some, and less than the wall-clock time of one.
    let cpu = v["cpu_us_per_round_trip"].as_f64().unwrap();
    assert!(cpu > 0.0 && cpu < 1e6 / v["round_trips_per_s"].as_f64().unwrap() * 2.0, "{v}");
}

fn last_json(o: &Output) -> serde_json::Value {
    let text = out(o);
    serde_json::from_str(text.lines().last().unwrap_or("")).unwrap_or_else(|e| panic!("{e}: {text}{}", err(o)))
}

/// `bench commission`: the JSON shape, and the bound is what the figures say it is.
#[test]
fn bench_commission_prints_its_figures_against_the_bound_as_json() {
    let o = morphd(&["bench", "commission", "--bus", "mem", "--drives", "2", "--drive-latency-us", "500"]);
    assert!(o.status.success(), "{}", err(&o));
    let v = last_json(&o);
    let f = |k: &str| v[k].as_f64().unwrap_or_else(|| panic!("{k}: {v}"));
    assert!(f("frames") > 100.0 && f("seconds") > 0.0, "{v}");
    assert_eq!(f("bound_seconds"), f("bus_seconds").max(f("chain_seconds")), "{v}");
    assert!((f("ratio") - f("seconds") / f("bound_seconds")).abs() < 1e-12, "{v}");
    // 2 drives at 1 Mbit/s: the longest chain bounds it (each round trip 770 us).
    assert!(f("chain_seconds") > f("bus_seconds"), "{v}");
    assert!(f("sequential_seconds") > 1.5 * f("seconds"), "one after another takes longer: {v}");
    // Modelled 100 times slower (the timer's 1 ms resolution): close to the bound.
    assert_eq!(v["time_scale"].as_u64(), Some(100));
    assert!((0.95..=1.25).contains(&f("ratio")), "{v}");
    assert_eq!((v["drives"].as_u64(), v["bitrate"].as_u64()), (Some(2), Some(1_000_000)));
    let o = morphd(&["bench", "commission", "--bus", "vcan0"]);
    assert!(err(&o).contains("in-process bus only"), "{}", err(&o));
    let o = morphd(&["bench", "commission", "--bus", "mem", "--drives", "17"]);
    assert!(!o.status.success());
}

/// `bench cycle`: the JSON shape of a short run.
#[test]
fn bench_cycle_prints_its_figures_as_json() {
    let o = morphd(&[
        "bench",
        "cycle",
        "--bus",
        "mem",
        "--sync-us",
        "5000",
        "--seconds",
        "1",
        "--strategy",
        "host_cascade",
    ]);
    assert!(o.status.success(), "{}", err(&o));
    let v = last_json(&o);
    for k in [
        "sync_period_p50_us",
        "sync_period_p99_us",
        "sync_period_max_us",
        "cycle_latency_p99_us",
        "cpu_percent",
        "daemon_cpu_percent",
        "sim_cpu_percent",
        "rss_mb",
    ] {
        assert!(v[k].as_f64().is_some_and(|x| x > 0.0), "{k}: {v}");
    }
    for k in ["tpdo_lost", "tpdo_not_sent", "tpdo_missed", "feedback_late", "rpdo_late", "cycles"] {
        assert!(v[k].as_u64().is_some(), "{k}: {v}");
    }
    assert!(v["cycles"].as_u64().unwrap() > 100, "{v}");
    // What the drives did not send and what the daemon did not read are told apart: the
    // TPDOs on the bus are those the drives sent, and the daemon read all but the missed.
    let (on_bus, read, missed) =
        (v["tpdos_on_bus"].as_u64().unwrap(), v["tpdos_read"].as_u64().unwrap(), v["tpdo_missed"].as_u64().unwrap());
    assert!(on_bus >= 4 * 100 && on_bus.saturating_sub(read) == missed, "{v}");
    assert_eq!(v["tpdo_not_sent"], v["tpdo_lost"]);
    assert_eq!(v["strategy"], "host_cascade");
    assert!(v["sync_under_half_period"].as_u64().is_some(), "{v}");
}

/// `bench cycle --drives N` with N other than the configured four: the configuration's
/// flight-case table (four columns) does not stop it (it refused to start before).
#[test]
fn bench_cycle_runs_with_another_drive_count() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("cycle.log");
    let o = morphd(&[
        "bench",
        "cycle",
        "--bus",
        "mem",
        "--sync-us",
        "5000",
        "--seconds",
        "1",
        "--drives",
        "6",
        "--candump",
        log.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", err(&o));
    let v = last_json(&o);
    assert_eq!(v["drives"], 6, "{v}");
    // About 200 cycles in the second; a loaded machine may skip some periods.
    assert!(v["cycles"].as_u64().unwrap() > 10, "{v}");
    // --candump: what the figures were taken from, in candump syntax: one SYNC more
    // than the cycles counted (the last one is open), a feedback TPDO of each drive.
    let text = std::fs::read_to_string(&log).unwrap();
    let records = morphd::bus::candump::read_all(text.as_bytes(), "cycle.log").unwrap();
    let syncs = records.iter().filter(|r| r.frame.raw_id() == 0x080).count() as u64;
    assert_eq!(syncs, v["cycles"].as_u64().unwrap() + 1, "{v}");
    for node in 1..=6u16 {
        assert!(records.iter().any(|r| r.frame.raw_id() == 0x180 + node), "no TPDO of node {node}");
    }
    assert!(records.windows(2).all(|w| w[0].time <= w[1].time), "stamps in the bus's order");
}

#[test]
fn simulate_writes_csv_and_svg() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("step.csv");
    let svg = dir.path().join("step.svg");
    let o = morphd(&[
        "simulate",
        "step",
        "--csv",
        csv.to_str().unwrap(),
        "--svg",
        svg.to_str().unwrap(),
        "--seconds",
        "12",
    ]);
    assert!(o.status.success(), "{}", err(&o));
    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    assert_eq!(lines.next(), Some(morphd::sim::offline::CSV_HEADER));
    let last: Vec<f64> = text.lines().last().unwrap().split(',').map(|x| x.parse().unwrap()).collect();
    assert!((last[2] - 2.0).abs() < 0.005, "final position {}", last[2]);
    let picture = std::fs::read_to_string(&svg).unwrap();
    assert_eq!(picture.matches("<path").count(), 6);
    let paper = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper-gains.toml");
    let o = morphd(&["simulate", "ramp", "-c", paper, "--csv", csv.to_str().unwrap(), "--svg", svg.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(5), "a gain that does not fit: exit 5");
    assert!(err(&o).contains("65355"), "{}", err(&o));
    let o = morphd(&[
        "simulate",
        "ramp",
        "--model",
        "paper",
        "-c",
        paper,
        "--si-gains",
        "--seconds",
        "5",
        "--csv",
        csv.to_str().unwrap(),
        "--svg",
        svg.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", err(&o));
    // The paper's continuous cascade, by name: the same step, with its own K_Pp = 2 1/s.
    let o = morphd(&[
        "simulate",
        "step",
        "--model",
        "paper",
        "--seconds",
        "12",
        "--csv",
        csv.to_str().unwrap(),
        "--svg",
        svg.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", err(&o));
    let text = std::fs::read_to_string(&csv).unwrap();
    let last: Vec<f64> = text.lines().last().unwrap().split(',').map(|x| x.parse().unwrap()).collect();
    assert!((last[2] - 2.0).abs() < 0.005, "paper model final position {}", last[2]);
    assert!(
        std::fs::read_to_string(&svg).unwrap().contains("the paper&apos;s cascade")
            || std::fs::read_to_string(&svg).unwrap().contains("the paper's cascade")
    );
    let o =
        morphd(&["simulate", "step", "--step-mm", "5", "--csv", csv.to_str().unwrap(), "--svg", svg.to_str().unwrap()]);
    assert!(err(&o).contains("-3..+3"), "{}", err(&o));
}

#[test]
fn sim_refuses_the_in_process_bus() {
    let o = morphd(&["sim", "--bus", "mem"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("morphd demo"), "{}", err(&o));
    let o = morphd(&["sim", "--bus", "vcan0", "--fault", "2:explode"]);
    assert!(err(&o).contains("unknown fault"), "{}", err(&o));
}

#[test]
fn sdo_block_transfer_is_refused_by_an_epos2() {
    // An EPOS2 lists expedited and segmented SDO only: a block initiate is answered with
    // abort 0x05040001, both ways, and the error says so.
    let o = morphd(&["sdo", "--bus", "mem", "--node", "2", "--block", "read", "0x1008", "0"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("0x05040001"), "{}", err(&o));
    let o = morphd(&["sdo", "--bus", "mem", "--node", "2", "--block", "write", "0x60F6", "1", "i16", "359"]);
    assert!(err(&o).contains("0x05040001"), "{}", err(&o));
    // The same object without --block: expedited, accepted.
    let o = morphd(&["sdo", "--bus", "mem", "--node", "2", "read", "0x1008", "0"]);
    assert!(out(&o).contains("= EPOS2"), "{}", out(&o));
}

#[test]
fn commission_one_drive_or_refuse_an_unknown_one() {
    let o = morphd(&["commission", "--bus", "mem", "--nodes", "3", "--json"]);
    assert!(o.status.success(), "{}", err(&o));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let drives = report["drives"].as_array().unwrap();
    assert_eq!(drives.len(), 1);
    assert_eq!(drives[0]["node"], 3);
    let o = morphd(&["commission", "--bus", "mem", "--nodes", "9"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("no configured drive has node id 9"), "{}", err(&o));
}

/// `morphd demo --strategy` runs either strategy on the simulated EPOS2s, and flight case
/// 19 converges on the LVDTs (read from the summary it prints: setpoint and LVDT columns).
#[test]
fn demo_runs_either_strategy_and_flight_case_19_converges() {
    for strategy in ["drive_position", "host_cascade"] {
        let o = morphd(&["demo", "--strategy", strategy, "--seconds", "7", "--listen", "127.0.0.1:0"]);
        assert!(o.status.success(), "{strategy}: {}", err(&o));
        let text = out(&o);
        let rows: Vec<Vec<&str>> =
            text.lines().filter(|l| l.contains("operation enabled")).map(|l| l.split_whitespace().collect()).collect();
        assert_eq!(rows.len(), 4, "{strategy}: {text}");
        for r in rows {
            // node, name, "operation", "enabled", setpoint, position, LVDT, trim
            let (setpoint, lvdt): (f64, f64) = (r[4].parse().unwrap(), r[6].parse().unwrap());
            assert!((setpoint - lvdt).abs() <= 0.05, "{strategy}: {r:?}");
        }
    }
}

#[test]
fn sigterm_during_commissioning_ends_the_transfer_writes_nothing_more_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let config = slow_config(dir.path());
    let o = terminated_during_commissioning(&[
        "commission",
        "--config",
        config.to_str().unwrap(),
        "--bus",
        "mem",
        "--store",
        "--json",
    ]);
    assert_eq!(o.status.code(), Some(4), "interrupted: exit 4\n{}\n{}", out(&o), err(&o));
    let report: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for d in report["drives"].as_array().unwrap() {
        assert_eq!(d["outcome"]["status"], "interrupted", "{d}");
        let detail = d["outcome"]["detail"].as_str().unwrap();
        assert!(detail.contains("stopped by a signal") && detail.contains("not stored"), "{detail}");
        assert_eq!(d["stored"], false);
        assert_eq!(d["verified"], 0, "nothing verified: {d}");
        assert!(d["written"].as_u64().unwrap() > 0, "some writes were done before the signal: {d}");
    }
}

#[test]
fn sigterm_during_the_start_up_commissioning_of_run_starts_nothing_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let config = slow_config(dir.path());
    let o = terminated_during_commissioning(&[
        "run",
        "--config",
        config.to_str().unwrap(),
        "--bus",
        "mem",
        "--listen",
        "127.0.0.1:0",
    ]);
    assert_eq!(o.status.code(), Some(4), "{}\n{}", out(&o), err(&o));
    let text = err(&o);
    assert!(text.contains("stopped by a signal during commissioning; nothing was started"), "{text}");
    assert_eq!(text.matches("INTERRUPTED: stopped by a signal").count(), 4, "{text}");
    assert!(!out(&o).contains("control API on"), "the API never started: {}", out(&o));
}

/// The built-in configuration with every simulated drive answering each SDO 40 ms late,
/// so commissioning takes seconds.
fn slow_config(dir: &std::path::Path) -> std::path::PathBuf {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = morphd::config::WING_TOML
        .replace(
            "# faults = [\"2:drop-sdo:3\", \"4:emcy:0x8611\"]",
            "faults = [\"1:delay-sdo:40\", \"2:delay-sdo:40\", \"3:delay-sdo:40\", \"4:delay-sdo:40\"]",
        )
        .replace(
            "flight_cases = \"flight-cases.csv\"",
            &format!("flight_cases = {:?}", root.join("configs/flight-cases.csv")),
        );
    assert!(text.contains("\"1:delay-sdo:40\""), "the configuration's [sim] faults line moved");
    let config = dir.join("slow.toml");
    std::fs::write(&config, text).unwrap();
    config
}

/// Runs morphd with `args`, sends it SIGTERM after 2.5 s (mid-commissioning with
/// `slow_config`), and returns how it ended.
fn terminated_during_commissioning(args: &[&str]) -> Output {
    use std::io::BufRead;
    // Waits for the event, not for a time: SIGTERM once the third commissioning write is
    // logged (writes under way), however long the gain check before them took.
    let mut child = Command::new(env!("CARGO_BIN_EXE_morphd"))
        .args(args)
        .env("MORPHD_LOG", "info,morphd::daemon::commission=debug")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        let mut kept = String::new();
        let mut writes = 0;
        for line in std::io::BufReader::new(stderr).lines() {
            let line = line.unwrap();
            if line.contains("DEBUG") {
                if line.contains(" wrote ") {
                    writes += 1;
                    if writes == 3 {
                        let _ = tx.send(());
                    }
                }
                continue;
            }
            kept.push_str(&line);
            kept.push('\n');
        }
        kept
    });
    rx.recv_timeout(std::time::Duration::from_secs(120)).expect("commissioning writes begin");
    assert!(Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap().success());
    let mut o = child.wait_with_output().unwrap();
    o.stderr = reader.join().unwrap().into_bytes();
    o
}

/// What `run` can refuse before it touches a drive: a port in use, a recording folder
/// it cannot create, a token from the environment that is too short.
#[test]
fn run_refuses_a_bad_port_record_folder_or_token_before_commissioning() {
    let exe = env!("CARGO_BIN_EXE_morphd");
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = taken.local_addr().unwrap().to_string();
    let t0 = std::time::Instant::now();
    let o = std::process::Command::new(exe).args(["run", "--bus", "mem", "--listen", &addr]).output().unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", err(&o));
    assert!(err(&o).contains(&format!("listening on {addr}: ")), "{}", err(&o));
    assert!(err(&o).contains("the port is taken: another morphd, or another service"), "{}", err(&o));
    assert!(!err(&o).contains("commission"), "nothing commissioned: {}", err(&o));
    let o = std::process::Command::new(exe)
        .args(["run", "--bus", "mem", "--listen", "127.0.0.1:0", "--record", "/proc/morphd-cannot-be-here"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1), "{}", err(&o));
    assert!(err(&o).contains("recording to /proc/morphd-cannot-be-here"), "{}", err(&o));
    assert!(!out(&o).contains("control API on"), "{}", out(&o));
    assert!(t0.elapsed() < std::time::Duration::from_secs(5), "refused at once, before commissioning");
    let o = std::process::Command::new(exe)
        .args(["run", "--bus", "mem", "--listen", "127.0.0.1:0"])
        .env("MORPHD_API_TOKEN", "short")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(err(&o).contains("MORPHD_API_TOKEN: 5 characters: a token of at least 16"), "{}", err(&o));
}

/// `morphd monitor --replay big.log | head -1`: the reader goes away, the tool ends
/// quietly (SIGPIPE, as every Unix filter), no panic message.
#[test]
fn a_closed_pipe_ends_a_tool_quietly() {
    use std::io::{BufRead, BufReader};
    use std::os::unix::process::ExitStatusExt;
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("big.log");
    let line = "(1700000000.000000) vcan0 181#3702000000000000\n";
    std::fs::write(&log, line.repeat(200_000)).unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_morphd"))
        .args(["monitor", "--replay", log.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut first).unwrap();
    assert!(first.contains("181#"), "{first}");
    let o = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(o.status.signal(), Some(13), "ended by SIGPIPE: {:?} {stderr}", o.status);
}

/// `--log-format json` and MORPHD_LOG: one JSON object per log line, the commissioning
/// engineer's debug events (every object written) among them.
#[test]
fn logs_as_json_lines_at_the_level_morphd_log_asks() {
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_morphd"))
        .args(["--log-format", "json", "commission", "--bus", "mem", "--nodes", "1"])
        .env("MORPHD_LOG", "morphd=debug")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", err(&o));
    let lines: Vec<serde_json::Value> =
        err(&o).lines().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}"))).collect();
    assert!(lines.iter().all(|l| l["level"].is_string() && l["fields"]["message"].is_string()), "{lines:?}");
    let writes = lines
        .iter()
        .filter(|l| l["level"] == "DEBUG" && l["fields"]["message"].as_str().unwrap().starts_with("wrote 0x"))
        .count();
    assert!(writes > 20, "every write is a debug event: {writes}");
    // At the default level, no debug lines.
    let o = morphd(&["--log-format", "json", "commission", "--bus", "mem", "--nodes", "1"]);
    assert!(o.status.success());
    assert!(!err(&o).contains("\"DEBUG\""), "{}", err(&o));
}

/// Under a service manager (NOTIFY_SOCKET, WATCHDOG_USEC): READY=1 once serving, then
/// WATCHDOG=1 pings; with --wait-for-reset the drives stay disabled, in E-stop, until a
/// reset. (A unit's restart never restarts into motion.)
#[test]
fn run_under_systemd_says_ready_pings_the_watchdog_and_waits_for_a_reset() {
    use std::io::{BufRead, BufReader, Read, Write};
    let dir = tempfile::tempdir().unwrap();
    let sock_path = dir.path().join("notify.sock");
    let sock = std::os::unix::net::UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(std::time::Duration::from_secs(30))).unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_morphd"))
        .args(["run", "--bus", "mem", "--listen", "127.0.0.1:0", "--wait-for-reset"])
        .env("NOTIFY_SOCKET", &sock_path)
        .env("WATCHDOG_USEC", "400000")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let addr = loop {
        let l = lines.next().unwrap().unwrap();
        if let Some(rest) = l.strip_prefix("control API on http://") {
            break rest.trim_end_matches("/api/status").to_string();
        }
    };
    std::thread::spawn(move || for _ in lines {});
    let mut buf = [0u8; 64];
    let n = sock.recv(&mut buf).unwrap();
    assert_eq!(&buf[..n], b"READY=1");
    let n = sock.recv(&mut buf).unwrap();
    assert_eq!(&buf[..n], b"WATCHDOG=1", "a ping within half of WATCHDOG_USEC");
    let http = |method: &str, path: &str, body: &str| {
        let mut s = std::net::TcpStream::connect(&addr).unwrap();
        write!(s, "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}", body.len()).unwrap();
        let mut r = String::new();
        s.read_to_string(&mut r).unwrap();
        let code: u16 = r.split_whitespace().nth(1).unwrap().parse().unwrap();
        (code, serde_json::from_str::<serde_json::Value>(r.split_once("\r\n\r\n").unwrap().1).unwrap_or_default())
    };
    let (_, s) = http("GET", "/api/status", "");
    assert_eq!(s["mode"], "estop", "{s}");
    assert!(s["drives"].as_array().unwrap().iter().all(|d| d["state"] != "operation_enabled"), "not enabled: {s}");
    assert!(s["log"].as_array().unwrap().iter().any(|l| l.as_str().unwrap().contains("--wait-for-reset")));
    // Why it waits, not "by the operator"; and the skin is seen before anything is enabled:
    // the feedback PDOs run with the drives disabled (waited for, not timed).
    assert_eq!(s["estop_cause"], "restarted: the drives are not enabled; press Reset to enable them", "{s}");
    let t0 = std::time::Instant::now();
    let s = loop {
        let (_, s) = http("GET", "/api/status", "");
        // Readings, and the heartbeat that says the node is operational (either may come
        // first after the start).
        let ready = |d: &serde_json::Value| {
            d["lvdt_mm"].is_number() && d["position_mm"].is_number() && d["nmt"] == "operational"
        };
        if s["drives"].as_array().unwrap().iter().all(ready) {
            break s;
        }
        assert!(t0.elapsed() < std::time::Duration::from_secs(30), "no readings before the reset: {s}");
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    assert!(
        s["drives"].as_array().unwrap().iter().all(|d| d["state"] == "switch_on_disabled"),
        "readings from disabled drives: {s}"
    );
    assert_eq!(http("POST", "/api/reset", "{}").0, 200);
    let (_, s) = http("GET", "/api/status", "");
    assert!(
        s["drives"].as_array().unwrap().iter().all(|d| d["state"] == "operation_enabled"),
        "enabled by the reset: {s}"
    );
    let _ = std::process::Command::new("kill").args(["-TERM", &child.id().to_string()]).status();
    assert!(child.wait().unwrap().success());
    let n = sock.recv(&mut buf).unwrap();
    let last = String::from_utf8_lossy(&buf[..n]).to_string();
    assert!(last == "WATCHDOG=1" || last == "STOPPING=1", "{last}");
}

/// The unit file passes `systemd-analyze verify` (where systemd is installed).
#[test]
fn the_systemd_unit_verifies() {
    let Ok(o) = std::process::Command::new("systemd-analyze").arg("--version").output() else {
        eprintln!("systemd-analyze not installed: the unit was not verified");
        return;
    };
    assert!(o.status.success());
    let dir = tempfile::tempdir().unwrap();
    let unit = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/packaging/morphd.service")).unwrap();
    // verify wants the ExecStart binary to exist: the one just built.
    let unit = unit.replace("/usr/local/bin/morphd", env!("CARGO_BIN_EXE_morphd"));
    let path = dir.path().join("morphd.service");
    std::fs::write(&path, unit).unwrap();
    let o = std::process::Command::new("systemd-analyze").args(["verify", "--man=no"]).arg(&path).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    // Without a running systemd (a container), verify still parses the unit and says
    // what is wrong with it; the BindsTo device does not exist here.
    let problems: Vec<&str> = text
        .lines()
        .filter(|l| !l.contains("sys-subsystem-net-devices-can0.device") && !l.trim().is_empty())
        .filter(|l| !l.contains("System has not been booted with systemd") && !l.contains("Failed to connect to bus"))
        .collect();
    assert!(problems.is_empty(), "{text}");
}

/// A recording that runs out of space (a file-size limit here, as a full disk would):
/// supervision goes on, the recording stops once, said in the log and at the end, the
/// files end at a whole line and every line of bus.log is a record, and the counts are
/// what is in the file.
#[test]
fn a_recording_out_of_space_stops_at_a_line_boundary_and_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let script = format!(
        "ulimit -f 64; exec {} run --bus mem --listen 127.0.0.1:0 --record {}",
        env!("CARGO_BIN_EXE_morphd"),
        rec.display()
    );
    let child = std::process::Command::new("sh")
        .args(["-c", &script])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_secs(6));
    let _ = std::process::Command::new("kill").args(["-TERM", &child.id().to_string()]).status();
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "supervision went on and stopped cleanly: {}", err(&o));
    assert!(out(&o).contains("STOPPED early"), "{}", out(&o));
    assert_eq!(err(&o).matches("STOPPED: writing").count(), 1, "said once: {}", err(&o));
    let log = std::fs::read_to_string(rec.join("bus.log")).unwrap();
    assert!(log.len() <= 65_536 && log.len() > 1000, "{} bytes", log.len());
    assert!(log.ends_with('\n'), "ends at a line boundary");
    let records = morphd::bus::candump::read_all(log.as_bytes(), "bus.log").expect("every line a record");
    let summary = out(&o).lines().find(|l| l.starts_with("recording closed")).unwrap().to_string();
    assert!(summary.contains(&format!("{} of ", records.len())), "the count is what is in the file: {summary}");
    // The report of that recording says it was cut short (no closing line in events.jsonl).
    let r = morphd(&["report", rec.to_str().unwrap()]);
    assert!(r.status.success(), "{}", err(&r));
    assert!(err(&r).contains("the recording was cut short"), "{}", err(&r));
}

/// `morphd report` on a recorded demo run: one self-contained HTML file with a plot per
/// drive and the flight case's final errors; a folder that is no recording is refused
/// with what is missing.
#[test]
fn report_on_a_recorded_demo_run() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let o = morphd(&["demo", "--listen", "127.0.0.1:0", "--seconds", "3", "--record", rec.to_str().unwrap()]);
    assert!(o.status.success(), "{}", err(&o));
    let o = morphd(&["report", rec.to_str().unwrap()]);
    assert!(o.status.success(), "{}", err(&o));
    assert!(out(&o).contains("4 drives, 1 setpoints"), "{}", out(&o));
    let html = std::fs::read_to_string(rec.join("report.html")).unwrap();
    assert_eq!(html.matches("<svg").count(), 4, "a plot per drive");
    assert!(html.contains("<td>flight_case</td>"), "the flight case's row");
    assert!(html.contains("morphd recording of") && html.contains("drive_position"), "meta.json in the title");
    assert!(!html.contains("<script") && !html.contains("src=") && !html.contains("href="), "self-contained");
    let o = morphd(&["report", dir.path().to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(
        err(&o).contains("feedback.csv") && err(&o).contains("is ") && err(&o).contains("a recording?"),
        "{}",
        err(&o)
    );
}

/// `demo --case N` with no such flight case is refused before anything starts, naming
/// the cases there are.
#[test]
fn demo_refuses_an_unknown_flight_case_before_it_starts() {
    let t0 = std::time::Instant::now();
    let o = morphd(&["demo", "--listen", "127.0.0.1:0", "--seconds", "2", "--case", "4242"]);
    assert_eq!(o.status.code(), Some(1), "{}", out(&o));
    assert!(err(&o).contains("--case 4242: no such flight case") && err(&o).contains("19"), "{}", err(&o));
    assert!(!out(&o).contains("commissioned"), "{}", out(&o));
    assert!(t0.elapsed() < std::time::Duration::from_secs(2));
}

/// SIGHUP (an ssh session dropped under a foreground `run`) stops the wing as SIGTERM
/// does: quick stop, disable, the recording flushed and closed, exit 0. It used to end
/// the daemon with exit 129, no stop frames and the recording not flushed. Waits for the
/// daemon's own "operator page" line, not for a fixed time.
#[test]
fn sighup_stops_the_wing_and_closes_the_recording_like_sigterm() {
    use std::io::BufRead;
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("rec");
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_morphd"))
        .args(["run", "--bus", "mem", "--listen", "127.0.0.1:0", "--record", rec.to_str().unwrap()])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut seen = String::new();
    while !seen.contains("operator page on") {
        let mut line = String::new();
        assert!(stdout.read_line(&mut line).unwrap() > 0, "the daemon ended before serving: {seen}");
        seen += &line;
    }
    assert!(std::process::Command::new("kill").args(["-HUP", &child.id().to_string()]).status().unwrap().success());
    let mut rest = String::new();
    std::io::Read::read_to_string(&mut stdout, &mut rest).unwrap();
    let status = child.wait().unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(status.success(), "{status:?}: {stderr}");
    assert!(stderr.contains("SIGHUP: stopping"), "{stderr}");
    assert!(stderr.contains("shutdown: quick stop and disable sent"), "{stderr}");
    assert!(rest.contains("recording closed"), "{rest}");
    // The last RPDO1 of every drive in bus.log is the disable (controlword 0x0000).
    let log = std::fs::read_to_string(rec.join("bus.log")).unwrap();
    for node in 1..=4 {
        let id = format!("{:03X}#", 0x200 + node);
        let last = log.lines().rev().find(|l| l.contains(&id)).unwrap_or_else(|| panic!("no RPDO1 of node {node}"));
        assert!(last.contains(&format!("{id}0000")), "node {node}: {last}");
    }
}

/// The scheduling policy of each thread of `pid`, by thread name (field 41 of
/// /proc/PID/task/TID/stat: 0 normal, 1 SCHED_FIFO).
fn thread_policies(pid: u32) -> Vec<(String, u32)> {
    let mut out = Vec::new();
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else { return out };
    for t in tasks.flatten() {
        let (Ok(comm), Ok(stat)) =
            (std::fs::read_to_string(t.path().join("comm")), std::fs::read_to_string(t.path().join("stat")))
        else {
            continue;
        };
        // The fields after the command name's closing parenthesis start at field 3.
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else { continue };
        if let Some(policy) = rest.split_whitespace().nth(41 - 3).and_then(|p| p.parse().ok()) {
            out.push((comm.trim().to_string(), policy));
        }
    }
    out
}

/// Whether this system lets a thread of this process take SCHED_FIFO (root, or
/// CAP_SYS_NICE, or an rtprio limit).
fn fifo_allowed() -> bool {
    fifo_allowed_at(40)
}

/// Whether a thread of this process may take SCHED_FIFO at `priority`.
fn fifo_allowed_at(priority: i32) -> bool {
    std::thread::spawn(move || {
        let p = libc::sched_param { sched_priority: priority };
        // SAFETY: a plain syscall on this short-lived thread.
        unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) == 0 }
    })
    .join()
    .unwrap()
}

/// `[supervision] realtime = true`: where the system allows it, the daemon's thread runs
/// SCHED_FIFO, and so does the simulated drives' thread (above it, as hardware the host
/// never holds off: `sim::runner::SIM_PRIORITY`); where it does not (here made so
/// by dropping CAP_SYS_NICE and the rtprio limit), the daemon does not start and says
/// which limit to raise.
#[test]
fn realtime_scheduling_is_taken_or_its_refusal_names_the_limit() {
    let dir = tempfile::tempdir().unwrap();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let text = morphd::config::WING_TOML.replace("# realtime = true ", "realtime = true   ").replace(
        "flight_cases = \"flight-cases.csv\"",
        &format!("flight_cases = {:?}", root.join("configs/flight-cases.csv")),
    );
    assert!(text.contains("\nrealtime = true"), "the configuration's realtime line moved");
    let config = dir.path().join("rt.toml");
    std::fs::write(&config, text).unwrap();
    let config = config.to_str().unwrap();
    let exe = env!("CARGO_BIN_EXE_morphd");
    if fifo_allowed() {
        let mut child = Command::new(exe)
            .args(["demo", "--config", config, "--seconds", "30", "--listen", "127.0.0.1:0"])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        // Wait (an event, not a time) until both threads have taken their policy: each
        // sets its own once it runs (the drives' thread at its start, the daemon's once
        // the bus is open), which a loaded machine may delay; at most 30 s.
        let sim_fifo = u32::from(fifo_allowed_at(morphd::sim::runner::SIM_PRIORITY));
        let policy = |p: &[(String, u32)], name: &str| p.iter().find(|(n, _)| n == name).map(|p| p.1);
        let mut policies = Vec::new();
        for _ in 0..600 {
            policies = thread_policies(child.id());
            if policy(&policies, "morphd") == Some(1) && policy(&policies, "sim-drives") == Some(sim_fifo) {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        let _ = child.kill();
        let _ = child.wait();
        let (main, sims) = (policy(&policies, "morphd"), policy(&policies, "sim-drives"));
        assert_eq!((main, sims), (Some(1), Some(sim_fifo)), "{policies:?}");
    }
    // The refusal: no CAP_SYS_NICE (setpriv drops it from root's bounding set; another
    // user has none) and no rtprio limit.
    let root_user =
        fifo_allowed() && Command::new("setpriv").arg("--version").output().is_ok_and(|o| o.status.success());
    let mut cmd = Command::new("prlimit");
    cmd.arg("--rtprio=0");
    if root_user {
        cmd.args(["setpriv", "--bounding-set=-sys_nice", "--inh-caps=-sys_nice"]);
    }
    let o = cmd.args([exe, "demo", "--config", config, "--seconds", "1", "--listen", "127.0.0.1:0"]).output().unwrap();
    assert!(!o.status.success(), "{}", out(&o));
    let e = err(&o);
    assert!(e.contains("SCHED_FIFO priority 40") && e.contains("LimitRTPRIO=40"), "{e}");
}
