//! CANopen data types and typed values: strict parsing, range checks and little-endian encoding.

use std::cmp::Ordering;
use std::fmt;

/// Every CiA 301 basic data type (vendor files use all of them, EPOS2 objects a few).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DataType {
    Boolean,
    Integer8,
    Integer16,
    Integer24,
    Integer32,
    Integer40,
    Integer48,
    Integer56,
    Integer64,
    Unsigned8,
    Unsigned16,
    Unsigned24,
    Unsigned32,
    Unsigned40,
    Unsigned48,
    Unsigned56,
    Unsigned64,
    Real32,
    Real64,
    VisibleString,
    OctetString,
    /// UTF-16 text, kept as its bytes.
    UnicodeString,
    /// 6 bytes: milliseconds after midnight (28 bits) and days since 1984-01-01.
    TimeOfDay,
    /// 6 bytes: milliseconds (28 bits) and days.
    TimeDifference,
    Domain,
}

/// (code, type, name) of every basic type, in code order: one table for the three maps.
const TYPES: &[(u16, DataType, &str)] = &[
    (0x0001, DataType::Boolean, "BOOLEAN"),
    (0x0002, DataType::Integer8, "INTEGER8"),
    (0x0003, DataType::Integer16, "INTEGER16"),
    (0x0004, DataType::Integer32, "INTEGER32"),
    (0x0005, DataType::Unsigned8, "UNSIGNED8"),
    (0x0006, DataType::Unsigned16, "UNSIGNED16"),
    (0x0007, DataType::Unsigned32, "UNSIGNED32"),
    (0x0008, DataType::Real32, "REAL32"),
    (0x0009, DataType::VisibleString, "VISIBLE_STRING"),
    (0x000A, DataType::OctetString, "OCTET_STRING"),
    (0x000B, DataType::UnicodeString, "UNICODE_STRING"),
    (0x000C, DataType::TimeOfDay, "TIME_OF_DAY"),
    (0x000D, DataType::TimeDifference, "TIME_DIFFERENCE"),
    (0x000F, DataType::Domain, "DOMAIN"),
    (0x0010, DataType::Integer24, "INTEGER24"),
    (0x0011, DataType::Real64, "REAL64"),
    (0x0012, DataType::Integer40, "INTEGER40"),
    (0x0013, DataType::Integer48, "INTEGER48"),
    (0x0014, DataType::Integer56, "INTEGER56"),
    (0x0015, DataType::Integer64, "INTEGER64"),
    (0x0016, DataType::Unsigned24, "UNSIGNED24"),
    (0x0018, DataType::Unsigned40, "UNSIGNED40"),
    (0x0019, DataType::Unsigned48, "UNSIGNED48"),
    (0x001A, DataType::Unsigned56, "UNSIGNED56"),
    (0x001B, DataType::Unsigned64, "UNSIGNED64"),
];

/// The accepted `DataType=` codes, for error messages.
pub const TYPE_CODES: &str = "0x0001-0x000D, 0x000F-0x0016, 0x0018-0x001B";

impl DataType {
    /// The type for a CiA 301 data type index (the `DataType=` key of an EDS).
    pub fn from_code(code: u16) -> Option<DataType> {
        TYPES.iter().find(|(c, _, _)| *c == code).map(|(_, t, _)| *t)
    }

    pub fn code(self) -> u16 {
        TYPES.iter().find(|(_, t, _)| *t == self).map(|(c, _, _)| *c).expect("every type is in TYPES")
    }

    /// The type named on a command line: `u8`, `i16`, `u32`, `str`, ...
    pub fn from_short_name(name: &str) -> Option<DataType> {
        Some(match name.to_ascii_lowercase().as_str() {
            "bool" => DataType::Boolean,
            "i8" => DataType::Integer8,
            "i16" => DataType::Integer16,
            "i32" => DataType::Integer32,
            "i64" => DataType::Integer64,
            "u8" => DataType::Unsigned8,
            "u16" => DataType::Unsigned16,
            "u32" => DataType::Unsigned32,
            "u64" => DataType::Unsigned64,
            "f32" => DataType::Real32,
            "f64" => DataType::Real64,
            "str" | "string" => DataType::VisibleString,
            "bytes" | "octets" => DataType::OctetString,
            "domain" => DataType::Domain,
            _ => return None,
        })
    }

    pub const SHORT_NAMES: &'static str = "bool, i8, i16, i32, i64, u8, u16, u32, u64, f32, f64, str, bytes, domain";

    pub fn name(self) -> &'static str {
        TYPES.iter().find(|(_, t, _)| *t == self).map(|(_, _, n)| *n).expect("every type is in TYPES")
    }

    /// Encoded size in bytes; `None` for strings and domains, whose size is the value's.
    pub fn size(self) -> Option<usize> {
        if let Some((bits, _)) = self.integer_bits() {
            return Some(bits.div_ceil(8) as usize);
        }
        match self {
            DataType::Real32 => Some(4),
            DataType::Real64 => Some(8),
            DataType::TimeOfDay | DataType::TimeDifference => Some(6),
            _ => None,
        }
    }

    /// (width in bits, signed) of an integer type; BOOLEAN is one unsigned byte's 0..1.
    fn integer_bits(self) -> Option<(u32, bool)> {
        use DataType::*;
        Some(match self {
            Boolean => (8, false),
            Integer8 => (8, true),
            Integer16 => (16, true),
            Integer24 => (24, true),
            Integer32 => (32, true),
            Integer40 => (40, true),
            Integer48 => (48, true),
            Integer56 => (56, true),
            Integer64 => (64, true),
            Unsigned8 => (8, false),
            Unsigned16 => (16, false),
            Unsigned24 => (24, false),
            Unsigned32 => (32, false),
            Unsigned40 => (40, false),
            Unsigned48 => (48, false),
            Unsigned56 => (56, false),
            Unsigned64 => (64, false),
            _ => return None,
        })
    }

    /// Whether this is a signed integer type.
    pub fn is_signed(self) -> bool {
        self.integer_bits().is_some_and(|(_, signed)| signed)
    }

    /// The inclusive integer range of an integer type.
    pub fn integer_range(self) -> Option<(i128, i128)> {
        if self == DataType::Boolean {
            return Some((0, 1));
        }
        let (bits, signed) = self.integer_bits()?;
        Some(if signed { (-(1i128 << (bits - 1)), (1i128 << (bits - 1)) - 1) } else { (0, (1i128 << bits) - 1) })
    }

    pub fn is_numeric(self) -> bool {
        self.integer_range().is_some() || matches!(self, DataType::Real32 | DataType::Real64)
    }

    /// Parses a value of this type, strictly: the whole text, and only values the type holds.
    pub fn parse_value(self, text: &str) -> Result<Value, ValueError> {
        let t = text.trim();
        match self {
            DataType::VisibleString => Ok(Value::Text(t.to_string())),
            DataType::OctetString | DataType::Domain => parse_hex_bytes(t).map(Value::Bytes),
            // Text, as python-canopen and lely read and write it; kept as its UTF-16LE bytes.
            DataType::UnicodeString => Ok(Value::Bytes(t.encode_utf16().flat_map(u16::to_le_bytes).collect())),
            DataType::TimeOfDay | DataType::TimeDifference => {
                let b = parse_hex_bytes(t)?;
                if b.len() != 6 {
                    return Err(ValueError::WrongLength { data_type: self, got: b.len() });
                }
                Ok(Value::Bytes(b))
            }
            DataType::Real32 | DataType::Real64 => {
                let v: f64 = t.parse().map_err(|_| ValueError::Malformed {
                    text: text.to_string(),
                    expected: "a decimal number such as 1.5 or -2e-3",
                })?;
                if !v.is_finite() || (self == DataType::Real32 && v.abs() > f32::MAX as f64) {
                    return Err(ValueError::DoesNotFit { text: text.to_string(), data_type: self });
                }
                Ok(Value::Real(v))
            }
            _ => {
                let mut v = parse_integer(t)?;
                // CiA 306: a hexadecimal value of a signed type is its two's complement in
                // the type's width (maxon writes DefaultValue=0xFFFF on INTEGER16 for -1).
                if let Some((bits, true)) = self.integer_bits()
                    && is_plain_hex(t)
                    && v >= 1i128 << (bits - 1)
                    && v < 1i128 << bits
                {
                    v -= 1i128 << bits;
                }
                Value::integer(self, v).ok_or(ValueError::DoesNotFit { text: text.to_string(), data_type: self })
            }
        }
    }
}

impl fmt::Display for DataType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A typed object value.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    /// BOOLEAN and the unsigned integer types.
    Unsigned(u64),
    /// The signed integer types.
    Signed(i64),
    Real(f64),
    Text(String),
    Bytes(Vec<u8>),
}

/// Why a value was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ValueError {
    #[error("empty value where a number was expected")]
    Empty,
    #[error("{text:?} is not {expected}")]
    Malformed { text: String, expected: &'static str },
    #[error("{text:?} does not fit {data_type}{}", range_hint(*data_type))]
    DoesNotFit { text: String, data_type: DataType },
    #[error("{got} bytes cannot be a {data_type} value ({} bytes expected)", data_type.size().unwrap_or(0))]
    WrongLength { data_type: DataType, got: usize },
    #[error("a {value_kind} value cannot be stored in a {data_type} object")]
    WrongKind { value_kind: &'static str, data_type: DataType },
}

fn range_hint(t: DataType) -> String {
    match t.integer_range() {
        Some((lo, hi)) => format!(" (accepted: {lo}..={hi})"),
        None => String::new(),
    }
}

fn is_plain_hex(t: &str) -> bool {
    t.starts_with("0x") || t.starts_with("0X")
}

/// Parses an integer as CiA 306 writes them: decimal, `0x` hexadecimal, or octal with a leading 0.
pub fn parse_integer(text: &str) -> Result<i128, ValueError> {
    let t = text.trim();
    if t.is_empty() {
        return Err(ValueError::Empty);
    }
    let (negative, digits) = match t.as_bytes()[0] {
        b'-' => (true, &t[1..]),
        b'+' => (false, &t[1..]),
        _ => (false, t),
    };
    let (radix, body) = if let Some(h) = digits.strip_prefix("0x").or_else(|| digits.strip_prefix("0X")) {
        (16, h)
    } else if digits.len() > 1 && digits.starts_with('0') {
        (8, &digits[1..])
    } else {
        (10, digits)
    };
    let malformed = || ValueError::Malformed {
        text: text.to_string(),
        expected: "an integer (decimal, 0x-prefixed hexadecimal, or 0-prefixed octal)",
    };
    if body.is_empty() || !body.chars().all(|c| c.is_digit(radix)) {
        return Err(malformed());
    }
    let magnitude = u128::from_str_radix(body, radix).map_err(|_| malformed())?;
    let magnitude = i128::try_from(magnitude).map_err(|_| malformed())?;
    Ok(if negative { -magnitude } else { magnitude })
}

fn parse_hex_bytes(t: &str) -> Result<Vec<u8>, ValueError> {
    let compact: String = t.chars().filter(|c| !c.is_whitespace()).collect();
    let body = compact.strip_prefix("0x").unwrap_or(&compact);
    if !body.len().is_multiple_of(2) || !body.chars().all(|c| c.is_ascii_hexdigit()) {
        return Err(ValueError::Malformed { text: t.to_string(), expected: "hexadecimal bytes such as 0A1B2C" });
    }
    Ok((0..body.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&body[i..i + 2], 16).expect("checked hex digits"))
        .collect())
}

impl Value {
    /// The value of an integer type, if `v` is within the type's range.
    pub fn integer(data_type: DataType, v: i128) -> Option<Value> {
        let (lo, hi) = data_type.integer_range()?;
        if v < lo || v > hi {
            return None;
        }
        Some(if data_type.is_signed() { Value::Signed(v as i64) } else { Value::Unsigned(v as u64) })
    }

    /// The numeric value as `f64`, for limit comparisons and unit conversions.
    pub fn as_f64(&self) -> Option<f64> {
        match self {
            Value::Unsigned(v) => Some(*v as f64),
            Value::Signed(v) => Some(*v as f64),
            Value::Real(v) => Some(*v),
            _ => None,
        }
    }

    /// The integer value, exact.
    pub fn as_i128(&self) -> Option<i128> {
        match self {
            Value::Unsigned(v) => Some(*v as i128),
            Value::Signed(v) => Some(*v as i128),
            _ => None,
        }
    }

    /// The integer value as a 16-bit word (a statusword, a controlword), if it is one.
    pub fn as_u16(&self) -> Option<u16> {
        self.as_i128().and_then(|v| u16::try_from(v).ok())
    }

    /// Orders two numeric values; integers exactly, reals as `f64`.
    pub fn numeric_cmp(&self, other: &Value) -> Option<Ordering> {
        match (self.as_i128(), other.as_i128()) {
            (Some(a), Some(b)) => Some(a.cmp(&b)),
            _ => self.as_f64()?.partial_cmp(&other.as_f64()?),
        }
    }

    /// Little-endian encoding of the value as `data_type`, checking that it fits.
    pub fn to_bytes(&self, data_type: DataType) -> Result<Vec<u8>, ValueError> {
        let does_not_fit = || ValueError::DoesNotFit { text: self.to_string(), data_type };
        match (self, data_type) {
            (Value::Text(s), DataType::VisibleString) => Ok(s.as_bytes().to_vec()),
            (Value::Bytes(b), DataType::OctetString | DataType::Domain | DataType::UnicodeString) => Ok(b.clone()),
            (Value::Bytes(b), DataType::TimeOfDay | DataType::TimeDifference) if b.len() == 6 => Ok(b.clone()),
            (Value::Real(v), DataType::Real32) => Ok((*v as f32).to_le_bytes().to_vec()),
            (Value::Real(v), DataType::Real64) => Ok(v.to_le_bytes().to_vec()),
            (Value::Unsigned(_) | Value::Signed(_), t) if t.integer_range().is_some() => {
                let v = self.as_i128().expect("integer");
                let (lo, hi) = t.integer_range().expect("integer type");
                if v < lo || v > hi {
                    return Err(does_not_fit());
                }
                let n = t.size().expect("sized");
                Ok(v.to_le_bytes()[..n].to_vec())
            }
            _ => Err(ValueError::WrongKind { value_kind: self.kind(), data_type }),
        }
    }

    /// Decodes a little-endian value of `data_type`; the length must be the type's.
    pub fn from_bytes(data_type: DataType, bytes: &[u8]) -> Result<Value, ValueError> {
        if let Some(n) = data_type.size()
            && bytes.len() != n
        {
            return Err(ValueError::WrongLength { data_type, got: bytes.len() });
        }
        Ok(match data_type {
            DataType::VisibleString => Value::Text(String::from_utf8_lossy(bytes).into_owned()),
            DataType::OctetString
            | DataType::Domain
            | DataType::UnicodeString
            | DataType::TimeOfDay
            | DataType::TimeDifference => Value::Bytes(bytes.to_vec()),
            DataType::Real32 => Value::Real(f32::from_le_bytes(bytes.try_into().expect("4 bytes")) as f64),
            DataType::Real64 => Value::Real(f64::from_le_bytes(bytes.try_into().expect("8 bytes"))),
            t if t.is_signed() => {
                // Sign-extend the type's width to 64 bits.
                let fill = if bytes[bytes.len() - 1] & 0x80 != 0 { 0xFF } else { 0 };
                let mut b = [fill; 8];
                b[..bytes.len()].copy_from_slice(bytes);
                Value::Signed(i64::from_le_bytes(b))
            }
            DataType::Boolean => {
                if bytes[0] > 1 {
                    return Err(ValueError::DoesNotFit { text: bytes[0].to_string(), data_type });
                }
                Value::Unsigned(bytes[0] as u64)
            }
            _ => {
                let mut b = [0u8; 8];
                b[..bytes.len()].copy_from_slice(bytes);
                Value::Unsigned(u64::from_le_bytes(b))
            }
        })
    }

    fn kind(&self) -> &'static str {
        match self {
            Value::Unsigned(_) | Value::Signed(_) => "integer",
            Value::Real(_) => "real",
            Value::Text(_) => "text",
            Value::Bytes(_) => "byte",
        }
    }
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Unsigned(v) => write!(f, "{v}"),
            Value::Signed(v) => write!(f, "{v}"),
            Value::Real(v) => write!(f, "{v}"),
            Value::Text(s) => write!(f, "{s}"),
            Value::Bytes(b) => {
                for byte in b {
                    write!(f, "{byte:02X}")?;
                }
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn integers_in_three_radices() {
        assert_eq!(parse_integer("0x7FFF").unwrap(), 32767);
        assert_eq!(parse_integer("32767").unwrap(), 32767);
        assert_eq!(parse_integer("017").unwrap(), 15);
        assert_eq!(parse_integer("-0x10").unwrap(), -16);
        assert_eq!(parse_integer("0").unwrap(), 0);
    }

    #[test]
    fn malformed_integers_are_refused() {
        for bad in ["", "0x", "12a", "0x1G", "08", "1.5", "--1", "1 2"] {
            assert!(parse_integer(bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn values_must_fit_their_type() {
        assert_eq!(DataType::Unsigned8.parse_value("255").unwrap(), Value::Unsigned(255));
        let err = DataType::Unsigned8.parse_value("256").unwrap_err();
        assert!(err.to_string().contains("0..=255"), "{err}");
        assert!(DataType::Unsigned16.parse_value("-1").is_err());
        assert_eq!(DataType::Integer8.parse_value("-128").unwrap(), Value::Signed(-128));
        assert!(DataType::Integer8.parse_value("-129").is_err());
        assert!(DataType::Real32.parse_value("1e39").is_err());
        assert!(DataType::Real64.parse_value("abc").is_err());
    }

    #[test]
    fn hexadecimal_values_of_signed_types_are_twos_complement_of_their_width() {
        assert_eq!(DataType::Integer16.parse_value("0xFFFF").unwrap(), Value::Signed(-1));
        assert_eq!(DataType::Integer16.parse_value("0x8000").unwrap(), Value::Signed(-32768));
        assert_eq!(DataType::Integer16.parse_value("0x7FFF").unwrap(), Value::Signed(32767));
        assert_eq!(DataType::Integer8.parse_value("0x80").unwrap(), Value::Signed(-128));
        assert_eq!(DataType::Integer24.parse_value("0xFFFFFE").unwrap(), Value::Signed(-2));
        // Wider than the type, or decimal out of range: still refused.
        assert!(DataType::Integer16.parse_value("0x10000").is_err());
        assert!(DataType::Integer16.parse_value("65535").is_err());
        // Unsigned types are unchanged.
        assert_eq!(DataType::Unsigned16.parse_value("0xFFFF").unwrap(), Value::Unsigned(65535));
    }

    #[test]
    fn every_cia_301_basic_type_has_a_code_a_name_and_a_size() {
        for code in (0x0001..=0x000D).chain(0x000F..=0x0016).chain(0x0018..=0x001B) {
            let t = DataType::from_code(code).unwrap_or_else(|| panic!("0x{code:04X} unknown"));
            assert_eq!(t.code(), code);
            assert!(!t.name().is_empty());
        }
        assert!(DataType::from_code(0x000E).is_none() && DataType::from_code(0x0017).is_none());
        assert_eq!(DataType::Integer24.size(), Some(3));
        assert_eq!(DataType::Unsigned40.size(), Some(5));
        assert_eq!(DataType::Unsigned56.integer_range(), Some((0, (1 << 56) - 1)));
        assert_eq!(DataType::Integer48.integer_range(), Some((-(1 << 47), (1 << 47) - 1)));
        assert_eq!(DataType::TimeOfDay.size(), Some(6));
        assert_eq!(DataType::UnicodeString.size(), None);
        // Odd widths round-trip, sign included.
        let v = Value::Signed(-2);
        let b = v.to_bytes(DataType::Integer24).unwrap();
        assert_eq!(b, vec![0xFE, 0xFF, 0xFF]);
        assert_eq!(Value::from_bytes(DataType::Integer24, &b).unwrap(), v);
        let u = Value::Unsigned(0x0102030405);
        let b = u.to_bytes(DataType::Unsigned40).unwrap();
        assert_eq!(Value::from_bytes(DataType::Unsigned40, &b).unwrap(), u);
        assert!(Value::Unsigned(1 << 40).to_bytes(DataType::Unsigned40).is_err());
        assert!(DataType::TimeOfDay.parse_value("0102").is_err());
    }

    #[test]
    fn little_endian_round_trip() {
        let v = Value::Unsigned(0x65766173);
        let b = v.to_bytes(DataType::Unsigned32).unwrap();
        assert_eq!(b, b"save");
        assert_eq!(Value::from_bytes(DataType::Unsigned32, &b).unwrap(), v);
        let s = Value::Signed(-2);
        assert_eq!(s.to_bytes(DataType::Integer16).unwrap(), vec![0xFE, 0xFF]);
        assert_eq!(Value::from_bytes(DataType::Integer16, &[0xFE, 0xFF]).unwrap(), s);
        assert!(Value::Unsigned(70000).to_bytes(DataType::Unsigned16).is_err());
        assert!(Value::from_bytes(DataType::Unsigned16, &[1]).is_err());
        assert!(Value::Text("x".into()).to_bytes(DataType::Unsigned8).is_err());
    }
}
