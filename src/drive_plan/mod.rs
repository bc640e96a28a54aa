//! What commissioning writes to one drive, computed from the configuration and checked
//! against the object dictionary before anything is sent: motor data, sensor, converted
//! gains, limits, profile, heartbeat, mode, and the PDO mapping the daemon needs.

pub mod host_loop;

use crate::canopen::pdo::{Direction, PdoConfig, PdoError, PdoMap, Transmission};
use crate::canopen::{NodeId, ObjectIndex};
use crate::config::{Config, DigitalInput, DriveConfig, Strategy, input_masks};
use crate::gains::{GainError, OutOfRange, gain_table, table::checked_values};
use crate::od::{LimitError, ObjectDictionary, Value};

/// One value to write, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    pub object: ObjectIndex,
    pub value: Value,
    pub what: &'static str,
}

/// Everything commissioning does to one drive.
#[derive(Debug, Clone, PartialEq)]
pub struct DrivePlan {
    pub node: NodeId,
    pub name: String,
    pub params: Vec<Param>,
    /// Feedback TPDO1 (statusword, position actual, LVDT input) and setpoint RPDO1
    /// (controlword, target position), both synchronous.
    pub pdos: Vec<PdoConfig>,
    /// The other PDOs, switched off (their COB-ID marked invalid).
    pub disabled: Vec<(ObjectIndex, u32)>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error(transparent)]
    Gains(#[from] GainError),
    #[error("{0}")]
    OutOfRange(OutOfRange),
    #[error("drive {drive}: {error}")]
    Limit { drive: String, error: LimitError },
    #[error("drive {drive}: {object} is not in the object dictionary, but commissioning must write it ({what})")]
    Missing { drive: String, object: ObjectIndex, what: &'static str },
    #[error("drive {drive}: PDO mapping: {error}")]
    Pdo { drive: String, error: PdoError },
}

use crate::od::objects::{self as o, CONTROLWORD, POSITION_ACTUAL, STATUSWORD, TARGET_POSITION};
/// The LVDT is wired to the drive's analog input 1.
pub const LVDT_INPUT: ObjectIndex = o::ANALOG_INPUT_1;

/// EC motor, block commutated (Hall sensors, two-phase conduction as in the paper).
const MOTOR_TYPE_EC_BLOCK: u64 = 11;
/// 0x605E = 2, an EPOS2's default, written so that a drive changed by someone else stops
/// the same way: on a fault the skin is braked, not let go against its load.
const FAULT_REACTION_QUICK_STOP_RAMP: i64 = 2;

/// The 0x1016 entry that makes a drive watch the daemon's heartbeat: node id in bits
/// 16-23, the time after which it is lost (period x loss factor) in bits 0-15; 0 = off.
pub fn master_heartbeat_consumer(config: &Config) -> u32 {
    match config.network.master_heartbeat {
        None => 0,
        Some(p) => {
            let ms = (p.as_millis() as u32 * config.network.heartbeat_loss_factor).min(0xFFFF);
            (u32::from(config.network.master_node_id.get()) << 16) | ms
        }
    }
}

/// The feedback TPDO's mapping.
pub fn feedback_map(od: &ObjectDictionary) -> Result<PdoMap, PdoError> {
    PdoMap::from_od(od, &[STATUSWORD, POSITION_ACTUAL, LVDT_INPUT])
}

/// The setpoint RPDO's mapping: the controlword and, by strategy, the target position
/// (profile position) or the velocity setting value (velocity mode, the host's loop).
pub fn setpoint_map(od: &ObjectDictionary, strategy: Strategy) -> Result<PdoMap, PdoError> {
    PdoMap::from_od(od, &[CONTROLWORD, setpoint_object(strategy)])
}

/// The object the setpoint RPDO carries after the controlword.
pub fn setpoint_object(strategy: Strategy) -> ObjectIndex {
    match strategy {
        Strategy::DrivePosition => TARGET_POSITION,
        Strategy::HostCascade => o::VELOCITY_SETTING,
    }
}

/// Whether a drive holding `got` at `at` holds what the plan has there: numerically
/// equal (an Unsigned8 read back equals the Integer it was planned as), and for a PDO's
/// COB-ID (sub-index 1 of 0x1400..=0x1403, 0x1800..=0x1803) equal in the bits the plan
/// is about (`pdo::same_cob_id`: a drive may keep bit 30).
pub fn holds(at: ObjectIndex, got: &Value, planned: &Value) -> bool {
    let pdo_comm = |base: u16| (base..base + 4).contains(&at.index);
    if at.sub == o::PDO_COB_ID
        && (pdo_comm(o::RPDO_COMMUNICATION) || pdo_comm(o::TPDO_COMMUNICATION))
        && let (Some(g), Some(p)) = (got.as_i128(), planned.as_i128())
        && let (Ok(g), Ok(p)) = (u64::try_from(g), u64::try_from(p))
    {
        return crate::canopen::pdo::same_cob_id(g, p);
    }
    got == planned || got.numeric_cmp(planned) == Some(std::cmp::Ordering::Equal)
}

/// The mode of operation a strategy runs the drives in: profile position (1), or velocity
/// mode (-2) for the host's loop. Velocity mode and not profile velocity: its setting
/// value goes to the speed PI at once, with no profile generator between the host's P
/// output and the drive's speed loop, which is the paper's Fig. 7.
pub fn mode_of(strategy: Strategy) -> i8 {
    match strategy {
        Strategy::DrivePosition => 1,
        Strategy::HostCascade => -2,
    }
}

/// A drive's feedback TPDO1: statusword, position actual, LVDT input; sent at every SYNC.
pub fn feedback_pdo(od: &ObjectDictionary, node: NodeId) -> Result<PdoConfig, PdoError> {
    Ok(PdoConfig {
        direction: Direction::Tpdo,
        number: 1,
        cob_id: PdoConfig::default_cob_id(Direction::Tpdo, 1, node),
        transmission: Transmission::every_sync(1).expect("1 is in 1..=240"),
        inhibit_100us: None,
        map: feedback_map(od)?,
    })
}

/// A drive's setpoint RPDO1: controlword and target (position or velocity), applied at
/// the next SYNC. Commissioning configures it; the supervisor frames its setpoints with it.
pub fn setpoint_pdo(od: &ObjectDictionary, node: NodeId, strategy: Strategy) -> Result<PdoConfig, PdoError> {
    Ok(PdoConfig {
        direction: Direction::Rpdo,
        number: 1,
        cob_id: PdoConfig::default_cob_id(Direction::Rpdo, 1, node),
        transmission: Transmission::every_sync(1).expect("1 is in 1..=240"),
        inhibit_100us: None,
        map: setpoint_map(od, strategy)?,
    })
}

/// Everything a drive gets but its gains, in the order it is written: motor and sensor
/// data first (they need the power stage off), then limits, profile, mode, heartbeats.
/// Returns the part before the gains and the part after.
pub fn drive_params(config: &Config, drive: &DriveConfig) -> (Vec<Param>, Vec<Param>) {
    let m = &config.motor;
    let p = &config.profile;
    let cpm = config.mechanism.counts_per_mm();
    let u = |v: u64| Value::Unsigned(v);
    let prm = |object, value, what| Param { object, value, what };
    let params = vec![
        prm(o::MOTOR_TYPE, u(MOTOR_TYPE_EC_BLOCK), "motor type"),
        prm(o::CONTINUOUS_CURRENT_LIMIT, u(m.continuous_current_ma.into()), "continuous current limit, mA"),
        prm(o::OUTPUT_CURRENT_LIMIT, u(m.max_current_ma.into()), "output current limit, mA"),
        prm(o::POLE_PAIRS, u(m.pole_pairs.into()), "pole pairs"),
        prm(o::MAX_MOTOR_SPEED, u(m.max_speed_rpm.into()), "max speed, rpm"),
        prm(
            o::THERMAL_TIME_CONSTANT,
            u((m.thermal_time_constant_s * 10.0).round() as u64),
            "thermal time constant, 0.1 s",
        ),
        prm(
            o::ENCODER_PULSES,
            u(u64::from(config.mechanism.encoder_counts_per_rev / 4)),
            "encoder pulses per revolution",
        ),
        prm(o::POSITION_SENSOR_TYPE, u(config.mechanism.sensors.position_sensor.code().into()), "position sensor type"),
        prm(
            o::POSITION_SENSOR_POLARITY,
            u(config.mechanism.sensors.polarity_bits().into()),
            "position sensor polarity (bit 0 encoder, bit 1 Hall sensors inverted)",
        ),
    ];
    let mut after = vec![
        prm(
            o::SOFTWARE_LIMIT_MIN,
            Value::Signed((drive.travel_min_mm * cpm).round() as i64),
            "software position limit, min",
        ),
        prm(
            o::SOFTWARE_LIMIT_MAX,
            Value::Signed((drive.travel_max_mm * cpm).round() as i64),
            "software position limit, max",
        ),
        prm(o::MAX_FOLLOWING_ERROR, u(p.max_following_error_counts.into()), "max following error, counts"),
        prm(o::POSITION_WINDOW, u(p.position_window_counts.into()), "position window, counts"),
        prm(o::POSITION_WINDOW_TIME, u(p.position_window_time_ms.into()), "position window time, ms"),
        prm(o::HOME_POSITION, Value::Signed(0), "home position (homing method 35 sets it)"),
        prm(o::HOME_OFFSET, Value::Signed(0), "home offset (no move after a homing)"),
        prm(
            o::ABORT_CONNECTION_OPTION,
            Value::Signed(config.supervision.drive_on_master_lost.code()),
            "abort connection option (the drive's reaction to a lost master heartbeat)",
        ),
        prm(
            o::FAULT_REACTION_OPTION,
            Value::Signed(FAULT_REACTION_QUICK_STOP_RAMP),
            "fault reaction: brake on the quick stop ramp, then power off",
        ),
        prm(o::PROFILE_VELOCITY, u(p.velocity_rpm.into()), "profile velocity, rpm"),
        prm(o::PROFILE_ACCELERATION, u(p.acceleration_rpm_s.into()), "profile acceleration, rpm/s"),
        prm(o::PROFILE_DECELERATION, u(p.deceleration_rpm_s.into()), "profile deceleration, rpm/s"),
        prm(o::QUICK_STOP_DECELERATION, u(p.quick_stop_deceleration_rpm_s.into()), "quick stop deceleration, rpm/s"),
        prm(o::MOTION_PROFILE_TYPE, Value::Signed(0), "motion profile: trapezoidal"),
        prm(
            o::MODES_OF_OPERATION,
            Value::Signed(mode_of(config.control.strategy).into()),
            match config.control.strategy {
                Strategy::DrivePosition => "mode: profile position",
                Strategy::HostCascade => "mode: velocity (the host closes the position loop)",
            },
        ),
        prm(o::PRODUCER_HEARTBEAT, u(config.network.heartbeat_period.as_millis() as u64), "producer heartbeat, ms"),
        prm(
            o::CONSUMER_HEARTBEAT_1,
            u(master_heartbeat_consumer(config).into()),
            "consumer heartbeat of the master (node << 16 | ms)",
        ),
    ];
    after.extend(input_params(&config.digital_inputs));
    (params, after)
}

/// The digital inputs: each configured input routed to its function (0x2070:n), then
/// 0x2071's masks enabling and executing those functions only. Inputs not configured are
/// left as routed: with their functions neither enabled nor executed they do nothing.
pub fn input_params(inputs: &[DigitalInput]) -> Vec<Param> {
    let mut out: Vec<Param> = inputs
        .iter()
        .map(|i| Param {
            object: ObjectIndex::new(o::DIGITAL_INPUT_CONFIGURATION, i.pin),
            value: Value::Unsigned(i.function.bit().into()),
            what: "digital input function (its 0x2071 bit)",
        })
        .collect();
    let m = input_masks(inputs);
    let u = |v: u16| Value::Unsigned(v.into());
    out.push(Param { object: o::DIGITAL_INPUT_MASK, value: u(m.enabled), what: "digital input functions enabled" });
    out.push(Param {
        object: o::DIGITAL_INPUT_POLARITY,
        value: u(m.active_low),
        what: "digital input functions active low",
    });
    out.push(Param {
        object: o::DIGITAL_INPUT_EXECUTION_MASK,
        value: u(m.executed),
        what: "digital input functions executed",
    });
    out
}

pub fn plan(config: &Config, od: &ObjectDictionary, drive: &DriveConfig) -> Result<DrivePlan, PlanError> {
    let rows = gain_table(&config.gains.resolve(&config.motor), &config.factors, od)?;
    let gains = checked_values(&rows).map_err(PlanError::OutOfRange)?;
    let (mut params, after) = drive_params(config, drive);
    // `checked_values` follows the gain map, so the names line up.
    for ((object, value), g) in gains.into_iter().zip(crate::gains::table::GAIN_OBJECTS) {
        debug_assert_eq!(object, g.object);
        params.push(Param { object, value, what: g.what });
    }
    if config.control.strategy == Strategy::HostCascade {
        // The drives' speed PI is the paper's inner loop here: no feedforward a drive may
        // hold from an earlier tuning may add to it.
        for (object, what) in [
            (o::SPEED_VELOCITY_FF, "speed regulator velocity feedforward (off)"),
            (o::SPEED_ACCELERATION_FF, "speed regulator acceleration feedforward (off)"),
        ] {
            params.push(Param { object, value: Value::Unsigned(0), what });
        }
    }
    params.extend(after);
    for prm in &params {
        let entry = od.entry(prm.object).ok_or_else(|| PlanError::Missing {
            drive: drive.name.clone(),
            object: prm.object,
            what: prm.what,
        })?;
        entry
            .check(&prm.value, Some(drive.node_id.get()))
            .map_err(|error| PlanError::Limit { drive: drive.name.clone(), error })?;
    }
    let pdo_err = |error| PlanError::Pdo { drive: drive.name.clone(), error };
    let node = drive.node_id;
    let pdos = vec![
        feedback_pdo(od, node).map_err(pdo_err)?,
        setpoint_pdo(od, node, config.control.strategy).map_err(pdo_err)?,
    ];
    let mut disabled = Vec::new();
    for n in 2..=4u8 {
        for dir in [Direction::Tpdo, Direction::Rpdo] {
            let base = if dir == Direction::Tpdo { o::TPDO_COMMUNICATION } else { o::RPDO_COMMUNICATION };
            let cob = PdoConfig::default_cob_id(dir, n, node).raw();
            disabled.push((ObjectIndex::new(base + u16::from(n) - 1, o::PDO_COB_ID), 0x8000_0000 | u32::from(cob)));
        }
    }
    Ok(DrivePlan { node, name: drive.name.clone(), params, pdos, disabled })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wing_plan_has_the_converted_gains_and_fits_the_eds() {
        let c = crate::config::builtin();
        let od = crate::od::epos2();
        let p = plan(&c, &od, &c.drives[1]).unwrap();
        let get = |i, s| p.params.iter().find(|x| x.object == ObjectIndex::new(i, s)).map(|x| x.value.clone());
        // INTEGER16 on the EPOS2: the values take the object's type.
        assert_eq!(get(0x60F6, 1), Some(Value::Signed(359)));
        assert_eq!(get(0x60F9, 1), Some(Value::Signed(1458)));
        assert_eq!(get(0x60FB, 4), Some(Value::Unsigned(125)), "velocity feedforward, UNSIGNED16");
        assert_eq!(get(0x607D, 2), Some(Value::Signed(12288)), "+3 mm at 4096 counts/mm");
        assert_eq!(get(0x1017, 0), Some(Value::Unsigned(100)));
        assert_eq!(p.pdos[0].cob_id.raw(), 0x182);
        assert_eq!(p.pdos[1].cob_id.raw(), 0x202);
        assert_eq!(p.disabled.len(), 6);
    }

    /// What decides how the actuator moves and stops is written, not left as the drive has
    /// it: sensor and polarity, fault reaction, and the inputs (none enabled by default).
    #[test]
    fn the_plan_writes_the_sensor_the_inputs_and_the_reactions() {
        let od = crate::od::epos2();
        let get =
            |p: &DrivePlan, i, s| p.params.iter().find(|x| x.object == ObjectIndex::new(i, s)).map(|x| x.value.clone());
        let mut c = crate::config::builtin();
        let p = plan(&c, &od, &c.drives[0]).unwrap();
        assert_eq!(get(&p, 0x2210, 2), Some(Value::Unsigned(1)), "encoder with index");
        assert_eq!(get(&p, 0x2210, 4), Some(Value::Unsigned(0)), "normal polarity");
        assert_eq!(get(&p, 0x605E, 0), Some(Value::Signed(2)));
        assert_eq!(get(&p, 0x6007, 0), Some(Value::Signed(1)));
        for sub in [2, 3, 4] {
            assert_eq!(get(&p, 0x2071, sub), Some(Value::Unsigned(0)), "0x2071:{sub}: no input function");
        }
        assert!((1..=10).all(|pin| get(&p, 0x2070, pin).is_none()), "no input routed");
        assert_eq!(get(&p, 0x60F9, 4), None, "the speed feedforward is host_cascade's only");
        c.mechanism.sensors.encoder = crate::config::Polarity::Inverted;
        c.digital_inputs = vec![crate::config::DigitalInput {
            pin: 6,
            function: crate::config::InputFunction::NegativeLimitSwitch,
            active_low: true,
        }];
        c.control.strategy = Strategy::HostCascade;
        let p = plan(&c, &od, &c.drives[0]).unwrap();
        assert_eq!(get(&p, 0x2210, 4), Some(Value::Unsigned(1)));
        assert_eq!(get(&p, 0x2070, 6), Some(Value::Unsigned(0)), "input 6 feeds bit 0");
        assert_eq!(get(&p, 0x2071, 2), Some(Value::Unsigned(1)));
        assert_eq!(get(&p, 0x2071, 3), Some(Value::Unsigned(1)));
        assert_eq!(get(&p, 0x2071, 4), Some(Value::Unsigned(1)));
        assert_eq!(get(&p, 0x60F9, 4), Some(Value::Unsigned(0)));
        assert_eq!(get(&p, 0x60F9, 5), Some(Value::Unsigned(0)));
    }

    #[test]
    fn paper_gains_cannot_be_planned() {
        let c =
            crate::config::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/paper-gains.toml")))
                .unwrap();
        let e = plan(&c, &crate::od::epos2(), &c.drives[0]).unwrap_err();
        assert!(e.to_string().contains("65355"), "{e}");
    }
}
