//! The exit codes of the README's table, one command at a time (`cli::exit`).

use std::process::{Command, Output, Stdio};

fn morphd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_morphd")).args(args).output().unwrap()
}

fn err(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn repo(p: &str) -> String {
    format!("{}/{p}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn usage_errors_are_2_and_only_clap_gives_2() {
    for args in [&["gains", "--no-such-option"][..], &["sdo", "--bus", "mem", "--node", "300", "read", "0x1000", "0"]] {
        let o = morphd(args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", err(&o));
    }
}

/// The wing's configuration with one text replaced, flight cases found from a temp dir.
fn wing_with(dir: &std::path::Path, from: &str, to: &str) -> String {
    let wing = std::fs::read_to_string(repo("configs/wing.toml")).unwrap();
    assert!(wing.contains(from), "fixture drifted: {from}");
    let text = wing.replacen(from, to, 1);
    let path = dir.join("wing.toml");
    std::fs::write(&path, text.replace("\"flight-cases.csv\"", &format!("\"{}\"", repo("configs/flight-cases.csv"))))
        .unwrap();
    path.to_str().unwrap().to_string()
}

#[test]
fn a_gain_refusal_is_5_in_gains_commission_and_run() {
    // A gain that does not fit its object (the paper's speed P gain) ...
    let paper = repo("configs/paper-gains.toml");
    // ... and a set the gain check refuses (the paper's factor table: the current loop
    // is unstable in the drive's sampled loops).
    let dir = tempfile::tempdir().unwrap();
    let unstable = wing_with(dir.path(), "table = \"epos2\"", "table = \"paper\"");
    for (cfg, says) in [(&paper, "above its high limit 32767"), (&unstable, "nothing was written or started")] {
        let o = morphd(&["gains", "--config", cfg]);
        assert_eq!(o.status.code(), Some(5), "{}", err(&o));
        let o = morphd(&["commission", "--bus", "mem", "--config", cfg]);
        assert_eq!(o.status.code(), Some(5), "{}", err(&o));
        let o = morphd(&["run", "--bus", "mem", "--listen", "127.0.0.1:0", "--config", cfg]);
        assert_eq!(o.status.code(), Some(5), "{}", err(&o));
        assert!(err(&o).contains(says), "{}", err(&o));
    }
}

#[test]
fn a_refused_input_file_is_6() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.toml");
    let o = morphd(&["gains", "--config", missing.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(6), "{}", err(&o));
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "[motor\n").unwrap();
    for cmd in ["gains", "demo"] {
        let o = morphd(&[cmd, "--config", bad.to_str().unwrap()]);
        assert_eq!(o.status.code(), Some(6), "{cmd}: {}", err(&o));
        assert!(err(&o).contains("bad.toml:1"), "{cmd}: {}", err(&o));
    }
    let eds = dir.path().join("broken.eds");
    std::fs::write(&eds, "[OptionalObjects]\nSupportedObjects=1\n1=0x2000\n[2000]\nDataType=0x0007\n").unwrap();
    let o = morphd(&["od", "check", eds.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(6), "{}", err(&o));
    // A device named as an input file is refused at once (it used to hang reading it).
    let o = morphd(&["gains", "--config", "/dev/zero"]);
    assert_eq!(o.status.code(), Some(6), "{}", err(&o));
    assert!(err(&o).contains("not a regular file"), "{}", err(&o));
    let o = morphd(&["od", "check", "/dev/urandom"]);
    assert_eq!(o.status.code(), Some(6), "{}", err(&o));
    let cfg = wing_with(dir.path(), "# eds = \"../od/epos2.eds\"", "eds = \"/dev/zero\"");
    let o = morphd(&["gains", "--config", &cfg]);
    assert_eq!(o.status.code(), Some(6), "{}", err(&o));
    assert!(err(&o).contains("/dev/zero") && err(&o).contains("not a regular file"), "{}", err(&o));
    let cfg = wing_with(dir.path(), "flight_cases = \"flight-cases.csv\"", "flight_cases = \"/dev/zero\"");
    let o = morphd(&["demo", "--config", &cfg, "--listen", "127.0.0.1:0"]);
    assert_eq!(o.status.code(), Some(6), "{}", err(&o));
    assert!(err(&o).contains("not a regular file"), "{}", err(&o));
}

#[test]
fn a_drive_that_fails_commissioning_is_3() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = wing_with(dir.path(), "product_code = 0x62200000", "product_code = 0x12345678");
    let o = morphd(&["commission", "--bus", "mem", "--config", &cfg]);
    assert_eq!(o.status.code(), Some(3), "{}", err(&o));
    assert!(String::from_utf8_lossy(&o.stdout).contains("WRONG IDENTITY"), "{}", String::from_utf8_lossy(&o.stdout));
}

#[test]
fn verify_is_3_on_drives_that_differ_and_scan_is_3_when_a_drive_is_missing() {
    // `--bus mem` starts fresh simulated drives: they hold their defaults, not the plan.
    let o = morphd(&["verify", "--bus", "mem", "--nodes", "2"]);
    assert_eq!(o.status.code(), Some(3), "{}", err(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("node 2 act2: ") && out.contains("difference(s)") && !out.contains("node 1"), "{out}");
    let o = morphd(&["verify", "--bus", "mem", "--nodes", "7"]);
    assert_eq!(o.status.code(), Some(1), "not a configured drive: {}", err(&o));
    // Every configured drive answers on `--bus mem`: 0, and the JSON is a list with "node".
    let o = morphd(&["scan", "--bus", "mem", "--json"]);
    assert_eq!(o.status.code(), Some(0), "{}", err(&o));
    let list: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(list.as_array().unwrap().iter().map(|n| n["node"].as_u64().unwrap()).collect::<Vec<_>>(), [1, 2, 3, 4]);
}

#[test]
fn dcf_out_is_checked_before_any_drive_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, "").unwrap();
    // A folder below a regular file cannot be made, whoever runs the test (root too).
    let below = file.join("dcf");
    let o = morphd(&["commission", "--bus", "mem", "--dcf-out", below.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}", err(&o));
    let e = err(&o);
    assert!(e.contains("--dcf-out") && e.contains("cannot make the folder: Not a directory (os error 20)"), "{e}");
    assert!(!e.contains("Os {") && !e.contains("kind:"), "no Rust debug text: {e}");
    // Nothing was programmed: no report table, no commissioning line.
    assert!(o.stdout.is_empty(), "{}", String::from_utf8_lossy(&o.stdout));
    let o = morphd(&["commission", "--bus", "mem", "--dcf-out", file.to_str().unwrap()]);
    assert!(err(&o).contains("not a folder"), "{}", err(&o));
}

#[test]
fn the_last_line_of_a_json_log_is_json_too() {
    let o = morphd(&["--log-format", "json", "gains", "--config", "/nonexistent/wing.toml"]);
    assert_eq!(o.status.code(), Some(6));
    let text = err(&o);
    assert!(!text.trim().is_empty());
    for line in text.lines() {
        let v: serde_json::Value = serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}"));
        assert_eq!(v["fields"]["exit_code"], 6, "{line}");
    }
}

/// `morphd demo | head -1`: the reader goes, the demo goes on and ends normally.
#[test]
fn a_daemon_survives_a_closed_stdout() {
    use std::io::BufRead;
    let mut child = Command::new(env!("CARGO_BIN_EXE_morphd"))
        .args(["demo", "--listen", "127.0.0.1:0", "--seconds", "1"])
        .env("MORPHD_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    std::io::BufReader::new(child.stdout.take().unwrap()).read_line(&mut first).unwrap();
    assert!(first.starts_with("morphd demo:"), "{first}");
    // The reader (and with it the pipe) is gone; every later line meets a closed pipe.
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", err(&o));
    assert!(!err(&o).contains("panicked"), "{}", err(&o));
}

#[test]
fn listen_takes_localhost_and_says_what_it_takes() {
    let o = morphd(&["demo", "--listen", "wing:80"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(err(&o).contains("localhost:PORT"), "{}", err(&o));
    let o = morphd(&["demo", "--listen", "localhost:0", "--seconds", "0.5"]);
    assert_eq!(o.status.code(), Some(0), "{}", err(&o));
}
