//! Reading a file the user named (a configuration, an EDS, a flight-case table): only a
//! regular file, and never more than a limit, so `/dev/zero`, `/dev/urandom`, a FIFO or a
//! folder given by mistake is refused at once instead of hanging or filling memory.

use std::io::Read;
use std::path::Path;

/// The largest input file read (an EPOS2 EDS is about 100 KB).
pub const MAX_BYTES: u64 = 16 * 1024 * 1024;

/// The file's bytes; an error that says what is wrong with it otherwise.
pub fn read(path: &Path) -> std::io::Result<Vec<u8>> {
    use std::io::{Error, ErrorKind};
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        let kind = if meta.is_dir() { "a folder" } else { "not a regular file (a device, FIFO or socket)" };
        return Err(Error::new(ErrorKind::InvalidInput, format!("{kind}: give a regular file")));
    }
    if meta.len() > MAX_BYTES {
        return Err(Error::new(
            ErrorKind::InvalidInput,
            format!("{} bytes, more than the {MAX_BYTES} bytes an input file may have", meta.len()),
        ));
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    // A file that grows while read is cut at the limit, not read forever.
    std::fs::File::open(path)?.take(MAX_BYTES + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > MAX_BYTES {
        return Err(Error::new(ErrorKind::InvalidInput, format!("more than {MAX_BYTES} bytes")));
    }
    Ok(bytes)
}

/// The file as UTF-8 text, without a leading byte-order mark (spreadsheets write one).
pub fn read_text(path: &Path) -> std::io::Result<String> {
    let bytes = read(path)?;
    let text = String::from_utf8(bytes).map_err(|e| {
        let at = e.utf8_error().valid_up_to();
        let line = e.as_bytes()[..at].iter().filter(|&&b| b == b'\n').count() + 1;
        std::io::Error::new(std::io::ErrorKind::InvalidData, format!("line {line}, byte {}: not UTF-8", at + 1))
    })?;
    Ok(text.strip_prefix('\u{feff}').map(str::to_string).unwrap_or(text))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_folders_and_fifos_are_refused_at_once_and_a_bom_is_dropped() {
        for p in ["/dev/zero", "/dev/urandom", "/tmp"] {
            let e = read(Path::new(p)).unwrap_err().to_string();
            assert!(e.contains("give a regular file"), "{p}: {e}");
        }
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("bom.csv");
        std::fs::write(&f, "\u{feff}case,mach\n").unwrap();
        assert_eq!(read_text(&f).unwrap(), "case,mach\n");
        std::fs::write(&f, b"ok\n\xFF\n").unwrap();
        assert_eq!(read_text(&f).unwrap_err().to_string(), "line 2, byte 4: not UTF-8");
    }
}
