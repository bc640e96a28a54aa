//! The paper's model (its continuous Fig. 7 cascade): the properties the paper reports.

use super::*;
use crate::config::Config;
use crate::sim::offline::{GainSource, paper_gains};

/// The current and speed gains of configs/wing.toml as a drive applies them (rounded to
/// EPOS units, converted back with the drive's factors) and the paper's K_Pp = 2 1/s.
fn wing() -> (Config, PaperGains) {
    let c = crate::config::builtin();
    let g = paper_gains(&c, &crate::od::epos2(), GainSource::Drive).unwrap();
    (c, g)
}

fn actuator(rigid: bool) -> PaperModel {
    let (mut c, g) = wing();
    if rigid {
        c.sim.mechanism_stiffness_n_per_mm = 0.0;
    }
    PaperModel::new(Plant::from_config(&c), g, c.sim.time_step)
}

fn run(a: &mut PaperModel, seconds: f64, reference: impl Fn(f64) -> Reference, mut each: impl FnMut(f64, &PaperModel)) {
    let dt = a.time_step().as_secs_f64();
    let steps = (seconds / dt).round() as usize;
    for k in 0..steps {
        let t = k as f64 * dt;
        a.step(reference(t));
        each(t + dt, a);
    }
}

/// One LVDT least significant bit: 1 mV of the INTEGER16 mV input at the configured sensitivity.
fn lvdt_lsb_mm() -> f64 {
    1.0 / crate::config::builtin().drives[0].lvdt.mv_per_mm
}

#[test]
fn locked_rotor_current_step_is_first_order_with_tau_1_over_wc() {
    let mut a = actuator(true);
    a.physics.locked = true;
    let mut t63 = None;
    run(
        &mut a,
        0.005,
        |_| Reference::Current(1.0),
        |t, a| {
            if t63.is_none() && a.motion().current_a >= 0.632 {
                t63 = Some(t);
            }
        },
    );
    let t63 = t63.expect("reaches 63.2 %");
    let tau = 1.0 / 1500.0;
    assert!((t63 - tau).abs() / tau < 0.05, "63.2 % at {:.4} ms, 1/w_c = {:.4} ms", t63 * 1e3, tau * 1e3);
    assert!((a.motion().current_a - 1.0).abs() < 1e-3, "settles at the reference: {}", a.motion().current_a);
}

#[test]
fn position_step_settles_with_no_steady_state_error() {
    let mut a = actuator(true);
    let target = a.angle_for_mm(2.0);
    let mut peak: f64 = 0.0;
    // The IMC speed PI puts its zero on the slow mechanical pole (B/J = 0.86 rad/s), so
    // the skin load is taken up slowly (the paper notes IMC's poor disturbance response).
    run(&mut a, 20.0, |_| Reference::Position(target), |_, a| peak = peak.max(a.position_mm()));
    let err = (a.position_mm() - 2.0).abs();
    assert!(err < lvdt_lsb_mm(), "steady-state error {err} mm >= one LVDT LSB {} mm", lvdt_lsb_mm());
    assert!(peak < 2.0 * 1.02, "overshoot: peak {peak} mm");
    // The skin load is held by the speed integrator: a non-zero current remains.
    assert!(a.motion().current_a > 0.0);
}

#[test]
fn rise_time_matches_the_position_bandwidth() {
    // Position loop K_P = 2 1/s: a first-order lag of 0.5 s; 63 % of a 1 mm step near 0.5 s.
    let mut a = actuator(true);
    let target = a.angle_for_mm(1.0);
    let mut t63 = None;
    run(
        &mut a,
        2.0,
        |_| Reference::Position(target),
        |t, a| {
            if t63.is_none() && a.position_mm() >= 0.632 {
                t63 = Some(t);
            }
        },
    );
    let t63 = t63.unwrap();
    assert!((0.45..0.6).contains(&t63), "63 % at {t63} s");
}

use crate::sim::profile::ramp_sequence_mm as ramp_sequence;

#[test]
fn ramp_sequence_is_tracked() {
    let mut a = actuator(false);
    let plant = a.plant().clone();
    let reference = |t: f64| Reference::Position(ramp_sequence(t) / plant.travel_mm_per_rad);
    let mut worst_ramp: f64 = 0.0;
    let mut end_of_hold = Vec::new();
    run(&mut a, 40.0, reference, |t, a| {
        let e = (ramp_sequence(t) - a.position_mm()).abs();
        let phase = t % 20.0;
        if phase > 1.0 && phase < 3.0 || phase > 8.0 && phase < 13.0 {
            worst_ramp = worst_ramp.max(e);
        }
        for end in [7.0, 17.0, 20.0 + 7.0, 20.0 + 17.0] {
            if (t - end).abs() < 5e-6 {
                end_of_hold.push(e);
            }
        }
    });
    // A P position loop lags a ramp by v / K_P = (1 mm/s) / (2 1/s) = 0.5 mm; the skin
    // load, growing along the ramp, adds a lag that the slow speed integrator takes up.
    eprintln!("ramp lag {worst_ramp} mm, end-of-hold errors {end_of_hold:?}");
    assert!((0.45..0.75).contains(&worst_ramp), "ramp lag {worst_ramp} mm");
    assert_eq!(end_of_hold.len(), 4);
    for e in end_of_hold {
        assert!(e < 0.03, "not settled at the end of a 4 s hold: {e} mm");
    }
}

#[test]
fn closed_loop_with_wing_gains_is_stable() {
    // After a disturbance (start 3 mm off), every state decays: no limit cycle.
    let mut a = actuator(false);
    a.physics.motion.angle_rad = a.angle_for_mm(3.0);
    let mut late_speed: f64 = 0.0;
    run(
        &mut a,
        8.0,
        |_| Reference::Position(0.0),
        |t, a| {
            if t > 6.0 {
                late_speed = late_speed.max(a.motion().speed_rad_s.abs());
            }
        },
    );
    assert!(a.position_mm().abs() < 1e-3, "{}", a.position_mm());
    assert!(late_speed < 0.1, "still moving: {late_speed} rad/s");
}

#[test]
fn voltage_saturates_at_the_supply_and_current_at_its_limit() {
    let mut a = actuator(true);
    let target = a.angle_for_mm(3.0);
    let (mut umax, mut imax): (f64, f64) = (0.0, 0.0);
    run(
        &mut a,
        0.2,
        |_| Reference::Position(target),
        |_, a| {
            umax = umax.max(a.motion().voltage_v.abs());
            imax = imax.max(a.state.current_ref_a.abs());
        },
    );
    assert!(umax <= a.plant().motor.supply_v + 1e-9);
    assert!(imax <= a.plant().max_current_a + 1e-9);
}

#[test]
fn compliance_makes_the_skin_lag_the_actuator() {
    let mut a = actuator(false);
    let target = a.angle_for_mm(3.0);
    run(&mut a, 20.0, |_| Reference::Position(target), |_, _| {});
    let expect = 3.0 * 1000.0 / 1030.0;
    assert!((a.skin_mm() - expect).abs() < 1e-3, "skin {} mm", a.skin_mm());
}

#[test]
fn a_bad_gain_shows_as_bad_motion() {
    // A position P gain of 200 1/s instead of 2 (a slip of two digits) puts the
    // position loop on top of the speed loop's bandwidth: the step overshoots.
    let (c, mut g) = wing();
    let good_peak = {
        let mut a = PaperModel::new(Plant::from_config(&c), g, c.sim.time_step);
        let target = a.angle_for_mm(1.0);
        let mut peak: f64 = 0.0;
        run(&mut a, 4.0, |_| Reference::Position(target), |_, a| peak = peak.max(a.position_mm()));
        peak
    };
    g.position.kp = 200.0;
    let mut a = PaperModel::new(Plant::from_config(&c), g, c.sim.time_step);
    let target = a.angle_for_mm(1.0);
    let mut peak: f64 = 0.0;
    run(&mut a, 4.0, |_| Reference::Position(target), |_, a| peak = peak.max(a.position_mm()));
    eprintln!("peak with wing gains {good_peak} mm, with the bad position P gain {peak} mm");
    assert!(good_peak < 1.01, "{good_peak}");
    assert!(peak > 1.05, "{peak}");
}
