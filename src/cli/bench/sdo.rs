//! `morphd bench sdo`: SDO round trips per second to one drive, and the client's CPU time
//! per round trip (the process's, less the simulated drive's thread on `--bus mem`).

use std::process::ExitCode;
use std::time::Instant;

use crate::canopen::NodeId;
use crate::canopen::sdo::SdoConfig;
use crate::cli::ConfigArg;
use crate::cli::bus_arg::{MasterBusArg, load_od, parse_node, runtime};

#[derive(Debug, clap::Args)]
pub struct SdoArgs {
    #[command(flatten)]
    config: ConfigArg,
    #[command(flatten)]
    bus: MasterBusArg,
    /// The drive to read from.
    #[arg(long, value_parser = parse_node)]
    node: NodeId,
    /// How many reads (after one warm-up read).
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u32).range(1..))]
    count: u32,
}

/// The process's CPU time so far (user + system).
fn process_cpu() -> std::time::Duration {
    crate::cpu_time::cpu_time(crate::cpu_time::UsageWho::RUSAGE_SELF).unwrap_or_default()
}

pub fn run(args: &SdoArgs) -> anyhow::Result<ExitCode> {
    let SdoArgs { config, bus, node, count } = args;
    let config = config.load()?;
    let od = load_od(&config)?;
    runtime()?.block_on(async {
        let opened = bus.open(&config, &od, "bench")?;
        let sdo = SdoConfig { timeout: config.network.sdo_timeout, upload_retries: 0, ..SdoConfig::default() };
        let (h, _task) = crate::bus::spawn_precise(opened.port, sdo);
        let at = crate::od::objects::DEVICE_TYPE;
        h.upload(*node, at).await?; // warm-up; also fails fast when the node is absent
        let sims_cpu = || async {
            match &opened.sims {
                Some(s) => s.cpu_time().await.unwrap_or_default(),
                None => std::time::Duration::ZERO,
            }
        };
        let (cpu0, sims0) = (process_cpu(), sims_cpu().await);
        let t0 = Instant::now();
        for _ in 0..*count {
            h.upload(*node, at).await?;
        }
        let secs = t0.elapsed().as_secs_f64();
        // The client's CPU: the process's, less the simulated drive's thread on `mem`.
        let cpu = process_cpu().saturating_sub(cpu0).saturating_sub(sims_cpu().await.saturating_sub(sims0));
        let rate = f64::from(*count) / secs;
        let cpu_us = cpu.as_secs_f64() * 1e6 / f64::from(*count);
        println!(
            "{count} SDO round trips to node {node} on {} in {secs:.3} s ({rate:.0}/s); the client's CPU {cpu_us:.1} us per round trip",
            opened.name
        );
        println!("{}", serde_json::json!({ "round_trips_per_s": rate, "cpu_us_per_round_trip": cpu_us }));
        Ok(ExitCode::SUCCESS)
    })
}
