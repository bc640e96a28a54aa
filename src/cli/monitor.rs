//! `morphd monitor`: decoded bus traffic, live or from a candump log.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::Context;

use super::ConfigArg;
use super::bus_arg::{BusArg, load_od, runtime};
use crate::bus::candump::{self, LogRecord};
use crate::bus::link::{Input, Link};
use crate::canopen::describe::{PdoMaps, describe_with};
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
        let records = candump::read_all(std::io::BufReader::new(f), &file)?;
        for r in records.iter().take(args.count.map_or(usize::MAX, |c| c as usize)) {
            writeln!(out, "{}  {}", r.to_line(), describe_with(&r.frame, Some(&od), &maps))?;
        }
        return Ok(ExitCode::SUCCESS);
    }
    runtime()?.block_on(async {
        let opened = args.bus.open(&config, &od)?;
        let name = opened.name.clone();
        // A link that goes down and comes back is reported and listened to again.
        let mut link = Link::new(opened.port);
        // On stderr, so scripts can wait for it without mixing it into the decoded stream.
        eprintln!("monitor: listening on {}", opened.name);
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
                Input::Frame(frame) => {
                    let time = SystemTime::now().duration_since(UNIX_EPOCH).unwrap_or_default();
                    let r = LogRecord { time, iface: name.clone(), frame };
                    writeln!(out, "{}  {}", r.to_line(), describe_with(&frame, Some(&od), &maps))?;
                    seen += 1;
                }
                Input::Foreign(what) => writeln!(out, "(not CANopen) {what}")?,
                // Not eprintln!: a reader that closed stderr must not kill the monitor.
                Input::Link(ev) => {
                    let _ = writeln!(std::io::stderr(), "monitor: {}", crate::daemon::status::describe_link(&ev));
                }
            }
        }
        Ok(ExitCode::SUCCESS)
    })
}
