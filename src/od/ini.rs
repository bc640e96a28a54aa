//! A strict INI tokeniser for EDS/DCF files that keeps the line of every section and key.
//!
//! CiA 306 files are INI: `[section]`, `key=value`, comments starting with `;`.
//! Section and key names are compared without regard to case. Duplicates and
//! lines that are neither are errors, never skipped.

use std::collections::HashMap;

/// One `key=value` line.
#[derive(Debug, Clone)]
pub struct IniEntry {
    pub key: String,
    pub value: String,
    pub line: usize,
}

/// One `[section]` with its entries in file order.
#[derive(Debug, Clone)]
pub struct IniSection {
    pub name: String,
    pub line: usize,
    pub entries: Vec<IniEntry>,
    by_key: HashMap<String, usize>,
}

impl IniSection {
    pub fn get(&self, key: &str) -> Option<&IniEntry> {
        self.by_key.get(&key.to_ascii_lowercase()).map(|&i| &self.entries[i])
    }
}

/// A tokenised INI file.
#[derive(Debug, Clone, Default)]
pub struct IniFile {
    pub sections: Vec<IniSection>,
    by_name: HashMap<String, usize>,
    /// Lines that start with `#`: CiA 306 comments start with `;`, but vendor files use
    /// `#` too (python-canopen's e35.eds comments keys out so), and Python's INI reader
    /// takes both. Read as comments; the EDS reader warns about them.
    pub hash_comments: Vec<usize>,
    /// Lines whose value ends in a `;` comment after white space (`Value=1 ; note`, as in
    /// Elmo's DCFs): CiA 306 has comments on lines of their own only, Python's INI reader
    /// as python-canopen sets it up (`inline_comment_prefixes=(';',)`) cuts them off.
    /// Cut off the same way; the EDS reader warns about them.
    pub inline_comments: Vec<usize>,
}

/// A line that is not INI (its line is in the variant; the messages leave it to the
/// caller, which prints it once with the file name).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IniError {
    #[error("{text:?} is neither a [section], a key=value line nor a ; comment")]
    NotIni { line: usize, text: String },
    #[error("key {key:?} stands before any [section]")]
    KeyOutsideSection { line: usize, key: String },
    #[error("section [{name}] appears twice (first at line {first})")]
    DuplicateSection { line: usize, name: String, first: usize },
    #[error("key {key:?} appears twice in [{section}] (first at line {first})")]
    DuplicateKey { line: usize, section: String, key: String, first: usize },
}

/// Where a `;` comment starts in a value: a `;` after white space, as Python's INI
/// reader finds one (a `;` inside a word, `a;b`, is part of the value).
fn inline_comment(value: &str) -> Option<usize> {
    let bytes = value.as_bytes();
    (1..bytes.len()).find(|&i| bytes[i] == b';' && bytes[i - 1].is_ascii_whitespace())
}

impl IniFile {
    pub fn parse(text: &str) -> Result<IniFile, IniError> {
        let mut file = IniFile::default();
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let t = raw.trim();
            if t.is_empty() || t.starts_with(';') {
                continue;
            }
            if t.starts_with('#') {
                file.hash_comments.push(line);
                continue;
            }
            if let Some(name) = t.strip_prefix('[').and_then(|r| r.strip_suffix(']')) {
                let name = name.trim().to_string();
                let folded = name.to_ascii_lowercase();
                if let Some(&first) = file.by_name.get(&folded) {
                    return Err(IniError::DuplicateSection { line, name, first: file.sections[first].line });
                }
                file.by_name.insert(folded, file.sections.len());
                file.sections.push(IniSection { name, line, entries: Vec::new(), by_key: HashMap::new() });
                continue;
            }
            let Some((key, value)) = t.split_once('=') else {
                return Err(IniError::NotIni { line, text: raw.to_string() });
            };
            let key = key.trim().to_string();
            if key.is_empty() {
                return Err(IniError::NotIni { line, text: raw.to_string() });
            }
            let Some(section) = file.sections.last_mut() else {
                return Err(IniError::KeyOutsideSection { line, key });
            };
            let folded = key.to_ascii_lowercase();
            if let Some(&first) = section.by_key.get(&folded) {
                return Err(IniError::DuplicateKey {
                    line,
                    section: section.name.clone(),
                    key,
                    first: section.entries[first].line,
                });
            }
            let value = match inline_comment(value) {
                Some(at) => {
                    file.inline_comments.push(line);
                    &value[..at]
                }
                None => value,
            };
            section.by_key.insert(folded, section.entries.len());
            section.entries.push(IniEntry { key, value: value.trim().to_string(), line });
        }
        Ok(file)
    }

    pub fn section(&self, name: &str) -> Option<&IniSection> {
        self.by_name.get(&name.to_ascii_lowercase()).map(|&i| &self.sections[i])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_semicolon_comment_after_a_value_is_cut_off_and_its_line_kept() {
        let f = IniFile::parse("[A]\nx=0x10 ; the gain\ny=a;b\nz=two\t; tab\n").unwrap();
        let a = f.section("a").unwrap();
        assert_eq!(a.get("x").unwrap().value, "0x10");
        assert_eq!(a.get("y").unwrap().value, "a;b", "a ';' inside a word is the value's");
        assert_eq!(a.get("z").unwrap().value, "two");
        assert_eq!(f.inline_comments, vec![2, 4]);
    }

    #[test]
    fn sections_and_keys_keep_their_lines() {
        let f = IniFile::parse("; c\n[A]\nx = 1\n\n[b]\nY=two words\n").unwrap();
        let a = f.section("a").unwrap();
        assert_eq!(a.line, 2);
        assert_eq!(a.get("X").unwrap().value, "1");
        assert_eq!(a.get("x").unwrap().line, 3);
        assert_eq!(f.section("B").unwrap().get("y").unwrap().value, "two words");
    }

    #[test]
    fn junk_and_duplicates_are_errors() {
        assert!(matches!(IniFile::parse("[a]\njunk\n"), Err(IniError::NotIni { line: 2, .. })));
        assert!(matches!(IniFile::parse("x=1\n"), Err(IniError::KeyOutsideSection { line: 1, .. })));
        assert!(matches!(IniFile::parse("[a]\n[A]\n"), Err(IniError::DuplicateSection { line: 2, first: 1, .. })));
        assert!(matches!(IniFile::parse("[a]\nk=1\nK=2\n"), Err(IniError::DuplicateKey { line: 3, first: 2, .. })));
    }
}
