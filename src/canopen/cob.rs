//! The CiA 301 predefined connection set: what a COB-ID is for.

use super::{CobId, NodeId};

pub const NMT: u16 = 0x000;
pub const SYNC: u16 = 0x080;
pub const EMCY_BASE: u16 = 0x080;
pub const TPDO_BASE: [u16; 4] = [0x180, 0x280, 0x380, 0x480];
pub const RPDO_BASE: [u16; 4] = [0x200, 0x300, 0x400, 0x500];
pub const SDO_TX_BASE: u16 = 0x580;
pub const SDO_RX_BASE: u16 = 0x600;
pub const HEARTBEAT_BASE: u16 = 0x700;

/// The function of a frame, by its COB-ID in the predefined connection set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CobKind {
    Nmt,
    Sync,
    Emcy(NodeId),
    /// TPDO n (1..=4) of a node: produced by the node.
    Tpdo(u8, NodeId),
    /// RPDO n (1..=4) of a node: consumed by the node.
    Rpdo(u8, NodeId),
    /// SDO server -> client (the node's answers).
    SdoTx(NodeId),
    /// SDO client -> server (requests to the node).
    SdoRx(NodeId),
    Heartbeat(NodeId),
    Other,
}

/// Classifies an identifier. Cheap: the router calls it for every frame.
#[inline]
pub fn classify(id: CobId) -> CobKind {
    let raw = id.raw();
    let function = raw & 0x780;
    let node = (raw & 0x7F) as u8;
    if raw == NMT {
        return CobKind::Nmt;
    }
    if raw == SYNC {
        return CobKind::Sync;
    }
    let Ok(node) = NodeId::new(node) else { return CobKind::Other };
    match function {
        0x080 => CobKind::Emcy(node),
        0x180 => CobKind::Tpdo(1, node),
        0x280 => CobKind::Tpdo(2, node),
        0x380 => CobKind::Tpdo(3, node),
        0x480 => CobKind::Tpdo(4, node),
        0x200 => CobKind::Rpdo(1, node),
        0x300 => CobKind::Rpdo(2, node),
        0x400 => CobKind::Rpdo(3, node),
        0x500 => CobKind::Rpdo(4, node),
        0x580 => CobKind::SdoTx(node),
        0x600 => CobKind::SdoRx(node),
        0x700 => CobKind::Heartbeat(node),
        _ => CobKind::Other,
    }
}

pub fn sdo_rx(node: NodeId) -> CobId {
    CobId::new(SDO_RX_BASE + u16::from(node.get())).expect("11-bit")
}

pub fn sdo_tx(node: NodeId) -> CobId {
    CobId::new(SDO_TX_BASE + u16::from(node.get())).expect("11-bit")
}

pub fn heartbeat(node: NodeId) -> CobId {
    CobId::new(HEARTBEAT_BASE + u16::from(node.get())).expect("11-bit")
}

pub fn emcy(node: NodeId) -> CobId {
    CobId::new(EMCY_BASE + u16::from(node.get())).expect("11-bit")
}

/// The default COB-ID of TPDO `n` (1..=4) of a node.
pub fn tpdo(n: u8, node: NodeId) -> CobId {
    CobId::new(TPDO_BASE[usize::from(n - 1)] + u16::from(node.get())).expect("11-bit")
}

/// The default COB-ID of RPDO `n` (1..=4) of a node.
pub fn rpdo(n: u8, node: NodeId) -> CobId {
    CobId::new(RPDO_BASE[usize::from(n - 1)] + u16::from(node.get())).expect("11-bit")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn predefined_connection_set() {
        let n = |x| NodeId::new(x).unwrap();
        let c = |x| classify(CobId::new(x).unwrap());
        assert_eq!(c(0x000), CobKind::Nmt);
        assert_eq!(c(0x080), CobKind::Sync);
        assert_eq!(c(0x081), CobKind::Emcy(n(1)));
        assert_eq!(c(0x1FF), CobKind::Tpdo(1, n(127)));
        assert_eq!(c(0x482), CobKind::Tpdo(4, n(2)));
        assert_eq!(c(0x203), CobKind::Rpdo(1, n(3)));
        assert_eq!(c(0x584), CobKind::SdoTx(n(4)));
        assert_eq!(c(0x604), CobKind::SdoRx(n(4)));
        assert_eq!(c(0x705), CobKind::Heartbeat(n(5)));
        assert_eq!(c(0x700), CobKind::Other);
        assert_eq!(c(0x7E5), CobKind::Other); // LSS is not ours
        assert_eq!(tpdo(2, n(3)).raw(), 0x283);
        assert_eq!(rpdo(1, n(4)).raw(), 0x204);
    }
}
