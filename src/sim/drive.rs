//! The simulated EPOS2's CiA 402 device: power states, modes of operation (profile
//! position 1, homing 6, position mode -1), the motion profile, target reached,
//! following error, software position limits and quick stop, on top of the actuator.
//! It runs one application cycle per millisecond; the actuator steps in between.

use std::f64::consts::TAU;

use super::actuator::{Actuator, LoopGains, Reference};
use super::store::Store;
use crate::canopen::ObjectIndex;
use crate::cia402::{self, Command, State, controlword as cw, statusword as sw};
use crate::gains::{Factors, SiLoop};
use crate::od::Value;

/// The modes this drive implements.
pub const MODE_PROFILE_POSITION: i8 = 1;
pub const MODE_HOMING: i8 = 6;
pub const MODE_POSITION: i8 = -1;
pub const SUPPORTED_MODES: [i8; 3] = [MODE_PROFILE_POSITION, MODE_HOMING, MODE_POSITION];
/// Homing method 35: the current position is the home position.
pub const HOMING_ACTUAL_POSITION: i8 = 35;

pub const CYCLE_S: f64 = 0.001;

const fn at(index: u16, sub: u8) -> ObjectIndex {
    ObjectIndex::new(index, sub)
}

pub const CONTROLWORD: ObjectIndex = at(0x6040, 0);
pub const STATUSWORD: ObjectIndex = at(0x6041, 0);
pub const MODE: ObjectIndex = at(0x6060, 0);
pub const MODE_DISPLAY: ObjectIndex = at(0x6061, 0);
pub const DEMAND: ObjectIndex = at(0x6062, 0);
pub const POSITION_ACTUAL: ObjectIndex = at(0x6064, 0);
pub const VELOCITY_ACTUAL: ObjectIndex = at(0x606C, 0);
pub const CURRENT_ACTUAL: ObjectIndex = at(0x6078, 0);
pub const TARGET: ObjectIndex = at(0x607A, 0);
pub const POSITION_SETTING: ObjectIndex = at(0x2062, 0);
pub const ANALOG_INPUT_1: ObjectIndex = at(0x207C, 1);
pub const FOLLOWING_ERROR: ObjectIndex = at(0x20F4, 0);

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
    pub actuator: Actuator,
    pub state: State,
    factors: Factors,
    counts_per_rev: f64,
    last_controlword: u16,
    /// Position demand and its velocity, in counts and counts/s of the encoder.
    demand: f64,
    demand_velocity: f64,
    target: f64,
    moving: bool,
    set_point_ack: bool,
    homing: Homing,
    /// The motor angle at which the encoder count is 0 (set at boot and by homing).
    encoder_zero_rad: f64,
    in_window_ms: u32,
    following_error: bool,
    /// The fault that put the drive in fault, if any.
    pub fault: Option<u16>,
    pub raised: Vec<Raised>,
    /// Injected faults persist until a fault reset.
    cleared_on_reset: bool,
}

impl Drive {
    pub fn new(actuator: Actuator, factors: Factors, counts_per_rev: u32) -> Drive {
        let encoder_zero_rad = actuator.state.angle_rad;
        Drive {
            actuator,
            state: State::SwitchOnDisabled,
            factors,
            counts_per_rev: f64::from(counts_per_rev),
            last_controlword: 0,
            demand: 0.0,
            demand_velocity: 0.0,
            target: 0.0,
            moving: false,
            set_point_ack: false,
            homing: Homing::Idle,
            encoder_zero_rad,
            in_window_ms: 0,
            following_error: false,
            fault: None,
            raised: Vec::new(),
            cleared_on_reset: true,
        }
    }

    /// After a reboot: power off, the encoder restarts from 0 where the motor stands.
    pub fn reboot(&mut self) {
        let actuator = self.actuator.clone();
        *self = Drive::new(actuator, self.factors, self.counts_per_rev as u32);
        self.actuator.reset_controllers();
    }

    fn rad_per_count(&self) -> f64 {
        TAU / self.counts_per_rev
    }

    /// Position actual in counts.
    pub fn actual_counts(&self) -> f64 {
        (self.actuator.state.angle_rad - self.encoder_zero_rad) / self.rad_per_count()
    }

    fn rpm_to_counts_s(&self, rpm: f64) -> f64 {
        rpm * self.counts_per_rev / 60.0
    }

    /// Applies the regulator gains now in the dictionary, converted back to SI.
    fn load_gains(&mut self, s: &Store) {
        let f = &self.factors;
        let g = |i, sub| s.unsigned(at(i, sub)) as f64;
        self.actuator.gains = LoopGains {
            current: SiLoop { kp: g(0x60F6, 1) * f.current_p, ki: g(0x60F6, 2) * f.current_i, kd: 0.0 },
            speed: SiLoop { kp: g(0x60F9, 1) * f.speed_p, ki: g(0x60F9, 2) * f.speed_i, kd: 0.0 },
            position: SiLoop {
                kp: g(0x60FB, 1) * f.position_p,
                ki: g(0x60FB, 2) * f.position_i,
                kd: g(0x60FB, 3) * f.position_d,
            },
        };
    }

    pub fn raise(&mut self, code: u16, manufacturer: [u8; 5]) {
        if matches!(self.state, State::Fault | State::FaultReactionActive) {
            return;
        }
        self.fault = Some(code);
        self.state = State::FaultReactionActive;
        self.raised.push(Raised { code, manufacturer });
    }

    fn enter_operation(&mut self) {
        // Take over where the motor stands: no jump.
        self.demand = self.actual_counts();
        self.target = self.demand;
        self.demand_velocity = 0.0;
        self.moving = false;
        self.actuator.reset_controllers();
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
                let (min, max) = (s.signed(at(0x607D, 1)), s.signed(at(0x607D, 2)));
                if t < min as f64 || t > max as f64 {
                    self.raise(0xFF09, [0; 5]);
                    return;
                }
                self.target = t;
                self.moving = true;
                self.set_point_ack = true;
                self.in_window_ms = 0;
            }
            MODE_HOMING => {
                if s.signed(at(0x6098, 0)) as i8 == HOMING_ACTUAL_POSITION {
                    let offset = s.signed(at(0x607C, 0)) as f64;
                    self.encoder_zero_rad = self.actuator.state.angle_rad - offset * self.rad_per_count();
                    self.enter_operation();
                    self.homing = Homing::Attained;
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
            return true;
        }
        let desired = d.signum() * v_max.min((2.0 * decel * d.abs()).sqrt());
        let dv = desired - self.demand_velocity;
        let limit = if desired.abs() > self.demand_velocity.abs() && desired.signum() == self.demand_velocity.signum() {
            accel
        } else {
            decel
        };
        self.demand_velocity += dv.clamp(-limit * CYCLE_S, limit * CYCLE_S);
        let next = self.demand + self.demand_velocity * CYCLE_S;
        if (target - next).signum() != d.signum() {
            self.demand = target;
            self.demand_velocity = 0.0;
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
        self.demand += self.demand_velocity * CYCLE_S;
        self.demand_velocity == 0.0
    }

    /// One application cycle (1 ms): motion profile, supervision, then the process
    /// values and statusword written back to the dictionary.
    pub fn cycle(&mut self, s: &mut Store) {
        self.load_gains(s);
        let mode = s.signed(MODE) as i8;
        s.set(MODE_DISPLAY, Value::Signed(i64::from(mode)));
        let v_max = self.rpm_to_counts_s(s.unsigned(at(0x6081, 0)) as f64);
        let accel = self.rpm_to_counts_s(s.unsigned(at(0x6083, 0)) as f64);
        let decel = self.rpm_to_counts_s(s.unsigned(at(0x6084, 0)) as f64);
        let qs_decel = self.rpm_to_counts_s(s.unsigned(at(0x6085, 0)) as f64);
        match self.state {
            State::FaultReactionActive => {
                self.state = State::Fault;
                self.moving = false;
            }
            State::QuickStopActive => {
                if !self.brake(qs_decel) {
                    return self.publish(s, mode);
                }
                self.moving = false;
                self.target = self.demand;
                // 0x605A: 0-3 end in switch on disabled; 5-8 stay in quick stop active.
                if s.signed(at(0x605A, 0)) <= 3 {
                    self.state = State::SwitchOnDisabled;
                }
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
                    self.target = self.demand;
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
        if tracking && error.abs() > s.unsigned(at(0x6065, 0)) as f64 {
            self.following_error = true;
            let fe = (error.round() as i32).to_le_bytes();
            self.raise(0x8611, [fe[0], fe[1], fe[2], fe[3], 0]);
        }
        let window = s.unsigned(at(0x6067, 0)) as f64;
        if !self.moving && (self.target - actual).abs() <= window {
            self.in_window_ms = self.in_window_ms.saturating_add(1);
        } else {
            self.in_window_ms = 0;
        }
        let reached = self.in_window_ms >= s.unsigned(at(0x6068, 0)) as u32;
        let a = &self.actuator.state;
        s.set(POSITION_ACTUAL, Value::Signed(actual.round() as i64));
        s.set(DEMAND, Value::Signed(self.demand.round() as i64));
        s.set(FOLLOWING_ERROR, Value::Signed(error.round().clamp(-32768.0, 32767.0) as i64));
        s.set(VELOCITY_ACTUAL, Value::Signed((a.speed_rad_s * 60.0 / TAU).round() as i64));
        s.set(CURRENT_ACTUAL, Value::Signed((a.current_a * 1000.0).round().clamp(-32768.0, 32767.0) as i64));
        s.set(STATUSWORD, Value::Unsigned(u64::from(self.statusword(mode, reached))));
    }

    fn statusword(&self, mode: i8, reached: bool) -> u16 {
        let mut word = self.state.statusword_bits() | sw::REMOTE;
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
                    word |= sw::BIT12;
                }
                if self.homing == Homing::Error {
                    word |= sw::BIT13;
                }
            }
            _ => {
                if self.set_point_ack {
                    word |= sw::BIT12;
                }
                if self.following_error {
                    word |= sw::BIT13;
                }
            }
        }
        word
    }

    /// The reference the cascade follows until the next cycle.
    pub fn reference(&self) -> Reference {
        if self.state.power_on() {
            Reference::Position(self.encoder_zero_rad + self.demand * self.rad_per_count())
        } else {
            Reference::Off
        }
    }
}
