//! The layers of ARCHITECTURE.md, checked on the source: every `crate::` path in the
//! library's non-test code points to a module on a lower layer than its own (so there
//! is no cycle among the top-level modules), every top-level module has a layer, and the
//! supervisor's sans-I/O core imports no executor, no bus, no simulator and no tokio.
//!
//! The order is read from ARCHITECTURE.md (between `<!-- layers -->` and
//! `<!-- /layers -->`, one layer per line, bottom up), so the document and the check are
//! one list.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Layer number of each top-level module, bottom up from 0.
fn layers() -> HashMap<String, usize> {
    let doc = std::fs::read_to_string(Path::new(ROOT).join("ARCHITECTURE.md")).unwrap();
    let start = doc.find("<!-- layers -->").expect("ARCHITECTURE.md marks its layers with <!-- layers -->");
    let end = doc.find("<!-- /layers -->").expect("and <!-- /layers -->");
    let mut out = HashMap::new();
    for (level, line) in doc[start..end].lines().skip(1).filter(|l| l.trim_start().starts_with("- ")).enumerate() {
        for name in line.split('`').skip(1).step_by(2) {
            out.insert(name.to_string(), level);
        }
    }
    out
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            if p.file_name().is_some_and(|n| n != "tests") {
                rust_files(&p, out);
            }
        } else if p.extension().is_some_and(|x| x == "rs") && p.file_name().is_some_and(|n| n != "tests.rs") {
            out.push(p);
        }
    }
}

/// The code of a file without its test module and its comments, line by line.
fn code_lines(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut prev_cfg_test = false;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.split("//").next().unwrap_or("").to_string();
        let t = line.trim();
        if prev_cfg_test && t.starts_with("mod ") {
            break;
        }
        prev_cfg_test = t == "#[cfg(test)]";
        out.push((i + 1, line));
    }
    out
}

/// The top-level modules a line names with `crate::` (`crate::a::b`, `crate::{a, b::c}`).
fn crate_refs(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = line;
    while let Some(i) = rest.find("crate::") {
        let after = &rest[i + "crate::".len()..];
        if let Some(list) = after.strip_prefix('{') {
            let body = &list[..list.find('}').unwrap_or(list.len())];
            for item in body.split(',') {
                let name: String = item.trim().chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
                if !name.is_empty() {
                    out.push(name);
                }
            }
        } else {
            let name: String = after.chars().take_while(|c| c.is_alphanumeric() || *c == '_').collect();
            out.push(name);
        }
        rest = after;
    }
    out
}

/// What is wrong with one file: upward imports, and the core's forbidden ones.
fn check_file(rel: &str, text: &str, layers: &HashMap<String, usize>) -> Vec<String> {
    let own = rel.trim_start_matches("src/").split(['/', '.']).next().unwrap().to_string();
    let Some(&mine) = layers.get(&own) else {
        return vec![format!("{rel}: module `{own}` has no layer in ARCHITECTURE.md")];
    };
    let core = rel.starts_with("src/daemon/core/");
    let mut bad = Vec::new();
    for (n, line) in code_lines(text) {
        for target in crate_refs(&line) {
            if target == own {
                continue;
            }
            match layers.get(&target) {
                Some(&theirs) if theirs >= mine => bad.push(format!(
                    "{rel}:{n}: `crate::{target}` from `{own}` (layer {mine}) points to layer {theirs}: a module imports only lower layers"
                )),
                _ => {}
            }
        }
        if core {
            for forbidden in ["bus", "sim", "api", "cli"] {
                if crate_refs(&line).iter().any(|t| t == forbidden) {
                    bad.push(format!("{rel}:{n}: the sans-I/O core imports `crate::{forbidden}`"));
                }
            }
            for executor in ["supervisor", "recorder", "procedures", "commission", "recording_dir", "history"] {
                if line.contains(&format!("daemon::{executor}")) || line.contains(&format!("super::{executor}")) {
                    bad.push(format!("{rel}:{n}: the sans-I/O core imports the executor `daemon::{executor}`"));
                }
            }
            if line.contains("tokio::") {
                bad.push(format!("{rel}:{n}: the sans-I/O core uses tokio"));
            }
        }
    }
    bad
}

#[test]
fn every_import_points_down_the_documented_layers() {
    let layers = layers();
    assert!(layers.len() >= 10, "the layer list was not read: {layers:?}");
    let lib = std::fs::read_to_string(Path::new(ROOT).join("src/lib.rs")).unwrap();
    let mut bad = Vec::new();
    for line in lib.lines().filter_map(|l| l.trim().strip_prefix("pub mod ")) {
        let name = line.trim_end_matches(';');
        if !layers.contains_key(name) {
            bad.push(format!("src/lib.rs: module `{name}` has no layer in ARCHITECTURE.md"));
        }
    }
    let mut files = Vec::new();
    rust_files(&Path::new(ROOT).join("src"), &mut files);
    for f in &files {
        let rel = f.strip_prefix(ROOT).unwrap().to_string_lossy().trim_start_matches('/').to_string();
        if rel == "src/lib.rs" || rel == "src/main.rs" {
            continue;
        }
        bad.extend(check_file(&rel, &std::fs::read_to_string(f).unwrap(), &layers));
    }
    assert!(files.len() > 100, "the source was not read");
    assert!(bad.is_empty(), "{} import(s) against ARCHITECTURE.md's layers:\n{}", bad.len(), bad.join("\n"));
}

/// The check itself: an upward import, one in a `use crate::{..}` list, and the core's
/// executor import are found; a test module and a comment are not code.
#[test]
fn the_check_finds_an_upward_import() {
    let layers = layers();
    let found = check_file("src/od/x.rs", "use crate::wire::NodeId;\nuse crate::daemon::status::Mode;\n", &layers);
    assert_eq!(found.len(), 1, "{found:?}");
    assert!(found[0].starts_with("src/od/x.rs:2: `crate::daemon` from `od`"), "{found:?}");
    let found = check_file("src/config/x.rs", "use crate::{model::Motor, sim::Fault};\n", &layers);
    assert_eq!(found.len(), 1, "{found:?}");
    let found = check_file("src/daemon/core/x.rs", "use super::recorder::Counts;\nuse crate::bus::X;\n", &layers);
    assert_eq!(found.len(), 2, "{found:?}");
    let quiet = "// crate::cli is named here\n#[cfg(test)]\nmod tests {\n    use crate::cli::X;\n}\n";
    assert!(check_file("src/od/x.rs", quiet, &layers).is_empty());
}

/// canopen-rs gives codecs only (ARCHITECTURE.md, "Why canopen-rs for codecs only"): no
/// code outside `src/canopen/` names it, so none of its types is in our public API.
#[test]
fn canopen_rs_is_named_only_inside_the_protocol_core() {
    let mut files = Vec::new();
    rust_files(&Path::new(ROOT).join("src"), &mut files);
    let mut bad = Vec::new();
    for f in &files {
        let rel = f.strip_prefix(ROOT).unwrap().to_string_lossy().trim_start_matches('/').to_string();
        if rel.starts_with("src/canopen/") {
            continue;
        }
        for (n, line) in code_lines(&std::fs::read_to_string(f).unwrap()) {
            if line.contains("canopen_rs") {
                bad.push(format!("{rel}:{n}: {}", line.trim()));
            }
        }
    }
    assert!(bad.is_empty(), "canopen-rs named outside src/canopen/:\n{}", bad.join("\n"));
}
