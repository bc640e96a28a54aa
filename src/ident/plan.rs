//! What `morphd identify` does to one drive, in profile position moves relative to where
//! it stands: a small slow probe on the configured pitch (to learn the scale), slow moves
//! across the window (pitch and stiffness), then fast moves whose acceleration is chosen
//! so that the inertia, taken at twice the model's, needs at most 60 % of the current
//! bound (inertia and friction). Every target is inside the window; the executor stops
//! the drive if the skin (LVDT) leaves it or the current passes the bound anyway.

use super::fit::Phase;
use crate::config::Config;

/// The experiment's limits (the command line's `--window-mm`, `--max-current-a`,
/// `--slow-mm-s`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Options {
    /// Half-width of the travel window around the starting point, skin mm (LVDT).
    pub window_mm: f64,
    /// The current the drive may draw, A.
    pub max_current_a: f64,
    /// The slow moves' speed, actuator mm/s.
    pub slow_mm_s: f64,
}

/// The accepted ranges of the options, for their errors.
pub const WINDOW_MM: (f64, f64) = (0.05, 2.0);
pub const SLOW_MM_S: (f64, f64) = (0.05, 5.0);

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("--window-mm {0}: accepted {min} to {max} mm (skin displacement either side of where the drive stands)", min = WINDOW_MM.0, max = WINDOW_MM.1)]
    Window(f64),
    #[error("--slow-mm-s {0}: accepted {min} to {max} mm/s", min = SLOW_MM_S.0, max = SLOW_MM_S.1)]
    Slow(f64),
    #[error(
        "--max-current-a {got}: accepted above 0 and up to the motor's continuous current, {max} A ([motor] continuous_current_ma)"
    )]
    Current { got: f64, max: f64 },
    #[error(
        "the current bound {bound_a} A leaves no current to accelerate with: the skin alone needs {spring_a:.3} A at 60 % of the window (raise --max-current-a or narrow --window-mm)"
    )]
    NoHeadroom { bound_a: f64, spring_a: f64 },
    #[error(
        "the slow speed {rpm:.2} rpm at a pitch of {pitch_mm} mm/rev is below the 1 rpm a profile velocity can be: raise --slow-mm-s"
    )]
    TooSlow { rpm: f64, pitch_mm: f64 },
    #[error("the fast moves cannot be planned on an inertia of {0} kg m^2")]
    Inertia(f64),
}

impl Options {
    /// The defaults: +-0.3 mm, half the motor's continuous current, 0.5 mm/s.
    pub fn defaults(config: &Config) -> Options {
        Options {
            window_mm: 0.3,
            max_current_a: f64::from(config.motor.continuous_current_ma) / 2000.0,
            slow_mm_s: 0.5,
        }
    }

    pub fn check(&self, config: &Config) -> Result<(), PlanError> {
        if !(WINDOW_MM.0..=WINDOW_MM.1).contains(&self.window_mm) {
            return Err(PlanError::Window(self.window_mm));
        }
        if !(SLOW_MM_S.0..=SLOW_MM_S.1).contains(&self.slow_mm_s) {
            return Err(PlanError::Slow(self.slow_mm_s));
        }
        let max = f64::from(config.motor.continuous_current_ma) / 1000.0;
        if !(self.max_current_a > 0.0 && self.max_current_a <= max) {
            return Err(PlanError::Current { got: self.max_current_a, max });
        }
        Ok(())
    }
}

/// One profiled move: to `skin_mm` from the starting point (skin displacement), with
/// the drive's profile velocity and acceleration (= deceleration).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leg {
    pub phase: Phase,
    pub skin_mm: f64,
    pub velocity_rpm: u32,
    pub acceleration_rpm_s: u32,
}

/// How skin mm become encoder counts: the pitch and the linkage's divider as known so far.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scale {
    pub pitch_mm_per_rev: f64,
    pub divider: f64,
    pub counts_per_rev: f64,
}

impl Scale {
    pub fn counts(&self, skin_mm: f64) -> f64 {
        skin_mm / self.divider / self.pitch_mm_per_rev * self.counts_per_rev
    }
}

fn slow_rpm(o: &Options, pitch_mm: f64) -> Result<u32, PlanError> {
    let rpm = o.slow_mm_s / pitch_mm * 60.0;
    if rpm < 1.0 {
        return Err(PlanError::TooSlow { rpm, pitch_mm });
    }
    Ok(rpm.round() as u32)
}

fn slow(o: &Options, phase: Phase, pitch_mm: f64, targets: &[f64]) -> Result<Vec<Leg>, PlanError> {
    let v = slow_rpm(o, pitch_mm)?;
    // Up to speed in 50 ms: the moves are at constant speed nearly all the way.
    let a = v.saturating_mul(20);
    Ok(targets
        .iter()
        .map(|&f| Leg { phase, skin_mm: f * o.window_mm, velocity_rpm: v, acceleration_rpm_s: a })
        .collect())
}

/// The probe: a quarter of the window each way, on the configured pitch (a pitch twice
/// the configured one still stays inside half the window).
pub fn probe(o: &Options, configured_pitch_mm: f64) -> Result<Vec<Leg>, PlanError> {
    slow(o, Phase::Probe, configured_pitch_mm, &[0.25, -0.25, 0.0])
}

/// The slow moves: 80 % of the window each way, twice, on the probe's pitch.
pub fn slow_moves(o: &Options, pitch_mm: f64) -> Result<Vec<Leg>, PlanError> {
    slow(o, Phase::Slow, pitch_mm, &[0.8, -0.8, 0.8, -0.8, 0.0])
}

/// The first fast moves, gentle: one out and back at 60 % of the window, accelerated for
/// 60 % of the bound at four times the model's inertia once the skin's current is taken
/// out (a plant up to four times heavier than the model stays inside 60 % of the bound).
/// Their inertia plans the rest ([`fast_moves`]).
pub fn gentle_moves(
    o: &Options,
    config: &Config,
    scale: &Scale,
    skin_stiffness_n_per_mm: f64,
) -> Result<Vec<Leg>, PlanError> {
    let legs = moves(o, config, scale, skin_stiffness_n_per_mm, 4.0 * config.motor.inertia_kg_m2)?;
    Ok(vec![legs(0.6), legs(-0.6), legs(0.0)])
}

/// The fast moves between 60 % of the window each way, three times, their acceleration
/// scaled from the gentle moves' by the current those drew: the peak current grows with
/// the acceleration (the inertia's current, and the position loop's answer to a model
/// inertia that is not the plant's), so the gentle moves' acceleration times
/// (65 % of the bound - the skin's current) / (their peak - the skin's current), at most
/// eight times theirs. The speed limit is three quarters of a triangle's peak (so each
/// move has a stretch at constant speed, which tells viscous friction from inertia).
pub fn fast_moves(
    o: &Options,
    config: &Config,
    scale: &Scale,
    skin_stiffness_n_per_mm: f64,
    gentle: &Leg,
    gentle_peak_a: f64,
) -> Result<Vec<Leg>, PlanError> {
    let spring_a = spring_current(o, config, scale, skin_stiffness_n_per_mm);
    let drawn = gentle_peak_a - spring_a;
    let room = 0.65 * o.max_current_a - spring_a;
    if drawn.is_nan() || drawn <= 0.0 || room <= 0.0 {
        return Err(PlanError::NoHeadroom { bound_a: o.max_current_a, spring_a });
    }
    let factor = (room / drawn).min(8.0);
    let alpha = f64::from(gentle.acceleration_rpm_s) * std::f64::consts::TAU / 60.0 * factor;
    let legs = move_at(o, config, scale, alpha);
    Ok(vec![legs(0.6), legs(-0.6), legs(0.6), legs(-0.6), legs(0.6), legs(-0.6), legs(0.0)])
}

fn spring_current(o: &Options, config: &Config, scale: &Scale, skin_stiffness_n_per_mm: f64) -> f64 {
    let r = scale.pitch_mm_per_rev / std::f64::consts::TAU / 1000.0;
    skin_stiffness_n_per_mm * 0.6 * o.window_mm * r / config.motor.torque_constant_nm_per_a
}

/// A fast move to a share of the window, planned for `inertia` (kg m^2).
fn moves(
    o: &Options,
    config: &Config,
    scale: &Scale,
    skin_stiffness_n_per_mm: f64,
    inertia: f64,
) -> Result<impl Fn(f64) -> Leg, PlanError> {
    let kt = config.motor.torque_constant_nm_per_a;
    let spring_a = spring_current(o, config, scale, skin_stiffness_n_per_mm);
    let headroom = 0.6 * o.max_current_a - spring_a;
    if headroom <= 0.0 {
        return Err(PlanError::NoHeadroom { bound_a: o.max_current_a, spring_a });
    }
    if inertia.is_nan() || inertia <= 0.0 {
        return Err(PlanError::Inertia(inertia));
    }
    Ok(move_at(o, config, scale, headroom * kt / inertia))
}

/// A fast move to a share of the window at the acceleration `alpha` (rad/s^2).
fn move_at(o: &Options, config: &Config, scale: &Scale, alpha: f64) -> impl Fn(f64) -> Leg {
    let span_rad = scale.counts(1.2 * o.window_mm) / scale.counts_per_rev * std::f64::consts::TAU;
    let peak = (alpha * span_rad).sqrt();
    let to_rpm = 60.0 / std::f64::consts::TAU;
    let v = whole_rpm((0.75 * peak * to_rpm).min(f64::from(config.motor.max_speed_rpm)));
    let a = whole_rpm(alpha * to_rpm);
    let window = o.window_mm;
    move |f: f64| Leg { phase: Phase::Dynamic, skin_mm: f * window, velocity_rpm: v, acceleration_rpm_s: a }
}

/// A positive speed or acceleration as the drive takes it: whole, at least 1.
fn whole_rpm(x: f64) -> u32 {
    let x = x.round().clamp(1.0, f64::from(u32::MAX));
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, reason = "whole and clamped to u32's range")]
    let v = x as u32;
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_and_their_refusals() {
        let c = crate::config::builtin();
        let o = Options::defaults(&c);
        assert_eq!(o.max_current_a, 0.75);
        o.check(&c).unwrap();
        let e = Options { window_mm: 3.0, ..o }.check(&c).unwrap_err();
        assert!(e.to_string().contains("accepted 0.05 to 2 mm"), "{e}");
        let e = Options { max_current_a: 2.0, ..o }.check(&c).unwrap_err();
        assert!(e.to_string().contains("continuous current, 1.5 A"), "{e}");
        assert!(Options { slow_mm_s: 0.0, ..o }.check(&c).is_err());
    }

    /// Every target inside the window; the fast moves' inertia current at twice the
    /// model's inertia, plus the skin's, is 60 % of the bound (a hand calculation).
    #[test]
    fn the_moves_stay_inside_the_window_and_the_bound() {
        let c = crate::config::builtin();
        let o = Options::defaults(&c);
        let scale = Scale { pitch_mm_per_rev: 0.5, divider: 1.0, counts_per_rev: 2048.0 };
        let mut legs = probe(&o, 0.5).unwrap();
        legs.extend(slow_moves(&o, 0.5).unwrap());
        let gentle = gentle_moves(&o, &c, &scale, 30.0).unwrap();
        legs.extend(gentle.iter().copied());
        // The gentle moves drew 0.2 A, of which 0.0179 A the skin's (30 N/mm x 0.18 mm x
        // 7.96e-5 m/rad / 0.024 N m/A): the fast ones take (0.4875 - 0.0179) / (0.2 -
        // 0.0179) = 2.579 x their acceleration.
        let fast = fast_moves(&o, &c, &scale, 30.0, &gentle[0], 0.2).unwrap();
        legs.extend(fast.iter().copied());
        assert!(legs.iter().all(|l| l.skin_mm.abs() <= 0.8 * o.window_mm + 1e-12));
        assert_eq!(legs.last().unwrap().skin_mm, 0.0, "it ends where it started");
        // 0.5 mm/s at 0.5 mm/rev = 60 rpm.
        assert_eq!(legs[0].velocity_rpm, 60);
        // The gentle moves: at four times the model's inertia, with the skin's current,
        // 60 % of the bound.
        let alpha = f64::from(gentle[0].acceleration_rpm_s) * std::f64::consts::TAU / 60.0;
        let r = 0.5 / std::f64::consts::TAU / 1000.0;
        let current = 4.0 * 3.5e-6 * alpha / 0.024 + 30.0 * 0.18 * r / 0.024;
        assert!((current - 0.45).abs() < 0.001, "{current}");
        let ratio = f64::from(fast[0].acceleration_rpm_s) / f64::from(gentle[0].acceleration_rpm_s);
        assert!((ratio - 2.579).abs() < 0.002, "{ratio}");
        // Never more than eight times the gentle moves' acceleration.
        let far = fast_moves(&o, &c, &scale, 30.0, &gentle[0], 0.02).unwrap();
        let ratio = f64::from(far[0].acceleration_rpm_s) / f64::from(gentle[0].acceleration_rpm_s);
        assert!((ratio - 8.0).abs() < 0.01, "{ratio}");
        let e = fast_moves(&Options { max_current_a: 0.01, ..o }, &c, &scale, 30.0, &gentle[0], 0.2).unwrap_err();
        assert!(matches!(e, PlanError::NoHeadroom { .. }), "{e}");
    }
}
