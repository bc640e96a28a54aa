//! The DCF writer: a device configuration file (CiA 306) with the values actually read
//! from a drive as `ParameterValue`, readable by our own EDS/DCF reader.

use std::collections::BTreeMap;
use std::fmt::Write;

use super::dictionary::{Access, Entry, ObjectDictionary, ObjectKind, ValueExpr};
use super::value::{DataType, Value};
use crate::wire::{NodeId, ObjectIndex};

fn value_text(v: &Value, t: DataType) -> String {
    match (v, t) {
        (Value::Unsigned(x), _) => format!("0x{x:X}"),
        (Value::Signed(x), _) => x.to_string(),
        (Value::Real(x), _) => x.to_string(),
        (Value::Text(s), _) => s.clone(),
        (Value::Bytes(b), DataType::UnicodeString) if unicode_text(b).is_some() => unicode_text(b).expect("checked"),
        (Value::Bytes(b), _) => b.iter().map(|x| format!("{x:02X}")).collect(),
    }
}

/// UTF-16LE bytes as text, if they are (a UNICODE_STRING is written as its text, as it is read).
fn unicode_text(b: &[u8]) -> Option<String> {
    if !b.len().is_multiple_of(2) {
        return None;
    }
    let units: Vec<u16> = b.chunks_exact(2).map(|c| u16::from_le_bytes([c[0], c[1]])).collect();
    String::from_utf16(&units).ok().filter(|s| !s.contains('\n') && !s.contains('\r'))
}

/// A dummy entry made from `[DummyUsage]` (`DummyNNNN`): written back there, not as an
/// object of its own.
fn is_dummy(o: &super::dictionary::Object) -> bool {
    o.kind == ObjectKind::DefType && o.name.eq_ignore_ascii_case(&format!("Dummy{:04X}", o.index))
}

/// The object lists of CiA 306: the three objects CiA 301 makes mandatory, the
/// manufacturer segment 0x2000-0x5FFF, and the rest (data type definitions, communication
/// and device profile). Dummy entries are in `[DummyUsage]`, in no list.
fn object_lists(od: &ObjectDictionary) -> [(&'static str, Vec<u16>); 3] {
    let ids = || od.objects.values().filter(|o| !is_dummy(o)).map(|o| o.index);
    let mandatory = |i: u16| matches!(i, 0x1000 | 0x1001 | 0x1018);
    [
        ("MandatoryObjects", ids().filter(|&i| mandatory(i)).collect()),
        ("OptionalObjects", ids().filter(|&i| !mandatory(i) && !(0x2000..0x6000).contains(&i)).collect()),
        ("ManufacturerObjects", ids().filter(|&i| (0x2000..0x6000).contains(&i)).collect()),
    ]
}

fn expr_text(e: &ValueExpr, t: DataType) -> String {
    if e.plus_node_id { e.to_string() } else { value_text(&e.value, t) }
}

fn entry_keys(s: &mut String, e: &Entry, value: Option<&Value>) {
    let _ = writeln!(s, "DataType=0x{:04X}", e.data_type.code());
    let _ = writeln!(s, "AccessType={}", e.access.as_str());
    if let Some(d) = &e.default {
        let _ = writeln!(s, "DefaultValue={}", expr_text(d, e.data_type));
    }
    if let Some(l) = &e.low {
        let _ = writeln!(s, "LowLimit={}", expr_text(l, e.data_type));
    }
    if let Some(h) = &e.high {
        let _ = writeln!(s, "HighLimit={}", expr_text(h, e.data_type));
    }
    let _ = writeln!(s, "PDOMapping={}", u8::from(e.pdo_mappable));
    if let Some(v) = value {
        let _ = writeln!(s, "ParameterValue={}", value_text(v, e.data_type));
    }
}

/// A DCF for `node`: the dictionary's objects, each entry with the value read from the
/// drive where there is one.
pub fn write(
    od: &ObjectDictionary,
    node: NodeId,
    node_name: &str,
    bitrate_kbit: u32,
    values: &BTreeMap<ObjectIndex, Value>,
) -> String {
    let mut s = String::new();
    let _ =
        writeln!(s, "; Device configuration file written by morphd commission: the values read back from the drive.");
    let _ = writeln!(
        s,
        "[FileInfo]\nFileName={node_name}.dcf\nFileVersion=1\nFileRevision=0\nEDSVersion=4.0\nCreatedBy=morphd\n"
    );
    let d = &od.device;
    let _ = writeln!(
        s,
        "[DeviceInfo]\nVendorName={}\nVendorNumber=0x{:08X}\nProductName={}",
        d.vendor_name,
        d.vendor_number.unwrap_or(0),
        d.product_name
    );
    if let Some(p) = d.product_number {
        let _ = writeln!(s, "ProductNumber=0x{p:08X}");
    }
    let _ =
        writeln!(s, "\n[DeviceComissioning]\nNodeID={}\nNodeName={node_name}\nBaudrate={bitrate_kbit}\n", node.get());
    let dummies: Vec<u16> = od.objects.values().filter(|o| is_dummy(o)).map(|o| o.index).collect();
    if !dummies.is_empty() {
        let _ = writeln!(s, "[DummyUsage]");
        for d in &dummies {
            let _ = writeln!(s, "Dummy{d:04X}=1");
        }
        s.push('\n');
    }
    for (section, ids) in object_lists(od) {
        let _ = writeln!(s, "[{section}]\nSupportedObjects={}", ids.len());
        for (i, id) in ids.iter().enumerate() {
            let _ = writeln!(s, "{}=0x{id:04X}", i + 1);
        }
        s.push('\n');
    }
    for o in od.objects.values().filter(|o| !is_dummy(o)) {
        let _ = writeln!(s, "[{:04X}]\nParameterName={}", o.index, o.name);
        match o.kind {
            ObjectKind::Var | ObjectKind::Domain | ObjectKind::DefType => {
                let _ = writeln!(s, "ObjectType=0x{:X}", o.kind.code());
                let e = &o.entries[&0];
                entry_keys(&mut s, e, values.get(&e.index));
                s.push('\n');
            }
            ObjectKind::Array | ObjectKind::Record | ObjectKind::DefStruct => {
                let _ = writeln!(s, "ObjectType=0x{:X}\nSubNumber={}\n", o.kind.code(), o.entries.len());
                for e in o.entries.values() {
                    let _ =
                        writeln!(s, "[{:04X}sub{:X}]\nParameterName={}\nObjectType=0x7", o.index, e.index.sub, e.name);
                    entry_keys(&mut s, e, values.get(&e.index));
                    s.push('\n');
                }
            }
        }
    }
    s
}

/// The entries worth reading back for a DCF: readable, and not command objects whose
/// read value means nothing (store/restore).
pub fn readable_entries(od: &ObjectDictionary) -> impl Iterator<Item = &Entry> {
    od.entries().filter(|e| e.access != Access::WriteOnly && !matches!(e.index.index, 0x1010 | 0x1011))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn our_reader_reads_what_we_write() {
        let od = crate::od::epos2();
        let node = NodeId::new(2).unwrap();
        let mut values = BTreeMap::new();
        values.insert(ObjectIndex::new(0x60F6, 1), Value::Signed(359));
        values.insert(ObjectIndex::new(0x1008, 0), Value::Text("EPOS2".into()));
        values.insert(ObjectIndex::new(0x607D, 1), Value::Signed(-12288));
        let text = write(&od, node, "act2", 1000, &values);
        let back = crate::od::eds::parse(&text, "act2.dcf").unwrap();
        assert_eq!(back.node_id, Some(2));
        let pv = |i, s| back.entry(ObjectIndex::new(i, s)).unwrap().parameter_value.as_ref().map(|e| e.value.clone());
        assert_eq!(pv(0x60F6, 1), Some(Value::Signed(359)));
        assert_eq!(pv(0x1008, 0), Some(Value::Text("EPOS2".into())));
        assert_eq!(pv(0x607D, 1), Some(Value::Signed(-12288)));
        assert_eq!(pv(0x60F6, 2), None);
        assert_eq!(back.objects.len(), od.objects.len());
        assert_eq!(
            back.entry(ObjectIndex::new(0x1800, 1)).unwrap().default,
            od.entry(ObjectIndex::new(0x1800, 1)).unwrap().default
        );
    }
}
