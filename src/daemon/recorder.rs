//! `--record DIR`: every frame on the bus (received and sent) as a candump log, and the
//! feedback and setpoints as CSV. Nothing is dropped: the channels are unbounded, the
//! writer counts what it wrote, and `finish` flushes.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

use tokio::sync::mpsc;

use super::feedback::Feedback;
use crate::bus::candump::LogRecord;
use crate::bus::{TapFrame, Tapped};

pub const CANDUMP_FILE: &str = "bus.log";
pub const FEEDBACK_FILE: &str = "feedback.csv";
pub const SETPOINT_FILE: &str = "setpoints.csv";
/// One JSON object per line (`daemon::events::Event`): faults with their cause, E-stops
/// and who sent them, mode changes, set-points with their flight case, refusals.
pub const EVENTS_FILE: &str = "events.jsonl";
/// The message of the last line of a recording that was closed (`Recorder::finish`); a
/// recording without it was cut short (the daemon killed, a write failed).
pub const CLOSED_MESSAGE: &str = "recording closed";
pub const FEEDBACK_HEADER: &str = "t_s,node,statusword,position_counts,position_mm,lvdt_mv,lvdt_mm";
/// `t_s,mode,dy1_mm..dyN_mm,target1_mm..targetN_mm` for N drives.
pub fn setpoint_header(drives: usize) -> String {
    let mut h = String::from("t_s,mode");
    for k in 1..=drives {
        h += &format!(",dy{k}_mm");
    }
    for k in 1..=drives {
        h += &format!(",target{k}_mm");
    }
    h
}

pub use super::status::Counts;

/// A file written in whole lines: lines are buffered and written in chunks; when a write
/// fails (disk full, a file-size limit), the file is cut back to the end of the last line
/// that reached it whole, so it always ends at a line boundary, and the lines counted as
/// written are exactly those in the file.
struct LineFile {
    file: File,
    /// Bytes in the file, all whole lines.
    offset: u64,
    buf: Vec<u8>,
    buf_lines: u64,
    /// Lines in the file.
    lines: u64,
}

const CHUNK: usize = 16 * 1024;

impl LineFile {
    fn create(path: &Path) -> std::io::Result<LineFile> {
        Ok(LineFile { file: File::create(path)?, offset: 0, buf: Vec::with_capacity(CHUNK), buf_lines: 0, lines: 0 })
    }

    fn line(&mut self, text: &str) -> std::io::Result<()> {
        self.buf.extend_from_slice(text.as_bytes());
        self.buf.push(b'\n');
        self.buf_lines += 1;
        if self.buf.len() >= CHUNK { self.flush() } else { Ok(()) }
    }

    fn flush(&mut self) -> std::io::Result<()> {
        if self.buf.is_empty() {
            return Ok(());
        }
        let result = self.file.write_all(&self.buf);
        match result {
            Ok(()) => {
                self.offset += self.buf.len() as u64;
                self.lines += self.buf_lines;
            }
            Err(_) => {
                // Keep the whole lines of the chunk that reached the file, cut the rest.
                let landed = self.file.metadata().map_or(0, |m| m.len().saturating_sub(self.offset));
                let landed = usize::try_from(landed).unwrap_or(usize::MAX);
                let part = &self.buf[..landed.min(self.buf.len())];
                let keep = part.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
                if self.file.set_len(self.offset + keep as u64).is_ok() {
                    self.offset += keep as u64;
                    self.lines += part[..keep].iter().filter(|&&b| b == b'\n').count() as u64;
                } else {
                    let _ = self.file.set_len(self.offset);
                }
            }
        }
        self.buf.clear();
        self.buf_lines = 0;
        result
    }
}

pub struct Recorder {
    dir: PathBuf,
    iface: String,
    candump: LineFile,
    feedback: LineFile,
    setpoints: LineFile,
    events: LineFile,
    pub counts: Counts,
    /// Why recording stopped (the first failed write), if it did.
    failed: Option<String>,
    /// The latest time written (seconds since supervision started).
    last_t_s: f64,
}

impl Recorder {
    pub fn create(dir: &Path, iface: &str, drives: usize) -> std::io::Result<Recorder> {
        std::fs::create_dir_all(dir)?;
        let mut feedback = LineFile::create(&dir.join(FEEDBACK_FILE))?;
        feedback.line(FEEDBACK_HEADER)?;
        let mut setpoints = LineFile::create(&dir.join(SETPOINT_FILE))?;
        setpoints.line(&setpoint_header(drives))?;
        let mut r = Recorder {
            dir: dir.to_path_buf(),
            iface: iface.to_string(),
            candump: LineFile::create(&dir.join(CANDUMP_FILE))?,
            feedback,
            setpoints,
            events: LineFile::create(&dir.join(EVENTS_FILE))?,
            counts: Counts::default(),
            failed: None,
            last_t_s: 0.0,
        };
        // The folder must take a write now: a recording that cannot start is an error.
        r.feedback.flush()?;
        r.setpoints.flush()?;
        r.update();
        Ok(r)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Why the recording stopped, if it did (disk full, say): said once, in the log.
    pub fn failed(&self) -> Option<&str> {
        self.failed.as_deref()
    }

    fn update(&mut self) {
        self.counts.frames_written = self.candump.lines;
        // The headers are not rows.
        self.counts.feedback_rows = self.feedback.lines.saturating_sub(1);
        self.counts.setpoint_rows = self.setpoints.lines.saturating_sub(1);
        self.counts.event_rows = self.events.lines;
        self.counts.failed = self.failed.is_some();
    }

    /// A write failed: recording stops here, every file cut at a line boundary.
    fn fail(&mut self, what: &str, e: &std::io::Error) {
        if self.failed.is_some() {
            return;
        }
        for f in [&mut self.candump, &mut self.feedback, &mut self.setpoints, &mut self.events] {
            let _ = f.flush();
        }
        let text = format!(
            "recording to {} STOPPED: writing {what}: {e}; supervision goes on, the files end at the last whole line",
            self.dir.display()
        );
        // Said once, by the supervisor, in its log (and so in the process's log).
        self.failed = Some(text);
        self.update();
    }

    fn written(&mut self, what: &str, r: std::io::Result<()>) {
        match r {
            Ok(()) => self.update(),
            Err(e) => self.fail(what, &e),
        }
    }

    pub fn frame(&mut self, t: &Tapped) {
        self.counts.frames_received += 1;
        if self.failed.is_some() {
            return;
        }
        let time = t.wall.duration_since(UNIX_EPOCH).unwrap_or_default();
        let line = match &t.frame {
            TapFrame::CanOpen(frame) => LogRecord { time, iface: self.iface.clone(), frame: *frame }.to_line(),
            // 29-bit and error frames in candump syntax: the line a `candump -l` writes.
            TapFrame::Foreign(body) => {
                format!("({}.{:06}) {} {body}", time.as_secs(), time.subsec_micros(), self.iface)
            }
        };
        let r = self.candump.line(&line);
        self.written(CANDUMP_FILE, r);
    }

    pub fn feedback(&mut self, t_s: f64, f: &Feedback) {
        if self.failed.is_some() {
            return;
        }
        self.last_t_s = self.last_t_s.max(t_s);
        let row = format!(
            "{t_s:.4},{},{},{},{:.5},{},{:.5}",
            f.node, f.statusword, f.position_counts, f.position_mm, f.lvdt_mv, f.lvdt_mm
        );
        let r = self.feedback.line(&row);
        self.written(FEEDBACK_FILE, r);
    }

    pub fn setpoint(&mut self, t_s: f64, mode: &str, dy: &[f64], target: &[f64]) {
        if self.failed.is_some() {
            return;
        }
        let mut row = format!("{t_s:.4},{mode}");
        for v in dy.iter().chain(target) {
            row += &format!(",{v:.4}");
        }
        // Written through at once: a setpoint row is never lost to a crash (kill -9).
        let r = self.setpoints.line(&row).and_then(|()| self.setpoints.flush());
        self.written(SETPOINT_FILE, r);
    }

    /// An event, written through at once as a set-point is (a crash loses none).
    pub fn event(&mut self, e: &crate::daemon::events::Event) {
        if self.failed.is_some() {
            return;
        }
        self.last_t_s = self.last_t_s.max(e.t_s);
        let line = serde_json::to_string(e).expect("an event serialises");
        let r = self.events.line(&line).and_then(|()| self.events.flush());
        self.written(EVENTS_FILE, r);
    }

    /// Writes out the batched feedback and bus.log lines. The supervisor calls it once
    /// per SYNC period, so a crash loses at most one period of them.
    pub fn flush_batched(&mut self) {
        if self.failed.is_some() {
            return;
        }
        let r = self.candump.flush();
        self.written(CANDUMP_FILE, r);
        if self.failed.is_some() {
            return;
        }
        let r = self.feedback.flush();
        self.written(FEEDBACK_FILE, r);
    }

    /// Drains what is still queued and writes every file out.
    pub fn finish(&mut self, tap: &mut mpsc::UnboundedReceiver<Tapped>) -> Counts {
        while let Ok(t) = tap.try_recv() {
            self.frame(&t);
        }
        for (what, i) in [(CANDUMP_FILE, 0), (FEEDBACK_FILE, 1), (SETPOINT_FILE, 2)] {
            if self.failed.is_some() {
                break;
            }
            let f = match i {
                0 => &mut self.candump,
                1 => &mut self.feedback,
                _ => &mut self.setpoints,
            };
            let r = f.flush();
            self.written(what, r);
        }
        if self.failed.is_none() {
            // The closing line: what a report checks to tell a whole recording from one
            // cut short.
            let c = self.counts;
            let mut e = crate::daemon::events::Event::info(
                crate::daemon::events::Kind::Service,
                format!(
                    "{CLOSED_MESSAGE}: {} of {} frames written, {} feedback rows, {} setpoint rows",
                    c.frames_written, c.frames_received, c.feedback_rows, c.setpoint_rows
                ),
            );
            e.t_s = self.last_t_s;
            self.event(&e);
        }
        self.counts
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::TapDirection;
    use crate::canopen::{CobId, Frame};
    use std::time::Duration;

    /// A setpoint row is in the file as soon as it is recorded; feedback rows once the
    /// supervisor's per-period flush has run (kill -9 loses at most that period).
    #[test]
    fn setpoints_are_written_through_and_feedback_within_a_flush() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = Recorder::create(dir.path(), "can0", 4).unwrap();
        r.setpoint(1.5, "manual", &[0.5; 4], &[0.5; 4]);
        let text = std::fs::read_to_string(dir.path().join(SETPOINT_FILE)).unwrap();
        assert!(text.lines().nth(1).is_some_and(|l| l.starts_with("1.5000,manual,0.5000")), "{text}");
        let f = Feedback {
            node: crate::canopen::NodeId::new(1).unwrap(),
            statusword: 0x0637,
            position_counts: 2048,
            position_mm: 0.5,
            lvdt_mv: 500,
            lvdt_mm: 0.5,
        };
        r.feedback(1.51, &f);
        let rows = || std::fs::read_to_string(dir.path().join(FEEDBACK_FILE)).unwrap().lines().count();
        assert_eq!(rows(), 1, "batched: only the header so far");
        r.flush_batched();
        assert_eq!(rows(), 2);
        assert_eq!(r.counts.feedback_rows, 1);
    }

    /// 29-bit and error frames go into bus.log in candump syntax, between the CANopen
    /// ones, counted; the socketcan crate's candump parser reads the file back whole.
    #[test]
    fn foreign_frames_are_recorded_in_candump_syntax() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = Recorder::create(dir.path(), "can0", 4).unwrap();
        let wall = UNIX_EPOCH + Duration::from_micros(1_700_000_000_123_456);
        let tap = |frame| Tapped { wall, at: tokio::time::Instant::now(), direction: TapDirection::Rx, frame };
        r.frame(&tap(TapFrame::CanOpen(Frame::new(CobId::new(0x181).unwrap(), &[0x37, 2]).unwrap())));
        r.frame(&tap(TapFrame::Foreign("12345678#DEADBEEF".into())));
        r.frame(&tap(TapFrame::Foreign("20000040#0000000000000000".into())));
        let (_, rx) = tokio::sync::mpsc::unbounded_channel();
        let mut rx = rx;
        let c = r.finish(&mut rx);
        assert_eq!((c.frames_received, c.frames_written), (3, 3));
        let log = std::fs::read_to_string(dir.path().join(CANDUMP_FILE)).unwrap();
        let lines: Vec<&str> = log.lines().collect();
        assert_eq!(lines[1], "(1700000000.123456) can0 12345678#DEADBEEF");
        let mut reader = socketcan::dump::Reader::from_reader(log.as_bytes());
        let mut n = 0;
        while let Some(rec) = reader.next_record().unwrap() {
            assert_eq!(rec.t_us, 1_700_000_000_123_456);
            n += 1;
        }
        assert_eq!(n, 3);
    }
}
