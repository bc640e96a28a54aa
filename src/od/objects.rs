//! One vocabulary: every object the master, the daemon or the simulated EPOS2 touches,
//! by name (CiA 301 communication objects, CiA 402 drive objects, maxon's EPOS2 objects).
//! Code says `objects::CONTROLWORD`, never `ObjectIndex::new(0x6040, 0)`.

use crate::wire::ObjectIndex;

const fn at(index: u16, sub: u8) -> ObjectIndex {
    ObjectIndex::new(index, sub)
}

// CiA 301: communication.
pub const DEVICE_TYPE: ObjectIndex = at(0x1000, 0);
pub const ERROR_REGISTER: ObjectIndex = at(0x1001, 0);
/// Pre-defined error field: sub 0 is the count, 1.. the newest first.
pub const ERROR_HISTORY: u16 = 0x1003;
pub const DEVICE_NAME: ObjectIndex = at(0x1008, 0);
/// Store parameters ("save" = 0x65766173).
pub const STORE_ALL: ObjectIndex = at(0x1010, 1);
/// Restore default parameters ("load" = 0x64616F6C).
pub const RESTORE_ALL: ObjectIndex = at(0x1011, 1);
pub const SAVE: u64 = 0x6576_6173;
pub const LOAD: u64 = 0x6461_6F6C;
/// Consumer heartbeat time 1: watched node << 16 | time in ms.
pub const CONSUMER_HEARTBEAT_1: ObjectIndex = at(0x1016, 1);
pub const PRODUCER_HEARTBEAT: ObjectIndex = at(0x1017, 0);
pub const VENDOR_ID: ObjectIndex = at(0x1018, 1);
pub const PRODUCT_CODE: ObjectIndex = at(0x1018, 2);
/// RPDO n (1..=4) communication parameters are 0x1400 + n - 1; mapping 0x1600 + n - 1.
pub const RPDO_COMMUNICATION: u16 = 0x1400;
pub const RPDO_MAPPING: u16 = 0x1600;
/// TPDO n (1..=4) communication parameters are 0x1800 + n - 1; mapping 0x1A00 + n - 1.
pub const TPDO_COMMUNICATION: u16 = 0x1800;
pub const TPDO_MAPPING: u16 = 0x1A00;
/// Sub-indices of a PDO communication parameter.
pub const PDO_COB_ID: u8 = 1;
pub const PDO_TRANSMISSION: u8 = 2;
pub const PDO_INHIBIT: u8 = 3;

// CiA 402: the drive.
pub const CONTROLWORD: ObjectIndex = at(0x6040, 0);
/// Abort connection option code (CiA 402): what the drive does when it loses its master
/// (the consumer heartbeat 0x1016 times out): 0 nothing, 1 fault, 2 disable voltage, 3
/// quick stop. INTEGER16 rw as in maxon's EPOS2 EDS, which gives no default and no range:
/// ASSUMPTION default 1 and range 0..3 (CiA 402's) in `od/epos2.eds`.
pub const ABORT_CONNECTION_OPTION: ObjectIndex = at(0x6007, 0);
/// Home offset: what a homing moves after it found its reference. Method 35 finds none;
/// morphd writes 0 so that it cannot move whatever an EPOS2 does with it.
pub const HOME_OFFSET: ObjectIndex = at(0x607C, 0);
/// Supported drive modes (bits: 0 profile position, 2 profile velocity, 5 homing, 6
/// interpolated position; 16-20 maxon's position, velocity, current, master encoder and
/// step/direction modes). ASSUMPTION: `od/epos2.eds` has 0x001F0065 from that list;
/// maxon's EDS has the object (UNSIGNED32 ro) without a value.
pub const SUPPORTED_DRIVE_MODES: ObjectIndex = at(0x6502, 0);
pub const STATUSWORD: ObjectIndex = at(0x6041, 0);
/// Fault reaction option code (CiA 402): how a drive stops when it faults; an EPOS2's
/// default is 2 (slow down on the quick stop ramp), INTEGER16 rw in maxon's EDS.
pub const FAULT_REACTION_OPTION: ObjectIndex = at(0x605E, 0);
pub const MODES_OF_OPERATION: ObjectIndex = at(0x6060, 0);
pub const MODES_OF_OPERATION_DISPLAY: ObjectIndex = at(0x6061, 0);
pub const POSITION_DEMAND: ObjectIndex = at(0x6062, 0);
pub const POSITION_ACTUAL: ObjectIndex = at(0x6064, 0);
pub const MAX_FOLLOWING_ERROR: ObjectIndex = at(0x6065, 0);
pub const POSITION_WINDOW: ObjectIndex = at(0x6067, 0);
pub const POSITION_WINDOW_TIME: ObjectIndex = at(0x6068, 0);
pub const VELOCITY_ACTUAL: ObjectIndex = at(0x606C, 0);
pub const CURRENT_ACTUAL: ObjectIndex = at(0x6078, 0);
pub const TARGET_POSITION: ObjectIndex = at(0x607A, 0);
pub const SOFTWARE_LIMIT_MIN: ObjectIndex = at(0x607D, 1);
pub const SOFTWARE_LIMIT_MAX: ObjectIndex = at(0x607D, 2);
pub const PROFILE_VELOCITY: ObjectIndex = at(0x6081, 0);
pub const PROFILE_ACCELERATION: ObjectIndex = at(0x6083, 0);
pub const PROFILE_DECELERATION: ObjectIndex = at(0x6084, 0);
pub const QUICK_STOP_DECELERATION: ObjectIndex = at(0x6085, 0);
pub const MOTION_PROFILE_TYPE: ObjectIndex = at(0x6086, 0);
pub const HOMING_METHOD: ObjectIndex = at(0x6098, 0);
pub const TARGET_VELOCITY: ObjectIndex = at(0x60FF, 0);
pub const MOTOR_TYPE: ObjectIndex = at(0x6402, 0);
/// Motor data 0x6410: continuous current limit (mA), output current limit (mA), pole
/// pairs, maximal speed (rpm), thermal time constant (0.1 s).
pub const CONTINUOUS_CURRENT_LIMIT: ObjectIndex = at(0x6410, 1);
pub const OUTPUT_CURRENT_LIMIT: ObjectIndex = at(0x6410, 2);
pub const POLE_PAIRS: ObjectIndex = at(0x6410, 3);
pub const MAX_MOTOR_SPEED: ObjectIndex = at(0x6410, 4);
pub const THERMAL_TIME_CONSTANT: ObjectIndex = at(0x6410, 5);
pub const MOTOR_DATA: u16 = 0x6410;
/// The regulator gain objects: current 0x60F6, speed 0x60F9, position 0x60FB (their
/// sub-indices and units are the gain map, `gains::table::GAIN_OBJECTS`).
pub const CURRENT_GAINS: u16 = 0x60F6;
pub const SPEED_GAINS: u16 = 0x60F9;
pub const POSITION_GAINS: u16 = 0x60FB;
/// The speed regulator's velocity and acceleration feedforward (UNSIGNED16): used in the
/// velocity modes only, so by `host_cascade`, which writes them 0 (the paper's speed PI
/// has none).
pub const SPEED_VELOCITY_FF: ObjectIndex = at(SPEED_GAINS, 4);
pub const SPEED_ACCELERATION_FF: ObjectIndex = at(SPEED_GAINS, 5);

// maxon EPOS2 (manufacturer area).
pub const CURRENT_SETTING: ObjectIndex = at(0x2030, 0);
pub const POSITION_SETTING: ObjectIndex = at(0x2062, 0);
pub const VELOCITY_SETTING: ObjectIndex = at(0x206B, 0);
pub const ANALOG_INPUT_1: ObjectIndex = at(0x207C, 1);
pub const HOME_POSITION: ObjectIndex = at(0x2081, 0);
pub const FOLLOWING_ERROR_ACTUAL: ObjectIndex = at(0x20F4, 0);
pub const ENCODER_PULSES: ObjectIndex = at(0x2210, 1);
pub const POSITION_SENSOR_TYPE: ObjectIndex = at(0x2210, 2);
/// Bit 0 inverts the encoder's counting direction, bit 1 the Hall sensors' (ASSUMPTION:
/// the bit meanings are from maxon's firmware documentation as cited publicly; the
/// object, UNSIGNED16 rw default 0, is in maxon's EDS).
pub const POSITION_SENSOR_POLARITY: ObjectIndex = at(0x2210, 4);
pub const SENSOR_CONFIGURATION: u16 = 0x2210;
/// Software and hardware version (0x2003:01/02), read by `morphd scan`.
pub const VERSION: u16 = 0x2003;
/// 0x2070:n (n = 1..=10): the functionality digital input n feeds (its bit number in
/// 0x2071).
pub const DIGITAL_INPUT_CONFIGURATION: u16 = 0x2070;
pub const DIGITAL_INPUT_PINS: u8 = 10;
/// 0x2071:02 which functionalities are enabled, :03 which are active low, :04 which are
/// executed (a limit switch faults the drive, quick stop stops it) rather than only shown.
pub const DIGITAL_INPUT_STATE: ObjectIndex = at(0x2071, 1);
pub const DIGITAL_INPUT_MASK: ObjectIndex = at(0x2071, 2);
pub const DIGITAL_INPUT_POLARITY: ObjectIndex = at(0x2071, 3);
pub const DIGITAL_INPUT_EXECUTION_MASK: ObjectIndex = at(0x2071, 4);

#[cfg(test)]
mod tests {
    use super::*;

    /// Every named object is in the shipped dictionary (a typo would name nothing).
    #[test]
    fn every_name_is_in_the_shipped_epos2_dictionary() {
        let od = crate::od::epos2();
        let named = [
            DEVICE_TYPE,
            ERROR_REGISTER,
            DEVICE_NAME,
            STORE_ALL,
            RESTORE_ALL,
            CONSUMER_HEARTBEAT_1,
            PRODUCER_HEARTBEAT,
            VENDOR_ID,
            PRODUCT_CODE,
            CONTROLWORD,
            STATUSWORD,
            MODES_OF_OPERATION,
            MODES_OF_OPERATION_DISPLAY,
            POSITION_DEMAND,
            POSITION_ACTUAL,
            MAX_FOLLOWING_ERROR,
            POSITION_WINDOW,
            POSITION_WINDOW_TIME,
            VELOCITY_ACTUAL,
            CURRENT_ACTUAL,
            TARGET_POSITION,
            SOFTWARE_LIMIT_MIN,
            SOFTWARE_LIMIT_MAX,
            PROFILE_VELOCITY,
            PROFILE_ACCELERATION,
            PROFILE_DECELERATION,
            QUICK_STOP_DECELERATION,
            MOTION_PROFILE_TYPE,
            HOMING_METHOD,
            TARGET_VELOCITY,
            MOTOR_TYPE,
            CONTINUOUS_CURRENT_LIMIT,
            OUTPUT_CURRENT_LIMIT,
            POLE_PAIRS,
            MAX_MOTOR_SPEED,
            THERMAL_TIME_CONSTANT,
            CURRENT_SETTING,
            POSITION_SETTING,
            VELOCITY_SETTING,
            ANALOG_INPUT_1,
            HOME_POSITION,
            FOLLOWING_ERROR_ACTUAL,
            ENCODER_PULSES,
            POSITION_SENSOR_TYPE,
            POSITION_SENSOR_POLARITY,
            SPEED_VELOCITY_FF,
            SPEED_ACCELERATION_FF,
            FAULT_REACTION_OPTION,
            ABORT_CONNECTION_OPTION,
            HOME_OFFSET,
            SUPPORTED_DRIVE_MODES,
            DIGITAL_INPUT_STATE,
            DIGITAL_INPUT_MASK,
            DIGITAL_INPUT_POLARITY,
            DIGITAL_INPUT_EXECUTION_MASK,
            at(DIGITAL_INPUT_CONFIGURATION, 1),
            at(DIGITAL_INPUT_CONFIGURATION, DIGITAL_INPUT_PINS),
            at(VERSION, 1),
            at(VERSION, 2),
        ];
        for o in named {
            assert!(od.entry(o).is_some(), "{o} is not in od/epos2.eds");
        }
        for index in [ERROR_HISTORY, RPDO_COMMUNICATION, RPDO_MAPPING, TPDO_COMMUNICATION, TPDO_MAPPING] {
            assert!(od.object(index).is_some(), "0x{index:04X}");
        }
        for index in [MOTOR_DATA, CURRENT_GAINS, SPEED_GAINS, POSITION_GAINS, SENSOR_CONFIGURATION] {
            assert!(od.object(index).is_some(), "0x{index:04X}");
        }
    }
}
