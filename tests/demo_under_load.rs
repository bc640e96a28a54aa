//! `morphd demo` with the built-in configuration on a loaded host (issue 19): a busy loop
//! on every core and the whole process stopped (SIGSTOP, SIGCONT) for 60 ms in every
//! second, for 60 s (`MORPHD_STRESS_SECONDS`): no fault, no E-stop, the wing at its
//! flight case. Then one stall of 1 s, longer than the drives' own budget (the master
//! heartbeat, 100 ms x 3): it ends in a safe stop, every drive unpowered.
//!
//! The stalls are wall-clock by nature (that is the scenario); what is asserted does not
//! depend on how fast the machine is, only on the daemon getting a fair share of it.

#[path = "common/demo.rs"]
mod demo;
#[path = "common/stop_trials.rs"]
mod stop_trials;

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use stop_trials::{all_disabled, all_enabled, http, wait_status};

fn signal(pid: i32, sig: libc::c_int) {
    // SAFETY: kill(2) on the child this test started and still holds.
    assert_eq!(unsafe { libc::kill(pid, sig) }, 0, "kill({pid}, {sig})");
}

fn faults(s: &serde_json::Value) -> Vec<String> {
    s["drives"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|d| d["fault"].as_str().map(|f| format!("node {}: {f}", d["node"])))
        .collect()
}

#[test]
fn the_demo_holds_its_flight_case_under_busy_cores_and_60_ms_stalls_and_a_long_stall_stops_it() {
    let seconds: u64 = std::env::var("MORPHD_STRESS_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(60);
    let (d, addr) = demo::start(&[]);
    wait_status(&addr, 120, "the demo's drives enabled", |s| s["mode"] == "flight_case" && all_enabled(s));
    let pid = i32::try_from(d.0.id()).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let cores = std::thread::available_parallelism().map_or(2, |n| n.get());
    let spinners: Vec<_> = (0..cores)
        .map(|_| {
            let stop = Arc::clone(&stop);
            std::thread::spawn(move || {
                let mut x = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                }
            })
        })
        .collect();
    let t0 = Instant::now();
    let mut stalls = 0;
    while t0.elapsed() < Duration::from_secs(seconds) {
        std::thread::sleep(Duration::from_millis(940));
        signal(pid, libc::SIGSTOP);
        std::thread::sleep(Duration::from_millis(60));
        signal(pid, libc::SIGCONT);
        stalls += 1;
        let (_, s) = http(&addr, "GET", "/api/status", None);
        let t = t0.elapsed().as_secs_f64();
        assert_eq!(s["mode"], "flight_case", "after {t:.1} s ({stalls} stalls): {s}");
        assert!(faults(&s).is_empty(), "after {t:.1} s ({stalls} stalls): {:?}", faults(&s));
        assert!(all_enabled(&s), "after {t:.1} s: {s}");
    }
    stop.store(true, Ordering::Relaxed);
    for s in spinners {
        s.join().unwrap();
    }
    let (_, s) = http(&addr, "GET", "/api/status", None);
    assert_eq!(s["counters"]["heartbeat_losses"], 0, "{s}");
    eprintln!("{stalls} stalls of 60 ms under {cores} busy loops: no fault; log: {}", s["log"]);
    // Every stall makes the feedback late; the log tells the first and then one sum per
    // 10 s (issue 35: 501 of 514 lines were these), the counter has them all.
    let late =
        s["log"].as_array().unwrap().iter().filter(|l| l.as_str().unwrap().contains("feedback TPDO late")).count();
    assert!(late <= 2 + seconds as usize / 10, "{late} late-feedback lines for {stalls} stalls: {}", s["log"]);
    let counted = s["counters"]["feedback_late"].as_u64().unwrap();
    assert!(counted >= stalls / 2, "{counted} drives counted late in {stalls} stalls of 60 ms: {s}");
    // One stall longer than the drives' budget: a safe stop (the drives' own heartbeat
    // watch, or the daemon's on the late feedback, whichever comes first).
    signal(pid, libc::SIGSTOP);
    std::thread::sleep(Duration::from_secs(1));
    signal(pid, libc::SIGCONT);
    let s = wait_status(&addr, 60, "a safe stop after a 1 s stall", |s| s["mode"] == "estop" && all_disabled(s));
    assert!(!faults(&s).is_empty(), "the stop says why: {s}");
    eprintln!("after the 1 s stall: {:?}", faults(&s));
}
