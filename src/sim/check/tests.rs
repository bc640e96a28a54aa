//! The gain check on the shipped configuration, the paper's factor, the paper's position
//! gain and the paper's printed set.

use super::*;

fn od() -> Arc<ObjectDictionary> {
    Arc::new(crate::od::epos2())
}

fn verdict(c: &GainCheck, l: Loop) -> &LoopVerdict {
    c.loops.iter().find(|v| v.loop_ == l).unwrap()
}

#[test]
fn the_default_configuration_passes_with_its_figures() {
    let c = check(&crate::config::builtin(), &od()).unwrap();
    assert!(c.pass(), "{:?}", c.failures());
    let cur = verdict(&c, Loop::Current);
    assert!(cur.stable && cur.overshoot_pct < 2.0, "{cur:?}");
    // IMC at 1500 rad/s: 2 % in about 4 time constants of 0.667 ms.
    assert!(cur.settling_ms.unwrap() < 4.0, "{cur:?}");
    assert!(cur.gain_margin.unwrap() >= 1.5, "{cur:?}");
    let pos = verdict(&c, Loop::Position);
    assert!(pos.stable && pos.overshoot_pct <= 1.0, "{pos:?}");
    assert!(pos.peak_following_error_counts.unwrap() < 20.0, "{pos:?}");
    assert_eq!(pos.following_error_limit_counts, Some(6000));
    // 4 x the position gains ends in a limit cycle (measured: 45 counts peak to peak).
    assert_eq!(pos.gain_margin, Some(3.0), "{pos:?}");
    assert_eq!(cur.gain_margin, Some(6.0), "a delayed integrator loses stability near w_c Ts k = 1");
    assert_eq!(c.sensitivity.len(), 4);
}

#[test]
fn the_papers_current_i_factor_is_refused_by_the_simulation() {
    let mut config = crate::config::builtin();
    config.factors = Factors::PAPER;
    let c = check(&config, &od()).unwrap();
    assert!(!c.pass());
    let cur = verdict(&c, Loop::Current);
    assert!(!cur.stable, "{cur:?}");
    assert!(c.failures().iter().any(|f| f.starts_with("current loop: unstable")), "{:?}", c.failures());
}

#[test]
fn the_papers_position_gain_written_as_200_0_0_is_refused() {
    let mut config = crate::config::builtin();
    config.gains.position = crate::gains::LoopSpec::Explicit(crate::gains::SiLoop::pi(2.0, 0.0));
    let c = check(&config, &od()).unwrap();
    let pos = verdict(&c, Loop::Position);
    assert!(!pos.stable, "{pos:?}");
    assert!(pos.faults.iter().any(|f| f.starts_with("0x8611")), "a following error: {pos:?}");
    assert!(verdict(&c, Loop::Current).pass(), "the current loop alone is fine");
}

#[test]
fn the_papers_printed_set_fails_in_both_loops() {
    let path = std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper-gains.toml"));
    let config = crate::config::load(path).unwrap();
    let c = check(&config, &od()).unwrap();
    assert!(!verdict(&c, Loop::Current).pass() && !verdict(&c, Loop::Position).pass(), "{:?}", c.failures());
}

#[test]
fn step_figures_by_hand() {
    // 0 -> 1 with a peak of 1.2 and settled (within 0.02) from t = 0.3 on.
    let s = [(0.0, 0.0), (0.1, 0.8), (0.2, 1.2), (0.3, 1.01), (0.4, 0.99), (0.5, 1.0)];
    let (overshoot, settling) = step_figures(&s, 0.0, 1.0);
    assert!((overshoot - 20.0).abs() < 1e-9);
    assert!((settling.unwrap() - 300.0).abs() < 1e-9);
    // Still out of the band at the end: not settled.
    assert_eq!(step_figures(&[(0.0, 0.0), (0.1, 0.5)], 0.0, 1.0).1, None);
}

#[test]
fn host_cascade_passes_and_its_host_loop_is_the_slow_one() {
    let mut config = crate::config::builtin();
    config.control.strategy = Strategy::HostCascade;
    let c = check(&config, &od()).unwrap();
    assert!(c.pass(), "{:?}", c.failures());
    assert_eq!(c.loops.len(), 3);
    let speed = verdict(&c, Loop::Speed);
    // The inner-loop PI at 200 rad/s (zero at 50 rad/s): settles in tens of ms.
    assert!(speed.settling_ms.unwrap() < 100.0, "{speed:?}");
    let host = verdict(&c, Loop::Position);
    assert!(host.test.contains("host's P loop"), "{host:?}");
    // K_Pp = 2 1/s is a 0.5 s lag: about four time constants to 2 % (1.97 s), the speed
    // loop's rejection of the skin's load fast enough to add nothing visible.
    let settle = host.settling_ms.unwrap();
    assert!((1800.0..2200.0).contains(&settle), "{host:?}");
}

/// The paper's IMC speed PI (zero at B/J) in host_cascade: with the pitch doubled the
/// host's loop does not settle, and that sensitivity line refuses the set, by name.
#[test]
fn the_imc_speed_pi_is_refused_in_host_cascade_by_its_pitch_line() {
    let mut config = crate::config::builtin();
    config.control.strategy = Strategy::HostCascade;
    config.gains.speed = crate::model::gains::LoopSpec::Imc { bandwidth_rad_s: 200.0 };
    let c = check(&config, &od()).unwrap();
    assert!(!c.pass());
    let f = c.failures();
    assert!(f.iter().any(|f| f.starts_with("with mechanism.travel_mm_per_rev x2 (1)")), "{f:?}");
    assert!(c.loops.iter().all(LoopVerdict::pass), "only the sensitivity fails: {f:?}");
}

#[test]
fn a_limit_cycle_shows_around_the_trend_and_a_creep_does_not() {
    let creep: Vec<(f64, f64)> = (0..100).map(|k| (k as f64 * 0.01, 0.99 + 0.0001 * k as f64)).collect();
    assert!(tail_pk_pk(&creep, 0.0) < 1e-9);
    let cycle: Vec<(f64, f64)> = (0..100).map(|k| (k as f64 * 0.01, 1.0 + 0.01 * (k as f64).sin())).collect();
    assert!(tail_pk_pk(&cycle, 0.0) > 0.015);
}

/// The shipped position PID in time: a raw step of 20 counts overshoots by about a
/// quarter (PM 43.9 deg), a load step and a jam release are taken back within 0.2 s; the
/// drive's anti-windup is what keeps the jam release and the saturating step tame
/// (without it the release overshoots ten times further), and only the runs with it judge.
#[test]
fn the_shipped_position_pid_in_time_and_what_it_owes_to_anti_windup() {
    let config = crate::config::builtin();
    let c = check(&config, &od()).unwrap();
    let r = c.responses.as_ref().expect("drive_position has responses");
    let get = |name: &str| r.responses.iter().find(|x| x.name == name).unwrap_or_else(|| panic!("{name}"));
    let raw = get("raw step");
    assert!((20.0..35.0).contains(&raw.peak), "{raw:?}");
    assert!(raw.settling_ms.unwrap() < 300.0, "{raw:?}");
    let load = get("load step");
    assert!(load.peak > 2.0 && load.settling_ms.unwrap() < 300.0, "{load:?}");
    let (with, without) = (get("jam release"), get("jam release, no anti-windup"));
    assert!(without.peak > 5.0 * with.peak, "{with:?} {without:?}");
    assert!(without.informative && !with.informative);
    let (with, without) = (get("saturating step"), get("saturating step, no anti-windup"));
    assert!(without.peak > 3.0 * with.peak, "{with:?} {without:?}");
    assert!(c.pass(), "{:?}", c.failures());
}

/// A position D so small the margins leave 6.6 deg: its raw step rings past the 60 % limit
/// (the issue measured 91 %), a failure of its own beside the margins'.
#[test]
fn a_raw_step_that_rings_is_refused() {
    let mut config = crate::config::builtin();
    config.gains.position = crate::model::gains::LoopSpec::Explicit(crate::model::gains::SiLoop {
        kp: 1.575,
        ki: 31.5,
        kd: 0.008,
        velocity_ff: 0.000125,
        acceleration_ff: 0.000146,
    });
    let c = check(&config, &od()).unwrap();
    let f = c.failures();
    assert!(f.iter().any(|f| f.starts_with("response: raw step: overshoot") && f.contains("> 60 %")), "{f:?}");
}

/// host_cascade: the drive's velocity PI in time, unloaded: the skin's force at 1 mm
/// stepping on dips the speed by about a quarter and is taken back within 0.1 s; a jam
/// released at the current limit overspeeds (the limit's torque on the bare rotor for a
/// period), and without anti-windup three times as far.
#[test]
fn the_shipped_speed_pi_in_time() {
    let mut config = crate::config::builtin();
    config.control.strategy = Strategy::HostCascade;
    let c = check(&config, &od()).unwrap();
    let r = c.responses.as_ref().expect("host_cascade has the speed loop's responses");
    assert_eq!(r.responses.len(), 5);
    let get = |name: &str| r.responses.iter().find(|x| x.name == name).unwrap_or_else(|| panic!("{name}"));
    let load = get("speed: load step");
    assert!((10.0..50.0).contains(&load.peak) && load.settling_ms.unwrap() < 100.0, "{load:?}");
    let (with, without) = (get("speed: jam release"), get("speed: jam release, no anti-windup"));
    assert!(without.peak > 2.0 * with.peak, "{with:?} {without:?}");
    assert!(with.settling_ms.unwrap() < 200.0, "{with:?}");
    assert!(c.pass(), "{:?}", c.failures());
}
