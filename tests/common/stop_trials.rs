//! E-stops at chosen instants of a procedure (a reset, a homing), against a running
//! daemon's control API over plain HTTP: the same trials for `morphd demo`
//! (tests/stop_trials.rs) and for `morphd run` on vcan (tests/vcan.rs).
//!
//! A trial: the procedure is started on one connection, the E-stop sent on another after
//! a delay; the delays are spread over the procedure's own measured duration (so a slow
//! machine shifts the instants, not the coverage). Then, once the procedure's request has
//! answered (its job is over) and every drive has sent fresh feedback, every drive must
//! be out of operation enabled and switched on (the drive's own statusword, from its
//! TPDOs), the mode E-stop, and it must stay so for 20 more feedback samples.

// Each test binary that includes this module uses part of it.
#![allow(dead_code)]

use std::io::{Read, Write};
use std::net::TcpStream;
use std::time::{Duration, Instant};

/// A minimal HTTP/1.1 client for the control API (loopback only).
pub fn http(addr: &str, method: &str, path: &str, body: Option<&str>) -> (u16, serde_json::Value) {
    let mut s = TcpStream::connect(addr).unwrap_or_else(|e| panic!("connecting to {addr}: {e}"));
    s.set_read_timeout(Some(Duration::from_secs(60))).unwrap();
    let body = body.unwrap_or("");
    write!(s, "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}", body.len()).unwrap();
    let mut reply = String::new();
    s.read_to_string(&mut reply).unwrap();
    let code: u16 =
        reply.split_whitespace().nth(1).unwrap_or_else(|| panic!("no HTTP reply: {reply:?}")).parse().unwrap();
    let json = reply.split_once("\r\n\r\n").map(|(_, b)| b).unwrap_or("");
    (code, serde_json::from_str(json).unwrap_or(serde_json::Value::Null))
}

/// Polls the status until `cond` holds (`secs` at most: a bound for a hung daemon, not a
/// timing the test depends on).
pub fn wait_status(addr: &str, secs: u64, what: &str, cond: impl Fn(&serde_json::Value) -> bool) -> serde_json::Value {
    let t0 = Instant::now();
    loop {
        let (_, s) = http(addr, "GET", "/api/status", None);
        if cond(&s) {
            return s;
        }
        assert!(t0.elapsed() < Duration::from_secs(secs), "{what}: not in {secs} s: {s}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn drives(s: &serde_json::Value) -> &Vec<serde_json::Value> {
    s["drives"].as_array().expect("drives in the status")
}

fn powered(d: &serde_json::Value) -> bool {
    matches!(d["state"].as_str(), Some("operation_enabled" | "switched_on"))
}

/// Every drive out of operation enabled, as the drives report it.
pub fn all_disabled(s: &serde_json::Value) -> bool {
    drives(s).iter().all(|d| matches!(d["state"].as_str(), Some("switch_on_disabled" | "ready_to_switch_on" | "fault")))
}

pub fn all_enabled(s: &serde_json::Value) -> bool {
    drives(s).iter().all(|d| d["state"] == "operation_enabled")
}

fn samples(s: &serde_json::Value) -> Vec<u64> {
    drives(s).iter().map(|d| d["feedback_samples"].as_u64().unwrap_or(0)).collect()
}

/// The status once every drive has sent `n` more feedback samples than in `after`,
/// checking on the way that none is powered.
fn fresh(addr: &str, after: &serde_json::Value, n: u64, trial: &str) -> serde_json::Value {
    let before = samples(after);
    let t0 = Instant::now();
    loop {
        let (_, s) = http(addr, "GET", "/api/status", None);
        let bad: Vec<String> =
            drives(&s).iter().filter(|d| powered(d)).map(|d| format!("node {} {}", d["node"], d["state"])).collect();
        assert!(bad.is_empty(), "{trial}: powered after the E-stop: {bad:?}; {s}");
        assert_eq!(s["mode"], "estop", "{trial}: {s}");
        if samples(&s).iter().zip(&before).all(|(a, b)| *a >= b + n) {
            return s;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "{trial}: no fresh feedback in 60 s: {s}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// E-stop, then every drive disabled.
pub fn estop(addr: &str) -> serde_json::Value {
    let (code, body) = http(addr, "POST", "/api/estop", Some("{}"));
    assert_eq!(code, 200, "E-stop: {body}");
    let at_stop = samples(&http(addr, "GET", "/api/status", None).1);
    wait_status(addr, 60, "every drive disabled after the E-stop", |s| {
        s["mode"] == "estop" && samples(s).iter().zip(&at_stop).all(|(a, b)| *a >= b + 2) && all_disabled(s)
    })
}

/// A procedure to cut short: its name, and the request that starts it.
pub struct Procedure {
    pub name: &'static str,
    pub path: &'static str,
    pub body: &'static str,
    /// Whether it starts from E-stop (a reset) or from enabled drives (a homing).
    pub from_estop: bool,
    /// Its job in the status while it runs.
    pub job: &'static str,
}

pub const RESET: Procedure =
    Procedure { name: "reset", path: "/api/reset", body: "{}", from_estop: true, job: "reset" };
pub const HOMING: Procedure =
    Procedure { name: "homing", path: "/api/mode", body: r#"{"mode": "homing"}"#, from_estop: false, job: "homing" };

/// What the trials saw.
#[derive(Debug, Default)]
pub struct Outcome {
    pub trials: usize,
    /// Trials whose procedure answered other than 200 (it was cut short).
    pub cut_short: usize,
    pub duration: Duration,
}

fn start_state(addr: &str, p: &Procedure) {
    if p.from_estop {
        estop(addr);
    } else {
        let s = http(addr, "GET", "/api/status", None).1;
        if s["mode"] == "estop" {
            let (code, body) = http(addr, "POST", "/api/reset", Some("{}"));
            assert_eq!(code, 200, "reset before a {}: {body}", p.name);
        }
        wait_status(addr, 60, "enabled before the trial", |s| s["mode"] != "estop" && all_enabled(s));
    }
}

/// `n` trials of an E-stop during `p`; panics, saying which trial and what it saw, at the
/// first drive powered after an E-stop.
pub fn estop_during(addr: &str, p: &Procedure, n: usize) -> Outcome {
    // The procedure's own duration, uninterrupted.
    start_state(addr, p);
    let t0 = Instant::now();
    let (code, body) = http(addr, "POST", p.path, Some(p.body));
    let duration = t0.elapsed();
    assert_eq!(code, 200, "{} uninterrupted: {body}", p.name);
    let mut out = Outcome { duration, ..Outcome::default() };
    for k in 0..n {
        start_state(addr, p);
        // Spread over 0 .. 1.2 x the duration, in an order that is not monotonic.
        let delay = duration.mul_f64(1.2 * ((k * 7) % n) as f64 / n as f64);
        let trial = format!("{} trial {k} (E-stop {:.1} ms after the start)", p.name, delay.as_secs_f64() * 1e3);
        let (a, path, body) = (addr.to_string(), p.path, p.body);
        let started = std::thread::spawn(move || http(&a, "POST", path, Some(body)));
        // The E-stop must come after the procedure started: its job shows in the status
        // (or it has answered already, for a procedure quicker than the poll).
        let code = p.job;
        let t = Instant::now();
        while !started.is_finished() && http(addr, "GET", "/api/status", None).1["job"] != code {
            assert!(t.elapsed() < Duration::from_secs(60), "{trial}: the {} never showed as running", p.name);
        }
        std::thread::sleep(delay);
        let (code, body) = http(addr, "POST", "/api/estop", Some("{}"));
        assert_eq!(code, 200, "{trial}: the E-stop answered {body}");
        let (pcode, _) = started.join().unwrap();
        if pcode != 200 {
            out.cut_short += 1;
        }
        // The procedure's job is over (it answered). A drive's TPDO is sampled at a SYNC
        // before the RPDO of that SYNC applies, so the stop shows from the second fresh
        // sample on: judged from there, the drives must be disabled, and stay so.
        let at_stop = samples(&http(addr, "GET", "/api/status", None).1);
        let s = wait_status(addr, 60, &trial, |s| {
            s["mode"] == "estop" && samples(s).iter().zip(&at_stop).all(|(a, b)| *a >= b + 2) && all_disabled(s)
        });
        fresh(addr, &s, 20, &trial);
        out.trials += 1;
    }
    out
}
