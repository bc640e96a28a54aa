//! Offline runs (`morphd simulate`): the step of the paper's Fig. 10 and the ramp
//! sequence of Fig. 11, sampled for CSV and SVG, on the simulated EPOS2 as the daemon
//! commissions and drives it (`run_epos2`) or on the paper's continuous cascade
//! (`run_paper`).

use std::f64::consts::TAU;
use std::sync::Arc;

use super::drive::{self, Drive};
use super::epos2::Axis;
use super::paper_model::PAPER_POSITION_KP_PER_S;
use super::paper_model::{PaperGains, PaperModel, Plant, Reference};
use super::profile;
use super::store::Store;
use crate::canopen::{NodeId, ObjectIndex};
use crate::cia402::controlword as cw;
use crate::config::Config;
use crate::config::{FeedbackSource, Strategy};
use crate::drive_plan::host_loop;
use crate::gains::table::{checked_values, factor_of};
use crate::gains::{Factors, GainError, Loop, SiLoop, Term, gain_table};
use crate::od::ObjectDictionary;
use crate::od::Value;

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scenario {
    /// A position step of `height_mm` at `at_s`.
    Step { height_mm: f64, at_s: f64 },
    /// The repeated -3..+3 mm ramp sequence.
    Ramp,
}

impl Scenario {
    pub fn reference_mm(&self, t: f64) -> f64 {
        match *self {
            Scenario::Step { height_mm, at_s } => profile::step_mm(t, at_s, height_mm),
            Scenario::Ramp => profile::ramp_sequence_mm(t),
        }
    }
}

/// One sample of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimSample {
    pub t_s: f64,
    pub reference_mm: f64,
    pub position_mm: f64,
    pub skin_mm: f64,
    pub speed_reference_rpm: f64,
    pub speed_rpm: f64,
    pub current_a: f64,
    pub voltage_v: f64,
    /// The position the regulator follows: the drive's profile demand (EPOS2), or the
    /// reference itself (the paper's model has no profile).
    pub demand_mm: f64,
}

pub const CSV_HEADER: &str =
    "t_s,reference_mm,position_mm,skin_mm,speed_reference_rpm,speed_rpm,current_a,voltage_v,demand_mm";

impl SimSample {
    pub fn csv(&self) -> String {
        format!(
            "{:.4},{:.5},{:.5},{:.5},{:.3},{:.3},{:.5},{:.4},{:.5}",
            self.t_s,
            self.reference_mm,
            self.position_mm,
            self.skin_mm,
            self.speed_reference_rpm,
            self.speed_rpm,
            self.current_a,
            self.voltage_v,
            self.demand_mm
        )
    }
}

/// Which gains drive the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GainSource {
    /// As a drive applies them: rounded to EPOS units and checked against the EDS.
    Drive,
    /// The SI values as configured (what the paper's Simulink model used).
    Si,
}

/// Why an offline run cannot start.
#[derive(Debug, thiserror::Error)]
pub enum OfflineError {
    #[error(transparent)]
    Gains(#[from] GainError),
    #[error(
        "a drive would not accept these gains, so it cannot be simulated as one (use --si-gains to run the SI values):\n{0}"
    )]
    OutOfRange(crate::gains::OutOfRange),
}

/// The paper model's gains: the configured current and speed PIs (as an EPOS2 applies
/// what morphd would write: rounded with the configured factors, applied with the drive's
/// own, `Factors::EPOS2`), and the paper's own position P, K_Pp = 2 1/s (Eq. 25): the
/// configured position gains are the EPOS2 PID's, which the paper's cascade does not have.
pub fn paper_gains(config: &Config, od: &ObjectDictionary, source: GainSource) -> Result<PaperGains, OfflineError> {
    let si = config.gains.resolve(&config.motor);
    let position = SiLoop::pi(PAPER_POSITION_KP_PER_S, 0.0);
    if source == GainSource::Si {
        return Ok(PaperGains { current: si.current, speed: si.speed, position });
    }
    let rows = gain_table(&si, &config.factors, od)?;
    checked_values(&rows).map_err(OfflineError::OutOfRange)?;
    let drive = Factors::EPOS2;
    let get = |l, t| {
        rows.iter().find(|r| r.loop_ == l && r.term == t).map_or(0.0, |r| r.epos as f64 * factor_of(&drive, l, t))
    };
    Ok(PaperGains {
        current: SiLoop::pi(get(Loop::Current, Term::P), get(Loop::Current, Term::I)),
        speed: SiLoop::pi(get(Loop::Speed, Term::P), get(Loop::Speed, Term::I)),
        position,
    })
}

/// Runs the paper's model for `duration_s`, sampling every `sample_s`.
pub fn run_paper(
    config: &Config,
    gains: PaperGains,
    scenario: Scenario,
    duration_s: f64,
    sample_s: f64,
) -> Vec<SimSample> {
    let mut a = PaperModel::new(Plant::true_of(config), gains, config.sim.time_step);
    let dt = a.time_step().as_secs_f64();
    let steps = (duration_s / dt).round() as u64;
    let every = ((sample_s / dt).round() as u64).max(1);
    let rpm = 60.0 / TAU;
    let mut out = Vec::with_capacity((steps / every + 1) as usize);
    for k in 0..=steps {
        let t = k as f64 * dt;
        let reference = scenario.reference_mm(t);
        if k % every == 0 {
            out.push(SimSample {
                t_s: t,
                reference_mm: reference,
                position_mm: a.position_mm(),
                skin_mm: a.skin_mm(),
                speed_reference_rpm: a.state.speed_ref_rad_s * rpm,
                speed_rpm: a.motion().speed_rad_s * rpm,
                current_a: a.motion().current_a,
                voltage_v: a.motion().voltage_v,
                demand_mm: reference,
            });
        }
        a.step(Reference::Position(a.angle_for_mm(reference)));
    }
    out
}

/// Runs one simulated EPOS2 (its dictionary, its CiA 402 device, its own sampled
/// regulation) as the daemon drives it: commissioned with `params` (the plan's values,
/// already checked), enabled in the strategy's mode, and driven as the daemon does, once
/// per SYNC period: `drive_position` sends each new reference as a target (new set-point,
/// change immediately); `host_cascade` sends the velocity of the host's P loop computed
/// from the last SYNC's feedback (the skin, noise-free, or the encoder), so it acts one
/// SYNC period late. During `stall` (start and length, s) the host sends nothing: the
/// drive keeps its last target or velocity.
/// This runs the model the gains are designed on (the gain check's rig); `run_epos2_on`
/// takes another plant (`morphd simulate`: the simulated drives' true one).
pub fn run_epos2(
    config: &Config,
    od: Arc<ObjectDictionary>,
    params: &[(ObjectIndex, Value)],
    scenario: Scenario,
    duration_s: f64,
    sample_s: f64,
    stall: Option<(f64, f64)>,
) -> Epos2Run {
    run_epos2_on(Plant::from_config(config), config, od, params, scenario, duration_s, sample_s, stall)
}

/// `run_epos2` on `plant`.
#[allow(clippy::too_many_arguments)] // run_epos2's seven and the plant; each is a different kind of thing
pub fn run_epos2_on(
    plant: Plant,
    config: &Config,
    od: Arc<ObjectDictionary>,
    params: &[(ObjectIndex, Value)],
    scenario: Scenario,
    duration_s: f64,
    sample_s: f64,
    stall: Option<(f64, f64)>,
) -> Epos2Run {
    let mut store = Store::new(od, NodeId::new(1).expect("1 is a node id"));
    for (o, v) in params {
        store.set(*o, v.clone());
    }
    let host = config.control.strategy == Strategy::HostCascade;
    store.set(drive::MODE, Value::Signed(i64::from(crate::drive_plan::mode_of(config.control.strategy))));
    let counts_per_rev = config.mechanism.encoder_counts_per_rev;
    let mut axis = Axis::new(plant, config.sim.time_step.as_secs_f64(), counts_per_rev);
    // This rig is wired as the configuration says: the encoder counts the way its polarity
    // setting expects, and every configured input stands at its inactive level. The gain
    // check judges the loops, not the wiring (`morphd verify` and a first move do that).
    axis.encoder_wired_reversed = config.mechanism.sensors.encoder == crate::config::Polarity::Inverted;
    let mut d = Drive::new(axis, counts_per_rev);
    for input in &config.digital_inputs {
        d.set_input(input.pin, input.active_low);
    }
    for word in [cw::SHUTDOWN, cw::SWITCH_ON_CMD, cw::ENABLE_OPERATION_CMD] {
        d.on_controlword(word, &store);
        d.cycle(&mut store);
    }
    let cpm = config.mechanism.counts_per_mm();
    let mm_per_count = 1.0 / cpm;
    let sync_ms = (config.network.sync_period.as_millis() as u64).max(1);
    let periods = (duration_s * 1000.0).round() as u64;
    let every = ((sample_s * 1000.0).round() as u64).max(1);
    let rpm = 60.0 / TAU;
    let mut sent: Option<i64> = None;
    let mut out = Vec::with_capacity((periods / every + 1) as usize);
    let mut faults = Vec::new();
    // The host's loop: the feedback of the last SYNC, and the velocity command in force.
    let mut measured_mm = 0.0;
    let mut command_rpm = 0i64;
    let c = &config.control;
    for k in 0..=periods {
        let t = k as f64 / 1000.0;
        let reference = scenario.reference_mm(t);
        let stalled = stall.is_some_and(|(at, len)| t >= at && t < at + len);
        if k % sync_ms == 0 && !stalled {
            if host {
                command_rpm = host_loop::velocity_rpm(
                    c.position_kp_per_s,
                    reference,
                    measured_mm,
                    config.mechanism.travel_mm_per_rev,
                    f64::from(config.motor.max_speed_rpm),
                );
                store.set(drive::VELOCITY_SETTING, Value::Signed(command_rpm));
            } else {
                let target = (reference * cpm).round() as i64;
                if sent != Some(target) {
                    store.set(drive::TARGET, Value::Signed(target));
                    d.on_controlword(cw::ENABLE_OPERATION_CMD | cw::CHANGE_IMMEDIATELY, &store);
                    d.on_controlword(cw::ENABLE_OPERATION_CMD | cw::NEW_SET_POINT | cw::CHANGE_IMMEDIATELY, &store);
                    sent = Some(target);
                }
            }
        }
        if k % sync_ms == 0 {
            // The TPDO of this SYNC: what the host's loop uses at the next one.
            measured_mm = match c.feedback {
                FeedbackSource::Lvdt => d.axis.physics.skin_mm(),
                FeedbackSource::Encoder => d.actual_counts() * mm_per_count,
            };
        }
        d.cycle(&mut store);
        faults.extend(d.raised.drain(..).map(|r| (t, r.code)));
        if k % every == 0 {
            let m = d.axis.physics.motion;
            out.push(SimSample {
                t_s: t,
                reference_mm: reference,
                position_mm: d.actual_counts() * mm_per_count,
                skin_mm: d.axis.physics.skin_mm(),
                speed_reference_rpm: if host { command_rpm as f64 } else { d.demand_velocity_rad_s() * rpm },
                speed_rpm: m.speed_rad_s * rpm,
                current_a: m.current_a,
                voltage_v: m.voltage_v,
                demand_mm: d.demand_counts() * mm_per_count,
            });
        }
        d.run_motion_period(&store);
    }
    Epos2Run { samples: out, faults }
}

/// What an offline EPOS2 run gives: the samples, and every fault the drive raised (time in
/// s, EMCY code); after a fault the drive stays in fault, as a real one would.
#[derive(Debug, Clone)]
pub struct Epos2Run {
    pub samples: Vec<SimSample>,
    pub faults: Vec<(f64, u16)>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_run_reaches_the_reference_and_paper_gains_need_si_mode() {
        let c = crate::config::builtin();
        let od = crate::od::epos2();
        let g = paper_gains(&c, &od, GainSource::Drive).unwrap();
        let samples = run_paper(&c, g, Scenario::Step { height_mm: 2.0, at_s: 0.1 }, 20.0, 0.01);
        assert_eq!(samples.len(), 2001);
        let last = samples.last().unwrap();
        assert!((last.position_mm - 2.0).abs() < 2e-3, "{last:?}");
        assert!(samples.iter().all(|s| s.voltage_v.abs() <= c.motor.supply_v + 1e-9));
        let paper = crate::config::parse(
            &crate::config::WING_TOML.replace(
                "method = \"inner_loop\"\nbandwidth_rad_s = 200.0",
                "method = \"explicit\"\nkp = 1.3071\nki = 1.1203",
            ),
            "paper",
            None,
        )
        .unwrap();
        assert!(matches!(paper_gains(&paper, &od, GainSource::Drive), Err(OfflineError::OutOfRange(_))));
        assert!(paper_gains(&paper, &od, GainSource::Si).is_ok());
    }
}
