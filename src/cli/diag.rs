//! A tool's own lines on stderr (an error, a warning, a note) in the log's format: plain
//! `error: ...` for people, one JSON object per line with `--log-format json`, so that a
//! log collector reads every line of stderr. Never panics on a closed stderr.

use std::sync::atomic::{AtomicBool, Ordering};

static JSON: AtomicBool = AtomicBool::new(false);

/// Set once by `main` from `--log-format`.
pub fn set_json(on: bool) {
    JSON.store(on, Ordering::Relaxed);
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Level {
    Error,
    Warning,
    Note,
}

/// The text of one line in the present format; `fields` go into the JSON's `fields`.
pub fn format_line(level: Level, message: &str, fields: serde_json::Value) -> String {
    if JSON.load(Ordering::Relaxed) {
        let mut f = match fields {
            serde_json::Value::Object(m) => m,
            _ => serde_json::Map::new(),
        };
        f.insert("message".into(), message.into());
        let level = match level {
            Level::Error => "ERROR",
            Level::Warning => "WARN",
            Level::Note => "INFO",
        };
        format!("{}\n", serde_json::json!({ "level": level, "fields": f, "target": "morphd" }))
    } else {
        let prefix = match level {
            Level::Error => "error: ",
            Level::Warning => "warning: ",
            Level::Note => "note: ",
        };
        format!("{prefix}{message}\n")
    }
}

/// Writes one line to stderr in the present format.
pub fn line(level: Level, message: &str) {
    let text = format_line(level, message, serde_json::Value::Null);
    let _ = std::io::Write::write_all(&mut std::io::stderr(), text.as_bytes());
}

/// A line that says its own level in text (an EDS warning: `file:3: [X] warning: ...`):
/// no prefix in text, the level in JSON.
pub fn bare(level: Level, message: &str) {
    let text = if JSON.load(Ordering::Relaxed) {
        format_line(level, message, serde_json::Value::Null)
    } else {
        format!("{message}\n")
    };
    let _ = std::io::Write::write_all(&mut std::io::stderr(), text.as_bytes());
}

pub fn error(message: &str) {
    line(Level::Error, message);
}

pub fn warning(message: &str) {
    line(Level::Warning, message);
}

pub fn note(message: &str) {
    line(Level::Note, message);
}
