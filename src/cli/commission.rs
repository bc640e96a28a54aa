//! `morphd commission`: program the four drives, verify, optionally store, write DCFs.

use std::path::PathBuf;
use std::process::ExitCode;

use super::ConfigArg;
use super::bus_arg::{BusArg, load_od, runtime};
use crate::canopen::sdo::SdoConfig;
use crate::daemon::commission::{Options, commission};

#[derive(Debug, clap::Args)]
pub struct CommissionArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub bus: BusArg,
    /// Store the parameters in each drive (0x1010:01 "save") once it verifies completely.
    #[arg(long)]
    pub store: bool,
    /// Write a DCF per drive with the values read back from it into this folder.
    #[arg(long, value_name = "DIR")]
    pub dcf_out: Option<PathBuf>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

pub fn sdo_config(config: &crate::config::Config) -> SdoConfig {
    SdoConfig {
        timeout: config.network.sdo_timeout,
        upload_retries: config.network.sdo_retries,
        ..SdoConfig::default()
    }
}

pub fn run(args: &CommissionArgs) -> anyhow::Result<ExitCode> {
    let config = crate::config::load_or_builtin(args.config.config.as_deref())?;
    let od = load_od(&config)?;
    runtime()?.block_on(async {
        let opened = args.bus.open(&config, &od)?;
        let (h, _task) = crate::bus::spawn(opened.port, sdo_config(&config));
        let opts = Options { store: args.store, dcf_out: args.dcf_out.clone() };
        let report = commission(&h, &config, &od, &opts, &[]).await?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            print!("{report}");
        }
        Ok(if report.all_ok() { ExitCode::SUCCESS } else { ExitCode::from(3) })
    })
}
