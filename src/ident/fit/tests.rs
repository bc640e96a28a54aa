use super::*;

const KT: f64 = 0.024;
const CPR: f64 = 2048.0;
const KM: f64 = 1000.0;

struct Truth {
    pitch_mm: f64,
    ks: f64,
    j: f64,
    b: f64,
    tc: f64,
}

/// A recording made from the equations themselves: the encoder quantised to counts, the
/// current to mA, the LVDT with a little noise; slow triangles then fast sines.
fn record(truth: &Truth, slow_counts_s: f64) -> Vec<Sample> {
    let r = truth.pitch_mm / std::f64::consts::TAU / 1000.0;
    let d = KM / (KM + truth.ks);
    let mm_per_rad = truth.pitch_mm / std::f64::consts::TAU;
    let mut out = Vec::new();
    let mut noise = 1u64;
    let mut lvdt_noise = || {
        noise = noise.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        ((noise >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.002
    };
    let mut push = |t: f64, phase, leg: u32, theta: f64, w: f64, a: f64, noise: f64| {
        let skin = theta * mm_per_rad * d;
        let torque =
            truth.j * a + truth.b * w + truth.tc * if w.abs() > 1e-9 { w.signum() } else { 0.0 } + truth.ks * skin * r;
        out.push(Sample {
            t_s: t,
            phase,
            leg,
            counts: (theta / std::f64::consts::TAU * CPR).round(),
            current_a: (torque / KT * 1000.0).round() / 1000.0,
            skin_mm: skin + noise,
        });
    };
    // Slow: a triangle of +-1000 counts at the commanded speed, twice.
    let w_slow = slow_counts_s / CPR * std::f64::consts::TAU;
    let amp = 1000.0 / CPR * std::f64::consts::TAU;
    let leg = amp / w_slow;
    let mut t = 0.0;
    for k in 0..(8.0 * leg / 1e-3) as usize {
        let tt = k as f64 * 1e-3;
        let phase_t = tt % (4.0 * leg);
        let (theta, w) = if phase_t < leg {
            (w_slow * phase_t, w_slow)
        } else if phase_t < 3.0 * leg {
            (amp - w_slow * (phase_t - leg), -w_slow)
        } else {
            (-amp + w_slow * (phase_t - 3.0 * leg), w_slow)
        };
        push(t, Phase::Slow, (tt / leg) as u32, theta, w, 0.0, lvdt_noise());
        t += 1e-3;
    }
    // Fast: moves from rest to rest, theta = A (1 - cos w t) over one period, of three
    // frequencies and amplitudes, both ways.
    for (n, (f_hz, amp_rad)) in [(4.0, 3.0), (7.0, -1.5), (2.5, 4.0), (5.0, -3.0)].into_iter().enumerate() {
        let w = std::f64::consts::TAU * f_hz;
        for k in 0..=(1000.0 / f_hz) as usize {
            let tt = k as f64 * 1e-3;
            let (c, sn) = ((w * tt).cos(), (w * tt).sin());
            push(
                t,
                Phase::Dynamic,
                100 + n as u32,
                amp_rad * (1.0 - c),
                amp_rad * w * sn,
                amp_rad * w * w * c,
                lvdt_noise(),
            );
            t += 1e-3;
        }
    }
    out
}

fn known(slow: f64) -> Known {
    Known {
        torque_constant_nm_per_a: KT,
        counts_per_rev: CPR,
        mechanism_stiffness_n_per_mm: KM,
        skin_stiffness_n_per_mm: 30.0,
        slow_counts_s: slow,
    }
}

/// The fits find what the recording was made with, inside their intervals, from a model
/// that is not the starting guess (pitch 0.4 against 0.5, skin 45 against 30).
#[test]
fn the_fits_recover_the_plant_a_recording_was_made_from() {
    let truth = Truth { pitch_mm: 0.4, ks: 45.0, j: 5.95e-6, b: 3e-6, tc: 0.002 };
    let slow = 2048.0; // 1 rev/s
    let s = record(&truth, slow);
    let st = fit_static(&s, &known(slow)).unwrap();
    let rel = |got: f64, want: f64| (got - want).abs() / want;
    assert!(rel(st.travel_mm_per_rev.value, 0.4) < 0.01, "{st:?}");
    assert!(rel(st.skin_stiffness_n_per_mm.value, 45.0) < 0.02, "{st:?}");
    assert!(st.travel_mm_per_rev.contains(0.4), "{st:?}");
    let dy = fit_dynamic(&s, &known(slow), &st).unwrap();
    assert!(rel(dy.inertia_kg_m2.value, truth.j) < 0.03, "{dy:?}");
    assert!(rel(dy.coulomb_friction_nm.value, truth.tc) < 0.15, "{dy:?}");
    assert!(dy.inertia_kg_m2.ci95[0] < dy.inertia_kg_m2.value && dy.inertia_kg_m2.value < dy.inertia_kg_m2.ci95[1]);
    assert!(dy.residual < 0.05 * dy.balance_rms, "{dy:?}");
    // The probe's pitch, on the assumed stiffness: the divider's error only (0.97 / 0.957).
    let probe: Vec<Sample> =
        s.iter().map(|x| Sample { phase: if x.phase == Phase::Slow { Phase::Probe } else { x.phase }, ..*x }).collect();
    let p = probe_pitch(&probe, &known(slow)).unwrap();
    assert!(rel(p, 0.4) < 0.02, "{p}");
}

/// A reversed LVDT (or encoder) is refused with what to check, not fitted as a negative pitch.
#[test]
fn a_reversed_lvdt_is_refused_with_the_reason() {
    let truth = Truth { pitch_mm: 0.5, ks: 30.0, j: 3.5e-6, b: 3e-6, tc: 0.0 };
    let mut s = record(&truth, 2048.0);
    for x in &mut s {
        x.skin_mm = -x.skin_mm;
    }
    let e = fit_static(&s, &known(2048.0)).unwrap_err();
    assert!(e.to_string().contains("LVDT does not rise"), "{e}");
}

#[test]
fn too_short_a_recording_says_how_many_samples_it_needs() {
    let truth = Truth { pitch_mm: 0.5, ks: 30.0, j: 3.5e-6, b: 3e-6, tc: 0.0 };
    let s: Vec<Sample> = record(&truth, 2048.0).into_iter().take(100).collect();
    let e = fit_static(&s, &known(2048.0)).unwrap_err();
    assert!(matches!(e, FitError::TooFew { need: 200, .. }), "{e}");
}

/// Lost feedback in the middle of fast moves (a TPDO or two missing, as on a loaded
/// host): the integrals run across the gaps, and the inertia is found all the same.
#[test]
fn lost_samples_in_a_fast_move_do_not_spoil_the_inertia() {
    let truth = Truth { pitch_mm: 0.4, ks: 45.0, j: 5.95e-6, b: 3e-6, tc: 0.0 };
    let slow = 2048.0;
    let mut s = record(&truth, slow);
    let mut k = 0usize;
    s.retain(|x| {
        k += 1;
        x.phase != Phase::Dynamic || !k.is_multiple_of(37) && k % 53 != 1
    });
    let st = fit_static(&s, &known(slow)).unwrap();
    let dy = fit_dynamic(&s, &known(slow), &st).unwrap();
    assert!((dy.inertia_kg_m2.value - truth.j).abs() / truth.j < 0.03, "{dy:?}");
    assert!(dy.samples > 900, "every move kept: {}", dy.samples);
}

/// A loaded host's SYNC gaps in the fast moves (issue 35: under 4 busy loops, gaps of
/// 5-14 ms in every move, which left none under the old 5 ms limit): runs of 4 to 13
/// samples missing every 40 samples. Each move is integrated across them and the
/// inertia is found within 3 %; a move with a gap past `MOVE_GAP_S` is left out.
#[test]
fn host_stalls_of_up_to_14_ms_in_every_fast_move_do_not_spoil_the_inertia() {
    let truth = Truth { pitch_mm: 0.4, ks: 45.0, j: 5.95e-6, b: 3e-6, tc: 0.0 };
    let slow = 2048.0;
    let all = record(&truth, slow);
    let mut k = 0usize;
    let mut s = all.clone();
    s.retain(|x| {
        if x.phase != Phase::Dynamic {
            return true;
        }
        k += 1;
        // Samples 15.. of every 40: a gap of 4 + (k / 40) % 10 samples, 5-14 ms.
        let gap = 4 + (k / 40) % 10;
        let at = k % 40;
        !(15..15 + gap).contains(&at)
    });
    let gaps = s.windows(2).filter(|w| w[0].phase == Phase::Dynamic && w[1].t_s - w[0].t_s > 5e-3).count();
    assert!(gaps >= 20, "the recording has the gaps: {gaps}");
    let st = fit_static(&s, &known(slow)).unwrap();
    let dy = fit_dynamic(&s, &known(slow), &st).unwrap();
    assert!((dy.inertia_kg_m2.value - truth.j).abs() / truth.j < 0.03, "{dy:?}");
    assert_eq!(usable_moves(&s, Phase::Dynamic, 0), usable_moves(&all, Phase::Dynamic, 0), "every move kept");
    // A gap past the limit (20 ms) leaves its move out, and only that one.
    let mut cut = all.clone();
    let first = cut.iter().position(|x| x.phase == Phase::Dynamic).unwrap();
    cut.drain(first + 40..first + 60);
    assert_eq!(usable_moves(&cut, Phase::Dynamic, 0) + 1, usable_moves(&all, Phase::Dynamic, 0));
}

/// A plant without dry friction: noise alone can put its fitted dry friction below
/// zero; friction is never reported negative: held at 0, the interval from 0 up, and
/// the inertia from the refit without the term.
#[test]
fn a_friction_fitted_below_zero_is_held_at_zero_with_its_interval_from_zero() {
    let truth = Truth { pitch_mm: 0.4, ks: 45.0, j: 5.95e-6, b: 3e-6, tc: 0.0 };
    let slow = 2048.0;
    // A small negative dry friction in the data itself: the free fit must find it below 0.
    let s = record(&Truth { tc: -2e-4, ..truth }, slow);
    let st = fit_static(&s, &known(slow)).unwrap();
    let dy = fit_dynamic(&s, &known(slow), &st).unwrap();
    let c = dy.coulomb_friction_nm;
    assert!(c.held_at_zero && c.value == 0.0 && c.ci95[0] == 0.0 && c.ci95[1] >= 0.0, "{c:?}");
    let b = dy.friction_nm_s_per_rad;
    assert!(b.value >= 0.0 && b.ci95[0] >= 0.0 || !b.held_at_zero && b.value > 0.0, "never negative: {dy:?}");
    assert!((dy.inertia_kg_m2.value - truth.j).abs() / truth.j < 0.1, "{dy:?}");
    // A plant with its friction: nothing held.
    let s = record(&Truth { tc: 1e-3, ..truth }, slow);
    let st = fit_static(&s, &known(slow)).unwrap();
    let dy = fit_dynamic(&s, &known(slow), &st).unwrap();
    let c = dy.coulomb_friction_nm;
    assert!(!c.held_at_zero && (c.value - 1e-3).abs() < 0.05e-3, "{dy:?}");
}
