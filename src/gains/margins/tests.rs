//! The margins against a hand calculation: a PD on a double integrator (the current loop
//! made ideal, no friction, no skin), whose sampled response has a closed form.

use super::*;

const T: f64 = 0.001;
/// k_t / J of the test plant: 1000 rad/s^2 per A.
const A: f64 = 1000.0;

fn pd(kp: f64, kd: f64) -> LoopModel {
    LoopModel {
        kind: LoopKind::Position,
        period_s: T,
        delay_samples: 1,
        kp,
        ki: 0.0,
        kd,
        torque_constant: 0.01,
        inertia: 0.01 / A,
        friction: 0.0,
        stiffness: 0.0,
        current_bandwidth: 1e6,
    }
}

/// The hand calculation: ZOH of a/s^2 is a T^2 (z + 1) / (2 (z - 1)^2); the PD is
/// K_P + K_D (z - 1)/(z T); one sample of delay z^-1.
fn closed_form(kp: f64, kd: f64, w: f64) -> C64 {
    let z = C64::cis(w * T);
    let one = C64::real(1.0);
    let zm1 = z.sub(one);
    let g = z.add(one).div(zm1.mul(zm1)).scale(A * T * T / 2.0);
    let c = C64::real(kp).add(zm1.div(z).scale(kd / T));
    c.mul(g).div(z)
}

/// Bisection on a decreasing function of log w.
fn root(f: impl Fn(f64) -> f64, lo: f64, hi: f64) -> f64 {
    let (mut a, mut b) = (lo.ln(), hi.ln());
    for _ in 0..200 {
        let m = 0.5 * (a + b);
        if f(m.exp()) > 0.0 { a = m } else { b = m }
    }
    (0.5 * (a + b)).exp()
}

#[test]
fn the_held_plant_is_the_double_integrators_closed_form() {
    let m = pd(10.0, 0.1);
    for w in [1.0, 30.0, 300.0, 2000.0] {
        let got = m.loop_at(w);
        let want = closed_form(10.0, 0.1, w);
        let err = got.sub(want).abs() / want.abs();
        assert!(err < 5e-3, "w = {w}: {got:?} against {want:?}");
    }
}

#[test]
fn phase_margin_crossover_and_gain_margin_match_the_hand_calculation() {
    let (kp, kd) = (10.0, 0.1);
    let wc = root(|w| closed_form(kp, kd, w).abs() - 1.0, 1.0, 3000.0);
    let pm = 180.0 + closed_form(kp, kd, wc).arg().to_degrees();
    // The phase falls through -180 above the crossover (the delay and the hold).
    let phase = |w: f64| {
        let p = closed_form(kp, kd, w).arg().to_degrees();
        if p > 0.0 { p - 360.0 } else { p }
    };
    let w180 = root(|w| phase(w) + 180.0, wc, 3140.0);
    let gm = 1.0 / closed_form(kp, kd, w180).abs();
    let m = pd(kp, kd).margins();
    eprintln!("hand: crossover {wc:.2} rad/s, PM {pm:.2} deg, GM {gm:.3} at {w180:.1} rad/s; computed {m:?}");
    assert!((m.crossover_rad_s.unwrap() - wc).abs() / wc < 2e-3, "{m:?}");
    assert!((m.phase_margin_deg.unwrap() - pm).abs() < 0.2, "{m:?}");
    assert!((m.gain_margin.unwrap() - gm).abs() / gm < 1e-2, "{m:?}");
    assert!(m.stable, "a PD with {pm:.0} degrees settles");
    assert!(m.peak_sensitivity > 1.0 / (1.0 - 1.0 / gm).abs().max(1e-9) * 0.99 || m.peak_sensitivity > 1.0);
}

#[test]
fn a_loop_that_does_not_settle_is_not_stable() {
    // A P alone on a double integrator with a delay: negative phase margin.
    let m = pd(10.0, 0.0).margins();
    eprintln!("P alone: {m:?}");
    assert!(!m.stable, "{m:?}");
    assert!(m.phase_margin_deg.unwrap() < 0.0, "{m:?}");
    // A D so large the crossover lands near the Nyquist frequency, where the delay and
    // the hold take the phase past -180 degrees.
    let m = pd(10.0, 3.0).margins();
    assert!(!m.stable, "{m:?}");
    assert!(m.phase_margin_deg.unwrap() < 0.0, "{m:?}");
}

#[test]
fn a_slow_integral_still_converging_is_stable() {
    // A PID whose integral takes tens of seconds (K_I/K_P = 0.05/s) on a spring load: the
    // error is still shrinking at 30 s, which is not instability.
    let m = LoopModel { ki: 0.5, stiffness: 0.01, ..pd(10.0, 0.1) };
    assert!(m.settles(), "{:?}", m.margins());
}

/// The velocity loop: a PI on the speed measured as the angle's difference over T. On
/// a/s^2 the held angle is a T^2 (z + 1)/(2 (z - 1)^2), the difference over T makes it
/// a T (z + 1)/(2 z (z - 1)), one sample late: L = (K_P + K_I T/(z - 1)) z^-1 that.
#[test]
fn the_velocity_loop_is_the_pi_on_the_sampled_speed() {
    let m = LoopModel { kind: LoopKind::Velocity, ki: 2.0, ..pd(0.2, 0.0) };
    for w in [1.0, 100.0, 1000.0] {
        let z = C64::cis(w * T);
        let zm1 = z.sub(C64::real(1.0));
        let speed = z.add(C64::real(1.0)).div(z.mul(zm1)).scale(A * T / 2.0);
        let want = C64::real(0.2).add(C64::real(2.0 * T).div(zm1)).mul(speed).div(z);
        let got = m.loop_at(w);
        assert!(got.sub(want).abs() / want.abs() < 5e-3, "w = {w}: {got:?} against {want:?}");
    }
    let mg = m.margins();
    assert!(mg.stable, "{mg:?}");
    // Crossover near K_P a = 200 rad/s, less the delay's phase.
    assert!((mg.crossover_rad_s.unwrap() - 200.0).abs() < 30.0, "{mg:?}");
    assert!(!LoopModel { kp: 2.0, ..m }.margins().stable, "ten times the P is past the delay's limit");
}
