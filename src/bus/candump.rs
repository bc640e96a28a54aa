//! candump log files, as `candump -l` writes and `canplayer` reads them:
//! `(1436509052.249713) vcan0 123#DEADBEEF`, one frame a line.

use std::io::{self, BufRead, Write};
use std::time::Duration;

use crate::canopen::{CobId, Frame};

/// One logged frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LogRecord {
    /// Time since the Unix epoch (candump's timestamp), to the microsecond.
    pub time: Duration,
    pub iface: String,
    pub frame: Frame,
}

/// A line that is not a candump record.
#[derive(Debug, thiserror::Error)]
pub enum CandumpError {
    #[error("{file}:{line}: {reason}: {text:?} (expected e.g. \"(1436509052.249713) vcan0 181#0102\")")]
    Malformed { file: String, line: usize, text: String, reason: String },
    #[error("{file}: {source}")]
    Io { file: String, source: io::Error },
}

impl LogRecord {
    /// The record as a candump line (no newline).
    pub fn to_line(&self) -> String {
        format!("({}.{:06}) {} {}", self.time.as_secs(), self.time.subsec_micros(), self.iface, self.frame)
    }

    /// Parses one line; `file` and `line` name it in errors.
    pub fn parse(text: &str, file: &str, line: usize) -> Result<LogRecord, CandumpError> {
        let bad = |reason: &str| CandumpError::Malformed {
            file: file.to_string(),
            line,
            text: text.to_string(),
            reason: reason.to_string(),
        };
        let mut parts = text.split_whitespace();
        let (Some(ts), Some(iface), Some(body), None) = (parts.next(), parts.next(), parts.next(), parts.next()) else {
            return Err(bad("a record has three fields: (timestamp) interface ID#DATA"));
        };
        let ts = ts
            .strip_prefix('(')
            .and_then(|t| t.strip_suffix(')'))
            .ok_or_else(|| bad("the timestamp is not in parentheses"))?;
        let (secs, micros) = ts.split_once('.').ok_or_else(|| bad("the timestamp has no '.'"))?;
        let all_digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
        if !all_digits(secs) || micros.len() != 6 || !all_digits(micros) {
            return Err(bad("the timestamp is not seconds.microseconds (6 digits)"));
        }
        let secs: u64 = secs.parse().map_err(|_| bad("the timestamp's seconds do not fit 64 bits"))?;
        let micros: u32 = micros.parse().expect("six digits");
        if body.contains("##") {
            return Err(bad("CAN FD frames (##) are not CANopen classic frames"));
        }
        let (id, data) = body.split_once('#').ok_or_else(|| bad("the frame has no '#'"))?;
        if id.len() != 3 {
            return Err(bad(if id.len() == 8 {
                "29-bit identifiers are not used by CANopen"
            } else {
                "the identifier is not 3 hex digits"
            }));
        }
        let raw = u16::from_str_radix(id, 16).map_err(|_| bad("the identifier is not hexadecimal"))?;
        let cob = CobId::new(raw).map_err(|_| bad("the identifier is above 0x7FF"))?;
        let frame = if let Some(len) = data.strip_prefix('R') {
            let len = if len.is_empty() {
                0
            } else {
                len.parse::<u8>().ok().filter(|l| *l <= 8).ok_or_else(|| bad("a remote frame length is 0..8"))?
            };
            Frame::remote(cob, len)
        } else {
            let clean: String = data.chars().filter(|c| *c != '.').collect();
            if !clean.len().is_multiple_of(2) || clean.len() > 16 || !clean.chars().all(|c| c.is_ascii_hexdigit()) {
                return Err(bad("the data is not 0..8 bytes of hex pairs"));
            }
            let bytes: Vec<u8> =
                (0..clean.len()).step_by(2).map(|i| u8::from_str_radix(&clean[i..i + 2], 16).expect("hex")).collect();
            Frame::new(cob, &bytes).expect("at most 8 bytes")
        };
        Ok(LogRecord { time: Duration::new(secs, micros * 1000), iface: iface.to_string(), frame })
    }
}

/// Reads every record of a log; blank lines are allowed, anything else malformed is an error.
pub fn read_all(reader: impl BufRead, file: &str) -> Result<Vec<LogRecord>, CandumpError> {
    let mut out = Vec::new();
    for (i, line) in reader.lines().enumerate() {
        let line = line.map_err(|source| CandumpError::Io { file: file.to_string(), source })?;
        if line.trim().is_empty() {
            continue;
        }
        out.push(LogRecord::parse(line.trim(), file, i + 1)?);
    }
    Ok(out)
}

/// Writes records, counting them; `flush` before relying on the file.
pub struct CandumpWriter<W: Write> {
    out: io::BufWriter<W>,
    pub written: u64,
}

impl<W: Write> CandumpWriter<W> {
    pub fn new(out: W) -> Self {
        CandumpWriter { out: io::BufWriter::new(out), written: 0 }
    }

    pub fn write(&mut self, r: &LogRecord) -> io::Result<()> {
        writeln!(self.out, "{}", r.to_line())?;
        self.written += 1;
        Ok(())
    }

    /// A line already in candump syntax (a 29-bit or error frame).
    pub fn write_raw(&mut self, line: &str) -> io::Result<()> {
        writeln!(self.out, "{line}")?;
        self.written += 1;
        Ok(())
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_forms() {
        let r = LogRecord::parse("(1436509052.249713) vcan0 181#0102AABB", "t", 1).unwrap();
        assert_eq!(r.time, Duration::new(1436509052, 249_713_000));
        assert_eq!(r.frame.raw_id(), 0x181);
        assert_eq!(r.frame.data(), &[1, 2, 0xAA, 0xBB]);
        assert_eq!(r.to_line(), "(1436509052.249713) vcan0 181#0102AABB");
        let e = LogRecord::parse("(0.000001) can0 080#", "t", 1).unwrap();
        assert!(e.frame.is_empty());
        assert_eq!(e.to_line(), "(0.000001) can0 080#");
        let rtr = LogRecord::parse("(1.000000) can0 701#R", "t", 1).unwrap();
        assert!(rtr.frame.is_remote());
        assert_eq!(rtr.to_line(), "(1.000000) can0 701#R");
        let dotted = LogRecord::parse("(1.000000) can0 181#01.02", "t", 1).unwrap();
        assert_eq!(dotted.frame.data(), &[1, 2]);
    }

    #[test]
    fn malformed_lines_name_their_line() {
        let cases = [
            "181#0102",
            "(1.5) can0 181#01",
            "(1.000000) can0 181-01",
            "(1.000000) can0 12345678#01",
            "(1.000000) can0 181#012",
            "(1.000000) can0 181#010203040506070809",
            "(1.000000) can0 8FF#01",
            "(1.000000) can0 181##1",
            "(x.000000) can0 181#01",
            "(1.000000) can0 181#01 extra",
        ];
        for (i, text) in cases.iter().enumerate() {
            let err = LogRecord::parse(text, "run.log", i + 7).unwrap_err();
            let msg = err.to_string();
            assert!(msg.starts_with(&format!("run.log:{}:", i + 7)), "{msg}");
        }
        let log = "(1.000000) can0 181#01\n\n(1.000100) can0 zzz#01\n";
        let err = read_all(log.as_bytes(), "x.log").unwrap_err();
        assert!(err.to_string().starts_with("x.log:3:"), "{err}");
    }

    #[test]
    fn writer_counts_and_reader_reads_back() {
        let mut w = CandumpWriter::new(Vec::new());
        for i in 0..3u16 {
            let r = LogRecord {
                time: Duration::from_micros(1_000_000 + u64::from(i)),
                iface: "vcan0".into(),
                frame: Frame::internal(0x181 + i, &[i as u8]),
            };
            w.write(&r).unwrap();
        }
        w.flush().unwrap();
        assert_eq!(w.written, 3);
        let bytes = w.out.into_inner().unwrap();
        let back = read_all(&bytes[..], "mem").unwrap();
        assert_eq!(back.len(), 3);
        assert_eq!(back[2].frame.raw_id(), 0x183);
        assert_eq!(back[1].time, Duration::from_micros(1_000_001));
    }
}
