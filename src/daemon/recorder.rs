//! `--record DIR`: every frame on the bus (received and sent) as a candump log, and the
//! feedback and setpoints as CSV. Nothing is dropped: the channels are unbounded, the
//! writer counts what it wrote, and `finish` flushes.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::UNIX_EPOCH;

use tokio::sync::mpsc;

use super::feedback::Feedback;
use crate::bus::candump::{CandumpWriter, LogRecord};
use crate::bus::{TapFrame, Tapped};

pub const CANDUMP_FILE: &str = "bus.log";
pub const FEEDBACK_FILE: &str = "feedback.csv";
pub const SETPOINT_FILE: &str = "setpoints.csv";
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

/// What the recorder wrote, for the status and the shutdown message.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Counts {
    pub frames_received: u64,
    pub frames_written: u64,
    pub feedback_rows: u64,
    pub setpoint_rows: u64,
    /// Frames the kernel dropped on the bus before morphd read them (`SO_RXQ_OVFL`):
    /// they are in no count above, and the recording is incomplete when this is not 0.
    pub kernel_drops: u64,
}

impl Counts {
    /// Every frame that reached the interface is in `bus.log`.
    pub fn complete(&self) -> bool {
        self.kernel_drops == 0 && self.frames_written == self.frames_received
    }
}

pub struct Recorder {
    dir: PathBuf,
    iface: String,
    candump: CandumpWriter<File>,
    feedback: BufWriter<File>,
    setpoints: BufWriter<File>,
    pub counts: Counts,
}

impl Recorder {
    pub fn create(dir: &Path, iface: &str, drives: usize) -> std::io::Result<Recorder> {
        std::fs::create_dir_all(dir)?;
        let mut feedback = BufWriter::new(File::create(dir.join(FEEDBACK_FILE))?);
        writeln!(feedback, "{FEEDBACK_HEADER}")?;
        let mut setpoints = BufWriter::new(File::create(dir.join(SETPOINT_FILE))?);
        writeln!(setpoints, "{}", setpoint_header(drives))?;
        Ok(Recorder {
            dir: dir.to_path_buf(),
            iface: iface.to_string(),
            candump: CandumpWriter::new(File::create(dir.join(CANDUMP_FILE))?),
            feedback,
            setpoints,
            counts: Counts::default(),
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn frame(&mut self, t: &Tapped) -> std::io::Result<()> {
        self.counts.frames_received += 1;
        let time = t.wall.duration_since(UNIX_EPOCH).unwrap_or_default();
        match &t.frame {
            TapFrame::CanOpen(frame) => {
                self.candump.write(&LogRecord { time, iface: self.iface.clone(), frame: *frame })?
            }
            // 29-bit and error frames in candump syntax: the line a `candump -l` writes.
            TapFrame::Foreign(body) => self.candump.write_raw(&format!(
                "({}.{:06}) {} {body}",
                time.as_secs(),
                time.subsec_micros(),
                self.iface
            ))?,
        }
        self.counts.frames_written = self.candump.written;
        Ok(())
    }

    pub fn feedback(&mut self, t_s: f64, f: &Feedback) -> std::io::Result<()> {
        writeln!(
            self.feedback,
            "{t_s:.4},{},{},{},{:.5},{},{:.5}",
            f.node, f.statusword, f.position_counts, f.position_mm, f.lvdt_mv, f.lvdt_mm
        )?;
        self.counts.feedback_rows += 1;
        Ok(())
    }

    pub fn setpoint(&mut self, t_s: f64, mode: &str, dy: &[f64], target: &[f64]) -> std::io::Result<()> {
        let mut row = format!("{t_s:.4},{mode}");
        for v in dy.iter().chain(target) {
            row += &format!(",{v:.4}");
        }
        writeln!(self.setpoints, "{row}")?;
        self.counts.setpoint_rows += 1;
        Ok(())
    }

    /// Drains what is still queued and flushes every file.
    pub fn finish(&mut self, tap: &mut mpsc::UnboundedReceiver<Tapped>) -> std::io::Result<Counts> {
        while let Ok(t) = tap.try_recv() {
            self.frame(&t)?;
        }
        self.candump.flush()?;
        self.feedback.flush()?;
        self.setpoints.flush()?;
        Ok(self.counts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::Direction;
    use crate::canopen::{CobId, Frame};
    use std::time::Duration;

    /// 29-bit and error frames go into bus.log in candump syntax, between the CANopen
    /// ones, counted; the socketcan crate's candump parser reads the file back whole.
    #[test]
    fn foreign_frames_are_recorded_in_candump_syntax() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = Recorder::create(dir.path(), "can0", 4).unwrap();
        let wall = UNIX_EPOCH + Duration::from_micros(1_700_000_000_123_456);
        let tap = |frame| Tapped { wall, direction: Direction::Rx, frame };
        r.frame(&tap(TapFrame::CanOpen(Frame::new(CobId::new(0x181).unwrap(), &[0x37, 2]).unwrap()))).unwrap();
        r.frame(&tap(TapFrame::Foreign("12345678#DEADBEEF".into()))).unwrap();
        r.frame(&tap(TapFrame::Foreign("20000040#0000000000000000".into()))).unwrap();
        let (_, rx) = tokio::sync::mpsc::unbounded_channel();
        let mut rx = rx;
        let c = r.finish(&mut rx).unwrap();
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
