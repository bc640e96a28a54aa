//! `morphd monitor`: decoded bus traffic, live or from a candump log.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::Context;

use super::ConfigArg;
use super::bus_arg::{BusArg, load_od, runtime};
use crate::bus::candump::LogRecord;
use crate::bus::link::{Input, Link};
use crate::canopen::describe::{PdoMaps, concerns, describe_with};
use crate::canopen::pdo::Direction;

#[derive(Debug, clap::Args)]
pub struct MonitorArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub bus: BusArg,
    /// Decode this candump log (`candump -l` format) instead of a live bus.
    #[arg(long, value_name = "FILE", conflicts_with = "bus")]
    pub replay: Option<PathBuf>,
    /// Object names from this EDS/DCF (default: the configured one).
    #[arg(long, value_name = "FILE")]
    pub eds: Option<PathBuf>,
    /// Only the frames of this node: its PDOs, SDOs, EMCY, heartbeat and NMT commands
    /// to it or to all (not SYNC). --count counts these.
    #[arg(long, value_parser = super::bus_arg::parse_node)]
    pub node: Option<crate::canopen::NodeId>,
    /// Stop after this many frames.
    #[arg(long)]
    pub count: Option<u64>,
    /// Stop after this many seconds.
    #[arg(long)]
    pub seconds: Option<f64>,
}

pub fn run(args: &MonitorArgs) -> anyhow::Result<ExitCode> {
    let config = args.config.load()?;
    let od = match &args.eds {
        Some(p) => std::sync::Arc::new(crate::od::eds::load(p)?),
        None => load_od(&config)?,
    };
    // The daemon's own mappings (what `commission` configures), to decode its PDOs.
    let maps = PdoMaps {
        maps: vec![
            (Direction::Tpdo, 1, crate::daemon::plan::feedback_map(&od)?),
            (Direction::Rpdo, 1, crate::daemon::plan::setpoint_map(&od, config.control.strategy)?),
        ],
    };
    let mut out = std::io::stdout().lock();
    if let Some(path) = &args.replay {
        let file = path.display().to_string();
        let f = std::fs::File::open(path).with_context(|| format!("opening {file}"))?;
        let wanted = |frame: &crate::canopen::Frame| args.node.is_none_or(|n| concerns(frame, n));
        let summary = replay(f, &file, args.count, &mut out, |frame| {
            wanted(frame).then(|| describe_with(frame, Some(&od), &maps))
        })?;
        super::diag::bare(super::diag::Level::Note, &format!("monitor: {summary}"));
        return Ok(ExitCode::SUCCESS);
    }
    runtime()?.block_on(async {
        let opened = args.bus.open(&config, &od)?;
        let name = opened.name.clone();
        // A link that goes down and comes back is reported and listened to again.
        let mut link = Link::new(opened.port);
        // On stderr, so scripts can wait for it without mixing it into the decoded stream.
        super::diag::bare(super::diag::Level::Note, &format!("monitor: listening on {}", opened.name));
        let deadline = args.seconds.map(|s| tokio::time::Instant::now() + Duration::from_secs_f64(s));
        let mut seen = 0u64;
        loop {
            if args.count.is_some_and(|c| seen >= c) {
                break;
            }
            let received = match deadline {
                Some(d) => match tokio::time::timeout_at(d, link.recv()).await {
                    Ok(r) => r,
                    Err(_) => break,
                },
                None => tokio::select! {
                    r = link.recv() => r,
                    _ = tokio::signal::ctrl_c() => break,
                },
            };
            let Ok(received) = received else { break };
            match received {
                Input::Frame(frame) if args.node.is_some_and(|n| !concerns(&frame, n)) => {}
                Input::Frame(frame) => {
                    let time = SystemTime::now().duration_since(UNIX_EPOCH).unwrap_or_default();
                    let r = LogRecord { time, iface: name.clone(), frame };
                    writeln!(out, "{}  {}", r.to_line(), describe_with(&frame, Some(&od), &maps))?;
                    seen += 1;
                }
                Input::Foreign(what) => writeln!(out, "(not CANopen) {what}")?,
                // Not eprintln!: a reader that closed stderr must not kill the monitor.
                Input::Link(ev) => {
                    let text = format!("monitor: {}", crate::daemon::status::describe_link(&ev));
                    super::diag::bare(super::diag::Level::Warning, &text);
                }
            }
        }
        Ok(ExitCode::SUCCESS)
    })
}

/// A log read line by line, each line that is not UTF-8 replaced by an empty one (so the
/// line numbers stay) and noted with its line number and the offset of its first bad byte:
/// one such byte used to end the replay with "stream did not contain valid UTF-8".
struct Utf8Lines<R> {
    inner: std::io::BufReader<R>,
    line: u64,
    pending: Vec<u8>,
    at: usize,
    bad: std::rc::Rc<std::cell::RefCell<Vec<(u64, usize)>>>,
}

impl<R: std::io::Read> Utf8Lines<R> {
    fn new(inner: R, bad: std::rc::Rc<std::cell::RefCell<Vec<(u64, usize)>>>) -> Self {
        Utf8Lines { inner: std::io::BufReader::new(inner), line: 0, pending: Vec::new(), at: 0, bad }
    }
}

impl<R: std::io::Read> std::io::Read for Utf8Lines<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        use std::io::BufRead;
        if self.at == self.pending.len() {
            self.pending.clear();
            self.at = 0;
            // At most 64 KiB a line, as the candump reader itself takes.
            let n = (&mut self.inner).take(64 * 1024).read_until(b'\n', &mut self.pending)?;
            if n == 0 {
                return Ok(0);
            }
            self.line += 1;
            if let Err(e) = std::str::from_utf8(&self.pending) {
                self.bad.borrow_mut().push((self.line, e.valid_up_to()));
                self.pending.clear();
                self.pending.push(b'\n');
            }
        }
        let n = buf.len().min(self.pending.len() - self.at);
        buf[..n].copy_from_slice(&self.pending[self.at..self.at + n]);
        self.at += n;
        Ok(n)
    }
}

/// What a replay read.
#[derive(Debug, Default, PartialEq, Eq)]
pub struct ReplaySummary {
    pub frames: u64,
    /// 29-bit and error frames: printed, not decoded.
    pub foreign: u64,
    /// Lines that are no candump record (file:line and why, the first ten).
    pub skipped: Vec<String>,
    pub skipped_count: u64,
}

impl std::fmt::Display for ReplaySummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} frames replayed, {} not CANopen (29-bit or error frames)", self.frames, self.foreign)?;
        if self.skipped_count > 0 {
            write!(f, "; {} line(s) skipped, not candump records: {}", self.skipped_count, self.skipped.join("; "))?;
        }
        Ok(())
    }
}

/// Replays a candump log (the `socketcan` crate's parser, line by line): every record
/// printed with its decoding; a line that is no record (foreign, or the truncated last
/// line of a recording cut short) is skipped and counted, never the end of the replay.
pub fn replay(
    log: impl std::io::Read,
    file: &str,
    count: Option<u64>,
    out: &mut impl Write,
    describe: impl Fn(&crate::canopen::Frame) -> Option<String>,
) -> anyhow::Result<ReplaySummary> {
    let bad = std::rc::Rc::new(std::cell::RefCell::new(Vec::new()));
    let mut reader = socketcan::dump::Reader::from_reader(Utf8Lines::new(log, std::rc::Rc::clone(&bad)));
    let mut s = ReplaySummary::default();
    let mut line = 0u64;
    while count.is_none_or(|c| s.frames < c) {
        line += 1;
        let rec = match reader.next_record() {
            Ok(Some(r)) => r,
            Ok(None) => break,
            Err(socketcan::dump::ParseError::Io(e)) => return Err(e).with_context(|| format!("reading {file}")),
            Err(e) => {
                s.skipped_count += 1;
                if s.skipped.len() < 10 {
                    let not_utf8 = bad.borrow().iter().find(|(l, _)| *l == line).map(|(_, at)| *at);
                    s.skipped.push(match not_utf8 {
                        Some(at) => format!("{file}:{line}: byte {} of the line is not UTF-8", at + 1),
                        None => format!("{file}:{line}: {e}"),
                    });
                }
                continue;
            }
        };
        let time = Duration::from_micros(rec.t_us);
        let frame = crate::bus::candump::canopen_frame(&rec.frame);
        match frame {
            Some(frame) => {
                // Filtered out (`--node`): neither shown nor counted.
                let Some(text) = describe(&frame) else { continue };
                let r = LogRecord { time, iface: rec.device.clone(), frame };
                writeln!(out, "{}  {text}", r.to_line())?;
                s.frames += 1;
            }
            None => {
                writeln!(out, "{}  (not CANopen)", rec)?;
                s.foreign += 1;
            }
        }
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_replay_skips_and_counts_what_is_no_record_and_shows_foreign_frames() {
        let log = "(1.000000) can0 181#3702000000000000\n\
                   garbage line\n\
                   (2.000000) can0 12345678#DEADBEEF\n\
                   (3.000000) can0 20000080#0000000000000000\n\
                   (4.000000) can0 701#05\n\
                   (5.000000) can0 18";
        let mut out = Vec::new();
        let s =
            replay(log.as_bytes(), "x.log", None, &mut out, |f| Some(format!("decoded {:03X}", f.raw_id()))).unwrap();
        let text = String::from_utf8(out).unwrap();
        assert_eq!((s.frames, s.foreign, s.skipped_count), (2, 2, 2), "{s}\n{text}");
        assert!(s.skipped[0].starts_with("x.log:2: "), "{s}");
        assert!(s.skipped[1].starts_with("x.log:6: "), "the truncated last line: {s}");
        assert!(text.contains("decoded 181") && text.contains("decoded 701"), "{text}");
        assert!(text.contains("12345678#DEADBEEF  (not CANopen)"), "{text}");
        let mut out = Vec::new();
        let s = replay(log.as_bytes(), "x.log", Some(1), &mut out, |_| Some(String::new())).unwrap();
        assert_eq!(s.frames, 1);
        // One byte that is not UTF-8: that line is named and skipped, the rest replayed.
        let mut log = b"(1.000000) can0 181#37\n(2.000000) can0 18\xFF#37\n".to_vec();
        log.extend_from_slice(b"(3.000000) can0 701#05\n");
        let mut out = Vec::new();
        let s = replay(&log[..], "y.log", None, &mut out, |_| Some(String::new())).unwrap();
        assert_eq!((s.frames, s.skipped_count), (2, 1), "{s}");
        assert_eq!(s.skipped[0], "y.log:2: byte 19 of the line is not UTF-8", "{s}");
    }
}
