//! SDO abort codes (CiA 301 section 7.2.4.3.17) with their names.

use std::fmt;

/// A 32-bit SDO abort code.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct AbortCode(pub u32);

impl AbortCode {
    pub const TOGGLE_NOT_ALTERNATED: AbortCode = AbortCode(0x0503_0000);
    pub const TIMEOUT: AbortCode = AbortCode(0x0504_0000);
    pub const BAD_COMMAND: AbortCode = AbortCode(0x0504_0001);
    pub const INVALID_BLOCK_SIZE: AbortCode = AbortCode(0x0504_0002);
    pub const CRC_ERROR: AbortCode = AbortCode(0x0504_0004);
    pub const OUT_OF_MEMORY: AbortCode = AbortCode(0x0504_0005);
    pub const UNSUPPORTED_ACCESS: AbortCode = AbortCode(0x0601_0000);
    pub const READ_OF_WRITE_ONLY: AbortCode = AbortCode(0x0601_0001);
    pub const WRITE_OF_READ_ONLY: AbortCode = AbortCode(0x0601_0002);
    pub const NO_OBJECT: AbortCode = AbortCode(0x0602_0000);
    pub const NOT_MAPPABLE: AbortCode = AbortCode(0x0604_0041);
    pub const PDO_TOO_LONG: AbortCode = AbortCode(0x0604_0042);
    pub const PARAMETER_INCOMPATIBLE: AbortCode = AbortCode(0x0604_0043);
    pub const HARDWARE_ERROR: AbortCode = AbortCode(0x0606_0000);
    pub const LENGTH_MISMATCH: AbortCode = AbortCode(0x0607_0010);
    pub const LENGTH_TOO_HIGH: AbortCode = AbortCode(0x0607_0012);
    pub const LENGTH_TOO_LOW: AbortCode = AbortCode(0x0607_0013);
    pub const NO_SUB_INDEX: AbortCode = AbortCode(0x0609_0011);
    pub const VALUE_RANGE: AbortCode = AbortCode(0x0609_0030);
    pub const VALUE_TOO_HIGH: AbortCode = AbortCode(0x0609_0031);
    pub const VALUE_TOO_LOW: AbortCode = AbortCode(0x0609_0032);
    pub const MAX_BELOW_MIN: AbortCode = AbortCode(0x0609_0036);
    pub const GENERAL: AbortCode = AbortCode(0x0800_0000);
    pub const CANNOT_STORE: AbortCode = AbortCode(0x0800_0020);
    pub const CANNOT_STORE_LOCAL: AbortCode = AbortCode(0x0800_0021);
    pub const CANNOT_STORE_STATE: AbortCode = AbortCode(0x0800_0022);
    pub const NO_DICTIONARY: AbortCode = AbortCode(0x0800_0023);

    /// The CiA 301 (or maxon) name of the code, or `None` for a code neither defines.
    pub fn name(self) -> Option<&'static str> {
        NAMES.iter().find(|(c, _)| *c == self).map(|(_, n)| *n)
    }
}

/// Every abort code morphd names: the CiA 301 ones, then maxon's own (EPOS2 firmware
/// specification, "SDO abort codes"; belief, from maxon's documentation as quoted
/// publicly: check on a real unit). One row per code: `name` looks it up here.
const NAMES: &[(AbortCode, &str)] = &[
    (AbortCode::TOGGLE_NOT_ALTERNATED, "toggle bit not alternated"),
    (AbortCode::TIMEOUT, "SDO protocol timed out"),
    (AbortCode::BAD_COMMAND, "client/server command specifier not valid or unknown"),
    (AbortCode::INVALID_BLOCK_SIZE, "invalid block size"),
    (AbortCode(0x0504_0003), "invalid sequence number"),
    (AbortCode::CRC_ERROR, "CRC error"),
    (AbortCode::OUT_OF_MEMORY, "out of memory"),
    (AbortCode::UNSUPPORTED_ACCESS, "unsupported access to an object"),
    (AbortCode::READ_OF_WRITE_ONLY, "attempt to read a write-only object"),
    (AbortCode::WRITE_OF_READ_ONLY, "attempt to write a read-only object"),
    (AbortCode::NO_OBJECT, "object does not exist in the object dictionary"),
    (AbortCode::NOT_MAPPABLE, "object cannot be mapped to the PDO"),
    (AbortCode::PDO_TOO_LONG, "the number and length of the objects to be mapped would exceed the PDO length"),
    (AbortCode::PARAMETER_INCOMPATIBLE, "general parameter incompatibility"),
    (AbortCode(0x0604_0047), "general internal incompatibility in the device"),
    (AbortCode::HARDWARE_ERROR, "access failed due to a hardware error"),
    (AbortCode::LENGTH_MISMATCH, "data type does not match, length of service parameter does not match"),
    (AbortCode::LENGTH_TOO_HIGH, "data type does not match, length of service parameter too high"),
    (AbortCode::LENGTH_TOO_LOW, "data type does not match, length of service parameter too low"),
    (AbortCode::NO_SUB_INDEX, "sub-index does not exist"),
    (AbortCode::VALUE_RANGE, "invalid value for parameter (download only)"),
    (AbortCode::VALUE_TOO_HIGH, "value of parameter written too high (download only)"),
    (AbortCode::VALUE_TOO_LOW, "value of parameter written too low (download only)"),
    (AbortCode::MAX_BELOW_MIN, "maximum value is less than minimum value"),
    (AbortCode(0x060A_0023), "resource not available: SDO connection"),
    (AbortCode::GENERAL, "general error"),
    (AbortCode::CANNOT_STORE, "data cannot be transferred or stored to the application"),
    (AbortCode::CANNOT_STORE_LOCAL, "data cannot be transferred or stored to the application because of local control"),
    (
        AbortCode::CANNOT_STORE_STATE,
        "data cannot be transferred or stored to the application because of the present device state",
    ),
    (AbortCode::NO_DICTIONARY, "object dictionary dynamic generation fails or no object dictionary is present"),
    (AbortCode(0x0800_0024), "no data available"),
    (AbortCode(0x0F00_FFC0), "maxon: the device is in the wrong NMT state"),
    (AbortCode(0x0F00_FFBF), "maxon: illegal command"),
    (AbortCode(0x0F00_FFBE), "maxon: the password is not correct"),
    (AbortCode(0x0F00_FFBC), "maxon: the device is not in service mode"),
    (AbortCode(0x0F00_FFB9), "maxon: error in the node id"),
];

impl fmt::Display for AbortCode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.name() {
            Some(n) => write!(f, "0x{:08X} ({n})", self.0),
            None if self.0 >> 16 == 0x0F00 => write!(f, "0x{:08X} (a maxon-specific abort code)", self.0),
            None => write!(f, "0x{:08X} (not a CiA 301 abort code)", self.0),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn codes_print_with_names() {
        assert_eq!(AbortCode::NO_OBJECT.to_string(), "0x06020000 (object does not exist in the object dictionary)");
        assert!(AbortCode::VALUE_TOO_HIGH.to_string().contains("too high"));
        assert!(AbortCode(0x1234_5678).to_string().contains("not a CiA 301"));
        assert!(AbortCode(0x0F00_FFC0).to_string().contains("wrong NMT state"), "{}", AbortCode(0x0F00_FFC0));
        assert!(AbortCode(0x0F00_FF00).to_string().contains("maxon-specific"));
        for c in [
            0x0609_0030,
            0x0609_0031,
            0x0609_0032,
            0x0607_0010,
            0x0607_0012,
            0x0607_0013,
            0x0800_0020,
            0x0800_0021,
            0x0800_0022,
        ] {
            assert!(AbortCode(c).name().is_some(), "{c:08X}");
        }
    }
}
