//! `morphd od check FILE...` and `morphd od show FILE INDEX[:SUB]`: vet a vendor's EDS or
//! DCF before commissioning with it, with the reader morphd itself uses.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;

use crate::gains::table::GAIN_OBJECTS;
use crate::od::eds::{self, EdsWarning, Loaded};
use crate::od::{Entry, ObjectDictionary};
use crate::wire::ObjectIndex;

#[derive(Debug, clap::Args)]
pub struct OdArgs {
    #[command(subcommand)]
    pub action: OdAction,
}

#[derive(Debug, clap::Subcommand)]
pub enum OdAction {
    /// Load each file as morphd would: objects, entries, warnings, errors (exit 1 on any error).
    Check {
        /// EDS or DCF files to vet.
        #[arg(required = true, value_name = "FILE")]
        files: Vec<PathBuf>,
        /// One JSON array, one element per file.
        #[arg(long)]
        json: bool,
    },
    /// Print one object, or one entry (INDEX:SUB), as morphd understands it.
    Show {
        /// The EDS or DCF file.
        file: PathBuf,
        /// 0x60FB, 60FB or 60FB:1 (hexadecimal, as in the EDS).
        #[arg(value_name = "INDEX[:SUB]")]
        at: String,
    },
}

pub fn run(args: &OdArgs) -> anyhow::Result<ExitCode> {
    match &args.action {
        OdAction::Check { files, json } => Ok(check(files, *json)),
        OdAction::Show { file, at } => show(file, at),
    }
}

/// What `od check` found in one file.
#[derive(Debug, serde::Serialize)]
struct FileReport {
    file: String,
    ok: bool,
    objects: usize,
    entries: usize,
    warnings: Vec<EdsWarning>,
    error: Option<String>,
    /// morphd's gain objects the file lacks (the file cannot serve as a drive's dictionary).
    missing_gain_objects: Vec<String>,
}

fn report(path: &Path) -> FileReport {
    let file = path.display().to_string();
    match eds::load_checked(path) {
        Ok(Loaded { od, warnings }) => FileReport {
            file,
            ok: true,
            objects: od.objects.len(),
            entries: od.entries().count(),
            warnings,
            error: None,
            missing_gain_objects: missing_gain_objects(&od),
        },
        Err(e) => FileReport {
            file,
            ok: false,
            objects: 0,
            entries: 0,
            warnings: Vec::new(),
            error: Some(e.to_string()),
            missing_gain_objects: Vec::new(),
        },
    }
}

fn missing_gain_objects(od: &ObjectDictionary) -> Vec<String> {
    GAIN_OBJECTS.iter().filter(|g| od.entry(g.object).is_none()).map(|g| format!("{} ({})", g.object, g.what)).collect()
}

fn check(files: &[PathBuf], json: bool) -> ExitCode {
    let reports: Vec<FileReport> = files.iter().map(|f| report(f)).collect();
    if json {
        println!("{}", serde_json::to_string_pretty(&reports).expect("plain data"));
    } else {
        for r in &reports {
            for w in &r.warnings {
                println!("{w}");
            }
            match &r.error {
                Some(e) => println!("{e}"),
                None => {
                    println!(
                        "{}: ok: {} objects, {} entries, {} warning(s)",
                        r.file,
                        r.objects,
                        r.entries,
                        r.warnings.len()
                    );
                    if !r.missing_gain_objects.is_empty() {
                        println!(
                            "{}: note: not usable as a drive dictionary by morphd, it lacks {}",
                            r.file,
                            r.missing_gain_objects.join(", ")
                        );
                    }
                }
            }
        }
    }
    if reports.iter().all(|r| r.ok) { ExitCode::SUCCESS } else { super::exit::exit(super::exit::INPUT_REFUSED) }
}

/// `INDEX` or `INDEX:SUB`, with `morphd sdo`'s parsing and range checks.
fn parse_at(at: &str) -> anyhow::Result<(u16, Option<u8>)> {
    let (index, sub) = match at.split_once(':') {
        Some((i, s)) => (i, Some(s)),
        None => (at, None),
    };
    let o = super::sdo::object(index, sub.unwrap_or("0")).with_context(|| format!("{at:?}"))?;
    Ok((o.index, sub.map(|_| o.sub)))
}

fn show(file: &Path, at: &str) -> anyhow::Result<ExitCode> {
    let (index, sub) = parse_at(at)?;
    let Loaded { od, warnings } = eds::load_checked(file)?;
    for w in &warnings {
        super::diag::bare(super::diag::Level::Warning, &w.to_string());
    }
    let Some(object) = od.object(index) else {
        anyhow::bail!("{}: object 0x{index:04X} is not in the file ({} objects)", file.display(), od.objects.len());
    };
    println!("0x{index:04X} {} ({:?}, ObjectType 0x{:X})", object.name, object.kind, object.kind.code());
    let entries: Vec<&Entry> = match sub {
        Some(s) => match object.entries.get(&s) {
            Some(e) => vec![e],
            None => {
                let subs: Vec<String> = object.entries.keys().map(u8::to_string).collect();
                anyhow::bail!("0x{index:04X} has no sub-index {s}: it has {}", subs.join(", "));
            }
        },
        None => object.entries.values().collect(),
    };
    for e in entries {
        println!("{}", describe(e));
    }
    Ok(ExitCode::SUCCESS)
}

/// One entry as one line: where, name, type, access, mapping, default, limits.
pub fn describe(e: &Entry) -> String {
    let ObjectIndex { sub, .. } = e.index;
    let mut s = format!(
        "  sub {sub}: {} {} {}{}",
        e.name,
        e.data_type,
        e.access.as_str(),
        if e.pdo_mappable { " pdo-mappable" } else { "" }
    );
    if let Some(d) = &e.default {
        s += &format!(" default={d}");
    }
    if let Some(v) = &e.parameter_value {
        s += &format!(" value={v}");
    }
    match (&e.low, &e.high) {
        (None, None) => {}
        (l, h) => {
            let show = |v: &Option<crate::od::ValueExpr>| v.as_ref().map(ToString::to_string).unwrap_or_default();
            s += &format!(" limits={}..{}", show(l), show(h));
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn index_and_sub_are_hexadecimal_as_in_the_eds() {
        assert_eq!(parse_at("0x60FB:1").unwrap(), (0x60FB, Some(1)));
        assert_eq!(parse_at("60FB").unwrap(), (0x60FB, None));
        // The whole chain, as main prints it.
        let chain = |at| format!("{:#}", parse_at(at).unwrap_err());
        assert!(chain("24827").contains("an object index is hexadecimal"), "{}", chain("24827"));
        assert!(chain("0x1FFFF").contains("an object index is hexadecimal"), "{}", chain("0x1FFFF"));
        assert!(chain("0x6040:300").contains("ambiguous"), "{}", chain("0x6040:300"));
        assert!(parse_at("x:1").is_err());
    }
}
