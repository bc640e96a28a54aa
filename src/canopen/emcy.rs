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

impl fmt::Display for Emcy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "node {} EMCY 0x{:04X} ({}), error register 0x{:02X}, manufacturer bytes {:02X?}",
            self.node,
            self.code,
            self.description(),
            self.register,
            self.manufacturer
        )
    }
}

/// The meaning of an EMCY error code on an EPOS2. EPOS4 reuses some codes with other
/// meanings (0xFF01 is "system overloaded" there), so this table is EPOS2's.
pub fn describe_epos2(code: u16) -> &'static str {
    match code {
        0x0000 => "no error / error reset",
        0x1000 => "generic error",
        0x2310 => "over-current error",
        0x3210 => "over-voltage error",
        0x3220 => "under-voltage error",
        0x4210 => "over-temperature error",
        0x5113 => "supply voltage (+5 V) too low",
        0x6100 => "internal software error",
        0x6320 => "software parameter error",
        0x7320 => "position sensor error",
        0x8110 => "CAN overrun error (objects lost)",
        0x8111 => "CAN overrun error",
        0x8120 => "CAN passive mode error",
        0x8130 => "CAN life guard / heartbeat error",
        0x8150 => "CAN transmit COB-ID collision",
        0x81FD => "CAN bus off",
        0x81FE => "CAN Rx queue overrun",
        0x81FF => "CAN Tx queue overrun",
        0x8210 => "CAN PDO length error",
        0x8611 => "following error",
        0xFF01 => "Hall sensor error",
        0xFF02 => "index processing error",
        0xFF03 => "encoder resolution error",
        0xFF04 => "Hall sensor not found error",
        0xFF06 => "negative limit switch error",
        0xFF07 => "positive limit switch error",
        0xFF08 => "Hall angle detection error",
        0xFF09 => "software position limit error",
        0xFF0A => "position sensor breach",
        0xFF0B => "system overloaded",
        _ => describe_class(code),
    }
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
