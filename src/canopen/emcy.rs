//! EMCY consumer: decodes emergency frames (canopen-rs's codec) and names the error
//! code from the EPOS2 table, or else by its CiA 301 class.

use std::fmt;

use serde::Serialize;

use super::NodeId;

/// One emergency message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct Emcy {
    pub node: NodeId,
    pub code: u16,
    /// The error register (0x1001) at the time.
    pub register: u8,
    /// All five manufacturer-specific bytes.
    pub manufacturer: [u8; 5],
}

/// Why an EMCY frame was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("node {node}: an EMCY frame has 8 data bytes, this one has {len}")]
pub struct BadEmcy {
    pub node: NodeId,
    pub len: usize,
}

impl Emcy {
    pub fn decode(node: NodeId, data: &[u8]) -> Result<Emcy, BadEmcy> {
        let m = canopen_rs::EmergencyMessage::decode(data).map_err(|_| BadEmcy { node, len: data.len() })?;
        Ok(Emcy { node, code: m.error_code, register: m.error_register.0, manufacturer: m.vendor_specific })
    }

    pub fn encode(&self) -> [u8; 8] {
        canopen_rs::EmergencyMessage::new(self.code, canopen_rs::ErrorRegister(self.register), self.manufacturer)
            .encode()
    }

    /// Error reset / no error (code 0x0000).
    pub fn is_reset(&self) -> bool {
        self.code == 0
    }

    pub fn description(&self) -> &'static str {
        describe_epos2(self.code)
    }
}

impl Emcy {
    /// What it says, without the node: `EMCY 0x8611 (following error), error register
    /// 0x21, manufacturer bytes 73 17 00 00 00`.
    pub fn what(&self) -> String {
        let bytes: Vec<String> = self.manufacturer.iter().map(|b| format!("{b:02X}")).collect();
        format!(
            "EMCY 0x{:04X} ({}), error register 0x{:02X}, manufacturer bytes {}",
            self.code,
            self.description(),
            self.register,
            bytes.join(" ")
        )
    }
}

impl fmt::Display for Emcy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "node {} {}", self.node, self.what())
    }
}

/// The EPOS2's EMCY error codes, by name.
pub mod codes {
    pub const NO_ERROR: u16 = 0x0000;
    pub const GENERIC: u16 = 0x1000;
    pub const OVER_CURRENT: u16 = 0x2310;
    pub const OVER_VOLTAGE: u16 = 0x3210;
    pub const UNDER_VOLTAGE: u16 = 0x3220;
    pub const OVER_TEMPERATURE: u16 = 0x4210;
    pub const SUPPLY_5V_LOW: u16 = 0x5113;
    pub const INTERNAL_SOFTWARE: u16 = 0x6100;
    pub const SOFTWARE_PARAMETER: u16 = 0x6320;
    pub const POSITION_SENSOR: u16 = 0x7320;
    pub const CAN_OVERRUN_OBJECTS_LOST: u16 = 0x8110;
    pub const CAN_OVERRUN: u16 = 0x8111;
    pub const CAN_PASSIVE: u16 = 0x8120;
    pub const HEARTBEAT: u16 = 0x8130;
    pub const COB_ID_COLLISION: u16 = 0x8150;
    pub const BUS_OFF: u16 = 0x81FD;
    pub const RX_QUEUE_OVERRUN: u16 = 0x81FE;
    pub const TX_QUEUE_OVERRUN: u16 = 0x81FF;
    pub const PDO_LENGTH: u16 = 0x8210;
    pub const FOLLOWING_ERROR: u16 = 0x8611;
    pub const HALL_SENSOR: u16 = 0xFF01;
    pub const INDEX_PROCESSING: u16 = 0xFF02;
    pub const ENCODER_RESOLUTION: u16 = 0xFF03;
    pub const HALL_SENSOR_NOT_FOUND: u16 = 0xFF04;
    pub const NEGATIVE_LIMIT_SWITCH: u16 = 0xFF06;
    pub const POSITIVE_LIMIT_SWITCH: u16 = 0xFF07;
    pub const HALL_ANGLE_DETECTION: u16 = 0xFF08;
    pub const SOFTWARE_POSITION_LIMIT: u16 = 0xFF09;
    pub const POSITION_SENSOR_BREACH: u16 = 0xFF0A;
    pub const SYSTEM_OVERLOADED: u16 = 0xFF0B;
}

/// Every EPOS2 code with its meaning: one table, for the decoder and the simulated drive.
pub const EPOS2_CODES: [(u16, &str); 30] = [
    (codes::NO_ERROR, "no error / error reset"),
    (codes::GENERIC, "generic error"),
    (codes::OVER_CURRENT, "over-current error"),
    (codes::OVER_VOLTAGE, "over-voltage error"),
    (codes::UNDER_VOLTAGE, "under-voltage error"),
    (codes::OVER_TEMPERATURE, "over-temperature error"),
    (codes::SUPPLY_5V_LOW, "supply voltage (+5 V) too low"),
    (codes::INTERNAL_SOFTWARE, "internal software error"),
    (codes::SOFTWARE_PARAMETER, "software parameter error"),
    (codes::POSITION_SENSOR, "position sensor error"),
    (codes::CAN_OVERRUN_OBJECTS_LOST, "CAN overrun error (objects lost)"),
    (codes::CAN_OVERRUN, "CAN overrun error"),
    (codes::CAN_PASSIVE, "CAN passive mode error"),
    (codes::HEARTBEAT, "CAN life guard / heartbeat error"),
    (codes::COB_ID_COLLISION, "CAN transmit COB-ID collision"),
    (codes::BUS_OFF, "CAN bus off"),
    (codes::RX_QUEUE_OVERRUN, "CAN Rx queue overrun"),
    (codes::TX_QUEUE_OVERRUN, "CAN Tx queue overrun"),
    (codes::PDO_LENGTH, "CAN PDO length error"),
    (codes::FOLLOWING_ERROR, "following error"),
    (codes::HALL_SENSOR, "Hall sensor error"),
    (codes::INDEX_PROCESSING, "index processing error"),
    (codes::ENCODER_RESOLUTION, "encoder resolution error"),
    (codes::HALL_SENSOR_NOT_FOUND, "Hall sensor not found error"),
    (codes::NEGATIVE_LIMIT_SWITCH, "negative limit switch error"),
    (codes::POSITIVE_LIMIT_SWITCH, "positive limit switch error"),
    (codes::HALL_ANGLE_DETECTION, "Hall angle detection error"),
    (codes::SOFTWARE_POSITION_LIMIT, "software position limit error"),
    (codes::POSITION_SENSOR_BREACH, "position sensor breach"),
    (codes::SYSTEM_OVERLOADED, "system overloaded"),
];

/// The meaning of an EMCY error code on an EPOS2. EPOS4 reuses some codes with other
/// meanings (0xFF01 is "system overloaded" there), so this table is EPOS2's.
pub fn describe_epos2(code: u16) -> &'static str {
    EPOS2_CODES.iter().find(|(c, _)| *c == code).map_or_else(|| describe_class(code), |(_, d)| d)
}

/// The CiA 301 class of an error code (its high byte).
fn describe_class(code: u16) -> &'static str {
    match code >> 8 {
        0x00 => "error reset class",
        0x10 => "generic error (unlisted code)",
        0x20..=0x23 => "current error (unlisted code)",
        0x30..=0x33 => "voltage error (unlisted code)",
        0x40..=0x42 => "temperature error (unlisted code)",
        0x50 => "device hardware error (unlisted code)",
        0x60..=0x63 => "device software error (unlisted code)",
        0x70 => "additional modules error (unlisted code)",
        0x80..=0x86 => "monitoring / communication error (unlisted code)",
        0x90 => "external error (unlisted code)",
        0xF0 => "additional functions error (unlisted code)",
        0xFF => "device-specific error (not in the EPOS2 table)",
        _ => "unknown error class",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decodes_all_five_manufacturer_bytes() {
        let n = NodeId::new(2).unwrap();
        let e = Emcy::decode(n, &[0x11, 0x86, 0x20, 1, 2, 3, 4, 5]).unwrap();
        assert_eq!(e.code, 0x8611);
        assert_eq!(e.register, 0x20);
        assert_eq!(e.manufacturer, [1, 2, 3, 4, 5]);
        assert_eq!(e.description(), "following error");
        assert_eq!(Emcy::decode(n, &e.encode()).unwrap(), e);
        let s = e.to_string();
        assert!(s.contains("0x8611 (following error)") && s.contains("node 2"), "{s}");
        assert!(Emcy::decode(n, &[0x11, 0x86]).is_err());
    }

    #[test]
    fn epos2_table_and_classes() {
        assert_eq!(describe_epos2(0x2310), "over-current error");
        assert_eq!(describe_epos2(0x3210), "over-voltage error");
        assert_eq!(describe_epos2(0x3220), "under-voltage error");
        assert_eq!(describe_epos2(0x4210), "over-temperature error");
        assert_eq!(describe_epos2(0x81FD), "CAN bus off");
        assert_eq!(describe_epos2(0xFF01), "Hall sensor error");
        assert!(describe_epos2(0x2399).starts_with("current error"));
        assert!(describe_epos2(0xFF77).contains("not in the EPOS2 table"));
        assert!(Emcy::decode(NodeId::new(1).unwrap(), &[0; 8]).unwrap().is_reset());
    }
}
