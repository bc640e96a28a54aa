//! Configuration errors: every one names the file, the line and column, and the key.

use std::fmt;

/// A configuration error at a place in a file.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct ConfigError {
    pub file: String,
    pub line: usize,
    pub column: usize,
    /// Dotted key path, e.g. `motor.resistance_ohm` or `drives[2].node_id`.
    pub key: String,
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}:{}:{}: {}: {}", self.file, self.line, self.column, self.key, self.message)
    }
}

/// `[motor]  # comment` -> `motor`; `[[drives]]` -> `drives`.
fn header_name(line: &str) -> String {
    let inner = line.trim_start_matches('[');
    inner.split(']').next().unwrap_or("").trim().to_string()
}

/// Maps byte offsets of one source text to lines and columns, and finds the key there.
pub struct SourceMap<'a> {
    pub file: &'a str,
    pub text: &'a str,
}

impl<'a> SourceMap<'a> {
    /// 1-based line and column of a byte offset.
    pub fn line_col(&self, offset: usize) -> (usize, usize) {
        let offset = offset.min(self.text.len());
        let before = &self.text[..offset];
        let line = before.matches('\n').count() + 1;
        let column = offset - before.rfind('\n').map(|i| i + 1).unwrap_or(0) + 1;
        (line, column)
    }

    pub fn error(&self, offset: usize, key: impl Into<String>, message: impl Into<String>) -> ConfigError {
        let (line, column) = self.line_col(offset);
        ConfigError { file: self.file.to_string(), line, column, key: key.into(), message: message.into() }
    }

    /// The dotted key written at an offset: the nearest `[table]` header above it and
    /// the key on its line (toml's own messages do not always name the key).
    pub fn key_at(&self, offset: usize) -> String {
        let offset = offset.min(self.text.len());
        let line_start = self.text[..offset].rfind('\n').map(|i| i + 1).unwrap_or(0);
        let line_end = self.text[offset..].find('\n').map(|i| offset + i).unwrap_or(self.text.len());
        let line = self.text[line_start..line_end].trim();
        let table = self.text[..line_start].lines().rev().map(str::trim).find(|l| l.starts_with('[')).map(header_name);
        if line.starts_with('[') {
            return header_name(line);
        }
        let key = line.split_once('=').map(|(k, _)| k.trim().to_string());
        match (table, key) {
            (Some(t), Some(k)) => format!("{t}.{k}"),
            (None, Some(k)) => k,
            (Some(t), None) => t,
            (None, None) => "(top level)".to_string(),
        }
    }

    /// Converts a toml/serde error, naming the key it concerns.
    pub fn from_toml(&self, e: &toml::de::Error) -> ConfigError {
        let offset = e.span().map(|s| s.start).unwrap_or(0);
        let message = e.message().trim().to_string();
        let mut key = self.key_at(offset);
        // For a missing field, toml points at the table that lacks it.
        if let Some(field) = message.strip_prefix("missing field `").and_then(|r| r.split('`').next()) {
            key = match e.span() {
                Some(_) if key != "(top level)" => format!("{key}.{field}"),
                _ => field.to_string(),
            };
        }
        let message = if message.starts_with("missing field") {
            format!("{message}: the key is required (see configs/wing.toml for every key with its unit)")
        } else {
            message
        };
        self.error(offset, key, message)
    }
}
