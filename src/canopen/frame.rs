//! A classic CAN data frame with an 11-bit identifier: the unit every protocol
//! state machine consumes and produces. socketcan's frame types stay in `bus`.

use std::fmt;

use super::CobId;

/// Bits on the wire of a classic frame with an 11-bit identifier and `len` data bytes,
/// with worst-case bit stuffing: 47 fixed bits + 8 per byte, plus one stuff bit per 4
/// bits of the 34 + 8 len stuffed bits. 8 bytes: 135 bits. (Pure arithmetic: the bus
/// model and the API's bus budget both use it.)
pub fn frame_bits(len: usize) -> u32 {
    debug_assert!(len <= 8, "a classic frame carries at most 8 bytes");
    let len = u32::try_from(len.min(8)).expect("at most 8");
    let stuffed = 34 + 8 * len;
    47 + 8 * len + (stuffed - 1) / 4
}

/// A CAN 2.0A data frame (up to 8 bytes). Remote frames are flagged, not dropped.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Frame {
    id: CobId,
    len: u8,
    rtr: bool,
    data: [u8; 8],
}

/// Why a frame could not be built.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("a classic CAN frame carries at most 8 data bytes, not {0}")]
pub struct FrameTooLong(pub usize);

impl Frame {
    pub fn new(id: CobId, data: &[u8]) -> Result<Frame, FrameTooLong> {
        if data.len() > 8 {
            return Err(FrameTooLong(data.len()));
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        Ok(Frame { id, len: u8::try_from(data.len()).expect("checked: at most 8"), rtr: false, data: d })
    }

    /// A frame from a raw identifier that protocol code knows to be 11-bit.
    pub(crate) fn internal(id: u16, data: &[u8]) -> Frame {
        Frame::new(CobId::new(id).expect("protocol COB-IDs are 11-bit"), data).expect("protocol frames fit 8 bytes")
    }

    /// A remote (RTR) frame asking for `len` bytes.
    pub fn remote(id: CobId, len: u8) -> Frame {
        Frame { id, len: len.min(8), rtr: true, data: [0; 8] }
    }

    pub fn id(&self) -> CobId {
        self.id
    }

    pub fn raw_id(&self) -> u16 {
        self.id.raw()
    }

    pub fn data(&self) -> &[u8] {
        if self.rtr { &[] } else { &self.data[..self.len as usize] }
    }

    pub fn len(&self) -> usize {
        self.len as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn is_remote(&self) -> bool {
        self.rtr
    }

    /// The 8 data bytes, zero-padded: SDO frames are always read as 8 bytes.
    pub fn padded(&self) -> [u8; 8] {
        self.data
    }
}

impl fmt::Debug for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

/// candump's compact form: `181#0102AABB`, `701#R`.
impl fmt::Display for Frame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:03X}#", self.id.raw())?;
        if self.rtr {
            return if self.len == 0 { write!(f, "R") } else { write!(f, "R{}", self.len) };
        }
        for b in self.data() {
            write!(f, "{b:02X}")?;
        }
        Ok(())
    }
}
