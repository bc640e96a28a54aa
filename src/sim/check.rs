//! The gain check: no gain set reaches a drive before a simulation of the drive's own
//! sampled loops has shown it sound. The simulated EPOS2 (`sim::epos2`, regulating with
//! the drive's factors `Factors::EPOS2`, so a wrong configured factor is caught) runs the
//! EPOS units morphd would write, on the motor model, loop by loop:
//!
//! - current loop: a locked-rotor 1 A step through the 0.1 ms current PI;
//! - position loop, strategy `drive_position` (profile position mode on the drive): a
//!   1 mm move with the configured profile (overshoot, 2 % settling) and a move over the
//!   whole travel (the peak following error against 0x6065);
//! - strategy `host_cascade` (velocity mode on the drive, the host's P loop at every
//!   SYNC): the speed loop's step to the profile velocity, unloaded (the loop's own
//!   response, on the speed averaged over 10 ms as an encoder shows it), and the host's
//!   position loop: a 1 mm step of the measured quantity (skin or encoder), one SYNC
//!   period late, with the skin load; its margin is on K_Pp.
//!
//! A loop is stable when its response settles within the window (stays in 2 % of the
//! step), ends still (no limit cycle: over the last part of the window, around its trend,
//! the current moves by less than 0.5 % of its step, the position by at most 4 encoder
//! counts), and the drive raised no fault. The margin is the largest factor (of 1.5, 2, 3, 4, 6, 8) by which that loop's
//! gains can be multiplied and the loop still settles. The check is repeated with the
//! assumptions the paper does not give (mechanism pitch, skin stiffness) halved and
//! doubled. Pure: no I/O, no clock.

use std::sync::Arc;

use serde::Serialize;

use super::epos2::current::CurrentRegulator;
use super::epos2::gains::CurrentGains;
use super::epos2::{Axis, CURRENT_PERIOD_S, DriveGains, MOTION_PERIOD_S, Setpoint};
use super::offline::{Scenario, run_epos2};
use super::plant::{Physics, Plant};
use crate::canopen::ObjectIndex;
use crate::config::{Config, Strategy};
use crate::gains::table::factor_of;
use crate::gains::{Factors, GainError, GainRow, Loop, Term, gain_table};
use crate::od::{ObjectDictionary, Value};

/// The gain factors tried for the margin, in order.
const MARGIN_STEPS: [f64; 6] = [1.5, 2.0, 3.0, 4.0, 6.0, 8.0];

/// What the simulation of one loop showed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoopVerdict {
    #[serde(rename = "loop")]
    pub loop_: Loop,
    /// The test the figures come from.
    pub test: String,
    pub stable: bool,
    /// Peak beyond the target, in percent of the step.
    pub overshoot_pct: f64,
    /// Time from the step until the response stays within 2 % of it.
    pub settling_ms: Option<f64>,
    /// The largest tested factor on this loop's gains that still settles (`None`: not
    /// stable as configured; 8 means at least 8).
    pub gain_margin: Option<f64>,
    /// Position loop: the largest |demand - actual| over a move of the whole travel.
    pub peak_following_error_counts: Option<f64>,
    /// 0x6065 as commissioned.
    pub following_error_limit_counts: Option<u32>,
    /// EMCY codes the simulated drive raised.
    pub faults: Vec<String>,
    /// What fails, in words with the figure; empty when the loop passes.
    pub failures: Vec<String>,
}

impl LoopVerdict {
    /// A verdict from its figures; `judge` adds the failures.
    fn new(loop_: Loop, test: String, stable: bool, figures: (f64, Option<f64>), gain_margin: Option<f64>) -> Self {
        LoopVerdict {
            loop_,
            test,
            stable,
            overshoot_pct: figures.0,
            settling_ms: figures.1,
            gain_margin,
            peak_following_error_counts: None,
            following_error_limit_counts: None,
            faults: Vec::new(),
            failures: Vec::new(),
        }
    }

    pub fn pass(&self) -> bool {
        self.failures.is_empty()
    }
}

/// The check repeated with an assumption changed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Sensitivity {
    pub assumption: &'static str,
    pub factor: f64,
    pub value: f64,
    pub pass: bool,
    pub failures: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GainCheck {
    pub strategy: Strategy,
    pub loops: Vec<LoopVerdict>,
    pub sensitivity: Vec<Sensitivity>,
    /// `drive_position`: the margins of the drive's sampled position loop.
    pub margins: Option<margins::MarginCheck>,
    /// The time responses of the loop the drive closes outermost: `drive_position` the
    /// position PID's raw step, load step, jam release and saturating step; `host_cascade`
    /// the velocity PI's load step, jam release and saturating step.
    pub responses: Option<responses::Responses>,
}

impl GainCheck {
    /// The configured set passes: every loop's simulation, the sampled loop's margins, and
    /// every sensitivity line (an assumption halved or doubled under which a loop fails is
    /// a refusal: the set rests on a value the paper does not give).
    pub fn pass(&self) -> bool {
        self.loops.iter().all(LoopVerdict::pass)
            && self.margins.as_ref().is_none_or(|m| m.failures.is_empty())
            && self.sensitivity.iter().all(|s| s.pass)
            && self.responses.as_ref().is_none_or(|r| r.failures().next().is_none())
    }

    /// Every failure, with its loop: for refusals and reports.
    pub fn failures(&self) -> Vec<String> {
        let loops = self.loops.iter().flat_map(|l| l.failures.iter().map(move |f| format!("{} loop: {f}", l.loop_)));
        let margins =
            self.margins.iter().flat_map(|m| m.failures.iter().map(move |f| format!("{} loop margins: {f}", m.loop_)));
        let sensitivity = self
            .sensitivity
            .iter()
            .filter(|s| !s.pass)
            .map(|s| format!("with {} x{} ({}): {}", s.assumption, s.factor, s.value, s.failures.join("; ")));
        let responses = self.responses.iter().flat_map(|r| r.failures().map(|f| format!("response: {f}")));
        loops.chain(margins).chain(sensitivity).chain(responses).collect()
    }
}

/// The gains as the drive holds them: the EPOS units of every row (in range or not: an
/// unwritable value is refused elsewhere, and is still simulated here).
fn gain_values(rows: &[GainRow], scale: impl Fn(Loop) -> f64) -> Vec<(ObjectIndex, Value)> {
    rows.iter().map(|r| (r.object, Value::Signed((r.epos as f64 * scale(r.loop_)).round() as i64))).collect()
}

/// Everything commissioning writes to the first drive, with these gain values.
fn params(config: &Config, gains: Vec<(ObjectIndex, Value)>) -> Vec<(ObjectIndex, Value)> {
    let (before, after) = crate::drive_plan::drive_params(config, &config.drives[0]);
    let mut out: Vec<(ObjectIndex, Value)> = before.into_iter().map(|p| (p.object, p.value)).collect();
    out.extend(gains);
    out.extend(after.into_iter().map(|p| (p.object, p.value)));
    out
}

/// Overshoot (percent of `target`) and 2 % settling time of a sampled response.
fn step_figures(samples: &[(f64, f64)], start_s: f64, target: f64) -> (f64, Option<f64>) {
    let peak = samples.iter().map(|&(_, x)| x).fold(f64::MIN, f64::max);
    let overshoot = ((peak - target) / target * 100.0).max(0.0);
    let band = 0.02 * target.abs();
    let last_out = samples.iter().rposition(|&(_, x)| (x - target).abs() > band);
    let settling = match last_out {
        None => Some(0.0),
        Some(i) if i + 1 < samples.len() => Some((samples[i + 1].0 - start_s) * 1000.0),
        Some(_) => None,
    };
    (overshoot, settling)
}

/// The peak-to-peak of the samples after `from_s` around their straight-line trend: an
/// oscillation (a limit cycle) shows, a slow creep towards the target does not.
fn tail_pk_pk(samples: &[(f64, f64)], from_s: f64) -> f64 {
    let tail: Vec<(f64, f64)> = samples.iter().copied().filter(|&(t, _)| t >= from_s).collect();
    let n = tail.len() as f64;
    if tail.len() < 2 {
        return 0.0;
    }
    let (mt, mx) = (tail.iter().map(|p| p.0).sum::<f64>() / n, tail.iter().map(|p| p.1).sum::<f64>() / n);
    let var: f64 = tail.iter().map(|p| (p.0 - mt).powi(2)).sum();
    let slope = if var > 0.0 { tail.iter().map(|p| (p.0 - mt) * (p.1 - mx)).sum::<f64>() / var } else { 0.0 };
    let residual = tail.iter().map(|&(t, x)| x - (mx + slope * (t - mt)));
    let (lo, hi) = residual.fold((f64::MAX, f64::MIN), |(lo, hi), r| (lo.min(r), hi.max(r)));
    hi - lo
}

/// The current loop's locked-rotor 1 A step (20 ms), gains scaled by `k`: overshoot and
/// settling time, the latter `None` when it does not settle or ends in a limit cycle.
fn current_step(config: &Config, rows: &[GainRow], k: f64) -> (f64, Option<f64>) {
    let gains = current_gains(rows, k);
    let mut physics = Physics::new(Plant::from_config(config), config.sim.time_step.as_secs_f64());
    physics.locked = true;
    let steps = ((CURRENT_PERIOD_S / physics.dt_s()).round() as usize).max(1);
    let mut regulator = CurrentRegulator::new(gains);
    let mut samples = Vec::new();
    let mut t = 0.0;
    while t < 0.02 {
        let u = regulator.sample(1.0, physics.motion.current_a, physics.plant.motor.supply_v);
        for _ in 0..steps {
            physics.step(u);
            t += physics.dt_s();
        }
        samples.push((t, physics.motion.current_a));
    }
    let (overshoot, settling) = step_figures(&samples, 0.0, 1.0);
    let still = tail_pk_pk(&samples, 0.015) < 0.005;
    (overshoot, settling.filter(|_| still))
}

fn current_verdict(config: &Config, rows: &[GainRow]) -> LoopVerdict {
    let (overshoot_pct, settling_ms) = current_step(config, rows, 1.0);
    let stable = settling_ms.is_some();
    let gain_margin = stable.then(|| margin(|k| current_step(config, rows, k).1.is_some()));
    let test = "locked-rotor 1 A step through the 0.1 ms current PI".to_string();
    let mut v = LoopVerdict::new(Loop::Current, test, stable, (overshoot_pct, settling_ms), gain_margin);
    judge(&mut v, config.max_overshoot_pct);
    v
}

/// A profile position move of `height_mm` from 0 at 0.1 s, long enough to settle.
fn position_move(config: &Config, od: &Arc<ObjectDictionary>, rows: &[GainRow], k: f64, height_mm: f64) -> Move {
    let p = &config.profile;
    let mm_per_rev = config.mechanism.travel_mm_per_rev;
    let v = f64::from(p.velocity_rpm) / 60.0 * mm_per_rev;
    let a = f64::from(p.acceleration_rpm_s.min(p.deceleration_rpm_s)) / 60.0 * mm_per_rev;
    let seconds = 0.1 + height_mm / v + v / a + 1.5;
    let gains = gain_values(rows, |l| if l == Loop::Position { k } else { 1.0 });
    let run = run_epos2(
        config,
        Arc::clone(od),
        &params(config, gains),
        Scenario::Step { height_mm, at_s: 0.1 },
        seconds,
        MOTION_PERIOD_S,
        None,
    );
    let cpm = config.mechanism.counts_per_mm();
    let samples: Vec<(f64, f64)> = run.samples.iter().map(|s| (s.t_s, s.position_mm)).collect();
    let (overshoot_pct, settling_ms) = step_figures(&samples, 0.1, height_mm);
    let following = run.samples.iter().map(|s| (s.demand_mm - s.position_mm).abs() * cpm).fold(0.0, f64::max);
    let tail_counts = tail_pk_pk(&samples, seconds - 0.5) * cpm;
    let faults = run
        .faults
        .iter()
        .map(|&(t, c)| format!("0x{c:04X} ({}) at {t:.3} s", crate::canopen::emcy::describe_epos2(c)))
        .collect();
    let settling_ms = settling_ms.filter(|_| tail_counts <= MAX_TAIL_COUNTS);
    Move { overshoot_pct, settling_ms, following, faults }
}

/// The position may dither by a count or two at standstill (the encoder's quantisation);
/// more is a limit cycle.
const MAX_TAIL_COUNTS: f64 = 4.0;

struct Move {
    overshoot_pct: f64,
    /// `None` when it does not settle or ends in a limit cycle.
    settling_ms: Option<f64>,
    following: f64,
    faults: Vec<String>,
}

impl Move {
    fn stable(&self) -> bool {
        self.faults.is_empty() && self.settling_ms.is_some()
    }
}

fn position_verdict(config: &Config, od: &Arc<ObjectDictionary>, rows: &[GainRow]) -> LoopVerdict {
    let one = position_move(config, od, rows, 1.0, 1.0);
    let full = config.drives[0].travel_max_mm.max(-config.drives[0].travel_min_mm);
    let travel = position_move(config, od, rows, 1.0, full);
    let stable = one.stable() && travel.stable();
    let gain_margin = stable.then(|| margin(|k| position_move(config, od, rows, k, 1.0).stable()));
    let limit = config.profile.max_following_error_counts;
    let mut faults = one.faults.clone();
    faults.extend(travel.faults.iter().cloned());
    let test =
        format!("profile position moves of 1 mm and {full} mm with the configured profile, PID + feedforward at 1 ms");
    let mut v = LoopVerdict::new(Loop::Position, test, stable, (one.overshoot_pct, one.settling_ms), gain_margin);
    v.peak_following_error_counts = Some(travel.following);
    v.following_error_limit_counts = Some(limit);
    v.faults = faults;
    judge(&mut v, config.max_overshoot_pct);
    if travel.following > f64::from(limit) {
        v.failures.push(format!(
            "peak following error {:.0} counts over a {full} mm move, above 0x6065 = {limit}",
            travel.following
        ));
    }
    v
}

/// The largest factor of `MARGIN_STEPS` still stable (1 when 1.5 already is not).
fn margin(stable_at: impl Fn(f64) -> bool) -> f64 {
    let mut best = 1.0;
    for k in MARGIN_STEPS {
        if !stable_at(k) {
            break;
        }
        best = k;
    }
    best
}

fn judge(v: &mut LoopVerdict, max_overshoot_pct: f64) {
    if !v.stable {
        let why = if v.faults.is_empty() {
            "does not settle, or ends in a limit cycle".to_string()
        } else {
            format!("faults: {}", v.faults.join(", "))
        };
        v.failures.push(format!("unstable in the drive's sampled loops: {why}"));
    }
    if v.overshoot_pct > max_overshoot_pct {
        v.failures.push(format!(
            "step overshoot {:.1} % above gains.max_overshoot_pct = {max_overshoot_pct} %",
            v.overshoot_pct
        ));
    }
}

fn loops(config: &Config, od: &Arc<ObjectDictionary>) -> Result<Vec<LoopVerdict>, GainError> {
    let rows = gain_table(&config.gains.resolve(&config.motor), &config.factors, od)?;
    Ok(match config.control.strategy {
        Strategy::DrivePosition => vec![current_verdict(config, &rows), position_verdict(config, od, &rows)],
        Strategy::HostCascade => {
            vec![current_verdict(config, &rows), speed_verdict(config, &rows), host_verdict(config, od, &rows)]
        }
    })
}

/// The speed loop's step to the profile velocity from standstill, unloaded, gains scaled
/// by `k`: figures on the speed averaged over 10 ms.
fn speed_step(config: &Config, rows: &[GainRow], k: f64) -> (f64, Option<f64>) {
    let mut c = config.clone();
    c.sim.skin_stiffness_n_per_mm = 0.0;
    let units = |t| rows.iter().find(|r| r.loop_ == Loop::Speed && r.term == t).map_or(0.0, |r| r.epos as f64);
    let f = Factors::EPOS2;
    let mut axis = Axis::new(Plant::from_config(&c), c.sim.time_step.as_secs_f64(), c.mechanism.encoder_counts_per_rev);
    let mut g = DriveGains { current: current_gains(rows, 1.0), ..DriveGains::default() };
    g.velocity.kp_a_s_per_rad = k * units(Term::P) * factor_of(&f, Loop::Speed, Term::P);
    g.velocity.ki_a_per_rad = k * units(Term::I) * factor_of(&f, Loop::Speed, Term::I);
    axis.set_gains(g);
    axis.current_limit_a = f64::from(c.motor.max_current_ma) / 1000.0;
    let w = f64::from(c.profile.velocity_rpm) * std::f64::consts::TAU / 60.0;
    let mut angle = Vec::new();
    for _ in 0..600 {
        axis.run_motion_period(Setpoint::Velocity { demand_rad_s: w, acceleration_rad_s2: 0.0 });
        angle.push(axis.physics.motion.angle_rad);
    }
    let samples: Vec<(f64, f64)> =
        (10..angle.len()).map(|i| (i as f64 * MOTION_PERIOD_S, (angle[i] - angle[i - 10]) / 0.01)).collect();
    let (overshoot, settling) = step_figures(&samples, 0.0, w);
    let still = tail_pk_pk(&samples, 0.4) < 0.04 * w;
    (overshoot, settling.filter(|_| still))
}

fn speed_verdict(config: &Config, rows: &[GainRow]) -> LoopVerdict {
    let (overshoot_pct, settling_ms) = speed_step(config, rows, 1.0);
    let stable = settling_ms.is_some();
    let gain_margin = stable.then(|| margin(|k| speed_step(config, rows, k).1.is_some()));
    let test = format!(
        "step to the profile velocity ({} rpm) in velocity mode, unloaded, PI at 1 ms",
        config.profile.velocity_rpm
    );
    let mut v = LoopVerdict::new(Loop::Speed, test, stable, (overshoot_pct, settling_ms), gain_margin);
    // An inner loop is judged by its sampled margins (`margins::check`), not by a raw
    // step's overshoot: a well-damped inner PI with its zero near its crossover overshoots
    // a raw step by 25-40 % (issue 22); the figure is shown.
    judge(&mut v, f64::INFINITY);
    v
}

/// The host's position loop: a 1 mm step of the measured quantity, K_Pp scaled by `k`.
fn host_step(config: &Config, od: &Arc<ObjectDictionary>, rows: &[GainRow], k: f64) -> Move {
    let mut c = config.clone();
    c.control.position_kp_per_s *= k;
    let seconds = 6.0;
    let run = run_epos2(
        &c,
        Arc::clone(od),
        &params(&c, gain_values(rows, |_| 1.0)),
        Scenario::Step { height_mm: 1.0, at_s: 0.1 },
        seconds,
        MOTION_PERIOD_S,
        None,
    );
    let measured = |s: &super::offline::SimSample| match c.control.feedback {
        crate::config::FeedbackSource::Lvdt => s.skin_mm,
        crate::config::FeedbackSource::Encoder => s.position_mm,
    };
    let samples: Vec<(f64, f64)> = run.samples.iter().map(|s| (s.t_s, measured(s))).collect();
    let (overshoot_pct, settling_ms) = step_figures(&samples, 0.1, 1.0);
    let cpm = c.mechanism.counts_per_mm();
    let tail_counts = tail_pk_pk(&samples, seconds - 0.5) * cpm;
    let faults = run.faults.iter().map(|&(t, code)| format!("0x{code:04X} at {t:.3} s")).collect();
    Move { overshoot_pct, settling_ms: settling_ms.filter(|_| tail_counts <= MAX_TAIL_COUNTS), following: 0.0, faults }
}

fn host_verdict(config: &Config, od: &Arc<ObjectDictionary>, rows: &[GainRow]) -> LoopVerdict {
    let step = host_step(config, od, rows, 1.0);
    let stable = step.stable();
    let gain_margin = stable.then(|| margin(|k| host_step(config, od, rows, k).stable()));
    let test = format!(
        "the host's P loop (K_Pp = {} 1/s on the {}, one SYNC of {} ms late): a 1 mm step with the skin load",
        config.control.position_kp_per_s,
        match config.control.feedback {
            crate::config::FeedbackSource::Lvdt => "LVDT",
            crate::config::FeedbackSource::Encoder => "encoder",
        },
        config.network.sync_period.as_millis()
    );
    let mut v = LoopVerdict::new(Loop::Position, test, stable, (step.overshoot_pct, step.settling_ms), gain_margin);
    v.faults = step.faults;
    judge(&mut v, config.max_overshoot_pct);
    v
}

fn current_gains(rows: &[GainRow], k: f64) -> CurrentGains {
    let units = |t| rows.iter().find(|r| r.loop_ == Loop::Current && r.term == t).map_or(0.0, |r| r.epos as f64);
    let f = Factors::EPOS2;
    CurrentGains {
        kp_v_per_a: k * units(Term::P) * factor_of(&f, Loop::Current, Term::P),
        ki_v_per_a_s: k * units(Term::I) * factor_of(&f, Loop::Current, Term::I),
    }
}

/// Checks the configured gains for the configured strategy, with the sensitivity lines.
pub fn check(config: &Config, od: &Arc<ObjectDictionary>) -> Result<GainCheck, GainError> {
    let loops = loops(config, od)?;
    // The assumptions the paper does not give, each halved and doubled.
    type Knob = fn(&mut Config) -> &mut f64;
    let knobs: [(&'static str, Knob); 2] = [
        ("mechanism.travel_mm_per_rev", |c| &mut c.mechanism.travel_mm_per_rev),
        ("sim.skin_stiffness_n_per_mm", |c| &mut c.sim.skin_stiffness_n_per_mm),
    ];
    let mut sensitivity = Vec::new();
    for factor in [0.5, 2.0] {
        for (name, knob) in knobs {
            let mut c = config.clone();
            *knob(&mut c) *= factor;
            let value = *knob(&mut c);
            sensitivity.push(sensitivity_line(name, factor, value, &c, od)?);
        }
    }
    let rows = gain_table(&config.gains.resolve(&config.motor), &config.factors, od)?;
    let margins = Some(margins::check(config, &rows));
    let responses = Some(match config.control.strategy {
        Strategy::DrivePosition => responses::check(config, &rows),
        Strategy::HostCascade => responses::check_speed(config, &rows),
    });
    Ok(GainCheck { strategy: config.control.strategy, loops, sensitivity, margins, responses })
}

fn sensitivity_line(
    assumption: &'static str,
    factor: f64,
    value: f64,
    config: &Config,
    od: &Arc<ObjectDictionary>,
) -> Result<Sensitivity, GainError> {
    let rows = gain_table(&config.gains.resolve(&config.motor), &config.factors, od)?;
    // The margins are left out here: the line says pass or fail and why.
    let mut failures = Vec::new();
    let (overshoot, settling) = current_step(config, &rows, 1.0);
    if settling.is_none() || overshoot > config.max_overshoot_pct {
        failures.push(format!("current loop: overshoot {overshoot:.1} %, settles: {}", settling.is_some()));
    }
    let one = match config.control.strategy {
        Strategy::DrivePosition => position_move(config, od, &rows, 1.0, 1.0),
        Strategy::HostCascade => host_step(config, od, &rows, 1.0),
    };
    if !one.stable() || one.overshoot_pct > config.max_overshoot_pct {
        failures.push(format!("position loop: overshoot {:.1} %, stable: {}", one.overshoot_pct, one.stable()));
    }
    if one.following > f64::from(config.profile.max_following_error_counts) {
        failures.push(format!("position loop: following error {:.0} counts", one.following));
    }
    Ok(Sensitivity { assumption, factor, value, pass: failures.is_empty(), failures })
}

pub mod margins;
pub mod responses;

#[cfg(test)]
mod tests;
