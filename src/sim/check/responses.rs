//! The drive_position loop's time responses at the model plant, on the simulated drive's
//! own sampled regulators (`sim::epos2::Axis`, no profile generator, no feedforward
//! input): a raw step, a load step of the skin's force, a jam release, and a step large
//! enough to saturate the current, the last two also without anti-windup. The margins
//! judge the linear loop; these show it in time, with the quantised encoder and the
//! current limit, and refuse a set that does not settle or rings past the stated limits.

use serde::Serialize;

use super::{current_gains, tail_pk_pk};
use crate::config::Config;
use crate::gains::table::factor_of;
use crate::gains::{Factors, GainRow, Loop, Term};
use crate::sim::epos2::{Axis, DriveGains, MOTION_PERIOD_S, Setpoint};
use crate::sim::plant::Plant;

/// A raw step of this many counts: its D kick (K_D e / 1 ms) stays below the current limit
/// for the shipped gains, so it shows the linear loop.
pub const RAW_STEP_COUNTS: f64 = 20.0;
/// A raw step's overshoot above this is ringing a sound PID does not have (PM 40 deg gives
/// about 30 %).
pub const MAX_RAW_OVERSHOOT_PCT: f64 = 60.0;
/// How long a raw, load or saturating step and a jam release may take to settle.
pub const MAX_SETTLING_MS: f64 = 1000.0;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Response {
    pub name: &'static str,
    /// What was done, in words.
    pub test: String,
    /// Overshoot past the target (percent of the step), or a load step's peak deviation
    /// (counts), or a jam release's overshoot (mm).
    pub peak: f64,
    pub peak_unit: &'static str,
    /// Back within one count (or 2 % of the step if larger) and staying: `None` if never.
    pub settling_ms: Option<f64>,
    pub failures: Vec<String>,
    /// Informative only (the counterfactual without anti-windup): never a refusal.
    pub informative: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Responses {
    pub responses: Vec<Response>,
    pub rests_on: Vec<&'static str>,
}

impl Responses {
    pub fn failures(&self) -> impl Iterator<Item = String> + '_ {
        self.responses
            .iter()
            .filter(|r| !r.informative)
            .flat_map(|r| r.failures.iter().map(move |f| format!("{}: {f}", r.name)))
    }
}

fn axis(config: &Config, rows: &[GainRow], winding: bool) -> Axis {
    let units = |l, t| rows.iter().find(|r| r.loop_ == l && r.term == t).map_or(0.0, |r| r.epos as f64);
    let f = Factors::EPOS2;
    let k = |t| units(Loop::Position, t) * factor_of(&f, Loop::Position, t);
    let kv = |t| units(Loop::Speed, t) * factor_of(&f, Loop::Speed, t);
    let mut a = Axis::new(
        Plant::from_config(config),
        config.sim.time_step.as_secs_f64(),
        config.mechanism.encoder_counts_per_rev,
    );
    let mut g = DriveGains { current: current_gains(rows, 1.0), ..DriveGains::default() };
    g.position.kp_a_per_rad = k(Term::P);
    g.position.ki_a_per_rad_s = k(Term::I);
    g.position.kd_a_s_per_rad = k(Term::D);
    g.position.velocity_ff_a_s_per_rad = k(Term::Vff);
    g.position.acceleration_ff_a_s2_per_rad = k(Term::Aff);
    g.velocity.kp_a_s_per_rad = kv(Term::P);
    g.velocity.ki_a_per_rad = kv(Term::I);
    a.set_gains(g);
    a.set_position_winding(winding);
    a.set_velocity_winding(winding);
    a.current_limit_a = f64::from(config.motor.max_current_ma) / 1000.0;
    a
}

fn hold(a: &mut Axis, demand_rad: f64) {
    a.run_motion_period(Setpoint::Position { demand_rad, velocity_rad_s: 0.0, acceleration_rad_s2: 0.0 });
}

/// Overshoot past `target` from `from` (percent of the step) and when the angle came
/// within `band` of the target for good (ms from the step), on samples (t s, rad).
fn figures(samples: &[(f64, f64)], from: f64, target: f64, band: f64) -> (f64, Option<f64>) {
    let step = target - from;
    let over = samples.iter().map(|&(_, x)| (x - target) * step.signum()).fold(0.0f64, f64::max);
    let settled = samples
        .iter()
        .rposition(|&(_, x)| (x - target).abs() > band)
        .map_or(Some(0.0), |k| (k + 1 < samples.len()).then(|| samples[k + 1].0 * 1000.0));
    (100.0 * over / step.abs(), settled)
}

/// A step of `counts` from standstill, for `seconds`: (t, angle) from the step.
fn step(config: &Config, rows: &[GainRow], counts: f64, winding: bool, seconds: f64) -> (Vec<(f64, f64)>, f64) {
    let mut a = axis(config, rows, winding);
    let target = counts * a.rad_per_count();
    // Half a count in, so the quantised encoder reads the target as reached.
    let target = target + 0.5 * a.rad_per_count();
    let n = (seconds / MOTION_PERIOD_S) as usize;
    let samples = (0..n)
        .map(|k| {
            hold(&mut a, target);
            (k as f64 * MOTION_PERIOD_S, a.physics.motion.angle_rad)
        })
        .collect();
    (samples, target)
}

fn settled_within(name: &str, settling_ms: Option<f64>, failures: &mut Vec<String>) {
    match settling_ms {
        None => failures.push(format!("{name} does not settle (or ends in a limit cycle)")),
        Some(ms) if ms > MAX_SETTLING_MS => {
            failures.push(format!("{name} settles in {ms:.0} ms, above {MAX_SETTLING_MS:.0} ms"))
        }
        Some(_) => {}
    }
}

fn raw_step(config: &Config, rows: &[GainRow]) -> Response {
    let (s, target) = step(config, rows, RAW_STEP_COUNTS, false, 1.5);
    let count = target / (RAW_STEP_COUNTS + 0.5);
    let (overshoot, settling) = figures(&s, 0.0, target, count);
    let settling = settling.filter(|_| tail_pk_pk(&s, 1.0) <= 4.0 * count);
    let mut failures = Vec::new();
    if overshoot > MAX_RAW_OVERSHOOT_PCT {
        failures.push(format!("overshoot {overshoot:.1} % > {MAX_RAW_OVERSHOOT_PCT} %"));
    }
    settled_within("it", settling, &mut failures);
    Response {
        name: "raw step",
        test: format!("the position demand steps by {RAW_STEP_COUNTS} counts, no profile, no feedforward"),
        peak: overshoot,
        peak_unit: "%",
        settling_ms: settling,
        failures,
        informative: false,
    }
}

fn load_step(config: &Config, rows: &[GainRow]) -> Response {
    let mut a = axis(config, rows, false);
    let count = a.rad_per_count();
    let target = 0.5 * count;
    for _ in 0..300 {
        hold(&mut a, target);
    }
    // The skin's force at 1 mm of travel, as a torque step on the shaft.
    let torque = Plant::from_config(config).load_torque_nm(1.0);
    a.physics.external_torque_nm = torque;
    let samples: Vec<(f64, f64)> = (0..1500)
        .map(|k| {
            hold(&mut a, target);
            (k as f64 * MOTION_PERIOD_S, a.physics.motion.angle_rad)
        })
        .collect();
    let peak = samples.iter().map(|&(_, x)| (x - target).abs()).fold(0.0, f64::max) / count;
    let (_, settling) = figures(&samples, target + count, target, count);
    let mut failures = Vec::new();
    settled_within("the drive", settling, &mut failures);
    Response {
        name: "load step",
        test: format!("standing, a load of {:.2} mN m (the skin's force at 1 mm) steps on", torque * 1e3),
        peak,
        peak_unit: "counts",
        settling_ms: settling,
        failures,
        informative: false,
    }
}

fn jam_release(config: &Config, rows: &[GainRow], winding: bool) -> Response {
    let mut a = axis(config, rows, winding);
    let cpm = config.mechanism.counts_per_mm();
    let count = a.rad_per_count();
    let target = (0.1 * cpm + 0.5) * count;
    a.physics.locked = true;
    for _ in 0..500 {
        hold(&mut a, target);
    }
    a.physics.locked = false;
    let samples: Vec<(f64, f64)> = (0..2000)
        .map(|k| {
            hold(&mut a, target);
            (k as f64 * MOTION_PERIOD_S, a.physics.motion.angle_rad)
        })
        .collect();
    let (over_pct, settling) = figures(&samples, 0.0, target, count);
    let over_mm = over_pct / 100.0 * 0.1;
    let mut failures = Vec::new();
    settled_within("the released drive", settling, &mut failures);
    let without = if winding { ", without anti-windup" } else { "" };
    Response {
        name: if winding { "jam release, no anti-windup" } else { "jam release" },
        test: format!("the rotor held for 0.5 s 0.1 mm short of its target, then released{without}"),
        peak: over_mm,
        peak_unit: "mm",
        settling_ms: settling,
        failures,
        informative: winding,
    }
}

fn saturating_step(config: &Config, rows: &[GainRow], winding: bool) -> Response {
    let counts = config.mechanism.counts_per_mm();
    let (s, target) = step(config, rows, counts, winding, 3.0);
    let count = target / (counts + 0.5);
    let (overshoot, settling) = figures(&s, 0.0, target, count.max(0.02 * target));
    let mut failures = Vec::new();
    settled_within("it", settling, &mut failures);
    let without = if winding { ", without anti-windup" } else { "" };
    Response {
        name: if winding { "saturating step, no anti-windup" } else { "saturating step" },
        test: format!("the position demand steps by 1 mm: the current limit holds the move{without}"),
        peak: overshoot,
        peak_unit: "%",
        settling_ms: settling,
        failures,
        informative: winding,
    }
}

/// The speed over the last 10 ms (rad/s), as the speed loop's test reads it.
fn speeds(angles: &[f64]) -> Vec<(f64, f64)> {
    (10..angles.len()).map(|i| (i as f64 * MOTION_PERIOD_S, (angles[i] - angles[i - 10]) / 0.01)).collect()
}

/// The velocity PI (host_cascade) at the profile velocity, unloaded: a load step, a jam
/// release, and a step to ten times the profile velocity that the current limit holds
/// (the last two also without anti-windup).
fn speed_run(config: &Config, rows: &[GainRow], what: SpeedTest, winding: bool) -> Response {
    let mut c = config.clone();
    c.sim.skin_stiffness_n_per_mm = 0.0;
    let mut a = axis(&c, rows, winding);
    let w = f64::from(c.profile.velocity_rpm) * std::f64::consts::TAU / 60.0;
    let demand = if what == SpeedTest::Saturating { 10.0 * w } else { w };
    let run = |a: &mut Axis, n: usize, out: &mut Vec<f64>| {
        for _ in 0..n {
            a.run_motion_period(Setpoint::Velocity { demand_rad_s: demand, acceleration_rad_s2: 0.0 });
            out.push(a.physics.motion.angle_rad);
        }
    };
    let mut angles = Vec::new();
    let torque = Plant::from_config(config).load_torque_nm(1.0);
    match what {
        SpeedTest::Load => {
            run(&mut a, 300, &mut angles);
            angles.clear();
            a.physics.external_torque_nm = torque;
        }
        SpeedTest::Jam => {
            a.physics.locked = true;
            run(&mut a, 500, &mut angles);
            angles.clear();
            a.physics.locked = false;
        }
        SpeedTest::Saturating => {}
    }
    run(&mut a, 1500, &mut angles);
    let s = speeds(&angles);
    let band = 0.05 * demand;
    let (peak, settling) = match what {
        SpeedTest::Load => {
            let dip = s.iter().map(|&(_, v)| (demand - v).max(0.0)).fold(0.0, f64::max);
            let back = s
                .iter()
                .rposition(|&(_, v)| (v - demand).abs() > band)
                .map_or(Some(0.0), |k| (k + 1 < s.len()).then(|| s[k + 1].0 * 1000.0));
            (100.0 * dip / demand, back)
        }
        _ => figures(&s, 0.0, demand, band),
    };
    let mut failures = Vec::new();
    settled_within("the speed", settling, &mut failures);
    let without = if winding { ", without anti-windup" } else { "" };
    let (name, test) = match what {
        SpeedTest::Load => (
            "speed: load step",
            format!(
                "at the profile velocity, a load of {:.2} mN m (the skin's force at 1 mm) steps on; the peak is the dip",
                torque * 1e3
            ),
        ),
        SpeedTest::Jam if winding => (
            "speed: jam release, no anti-windup",
            format!("the rotor held 0.5 s at the profile velocity's demand, then released{without}"),
        ),
        SpeedTest::Jam => {
            ("speed: jam release", "the rotor held 0.5 s at the profile velocity's demand, then released".to_string())
        }
        SpeedTest::Saturating if winding => (
            "speed: saturating step, no anti-windup",
            format!("a step to ten times the profile velocity, held by the current limit{without}"),
        ),
        SpeedTest::Saturating => (
            "speed: saturating step",
            "a step to ten times the profile velocity, held by the current limit".to_string(),
        ),
    };
    Response { name, test, peak, peak_unit: "%", settling_ms: settling, failures, informative: winding }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum SpeedTest {
    Load,
    Jam,
    Saturating,
}

/// The responses of the drive's velocity PI (host_cascade, where the drive runs it).
pub fn check_speed(config: &Config, rows: &[GainRow]) -> Responses {
    Responses {
        responses: vec![
            speed_run(config, rows, SpeedTest::Load, false),
            speed_run(config, rows, SpeedTest::Jam, false),
            speed_run(config, rows, SpeedTest::Jam, true),
            speed_run(config, rows, SpeedTest::Saturating, false),
            speed_run(config, rows, SpeedTest::Saturating, true),
        ],
        rests_on: vec![
            "ASSUMPTION: the velocity PI integrates conditionally (anti-windup) while the current is limited",
            "ASSUMPTION: the speed it regulates is the count difference over 1 ms",
        ],
    }
}

/// The responses of the configured position PID (drive_position).
pub fn check(config: &Config, rows: &[GainRow]) -> Responses {
    Responses {
        responses: vec![
            raw_step(config, rows),
            load_step(config, rows),
            jam_release(config, rows, false),
            jam_release(config, rows, true),
            saturating_step(config, rows, false),
            saturating_step(config, rows, true),
        ],
        rests_on: vec![
            "ASSUMPTION: the position PID integrates conditionally (anti-windup): no integration while the current is limited and the error pushes further",
            "ASSUMPTION: the D term acts on the error, unfiltered (a raw step kicks by K_D e / 1 ms)",
        ],
    }
}
