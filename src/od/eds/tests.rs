//! Tests of the EDS reader, on the shipped EPOS2 file and on small broken files.

use super::*;

fn header(objects: &[u16]) -> String {
    let mut s = String::from("[OptionalObjects]\n");
    s += &format!("SupportedObjects={}\n", objects.len());
    for (i, o) in objects.iter().enumerate() {
        s += &format!("{}=0x{o:04X}\n", i + 1);
    }
    s
}

fn one_var(body: &str) -> String {
    format!("{}[2000]\nParameterName=Test\nObjectType=0x7\n{body}", header(&[0x2000]))
}

fn err_of(text: &str) -> EdsError {
    parse(text, "t.eds").expect_err("must be refused")
}

#[test]
fn shipped_epos2_has_the_objects_and_limits_the_project_uses() {
    let od = crate::od::epos2();
    assert_eq!(od.device.vendor_number, Some(0xFB));
    let dev = od.entry(ObjectIndex::new(0x1000, 0)).unwrap();
    assert_eq!(dev.default.as_ref().unwrap().value, Value::Unsigned(0x0002_0192));
    for index in [
        0x1000, 0x1001, 0x1003, 0x1008, 0x1010, 0x1011, 0x1017, 0x1018, 0x1400, 0x1401, 0x1402, 0x1403, 0x1600, 0x1601,
        0x1602, 0x1603, 0x1800, 0x1801, 0x1802, 0x1803, 0x1A00, 0x1A01, 0x1A02, 0x1A03, 0x6040, 0x6041, 0x6060, 0x6061,
        0x6064, 0x606C, 0x6078, 0x607A, 0x607D, 0x6065, 0x6081, 0x6083, 0x6084, 0x6085, 0x6402, 0x6410, 0x2210, 0x207C,
        0x60F6, 0x60F9, 0x60FB,
    ] {
        assert!(od.object(index).is_some(), "0x{index:04X} missing");
    }
    // As maxon's EPOS2 EDS declares them: P, I, D gains INTEGER16 without limits (morphd
    // refuses a negative gain itself), the feedforward factors UNSIGNED16.
    for (index, subs) in [(0x60F6u16, 1..=2u8), (0x60F9, 1..=2), (0x60FB, 1..=3)] {
        for sub in subs {
            let e = od.entry(ObjectIndex::new(index, sub)).unwrap();
            assert_eq!(e.data_type, DataType::Integer16, "{}", e.index);
            assert_eq!((e.low.clone(), e.high.clone()), (None, None), "{}", e.index);
            assert!(e.access.writable());
        }
    }
    for (index, sub) in [(0x60F9u16, 4u8), (0x60F9, 5), (0x60FB, 4), (0x60FB, 5)] {
        assert_eq!(od.entry(ObjectIndex::new(index, sub)).unwrap().data_type, DataType::Unsigned16);
    }
    // What an EPOS2 has and has not, as in maxon's file.
    assert!(od.object(0x605A).is_none(), "an EPOS2 has no quick stop option code");
    for index in [0x60FF, 0x206B, 0x2030, 0x2081] {
        assert!(od.object(index).is_some(), "0x{index:04X} missing");
    }
    let window = od.entry(ObjectIndex::new(0x6067, 0)).unwrap();
    assert_eq!(window.default.as_ref().unwrap().value, Value::Unsigned(0xFFFF_FFFF), "window off by default");
    let tpdo1 = od.entry(ObjectIndex::new(0x1800, 1)).unwrap().default.clone().unwrap();
    assert_eq!(tpdo1.resolve(DataType::Unsigned32, 5).unwrap(), Value::Unsigned(0x4000_0185));
    let vendor = od.entry(ObjectIndex::new(0x1018, 1)).unwrap();
    assert_eq!(vendor.default.as_ref().unwrap().value, Value::Unsigned(0xFB));
    let name = od.entry(ObjectIndex::new(0x1008, 0)).unwrap();
    assert_eq!(name.default.as_ref().unwrap().value, Value::Text("EPOS2".into()));
    // 0x207C is written with CompactSubObj: two INTEGER16 inputs, mappable.
    let ai = od.object(0x207C).unwrap();
    assert_eq!(ai.entries.len(), 3);
    let ai1 = &ai.entries[&1];
    assert_eq!(ai1.name, "Analog Input 1");
    assert_eq!(ai1.data_type, DataType::Integer16);
    assert!(ai1.pdo_mappable);
    assert_eq!(ai.entries[&0].default.as_ref().unwrap().value, Value::Unsigned(2));
}

#[test]
fn node_id_expressions_in_both_orders() {
    for text in ["$NODEID+0x180", "0x180+$NODEID", "$NODEID + 384"] {
        let od = parse(&one_var(&format!("DataType=0x0007\nAccessType=rw\nDefaultValue={text}\n")), "t").unwrap();
        let e = od.entry(ObjectIndex::new(0x2000, 0)).unwrap();
        assert_eq!(
            e.default.as_ref().unwrap().resolve(DataType::Unsigned32, 5).unwrap(),
            Value::Unsigned(0x185),
            "{text}"
        );
    }
    let e = err_of(&one_var("DataType=0x0007\nAccessType=rw\nDefaultValue=$NODEID*2\n"));
    assert!(matches!(e.kind, EdsErrorKind::BadNodeIdExpression(_)), "{e}");
}

#[test]
fn malformed_limit_names_section_key_and_line() {
    let e = err_of(&one_var("DataType=0x0006\nAccessType=rw\nLowLimit=0\nHighLimit=0x7FFG\n"));
    assert_eq!(e.section.as_deref(), Some("2000"));
    assert_eq!(e.key.as_deref(), Some("HighLimit"));
    assert_eq!(e.line, 10);
    let msg = e.to_string();
    assert!(msg.starts_with("t.eds:10: [2000] HighLimit:"), "{msg}");
    assert!(msg.contains("0x7FFG"), "{msg}");
}

#[test]
fn limit_that_does_not_fit_the_type_is_refused_not_truncated() {
    let e = err_of(&one_var("DataType=0x0005\nAccessType=rw\nHighLimit=300\n"));
    assert!(e.to_string().contains("does not fit UNSIGNED8"), "{e}");
}

#[test]
fn unknown_data_type_is_an_error() {
    // 0x000E and 0x0030 are reserved by CiA 301 (0x0040 and above: `FOREIGN_TYPES`).
    let e = err_of(&one_var("DataType=0x0030\nAccessType=rw\n"));
    assert_eq!(e.kind, EdsErrorKind::UnknownDataType(0x30));
    assert!(matches!(err_of(&one_var("DataType=0x000E\nAccessType=rw\n")).kind, EdsErrorKind::UnknownDataType(0xE)));
    assert_eq!(e.key.as_deref(), Some("DataType"));
}

#[test]
fn other_refusals() {
    type Check = fn(&EdsErrorKind) -> bool;
    let cases: &[(&str, Check)] = &[
        ("DataType=0x0007\nAccessType=rx\n", |k| matches!(k, EdsErrorKind::UnknownAccessType(_))),
        ("DataType=0x0007\n", |k| matches!(k, EdsErrorKind::MissingKey)),
        ("DataType=0x0007\nAccessType=rw\nPDOMapping=yes\n", |k| matches!(k, EdsErrorKind::BadPdoMapping(_))),
        ("DataType=0x0007\nAccessType=rw\nColour=blue\n", |k| matches!(k, EdsErrorKind::UnknownKey)),
        ("DataType=0x0006\nAccessType=rw\nLowLimit=10\nHighLimit=5\n", |k| {
            matches!(k, EdsErrorKind::LimitOrder { .. })
        }),
        ("DataType=0x0006\nAccessType=rw\nDefaultValue=20\nHighLimit=5\n", |k| {
            matches!(k, EdsErrorKind::DefaultOutsideLimits { .. })
        }),
        ("DataType=0x0006\nAccessType=rw\nDefaultValue=70000\n", |k| matches!(k, EdsErrorKind::BadValue(_))),
    ];
    for (body, expect) in cases {
        let e = err_of(&one_var(body));
        assert!(expect(&e.kind), "{body:?} gave {e}");
    }
}

#[test]
fn structure_errors() {
    // SubNumber on an ARRAY with neither sub sections nor CompactSubObj is still read
    // (empty); a sub section whose object has no section is an error.
    let e = err_of(&format!(
        "{}[2001sub0]\nParameterName=x\nDataType=0x0005\nAccessType=ro\n",
        one_var("DataType=0x0005\nAccessType=ro\n")
    ));
    assert!(matches!(e.kind, EdsErrorKind::MissingSection(ref s) if s == "2001"), "{e}");
    // Not INI at all.
    let e = err_of("[OptionalObjects]\nthis is not ini\n");
    assert_eq!(e.line, 2);
    // An object-like section CiA 306 does not name.
    let e = err_of(&format!("{}[2000sub]\nParameterName=x\n", one_var("DataType=0x0005\nAccessType=ro\n")));
    assert_eq!(e.kind, EdsErrorKind::UnknownSection);
    assert_eq!(e.section.as_deref(), Some("2000sub"));
}

fn loaded(text: &str) -> Loaded {
    parse_checked(text, "t.eds").unwrap_or_else(|e| panic!("refused: {e}"))
}

#[test]
fn foreign_sections_are_skipped_with_a_warning_naming_them() {
    let text = format!(
        "[ToolInfos]\nEPOS Studio=2.0\n[PreDefines]\nA=1\nB=2\n[DeviceCommissioning]\nNodeID=5\n{}",
        one_var("DataType=0x0005\nAccessType=ro\n")
    );
    let l = loaded(&text);
    assert!(l.od.object(0x2000).is_some());
    let sections: Vec<_> = l.warnings.iter().map(|w| w.section.clone().unwrap()).collect();
    assert_eq!(sections, ["ToolInfos", "PreDefines", "DeviceCommissioning"]);
    assert_eq!(l.warnings[0].line, 1);
    assert!(l.warnings[1].message.contains("2 key(s)"), "{}", l.warnings[1]);
    assert!(l.warnings[2].message.contains("[DeviceComissioning]"), "{}", l.warnings[2]);
    // The misspelt section's NodeID is not taken for the commissioned one.
    assert_eq!(l.od.node_id, None);
    assert!(l.warnings[0].to_string().starts_with("t.eds:1: [ToolInfos] warning:"), "{}", l.warnings[0]);
}

#[test]
fn data_type_definitions_dummy_usage_and_object_types_5_and_6() {
    let text = format!(
        "[DummyUsage]\nDummy0001=0\nDummy0002=1\nDummy0005=1\nDummy0007=1\n{}\
         [0007]\nParameterName=UNSIGNED32\nObjectType=0x5\nDataType=0x0007\nAccessType=ro\nDefaultValue=32\n\
         [0020]\nParameterName=PDO_COMM_PAR\nObjectType=0x6\nSubNumber=1\n\
         [0020sub0]\nParameterName=n\nObjectType=0x5\nDataType=0x0005\nAccessType=ro\nDefaultValue=1\n",
        header(&[0x0007, 0x0020])
    );
    let l = loaded(&text);
    let od = &l.od;
    assert_eq!(od.object(0x0007).unwrap().kind, ObjectKind::DefType);
    assert_eq!(od.object(0x0007).unwrap().name, "UNSIGNED32", "the file's own definition is kept");
    assert_eq!(od.object(0x0020).unwrap().kind, ObjectKind::DefStruct);
    // Dummies 0002 and 0005 created; 0001 is not used.
    let d = od.entry(ObjectIndex::new(0x0002, 0)).unwrap();
    assert_eq!((d.data_type, d.access, d.pdo_mappable), (DataType::Integer8, Access::Const, true));
    assert_eq!(od.entry(ObjectIndex::new(0x0005, 0)).unwrap().data_type, DataType::Unsigned8);
    assert!(od.object(0x0001).is_none());
    assert!(l.warnings.is_empty(), "{:?}", l.warnings);
    for bad in ["[DummyUsage]\nDummy0009=1\n", "[DummyUsage]\nDummy0002=yes\n", "[DummyUsage]\nFoo=1\n"] {
        let e = err_of(bad);
        assert_eq!(e.section.as_deref(), Some("DummyUsage"), "{bad:?}: {e}");
    }
}

#[test]
fn every_basic_type_pdo_mapping_as_a_number_and_signed_hexadecimal() {
    for (code, t) in [
        ("0x0010", DataType::Integer24),
        ("0x0012", DataType::Integer40),
        ("0x0013", DataType::Integer48),
        ("0x0014", DataType::Integer56),
        ("0x0016", DataType::Unsigned24),
        ("0x0018", DataType::Unsigned40),
        ("0x0019", DataType::Unsigned48),
        ("0x001A", DataType::Unsigned56),
        ("0x0011", DataType::Real64),
        ("0x000C", DataType::TimeOfDay),
        ("0x000D", DataType::TimeDifference),
        ("0x000B", DataType::UnicodeString),
    ] {
        let l = loaded(&one_var(&format!("DataType={code}\nAccessType=rw\nPDOMapping=0x0\n")));
        let e = l.od.entry(ObjectIndex::new(0x2000, 0)).unwrap();
        assert_eq!(e.data_type, t, "{code}");
        assert!(!e.pdo_mappable);
    }
    let l = loaded(&one_var("DataType=0x0003\nAccessType=rw\nPDOMapping=0x1\nDefaultValue=0xFFFF\n"));
    let e = l.od.entry(ObjectIndex::new(0x2000, 0)).unwrap();
    assert!(e.pdo_mappable);
    assert_eq!(e.default.as_ref().unwrap().value, Value::Signed(-1), "maxon's INTEGER16 0xFFFF is -1");
    let e = err_of(&one_var("DataType=0x0003\nAccessType=rw\nPDOMapping=2\n"));
    assert!(matches!(e.kind, EdsErrorKind::BadPdoMapping(_)), "{e}");
}

#[test]
fn byte_order_mark_and_latin_1_are_read() {
    let text = one_var("DataType=0x0005\nAccessType=ro\n");
    let l = loaded(&format!("\u{FEFF}{text}"));
    assert!(l.od.object(0x2000).is_some() && l.warnings.is_empty());
    // Bytes: a UTF-8 BOM, then a Latin-1 e-acute in a name on line 6.
    let mut bytes = b"\xEF\xBB\xBF".to_vec();
    bytes.extend(text.replace("ParameterName=Test", "ParameterName=Vitesse r\u{e9}elle").bytes());
    let latin1: Vec<u8> =
        String::from_utf8(bytes[3..].to_vec()).unwrap().chars().map(|c| u8::try_from(u32::from(c)).unwrap()).collect();
    let (text, warning) = decode(&latin1, "t.eds");
    let w = warning.expect("a warning");
    assert_eq!(w.line, 5, "{w}");
    assert!(w.message.contains("Latin-1"), "{w}");
    let od = parse_checked(&text, "t.eds").unwrap().od;
    assert_eq!(od.object(0x2000).unwrap().name, "Vitesse r\u{e9}elle");
    let (_, none) = decode(&bytes, "t.eds");
    assert!(none.is_none(), "UTF-8 with a BOM is not Latin-1");
}

#[test]
fn a_syntax_error_prints_its_line_once() {
    let e = err_of("[OptionalObjects]\nthis is not ini\n");
    let text = e.to_string();
    assert!(text.starts_with("t.eds:2:"), "{text}");
    assert_eq!(text.matches('2').count(), 1, "{text}");
}

#[test]
fn compact_sub_objects_with_values_section() {
    let text = format!(
        "{}[2000]\nParameterName=Gains\nObjectType=0x8\nCompactSubObj=3\nDataType=0x0006\nAccessType=rw\nHighLimit=100\nPDOMapping=0\n\
         [2000Value]\nNrOfEntries=1\n2=42\n",
        header(&[0x2000])
    );
    let od = parse(&text, "t").unwrap();
    let o = od.object(0x2000).unwrap();
    assert_eq!(o.entries.len(), 4);
    assert_eq!(o.entries[&3].name, "Gains 3");
    assert_eq!(o.entries[&2].default.as_ref().unwrap().value, Value::Unsigned(42));
    assert_eq!(o.entries[&1].high.as_ref().map(|h| &h.value), Some(&Value::Unsigned(100)));
    // A compact value outside the shared limit is refused.
    let bad = text.replace("2=42", "2=420");
    let e = parse(&bad, "t").unwrap_err();
    assert_eq!(e.section.as_deref(), Some("2000Value"));
    assert!(matches!(e.kind, EdsErrorKind::DefaultOutsideLimits { .. }), "{e}");
}

#[test]
fn dcf_parameter_values_and_node_id() {
    let text = format!(
        "[DeviceComissioning]\nNodeID=3\n{}",
        one_var("DataType=0x0006\nAccessType=rw\nDefaultValue=1\nParameterValue=359\n")
    );
    let od = parse(&text, "t.dcf").unwrap();
    assert_eq!(od.node_id, Some(3));
    let e = od.entry(ObjectIndex::new(0x2000, 0)).unwrap();
    assert_eq!(e.parameter_value.as_ref().unwrap().value, Value::Unsigned(359));
}

#[test]
fn hexadecimal_limits_that_cross_only_by_twos_complement_are_dropped_with_a_warning() {
    // Faulhaber's 0x6061: INTEGER8 with LowLimit=0x00, HighLimit=0xFF (0..-1 as CiA 306 reads it).
    let l = loaded(&one_var("DataType=0x0002\nAccessType=ro\nDefaultValue=1\nLowLimit=0x00\nHighLimit=0xFF\n"));
    let e = l.od.entry(ObjectIndex::new(0x2000, 0)).unwrap();
    assert_eq!((e.low.clone(), e.high.clone()), (None, None));
    assert_eq!(l.warnings.len(), 1);
    assert!(l.warnings[0].message.contains("limits are not used"), "{}", l.warnings[0]);
    assert_eq!(l.warnings[0].line, 11, "the HighLimit line");
    // Decimal limits that cross are still an error.
    let e = err_of(&one_var("DataType=0x0002\nAccessType=ro\nLowLimit=0\nHighLimit=-1\n"));
    assert!(matches!(e.kind, EdsErrorKind::LimitOrder { .. }), "{e}");
}

#[test]
fn limits_relative_to_the_node_id_are_read_and_checked_on_the_node() {
    // CANopenNode's COB-IDs: LowLimit=$NODEID+0x180, HighLimit=$NODEID+0x1FF (TPDO1 range).
    let l = loaded(&one_var(
        "DataType=0x0007\nAccessType=rw\nDefaultValue=$NODEID+0x180\nLowLimit=$NODEID+0x180\nHighLimit=$NODEID+0x1FF\n",
    ));
    let e = l.od.entry(ObjectIndex::new(0x2000, 0)).unwrap().clone();
    assert_eq!(e.low, Some(ValueExpr { value: Value::Unsigned(0x180), plus_node_id: true }));
    assert_eq!(e.low.as_ref().unwrap().to_string(), "$NODEID+0x180");
    // On node 5: 0x185..0x204.
    assert!(e.check(&Value::Unsigned(0x185), Some(5)).is_ok());
    let below = e.check(&Value::Unsigned(0x184), Some(5)).unwrap_err();
    assert!(below.to_string().contains("below the low limit 389"), "{below}");
    assert!(e.check(&Value::Unsigned(0x205), Some(5)).is_err());
    // For no node in particular, only literal limits apply.
    assert!(e.check(&Value::Unsigned(0x100), None).is_ok());
    // Crossed relative limits are an error like literal ones.
    let bad = err_of(&one_var("DataType=0x0007\nAccessType=rw\nLowLimit=$NODEID+0x200\nHighLimit=$NODEID+0x180\n"));
    assert!(matches!(bad.kind, EdsErrorKind::LimitOrder { .. }), "{bad}");
    // Written to a DCF and read back, the expression stays.
    let od = l.od.clone();
    let text = crate::od::dcf::write(&od, crate::wire::NodeId::new(5).unwrap(), "n5", 500, &BTreeMap::new());
    let back = parse(&text, "n5.dcf").unwrap();
    assert_eq!(back.entry(ObjectIndex::new(0x2000, 0)).unwrap().high, e.high);
}

/// The shapes of lely's `tools/coctl.dcf` and `tools/co-sdev.dcf` (written from their
/// constructs, no vendor file needed): dummies of every fixed-size type lely lists, the
/// three object lists, a UNICODE_STRING with a text default; and our own DCF of it reads
/// back with the same objects, entries and lists.
#[test]
fn lelys_dummy_usage_object_lists_and_a_unicode_text_default_load_and_round_trip() {
    let mut dummies = String::from("[DummyUsage]\n");
    for code in [1, 2, 3, 4, 5, 6, 7, 0x10, 0x12, 0x13, 0x14, 0x15, 0x16, 0x18, 0x19, 0x1A, 0x1B] {
        dummies += &format!("Dummy{code:04X}=1\n");
    }
    // 0x0017 is no data type: skipped with a warning, not refused.
    dummies += "Dummy0017=1\n";
    let text = format!(
        "{dummies}\
         [MandatoryObjects]\nSupportedObjects=2\n1=0x1000\n2=0x1001\n\
         [OptionalObjects]\nSupportedObjects=1\n1=0x1008\n\
         [ManufacturerObjects]\nSupportedObjects=1\n1=0x2000\n\
         [1000]\nParameterName=Device type\nObjectType=0x7\nDataType=0x0007\nAccessType=ro\nDefaultValue=0x00000000\n\
         [1001]\nParameterName=Error register\nObjectType=0x7\nDataType=0x0005\nAccessType=ro\n\
         [1008]\nParameterName=Manufacturer device name\nObjectType=0x7\nDataType=0x0009\nAccessType=const\nDefaultValue=lely\n\
         [2000]\nParameterName=Unicode name\nObjectType=0x7\nDataType=0x000B\nAccessType=rw\nDefaultValue=lely-ü\n"
    );
    let l = loaded(&text);
    for code in [0x10, 0x12, 0x16, 0x18, 0x1B] {
        let e = l.od.entry(ObjectIndex::new(code, 0)).unwrap_or_else(|| panic!("Dummy{code:04X}"));
        assert_eq!(e.data_type.code(), code);
    }
    assert!(l.od.object(0x0017).is_none());
    assert_eq!(l.warnings.len(), 1, "{:?}", l.warnings);
    assert!(l.warnings[0].message.contains("Dummy0017"), "{:?}", l.warnings);
    let u = l.od.entry(ObjectIndex::new(0x2000, 0)).unwrap();
    let utf16: Vec<u8> = "lely-ü".encode_utf16().flat_map(u16::to_le_bytes).collect();
    assert_eq!(u.default.as_ref().unwrap().value, Value::Bytes(utf16), "a text default, as UTF-16LE");
    // Our DCF of it: mandatory objects under [MandatoryObjects], the manufacturer's under
    // theirs, the UNICODE_STRING as its text; read back the same.
    let values = BTreeMap::from([(ObjectIndex::new(0x2000, 0), u.default.as_ref().unwrap().value.clone())]);
    let dcf = crate::od::dcf::write(&l.od, crate::wire::NodeId::new(5).unwrap(), "n5", 500, &values);
    assert!(dcf.contains("[MandatoryObjects]\nSupportedObjects=2\n1=0x1000\n2=0x1001\n"), "{dcf}");
    assert!(dcf.contains("[OptionalObjects]\nSupportedObjects=1\n1=0x1008\n"), "{dcf}");
    assert!(dcf.contains("[ManufacturerObjects]\nSupportedObjects=1\n1=0x2000\n"), "{dcf}");
    assert!(dcf.contains("ParameterValue=lely-ü\n") && dcf.contains("Baudrate=500\n"), "{dcf}");
    let back = loaded(&dcf);
    assert_eq!(back.od.objects.len(), l.od.objects.len(), "the dummies come back from its [DummyUsage]");
    assert!(back.warnings.is_empty(), "{:?}", back.warnings);
    assert_eq!(
        back.od.entry(ObjectIndex::new(0x2000, 0)).unwrap().parameter_value.as_ref().unwrap().value,
        values[&ObjectIndex::new(0x2000, 0)]
    );
}

/// What real files get wrong and loses nothing is read, each with a warning on its line:
/// list counts and lists that miss objects or name absent ones (python-canopen's e35.eds,
/// sample.eds), SubNumber against the sections, '#' comments, a manufacturer's data type,
/// a DOMAIN default that is not hex, python-canopen's own keys.
#[test]
fn what_real_files_get_wrong_is_read_with_a_warning() {
    let var = |index: u16, body: &str| format!("[{index:04X}]\nParameterName=v\nObjectType=0x7\n{body}");
    let text = format!(
        "[OptionalObjects]\nSupportedObjects=3\n1=0x2000\n2=0x2005\n#commented=1\n{}{}{}{}[2004]\nParameterName=r\nObjectType=0x9\nSubNumber=7\n[2004sub0]\nParameterName=n\nDataType=0x0005\nAccessType=ro\n",
        var(0x2000, "DataType=0x0005\nAccessType=ro\nFactor=0.1\n"),
        var(0x2001, "DataType=0x0040\nAccessType=rw\nDefaultValue=0x0\nLowLimit=3\nHighLimit=1\n"),
        var(0x2002, "DataType=0x000F\nAccessType=rw\nDefaultValue=@ABCD\n"),
        var(0x2003, "DataType=0x0007\nAccessType=rw\n"),
    );
    let l = loaded(&text);
    for index in [0x2000, 0x2001, 0x2002, 0x2003, 0x2004] {
        assert!(l.od.object(index).is_some(), "0x{index:04X}");
    }
    assert!(l.od.object(0x2005).is_none(), "listed, never described");
    assert_eq!(l.od.entry(ObjectIndex::new(0x2001, 0)).unwrap().data_type, DataType::Domain);
    assert_eq!(l.od.entry(ObjectIndex::new(0x2002, 0)).unwrap().default, None);
    let said = |what: &str| l.warnings.iter().find(|w| w.message.contains(what)).map(|w| w.line);
    assert_eq!(said("start with '#'"), Some(5));
    assert_eq!(said("SupportedObjects=3 but 2"), Some(2));
    assert_eq!(said("0x2005").or(said("2005 is listed")), Some(4));
    assert!(said("python-canopen's own key").is_some(), "{:?}", l.warnings);
    assert!(said("DataType 0x0040 is a manufacturer's").is_some(), "{:?}", l.warnings);
    assert!(said("DefaultValue of a DOMAIN not read").is_some(), "{:?}", l.warnings);
    assert!(said("object 2001 has a section but is in none").is_some(), "{:?}", l.warnings);
    assert!(said("SubNumber says 7 but 1").is_some(), "{:?}", l.warnings);
    // A key that is no one's is still refused.
    let e = err_of(&one_var("DataType=0x0005\nAccessType=ro\nDefualtValue=1\n"));
    assert_eq!(e.kind, EdsErrorKind::UnknownKey);
}

/// Three constructs of real vendor files that python-canopen loads and morphd refused,
/// each read now with a warning on its line (written from their shapes, no vendor file
/// needed): CANopenNode's `example/DS301_profile.eds` leaves `VendorNumber=` and
/// `ProductNumber=` empty in a new profile; lely's `test/co-sdev.dcf` writes its REAL32
/// and REAL64 values as their IEEE 754 bits in hex (0x40490FDB and 0x400921FB54442D18 are
/// pi) and its TIME_OF_DAY as days and milliseconds; Elmo's DCFs put a `; comment`
/// after a value.
#[test]
fn an_empty_vendor_number_a_real_in_hex_and_a_comment_after_a_value_are_read() {
    let text = format!(
        "[DeviceInfo]\nVendorName=\nVendorNumber=\nProductName=New Product\nProductNumber=\nRevisionNumber=0\n{}\
         [2000]\nParameterName=r32\nObjectType=0x7\nDataType=0x0008\nAccessType=rw\nParameterValue=0x40490FDB\n\
         [2001]\nParameterName=r64\nObjectType=0x7\nDataType=0x0011\nAccessType=rw\nParameterValue=0x400921FB54442D18\n\
         [2002]\nParameterName=gain\nObjectType=0x7\nDataType=0x0006\nAccessType=rw\nDefaultValue=100 ; [mA]\n\
         [2003]\nParameterName=plain real\nObjectType=0x7\nDataType=0x0008\nAccessType=rw\nDefaultValue=1.5\n\
         [2004]\nParameterName=time\nObjectType=0x7\nDataType=0x000C\nAccessType=rw\nParameterValue=365 43200000\n",
        header(&[0x2000, 0x2001, 0x2002, 0x2003, 0x2004])
    );
    let l = loaded(&text);
    assert_eq!(l.od.device.vendor_number, None);
    assert_eq!(l.od.device.product_number, None);
    assert_eq!(l.od.device.revision_number, Some(0));
    let value = |index: u16| {
        let e = l.od.entry(ObjectIndex::new(index, 0)).unwrap();
        e.parameter_value.as_ref().or(e.default.as_ref()).unwrap().value.clone()
    };
    assert_eq!(value(0x2000), Value::Real(f64::from(std::f32::consts::PI)));
    assert_eq!(value(0x2001), Value::Real(std::f64::consts::PI));
    assert_eq!(value(0x2002), Value::Unsigned(100));
    assert_eq!(value(0x2003), Value::Real(1.5), "a decimal REAL is read as before, no warning");
    let said = |what: &str| l.warnings.iter().find(|w| w.message.contains(what)).map(|w| w.line);
    // 43,200,000 ms = 0x0293_2E00, then 365 days = 0x016D, little-endian.
    assert_eq!(value(0x2004), Value::Bytes(vec![0x00, 0x2E, 0x93, 0x02, 0x6D, 0x01]));
    assert_eq!(said("VendorNumber is empty"), Some(3));
    assert_eq!(said("ProductNumber is empty"), Some(5));
    assert_eq!(said("a REAL32 in hex, read as its IEEE 754 bits: 3.14159"), Some(19));
    assert_eq!(said("a REAL64 in hex, read as its IEEE 754 bits: 3.14159"), Some(25));
    assert_eq!(said("1 value(s) end in a ';' comment"), Some(31));
    assert_eq!(said("read as 365 days and 43200000 ms"), Some(43));
    assert_eq!(l.warnings.len(), 6, "{:?}", l.warnings);
    // What is still wrong stays refused: a hex REAL wider than its type, a '#' after a
    // value (python-canopen refuses it too), a DeviceInfo number that is no number.
    let wide = one_var("DataType=0x0008\nAccessType=rw\nDefaultValue=0x1400921FB5\n");
    assert!(matches!(err_of(&wide).kind, EdsErrorKind::BadValue(_)), "{}", err_of(&wide));
    let hash = one_var("DataType=0x0006\nAccessType=rw\nDefaultValue=100 # mA\n");
    assert!(matches!(err_of(&hash).kind, EdsErrorKind::BadValue(_)), "{}", err_of(&hash));
    let time = one_var("DataType=0x000C\nAccessType=rw\nDefaultValue=1 2 3\n");
    assert!(matches!(err_of(&time).kind, EdsErrorKind::BadValue(_)), "{}", err_of(&time));
    let vendor = format!("[DeviceInfo]\nVendorNumber=maxon\n{}", one_var("DataType=0x0006\nAccessType=rw\n"));
    assert!(matches!(err_of(&vendor).kind, EdsErrorKind::BadValue(_)), "{}", err_of(&vendor));
}
