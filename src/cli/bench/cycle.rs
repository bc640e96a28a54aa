//! `morphd bench cycle`: the supervisor and its simulated drives on the in-process bus at
//! a SYNC rate, watched by a passive analyser that stamps every frame as it is put on the
//! bus ([`MemoryBus::analyser`]): the SYNC periods, each cycle's feedback TPDOs (lost
//! when a drive's does not come before the next SYNC), the host loop's velocity RPDOs
//! (late when not before the next SYNC), the cycle latency (last feedback TPDO of a cycle
//! to the last RPDO answering it), the process's CPU time and resident memory. Real time,
//! on the daemon's one-thread runtime (`bus_arg::daemon_runtime`), as `run` has it.
//!
//! The process holds the simulated drives too, on a thread of their own (their physics at
//! 100 kHz is most of the CPU): `cpu_percent` is the whole process's, one core being 100,
//! `sim_cpu_percent` the drives' thread's, `daemon_cpu_percent` the rest. The analyser
//! costs a timestamp and a push per frame, inside the sender's send; until 2026-12-24 a
//! watcher thread took the frames and the driver's tap of the SYNCs instead, and waking
//! it twice per SYNC was a fifth of the daemon thread's CPU (perf), the bench's cost
//! counted as the daemon's.

use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use serde_json::json;
use tokio::time::Instant;

use super::commission::with_drives;
use crate::bus::{self, BusPort, MemoryBus};
use crate::canopen::Frame;
use crate::cli::ConfigArg;
use crate::cli::bus_arg::{MEMORY_BUS, daemon_runtime, load_od};
use crate::cli::commission::sdo_config;
use crate::config::Strategy;
use crate::daemon::supervisor::{self, Request, StartOptions};

#[derive(Debug, clap::Args)]
pub struct CycleArgs {
    #[command(flatten)]
    config: ConfigArg,
    /// Only the in-process bus (`mem`).
    #[arg(long, default_value = MEMORY_BUS)]
    bus: String,
    /// The SYNC period (microseconds).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(250..=1_000_000))]
    sync_us: u64,
    /// How long to watch, once supervision runs (seconds).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// How many drives (default: the configured ones).
    #[arg(long)]
    drives: Option<usize>,
    /// Also write every frame the analyser saw to FILE as a candump log (`candump -l`
    /// syntax, interface `mem`, the analyser's stamps), e.g. to look at a lost TPDO's
    /// cycle with can-utils.
    #[arg(long, value_name = "FILE")]
    candump: Option<std::path::PathBuf>,
}

/// What a timeline says (times in microseconds).
#[derive(Debug, Clone, PartialEq)]
pub struct CycleFigures {
    pub cycles: usize,
    pub sync_period_p50_us: f64,
    pub sync_period_p99_us: f64,
    pub sync_period_max_us: f64,
    /// The shortest SYNC interval seen (a burst after a stall shows here).
    pub sync_period_min_us: f64,
    /// The largest deviation from the nominal period among the 99 % closest.
    pub sync_deviation_p99_us: f64,
    /// SYNCs less than half a period after the one before (a burst: the producer is to
    /// send none).
    pub sync_under_half_period: usize,
    pub cycle_latency_p99_us: Option<f64>,
    /// Cycles in which a drive put no TPDO on the bus before the next SYNC (what the
    /// drives did not send, as the bus saw it; JSON `tpdo_lost` and `tpdo_not_sent`).
    pub tpdo_lost: u64,
    pub rpdo_late: u64,
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[k.min(sorted.len() - 1)]
}

/// The figures of a timeline: cycles are the spans between consecutive SYNCs (the last,
/// open one is not counted); `nodes` the drives' node ids; `rpdo_every_cycle` whether
/// each drive must get an RPDO in every cycle.
pub fn figures(timeline: &[(Instant, Frame)], nodes: &[u8], period: Duration, rpdo_every_cycle: bool) -> CycleFigures {
    let syncs: Vec<Instant> = timeline.iter().filter(|(_, f)| f.raw_id() == 0x080).map(|(t, _)| *t).collect();
    let mut periods: Vec<f64> = syncs.windows(2).map(|w| (w[1] - w[0]).as_secs_f64() * 1e6).collect();
    let nominal = period.as_secs_f64() * 1e6;
    let mut deviations: Vec<f64> = periods.iter().map(|p| (p - nominal).abs()).collect();
    let sync_under_half_period = periods.iter().filter(|p| **p < nominal / 2.0).count();
    periods.sort_by(f64::total_cmp);
    deviations.sort_by(f64::total_cmp);
    // One sweep: for the cycle under way, each drive's first TPDO and last RPDO.
    let (mut lost, mut late, mut latencies) = (0u64, 0u64, Vec::new());
    let index = |id: u16, base: u16| nodes.iter().position(|&n| id == base + u16::from(n));
    let mut tpdo: Vec<Option<Instant>> = vec![None; nodes.len()];
    let mut rpdo: Vec<Option<Instant>> = vec![None; nodes.len()];
    let mut open = false;
    for (t, f) in timeline {
        let id = f.raw_id();
        if id == 0x080 {
            if open {
                lost += tpdo.iter().filter(|x| x.is_none()).count() as u64;
                if rpdo_every_cycle {
                    late += rpdo.iter().filter(|x| x.is_none()).count() as u64;
                    let last_tpdo = tpdo.iter().flatten().max();
                    let last_rpdo = rpdo.iter().flatten().max();
                    if let (Some(a), Some(b)) = (last_tpdo, last_rpdo)
                        && b >= a
                    {
                        latencies.push((*b - *a).as_secs_f64() * 1e6);
                    }
                }
            }
            open = true;
            tpdo.iter_mut().for_each(|x| *x = None);
            rpdo.iter_mut().for_each(|x| *x = None);
        } else if let Some(i) = index(id, 0x180) {
            tpdo[i].get_or_insert(*t);
        } else if let Some(i) = index(id, 0x200) {
            rpdo[i] = Some(*t);
        }
    }
    latencies.sort_by(f64::total_cmp);
    CycleFigures {
        cycles: syncs.len().saturating_sub(1),
        sync_period_p50_us: percentile(&periods, 50.0),
        sync_period_p99_us: percentile(&periods, 99.0),
        sync_period_max_us: periods.last().copied().unwrap_or(f64::NAN),
        sync_period_min_us: periods.first().copied().unwrap_or(f64::NAN),
        sync_deviation_p99_us: percentile(&deviations, 99.0),
        sync_under_half_period,
        cycle_latency_p99_us: (rpdo_every_cycle && !latencies.is_empty()).then(|| percentile(&latencies, 99.0)),
        tpdo_lost: lost,
        rpdo_late: late,
    }
}

/// The process's CPU time so far (user + system).
fn cpu_time() -> Duration {
    crate::cpu_time::cpu_time(crate::cpu_time::UsageWho::RUSAGE_SELF).unwrap_or_default()
}

/// The analyser's frames as a candump log: stamps relative to `t0`, which was `wall_t0`
/// after the Unix epoch.
fn write_candump(
    path: &std::path::Path,
    timeline: &[(Instant, Frame)],
    t0: Instant,
    wall_t0: Duration,
) -> anyhow::Result<()> {
    use crate::bus::candump::{CandumpWriter, LogRecord};
    let file =
        std::fs::File::create(path).with_context(|| format!("--candump {}: cannot create it", path.display()))?;
    let mut w = CandumpWriter::new(file);
    for (t, frame) in timeline {
        let time = wall_t0 + t.saturating_duration_since(t0);
        w.write(&LogRecord { time, iface: MEMORY_BUS.to_string(), frame: *frame })
            .with_context(|| format!("--candump {}: writing", path.display()))?;
    }
    w.flush().with_context(|| format!("--candump {}: writing", path.display()))
}

/// A flight-case table of one all-zero case for `n` drives, in the temporary directory;
/// removed on drop.
struct BenchTable(std::path::PathBuf);

impl BenchTable {
    fn write(n: usize) -> anyhow::Result<BenchTable> {
        let path = std::env::temp_dir().join(format!("morphd-bench-cycle-{}.csv", std::process::id()));
        let dy: Vec<String> = (1..=n).map(|k| format!("dy{k}_mm")).collect();
        let text = format!("case,mach,alpha_deg,delta_deg,{}\n1,0,0,0,{}\n", dy.join(","), vec!["0"; n].join(","));
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))?;
        Ok(BenchTable(path))
    }
}

impl Drop for BenchTable {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// The resident set (VmRSS) in MB, from /proc/self/status.
fn rss_mb() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: f64 = s.lines().find(|l| l.starts_with("VmRSS:"))?.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

pub fn run(args: &CycleArgs) -> anyhow::Result<ExitCode> {
    anyhow::ensure!(
        args.bus == MEMORY_BUS,
        "--bus {}: this benchmark runs on the in-process bus only (--bus mem)",
        args.bus
    );
    anyhow::ensure!(
        args.seconds > 0.0 && args.seconds <= 3600.0,
        "--seconds {} is not accepted: 0 < seconds <= 3600",
        args.seconds
    );
    // --strategy (of the configuration's options): host_cascade sends a velocity RPDO
    // per drive every cycle; drive_position none.
    let mut config = args.config.load()?;
    // The configuration's flight-case table has a column per configured drive; with
    // another count the supervisor gets a table of one all-zero case (the bench pushes
    // no flight case), removed when the bench ends.
    let mut _table = None;
    if let Some(n) = args.drives {
        if n != config.drives.len() {
            let t = BenchTable::write(n)?;
            config.supervision.flight_cases = crate::config::FlightCaseSource::File(t.0.clone());
            _table = Some(t);
        }
        config = with_drives(&config, n)?;
    }
    config.network.sync_period = Duration::from_micros(args.sync_us);
    let host = config.control.strategy == Strategy::HostCascade;
    let config = Arc::new(config);
    let od = load_od(&config)?;
    daemon_runtime(config.supervision.realtime)?.block_on(async {
        let membus = MemoryBus::new();
        let nodes: Vec<_> = config.drives.iter().map(|d| d.node_id).collect();
        // The drives on a thread of their own (as `--bus mem` and `demo` run them), so
        // their CPU time is told apart from the daemon's.
        let sims = crate::sim::runner::spawn_thread(BusPort::Memory(membus.port()), &config, Arc::clone(&od), &nodes)
            .context("starting the simulated drives' thread")?;
        crate::cli::realtime::apply(config.supervision.realtime)?;
        let (h, _d) = bus::spawn_precise(BusPort::Memory(membus.port()), sdo_config(&config));
        // The daemon's own count of TPDOs read (the driver's), beside the bus's.
        let counted = h.clone();
        let tpdo_class = crate::bus::stats::CLASSES.iter().position(|c| *c == "tpdo").expect("a class of its own");
        let tpdos_read = || counted.counters().frames[tpdo_class][0];
        let opts = StartOptions { commission: true, record: None, stop: None, wait_for_reset: false, accept_unverified: false };
        let sup = supervisor::start(h, Arc::clone(&config), od, opts).await.context("starting supervision")?;
        if host {
            // The host's loop sends a velocity RPDO per drive at every feedback once a
            // setpoint stands.
            sup.request(Request::Setpoint(vec![0.0; nodes.len()])).await.map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
        let window = Duration::from_secs_f64(args.seconds);
        let cpu0 = cpu_time();
        let sim_cpu0 = sims.cpu_time().await;
        let t0 = Instant::now();
        let wall_t0 = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        // Per cycle a SYNC, a TPDO per drive, an RPDO per drive (host loop), with room
        // for the heartbeats, EMCYs and SDO of a run.
        let capacity = (args.seconds * 1e6 / args.sync_us as f64) as usize * (3 * nodes.len() + 4);
        // A passive analyser: every frame stamped as it is put on the bus, nobody woken.
        let late0 = sup.status().counters.feedback_late;
        let read0 = tpdos_read();
        let analyser = membus.analyser(capacity);
        tokio::time::sleep(window).await;
        let (timeline, missed) = analyser.finish();
        // The frames on the bus at the end have until the next cycle to be read.
        tokio::time::sleep(config.network.sync_period).await;
        let read = tpdos_read().saturating_sub(read0);
        let wall = t0.elapsed();
        anyhow::ensure!(missed == 0, "the analyser's capture of {capacity} frames overflowed ({missed} not kept)");
        if let Some(path) = &args.candump {
            write_candump(path, &timeline, t0, wall_t0)?;
        }
        let cpu = cpu_time().saturating_sub(cpu0);
        let sim_cpu = match (sims.cpu_time().await, sim_cpu0) {
            (Some(b), Some(a)) => b.saturating_sub(a),
            _ => anyhow::bail!("the simulated drives' thread did not report its CPU time"),
        };
        let rss = rss_mb();
        let status = sup.status();
        let feedback_late = status.counters.feedback_late.saturating_sub(late0);
        sup.shutdown().await;
        let ids: Vec<u8> = nodes.iter().map(|n| n.get()).collect();
        let f = figures(&timeline, &ids, config.network.sync_period, host);
        // TPDOs that were on the bus in the window but that the daemon never read (give
        // or take those in flight at its two ends: at most a cycle's worth).
        let is_tpdo = |fr: &Frame| matches!(crate::canopen::cob::classify(fr.id()), crate::canopen::cob::CobKind::Tpdo(..));
        let on_bus = timeline.iter().filter(|(_, fr)| is_tpdo(fr)).count() as u64;
        let tpdo_missed = on_bus.saturating_sub(read);
        let percent = |d: Duration| d.as_secs_f64() / wall.as_secs_f64() * 100.0;
        let (cpu_percent, sim_cpu_percent) = (percent(cpu), percent(sim_cpu));
        // The daemon's share: the process less the drives' thread.
        let daemon_cpu_percent = (cpu_percent - sim_cpu_percent).max(0.0);
        println!(
            "{} drive(s), SYNC every {} us, {}, {:.1} s watched: {} cycles; SYNC period min {:.0} us, p50 {:.0} us, p99 {:.0} us, max {:.0} us; TPDOs not sent by the drives {}, missed by the daemon {}, feedback late {} time(s); RPDOs late {}; CPU of one core: daemon {:.1} %, simulated drives {:.1} %; RSS {:.1} MB; mode {}",
            nodes.len(),
            args.sync_us,
            if host { "host_cascade" } else { "drive_position" },
            wall.as_secs_f64(),
            f.cycles,
            f.sync_period_min_us,
            f.sync_period_p50_us,
            f.sync_period_p99_us,
            f.sync_period_max_us,
            f.tpdo_lost,
            tpdo_missed,
            feedback_late,
            f.rpdo_late,
            daemon_cpu_percent,
            sim_cpu_percent,
            rss.unwrap_or(f64::NAN),
            status.mode
        );
        println!(
            "{}",
            json!({
                "sync_period_p50_us": f.sync_period_p50_us,
                "sync_period_p99_us": f.sync_period_p99_us,
                "sync_period_max_us": f.sync_period_max_us,
                "sync_period_min_us": f.sync_period_min_us,
                "sync_under_half_period": f.sync_under_half_period,
                "sync_deviation_p99_us": f.sync_deviation_p99_us,
                "cycle_latency_p99_us": f.cycle_latency_p99_us,
                "tpdo_lost": f.tpdo_lost,
                "tpdo_not_sent": f.tpdo_lost,
                "tpdo_missed": tpdo_missed,
                "tpdos_on_bus": on_bus,
                "tpdos_read": read,
                "feedback_late": feedback_late,
                "rpdo_late": f.rpdo_late,
                "cpu_percent": cpu_percent,
                "daemon_cpu_percent": daemon_cpu_percent,
                "sim_cpu_percent": sim_cpu_percent,
                "rss_mb": rss,
                "cycles": f.cycles,
                "strategy": if host { "host_cascade" } else { "drive_position" },
                "sync_us": args.sync_us,
                "drives": nodes.len(),
                "mode_at_end": status.mode,
            })
        );
        Ok(ExitCode::SUCCESS)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canopen::CobId;

    fn frame(id: u16) -> Frame {
        Frame::new(CobId::new(id).unwrap(), &[0; 8]).unwrap()
    }

    #[test]
    fn figures_of_a_hand_made_timeline() {
        let t0 = Instant::now();
        let us = |n: u64| t0 + Duration::from_micros(n);
        // Three SYNCs 1000 and 1100 us apart (two whole cycles). Cycle 1: both TPDOs, at
        // 100 and 150 us; RPDOs at 180 and 230 us: latency 230 - 150 = 80 us. Cycle 2:
        // node 2's TPDO missing, node 1's RPDO missing.
        let timeline = vec![
            (us(0), frame(0x080)),
            (us(100), frame(0x181)),
            (us(150), frame(0x182)),
            (us(180), frame(0x201)),
            (us(230), frame(0x202)),
            (us(1000), frame(0x080)),
            (us(1100), frame(0x181)),
            (us(1160), frame(0x202)),
            (us(2100), frame(0x080)),
            (us(2150), frame(0x181)),
        ];
        let f = figures(&timeline, &[1, 2], Duration::from_micros(1000), true);
        assert_eq!(f.cycles, 2);
        assert_eq!((f.tpdo_lost, f.rpdo_late), (1, 1));
        assert_eq!(f.sync_period_max_us, 1100.0);
        assert_eq!(f.sync_deviation_p99_us, 100.0);
        assert_eq!(f.sync_under_half_period, 0);
        // Cycle 2: last TPDO at 1100, last RPDO 1160: 60 us; p99 of [60, 80] is 80.
        assert_eq!(f.cycle_latency_p99_us, Some(80.0));
        let f = figures(&timeline, &[1, 2], Duration::from_micros(1000), false);
        assert_eq!((f.rpdo_late, f.cycle_latency_p99_us), (0, None));
    }
}
