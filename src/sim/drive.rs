//! The simulated EPOS2's CiA 402 device: power states, modes of operation (profile
//! position 1, profile velocity 3, homing 6, position -1, velocity -2, current -3), the
//! motion profiles, target reached, following error, software position limits and quick
//! stop, on top of the EPOS2 regulation (`sim::epos2::Axis`). It runs one application
//! cycle per millisecond, which is also the position and velocity regulators' period.

use std::f64::consts::TAU;

use super::epos2::{Axis, DriveGains, Setpoint};
use super::store::Store;
use crate::canopen::ObjectIndex;
use crate::canopen::emcy::codes;
use crate::cia402::{self, Command, State, controlword as cw, statusword as sw};
use crate::od::Value;

/// The modes this drive implements.
pub const MODE_PROFILE_POSITION: i8 = 1;
pub const MODE_PROFILE_VELOCITY: i8 = 3;
pub const MODE_HOMING: i8 = 6;
pub const MODE_POSITION: i8 = -1;
pub const MODE_VELOCITY: i8 = -2;
pub const MODE_CURRENT: i8 = -3;
pub const SUPPORTED_MODES: [i8; 6] =
    [MODE_PROFILE_POSITION, MODE_PROFILE_VELOCITY, MODE_HOMING, MODE_POSITION, MODE_VELOCITY, MODE_CURRENT];

/// Objects an EPOS2 takes only with its power stage off (motor type 0x6402, motor data
/// 0x6410, sensor configuration 0x2210): a write in another state is refused with abort
/// 0x08000022. ASSUMPTION: the set the issue and the EPOS2 firmware documentation name;
/// maxon's EDS marks 0x6410:01/02/04 PDO-mappable, so a real drive may be more lenient
/// there. A stricter simulation only makes commissioning prove it switches off first.
pub fn needs_power_off(at: ObjectIndex) -> bool {
    at == o::MOTOR_TYPE || matches!(at.index, o::MOTOR_DATA | o::SENSOR_CONFIGURATION)
}

/// The power stage is off: switch on disabled, ready to switch on, not ready, or fault.
pub fn power_stage_off(state: State) -> bool {
    matches!(state, State::NotReadyToSwitchOn | State::SwitchOnDisabled | State::ReadyToSwitchOn | State::Fault)
}

/// Whether a mode runs the position regulator (else the velocity or current regulator).
pub fn is_position_mode(mode: i8) -> bool {
    matches!(mode, MODE_PROFILE_POSITION | MODE_HOMING | MODE_POSITION)
}
/// Homing method 35: the current position is the home position.
pub const HOMING_ACTUAL_POSITION: i8 = 35;

pub const CYCLE_S: f64 = 0.001;

use crate::od::objects::{self as o, FOLLOWING_ERROR_ACTUAL as FOLLOWING_ERROR};
pub use crate::od::objects::{
    ANALOG_INPUT_1, CONTROLWORD, CURRENT_ACTUAL, CURRENT_SETTING, HOME_POSITION, OUTPUT_CURRENT_LIMIT, POSITION_ACTUAL,
    POSITION_SETTING, STATUSWORD, TARGET_VELOCITY, VELOCITY_ACTUAL, VELOCITY_SETTING,
};
pub use crate::od::objects::{
    MODES_OF_OPERATION as MODE, MODES_OF_OPERATION_DISPLAY as MODE_DISPLAY, POSITION_DEMAND as DEMAND,
    TARGET_POSITION as TARGET,
};

/// Homing progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Homing {
    Idle,
    Attained,
    Error,
}

/// A fault the drive raised, for the node to announce by EMCY.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Raised {
    pub code: u16,
    pub manufacturer: [u8; 5],
}

#[derive(Debug, Clone)]
pub struct Drive {
    pub axis: Axis,
    pub state: State,
    counts_per_rev: f64,
    last_controlword: u16,
    /// Position demand, its velocity and acceleration, in counts, counts/s and counts/s^2
    /// of the encoder. In velocity modes `demand_velocity` is the velocity demand.
    demand: f64,
    demand_velocity: f64,
    demand_acceleration: f64,
    target: f64,
    moving: bool,
    set_point_ack: bool,
    homing: Homing,
    /// The encoder count at which the position actual value is 0 (set at boot and by homing).
    encoder_zero: i64,
    in_window_ms: u32,
    following_error: bool,
    /// The fault that put the drive in fault, if any.
    pub fault: Option<u16>,
    pub raised: Vec<Raised>,
    /// Injected faults persist until a fault reset.
    cleared_on_reset: bool,
    /// Profile position set-points taken (bit 4 edges accepted), since power-on.
    pub set_points_taken: u64,
    /// The node is in NMT operational (statusword bit 9, "remote", on an EPOS2).
    pub remote: bool,
    /// A homing attained since power-on (statusword bit 15 on an EPOS2).
    referenced: bool,
    /// The electrical level of digital inputs 1..=10 (bit n-1 high), kept over a reboot.
    input_levels: u16,
}

impl Drive {
    pub fn new(axis: Axis, counts_per_rev: u32) -> Drive {
        let encoder_zero = axis.encoder_count();
        Drive {
            axis,
            state: State::SwitchOnDisabled,
            counts_per_rev: f64::from(counts_per_rev),
            last_controlword: 0,
            demand: 0.0,
            demand_velocity: 0.0,
            demand_acceleration: 0.0,
            target: 0.0,
            moving: false,
            set_point_ack: false,
            homing: Homing::Idle,
            encoder_zero,
            in_window_ms: 0,
            following_error: false,
            fault: None,
            raised: Vec::new(),
            cleared_on_reset: true,
            set_points_taken: 0,
            remote: false,
            referenced: false,
            input_levels: 0,
        }
    }

    /// Digital input `pin` (1..=10) goes to a high or low level.
    pub fn set_input(&mut self, pin: u8, high: bool) {
        let bit = 1u16 << (pin - 1);
        self.input_levels = if high { self.input_levels | bit } else { self.input_levels & !bit };
    }

    /// The master was lost and 0x6007 is not "fault": 2 disable voltage (power off at
    /// once), 3 quick stop (braked, then power off), 0 nothing.
    pub fn abort_connection(&mut self, option: i64) {
        let powered = matches!(self.state, State::ReadyToSwitchOn | State::SwitchedOn | State::OperationEnabled);
        match option {
            2 if powered || self.state == State::QuickStopActive => {
                self.state = State::SwitchOnDisabled;
                self.moving = false;
            }
            3 if self.state == State::OperationEnabled => self.state = State::QuickStopActive,
            3 if powered => self.state = State::SwitchOnDisabled,
            _ => {}
        }
    }

    /// After a reboot: power off, the encoder restarts from 0 where the motor stands.
    pub fn reboot(&mut self) {
        let mut axis = self.axis.clone();
        axis.reset_regulators();
        let levels = self.input_levels;
        *self = Drive::new(axis, self.counts_per_rev as u32);
        self.input_levels = levels;
    }

    fn rad_per_count(&self) -> f64 {
        TAU / self.counts_per_rev
    }

    /// The profile position target, in counts of the position actual value.
    pub fn target_counts(&self) -> f64 {
        self.target
    }

    /// Position actual in counts (the encoder's whole count).
    pub fn actual_counts(&self) -> f64 {
        (self.axis.encoder_count() - self.encoder_zero) as f64
    }

    fn rpm_to_counts_s(&self, rpm: f64) -> f64 {
        rpm * self.counts_per_rev / 60.0
    }

    /// Applies the regulator gains and the current limit now in the dictionary, with the
    /// drive's own factors (a real drive does not know the master's configuration).
    fn load_gains(&mut self, s: &Store) {
        self.axis.set_gains(DriveGains::from_store(s));
        self.axis.current_limit_a = s.unsigned(OUTPUT_CURRENT_LIMIT) as f64 / 1000.0;
        // The encoder polarity (0x2210:04 bit 0; written with the power stage off only).
        // ASSUMPTION: the position actual value stays where it was when it changes.
        let inverted = s.unsigned(o::POSITION_SENSOR_POLARITY) & 1 != 0;
        if inverted != self.axis.encoder_polarity_inverted {
            let actual = self.axis.encoder_count() - self.encoder_zero;
            self.axis.encoder_polarity_inverted = inverted;
            self.encoder_zero = self.axis.encoder_count() - actual;
        }
    }

    /// A fault: a drive with power on runs its fault reaction (0x605E, `cycle`) from where
    /// the motor is and as fast as it turns; one with power off is in fault at once.
    pub fn raise(&mut self, code: u16, manufacturer: [u8; 5]) {
        if matches!(self.state, State::Fault | State::FaultReactionActive) {
            return;
        }
        self.fault = Some(code);
        self.raised.push(Raised { code, manufacturer });
        if matches!(self.state, State::OperationEnabled | State::QuickStopActive) {
            self.state = State::FaultReactionActive;
            self.demand = self.actual_counts();
            self.demand_velocity = self.axis.measured_speed_rad_s / self.rad_per_count();
            self.demand_acceleration = 0.0;
        } else {
            self.state = State::Fault;
            self.moving = false;
        }
    }

    fn enter_operation(&mut self) {
        // Take over where the motor stands: no jump.
        self.demand = self.actual_counts();
        self.target = self.demand;
        self.demand_velocity = 0.0;
        self.demand_acceleration = 0.0;
        self.moving = false;
        self.axis.reset_regulators();
    }

    /// A controlword written by SDO or RPDO.
    pub fn on_controlword(&mut self, word: u16, s: &Store) {
        let previous = self.last_controlword;
        self.last_controlword = word;
        if let Some(command) = Command::decode(word, previous) {
            let cleared = self.fault.is_none() || self.cleared_on_reset;
            if let Some(t) = cia402::state::transition(self.state, command, cleared) {
                let was_enabled = self.state == State::OperationEnabled;
                self.state = t.to;
                if t.to == State::OperationEnabled && !was_enabled {
                    self.enter_operation();
                }
                if t.number == 15 {
                    self.fault = None;
                    self.following_error = false;
                    // An EPOS2 says the reset with EMCY 0x0000 (error reset / no error).
                    self.raised.push(Raised { code: 0, manufacturer: [0; 5] });
                }
            }
        }
        let rising = |bit: u16| word & bit != 0 && previous & bit == 0;
        if word & cw::NEW_SET_POINT == 0 {
            self.set_point_ack = false;
        }
        if self.state != State::OperationEnabled || !rising(cw::NEW_SET_POINT) {
            return;
        }
        match s.signed(MODE) as i8 {
            MODE_PROFILE_POSITION => {
                let t = s.signed(TARGET) as f64;
                let t = if word & cw::RELATIVE != 0 { self.target + t } else { t };
                let (min, max) = (s.signed(o::SOFTWARE_LIMIT_MIN), s.signed(o::SOFTWARE_LIMIT_MAX));
                if t < min as f64 || t > max as f64 {
                    self.raise(codes::SOFTWARE_POSITION_LIMIT, [0; 5]);
                    return;
                }
                self.target = t;
                self.moving = true;
                self.set_point_ack = true;
                self.set_points_taken += 1;
                self.in_window_ms = 0;
            }
            MODE_HOMING => {
                if s.signed(o::HOMING_METHOD) as i8 == HOMING_ACTUAL_POSITION {
                    // EPOS2 method 35 ("actual position"): no motion; the position actual
                    // value becomes the home position 0x2081 (the home offset 0x607C is
                    // the distance moved after a search, which this method has none of).
                    let home = s.signed(HOME_POSITION);
                    self.encoder_zero = self.axis.encoder_count() - home;
                    self.enter_operation();
                    self.homing = Homing::Attained;
                    self.referenced = true;
                } else {
                    // Only method 35 is simulated: there are no switches or index pulses.
                    self.homing = Homing::Error;
                }
            }
            _ => {}
        }
    }

    /// Moves `demand` towards `target` limited by velocity and acceleration; returns
    /// whether it has arrived.
    fn profile_step(&mut self, target: f64, v_max: f64, accel: f64, decel: f64) -> bool {
        let d = target - self.demand;
        if d.abs() < 0.5 && self.demand_velocity.abs() * CYCLE_S < 1.0 {
            self.demand = target;
            self.demand_velocity = 0.0;
            self.demand_acceleration = 0.0;
            return true;
        }
        let desired = d.signum() * v_max.min((2.0 * decel * d.abs()).sqrt());
        let dv = desired - self.demand_velocity;
        let limit = if desired.abs() > self.demand_velocity.abs() && desired.signum() == self.demand_velocity.signum() {
            accel
        } else {
            decel
        };
        let change = dv.clamp(-limit * CYCLE_S, limit * CYCLE_S);
        self.demand_velocity += change;
        self.demand_acceleration = change / CYCLE_S;
        let next = self.demand + self.demand_velocity * CYCLE_S;
        if (target - next).signum() != d.signum() {
            self.demand = target;
            self.demand_velocity = 0.0;
            self.demand_acceleration = 0.0;
            return true;
        }
        self.demand = next;
        false
    }

    /// Decelerates the demand to a stop at `decel`; returns whether it is stopped.
    fn brake(&mut self, decel: f64) -> bool {
        let v = self.demand_velocity;
        let dv = (decel * CYCLE_S).min(v.abs());
        self.demand_velocity = v - v.signum() * dv;
        self.demand_acceleration = -v.signum() * dv / CYCLE_S;
        self.demand += self.demand_velocity * CYCLE_S;
        self.demand_velocity == 0.0
    }

    /// Profile velocity: ramps the velocity demand towards `target` (counts/s) at the
    /// profile acceleration (speeding up) or deceleration (slowing down).
    fn velocity_ramp(&mut self, target: f64, accel: f64, decel: f64) {
        let v = self.demand_velocity;
        let speeding_up = target.abs() > v.abs() && (v == 0.0 || target.signum() == v.signum());
        let limit = if speeding_up { accel } else { decel } * CYCLE_S;
        let change = (target - v).clamp(-limit, limit);
        self.demand_velocity = v + change;
        self.demand_acceleration = change / CYCLE_S;
        self.demand += self.demand_velocity * CYCLE_S;
    }

    /// The digital input functionalities (0x2070, 0x2071): each input feeds the
    /// functionality 0x2070:n names, active at the level 0x2071:03 says; 0x2071:02 masks
    /// the state (0x2071:01) and 0x2071:04 says which act. An acting limit switch faults
    /// a drive whose power stage is on (0xFF06, 0xFF07), an acting quick stop input stops
    /// one in operation. ASSUMPTION: that reading of maxon's masks (their text not at
    /// hand); drive enable (bit 4) and the home switch (bit 2, unused by method 35) are not
    /// simulated.
    fn digital_inputs(&mut self, s: &mut Store) {
        let polarity = s.unsigned(o::DIGITAL_INPUT_POLARITY);
        let mut state = 0u64;
        for pin in 1..=o::DIGITAL_INPUT_PINS {
            let function = s.unsigned(ObjectIndex::new(o::DIGITAL_INPUT_CONFIGURATION, pin));
            if function > 15 {
                continue;
            }
            let bit = 1u64 << function;
            let high = self.input_levels & (1 << (pin - 1)) != 0;
            if high != (polarity & bit != 0) {
                state |= bit;
            }
        }
        let state = state & s.unsigned(o::DIGITAL_INPUT_MASK);
        s.set(o::DIGITAL_INPUT_STATE, Value::Unsigned(state));
        let acting = state & s.unsigned(o::DIGITAL_INPUT_EXECUTION_MASK);
        let powered = matches!(self.state, State::OperationEnabled | State::QuickStopActive);
        if acting & 0b01 != 0 && powered {
            self.raise(codes::NEGATIVE_LIMIT_SWITCH, [0; 5]);
        } else if acting & 0b10 != 0 && powered {
            self.raise(codes::POSITIVE_LIMIT_SWITCH, [0; 5]);
        } else if acting & (1 << 5) != 0 && self.state == State::OperationEnabled {
            self.state = State::QuickStopActive;
        }
    }

    /// One application cycle (1 ms): motion profile, supervision, then the process
    /// values and statusword written back to the dictionary.
    pub fn cycle(&mut self, s: &mut Store) {
        self.load_gains(s);
        self.digital_inputs(s);
        let mode = s.signed(MODE) as i8;
        s.set(MODE_DISPLAY, Value::Signed(i64::from(mode)));
        let v_max = self.rpm_to_counts_s(s.unsigned(o::PROFILE_VELOCITY) as f64);
        let accel = self.rpm_to_counts_s(s.unsigned(o::PROFILE_ACCELERATION) as f64);
        let decel = self.rpm_to_counts_s(s.unsigned(o::PROFILE_DECELERATION) as f64);
        let qs_decel = self.rpm_to_counts_s(s.unsigned(o::QUICK_STOP_DECELERATION) as f64);
        match self.state {
            State::FaultReactionActive => {
                // The fault reaction option (CiA 402): 1 the profile deceleration, 2 the
                // quick stop deceleration (an EPOS2's default), else (0) power off at
                // once. ASSUMPTION: an EPOS2 brakes along these ramps from the measured
                // speed and then switches its power stage off (maxon's text not at hand).
                let ramp = match s.signed(o::FAULT_REACTION_OPTION) {
                    1 => Some(decel),
                    2 => Some(qs_decel),
                    _ => None,
                };
                if let Some(ramp) = ramp
                    && !self.brake(ramp)
                {
                    return self.publish(s, mode);
                }
                self.state = State::Fault;
                self.moving = false;
                self.target = self.demand;
            }
            State::QuickStopActive => {
                if !self.brake(qs_decel) {
                    return self.publish(s, mode);
                }
                self.moving = false;
                self.target = self.demand;
                // An EPOS2 has no quick stop option code (0x605A): once stopped with the
                // quick stop deceleration it goes to switch on disabled (power off),
                // which CiA 402 calls option 2.
                self.state = State::SwitchOnDisabled;
            }
            State::OperationEnabled => match mode {
                MODE_PROFILE_POSITION if self.moving => {
                    let halt = self.last_controlword & cw::HALT != 0;
                    let goal = if halt {
                        self.demand + self.demand_velocity.abs() * self.demand_velocity / (2.0 * decel)
                    } else {
                        self.target
                    };
                    if self.profile_step(goal, v_max, accel, decel) && !halt {
                        self.moving = false;
                    }
                }
                MODE_POSITION => {
                    self.demand = s.signed(POSITION_SETTING) as f64;
                    self.demand_velocity = 0.0;
                    self.demand_acceleration = 0.0;
                    self.target = self.demand;
                }
                MODE_PROFILE_VELOCITY => {
                    let halt = self.last_controlword & cw::HALT != 0;
                    let target = if halt { 0.0 } else { self.rpm_to_counts_s(s.signed(TARGET_VELOCITY) as f64) };
                    self.velocity_ramp(target, accel, decel);
                }
                MODE_VELOCITY => {
                    self.demand_velocity = self.rpm_to_counts_s(s.signed(VELOCITY_SETTING) as f64);
                    self.demand_acceleration = 0.0;
                }
                _ => {}
            },
            _ => {}
        }
        self.publish(s, mode);
    }

    /// Supervision (following error, target reached) and the process values written back.
    fn publish(&mut self, s: &mut Store, mode: i8) {
        let actual = self.actual_counts();
        let error = self.demand - actual;
        let tracking = self.state == State::OperationEnabled && matches!(mode, MODE_PROFILE_POSITION | MODE_POSITION);
        if !is_position_mode(mode) {
            // Velocity and current modes have no position demand: it follows the motor.
            self.demand = actual;
        }
        if tracking && error.abs() > s.unsigned(o::MAX_FOLLOWING_ERROR) as f64 {
            self.following_error = true;
            let fe = (error.round() as i32).to_le_bytes();
            self.raise(codes::FOLLOWING_ERROR, [fe[0], fe[1], fe[2], fe[3], 0]);
        }
        // Target reached: the profile is done and the position has stayed within the window
        // for the window time. With the window off (0xFFFFFFFF, maxon's default) it is the
        // profile's end alone.
        let window = s.unsigned(o::POSITION_WINDOW);
        let inside = !self.moving && (window == u64::from(u32::MAX) || (self.target - actual).abs() <= window as f64);
        if inside {
            self.in_window_ms = self.in_window_ms.saturating_add(1);
        } else {
            self.in_window_ms = 0;
        }
        let reached = inside && self.in_window_ms >= s.unsigned(o::POSITION_WINDOW_TIME) as u32;
        let a = &self.axis.physics.motion;
        s.set(POSITION_ACTUAL, Value::Signed(actual.round() as i64));
        s.set(DEMAND, Value::Signed(self.demand.round() as i64));
        s.set(FOLLOWING_ERROR, Value::Signed(error.round().clamp(-32768.0, 32767.0) as i64));
        s.set(VELOCITY_ACTUAL, Value::Signed((a.speed_rad_s * 60.0 / TAU).round() as i64));
        s.set(CURRENT_ACTUAL, Value::Signed((a.current_a * 1000.0).round().clamp(-32768.0, 32767.0) as i64));
        s.set(STATUSWORD, Value::Unsigned(u64::from(self.statusword(mode, reached))));
    }

    fn statusword(&self, mode: i8, reached: bool) -> u16 {
        // ASSUMPTION: the current offset is measured at power-on, before the first SDO is
        // served (maxon: bit 8 "offset current measured"; 0x0140 in switch on disabled).
        let mut word = self.state.statusword_bits() | sw::OFFSET_CURRENT_MEASURED;
        if self.remote {
            word |= sw::REMOTE;
        }
        if self.referenced {
            word |= sw::HOME_REFERENCED;
        }
        if matches!(
            self.state,
            State::ReadyToSwitchOn | State::SwitchedOn | State::OperationEnabled | State::QuickStopActive
        ) {
            word |= sw::VOLTAGE_ENABLED;
        }
        if reached {
            word |= sw::TARGET_REACHED;
        }
        match mode {
            MODE_HOMING => {
                if self.homing == Homing::Attained {
                    word |= sw::HOMING_ATTAINED;
                }
                if self.homing == Homing::Error {
                    word |= sw::HOMING_ERROR;
                }
            }
            _ => {
                if self.set_point_ack {
                    word |= sw::SET_POINT_ACKNOWLEDGE;
                }
                if self.following_error {
                    word |= sw::FOLLOWING_ERROR;
                }
            }
        }
        word
    }

    /// The position demand (the profile's output), in counts of the position actual value.
    pub fn demand_counts(&self) -> f64 {
        self.demand
    }

    /// The profile's velocity demand, in motor rad/s.
    pub fn demand_velocity_rad_s(&self) -> f64 {
        self.demand_velocity * self.rad_per_count()
    }

    /// One motion period of the regulation under the present setpoint (after `cycle`).
    pub fn run_motion_period(&mut self, s: &Store) {
        let setpoint = self.setpoint(s);
        self.axis.run_motion_period(setpoint);
    }

    /// What the regulation follows until the next cycle, by power state and mode.
    pub fn setpoint(&self, s: &Store) -> Setpoint {
        if !self.state.power_on() {
            return Setpoint::Off;
        }
        let r = self.rad_per_count();
        let mode = s.signed(MODE) as i8;
        let braking = matches!(self.state, State::QuickStopActive | State::FaultReactionActive);
        if self.state == State::FaultReactionActive && mode == MODE_CURRENT {
            // A fault reaction in current mode brakes on the velocity regulator.
            return Setpoint::Velocity {
                demand_rad_s: self.demand_velocity * r,
                acceleration_rad_s2: self.demand_acceleration * r,
            };
        }
        if self.state == State::OperationEnabled || braking {
            if matches!(mode, MODE_PROFILE_VELOCITY | MODE_VELOCITY) {
                return Setpoint::Velocity {
                    demand_rad_s: self.demand_velocity * r,
                    acceleration_rad_s2: self.demand_acceleration * r,
                };
            }
            if mode == MODE_CURRENT && self.state == State::OperationEnabled {
                return Setpoint::Current { demand_a: s.signed(CURRENT_SETTING) as f64 / 1000.0 };
            }
        }
        Setpoint::Position {
            demand_rad: (self.encoder_zero as f64 + self.demand) * r,
            velocity_rad_s: self.demand_velocity * r,
            acceleration_rad_s2: self.demand_acceleration * r,
        }
    }
}

#[cfg(test)]
mod tests;
