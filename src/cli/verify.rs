//! `morphd verify`: compare the drives with the commissioning plan, writing nothing.

use std::process::ExitCode;

use super::ConfigArg;
use super::bus_arg::{MasterBusArg, load_od, runtime};
use super::commission::sdo_config;

#[derive(Debug, clap::Args)]
pub struct VerifyArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub bus: MasterBusArg,
    /// Print the result as JSON: every drive with each difference (object, name, the
    /// drive's value, the planned one, gains in SI too).
    #[arg(long)]
    pub json: bool,
    /// Only these configured drives: --nodes 2 or --nodes 1,3.
    #[arg(long, value_delimiter = ',', value_parser = super::bus_arg::parse_node)]
    pub nodes: Vec<crate::canopen::NodeId>,
}

/// Exit 0 when every drive holds the plan, 3 when any differs or cannot be read.
pub fn run(args: &VerifyArgs) -> anyhow::Result<ExitCode> {
    let config = args.config.load()?;
    let od = load_od(&config)?;
    super::commission::check_nodes("--nodes", &args.nodes, &config)?;
    runtime()?.block_on(async {
        let opened = args.bus.open(&config, &od, "verify")?;
        let (h, _task) = crate::bus::spawn_precise(opened.port, sdo_config(&config));
        let result = crate::daemon::verify::verify(&h, &config, &od, &args.nodes).await?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&result)?);
        } else {
            print!("{result}");
        }
        use super::exit::{self, DRIVES, OK};
        Ok(exit::exit(if result.all_match() { OK } else { DRIVES }))
    })
}
