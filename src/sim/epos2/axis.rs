//! One EPOS2 axis: the regulators of the active mode on the plant, the encoder, and the
//! limits. `run_motion_period` advances one 1 ms motion period: the position or velocity
//! regulator samples once, the current regulator ten times, the physics in between.
//! Sans-I/O and deterministic.

use std::f64::consts::TAU;

use super::current::CurrentRegulator;
use super::gains::DriveGains;
use super::position::PositionRegulator;
use super::velocity::VelocityRegulator;
use super::{CURRENT_PERIOD_S, CURRENT_SAMPLES_PER_MOTION, MOTION_PERIOD_S};
use crate::sim::plant::{Physics, Plant};

/// What the active mode asks of the regulation for one motion period. Angles are the
/// motor's (rad), as the encoder sees them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Setpoint {
    /// Power stage off.
    Off,
    /// Position modes: the position PID with feedforward on the current regulator.
    Position { demand_rad: f64, velocity_rad_s: f64, acceleration_rad_s2: f64 },
    /// Velocity modes: the velocity PI with feedforward on the current regulator.
    Velocity { demand_rad_s: f64, acceleration_rad_s2: f64 },
    /// Current mode: the current regulator alone.
    Current { demand_a: f64 },
}

/// Which outer regulator ran last (switching structure resets its memory).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Structure {
    Off,
    Position,
    Velocity,
    Current,
}

#[derive(Debug, Clone)]
pub struct Axis {
    pub physics: Physics,
    current: CurrentRegulator,
    velocity: VelocityRegulator,
    position: PositionRegulator,
    structure: Structure,
    rad_per_count: f64,
    last_count: Option<i64>,
    /// The output current limit (0x6410:02), A.
    pub current_limit_a: f64,
    /// The current demand of the last period (for reports and tests).
    pub current_demand_a: f64,
    /// The speed the drive measured in the last period (count difference / 1 ms).
    pub measured_speed_rad_s: f64,
    physics_steps: usize,
    /// The encoder is wired to count against the motor's positive direction (a fact of
    /// the simulated rig, `[sim] encoder_reversed`).
    pub encoder_wired_reversed: bool,
    /// 0x2210:04 bit 0 as the drive applies it: the count's sign turned.
    pub encoder_polarity_inverted: bool,
}

impl Axis {
    /// `physics_dt_s` must divide the 0.1 ms current period (the configuration checks it).
    pub fn new(plant: Plant, physics_dt_s: f64, counts_per_rev: u32) -> Axis {
        let physics_steps = ((CURRENT_PERIOD_S / physics_dt_s).round() as usize).max(1);
        let current_limit_a = plant.max_current_a;
        Axis {
            physics: Physics::new(plant, CURRENT_PERIOD_S / physics_steps as f64),
            current: CurrentRegulator::default(),
            velocity: VelocityRegulator::default(),
            position: PositionRegulator::default(),
            structure: Structure::Off,
            rad_per_count: TAU / f64::from(counts_per_rev),
            last_count: None,
            current_limit_a,
            current_demand_a: 0.0,
            measured_speed_rad_s: 0.0,
            physics_steps,
            encoder_wired_reversed: false,
            encoder_polarity_inverted: false,
        }
    }

    pub fn set_gains(&mut self, g: DriveGains) {
        self.current.gains = g.current;
        self.velocity.gains = g.velocity;
        self.position.gains = g.position;
    }

    pub fn gains(&self) -> DriveGains {
        DriveGains { current: self.current.gains, velocity: self.velocity.gains, position: self.position.gains }
    }

    /// The position regulator without anti-windup (`PositionRegulator::winding`).
    pub fn set_position_winding(&mut self, on: bool) {
        self.position.winding = on;
    }

    /// The velocity regulator without anti-windup (`VelocityRegulator::winding`).
    pub fn set_velocity_winding(&mut self, on: bool) {
        self.velocity.winding = on;
    }

    pub fn rad_per_count(&self) -> f64 {
        self.rad_per_count
    }

    /// The encoder's count of the motor angle as the drive sees it (quantised: an
    /// incremental encoder counts whole edges), against the motor's direction when the
    /// wiring and the polarity setting disagree.
    pub fn encoder_count(&self) -> i64 {
        let sign = if self.encoder_wired_reversed == self.encoder_polarity_inverted { 1.0 } else { -1.0 };
        (sign * self.physics.motion.angle_rad / self.rad_per_count).floor() as i64
    }

    /// Clears every regulator's memory (on enable, on a change of structure).
    pub fn reset_regulators(&mut self) {
        self.current.reset();
        self.velocity.reset();
        self.position.reset();
        self.current_demand_a = 0.0;
    }

    /// One 1 ms motion period under `setpoint`.
    pub fn run_motion_period(&mut self, setpoint: Setpoint) {
        let count = self.encoder_count();
        let measured_rad = count as f64 * self.rad_per_count;
        self.measured_speed_rad_s =
            self.last_count.map_or(0.0, |c| (count - c) as f64 * self.rad_per_count / MOTION_PERIOD_S);
        self.last_count = Some(count);
        let structure = match setpoint {
            Setpoint::Off => Structure::Off,
            Setpoint::Position { .. } => Structure::Position,
            Setpoint::Velocity { .. } => Structure::Velocity,
            Setpoint::Current { .. } => Structure::Current,
        };
        if structure != self.structure {
            self.reset_regulators();
            self.structure = structure;
        }
        let limit = self.current_limit_a;
        let demand_a = match setpoint {
            Setpoint::Off => {
                self.physics.off();
                self.current_demand_a = 0.0;
                return;
            }
            Setpoint::Position { demand_rad, velocity_rad_s, acceleration_rad_s2 } => {
                self.position.sample(demand_rad, velocity_rad_s, acceleration_rad_s2, measured_rad, limit)
            }
            Setpoint::Velocity { demand_rad_s, acceleration_rad_s2 } => {
                self.velocity.sample(demand_rad_s, acceleration_rad_s2, self.measured_speed_rad_s, limit)
            }
            Setpoint::Current { demand_a } => demand_a.clamp(-limit, limit),
        };
        self.current_demand_a = demand_a;
        let supply = self.physics.plant.motor.supply_v;
        for _ in 0..CURRENT_SAMPLES_PER_MOTION {
            let u = self.current.sample(demand_a, self.physics.motion.current_a, supply);
            self.physics.steps(u, self.physics_steps);
        }
    }
}

#[cfg(test)]
mod tests;
