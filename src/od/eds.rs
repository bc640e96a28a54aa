//! The EDS/DCF reader (CiA 306): every key it cannot read is an error naming the file,
//! line, section and key, and no value is truncated. What vendor files carry beyond
//! CiA 306 (tool sections such as maxon's `[ToolInfos]`, Latin-1 text) is read or skipped
//! with a warning that says so; nothing is dropped without one.

use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::Path;

use super::dictionary::{Access, DeviceInfo, Entry, Object, ObjectDictionary, ObjectKind, ValueExpr};
use super::ini::{IniEntry, IniError, IniFile, IniSection};
use super::value::{DataType, Value, ValueError, parse_integer};
use crate::wire::ObjectIndex;

/// Where an EDS error is and what it is.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct EdsError {
    pub file: String,
    pub line: usize,
    pub section: Option<String>,
    pub key: Option<String>,
    pub kind: EdsErrorKind,
}

/// `file:line: [section]`, the place both errors and warnings start with.
fn write_place(f: &mut fmt::Formatter<'_>, file: &str, line: usize, section: Option<&str>) -> fmt::Result {
    write!(f, "{file}:{line}:")?;
    match section {
        Some(s) => write!(f, " [{s}]"),
        None => Ok(()),
    }
}

impl fmt::Display for EdsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write_place(f, &self.file, self.line, self.section.as_deref())?;
        if let Some(k) = &self.key {
            write!(f, " {k}:")?;
        }
        write!(f, " {}", self.kind)
    }
}

/// Something the reader skipped or converted: the file still loads.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct EdsWarning {
    pub file: String,
    pub line: usize,
    pub section: Option<String>,
    pub message: String,
}

impl fmt::Display for EdsWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write_place(f, &self.file, self.line, self.section.as_deref())?;
        write!(f, " warning: {}", self.message)
    }
}

/// A dictionary read from a file, with the reader's warnings.
#[derive(Debug, Clone)]
pub struct Loaded {
    pub od: ObjectDictionary,
    pub warnings: Vec<EdsWarning>,
}

/// The causes of an EDS error.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EdsErrorKind {
    #[error("cannot read the file: {0}")]
    Io(String),
    #[error("{0}")]
    Syntax(IniError),
    #[error("the required key is missing")]
    MissingKey,
    #[error("section [{0}] is missing")]
    MissingSection(String),
    #[error("{0}")]
    BadValue(ValueError),
    #[error("unknown DataType 0x{0:04X}; accepted: {codes}", codes = crate::wire::value::TYPE_CODES)]
    UnknownDataType(u16),
    #[error(
        "unknown ObjectType 0x{0:X}; accepted: 0x2 DOMAIN, 0x5 DEFTYPE, 0x6 DEFSTRUCT, 0x7 VAR, 0x8 ARRAY, 0x9 RECORD"
    )]
    UnknownObjectType(u16),
    #[error("unknown AccessType {0:?}; accepted: ro, wo, rw, rwr, rww, const")]
    UnknownAccessType(String),
    #[error("PDOMapping must be 0 or 1 (decimal or 0x), not {0:?}")]
    BadPdoMapping(String),
    #[error(
        "key not known in this section (a CiA 306 object section takes ParameterName, ObjectType, DataType, AccessType, DefaultValue, PDOMapping, LowLimit, HighLimit, SubNumber, CompactSubObj, ObjFlags, ParameterValue, Denotation)"
    )]
    UnknownKey,
    #[error(
        "section looks like an object but is not one CiA 306 names (index 0001..FFFF, then nothing, subN, Name, Value or Denotation, as 1018sub1)"
    )]
    UnknownSection,
    #[error("object {0:04X} is listed twice")]
    ListedTwice(u16),
    #[error("SubNumber says {declared} but {found} sub-object sections exist")]
    SubNumberMismatch { declared: usize, found: usize },
    #[error("LowLimit {low} is above HighLimit {high}")]
    LimitOrder { low: Value, high: Value },
    #[error("DefaultValue {value} lies outside the limits {low}..{high}")]
    DefaultOutsideLimits { value: Value, low: String, high: String },
    #[error("{0:?} is not an expression this reader accepts: $NODEID, $NODEID+n or n+$NODEID, on integer types")]
    BadNodeIdExpression(String),
    #[error("a {0} object needs SubNumber or CompactSubObj")]
    NoSubObjects(&'static str),
}

/// Reads an EDS or DCF file; its warnings go to the log.
pub fn load(path: &Path) -> Result<ObjectDictionary, EdsError> {
    load_checked(path).map(log_warnings)
}

/// Reads an EDS or DCF file and returns the warnings with it.
pub fn load_checked(path: &Path) -> Result<Loaded, EdsError> {
    let file = path.display().to_string();
    let bytes = crate::input_file::read(path).map_err(|e| EdsError {
        file: file.clone(),
        line: 0,
        section: None,
        key: None,
        kind: EdsErrorKind::Io(e.to_string()),
    })?;
    let (text, warning) = decode(&bytes, &file);
    let mut loaded = parse_checked(&text, &file)?;
    loaded.warnings.splice(0..0, warning);
    Ok(loaded)
}

/// The file's text: UTF-8 (a byte-order mark is dropped), or else Latin-1, which is
/// what Windows tools write in names and comments, with a warning naming the first line
/// that is not UTF-8.
pub fn decode(bytes: &[u8], file: &str) -> (String, Option<EdsWarning>) {
    let bytes = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    match std::str::from_utf8(bytes) {
        Ok(text) => (text.to_string(), None),
        Err(e) => {
            let line = 1 + bytes[..e.valid_up_to()].iter().filter(|&&b| b == b'\n').count();
            let text: String = bytes.iter().map(|&b| char::from(b)).collect();
            let message = "the file is not UTF-8: read as Latin-1 (ISO 8859-1) and converted".to_string();
            (text, Some(EdsWarning { file: file.to_string(), line, section: None, message }))
        }
    }
}

fn log_warnings(loaded: Loaded) -> ObjectDictionary {
    for w in &loaded.warnings {
        tracing::warn!("{w}");
    }
    loaded.od
}

const INFO_SECTIONS: &[&str] = &["FileInfo", "DeviceInfo", "DummyUsage", "Comments", "DeviceComissioning", "Tools"];
/// Sections CiA 306 defines for tools (`[Tool1]`, ...): known, not read.
const TOOL_SECTION_PREFIX: &str = "Tool";
const LIST_SECTIONS: &[&str] = &["MandatoryObjects", "OptionalObjects", "ManufacturerObjects"];
const OBJECT_KEYS: &[&str] = &[
    "ParameterName",
    "ObjectType",
    "DataType",
    "AccessType",
    "DefaultValue",
    "PDOMapping",
    "LowLimit",
    "HighLimit",
    "SubNumber",
    "CompactSubObj",
    "ObjFlags",
    "ParameterValue",
    "Denotation",
];

/// Data types CiA 301 leaves to manufacturers (0x0040-0x005F) and device profiles
/// (0x0060-0x025F): structures whose layout the EDS does not give.
const FOREIGN_TYPES: std::ops::RangeInclusive<u16> = 0x0040..=0x025F;

/// Reads EDS or DCF text; `file` names it in errors; warnings go to the log.
pub fn parse(text: &str, file: &str) -> Result<ObjectDictionary, EdsError> {
    parse_checked(text, file).map(log_warnings)
}

/// Reads EDS or DCF text and returns the warnings with the dictionary.
pub fn parse_checked(text: &str, file: &str) -> Result<Loaded, EdsError> {
    let text = text.strip_prefix('\u{FEFF}').unwrap_or(text);
    let ini = IniFile::parse(text).map_err(|e| {
        let line = match &e {
            IniError::NotIni { line, .. }
            | IniError::KeyOutsideSection { line, .. }
            | IniError::DuplicateSection { line, .. }
            | IniError::DuplicateKey { line, .. } => *line,
        };
        EdsError { file: file.to_string(), line, section: None, key: None, kind: EdsErrorKind::Syntax(e) }
    })?;
    let reader = Reader { file, ini: &ini, warnings: RefCell::new(Vec::new()) };
    if let Some(&first) = ini.hash_comments.first() {
        reader.warnings.borrow_mut().push(EdsWarning {
            file: file.to_string(),
            line: first,
            section: None,
            message: format!(
                "{} line(s) start with '#', this one first: read as comments, as Python's INI reader does (CiA 306 comments start with ';')",
                ini.hash_comments.len()
            ),
        });
    }
    if let Some(&first) = ini.inline_comments.first() {
        reader.warnings.borrow_mut().push(EdsWarning {
            file: file.to_string(),
            line: first,
            section: None,
            message: format!(
                "{} value(s) end in a ';' comment, this one first: cut off, as python-canopen's INI reader does (CiA 306 comments stand on lines of their own)",
                ini.inline_comments.len()
            ),
        });
    }
    let od = reader.read()?;
    Ok(Loaded { od, warnings: reader.warnings.into_inner() })
}

struct Reader<'a> {
    file: &'a str,
    ini: &'a IniFile,
    warnings: RefCell<Vec<EdsWarning>>,
}

/// How a section name is classified.
enum SectionName {
    Info,
    /// Not a CiA 306 section and not object-like: skipped with a warning.
    Foreign,
    List,
    Object(u16),
    Sub(u16, u8),
    CompactNames(u16),
    CompactValues(u16),
}

fn classify(name: &str) -> Option<SectionName> {
    if INFO_SECTIONS.iter().any(|s| s.eq_ignore_ascii_case(name)) {
        return Some(SectionName::Info);
    }
    if LIST_SECTIONS.iter().any(|s| s.eq_ignore_ascii_case(name)) {
        return Some(SectionName::List);
    }
    let object_like = name.len() >= 4 && name.is_char_boundary(4) && name[..4].chars().all(|c| c.is_ascii_hexdigit());
    if !object_like {
        return Some(SectionName::Foreign);
    }
    let (head, rest) = name.split_at(4);
    let index = u16::from_str_radix(head, 16).expect("four hex digits");
    if index == 0 {
        return None;
    }
    let lower = rest.to_ascii_lowercase();
    if lower.is_empty() {
        Some(SectionName::Object(index))
    } else if let Some(sub) = lower.strip_prefix("sub") {
        let ok = !sub.is_empty() && sub.len() <= 2 && sub.chars().all(|c| c.is_ascii_hexdigit());
        ok.then(|| SectionName::Sub(index, u8::from_str_radix(sub, 16).expect("hex")))
    } else if lower == "name" {
        Some(SectionName::CompactNames(index))
    } else if lower == "value" || lower == "denotation" {
        Some(SectionName::CompactValues(index))
    } else {
        None
    }
}

impl<'a> Reader<'a> {
    fn err(&self, section: &IniSection, key: Option<&str>, kind: EdsErrorKind) -> EdsError {
        let line = key.and_then(|k| section.get(k)).map(|e| e.line).unwrap_or(section.line);
        EdsError {
            file: self.file.to_string(),
            line,
            section: Some(section.name.clone()),
            key: key.map(str::to_string),
            kind,
        }
    }

    fn read(&self) -> Result<ObjectDictionary, EdsError> {
        let listed = self.object_lists()?;
        let mut subs: HashMap<u16, Vec<(u8, &IniSection)>> = HashMap::new();
        // Objects with a section but in no list: real vendor files have them (python-canopen's
        // e35.eds has 0x2FFF, its sample.eds 0x1400). The section is the object; the lists
        // are CiA 306's index of them. Read, with a warning.
        let mut unlisted: Vec<u16> = Vec::new();
        for section in &self.ini.sections {
            match classify(&section.name) {
                None => return Err(self.err(section, None, EdsErrorKind::UnknownSection)),
                Some(SectionName::Foreign) => self.warn_foreign(section),
                Some(SectionName::Object(index)) if !listed.contains_key(&index) => {
                    self.warn(
                        section,
                        section.line,
                        format!(
                            "object {index:04X} has a section but is in none of the object lists: read all the same"
                        ),
                    );
                    unlisted.push(index);
                }
                Some(SectionName::CompactNames(index) | SectionName::CompactValues(index))
                    if !listed.contains_key(&index) && self.ini.section(&format!("{index:04X}")).is_none() =>
                {
                    return Err(self.err(section, None, EdsErrorKind::MissingSection(format!("{index:04X}"))));
                }
                Some(SectionName::Sub(index, sub)) => subs.entry(index).or_default().push((sub, section)),
                _ => {}
            }
        }
        let mut objects = BTreeMap::new();
        for index in unlisted {
            let section = self.ini.section(&format!("{index:04X}")).expect("classified from it");
            let object = self.object(index, section, subs.remove(&index).unwrap_or_default())?;
            objects.insert(index, object);
        }
        for (&index, &(list_section, list_key)) in &listed {
            let Some(section) = self.ini.section(&format!("{index:04X}")) else {
                // Listed, but never described (python-canopen's e35.eds lists 0x6505):
                // there is nothing to read; said, not refused.
                let list = self.ini.section(list_section).expect("listed from it");
                let line = list.get(list_key).map_or(list.line, |e| e.line);
                self.warn(
                    list,
                    line,
                    format!("object {index:04X} is listed but has no [{index:04X}] section: not in the dictionary"),
                );
                continue;
            };
            let object = self.object(index, section, subs.remove(&index).unwrap_or_default())?;
            objects.insert(index, object);
        }
        if let Some((index, list)) = subs.into_iter().next() {
            let section = list[0].1;
            return Err(self.err(section, None, EdsErrorKind::MissingSection(format!("{index:04X}"))));
        }
        self.dummy_usage(&mut objects)?;
        Ok(ObjectDictionary { device: self.device_info()?, node_id: self.commissioned_node_id()?, objects })
    }

    fn warn(&self, section: &IniSection, line: usize, message: String) {
        self.warnings.borrow_mut().push(EdsWarning {
            file: self.file.to_string(),
            line,
            section: Some(section.name.clone()),
            message,
        });
    }

    fn warn_foreign(&self, section: &IniSection) {
        let n = section.entries.len();
        let hint = if section.name.eq_ignore_ascii_case("DeviceCommissioning") {
            " (CiA 306 spells it [DeviceComissioning]; its NodeID is not used)"
        } else if section.name.len() > TOOL_SECTION_PREFIX.len()
            && section.name[..TOOL_SECTION_PREFIX.len()].eq_ignore_ascii_case(TOOL_SECTION_PREFIX)
        {
            " (a tool's own section)"
        } else {
            ""
        };
        self.warn(section, section.line, format!("section not in CiA 306, skipped with its {n} key(s){hint}"));
    }

    /// `[DummyUsage]`: `DummyNNNN=1` makes object NNNN (a data type of a fixed size,
    /// 0x0001..0x0007 and, as lely writes them, 0x0010..0x001B) a dummy entry that PDO
    /// mappings may name to skip bytes (CiA 306); a code that is no such type (0x0017)
    /// is skipped with a warning; any other key or value is an error, an object the file
    /// defines itself is kept as defined.
    fn dummy_usage(&self, objects: &mut BTreeMap<u16, Object>) -> Result<(), EdsError> {
        let Some(section) = self.ini.section("DummyUsage") else { return Ok(()) };
        for e in &section.entries {
            let index = e
                .key
                .get(..5)
                .filter(|p| p.eq_ignore_ascii_case("Dummy"))
                .and_then(|_| u16::from_str_radix(&e.key[5..], 16).ok())
                .filter(|&i| e.key.len() == 9 && ((1..=7).contains(&i) || (0x10..=0x1B).contains(&i)));
            let Some(index) = index else {
                return Err(self.err(section, Some(&e.key), EdsErrorKind::UnknownKey));
            };
            let used = match parse_integer(&e.value) {
                Ok(0) => false,
                Ok(1) => true,
                _ => {
                    return Err(self.err(
                        section,
                        Some(&e.key),
                        EdsErrorKind::BadValue(ValueError::Malformed { text: e.value.clone(), expected: "0 or 1" }),
                    ));
                }
            };
            if !used || objects.contains_key(&index) {
                continue;
            }
            let Some(data_type) = DataType::from_code(index).filter(|t| t.size().is_some()) else {
                self.warn(
                    section,
                    e.line,
                    format!("{}: 0x{index:04X} is no data type of a fixed size: no dummy entry", e.key),
                );
                continue;
            };
            let entry = Entry {
                index: ObjectIndex::new(index, 0),
                name: e.key.clone(),
                data_type,
                access: Access::Const,
                default: None,
                pdo_mappable: true,
                low: None,
                high: None,
                parameter_value: None,
            };
            let object =
                Object { index, name: e.key.clone(), kind: ObjectKind::DefType, entries: BTreeMap::from([(0, entry)]) };
            objects.insert(index, object);
        }
        Ok(())
    }

    /// Index -> (list section, key) for every object the lists name.
    fn object_lists(&self) -> Result<BTreeMap<u16, (&'static str, &'a String)>, EdsError> {
        let mut listed = BTreeMap::new();
        for &name in LIST_SECTIONS {
            let Some(section) = self.ini.section(name) else { continue };
            let declared = self.integer(section, "SupportedObjects")?.unwrap_or(0) as usize;
            let mut found = 0;
            for entry in &section.entries {
                if entry.key.eq_ignore_ascii_case("SupportedObjects") {
                    continue;
                }
                let n = parse_integer(&entry.key).ok().filter(|n| (1..=0xFFFF).contains(n));
                if n.is_none() {
                    return Err(self.err(section, Some(&entry.key), EdsErrorKind::UnknownKey));
                }
                let index = self.integer(section, &entry.key)?.expect("present");
                let index = u16::try_from(index).map_err(|_| {
                    self.err(
                        section,
                        Some(&entry.key),
                        EdsErrorKind::BadValue(ValueError::DoesNotFit {
                            text: entry.value.clone(),
                            data_type: DataType::Unsigned16,
                        }),
                    )
                })?;
                if listed.insert(index, (name, &entry.key)).is_some() {
                    return Err(self.err(section, Some(&entry.key), EdsErrorKind::ListedTwice(index)));
                }
                found += 1;
            }
            if found != declared {
                // Real vendor files have this (python-canopen's e35.eds: 105 declared, 104
                // listed). The entries are what names the objects; every listed one must
                // still have its section and every section its entry, so nothing is lost.
                let line = section.get("SupportedObjects").map_or(section.line, |e| e.line);
                self.warn(
                    section,
                    line,
                    format!(
                        "list-count mismatch: SupportedObjects={declared} but {found} objects are listed; the {found} listed are read"
                    ),
                );
            }
        }
        Ok(listed)
    }

    fn integer(&self, section: &IniSection, key: &str) -> Result<Option<i128>, EdsError> {
        let Some(e) = section.get(key) else { return Ok(None) };
        parse_integer(&e.value).map(Some).map_err(|v| self.err(section, Some(key), EdsErrorKind::BadValue(v)))
    }

    fn u32_key(&self, section: &IniSection, key: &str) -> Result<Option<u32>, EdsError> {
        match self.integer(section, key)? {
            None => Ok(None),
            Some(v) => u32::try_from(v).map(Some).map_err(|_| {
                let text = section.get(key).expect("present").value.clone();
                self.err(
                    section,
                    Some(key),
                    EdsErrorKind::BadValue(ValueError::DoesNotFit { text, data_type: DataType::Unsigned32 }),
                )
            }),
        }
    }

    fn required<'s>(&self, section: &'s IniSection, key: &str) -> Result<&'s str, EdsError> {
        section.get(key).map(|e| e.value.as_str()).ok_or_else(|| self.err(section, Some(key), EdsErrorKind::MissingKey))
    }

    fn device_info(&self) -> Result<DeviceInfo, EdsError> {
        let Some(s) = self.ini.section("DeviceInfo") else { return Ok(DeviceInfo::default()) };
        let text = |k: &str| s.get(k).map(|e| e.value.clone()).unwrap_or_default();
        Ok(DeviceInfo {
            vendor_name: text("VendorName"),
            vendor_number: self.device_number(s, "VendorNumber")?,
            product_name: text("ProductName"),
            product_number: self.device_number(s, "ProductNumber")?,
            revision_number: self.device_number(s, "RevisionNumber")?,
        })
    }

    /// A number of [DeviceInfo]. Empty (`VendorNumber=`, as CANopenNode's editor leaves a
    /// new profile's) reads as not given, with a warning: the identity to check a drive
    /// against then comes from the configuration alone, as when the key is missing.
    fn device_number(&self, section: &IniSection, key: &str) -> Result<Option<u32>, EdsError> {
        if let Some(e) = section.get(key).filter(|e| e.value.is_empty()) {
            self.warn(section, e.line, format!("{key} is empty: read as not given"));
            return Ok(None);
        }
        self.u32_key(section, key)
    }

    fn commissioned_node_id(&self) -> Result<Option<u8>, EdsError> {
        let Some(s) = self.ini.section("DeviceComissioning") else { return Ok(None) };
        match self.integer(s, "NodeID")? {
            None => Ok(None),
            Some(v) if (1..=127).contains(&v) => Ok(Some(v as u8)),
            Some(_) => Err(self.err(
                s,
                Some("NodeID"),
                EdsErrorKind::BadValue(ValueError::Malformed {
                    text: s.get("NodeID").expect("present").value.clone(),
                    expected: "a node id 1..127",
                }),
            )),
        }
    }

    fn check_keys(&self, section: &IniSection) -> Result<(), EdsError> {
        for e in &section.entries {
            if OBJECT_KEYS.iter().any(|k| k.eq_ignore_ascii_case(&e.key)) {
                continue;
            }
            // python-canopen reads these three of its own (its sample.eds has them).
            if ["Factor", "Description", "Unit"].iter().any(|k| k.eq_ignore_ascii_case(&e.key)) {
                let message = format!("{}: python-canopen's own key, not CiA 306: skipped", e.key);
                self.warn(section, e.line, message);
                continue;
            }
            return Err(self.err(section, Some(&e.key), EdsErrorKind::UnknownKey));
        }
        Ok(())
    }

    fn object(&self, index: u16, section: &IniSection, mut subs: Vec<(u8, &IniSection)>) -> Result<Object, EdsError> {
        self.check_keys(section)?;
        let name = self.required(section, "ParameterName")?.to_string();
        let kind = match self.integer(section, "ObjectType")?.unwrap_or(0x7) {
            0x7 => ObjectKind::Var,
            0x8 => ObjectKind::Array,
            0x9 => ObjectKind::Record,
            0x2 => ObjectKind::Domain,
            0x5 => ObjectKind::DefType,
            0x6 => ObjectKind::DefStruct,
            other => {
                return Err(self.err(
                    section,
                    Some("ObjectType"),
                    EdsErrorKind::UnknownObjectType(other.clamp(0, 0xFFFF) as u16),
                ));
            }
        };
        let mut entries = BTreeMap::new();
        match kind {
            ObjectKind::Var | ObjectKind::Domain | ObjectKind::DefType => {
                let entry = self.entry(ObjectIndex::new(index, 0), section, &name, kind == ObjectKind::Domain)?;
                entries.insert(0, entry);
            }
            ObjectKind::Array | ObjectKind::Record | ObjectKind::DefStruct => {
                let label = match kind {
                    ObjectKind::Array => "ARRAY",
                    ObjectKind::Record => "RECORD",
                    _ => "DEFSTRUCT",
                };
                if let Some(n) = self.integer(section, "CompactSubObj")?.filter(|&n| n > 0) {
                    entries = self.compact(index, section, &name, n)?;
                } else {
                    subs.sort_by_key(|(s, _)| *s);
                    match self.integer(section, "SubNumber")? {
                        // python-canopen's sample.eds says 7 and has 3: the sections
                        // are the entries, so those are read, with a warning.
                        Some(declared) if declared as usize != subs.len() => {
                            let line = section.get("SubNumber").map_or(section.line, |e| e.line);
                            self.warn(
                                section,
                                line,
                                format!(
                                    "SubNumber says {declared} but {} sub-object sections exist: those are read",
                                    subs.len()
                                ),
                            );
                        }
                        Some(_) => {}
                        // python-canopen's sample.eds has an ARRAY with neither: read
                        // what sections it has (none there), as python-canopen does.
                        None => self.warn(
                            section,
                            section.line,
                            format!(
                                "{label} without SubNumber or CompactSubObj: its {} sub-object section(s) read",
                                subs.len()
                            ),
                        ),
                    }
                    for (sub, s) in subs {
                        self.check_keys(s)?;
                        let sub_name = self.required(s, "ParameterName")?.to_string();
                        entries.insert(sub, self.entry(ObjectIndex::new(index, sub), s, &sub_name, false)?);
                    }
                }
            }
        }
        Ok(Object { index, name, kind, entries })
    }

    fn data_type(&self, section: &IniSection, domain: bool) -> Result<DataType, EdsError> {
        if domain && section.get("DataType").is_none() {
            return Ok(DataType::Domain);
        }
        self.required(section, "DataType")?;
        let code = self.integer(section, "DataType")?.expect("present");
        let code16 = u16::try_from(code).unwrap_or(u16::MAX);
        if let Some(t) = DataType::from_code(code16) {
            return Ok(t);
        }
        if FOREIGN_TYPES.contains(&code16) {
            let line = section.get("DataType").map_or(section.line, |e| e.line);
            self.warn(
                section,
                line,
                format!(
                    "DataType 0x{code16:04X} is a manufacturer's or a device profile's structure: read as DOMAIN (bytes), its DefaultValue and limits not read; morphd never writes it"
                ),
            );
            return Ok(DataType::Domain);
        }
        Err(self.err(section, Some("DataType"), EdsErrorKind::UnknownDataType(code16)))
    }

    /// Whether the section's DataType is one `data_type` read as DOMAIN.
    fn foreign_type(&self, section: &IniSection) -> bool {
        section
            .get("DataType")
            .and_then(|e| parse_integer(&e.value).ok())
            .and_then(|c| u16::try_from(c).ok())
            .is_some_and(|c| FOREIGN_TYPES.contains(&c))
    }

    fn access(&self, section: &IniSection) -> Result<Access, EdsError> {
        let text = self.required(section, "AccessType")?;
        Access::parse(text)
            .ok_or_else(|| self.err(section, Some("AccessType"), EdsErrorKind::UnknownAccessType(text.to_string())))
    }

    fn pdo_mapping(&self, section: &IniSection) -> Result<bool, EdsError> {
        let Some(e) = section.get("PDOMapping") else { return Ok(false) };
        match parse_integer(&e.value) {
            Ok(0) => Ok(false),
            Ok(1) => Ok(true),
            _ => Err(self.err(section, Some("PDOMapping"), EdsErrorKind::BadPdoMapping(e.value.clone()))),
        }
    }

    fn value_expr(&self, section: &IniSection, key: &str, data_type: DataType) -> Result<Option<ValueExpr>, EdsError> {
        let Some(e) = section.get(key) else { return Ok(None) };
        let text = e.value.trim();
        if text.is_empty() && data_type.is_numeric() {
            return Ok(None);
        }
        let bad = |kind| self.err(section, Some(key), kind);
        if text.to_ascii_uppercase().contains("$NODEID") {
            if data_type.integer_range().is_none() {
                return Err(bad(EdsErrorKind::BadNodeIdExpression(text.to_string())));
            }
            let compact: String = text.chars().filter(|c| !c.is_whitespace()).collect();
            let upper = compact.to_ascii_uppercase();
            let offset = if upper == "$NODEID" {
                "0".to_string()
            } else if let Some(rest) = upper.strip_prefix("$NODEID+") {
                rest.to_string()
            } else if let Some(rest) = upper.strip_suffix("+$NODEID") {
                rest.to_string()
            } else {
                return Err(bad(EdsErrorKind::BadNodeIdExpression(text.to_string())));
            };
            let offset = offset.replace("0X", "0x");
            let value =
                data_type.parse_value(&offset).map_err(|_| bad(EdsErrorKind::BadNodeIdExpression(text.to_string())))?;
            return Ok(Some(ValueExpr { value, plus_node_id: true }));
        }
        if let Some(value) = self.real_bits(section, e, data_type).or_else(|| self.days_and_ms(section, e, data_type)) {
            return Ok(Some(ValueExpr { value, plus_node_id: false }));
        }
        let value = data_type.parse_value(text).map_err(|v| bad(EdsErrorKind::BadValue(v)))?;
        Ok(Some(ValueExpr { value, plus_node_id: false }))
    }

    /// A TIME_OF_DAY or TIME_DIFFERENCE written as days and milliseconds, two decimal
    /// numbers, as lely's DCFs do (`ParameterValue=365 43200000`): the CiA 301 layout,
    /// UNSIGNED28 milliseconds, 4 bits reserved, UNSIGNED16 days, with a warning (CiA 306
    /// gives such values as hex bytes, which stay the rule). `None` when it is not two
    /// numbers that fit.
    fn days_and_ms(&self, section: &IniSection, e: &IniEntry, data_type: DataType) -> Option<Value> {
        if !matches!(data_type, DataType::TimeOfDay | DataType::TimeDifference) {
            return None;
        }
        let mut words = e.value.split_whitespace();
        let (days, ms) = (words.next()?.parse::<u16>().ok()?, words.next()?.parse::<u32>().ok()?);
        if words.next().is_some() || ms >= 1 << 28 {
            return None;
        }
        let mut bytes = ms.to_le_bytes().to_vec();
        bytes.extend(days.to_le_bytes());
        self.warn(section, e.line, format!("{}={}: read as {days} days and {ms} ms (lely's form)", e.key, e.value));
        Some(Value::Bytes(bytes))
    }

    /// A REAL32 or REAL64 value written in hexadecimal, as lely's DCFs do
    /// (`ParameterValue=0x40490FDB` is pi): the IEEE 754 bits of the value, the bytes an
    /// SDO carries, with a warning. CiA 306 does not say how a REAL is written; decimal
    /// stays the rule. Hex digits beyond the type's width are no such pattern (`None`).
    fn real_bits(&self, section: &IniSection, e: &IniEntry, data_type: DataType) -> Option<Value> {
        let digits = e.value.trim().strip_prefix("0x").or_else(|| e.value.trim().strip_prefix("0X"))?;
        let value = match data_type {
            DataType::Real32 if digits.len() <= 8 => f64::from(f32::from_bits(u32::from_str_radix(digits, 16).ok()?)),
            DataType::Real64 if digits.len() <= 16 => f64::from_bits(u64::from_str_radix(digits, 16).ok()?),
            _ => return None,
        };
        if !value.is_finite() {
            return None;
        }
        let name = if data_type == DataType::Real32 { "REAL32" } else { "REAL64" };
        self.warn(
            section,
            e.line,
            format!("{}={}: a {name} in hex, read as its IEEE 754 bits: {value}", e.key, e.value),
        );
        Some(Value::Real(value))
    }

    /// Whether `key` is written in hexadecimal and reads negative (two's complement).
    fn wrapped_negative(&self, section: &IniSection, key: &str, value: &Value) -> bool {
        let hex = section.get(key).is_some_and(|e| e.value.trim().to_ascii_lowercase().starts_with("0x"));
        hex && value.as_i128().is_some_and(|v| v < 0)
    }

    fn entry(&self, index: ObjectIndex, section: &IniSection, name: &str, domain: bool) -> Result<Entry, EdsError> {
        let data_type = self.data_type(section, domain)?;
        let access = self.access(section)?;
        let pdo_mappable = self.pdo_mapping(section)?;
        if self.foreign_type(section) {
            let name = name.to_string();
            let (default, low, high, parameter_value) = (None, None, None, None);
            return Ok(Entry { index, name, data_type, access, default, pdo_mappable, low, high, parameter_value });
        }
        let default = self.domain_default(section, data_type)?;
        let parameter_value = self.value_expr(section, "ParameterValue", data_type)?;
        // Limits may be relative to the node id ($NODEID+0x180, CANopenNode's COB-IDs);
        // two of the same kind are ordered by their values (the node id adds to both).
        let mut low = self.value_expr(section, "LowLimit", data_type)?;
        let mut high = self.value_expr(section, "HighLimit", data_type)?;
        if let (Some(ValueExpr { value: l, plus_node_id: pl }), Some(ValueExpr { value: h, plus_node_id: ph })) =
            (&low, &high)
            && pl == ph
            && l.numeric_cmp(h) == Some(std::cmp::Ordering::Greater)
        {
            // Faulhaber writes LowLimit=0x00 HighLimit=0xFF on INTEGER8: as CiA 306
            // reads hexadecimal (two's complement) that is 0..-1, which no value meets.
            // When a limit only went negative by that reading, the pair is taken for
            // "no limits", with a warning; any other crossed pair is an error.
            if self.wrapped_negative(section, "LowLimit", l) || self.wrapped_negative(section, "HighLimit", h) {
                let line = section.get("HighLimit").map_or(section.line, |e| e.line);
                self.warn(
                    section,
                    line,
                    format!(
                        "LowLimit {l} is above HighLimit {h} once hexadecimal is read as {data_type}'s two's complement: the limits are not used (the type's range applies)"
                    ),
                );
                low = None;
                high = None;
            } else {
                return Err(self.err(
                    section,
                    Some("LowLimit"),
                    EdsErrorKind::LimitOrder { low: l.clone(), high: h.clone() },
                ));
            }
        }
        let entry = Entry {
            index,
            name: name.to_string(),
            data_type,
            access,
            default,
            pdo_mappable,
            low,
            high,
            parameter_value,
        };
        for key in ["DefaultValue", "ParameterValue"] {
            let expr = if key == "DefaultValue" { &entry.default } else { &entry.parameter_value };
            if let Some(ValueExpr { value, plus_node_id: false }) = expr
                && entry.check(value, None).is_err()
            {
                let show = |v: &Option<ValueExpr>| v.as_ref().map(|v| v.to_string()).unwrap_or_default();
                return Err(self.err(
                    section,
                    Some(key),
                    EdsErrorKind::DefaultOutsideLimits {
                        value: value.clone(),
                        low: show(&entry.low),
                        high: show(&entry.high),
                    },
                ));
            }
        }
        Ok(entry)
    }

    /// The DefaultValue; a DOMAIN's that is not hexadecimal bytes (python-canopen's
    /// datatypes.eds has "@ABCD") is left out with a warning: a domain's default is never
    /// written by morphd, and CiA 306 gives it no other form.
    fn domain_default(&self, section: &IniSection, data_type: DataType) -> Result<Option<ValueExpr>, EdsError> {
        match self.value_expr(section, "DefaultValue", data_type) {
            Err(e) if data_type == DataType::Domain && matches!(e.kind, EdsErrorKind::BadValue(_)) => {
                self.warn(section, e.line, format!("DefaultValue of a DOMAIN not read: {}", e.kind));
                Ok(None)
            }
            other => other,
        }
    }

    /// CompactSubObj=n: sub 0 holds n, subs 1..n share the object's type, access and mapping.
    fn compact(&self, index: u16, section: &IniSection, name: &str, n: i128) -> Result<BTreeMap<u8, Entry>, EdsError> {
        if n > 254 {
            return Err(self.err(
                section,
                Some("CompactSubObj"),
                EdsErrorKind::BadValue(ValueError::DoesNotFit { text: n.to_string(), data_type: DataType::Unsigned8 }),
            ));
        }
        let mut entries = BTreeMap::new();
        entries.insert(
            0,
            Entry {
                index: ObjectIndex::new(index, 0),
                name: "Number of entries".to_string(),
                data_type: DataType::Unsigned8,
                access: Access::ReadOnly,
                default: Some(ValueExpr { value: Value::Unsigned(n as u64), plus_node_id: false }),
                pdo_mappable: false,
                low: None,
                high: None,
                parameter_value: None,
            },
        );
        let names = self.ini.section(&format!("{index:04X}Name"));
        let values = self.ini.section(&format!("{index:04X}Value"));
        for sub in 1..=n as u8 {
            let mut entry = self.entry(ObjectIndex::new(index, sub), section, name, false)?;
            entry.name = names
                .and_then(|s| s.get(&sub.to_string()))
                .map(|e| e.value.clone())
                .unwrap_or_else(|| format!("{name} {sub}"));
            if let Some(vs) = values
                && let Some(v) = self.value_expr(vs, &sub.to_string(), entry.data_type)?
            {
                if !v.plus_node_id && entry.check(&v.value, None).is_err() {
                    let show = |l: &Option<ValueExpr>| l.as_ref().map(|l| l.to_string()).unwrap_or_default();
                    return Err(self.err(
                        vs,
                        Some(&sub.to_string()),
                        EdsErrorKind::DefaultOutsideLimits {
                            value: v.value,
                            low: show(&entry.low),
                            high: show(&entry.high),
                        },
                    ));
                }
                entry.default = Some(v);
            }
            entries.insert(sub, entry);
        }
        Ok(entries)
    }
}

#[cfg(test)]
mod tests;
