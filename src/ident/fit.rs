//! The fits of the identification, from one drive's 1 ms recording: the pitch and the
//! skin's stiffness from the slow moves (quasi-static: no inertia, friction a constant of
//! each direction), then inertia, viscous and dry friction from the fast moves with the
//! skin's torque taken out.

use serde::Serialize;

use super::ols::{Ols, ols};
use super::signal::{derivatives, smooth};

/// Which experiment a sample belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// The first small slow move on the configured pitch, to learn the scale.
    Probe,
    /// Slow moves across the window: pitch and stiffness.
    Slow,
    /// Fast moves within the current bound: inertia and friction.
    Dynamic,
}

impl Phase {
    pub fn name(self) -> &'static str {
        match self {
            Phase::Probe => "probe",
            Phase::Slow => "slow",
            Phase::Dynamic => "dynamic",
        }
    }
}

/// One SYNC's worth of a drive's feedback.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Sample {
    /// When the SYNC that sampled it went out, s from the start of the drive's recording.
    pub t_s: f64,
    pub phase: Phase,
    /// Which move of the experiment (0, 1, ...): each starts at rest.
    pub leg: u32,
    /// Position actual value (0x6064), counts.
    pub counts: f64,
    /// Current actual value (0x6078), A.
    pub current_a: f64,
    /// The skin's displacement from the LVDT (0x207C:01 through the drive's calibration), mm.
    pub skin_mm: f64,
}

/// What the fits take as known: the motor's datasheet constant, the encoder, and the
/// linkage's compliance (an ASSUMPTION of the configuration that the LVDT cannot separate
/// from the pitch: the LVDT sees actuator travel times k_m / (k_m + k_s)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Known {
    pub torque_constant_nm_per_a: f64,
    pub counts_per_rev: f64,
    /// 0 = rigid.
    pub mechanism_stiffness_n_per_mm: f64,
    /// The starting point of the pitch/stiffness iteration.
    pub skin_stiffness_n_per_mm: f64,
    /// The commanded speed of the slow moves, counts/s.
    pub slow_counts_s: f64,
}

/// A measured value with its 95 % interval.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    pub value: f64,
    pub ci95: [f64; 2],
    /// The unconstrained fit gave a value below zero for what cannot be negative (a
    /// friction): the value is 0, from a refit without the term, and the interval runs
    /// from 0 to the unconstrained fit's upper bound.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub held_at_zero: bool,
}

impl Estimate {
    fn relative(value: f64, rel_se: f64) -> Estimate {
        let half = 1.96 * rel_se * value.abs();
        Estimate { value, ci95: [value - half, value + half], held_at_zero: false }
    }

    fn of(f: &Ols, j: usize) -> Estimate {
        Estimate { value: f.beta[j], ci95: f.ci95(j), held_at_zero: false }
    }

    pub fn contains(&self, x: f64) -> bool {
        self.ci95[0] <= x && x <= self.ci95[1]
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FitError {
    #[error("the {what} fit has {got} usable samples, it needs at least {need}: {why}")]
    TooFew { what: &'static str, got: usize, need: usize, why: &'static str },
    #[error("the {what} fit is degenerate (its regressors do not vary independently): {why}")]
    Degenerate { what: &'static str, why: &'static str },
    #[error("the {what} fit gives {value}, which is not physical: {why}")]
    Unphysical { what: &'static str, value: f64, why: &'static str },
}

/// The slow moves' result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StaticFit {
    pub travel_mm_per_rev: Estimate,
    pub skin_stiffness_n_per_mm: Estimate,
    /// The linkage's divider k_m / (k_m + k_s) the pitch was corrected by.
    pub divider: f64,
    /// Residual of LVDT against encoder, mm RMS.
    pub pitch_residual_mm: f64,
    /// Residual of the current against the skin's load and the friction per direction, A RMS.
    pub load_residual_a: f64,
    /// Current that holds the friction per direction of travel, A (half the difference).
    pub friction_current_a: f64,
    pub samples: usize,
}

/// The fast moves' result.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DynamicFit {
    pub inertia_kg_m2: Estimate,
    pub friction_nm_s_per_rad: Estimate,
    pub coulomb_friction_nm: Estimate,
    /// The fit's constant torque, N m (a current offset, gravity on a tilted rig).
    pub offset_nm: f64,
    /// RMS of the residual of the twice-integrated torque balance and of the balance's
    /// measured side (N m s^2): their ratio is the share the model leaves unexplained.
    pub residual: f64,
    pub balance_rms: f64,
    pub samples: usize,
}

/// The samples of each move of `phase`, whole: the integrals run across a lost sample or
/// two (a trapezoid over the gap), as a move restarted after a gap would not start at rest.
/// A move with a longer gap ([`MOVE_GAP_S`]) or too few samples is left out.
fn moves(samples: &[Sample], phase: Phase) -> Vec<Vec<Sample>> {
    let mut out = by_leg(samples, phase, f64::INFINITY);
    out.retain(|m| m.len() >= 30 && m.windows(2).all(|w| w[1].t_s > w[0].t_s && w[1].t_s - w[0].t_s <= MOVE_GAP_S));
    out
}

/// The samples of `phase` move by move, a move also split where the feedback stopped for
/// longer than `split_gap_s` (or time went back).
fn by_leg(samples: &[Sample], phase: Phase, split_gap_s: f64) -> Vec<Vec<Sample>> {
    let mut out: Vec<Vec<Sample>> = Vec::new();
    for s in samples.iter().filter(|s| s.phase == phase) {
        match out.last_mut() {
            Some(m) if m.last().is_some_and(|l| l.leg == s.leg && s.t_s > l.t_s && s.t_s - l.t_s <= split_gap_s) => {
                m.push(*s)
            }
            _ => out.push(vec![*s]),
        }
    }
    out
}

/// The samples of each slow move of `phase`, split only where the feedback stopped for
/// longer than [`SLOW_GAP_S`]: the smoothing and the differences follow the samples' own
/// times, so a lost sample or a late SYNC does not cut a move into pieces too short for
/// its constant-speed stretch.
fn slow_moves(samples: &[Sample], phase: Phase) -> Vec<Vec<Sample>> {
    by_leg(samples, phase, SLOW_GAP_S)
}

/// The longest gap inside a slow move's stretch.
const SLOW_GAP_S: f64 = 50e-3;

/// How many moves of `phase` from leg `from` on can be integrated (no gap longer than
/// `MOVE_GAP_S`, 15 ms): the executor repeats fast moves whose feedback had holes.
pub fn usable_moves(samples: &[Sample], phase: Phase, from_leg: u32) -> usize {
    moves(samples, phase).iter().filter(|m| m[0].leg >= from_leg).count()
}

/// The longest gap a fast move may have and still be integrated: the trapezoid runs
/// across it. A loaded host (4 busy loops on 2 cores, issue 35) leaves SYNC gaps of 5-14
/// ms in nearly every fast move; at 5 ms none was usable and identify failed. Measured
/// at 15 ms under that load: inertia within 2.5 %, the skin within 4 %, three runs.
const MOVE_GAP_S: f64 = 15e-3;

/// Samples dropped at each end of a segment (the smoothing's edges).
const EDGE: usize = 20;
/// Time kept out at each end of a slow move's motion.
const END_S: f64 = 0.12;

/// The pitch from the slow moves alone, with the skin's stiffness as assumed (the probe,
/// which only scales the next moves).
pub fn probe_pitch(samples: &[Sample], known: &Known) -> Result<f64, FitError> {
    // The LVDT follows the encoder at any speed (the linkage is a static divider): every
    // sample of the probe counts, its short moves have little constant speed.
    let rows: Vec<&Sample> = samples.iter().filter(|s| s.phase == Phase::Probe).collect();
    let x: Vec<Vec<f64>> = rows.iter().map(|s| vec![1.0, s.counts]).collect();
    let y: Vec<f64> = rows.iter().map(|s| s.skin_mm).collect();
    need("probe", x.len(), 50, "the probe move was too short, or its feedback was lost")?;
    let f = ols(&x, &y).ok_or(FitError::Degenerate { what: "probe", why: "the drive did not move" })?;
    let pitch =
        f.beta[1] * known.counts_per_rev / divider(known.mechanism_stiffness_n_per_mm, known.skin_stiffness_n_per_mm);
    if pitch.is_nan() || pitch <= 0.0 {
        return Err(FitError::Unphysical {
            what: "probe",
            value: pitch,
            why: "the LVDT does not rise with the encoder: check the LVDT's sign (mv_per_mm) and the encoder's polarity",
        });
    }
    Ok(pitch)
}

fn need(what: &'static str, got: usize, need: usize, why: &'static str) -> Result<(), FitError> {
    if got < need { Err(FitError::TooFew { what, got, need, why }) } else { Ok(()) }
}

fn divider(km: f64, ks: f64) -> f64 {
    if km > 0.0 { km / (km + ks) } else { 1.0 }
}

/// The samples of `phase` taken at (nearly) the commanded constant speed, with their
/// direction of travel (+1 / -1).
fn constant_speed(samples: &[Sample], phase: Phase, known: &Known) -> (Vec<Sample>, Vec<f64>) {
    let mut rows = Vec::new();
    let mut dirs = Vec::new();
    for seg in slow_moves(samples, phase) {
        if seg.len() < 2 * EDGE + 10 {
            continue;
        }
        let t: Vec<f64> = seg.iter().map(|s| s.t_s).collect();
        let c: Vec<f64> = seg.iter().map(|s| s.counts).collect();
        let (v, _) = derivatives(&t, &smooth(&t, &c, 10e-3));
        // The profile's acceleration and deceleration (50 ms at the slow moves' 20x
        // rpm/s) and what the smoothing smears of them stay out: the inertia's current
        // there is larger than the skin's and would lean on the stiffness.
        let moving: Vec<usize> = (0..seg.len()).filter(|&k| v[k].abs() > 0.5 * known.slow_counts_s).collect();
        let (Some(&first), Some(&last)) = (moving.first(), moving.last()) else { continue };
        let (from, to) = (seg[first].t_s + END_S, seg[last].t_s - END_S);
        for k in EDGE..seg.len() - EDGE {
            let ratio = v[k].abs() / known.slow_counts_s;
            if (0.85..1.15).contains(&ratio) && (from..=to).contains(&seg[k].t_s) {
                rows.push(seg[k]);
                dirs.push(v[k].signum());
            }
        }
    }
    (rows, dirs)
}

/// Pitch and stiffness from the slow moves: the LVDT against the encoder gives the
/// pitch times the linkage's divider; the current against the LVDT (with a friction
/// current per direction) gives the skin's torque per mm, k_s r / k_t with r the travel
/// per radian; the two are solved together for k_s (the divider depends on it).
pub fn fit_static(samples: &[Sample], known: &Known) -> Result<StaticFit, FitError> {
    let (rows, dirs) = constant_speed(samples, Phase::Slow, known);
    need("pitch", rows.len(), 200, "the slow moves were too short, or their speed was not steady")?;
    if !dirs.iter().any(|&d| d > 0.0) || !dirs.iter().any(|&d| d < 0.0) {
        return Err(FitError::Degenerate { what: "stiffness", why: "the slow moves went one way only" });
    }
    let x: Vec<Vec<f64>> = rows.iter().map(|s| vec![1.0, s.counts]).collect();
    let y: Vec<f64> = rows.iter().map(|s| s.skin_mm).collect();
    let line = ols(&x, &y).ok_or(FitError::Degenerate { what: "pitch", why: "the drive did not move" })?;
    let x: Vec<Vec<f64>> = rows.iter().zip(&dirs).map(|(s, &d)| vec![1.0, s.skin_mm, d]).collect();
    let i: Vec<f64> = rows.iter().map(|s| s.current_a).collect();
    let load = ols(&x, &i).ok_or(FitError::Degenerate { what: "stiffness", why: "the skin did not move" })?;
    let (slope, g) = (line.beta[1], load.beta[1]);
    let km = known.mechanism_stiffness_n_per_mm;
    let kt = known.torque_constant_nm_per_a;
    let cpr = known.counts_per_rev;
    let pitch_of = |ks: f64| slope * cpr / divider(km, ks);
    let mut ks = known.skin_stiffness_n_per_mm;
    for _ in 0..50 {
        let r = pitch_of(ks) / std::f64::consts::TAU / 1000.0;
        ks = g * kt / r;
    }
    let pitch = pitch_of(ks);
    if pitch.is_nan() || pitch <= 0.0 {
        return Err(FitError::Unphysical {
            what: "pitch",
            value: pitch,
            why: "the LVDT does not rise with the encoder: check the LVDT's sign (mv_per_mm) and the encoder's polarity",
        });
    }
    if ks.is_nan() || ks <= 0.0 {
        return Err(FitError::Unphysical {
            what: "stiffness",
            value: ks,
            why: "the current falls as the skin is pushed out: check the motor's wiring and the encoder's polarity",
        });
    }
    // Relative standard errors; the pitch's also carries the stiffness's through the
    // divider (d pitch / d k_s = slope cpr / k_m), and the stiffness's carries the pitch's.
    let rel_slope = line.se[1] / slope.abs();
    let rel_g = load.se[1] / g.abs();
    let mut rel_ks = rel_g;
    let mut rel_pitch = rel_slope;
    for _ in 0..10 {
        let via_ks = if km > 0.0 { slope * cpr / km * ks * rel_ks / pitch } else { 0.0 };
        rel_pitch = (rel_slope * rel_slope + via_ks * via_ks).sqrt();
        rel_ks = (rel_g * rel_g + rel_pitch * rel_pitch).sqrt();
    }
    Ok(StaticFit {
        travel_mm_per_rev: Estimate::relative(pitch, rel_pitch),
        skin_stiffness_n_per_mm: Estimate::relative(ks, rel_ks),
        divider: divider(km, ks),
        pitch_residual_mm: line.residual_rms,
        load_residual_a: load.residual_rms,
        friction_current_a: load.beta[2],
        samples: rows.len(),
    })
}

/// The torque balance of the fast moves, J theta'' = k_t i - k_s r y - B omega - T_c
/// sgn(omega) - c, integrated twice over each move from rest:
/// ```text
///   I2[k_t i - k_s r y] = J (theta - theta_0) + B I1[theta - theta_0] + T_c I2[sgn] + c t^2/2
/// ```
///
/// where I1, I2 are the first and second integrals from the move's start (trapezoids on
/// the SYNCs' own times). Integrating, not differentiating, the encoder: a sample taken
/// one drive cycle early or late (the host's SYNC against the drive's 1 ms cycle) moves an
/// integral by one sample's share, where it would make a second difference of counts
/// useless.
pub fn fit_dynamic(samples: &[Sample], known: &Known, statics: &StaticFit) -> Result<DynamicFit, FitError> {
    let rows = integrated(samples, known, statics);
    need("inertia", rows.len(), 150, "the fast moves were too few, or too many of their feedback frames were lost")?;
    let x: Vec<Vec<f64>> = rows.iter().map(|r| r.x.to_vec()).collect();
    let u: Vec<f64> = rows.iter().map(|r| r.u).collect();
    let degenerate = FitError::Degenerate { what: "inertia", why: "the drive did not accelerate" };
    let free = ols(&x, &u).ok_or(degenerate.clone())?;
    // Friction is never negative. A friction term the data put below zero (noise, a
    // loaded host's gaps, a plant with little of it) is held at zero: the model is fitted
    // again without it, and its interval runs from 0 to the free fit's upper bound, so
    // what the data allow is still said.
    // Held one after the other while any is still below zero (holding the dry friction
    // can push the viscous one under).
    let mut negative: Vec<usize> = Vec::new();
    let mut f = free.clone();
    while let Some(j) = [1, 2]
        .into_iter()
        .filter(|j| !negative.contains(j) && f.beta[*j] < 0.0)
        .min_by(|a, b| f.beta[*a].total_cmp(&f.beta[*b]).then(a.cmp(b)))
    {
        negative.push(j);
        let kept: Vec<usize> = (0..4).filter(|j| !negative.contains(j)).collect();
        let x: Vec<Vec<f64>> = rows.iter().map(|r| kept.iter().map(|&j| r.x[j]).collect()).collect();
        let g = ols(&x, &u).ok_or(degenerate.clone())?;
        // Back in the full layout, the held terms at zero.
        let (mut beta, mut se) = (vec![0.0; 4], vec![0.0; 4]);
        for (k, &j) in kept.iter().enumerate() {
            beta[j] = g.beta[k];
            se[j] = g.se[k];
        }
        f = Ols { beta, se, ..g };
    }
    let friction = |j: usize| {
        if negative.contains(&j) {
            Estimate { value: 0.0, ci95: [0.0, free.ci95(j)[1].max(0.0)], held_at_zero: true }
        } else {
            Estimate::of(&f, j)
        }
    };
    if f.beta[0].is_nan() || f.beta[0] <= 0.0 {
        return Err(FitError::Unphysical {
            what: "inertia",
            value: f.beta[0],
            why: "the current does not lead the acceleration: check the torque constant and the current's sign",
        });
    }
    // The inertia's interval: the least squares' one, or (if wider) the spread of the
    // inertia fitted move by move (dry friction folded into each move's constant), which
    // also holds what the model leaves out (stiction, the sampling) as it varies.
    let mut inertia = Estimate::of(&f, 0);
    let per_move: Vec<f64> = (0..rows.last().map_or(0, |r| r.m + 1))
        .filter_map(|m| {
            let own: Vec<&Integrated> = rows.iter().filter(|r| r.m == m).collect();
            let x: Vec<Vec<f64>> = own.iter().map(|r| vec![r.x[0], r.x[1], r.x[3]]).collect();
            let u: Vec<f64> = own.iter().map(|r| r.u).collect();
            ols(&x, &u).map(|f| f.beta[0])
        })
        .collect();
    if per_move.len() >= 3 {
        let n = per_move.len() as f64;
        let mean = per_move.iter().sum::<f64>() / n;
        let sd = (per_move.iter().map(|j| (j - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
        let half = student_t95(per_move.len() - 1) * sd / n.sqrt();
        let value = inertia.value;
        if half > (inertia.ci95[1] - value) {
            inertia.ci95 = [value - half, value + half];
        }
    }
    Ok(DynamicFit {
        inertia_kg_m2: inertia,
        friction_nm_s_per_rad: friction(1),
        coulomb_friction_nm: friction(2),
        offset_nm: f.beta[3],
        residual: f.residual_rms,
        balance_rms: f.y_rms,
        samples: f.n,
    })
}

/// The two-sided 95 % quantile of Student's t with `dof` degrees of freedom (tabled to
/// 10, then the normal's 1.96 approached from above).
fn student_t95(dof: usize) -> f64 {
    const T: [f64; 10] = [12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228];
    match dof {
        0 => f64::INFINITY,
        1..=10 => T[dof - 1],
        11..=20 => 2.15,
        21..=40 => 2.05,
        _ => 1.96,
    }
}

/// One fast sample of `fit_dynamic`: its time, the regressors [theta - theta_0,
/// I1[theta - theta_0], I2[sgn], t^2/2] and I2 of the measured torque less the skin's.
struct Integrated {
    /// Which move (in the order recorded).
    m: usize,
    t: f64,
    x: [f64; 4],
    u: f64,
}

/// The fast moves' position from the encoder against the position the measured current
/// gives through the fitted model, (t s, encoder rad, model rad) from each move's start,
/// for the plot.
pub fn position_fit(samples: &[Sample], known: &Known, statics: &StaticFit, d: &DynamicFit) -> Vec<(f64, f64, f64)> {
    let (j, b, tc, c) =
        (d.inertia_kg_m2.value, d.friction_nm_s_per_rad.value, d.coulomb_friction_nm.value, d.offset_nm);
    integrated(samples, known, statics)
        .into_iter()
        .map(|r| (r.t, r.x[0], (r.u - b * r.x[1] - tc * r.x[2] - c * r.x[3]) / j))
        .collect()
}

fn integrated(samples: &[Sample], known: &Known, statics: &StaticFit) -> Vec<Integrated> {
    let rad_per_count = std::f64::consts::TAU / known.counts_per_rev;
    let r = statics.travel_mm_per_rev.value / std::f64::consts::TAU / 1000.0;
    let ks = statics.skin_stiffness_n_per_mm.value;
    let mut out = Vec::new();
    for (m, whole) in moves(samples, Phase::Dynamic).into_iter().enumerate() {
        // The direction of motion, from the encoder over +-3 samples, none below 2 rad/s.
        let direction = |seg: &[Sample]| -> Vec<f64> {
            (0..seg.len())
                .map(|k| {
                    let (a, b) = (k.saturating_sub(3), (k + 3).min(seg.len() - 1));
                    let dt = seg[b].t_s - seg[a].t_s;
                    let w = if dt > 0.0 { (seg[b].counts - seg[a].counts) * rad_per_count / dt } else { 0.0 };
                    if w.abs() < 2.0 { 0.0 } else { w.signum() }
                })
                .collect()
        };
        // Only the motion itself, from 3 samples before it starts to 3 after it stops:
        // standing, the current that holds the drive against dry friction (stiction) is
        // any value the friction can take, which no model term follows.
        let d = direction(&whole);
        let (Some(first), Some(last)) = (d.iter().position(|&x| x != 0.0), d.iter().rposition(|&x| x != 0.0)) else {
            continue;
        };
        let seg = &whole[first.saturating_sub(3)..(last + 4).min(whole.len())];
        let t: Vec<f64> = seg.iter().map(|s| s.t_s).collect();
        let theta: Vec<f64> = seg.iter().map(|s| (s.counts - seg[0].counts) * rad_per_count).collect();
        let sgn = direction(seg);
        let force: Vec<f64> =
            seg.iter().map(|s| known.torque_constant_nm_per_a * s.current_a - ks * r * s.skin_mm).collect();
        let (mut i1f, mut i2f, mut i1th, mut i1s, mut i2s) = (0.0, 0.0, 0.0, 0.0, 0.0);
        for k in 1..seg.len() {
            let h = t[k] - t[k - 1];
            let (p1f, p1s) = (i1f, i1s);
            i1f += 0.5 * (force[k] + force[k - 1]) * h;
            i2f += 0.5 * (p1f + i1f) * h;
            i1th += 0.5 * (theta[k] + theta[k - 1]) * h;
            i1s += 0.5 * (sgn[k] + sgn[k - 1]) * h;
            i2s += 0.5 * (p1s + i1s) * h;
            let dt = t[k] - t[0];
            out.push(Integrated { m, t: t[k], x: [theta[k], i1th, i2s, 0.5 * dt * dt], u: i2f });
        }
    }
    out
}

#[cfg(test)]
mod tests;
