//! The simulated EPOS2 in profile position mode, commissioned with what the daemon writes:
//! good gains give a clean move, bad ones look bad, as on the real drive.

use crate::config::Config;
use crate::gains::{LoopSpec, SiLoop};
use crate::sim::offline::{Epos2Run, Scenario, run_epos2};

fn one_mm_move(c: &Config, seconds: f64) -> Epos2Run {
    let od = std::sync::Arc::new(crate::od::epos2());
    let plan = crate::drive_plan::plan(c, &od, &c.drives[0]).expect("commissionable");
    let params: Vec<_> = plan.params.iter().map(|p| (p.object, p.value.clone())).collect();
    run_epos2(c, od, &params, Scenario::Step { height_mm: 1.0, at_s: 0.1 }, seconds, 0.001, None)
}

#[test]
fn todays_position_gains_200_0_0_make_a_1_mm_move_fault_or_oscillate() {
    // What morphd wrote before: the paper's K_Pp = 2 converted to 0x60FB:01 = 200, no I,
    // no D, no feedforward: 2 A/rad on the current, undamped.
    let mut c = crate::config::builtin();
    c.gains.position = LoopSpec::Explicit(SiLoop::pi(2.0, 0.0));
    let run = one_mm_move(&c, 3.0);
    let following_error = run.faults.iter().any(|&(_, code)| code == 0x8611);
    let late: Vec<f64> = run.samples.iter().filter(|s| s.t_s > 2.0).map(|s| s.position_mm).collect();
    let (lo, hi) = late.iter().fold((f64::MAX, f64::MIN), |(lo, hi), &v| (lo.min(v), hi.max(v)));
    eprintln!("faults {:?}, late swing {} mm", run.faults, hi - lo);
    assert!(following_error || hi - lo > 0.05, "neither a following-error fault nor an oscillation");
}

#[test]
fn the_designed_pid_makes_a_1_mm_move_settle_without_overshoot_beyond_10_percent() {
    let c = crate::config::builtin();
    let run = one_mm_move(&c, 2.5);
    assert!(run.faults.is_empty(), "{:?}", run.faults);
    let peak = run.samples.iter().map(|s| s.position_mm).fold(f64::MIN, f64::max);
    let last = run.samples.last().unwrap();
    let count_mm = 1.0 / c.mechanism.counts_per_mm();
    eprintln!("peak {peak} mm, final {} mm", last.position_mm);
    assert!(peak <= 1.1, "overshoot beyond 10 %: peak {peak} mm");
    assert!((last.position_mm - 1.0).abs() <= 2.0 * count_mm, "settled at {} mm", last.position_mm);
    // Along the profile the feedforward leaves the PID little to do: the position follows
    // the profile's demand closely (the speed reference column is the demand's velocity).
    let worst = run
        .samples
        .iter()
        .filter(|s| s.t_s > 0.1 && s.t_s < 1.2)
        .map(|s| (s.speed_rpm - s.speed_reference_rpm).abs())
        .fold(0.0, f64::max);
    assert!(worst < 40.0, "speed strays {worst} rpm from the profile");
    // The following error (profile demand - position) stays within a few counts.
    let following = run.samples.iter().map(|s| (s.demand_mm - s.position_mm).abs()).fold(0.0, f64::max);
    eprintln!("largest following error {following} mm = {} counts", following / count_mm);
    assert!(following < 8.0 * count_mm, "following error {following} mm");
}
