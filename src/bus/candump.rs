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
    #[error("{file}: {cause}")]
    Io { file: String, cause: io::Error },
}

impl LogRecord {
    /// The record as a candump line (no newline).
    pub fn to_line(&self) -> String {
        format!("({}.{:06}) {} {}", self.time.as_secs(), self.time.subsec_micros(), self.iface, self.frame)
    }
}

/// The CANopen frame of a candump record: a classic frame with an 11-bit identifier, data
/// or remote; `None` for what CANopen does not use here (29-bit identifiers, error and FD
/// frames).
pub fn canopen_frame(frame: &socketcan::CanAnyFrame) -> Option<Frame> {
    use socketcan::{CanAnyFrame, EmbeddedFrame, Id};
    let standard = |id: Id| match id {
        Id::Standard(id) => CobId::new(id.as_raw()).ok(),
        Id::Extended(_) => None,
    };
    match frame {
        CanAnyFrame::Normal(f) => standard(f.id()).and_then(|c| Frame::new(c, f.data()).ok()),
        CanAnyFrame::Remote(f) => standard(f.id()).map(|c| Frame::remote(c, u8::try_from(f.dlc()).unwrap_or(8))),
        CanAnyFrame::Error(_) | CanAnyFrame::Fd(_) => None,
    }
}

/// Parses one line with the socketcan crate's candump reader (the one `monitor --replay`
/// uses); `file` and `line` name it in errors.
pub fn parse_line(text: &str, file: &str, line: usize) -> Result<LogRecord, CandumpError> {
    let bad = |reason: String| CandumpError::Malformed { file: file.to_string(), line, text: text.to_string(), reason };
    // can-utils (canplayer's `parse_canframe`) takes '.' between data bytes; the crate's
    // reader does not: they go before it reads the line.
    let line_text = match text.split_once('#') {
        Some((head, data)) if data.contains('.') => format!("{head}#{}", data.replace('.', "")),
        _ => text.to_string(),
    };
    let rec = match socketcan::dump::Reader::from_reader(line_text.as_bytes()).next_record() {
        Ok(Some(rec)) => rec,
        Ok(None) => return Err(bad("an empty line".into())),
        Err(e) => return Err(bad(e.to_string())),
    };
    let frame = canopen_frame(&rec.frame)
        .ok_or_else(|| bad(format!("{:X} is not a CANopen frame (11-bit identifier, classic CAN)", rec.frame)))?;
    Ok(LogRecord { time: Duration::from_micros(rec.t_us), iface: rec.device, frame })
}

/// Reads every record of a log; blank lines are allowed, anything else malformed is an error.
pub fn read_all(reader: impl BufRead, file: &str) -> Result<Vec<LogRecord>, CandumpError> {
    let mut out = Vec::new();
    for (i, line) in reader.lines().enumerate() {
        let line = line.map_err(|cause| CandumpError::Io { file: file.to_string(), cause })?;
        if line.trim().is_empty() {
            continue;
        }
        out.push(parse_line(line.trim(), file, i + 1)?);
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
        let r = parse_line("(1436509052.249713) vcan0 181#0102AABB", "t", 1).unwrap();
        assert_eq!(r.time, Duration::new(1436509052, 249_713_000));
        assert_eq!(r.frame.raw_id(), 0x181);
        assert_eq!(r.frame.data(), &[1, 2, 0xAA, 0xBB]);
        assert_eq!(r.to_line(), "(1436509052.249713) vcan0 181#0102AABB");
        let e = parse_line("(0.000001) can0 080#", "t", 1).unwrap();
        assert!(e.frame.is_empty());
        assert_eq!(e.to_line(), "(0.000001) can0 080#");
        let rtr = parse_line("(1.000000) can0 701#R", "t", 1).unwrap();
        assert!(rtr.frame.is_remote());
        assert_eq!(rtr.to_line(), "(1.000000) can0 701#R");
        let dotted = parse_line("(1.000000) can0 181#01.02", "t", 1).unwrap();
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
            let err = parse_line(text, "run.log", i + 7).unwrap_err();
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
