//! A passive decoder: one line of text for any frame, for `morphd monitor` and replays.
//! Object names come from a dictionary when one is given.

use super::cob::{self, CobKind};
use super::emcy::Emcy;
use super::nmt::{NmtCommand, NmtState};
use super::sdo::{AbortCode, wire};
use super::{Frame, ObjectIndex};
use crate::od::{ObjectDictionary, objects};

fn name(od: Option<&ObjectDictionary>, at: ObjectIndex) -> String {
    match od.and_then(|od| od.entry(at)) {
        Some(e) => format!("{at} {}", e.name),
        None => at.to_string(),
    }
}

/// The unit of an object's value as the EPOS2 gives it (its firmware specification's
/// units), for the objects a commissioning engineer reads most; none for the rest.
fn unit_of(at: ObjectIndex) -> Option<&'static str> {
    Some(match (at.index, at.sub) {
        (0x6064 | 0x607A | 0x6062 | 0x60F4 | 0x6065 | 0x6067 | 0x607C, _) => "counts",
        (0x606C | 0x6069 | 0x606B | 0x6081 | 0x607F | 0x6080 | 0x60FF, _) => "rpm",
        (0x6083..=0x6085, _) => "rpm/s",
        (0x6078 | 0x6071 | 0x2030, _) => "mA",
        (0x6068 | 0x1017, _) => "ms",
        (0x207C, 1..=2) => "mV",
        (0x6410, 1 | 4) => "mA",
        (0x6410, 5) => "ms",
        _ => return None,
    })
}

/// The value of `at` in `bytes` (an expedited transfer's data, up to 4 bytes), decoded
/// by its type in the dictionary and shown with its unit and the raw bytes:
/// `5000 rpm (88 13)`; the raw bytes alone when the type is not known or does not fit.
fn value_of(od: Option<&ObjectDictionary>, at: ObjectIndex, bytes: &[u8]) -> String {
    let raw = hex(bytes);
    let Some(e) = od.and_then(|od| od.entry(at)) else { return raw };
    let Some(n) = e.data_type.size() else { return raw };
    if !e.data_type.is_numeric() || n > bytes.len() {
        return raw;
    }
    match crate::od::Value::from_bytes(e.data_type, &bytes[..n]) {
        Ok(v) => {
            let word = at == objects::STATUSWORD || at == objects::CONTROLWORD;
            let shown = match v.as_i128() {
                Some(w) if word => format!("0x{w:04X}"),
                _ => v.to_string(),
            };
            match unit_of(at) {
                Some(u) => format!("{shown} {u} ({raw})"),
                None => format!("{shown} ({raw})"),
            }
        }
        Err(_) => raw,
    }
}

/// Whether a frame concerns `node` (`monitor --node`): its PDOs, SDOs, EMCY and
/// heartbeat, and NMT commands to it or to all nodes; not SYNC.
pub fn concerns(frame: &Frame, node: super::NodeId) -> bool {
    match cob::classify(frame.id()) {
        CobKind::Nmt => NmtCommand::decode(frame.data()).is_some_and(|(_, n)| n.is_none_or(|n| n == node)),
        CobKind::Emcy(n)
        | CobKind::Tpdo(_, n)
        | CobKind::Rpdo(_, n)
        | CobKind::SdoRx(n)
        | CobKind::SdoTx(n)
        | CobKind::Heartbeat(n) => n == node,
        CobKind::Sync | CobKind::Other => false,
    }
}

fn hex(data: &[u8]) -> String {
    data.iter().map(|b| format!("{b:02X}")).collect::<Vec<_>>().join(" ")
}

/// Describes an SDO frame; `request` is true for client -> server.
fn sdo(data: &[u8], request: bool, od: Option<&ObjectDictionary>) -> String {
    if data.len() != 8 {
        return format!("malformed ({} bytes, 8 expected): {}", data.len(), hex(data));
    }
    let p: [u8; 8] = data.try_into().expect("8 bytes");
    let at = wire::object_of(&p);
    let expedited = wire::expedited_data(&p);
    let sized = p[0] & 0x01 != 0;
    let size = u32::from_le_bytes([p[4], p[5], p[6], p[7]]);
    let seg = || {
        let n = 7 - ((p[0] >> 1) & 7) as usize;
        let last = if p[0] & 1 != 0 { ", last" } else { "" };
        format!("toggle {}{last}: {}", (p[0] >> 4) & 1, hex(&p[1..1 + n]))
    };
    use wire::{ClientCommand as Cc, ServerCommand as Sc};
    let segmented = |what: &str| {
        format!("{what} {} (segmented, {} bytes)", name(od, at), if sized { size.to_string() } else { "?".into() })
    };
    if request {
        match Cc::of(p[0]) {
            Cc::Abort => format!("abort {} {}", name(od, at), AbortCode(size)),
            Cc::InitiateDownload if expedited.is_some() => {
                format!("write {} = {}", name(od, at), value_of(od, at, expedited.unwrap_or_default()))
            }
            Cc::InitiateDownload => segmented("write"),
            Cc::InitiateUpload => format!("read {}", name(od, at)),
            Cc::UploadSegment => format!("upload segment request, toggle {}", (p[0] >> 4) & 1),
            Cc::DownloadSegment => format!("download segment, {}", seg()),
            Cc::BlockUpload | Cc::BlockDownload | Cc::Reserved => {
                format!("command 0x{:02X} (block transfer or reserved): {}", p[0], hex(data))
            }
        }
    } else {
        match Sc::of(p[0]) {
            Sc::Abort => format!("abort {} {}", name(od, at), AbortCode(size)),
            Sc::InitiateDownload => format!("write {} ok", name(od, at)),
            Sc::InitiateUpload if expedited.is_some() => {
                format!("read {} = {}", name(od, at), value_of(od, at, expedited.unwrap_or_default()))
            }
            Sc::InitiateUpload => segmented("read"),
            Sc::UploadSegment => format!("upload segment, {}", seg()),
            Sc::DownloadSegment => format!("download segment ok, toggle {}", (p[0] >> 4) & 1),
            Sc::BlockUpload | Sc::BlockDownload | Sc::Reserved => {
                format!("command 0x{:02X} (block transfer or reserved): {}", p[0], hex(data))
            }
        }
    }
}

/// PDO mappings to decode with: (TPDO or RPDO, PDO number, mapping).
#[derive(Debug, Clone, Default)]
pub struct PdoMaps {
    pub maps: Vec<(super::pdo::Direction, u8, super::pdo::PdoMap)>,
}

impl PdoMaps {
    fn decode(&self, dir: super::pdo::Direction, k: u8, data: &[u8], od: Option<&ObjectDictionary>) -> Option<String> {
        let (_, _, map) = self.maps.iter().find(|(d, n, _)| *d == dir && *n == k)?;
        let values = map.decode(data).ok()?;
        let parts: Vec<String> = values
            .iter()
            .map(|(o, v)| {
                let name = od.and_then(|od| od.entry(*o)).map_or_else(|| o.to_string(), |e| e.name.clone());
                match v.as_i128() {
                    Some(_) if *o == objects::STATUSWORD && v.as_u16().is_some() => {
                        let w = v.as_u16().expect("checked");
                        format!("{name} 0x{w:04X} ({})", crate::cia402::State::from_statusword(w))
                    }
                    Some(w) if *o == objects::CONTROLWORD => format!("{name} 0x{w:04X}"),
                    _ => match unit_of(*o) {
                        Some(u) => format!("{name} {v} {u}"),
                        None => format!("{name} {v}"),
                    },
                }
            })
            .collect();
        Some(parts.join(", "))
    }
}

/// One line describing a frame.
pub fn describe(frame: &Frame, od: Option<&ObjectDictionary>) -> String {
    describe_with(frame, od, &PdoMaps::default())
}

/// One line describing a frame, decoding PDOs whose mapping is known.
pub fn describe_with(frame: &Frame, od: Option<&ObjectDictionary>, pdos: &PdoMaps) -> String {
    use super::pdo::Direction;
    let d = frame.data();
    if frame.is_remote() {
        return format!("remote request on {}", frame.id());
    }
    match cob::classify(frame.id()) {
        CobKind::Nmt => match NmtCommand::decode(d) {
            Some((c, Some(n))) => format!("NMT {c} node {n}"),
            Some((c, None)) => format!("NMT {c} all nodes"),
            None => format!("NMT malformed: {}", hex(d)),
        },
        CobKind::Sync => "SYNC".to_string(),
        CobKind::Emcy(node) => match Emcy::decode(node, d) {
            Ok(e) => e.to_string(),
            Err(e) => e.to_string(),
        },
        CobKind::Tpdo(k, node) => match pdos.decode(Direction::Tpdo, k, d, od) {
            Some(text) => format!("node {node} TPDO{k}: {} = {text}", hex(d)),
            None => format!("node {node} TPDO{k}: {}", hex(d)),
        },
        CobKind::Rpdo(k, node) => match pdos.decode(Direction::Rpdo, k, d, od) {
            Some(text) => format!("node {node} RPDO{k}: {} = {text}", hex(d)),
            None => format!("node {node} RPDO{k}: {}", hex(d)),
        },
        CobKind::SdoRx(node) => format!("node {node} SDO request: {}", sdo(d, true, od)),
        CobKind::SdoTx(node) => format!("node {node} SDO reply: {}", sdo(d, false, od)),
        CobKind::Heartbeat(node) => match NmtState::from_heartbeat(d) {
            Some(NmtState::BootUp) => format!("node {node} boot-up"),
            Some(s) => format!("node {node} heartbeat: {s}"),
            None => format!("node {node} heartbeat malformed: {}", hex(d)),
        },
        CobKind::Other => format!("{}: {}", frame.id(), hex(d)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lines_for_each_kind() {
        let od = crate::od::epos2();
        let f = |id, d: &[u8]| describe(&Frame::internal(id, d), Some(&od));
        assert_eq!(f(0x000, &[0x01, 0x02]), "NMT start node 2");
        assert_eq!(f(0x080, &[]), "SYNC");
        assert!(f(0x081, &[0x11, 0x86, 0x20, 0, 0, 0, 0, 0]).contains("following error"));
        assert_eq!(f(0x701, &[0x05]), "node 1 heartbeat: operational");
        assert_eq!(f(0x701, &[0x00]), "node 1 boot-up");
        assert_eq!(
            f(0x601, &[0x40, 0xF6, 0x60, 0x01, 0, 0, 0, 0]),
            "node 1 SDO request: read 0x60F6:01 Current Regulator P-Gain"
        );
        assert_eq!(
            f(0x581, &[0x4B, 0xF6, 0x60, 0x01, 0x67, 0x01, 0, 0]),
            "node 1 SDO reply: read 0x60F6:01 Current Regulator P-Gain = 359 (67 01)"
        );
        // Decoded by its type (UNSIGNED32), with its unit: 0x1388 little-endian is 5000 rpm.
        assert_eq!(
            f(0x601, &[0x23, 0x81, 0x60, 0x00, 0x88, 0x13, 0, 0]),
            "node 1 SDO request: write 0x6081:00 Profile Velocity = 5000 rpm (88 13 00 00)"
        );
        assert_eq!(
            f(0x581, &[0x4B, 0x41, 0x60, 0x00, 0x37, 0x06, 0, 0]),
            "node 1 SDO reply: read 0x6041:00 Statusword = 0x0637 (37 06)"
        );
        // An object the dictionary does not have: the bytes.
        assert_eq!(f(0x581, &[0x4B, 0x00, 0x50, 0x00, 0x37, 0x06, 0, 0]), "node 1 SDO reply: read 0x5000:00 = 37 06");
        let n = |k| crate::canopen::NodeId::new(k).unwrap();
        assert!(concerns(&Frame::internal(0x582, &[0; 8]), n(2)) && !concerns(&Frame::internal(0x582, &[0; 8]), n(3)));
        assert!(concerns(&Frame::internal(0x000, &[0x80, 0x00]), n(3)), "NMT to all nodes");
        assert!(!concerns(&Frame::internal(0x000, &[0x80, 0x02]), n(3)));
        assert!(!concerns(&Frame::internal(0x080, &[]), n(3)), "SYNC is no node's");
        let abort = f(0x581, &[0x80, 0xF9, 0x60, 0x01, 0x31, 0x00, 0x09, 0x06]);
        assert!(abort.contains("abort 0x60F9:01") && abort.contains("too high"), "{abort}");
        assert_eq!(f(0x182, &[1, 2]), "node 2 TPDO1: 01 02");
        let maps = PdoMaps {
            maps: vec![(crate::canopen::pdo::Direction::Tpdo, 1, crate::daemon::plan::feedback_map(&od).unwrap())],
        };
        let line =
            describe_with(&Frame::internal(0x182, &[0x37, 0x06, 0x00, 0x10, 0, 0, 0xBE, 0x0A]), Some(&od), &maps);
        assert_eq!(
            line,
            "node 2 TPDO1: 37 06 00 10 00 00 BE 0A = Statusword 0x0637 (operation enabled), Position Actual Value 4096 counts, Analog Input 1 2750 mV"
        );
        // A frame that does not fit the mapping is shown raw.
        assert_eq!(describe_with(&Frame::internal(0x182, &[1]), Some(&od), &maps), "node 2 TPDO1: 01");
    }
}
