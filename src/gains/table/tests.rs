//! The paper's numbers and the EPOS2 application-note pairs, pinned.

use super::*;
use crate::gains::{SiLoop, imc};

fn motor() -> crate::config::Motor {
    crate::config::builtin().motor
}

fn row(rows: &[GainRow], l: Loop, t: Term) -> &GainRow {
    rows.iter().find(|r| r.loop_ == l && r.term == t).unwrap()
}

fn paper_si() -> SiGains {
    SiGains {
        current: imc::current_loop(&motor(), 1500.0),
        speed: SiLoop::pi(1.3071, 1.1203),
        // The paper's K_Pp = 2 (in 1/s in its cascade), converted as Eq. 28 does.
        position: SiLoop::pi(2.0, 0.0),
    }
}

#[test]
fn imc_current_loop_is_w_c_times_l_and_r() {
    let g = imc::current_loop(&motor(), 1500.0);
    assert!((g.kp - 1.4025).abs() < 1e-12, "{}", g.kp);
    assert!((g.ki - 2572.5).abs() < 1e-9, "{}", g.ki);
}

#[test]
fn imc_speed_loop_keeps_the_papers_ratio() {
    // The paper's Eq. (24): K_I/K_P = 0.85709 ~ B/J = 0.85714: IMC on 1/(J s + B).
    let m = motor();
    let paper_ratio = 1.1203 / 1.3071;
    let bj = m.friction_nm_s_per_rad / m.inertia_kg_m2;
    assert!((paper_ratio - bj).abs() < 1e-4, "{paper_ratio} vs {bj}");
    let g = imc::speed_loop(&m, 200.0);
    assert!((g.ki / g.kp - bj).abs() < 1e-12);
    // w_c that reproduces the paper's K_P with plant gain k_t (not published by the paper).
    let w = 1.3071 * m.torque_constant_nm_per_a / m.inertia_kg_m2;
    let back = imc::speed_loop(&m, w);
    assert!((back.ki - 1.1203).abs() < 1e-3, "{}", back.ki);
}

#[test]
fn paper_gains_convert_as_the_brief_computes() {
    // With the paper's own factors (Eqs 26-28), the brief's numbers.
    let rows = gain_table(&paper_si(), &Factors::PAPER, &crate::od::epos2()).unwrap();
    let cp = row(&rows, Loop::Current, Term::P);
    assert!((cp.epos_exact - 358.7).abs() < 0.01, "{}", cp.epos_exact);
    assert_eq!(cp.epos, 359);
    assert!((cp.rounding_error - 0.3043).abs() < 1e-3);
    let ci = row(&rows, Loop::Current, Term::I);
    assert!((ci.epos_exact - 657.9).abs() < 0.05);
    assert_eq!(ci.epos, 658);
    assert_eq!(row(&rows, Loop::Position, Term::P).epos, 200);
    let si = row(&rows, Loop::Speed, Term::I);
    assert_eq!(si.epos, 224);
    let sp = row(&rows, Loop::Speed, Term::P);
    assert_eq!(sp.epos, 65355);
    assert!(!sp.in_range);
    assert_eq!(sp.object, ObjectIndex::new(0x60F9, 1));
    assert!((sp.si_max_fit - 0.65534).abs() < 1e-9);
    // Refused, not clamped: nothing to write, and the message says what and where.
    let err = checked_values(&rows).unwrap_err();
    assert_eq!(err.rows.len(), 1);
    let msg = err.to_string();
    for needle in ["0x60F9:01", "65355", "32767", "0.65534"] {
        assert!(msg.contains(needle), "{needle} missing in {msg}");
    }
    // With the drive's own table the current I gain is a tenth: 65.8 -> 66 units.
    let rows = gain_table(&paper_si(), &Factors::EPOS2, &crate::od::epos2()).unwrap();
    let ci = row(&rows, Loop::Current, Term::I);
    assert!((ci.epos_exact - 65.79).abs() < 0.01, "{}", ci.epos_exact);
    assert_eq!(ci.epos, 66);
}

#[test]
fn literal_reading_of_eq_23_is_refused() {
    // Eq. (23) as printed: K_Pc = 2572.5, K_Ic = 1.4025. The brief: 657,928 and 0.
    let si = SiGains { current: SiLoop::pi(2572.5, 1.4025), ..paper_si() };
    let rows = gain_table(&si, &Factors::default(), &crate::od::epos2()).unwrap();
    let cp = row(&rows, Loop::Current, Term::P);
    assert_eq!(cp.epos, 657_928);
    assert!(!cp.in_range);
    assert_eq!(row(&rows, Loop::Current, Term::I).epos, 0);
}

#[test]
fn application_note_pairs_reproduce_within_one_unit() {
    // EPOS2 Application Notes example (via the brief): EPOS value for an SI value.
    let f = Factors::default();
    let close = |si: f64, factor: f64, epos: i64| {
        let got = (si / factor).round() as i64;
        assert!((got - epos).abs() <= 1, "{si} / {factor} = {got}, note says {epos}");
    };
    close(3.25, 1.0 / 256.0, 832); // current K_P with the notes' own 1/256
    close(3.25, f.current_p, 832); // and with the paper's 3.91e-3 (831)
    close(0.0315, f.speed_p, 1575);
    close(1.29, f.speed_i, 257);
    close(3.86, f.position_p, 386);
    close(93.1, f.position_i, 1193);
    close(0.0493, f.position_d, 616);
}

#[test]
fn current_i_factor_is_ambiguous_between_paper_and_notes() {
    // The notes pair 8.17 kV/(A s) with 209: about 39.1 per unit, ten times the paper's 3.91.
    let paper = (8170.0 / Factors::PAPER.current_i).round() as i64;
    assert_eq!(paper, 2090);
    assert_eq!((8170.0 / Factors::default().current_i).round() as i64, 209);
}

#[test]
fn negative_gain_is_below_the_low_limit() {
    // The EPOS2 declares its gains INTEGER16: the dictionary would take -100; morphd does not.
    let si = SiGains { position: SiLoop::pi(-1.0, 0.0), ..paper_si() };
    let rows = gain_table(&si, &Factors::default(), &crate::od::epos2()).unwrap();
    let p = row(&rows, Loop::Position, Term::P);
    assert!(!p.in_range);
    let msg = describe_out_of_range(p);
    assert!(msg.contains("below its low limit 0"), "{msg}");
    assert!(msg.contains("smallest"), "{msg}");
}

#[test]
fn builtin_wing_config_is_commissionable() {
    let c = crate::config::builtin();
    let rows = gain_table(&c.gains.resolve(&c.motor), &c.factors, &crate::od::epos2()).unwrap();
    let values = checked_values(&rows).expect("wing.toml gains fit an EPOS2");
    assert_eq!(values.len(), 9);
    assert_eq!(row(&rows, Loop::Current, Term::P).epos, 359);
    // 2572.5 V/(A s) with the drive's 39.1 per unit (the paper's 3.91 would give 658).
    assert_eq!(row(&rows, Loop::Current, Term::I).epos, 66);
    assert_eq!(row(&rows, Loop::Speed, Term::P).epos, 1458);
    assert_eq!(row(&rows, Loop::Speed, Term::I).epos, 292);
    // The position PID by pole placement at 60 rad/s (gains::imc::position_pid).
    let pos: Vec<i64> = [Term::P, Term::I, Term::D, Term::Vff, Term::Aff]
        .into_iter()
        .map(|t| row(&rows, Loop::Position, t).epos)
        .collect();
    assert_eq!(pos, vec![158, 404, 327, 125, 146]);
}

#[test]
fn missing_gain_object_is_an_error() {
    let mut od = crate::od::epos2();
    od.objects.remove(&0x60F9);
    let e = gain_table(&paper_si(), &Factors::default(), &od).unwrap_err();
    assert!(matches!(e, GainError::MissingObject { object, .. } if object == ObjectIndex::new(0x60F9, 1)));
}

#[test]
fn the_position_pid_by_pole_placement_by_hand() {
    // w = 60 rad/s, J = 3.5e-6, B = 3e-6, k_t = 0.024:
    // K_P = 3 w^2 J / k_t = 3 * 3600 * 3.5e-6 / 0.024 = 1.575 A/rad
    // K_I = w^3 J / k_t = 216000 * 3.5e-6 / 0.024 = 31.5 A/(rad s)
    // K_D = (3 w J - B) / k_t = (6.3e-4 - 3e-6) / 0.024 = 0.026125 A s/rad
    // FF: B / k_t = 1.25e-4 A s/rad, J / k_t = 1.458333e-4 A s^2/rad
    let m = motor();
    let g = imc::position_pid(&m, 60.0);
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-9 * b.abs().max(1.0);
    assert!(close(g.kp, 1.575) && close(g.ki, 31.5) && close(g.kd, 0.026125), "{g:?}");
    assert!(close(g.velocity_ff, 1.25e-4) && close(g.acceleration_ff, 3.5e-6 / 0.024), "{g:?}");
    // The closed loop J s^3 + (B + k_t K_D) s^2 + k_t K_P s + k_t K_I, divided by J, is
    // (s + w)^3 = s^3 + 3 w s^2 + 3 w^2 s + w^3.
    let (j, b, kt) = (m.inertia_kg_m2, m.friction_nm_s_per_rad, m.torque_constant_nm_per_a);
    assert!(close((b + kt * g.kd) / j, 180.0));
    assert!(close(kt * g.kp / j, 3.0 * 3600.0));
    assert!(close(kt * g.ki / j, 216_000.0));
}
