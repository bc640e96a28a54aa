//! `morphd sdo`: read and write one object of one drive, typed and checked.

use std::process::ExitCode;

use anyhow::{Context, bail};

use super::ConfigArg;
use super::bus_arg::{MasterBusArg, load_od, parse_node, runtime};
use crate::canopen::{NodeId, ObjectIndex};
use crate::od::{DataType, Value};

#[derive(Debug, clap::Args)]
pub struct SdoArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub bus: MasterBusArg,
    /// Node id of the drive, 1..=127.
    #[arg(long, value_parser = parse_node)]
    pub node: NodeId,
    /// Use SDO block transfer (CRC-checked; for large objects). An EPOS2 has none and
    /// refuses it with abort 0x05040001; morphd itself never uses it against a drive.
    #[arg(long)]
    pub block: bool,
    #[command(subcommand)]
    pub op: SdoOp,
}

#[derive(Debug, clap::Subcommand)]
pub enum SdoOp {
    /// Read INDEX SUB; TYPE (u8, i16, u32, str, ...) defaults to the EDS's.
    Read {
        /// The object's index, hexadecimal as every CANopen tool writes it: 1000 or 0x1000.
        index: String,
        /// The sub-index, hexadecimal: 0..9, or 0x0A.. (10 alone is ambiguous: write 0x10 or 0x0A).
        sub: String,
        /// The data type (u8, u16, u32, i8, i16, i32, str, ...); default: the EDS's.
        r#type: Option<String>,
    },
    /// Write VALUE as TYPE to INDEX SUB; checked against the EDS limits when the object is there.
    Write {
        /// The object's index, hexadecimal: 60F6 or 0x60F6.
        index: String,
        /// The sub-index, hexadecimal: 0..9, or 0x0A...
        sub: String,
        /// The data type (u8, u16, u32, i8, i16, i32, str, ...).
        r#type: String,
        /// The value: decimal, or hexadecimal with 0x (a number, not an index).
        value: String,
    },
}

/// INDEX and SUB from the command line, hexadecimal as every CANopen tool and EDS file
/// writes them: INDEX as 0x1000 or four hex digits (1000 means 0x1000, never decimal);
/// SUB as 0x.. or one digit 0..9. Other forms are refused with a hint, not guessed.
fn hex(s: &str) -> Option<&str> {
    s.strip_prefix("0x").or_else(|| s.strip_prefix("0X"))
}

pub(super) fn object(index: &str, sub: &str) -> anyhow::Result<ObjectIndex> {
    let i = match hex(index) {
        Some(h) if !h.is_empty() && h.len() <= 4 && h.chars().all(|c| c.is_ascii_hexdigit()) => {
            u16::from_str_radix(h, 16).expect("checked")
        }
        None if index.len() == 4 && index.chars().all(|c| c.is_ascii_hexdigit()) => {
            u16::from_str_radix(index, 16).expect("checked")
        }
        _ => bail!(
            "INDEX {index:?} is not accepted: an object index is hexadecimal, as 0x1018 or 1018 (four hex digits; 1000 means 0x1000)"
        ),
    };
    let s = match hex(sub) {
        Some(h) if !h.is_empty() && h.len() <= 2 && h.chars().all(|c| c.is_ascii_hexdigit()) => {
            u8::from_str_radix(h, 16).expect("checked")
        }
        None if sub.len() == 1 && sub.chars().all(|c| c.is_ascii_digit()) => sub.parse().expect("checked"),
        // 01..09 read the same either way.
        None if sub.len() <= 3 && sub.parse::<u8>().ok().is_some_and(|d| d < 10) => sub.parse().expect("checked"),
        None if !sub.is_empty() && sub.chars().all(|c| c.is_ascii_hexdigit()) && sub.len() <= 3 => {
            let alt = u8::from_str_radix(sub, 16).ok().map(|h| format!(" or 0x{h:02X} ({h})")).unwrap_or_default();
            let dec = sub.parse::<u8>().ok().map(|d| format!("0x{d:02X} ({d})")).unwrap_or_else(|| "0x..".into());
            bail!("SUB {sub:?} is ambiguous: write {dec}{alt}; sub-indices are hexadecimal with 0x above 9")
        }
        _ => bail!("SUB {sub:?} is not accepted: a sub-index is 0..9 or hexadecimal 0x00..=0xFF"),
    };
    Ok(ObjectIndex::new(i, s))
}

fn data_type(name: &str) -> anyhow::Result<DataType> {
    DataType::from_short_name(name)
        .ok_or_else(|| anyhow::anyhow!("TYPE {name:?} is not known; accepted: {}", DataType::SHORT_NAMES))
}

/// A value as an engineer wants to read it: decimal, and hex for unsigned integers.
pub fn show(v: &Value) -> String {
    match v {
        Value::Unsigned(x) => format!("{x} (0x{x:X})"),
        other => other.to_string(),
    }
}

pub fn run(args: &SdoArgs) -> anyhow::Result<ExitCode> {
    let config = args.config.load()?;
    let od = load_od(&config)?;
    let rt = runtime()?;
    rt.block_on(async {
        let opened = args.bus.open(&config, &od, "sdo")?;
        let (h, _task) = crate::bus::spawn_precise(opened.port, super::commission::sdo_config(&config));
        let node = args.node;
        match &args.op {
            SdoOp::Read { index, sub, r#type } => {
                let at = object(index, sub)?;
                let entry = od.entry(at);
                let t = match (r#type, entry) {
                    (Some(t), _) => Some(data_type(t)?),
                    (None, Some(e)) => Some(e.data_type),
                    (None, None) => None,
                };
                let label = entry.map(|e| format!("{at} {}", e.name)).unwrap_or_else(|| at.to_string());
                let raw = if args.block { Some(h.upload_block(node, at).await?) } else { None };
                match (t, raw) {
                    (Some(t), Some(raw)) => {
                        let v = Value::from_bytes(t, &raw).with_context(|| format!("node {node} {label}"))?;
                        println!("node {node} {label} = {} ({t}, block transfer)", show(&v));
                    }
                    (Some(t), None) => {
                        let v = h.read(node, at, t).await?;
                        println!("node {node} {label} = {} ({t})", show(&v));
                    }
                    (None, raw) => {
                        let raw = match raw {
                            Some(r) => r,
                            None => h.upload(node, at).await?,
                        };
                        println!(
                            "node {node} {label} = {} (raw bytes; not in the EDS and no TYPE given)",
                            Value::Bytes(raw)
                        );
                    }
                }
            }
            SdoOp::Write { index, sub, r#type, value } => {
                let at = object(index, sub)?;
                let t = data_type(r#type)?;
                let v = t.parse_value(value).with_context(|| format!("VALUE {value:?} as {t}"))?;
                match od.entry(at) {
                    Some(e) if e.data_type != t => bail!("{at} {} is {} in the EDS, not {t}", e.name, e.data_type),
                    Some(e) if args.block => {
                        e.check(&v, Some(node.get()))
                            .with_context(|| format!("node {node}: refused before sending"))?;
                        h.download_block(node, at, v.to_bytes(t)?).await?
                    }
                    Some(e) => h.write_entry(node, e, &v).await?,
                    None => {
                        super::diag::note(&format!("{at} is not in the EDS: only its type ({t}) was checked"));
                        if args.block {
                            h.download_block(node, at, v.to_bytes(t)?).await?;
                        } else {
                            h.write(node, at, &v, t).await?;
                        }
                    }
                }
                println!("node {node} {at} <- {} ok", show(&v));
            }
        }
        Ok(ExitCode::SUCCESS)
    })
}

#[cfg(test)]
mod tests {
    use super::object;

    #[test]
    fn indices_are_hexadecimal_and_ambiguous_forms_are_refused_with_a_hint() {
        assert_eq!(object("1000", "0").unwrap(), crate::canopen::ObjectIndex::new(0x1000, 0));
        assert_eq!(object("0x60F9", "1").unwrap(), crate::canopen::ObjectIndex::new(0x60F9, 1));
        assert_eq!(object("60f9", "0x0A").unwrap(), crate::canopen::ObjectIndex::new(0x60F9, 10));
        let e = object("4096", "0").unwrap();
        assert_eq!(e, crate::canopen::ObjectIndex::new(0x4096, 0), "four digits are hex");
        for bad in ["100", "10000", "0x", "0x12345", "x1000", "1000h", ""] {
            let e = object(bad, "0").unwrap_err().to_string();
            assert!(e.contains("hexadecimal, as 0x1018 or 1018"), "{bad}: {e}");
        }
        let e = object("1018", "10").unwrap_err().to_string();
        assert!(e.contains("ambiguous: write 0x0A (10) or 0x10 (16)"), "{e}");
        let e = object("1018", "1A").unwrap_err().to_string();
        assert!(e.contains("ambiguous: write 0x.. or 0x1A (26)"), "{e}");
        assert_eq!(object("1018", "01").unwrap(), crate::canopen::ObjectIndex::new(0x1018, 1), "01 reads the same");
        assert!(object("1018", "-1").is_err());
        assert!(object("1018", "0x100").is_err());
    }
}
