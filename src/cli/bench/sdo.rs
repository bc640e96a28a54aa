//! `morphd bench sdo`: SDO round trips per second to one drive.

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
        let t0 = Instant::now();
        for _ in 0..*count {
            h.upload(*node, at).await?;
        }
        let secs = t0.elapsed().as_secs_f64();
        let rate = f64::from(*count) / secs;
        println!("{count} SDO round trips to node {node} on {} in {secs:.3} s", opened.name);
        println!("{}", serde_json::json!({ "round_trips_per_s": rate }));
        Ok(ExitCode::SUCCESS)
    })
}
