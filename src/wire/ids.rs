//! Wire identifiers of CANopen: node ids, object indices and COB-IDs, validated once.

use std::fmt;
use std::str::FromStr;

/// The one rule for a Linux interface name (IFNAMSIZ - 1 = 15 bytes at most, no '/' or
/// whitespace): the configuration's `[bus] interface` and every `--bus` take it.
pub fn is_interface_name(name: &str) -> bool {
    !name.is_empty() && name.len() <= 15 && !name.contains(|c: char| c == '/' || c.is_whitespace())
}

/// A CANopen node id, 1..=127 (CiA 301: 0 is broadcast in NMT only, never a node).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct NodeId(u8);

/// Why a node id was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("node id {value} is out of range: a CANopen node id is 1..=127")]
pub struct NodeIdError {
    pub value: i64,
}

impl NodeId {
    pub const MIN: u8 = 1;
    pub const MAX: u8 = 127;

    pub const fn new(value: u8) -> Result<Self, NodeIdError> {
        if value >= Self::MIN && value <= Self::MAX {
            Ok(NodeId(value))
        } else {
            Err(NodeIdError { value: value as i64 })
        }
    }

    pub const fn get(self) -> u8 {
        self.0
    }
}

impl TryFrom<i64> for NodeId {
    type Error = NodeIdError;
    fn try_from(value: i64) -> Result<Self, Self::Error> {
        if (i64::from(Self::MIN)..=i64::from(Self::MAX)).contains(&value) {
            Ok(NodeId(value as u8))
        } else {
            Err(NodeIdError { value })
        }
    }
}

impl FromStr for NodeId {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let value = super::value::parse_integer(s).map_err(|e| format!("node id {s:?}: {e}"))?;
        let value =
            i64::try_from(value).map_err(|_| format!("node id {s:?} is out of range: a CANopen node id is 1..=127"))?;
        NodeId::try_from(value).map_err(|e| e.to_string())
    }
}

impl serde::Serialize for NodeId {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_u8(self.0)
    }
}

impl fmt::Display for NodeId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.0)
    }
}

/// An object dictionary address: 16-bit index and 8-bit sub-index.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct ObjectIndex {
    pub index: u16,
    pub sub: u8,
}

impl ObjectIndex {
    pub const fn new(index: u16, sub: u8) -> Self {
        ObjectIndex { index, sub }
    }
}

impl fmt::Display for ObjectIndex {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:04X}:{:02X}", self.index, self.sub)
    }
}

/// An 11-bit CAN identifier used by a CANopen communication object.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct CobId(u16);

/// Why a COB-ID was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("COB-ID 0x{value:X} is out of range: an 11-bit CAN identifier is 0x000..=0x7FF")]
pub struct CobIdError {
    pub value: u32,
}

impl CobId {
    pub fn new(value: u16) -> Result<Self, CobIdError> {
        Self::try_from(u32::from(value))
    }

    pub fn raw(self) -> u16 {
        self.0
    }
}

impl TryFrom<u32> for CobId {
    type Error = CobIdError;
    fn try_from(value: u32) -> Result<Self, Self::Error> {
        if value <= 0x7FF { Ok(CobId(value as u16)) } else { Err(CobIdError { value }) }
    }
}

impl fmt::Display for CobId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "0x{:03X}", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_id_range_is_1_to_127() {
        assert!(NodeId::try_from(0).is_err());
        assert!(NodeId::try_from(128).is_err());
        assert_eq!(NodeId::try_from(1).unwrap().get(), 1);
        assert_eq!(NodeId::try_from(127).unwrap().get(), 127);
        assert_eq!("0x7F".parse::<NodeId>().unwrap().get(), 127);
        let err = "128".parse::<NodeId>().unwrap_err();
        assert!(err.contains("1..=127"), "{err}");
    }

    #[test]
    fn object_index_prints_like_the_manuals() {
        assert_eq!(ObjectIndex::new(0x60F6, 1).to_string(), "0x60F6:01");
    }

    #[test]
    fn cob_id_is_11_bit() {
        assert!(CobId::try_from(0x800).is_err());
        assert_eq!(CobId::try_from(0x181).unwrap().to_string(), "0x181");
    }
}
