//! What a tunnel crew reads after a run: the journal at `MORPHD_LOG=warn` in JSON lines,
//! and `morphd report` of the recording, for a demo run with a jammed drive and an
//! operator's E-stop (issue 20: faults at WARN/ERROR with their fields, every stderr line
//! JSON, the event log in the recording and in the report).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// One request: its request line and headers (each ending in CRLF), then `body`;
/// returns the status code and the reply's body.
fn request(addr: &str, head: &str, body: &str) -> (u16, String) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    write!(s, "{head}Content-Length: {}\r\nHost: {addr}\r\nConnection: close\r\n\r\n{body}", body.len()).unwrap();
    let mut reply = String::new();
    s.read_to_string(&mut reply).unwrap();
    let code = reply.split_whitespace().nth(1).unwrap().parse().unwrap();
    (code, reply.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default())
}

fn status(addr: &str) -> serde_json::Value {
    let (code, body) = request(addr, "GET /api/status HTTP/1.1\r\n", "");
    assert_eq!(code, 200, "{body}");
    serde_json::from_str(&body).unwrap()
}

#[test]
fn a_jam_and_an_estop_are_in_the_warn_journal_as_json_and_in_the_report() {
    let dir = tempfile::tempdir().unwrap();
    let wing = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/wing.toml")).unwrap();
    let flight_cases = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/flight-cases.csv");
    let text = wing
        .replacen("fault_reaction = \"quick_stop_all\"", "fault_reaction = \"quick_stop_faulty\"", 1)
        .replacen("[sim]", "[sim]\nfaults = [\"2:jam\"]", 1)
        .replace("\"flight-cases.csv\"", &format!("\"{flight_cases}\""));
    let cfg = dir.path().join("jam.toml");
    std::fs::write(&cfg, text).unwrap();
    let rec = dir.path().join("rec");
    let mut child = Command::new(env!("CARGO_BIN_EXE_morphd"))
        .args(["--log-format", "json", "demo", "--listen", "127.0.0.1:0", "--config"])
        .arg(&cfg)
        .arg("--record")
        .arg(&rec)
        .env("MORPHD_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let journal =
        std::thread::spawn(move || BufReader::new(stderr).lines().map(Result::unwrap).collect::<Vec<String>>());
    let mut stdout = BufReader::new(child.stdout.take().unwrap()).lines();
    let addr = loop {
        let line = stdout.next().expect("the demo says its API address").unwrap();
        if let Some(rest) = line.strip_prefix("control API on http://") {
            break rest.trim_end_matches("/api/status").to_string();
        }
    };
    std::thread::spawn(move || for _ in stdout {});
    // Node 2 is jammed. The flight case's 0.33 mm stays inside the drive's following
    // error window (6000 counts, 1.46 mm): a move of 2 mm is needed for its fault.
    let post = |path: &str, body: &str| {
        let head = format!("POST {path} HTTP/1.1\r\nContent-Type: application/json\r\n");
        // 429: the bus budget says when the next set-point may come; it is tried again.
        for _ in 0..100 {
            let (code, reply) = request(&addr, &head, body);
            if code == 429 {
                std::thread::sleep(Duration::from_millis(20));
                continue;
            }
            assert_eq!(code, 200, "{path} {body}: {reply}");
            return;
        }
        panic!("{path} refused 100 times");
    };
    post("/api/mode", r#"{"mode": "manual"}"#);
    post("/api/setpoint", r#"{"dy_mm": [2.0, 2.0, 2.0, 2.0]}"#);
    let t0 = Instant::now();
    while status(&addr)["drives"][1]["fault"].is_null() {
        assert!(t0.elapsed() < Duration::from_secs(60), "node 2's jam was not seen: {}", status(&addr));
        std::thread::sleep(Duration::from_millis(20));
    }
    let (code, body) = request(&addr, "POST /api/estop HTTP/1.1\r\nUser-Agent: tunnel-crew-test/1\r\n", "");
    assert_eq!(code, 200, "{body}");
    let s = status(&addr);
    let events = s["events"].as_array().expect("the status has its events");
    assert!(
        events.iter().any(|e| e["kind"] == "estop" && e["source"].as_str().unwrap().contains("tunnel-crew-test/1"))
    );
    assert!(Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap().success());
    assert!(child.wait().unwrap().success());
    let journal = journal.join().unwrap();

    // Every line JSON; the fault at ERROR with its node and code; the E-stop at WARN with
    // who sent it; nothing at INFO (MORPHD_LOG=warn).
    let lines: Vec<serde_json::Value> =
        journal.iter().map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not JSON ({e}): {l}"))).collect();
    assert!(lines.iter().all(|l| l["level"] == "WARN" || l["level"] == "ERROR"), "{journal:#?}");
    let fault = lines
        .iter()
        .find(|l| l["fields"]["kind"] == "fault" && l["fields"]["nodes"] == "2")
        .unwrap_or_else(|| panic!("no fault line for node 2: {journal:#?}"));
    assert_eq!(fault["level"], "ERROR", "{fault}");
    let estop = lines.iter().find(|l| l["fields"]["kind"] == "estop").unwrap_or_else(|| panic!("{journal:#?}"));
    assert_eq!(estop["level"], "WARN");
    assert_eq!(estop["fields"]["nodes"], "1,2,3,4", "one line naming every drive: {estop}");
    assert!(estop["fields"]["source"].as_str().unwrap().contains("tunnel-crew-test/1"), "{estop}");
    assert_eq!(lines.iter().filter(|l| l["fields"]["kind"] == "estop").count(), 1, "{journal:#?}");

    // The recording's event log has both, and closes; the report lists both.
    let log = std::fs::read_to_string(rec.join("events.jsonl")).unwrap();
    let events: Vec<serde_json::Value> = log.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert!(events.iter().any(|e| e["kind"] == "fault" && e["nodes"] == serde_json::json!([2])), "{log}");
    assert!(events.iter().any(|e| e["kind"] == "setpoint" && e["flight_case"] == 19), "{log}");
    assert!(events.last().unwrap()["message"].as_str().unwrap().starts_with("recording closed"), "{log}");
    let o = Command::new(env!("CARGO_BIN_EXE_morphd")).arg("report").arg(&rec).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let html = std::fs::read_to_string(rec.join("report.html")).unwrap();
    let faults = &html[html.find("<h2>Faults and E-stops</h2>").unwrap()..html.find("<h2>Events</h2>").unwrap()];
    assert!(faults.contains("estop: quick stop on node(s) 1,2,3,4: E-stop by the operator"), "{faults}");
    assert!(faults.contains("fault: node 2:"), "{faults}");
    assert!(!html.contains("cut short"), "a closed recording");
    assert!(html.contains("<td>19</td>"), "the flight case of the setpoint");

    // The same recording cut short (the closing line gone, as after kill -9): said so.
    let cut: Vec<&str> = log.lines().collect();
    std::fs::write(rec.join("events.jsonl"), cut[..cut.len() - 1].join("\n")).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_morphd")).arg("report").arg(&rec).output().unwrap();
    assert!(String::from_utf8_lossy(&o.stderr).contains("the recording was cut short"));
    assert!(std::fs::read_to_string(rec.join("report.html")).unwrap().contains("This recording was cut short"));
}
