//! `morphd bench commission`: commissioning N simulated drives on the in-process bus
//! with its bit-rate model on and a modelled reaction time per SDO request, against its
//! lower bound (`bound`), and the same plan drive after drive (what a script that walks
//! the drives one after another does).
//!
//! Time is the runtime's paused clock: the host's CPU time is not in it (`wall_seconds`
//! says what it took here), so the ratio measures how well commissioning keeps the bus
//! and the drives busy, the figure a user waits for on a real bus. tokio's timers, paused
//! or not, have a 1 ms resolution, far coarser than a frame (135 us) or a drive's
//! reaction (500 us): so the run is modelled `--time-scale` times slower (the bit rate
//! divided, the reaction and every configured timeout multiplied) and its time divided
//! back. The resolution's error shrinks by the same factor (measured: the ratio of one
//! drive went from 1.30 unscaled to the figure in BENCHMARKS.md).

use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use serde_json::json;
use tokio::time::Instant;

use super::bound::{Bound, bound};
use crate::bus::{self, BusPort, MemoryBus};
use crate::canopen::NodeId;
use crate::cli::ConfigArg;
use crate::cli::bus_arg::{MEMORY_BUS, load_od};
use crate::cli::commission::sdo_config;
use crate::config::{Config, check_drive_count};
use crate::daemon::commission::{Options, commission};
use crate::od::ObjectDictionary;
use crate::sim::faults::Fault;

#[derive(Debug, clap::Args)]
pub struct CommissionArgs {
    #[command(flatten)]
    config: ConfigArg,
    /// Only the in-process bus (`mem`): the figure is against a modelled bus.
    #[arg(long, default_value = MEMORY_BUS)]
    bus: String,
    /// The modelled bus's bit rate (bit/s).
    #[arg(long, default_value_t = 1_000_000, value_parser = clap::value_parser!(u32).range(10_000..=1_000_000))]
    bitrate: u32,
    /// Each drive's reaction time to an SDO request (microseconds).
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(0..=1_000_000))]
    drive_latency_us: u64,
    /// How many drives (nodes 1..N, copies of the configuration's first); default: the
    /// configured ones.
    #[arg(long)]
    drives: Option<usize>,
    /// Model the run this many times slower and divide its time back (1 = no scaling:
    /// the 1 ms timer resolution then rounds every reaction up to a millisecond).
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(1..=1000))]
    time_scale: u32,
}

/// The configuration with every timeout `k` times longer (for a run modelled `k` times
/// slower).
fn slowed(config: &Config, k: u32) -> Config {
    let mut c = config.clone();
    let n = &mut c.network;
    n.heartbeat_period *= k;
    n.boot_timeout *= k;
    n.sync_period *= k;
    n.sdo_timeout *= k;
    n.store_timeout *= k;
    n.master_heartbeat = n.master_heartbeat.map(|p| p * k);
    c.supervision.enable_timeout *= k;
    c
}

/// One measured commissioning.
#[derive(Debug, Clone, Copy)]
pub struct Measured {
    pub seconds: f64,
    pub frames: u64,
    pub bound: Bound,
}

/// The configuration with `n` drives: copies of its first, on nodes 1..=n, neighbours in
/// a chain.
pub fn with_drives(config: &Config, n: usize) -> anyhow::Result<Config> {
    check_drive_count(n).map_err(|e| anyhow::anyhow!("--drives {n}: {e}"))?;
    let mut c = config.clone();
    let first = config.drives[0].clone();
    c.drives = (1..=n)
        .map(|k| crate::config::DriveConfig {
            name: format!("act{k}"),
            node_id: NodeId::new(k as u8).expect("1..=16"),
            ..first.clone()
        })
        .collect();
    c.supervision.neighbours = (1..n).map(|k| (k - 1, k)).collect();
    Ok(c)
}

/// Commissions every drive of `config` (all at once, or one after another) on a fresh
/// in-process bus with the bit-rate model and `latency` per SDO request.
pub async fn measure(
    config: &Config,
    od: &Arc<ObjectDictionary>,
    bitrate: u32,
    latency: Duration,
    sequential: bool,
    scale: u32,
) -> anyhow::Result<Measured> {
    let config = &slowed(config, scale);
    let membus = MemoryBus::with_bitrate((bitrate / scale).max(1));
    let nodes: Vec<NodeId> = config.drives.iter().map(|d| d.node_id).collect();
    let mut sim_config = config.clone();
    sim_config.sim.faults.extend(nodes.iter().map(|&n| (n, Fault::DelaySdoReplies(latency * scale))));
    let (_sims, _sim_task) =
        crate::sim::runner::spawn(BusPort::Memory(membus.port()), &sim_config, Arc::clone(od), &nodes);
    let (h, _driver) = bus::spawn(BusPort::Memory(membus.port()), sdo_config(config));
    let mut tap = h.tap()?;
    // The drives' boot-ups are not part of the run.
    tokio::time::sleep(Duration::from_millis(100)).await;
    while tap.try_recv().is_ok() {}
    let (bits0, frames0) = (membus.bits_sent(), membus.frames_sent());
    let t0 = Instant::now();
    let reports = if sequential {
        let mut all = Vec::new();
        for &n in &nodes {
            all.push(commission(&h, config, od, &Options::default(), &[n]).await?);
        }
        all
    } else {
        vec![commission(&h, config, od, &Options::default(), &[]).await?]
    };
    let seconds = t0.elapsed().as_secs_f64() / f64::from(scale);
    for r in &reports {
        anyhow::ensure!(r.all_ok(), "commissioning failed, so the figure would mean nothing:\n{r}");
    }
    // A round trip per SDO request the master sent to each drive.
    h.send(Vec::new()).await?;
    let mut requests = vec![0u64; nodes.len()];
    while let Ok(t) = tap.try_recv() {
        if t.direction == bus::TapDirection::Tx
            && let Some(f) = t.canopen()
            && let Some(i) = nodes.iter().position(|n| f.raw_id() == 0x600 + u16::from(n.get()))
        {
            requests[i] += 1;
        }
    }
    let bits = membus.bits_sent() - bits0;
    let b = bound(bits, bitrate, &requests, latency.as_secs_f64());
    Ok(Measured { seconds, frames: membus.frames_sent() - frames0, bound: b })
}

pub fn run(args: &CommissionArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        args.bus == MEMORY_BUS,
        "--bus {}: this benchmark runs on the in-process bus only (--bus mem), against its bit-rate model",
        args.bus
    );
    let config = args.config.load()?;
    let config = match args.drives {
        Some(n) => with_drives(&config, n)?,
        None => config,
    };
    let od = load_od(&config)?;
    let latency = Duration::from_micros(args.drive_latency_us);
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .start_paused(true)
        .build()
        .context("starting the async runtime")?;
    let wall = std::time::Instant::now();
    let (all, seq) = rt.block_on(async {
        let all = measure(&config, &od, args.bitrate, latency, false, args.time_scale).await?;
        let seq = measure(&config, &od, args.bitrate, latency, true, args.time_scale).await?;
        anyhow::Ok((all, seq))
    })?;
    let n = config.drives.len();
    println!(
        "{n} drive(s) at {} bit/s, {} us per SDO request: {:.3} s, {} frames; bound {:.3} s (bus {:.3} s, longest drive chain {:.3} s); ratio {:.2}",
        args.bitrate,
        args.drive_latency_us,
        all.seconds,
        all.frames,
        all.bound.seconds(),
        all.bound.bus_seconds,
        all.bound.chain_seconds,
        all.seconds / all.bound.seconds()
    );
    println!(
        "one drive after another: {:.3} s ({:.2} x the concurrent run, {:.2} x the bound)",
        seq.seconds,
        seq.seconds / all.seconds,
        seq.seconds / all.bound.seconds()
    );
    println!(
        "{}",
        json!({
            "seconds": all.seconds,
            "frames": all.frames,
            "bound_seconds": all.bound.seconds(),
            "ratio": all.seconds / all.bound.seconds(),
            "bus_seconds": all.bound.bus_seconds,
            "chain_seconds": all.bound.chain_seconds,
            "sequential_seconds": seq.seconds,
            "drives": n,
            "bitrate": args.bitrate,
            "drive_latency_us": args.drive_latency_us,
            "time_scale": args.time_scale,
            "wall_seconds": wall.elapsed().as_secs_f64(),
        })
    );
    Ok(ExitCode::SUCCESS)
}
