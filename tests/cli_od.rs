//! `morphd od check` and `morphd od show`: vetting EDS/DCF files with morphd's reader.

use std::process::{Command, Output};

fn morphd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_morphd")).args(args).current_dir(env!("CARGO_MANIFEST_DIR")).output().unwrap()
}

fn out(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

#[test]
fn the_shipped_epos2_eds_passes_od_check() {
    let o = morphd(&["od", "check", "od/epos2.eds"]);
    assert!(o.status.success(), "{}{}", out(&o), String::from_utf8_lossy(&o.stderr));
    let text = out(&o);
    assert!(text.contains("od/epos2.eds: ok: 70 objects"), "{text}");
    assert!(text.contains("0 warning(s)") && !text.contains("note:"), "{text}");
}

#[test]
fn od_check_reports_every_file_and_fails_on_any_error() {
    let dir = tempfile::tempdir().unwrap();
    // A vendor-style file: a tool section, a Latin-1 name, maxon's 0xFFFF on an INTEGER16.
    let mut vendor = b"[ToolInfos]\nEPOS Studio=2.00\n[OptionalObjects]\nSupportedObjects=1\n1=0x2000\n".to_vec();
    vendor.extend(b"[2000]\nParameterName=Vitesse r\xE9elle\nObjectType=0x7\nDataType=0x0003\n");
    vendor.extend(b"AccessType=rw\nDefaultValue=0xFFFF\nPDOMapping=0x1\n");
    let good = dir.path().join("vendor.eds");
    std::fs::write(&good, vendor).unwrap();
    let bad = dir.path().join("broken.eds");
    // A reserved data type (0x000E): an error, where list inconsistencies are warnings.
    std::fs::write(
        &bad,
        "[OptionalObjects]\nSupportedObjects=2\n1=0x2000\n[2000]\nParameterName=x\nDataType=0x000E\nAccessType=rw\n",
    )
    .unwrap();
    let (g, b) = (good.to_str().unwrap(), bad.to_str().unwrap());

    let o = morphd(&["od", "check", g, b]);
    assert_eq!(o.status.code(), Some(6), "an error in any file fails the check (a refused input)");
    let text = out(&o);
    assert!(text.contains("[ToolInfos] warning: section not in CiA 306"), "{text}");
    assert!(text.contains(":7: warning: the file is not UTF-8: read as Latin-1"), "{text}");
    assert!(text.contains("vendor.eds: ok: 1 objects, 1 entries, 2 warning(s)"), "{text}");
    assert!(text.contains("note: not usable as a drive dictionary by morphd, it lacks 0x60F6:01"), "{text}");
    assert!(text.contains("broken.eds:6: [2000] DataType: unknown DataType 0x000E"), "{text}");

    let o = morphd(&["od", "check", "--json", g, b]);
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v[0]["ok"], true);
    assert_eq!(v[0]["warnings"].as_array().unwrap().len(), 2);
    assert_eq!(v[1]["ok"], false);
    assert!(v[1]["error"].as_str().unwrap().contains("unknown DataType 0x000E"), "{v}");

    let o = morphd(&["od", "show", g, "0x2000:0"]);
    assert!(o.status.success());
    let text = out(&o);
    assert!(text.contains("sub 0: Vitesse r\u{e9}elle INTEGER16 rw pdo-mappable default=-1"), "{text}");
}

#[test]
fn od_show_prints_an_entry_as_morphd_reads_it_and_names_what_is_not_there() {
    let o = morphd(&["od", "show", "od/epos2.eds", "0x60FB:1"]);
    assert!(o.status.success());
    let text = out(&o);
    assert!(text.contains("0x60FB Position Control Parameter Set"), "{text}");
    assert!(text.contains("sub 1: Position Regulator P-Gain INTEGER16 rw"), "{text}");
    assert!(!text.contains("sub 2:"), "{text}");
    let o = morphd(&["od", "show", "od/epos2.eds", "0x60FB:9"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("has no sub-index 9: it has 0, 1, 2, 3, 4, 5"));
    let o = morphd(&["od", "show", "od/epos2.eds", "0x5FFF"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("object 0x5FFF is not in the file"));
}
