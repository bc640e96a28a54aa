//! Offline runs of the actuator model (`morphd simulate`): the step of the paper's
//! Fig. 10 and the ramp sequence of Fig. 11, sampled for CSV and SVG.

use std::f64::consts::TAU;

use super::actuator::{Actuator, LoopGains, Plant, Reference};
use super::profile;
use crate::config::Config;
use crate::gains::{GainError, Loop, SiLoop, Term, gain_table, table::checked_values};
use crate::od::ObjectDictionary;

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
pub struct Sample {
    pub t_s: f64,
    pub reference_mm: f64,
    pub position_mm: f64,
    pub skin_mm: f64,
    pub speed_reference_rpm: f64,
    pub speed_rpm: f64,
    pub current_a: f64,
    pub voltage_v: f64,
}

pub const CSV_HEADER: &str = "t_s,reference_mm,position_mm,skin_mm,speed_reference_rpm,speed_rpm,current_a,voltage_v";

impl Sample {
    pub fn csv(&self) -> String {
        format!(
            "{:.4},{:.5},{:.5},{:.5},{:.3},{:.3},{:.5},{:.4}",
            self.t_s,
            self.reference_mm,
            self.position_mm,
            self.skin_mm,
            self.speed_reference_rpm,
            self.speed_rpm,
            self.current_a,
            self.voltage_v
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
    #[error("{0}")]
    Gains(#[from] GainError),
    #[error(
        "a drive would not accept these gains, so it cannot be simulated as one (use --si-gains to run the SI values):\n{0}"
    )]
    OutOfRange(crate::gains::OutOfRange),
}

/// The loop gains for the model.
pub fn loop_gains(config: &Config, od: &ObjectDictionary, source: GainSource) -> Result<LoopGains, OfflineError> {
    let si = config.gains.resolve(&config.motor);
    if source == GainSource::Si {
        return Ok(LoopGains { current: si.current, speed: si.speed, position: si.position });
    }
    let rows = gain_table(&si, &config.factors, od)?;
    checked_values(&rows).map_err(OfflineError::OutOfRange)?;
    let get = |l, t| rows.iter().find(|r| r.loop_ == l && r.term == t).map_or(0.0, |r| r.si_applied);
    Ok(LoopGains {
        current: SiLoop { kp: get(Loop::Current, Term::P), ki: get(Loop::Current, Term::I), kd: 0.0 },
        speed: SiLoop { kp: get(Loop::Speed, Term::P), ki: get(Loop::Speed, Term::I), kd: 0.0 },
        position: SiLoop {
            kp: get(Loop::Position, Term::P),
            ki: get(Loop::Position, Term::I),
            kd: get(Loop::Position, Term::D),
        },
    })
}

/// Runs the model for `duration_s`, sampling every `sample_s`.
pub fn run(config: &Config, gains: LoopGains, scenario: Scenario, duration_s: f64, sample_s: f64) -> Vec<Sample> {
    let mut a = Actuator::new(Plant::from_config(config), gains, config.sim.time_step);
    let dt = a.time_step().as_secs_f64();
    let steps = (duration_s / dt).round() as u64;
    let every = ((sample_s / dt).round() as u64).max(1);
    let rpm = 60.0 / TAU;
    let mut out = Vec::with_capacity((steps / every + 1) as usize);
    for k in 0..=steps {
        let t = k as f64 * dt;
        let reference = scenario.reference_mm(t);
        if k % every == 0 {
            out.push(Sample {
                t_s: t,
                reference_mm: reference,
                position_mm: a.position_mm(),
                skin_mm: a.skin_mm(),
                speed_reference_rpm: a.state.speed_ref_rad_s * rpm,
                speed_rpm: a.state.speed_rad_s * rpm,
                current_a: a.state.current_a,
                voltage_v: a.state.voltage_v,
            });
        }
        a.step(Reference::Position(a.angle_for_mm(reference)));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_run_reaches_the_reference_and_paper_gains_need_si_mode() {
        let c = crate::config::builtin();
        let od = crate::od::epos2();
        let g = loop_gains(&c, &od, GainSource::Drive).unwrap();
        let samples = run(&c, g, Scenario::Step { height_mm: 2.0, at_s: 0.1 }, 20.0, 0.01);
        assert_eq!(samples.len(), 2001);
        let last = samples.last().unwrap();
        assert!((last.position_mm - 2.0).abs() < 2e-3, "{last:?}");
        assert!(samples.iter().all(|s| s.voltage_v.abs() <= c.motor.supply_v + 1e-9));
        let paper = crate::config::parse(
            &crate::config::WING_TOML.replace(
                "method = \"imc\"\nbandwidth_rad_s = 200.0",
                "method = \"explicit\"\nkp = 1.3071\nki = 1.1203",
            ),
            "paper",
            None,
        )
        .unwrap();
        assert!(matches!(loop_gains(&paper, &od, GainSource::Drive), Err(OfflineError::OutOfRange(_))));
        assert!(loop_gains(&paper, &od, GainSource::Si).is_ok());
    }
}
