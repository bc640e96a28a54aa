//! PDOs: mappings checked against the object dictionary, encoding and decoding of
//! mapped frames, and the CiA 301 procedure that (re)configures a PDO over SDO.

use canopen_rs::{MappingEntry, TransmissionType};

use super::{CobId, Frame, NodeId, ObjectIndex, cob};
use crate::od::objects as o;
use crate::od::{DataType, ObjectDictionary, Value};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// Received by the node (master -> node): communication 0x1400+, mapping 0x1600+.
    Rpdo,
    /// Transmitted by the node (node -> master): communication 0x1800+, mapping 0x1A00+.
    Tpdo,
}

/// One mapped object.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Mapped {
    pub object: ObjectIndex,
    pub data_type: DataType,
}

impl Mapped {
    pub fn bits(&self) -> u32 {
        let bytes = self.data_type.size().expect("mapped types are sized");
        u32::try_from(8 * bytes).expect("a sized type is at most 8 bytes")
    }

    /// The `0xIIIISSLL` value of a mapping entry.
    pub fn mapping_value(&self) -> u32 {
        let bits = u8::try_from(self.bits()).expect("a sized type is at most 64 bits");
        MappingEntry::new(self.object.index, self.object.sub, bits).to_u32()
    }
}

/// Why a mapping or a PDO frame was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PdoError {
    #[error("{0} is not in the object dictionary")]
    NoObject(ObjectIndex),
    #[error("{0} ({1}) cannot be mapped into a PDO (PDOMapping=0 in the EDS)")]
    NotMappable(ObjectIndex, String),
    #[error("{0} is {1}, which has no fixed size a PDO can carry")]
    Unsized(ObjectIndex, DataType),
    #[error("the mapped objects take {0} bits; a PDO carries at most 64")]
    TooLong(u32),
    #[error("PDO number {0} is out of range: an EPOS2 has PDOs 1..=4")]
    Number(u8),
    #[error("the PDO frame has {got} bytes, the mapping needs {want}")]
    Length { got: usize, want: usize },
    #[error("{count} values given for a mapping of {want} objects")]
    Count { count: usize, want: usize },
    #[error("{object}: {cause}")]
    Value { object: ObjectIndex, cause: crate::od::ValueError },
    #[error("mapping entry 0x{0:08X} is not byte-aligned (bit length {1})")]
    Unaligned(u32, u8),
}

/// An ordered PDO mapping.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct PdoMap {
    pub entries: Vec<Mapped>,
}

impl PdoMap {
    /// Builds a mapping from object addresses, checking each against the dictionary.
    pub fn from_od(od: &ObjectDictionary, objects: &[ObjectIndex]) -> Result<PdoMap, PdoError> {
        let mut entries = Vec::with_capacity(objects.len());
        for &o in objects {
            let e = od.entry(o).ok_or(PdoError::NoObject(o))?;
            if !e.pdo_mappable {
                return Err(PdoError::NotMappable(o, e.name.clone()));
            }
            if e.data_type.size().is_none() {
                return Err(PdoError::Unsized(o, e.data_type));
            }
            entries.push(Mapped { object: o, data_type: e.data_type });
        }
        let map = PdoMap { entries };
        if map.bits() > 64 {
            return Err(PdoError::TooLong(map.bits()));
        }
        Ok(map)
    }

    /// Reads a mapping back from its `0xIIIISSLL` values, typing each from the dictionary.
    pub fn from_values(od: &ObjectDictionary, values: &[u32]) -> Result<PdoMap, PdoError> {
        let mut objects = Vec::new();
        for &v in values {
            let e = MappingEntry::from_u32(v);
            if !e.bit_length.is_multiple_of(8) {
                return Err(PdoError::Unaligned(v, e.bit_length));
            }
            objects.push(ObjectIndex::new(e.address.index, e.address.subindex));
        }
        let map = Self::from_od(od, &objects)?;
        for (m, &v) in map.entries.iter().zip(values) {
            if m.mapping_value() != v {
                return Err(PdoError::Unaligned(v, MappingEntry::from_u32(v).bit_length));
            }
        }
        Ok(map)
    }

    pub fn bits(&self) -> u32 {
        self.entries.iter().map(Mapped::bits).sum()
    }

    pub fn bytes(&self) -> usize {
        (self.bits() / 8) as usize
    }

    /// Packs values (in mapping order) into frame data; each must fit its type.
    pub fn encode(&self, values: &[Value]) -> Result<Vec<u8>, PdoError> {
        if values.len() != self.entries.len() {
            return Err(PdoError::Count { count: values.len(), want: self.entries.len() });
        }
        let mut out = Vec::with_capacity(self.bytes());
        for (m, v) in self.entries.iter().zip(values) {
            out.extend(v.to_bytes(m.data_type).map_err(|cause| PdoError::Value { object: m.object, cause })?);
        }
        Ok(out)
    }

    /// Unpacks frame data into (object, value) pairs.
    pub fn decode(&self, data: &[u8]) -> Result<Vec<(ObjectIndex, Value)>, PdoError> {
        if data.len() != self.bytes() {
            return Err(PdoError::Length { got: data.len(), want: self.bytes() });
        }
        let mut at = 0;
        self.entries
            .iter()
            .map(|m| {
                let n = m.data_type.size().expect("sized");
                let v = Value::from_bytes(m.data_type, &data[at..at + n])
                    .map_err(|cause| PdoError::Value { object: m.object, cause })?;
                at += n;
                Ok((m.object, v))
            })
            .collect()
    }
}

/// A PDO's transmission type (sub-index 2 of its communication parameter, CiA 301). Our
/// own type at the edge of canopen-rs, whose codec gives the byte: callers never name
/// the crate's types.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transmission(TransmissionType);

impl Transmission {
    /// Synchronous and cyclic: sent (TPDO) or applied (RPDO) at every `n`-th SYNC.
    /// `None` outside 1..=240.
    pub fn every_sync(n: u8) -> Option<Transmission> {
        (1..=240).contains(&n).then_some(Transmission(TransmissionType::SynchronousCyclic(n)))
    }

    /// The byte the communication parameter holds.
    pub fn to_byte(self) -> u8 {
        self.0.to_byte()
    }
}

/// Bit 31 of a PDO COB-ID (sub-index 1): the PDO is not valid (CiA 301).
pub const COB_ID_INVALID: u32 = 0x8000_0000;
/// Bit 30: no RTR allowed on this PDO. maxon's EPOS2 TPDOs have it by default (its EDS:
/// 0x40000180 + node), so morphd writes a TPDO's COB-ID with it.
pub const COB_ID_NO_RTR: u32 = 0x4000_0000;
/// The bits of a COB-ID a plan is about: valid (bit 31) and the 11-bit identifier. Bit 30
/// is the drive's to keep (a drive may hold it fixed), bit 29 (29-bit frames) is refused.
pub const COB_ID_PLANNED_BITS: u32 = 0x8000_07FF;

/// Whether a COB-ID read from a drive is the planned one (`COB_ID_PLANNED_BITS`).
pub fn same_cob_id(read: u64, planned: u64) -> bool {
    let mask = u64::from(COB_ID_PLANNED_BITS);
    read & mask == planned & mask
}

/// The sub-index of a mapping parameter that holds entry `i` (from 0): `i + 1`. A PDO
/// maps at most 64 bits of sized types, so at most 8 entries (`PdoMap::from_od`).
pub fn mapping_sub(i: usize) -> u8 {
    u8::try_from(i + 1).expect("a PDO maps at most 8 entries")
}

/// A complete PDO configuration.
#[derive(Debug, Clone, PartialEq)]
pub struct PdoConfig {
    pub direction: Direction,
    /// 1..=4.
    pub number: u8,
    pub cob_id: CobId,
    pub transmission: Transmission,
    /// TPDO inhibit time in 100 us, if it is to be written.
    pub inhibit_100us: Option<u16>,
    pub map: PdoMap,
}

impl PdoConfig {
    /// The default COB-ID of this PDO on `node` (predefined connection set).
    pub fn default_cob_id(direction: Direction, number: u8, node: NodeId) -> CobId {
        match direction {
            Direction::Rpdo => cob::rpdo(number, node),
            Direction::Tpdo => cob::tpdo(number, node),
        }
    }

    pub fn communication_index(&self) -> u16 {
        let base = if self.direction == Direction::Rpdo { o::RPDO_COMMUNICATION } else { o::TPDO_COMMUNICATION };
        base + u16::from(self.number - 1)
    }

    /// Sub-index 1 once the PDO is valid: the identifier, and for a TPDO bit 30 (no RTR)
    /// as maxon's default has it.
    pub fn cob_id_value(&self) -> u32 {
        let id = u32::from(self.cob_id.raw());
        if self.direction == Direction::Tpdo { id | COB_ID_NO_RTR } else { id }
    }

    pub fn mapping_index(&self) -> u16 {
        let base = if self.direction == Direction::Rpdo { o::RPDO_MAPPING } else { o::TPDO_MAPPING };
        base + u16::from(self.number - 1)
    }

    /// The SDO writes, in order, of the CiA 301 procedure: invalidate the COB-ID, set
    /// the transmission type, zero the entry count, write the entries, write the count,
    /// re-validate the COB-ID. A failure part-way leaves the PDO invalid (harmless to
    /// the node's boot), never half-mapped and valid.
    pub fn writes(&self) -> Result<Vec<(ObjectIndex, Value, DataType)>, PdoError> {
        if !(1..=4).contains(&self.number) {
            return Err(PdoError::Number(self.number));
        }
        let comm = self.communication_index();
        let map = self.mapping_index();
        let cob = u64::from(self.cob_id_value());
        let u32v = |v: u64| (Value::Unsigned(v), DataType::Unsigned32);
        let mut w = Vec::new();
        let (v, t) = u32v(cob | u64::from(COB_ID_INVALID));
        w.push((ObjectIndex::new(comm, 1), v, t));
        w.push((
            ObjectIndex::new(comm, 2),
            Value::Unsigned(u64::from(self.transmission.to_byte())),
            DataType::Unsigned8,
        ));
        if let (Direction::Tpdo, Some(inhibit)) = (self.direction, self.inhibit_100us) {
            w.push((ObjectIndex::new(comm, 3), Value::Unsigned(u64::from(inhibit)), DataType::Unsigned16));
        }
        w.push((ObjectIndex::new(map, 0), Value::Unsigned(0), DataType::Unsigned8));
        for (i, m) in self.map.entries.iter().enumerate() {
            let (v, t) = u32v(u64::from(m.mapping_value()));
            w.push((ObjectIndex::new(map, mapping_sub(i)), v, t));
        }
        w.push((ObjectIndex::new(map, 0), Value::Unsigned(self.map.entries.len() as u64), DataType::Unsigned8));
        let (v, t) = u32v(cob);
        w.push((ObjectIndex::new(comm, 1), v, t));
        Ok(w)
    }

    /// The PDO as it ends up, entry by entry: COB-ID, transmission type, count, mapping.
    /// What commissioning verifies and `verify` compares (a COB-ID by `same_cob_id`).
    pub fn final_values(&self) -> Vec<(ObjectIndex, Value)> {
        let comm = self.communication_index();
        let map = self.mapping_index();
        let mut v = vec![
            (ObjectIndex::new(comm, 1), Value::Unsigned(u64::from(self.cob_id_value()))),
            (ObjectIndex::new(comm, 2), Value::Unsigned(u64::from(self.transmission.to_byte()))),
            (ObjectIndex::new(map, 0), Value::Unsigned(self.map.entries.len() as u64)),
        ];
        for (i, m) in self.map.entries.iter().enumerate() {
            v.push((ObjectIndex::new(map, mapping_sub(i)), Value::Unsigned(u64::from(m.mapping_value()))));
        }
        v
    }

    /// A frame of this PDO carrying `values`.
    pub fn frame(&self, values: &[Value]) -> Result<Frame, PdoError> {
        Ok(Frame::new(self.cob_id, &self.map.encode(values)?).expect("at most 8 bytes"))
    }
}

#[cfg(test)]
mod tests;
