//! The gain check's frequency-domain part: the margins of the drive's sampled position
//! loop (`drive_position`) or velocity loop (`host_cascade`) (`gains::margins`) at the
//! nominal plant and with the inertia halved and doubled, one more sample of delay, the
//! pitch and the skin's stiffness halved and doubled; and the current ripple the
//! encoder's quantisation makes at standstill (through K_D; in the velocity loop through
//! K_P on the count difference). Each against the limits `[gains]` states.

use std::f64::consts::TAU;

use serde::Serialize;

use crate::config::{Config, LoopLimits};
use crate::gains::margins::{LoopKind, LoopModel, Margins};
use crate::gains::table::factor_of;
use crate::gains::{Factors, GainRow, Loop, Term};

/// The margins of one plant.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlantMargins {
    /// "nominal", or what was changed ("inertia x 0.5", "one more sample of delay", ...).
    pub plant: String,
    #[serde(flatten)]
    pub margins: Margins,
    pub pass: bool,
}

/// Everything the frequency-domain check found.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MarginCheck {
    #[serde(rename = "loop")]
    pub loop_: Loop,
    /// The drive behaviour the figures rest on, each marked where maxon does not say it.
    pub assumptions: Vec<&'static str>,
    pub plants: Vec<PlantMargins>,
    /// The current's peak-to-peak when the encoder dithers by one count at standstill:
    /// 2 K_D q / T + K_P q, q one count in rad.
    pub standstill_ripple_a: f64,
    /// What makes the ripple: "K_D", or "K_P on the count difference".
    pub ripple_through: &'static str,
    pub failures: Vec<String>,
}

pub const VELOCITY_ASSUMPTIONS: [&str; 4] = [
    "ASSUMPTION: the velocity PI's speed is the encoder's count difference over 1 ms, unfiltered",
    "ASSUMPTION: its output is the current demand from exactly one sample later",
    "ASSUMPTION: the current loop acts as a first-order lag at K_P/L_a (its 0.1 ms sampling neglected)",
    "the mechanism is rigid between motor and skin but for the skin's and the linkage's stiffness in series",
];

pub const ASSUMPTIONS: [&str; 4] = [
    "ASSUMPTION: the position PID's D is the difference of two errors over 1 ms, unfiltered",
    "ASSUMPTION: its output is the current demand from exactly one sample later",
    "ASSUMPTION: the current loop acts as a first-order lag at K_P/L_a (its 0.1 ms sampling neglected)",
    "the mechanism is rigid between motor and skin but for the skin's and the linkage's stiffness in series",
];

/// The loop as the drive holds the gains (EPOS units times the drive's own factors).
fn model(config: &Config, rows: &[GainRow], kind: LoopKind) -> LoopModel {
    let si = |l: Loop, t: Term| {
        rows.iter()
            .find(|r| r.loop_ == l && r.term == t)
            .map_or(0.0, |r| r.epos as f64 * factor_of(&Factors::EPOS2, l, t))
    };
    let m = &config.motor;
    let l = if kind == LoopKind::Position { Loop::Position } else { Loop::Speed };
    LoopModel {
        kind,
        period_s: crate::sim::epos2::MOTION_PERIOD_S,
        delay_samples: 1,
        kp: si(l, Term::P),
        ki: si(l, Term::I),
        kd: if kind == LoopKind::Position { si(l, Term::D) } else { 0.0 },
        torque_constant: m.torque_constant_nm_per_a,
        inertia: m.inertia_kg_m2,
        friction: m.friction_nm_s_per_rad,
        stiffness: shaft_stiffness(config),
        current_bandwidth: si(Loop::Current, Term::P) / m.inductance_h,
    }
}

/// The skin and the linkage in series, seen at the motor: N m/rad.
fn shaft_stiffness(config: &Config) -> f64 {
    let (skin, link) = (config.sim.skin_stiffness_n_per_mm, config.sim.mechanism_stiffness_n_per_mm);
    let series = if link > 0.0 { skin * link / (skin + link) } else { skin };
    let m_per_rad = config.mechanism.travel_mm_per_rev / 1000.0 / TAU;
    series * 1000.0 * m_per_rad * m_per_rad
}

fn judge(m: &Margins, pm: f64, gm: f64, ms: f64) -> Vec<String> {
    let mut out = Vec::new();
    if !m.stable {
        out.push("does not settle (unstable)".to_string());
        return out;
    }
    match m.phase_margin_deg {
        Some(p) if p < pm => out.push(format!("phase margin {p:.1} deg < {pm} deg")),
        None => out.push("no gain crossover".to_string()),
        _ => {}
    }
    if let Some(g) = m.gain_margin
        && g < gm
    {
        out.push(format!("gain margin {g:.2} < {gm}"));
    }
    if m.peak_sensitivity > ms {
        out.push(format!("peak sensitivity {:.2} > {ms}", m.peak_sensitivity));
    }
    out
}

/// The loop the strategy leaves to the drive's own regulator: the position PID in
/// `drive_position`, the velocity PI in `host_cascade`.
pub fn check(config: &Config, rows: &[GainRow]) -> MarginCheck {
    let kind = match config.control.strategy {
        crate::config::Strategy::DrivePosition => LoopKind::Position,
        crate::config::Strategy::HostCascade => LoopKind::Velocity,
    };
    let limits: &LoopLimits = &config.loop_limits;
    let nominal = model(config, rows, kind);
    let with = |name: &str, c: &dyn Fn(&mut Config)| {
        let mut changed = config.clone();
        c(&mut changed);
        (name.to_string(), model(&changed, rows, kind))
    };
    let mut variants = vec![
        with("inertia x 0.5", &|c| c.motor.inertia_kg_m2 *= 0.5),
        with("inertia x 2", &|c| c.motor.inertia_kg_m2 *= 2.0),
        ("one more sample of delay".to_string(), LoopModel { delay_samples: 2, ..nominal }),
    ];
    for f in [0.5, 2.0] {
        variants.push(with(&format!("mechanism.travel_mm_per_rev x {f}"), &|c| c.mechanism.travel_mm_per_rev *= f));
        variants.push(with(&format!("sim.skin_stiffness_n_per_mm x {f}"), &|c| c.sim.skin_stiffness_n_per_mm *= f));
    }
    let mut failures = Vec::new();
    let mut plants = Vec::new();
    let m = nominal.margins();
    let f = judge(&m, limits.min_phase_margin_deg, limits.min_gain_margin, limits.max_peak_sensitivity);
    failures.extend(f.iter().map(|x| format!("nominal plant: {x}")));
    plants.push(PlantMargins { plant: "nominal".to_string(), margins: m, pass: f.is_empty() });
    for (name, model) in variants {
        let m = model.margins();
        let f = judge(
            &m,
            limits.robust_min_phase_margin_deg,
            limits.robust_min_gain_margin,
            limits.robust_max_peak_sensitivity,
        );
        failures.extend(f.iter().map(|x| format!("{name}: {x}")));
        plants.push(PlantMargins { plant: name, margins: m, pass: f.is_empty() });
    }
    let q = TAU / f64::from(config.mechanism.encoder_counts_per_rev);
    let (standstill_ripple_a, through) = match kind {
        LoopKind::Position => (2.0 * nominal.kd * q / nominal.period_s + nominal.kp * q, "K_D"),
        LoopKind::Velocity => (2.0 * nominal.kp * q / nominal.period_s, "K_P on the count difference"),
    };
    if standstill_ripple_a > limits.max_standstill_ripple_a {
        failures.push(format!(
            "standstill current ripple {standstill_ripple_a:.2} A pk-pk (one encoder count through {through}) > {} A",
            limits.max_standstill_ripple_a
        ));
    }
    let loop_ = if kind == LoopKind::Position { Loop::Position } else { Loop::Speed };
    let assumptions = match kind {
        LoopKind::Position => ASSUMPTIONS.to_vec(),
        LoopKind::Velocity => VELOCITY_ASSUMPTIONS.to_vec(),
    };
    MarginCheck { loop_, assumptions, plants, standstill_ripple_a, ripple_through: through, failures }
}
