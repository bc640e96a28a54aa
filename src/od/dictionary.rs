//! The object-dictionary model: objects, their entries, access rights and limits.

use std::collections::BTreeMap;
use std::fmt;

use super::value::{DataType, Value, ValueError};
use crate::wire::ObjectIndex;

/// Access rights of an entry (CiA 306 `AccessType`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Access {
    ReadOnly,
    WriteOnly,
    ReadWrite,
    /// Read-write, mapped into TPDOs (read by the bus).
    ReadWriteRead,
    /// Read-write, mapped into RPDOs (written by the bus).
    ReadWriteWrite,
    Const,
}

impl Access {
    pub fn parse(s: &str) -> Option<Access> {
        Some(match s.trim().to_ascii_lowercase().as_str() {
            "ro" => Access::ReadOnly,
            "wo" => Access::WriteOnly,
            "rw" => Access::ReadWrite,
            "rwr" => Access::ReadWriteRead,
            "rww" => Access::ReadWriteWrite,
            "const" => Access::Const,
            _ => return None,
        })
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Access::ReadOnly => "ro",
            Access::WriteOnly => "wo",
            Access::ReadWrite => "rw",
            Access::ReadWriteRead => "rwr",
            Access::ReadWriteWrite => "rww",
            Access::Const => "const",
        }
    }

    pub fn readable(self) -> bool {
        !matches!(self, Access::WriteOnly)
    }

    pub fn writable(self) -> bool {
        matches!(self, Access::WriteOnly | Access::ReadWrite | Access::ReadWriteRead | Access::ReadWriteWrite)
    }
}

/// A value as an EDS writes it: literal, or relative to the node id (`$NODEID+0x180`).
#[derive(Debug, Clone, PartialEq)]
pub struct ValueExpr {
    pub value: Value,
    pub plus_node_id: bool,
}

impl ValueExpr {
    /// The value on the node `node_id`.
    pub fn resolve(&self, data_type: DataType, node_id: u8) -> Result<Value, ValueError> {
        if !self.plus_node_id {
            return Ok(self.value.clone());
        }
        let base = self.value.as_i128().unwrap_or(0);
        Value::integer(data_type, base + i128::from(node_id))
            .ok_or(ValueError::DoesNotFit { text: format!("$NODEID+{base} with node {node_id}"), data_type })
    }
}

impl fmt::Display for ValueExpr {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.plus_node_id {
            match self.value.as_i128() {
                Some(v) => write!(f, "$NODEID+0x{v:X}"),
                None => write!(f, "$NODEID"),
            }
        } else {
            write!(f, "{}", self.value)
        }
    }
}

/// The CiA 306 object type of an object.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ObjectKind {
    Var,
    Array,
    Record,
    Domain,
    /// A data type definition (0x0001..0x025F): one entry, like a VAR.
    DefType,
    /// A structured data type definition: sub-entries, like a RECORD.
    DefStruct,
}

impl ObjectKind {
    /// The CiA 306 `ObjectType` code.
    pub fn code(self) -> u8 {
        match self {
            ObjectKind::Domain => 0x2,
            ObjectKind::DefType => 0x5,
            ObjectKind::DefStruct => 0x6,
            ObjectKind::Var => 0x7,
            ObjectKind::Array => 0x8,
            ObjectKind::Record => 0x9,
        }
    }
}

/// One addressable entry (a VAR, or one sub-index of an ARRAY or RECORD).
#[derive(Debug, Clone, PartialEq)]
pub struct Entry {
    pub index: ObjectIndex,
    pub name: String,
    pub data_type: DataType,
    pub access: Access,
    pub default: Option<ValueExpr>,
    pub pdo_mappable: bool,
    /// The limits, literal or relative to the node id (`HighLimit=$NODEID+0x1FF`).
    pub low: Option<ValueExpr>,
    pub high: Option<ValueExpr>,
    /// The value a DCF records as on the device (`ParameterValue`).
    pub parameter_value: Option<ValueExpr>,
}

/// Why a value does not belong in an entry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LimitError {
    #[error("{index} ({name}): {value} is below the low limit {low}")]
    BelowLow { index: ObjectIndex, name: String, value: Value, low: Value },
    #[error("{index} ({name}): {value} is above the high limit {high}")]
    AboveHigh { index: ObjectIndex, name: String, value: Value, high: Value },
    #[error("{index} ({name}): {cause}")]
    Type { index: ObjectIndex, name: String, cause: ValueError },
}

impl Entry {
    /// Checks that `value` has the entry's type and lies within its limits.
    /// A limit relative to the node id is checked on `node`; with no node (an EDS
    /// default, a value for no drive in particular) only the literal limits are.
    pub fn check(&self, value: &Value, node: Option<u8>) -> Result<(), LimitError> {
        value.to_bytes(self.data_type).map_err(|cause| LimitError::Type {
            index: self.index,
            name: self.name.clone(),
            cause,
        })?;
        let resolve = |limit: &Option<ValueExpr>| -> Result<Option<Value>, LimitError> {
            match (limit, node) {
                (None, _) | (Some(ValueExpr { plus_node_id: true, .. }), None) => Ok(None),
                (Some(e), _) => e
                    .resolve(self.data_type, node.unwrap_or(0))
                    .map(Some)
                    .map_err(|cause| LimitError::Type { index: self.index, name: self.name.clone(), cause }),
            }
        };
        let (low, high) = (resolve(&self.low)?, resolve(&self.high)?);
        if let Some(low) = &low
            && value.numeric_cmp(low) == Some(std::cmp::Ordering::Less)
        {
            return Err(LimitError::BelowLow {
                index: self.index,
                name: self.name.clone(),
                value: value.clone(),
                low: low.clone(),
            });
        }
        if let Some(high) = &high
            && value.numeric_cmp(high) == Some(std::cmp::Ordering::Greater)
        {
            return Err(LimitError::AboveHigh {
                index: self.index,
                name: self.name.clone(),
                value: value.clone(),
                high: high.clone(),
            });
        }
        Ok(())
    }

    /// The effective inclusive numeric range: the limits, or else the type's range.
    pub fn numeric_range(&self) -> Option<(f64, f64)> {
        let (tlo, thi) = match self.data_type.integer_range() {
            Some((lo, hi)) => (lo as f64, hi as f64),
            None if self.data_type == DataType::Real32 => (f32::MIN as f64, f32::MAX as f64),
            None if self.data_type == DataType::Real64 => (f64::MIN, f64::MAX),
            None => return None,
        };
        // Only literal limits: a node-relative one depends on the drive.
        let literal = |l: &Option<ValueExpr>| l.as_ref().filter(|e| !e.plus_node_id).and_then(|e| e.value.as_f64());
        let lo = literal(&self.low).unwrap_or(tlo);
        let hi = literal(&self.high).unwrap_or(thi);
        Some((lo, hi))
    }
}

/// An object: its name, type and entries by sub-index.
#[derive(Debug, Clone, PartialEq)]
pub struct Object {
    pub index: u16,
    pub name: String,
    pub kind: ObjectKind,
    pub entries: BTreeMap<u8, Entry>,
}

/// What `[DeviceInfo]` says about the device.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DeviceInfo {
    pub vendor_name: String,
    pub vendor_number: Option<u32>,
    pub product_name: String,
    pub product_number: Option<u32>,
    pub revision_number: Option<u32>,
}

/// A whole object dictionary read from an EDS or DCF.
#[derive(Debug, Clone, PartialEq)]
pub struct ObjectDictionary {
    pub device: DeviceInfo,
    /// The node id a DCF was made for (`[DeviceComissioning] NodeID`).
    pub node_id: Option<u8>,
    pub objects: BTreeMap<u16, Object>,
}

impl ObjectDictionary {
    pub fn object(&self, index: u16) -> Option<&Object> {
        self.objects.get(&index)
    }

    pub fn entry(&self, at: ObjectIndex) -> Option<&Entry> {
        self.objects.get(&at.index)?.entries.get(&at.sub)
    }

    /// Every entry, in index then sub-index order.
    pub fn entries(&self) -> impl Iterator<Item = &Entry> {
        self.objects.values().flat_map(|o| o.entries.values())
    }
}
