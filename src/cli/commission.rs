//! `morphd commission`: program the four drives, verify, optionally store, write DCFs.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use super::ConfigArg;
use super::bus_arg::{MasterBusArg, load_od, runtime};
use crate::canopen::sdo::SdoConfig;
use crate::daemon::commission::{Options, commission};

#[derive(Debug, clap::Args)]
pub struct CommissionArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub bus: MasterBusArg,
    /// Store the parameters in each drive (0x1010:01 "save") once it verifies completely.
    #[arg(long)]
    pub store: bool,
    /// Write a DCF per drive with the values read back from it into this folder.
    #[arg(long, value_name = "DIR")]
    pub dcf_out: Option<PathBuf>,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
    /// Write gains even when the gain check (a simulation of the drive's own loops)
    /// refuses them; the log and the report say so.
    #[arg(long)]
    pub accept_unchecked_gains: bool,
    /// Only these configured drives (e.g. a replaced one): --nodes 2 or --nodes 1,3.
    #[arg(long, value_delimiter = ',', value_parser = super::bus_arg::parse_node)]
    pub nodes: Vec<crate::canopen::NodeId>,
}

pub fn sdo_config(config: &crate::config::Config) -> SdoConfig {
    SdoConfig {
        timeout: config.network.sdo_timeout,
        store_timeout: config.network.store_timeout,
        upload_retries: config.network.sdo_retries,
        ..SdoConfig::default()
    }
}

/// A folder the DCFs can be written to: made if missing, and tried with a file of our
/// own, before any drive is touched (a DCF that cannot be written after four drives were
/// programmed loses the record of what they hold).
pub fn check_output_dir(option: &str, dir: &std::path::Path) -> anyhow::Result<()> {
    let shown = dir.display();
    if dir.exists() && !dir.is_dir() {
        anyhow::bail!("{option} {shown}: not a folder (give a folder for one DCF per drive)");
    }
    std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("{option} {shown}: cannot make the folder: {e}"))?;
    let probe = dir.join(format!(".morphd-write-check-{}", std::process::id()));
    std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&probe)
        .map_err(|e| anyhow::anyhow!("{option} {shown}: cannot write into it: {e}"))?;
    std::fs::remove_file(&probe).map_err(|e| anyhow::anyhow!("{option} {shown}: removing {}: {e}", probe.display()))?;
    Ok(())
}

/// Every node of `nodes` is a configured drive's.
pub fn check_nodes(
    option: &str,
    nodes: &[crate::canopen::NodeId],
    config: &crate::config::Config,
) -> anyhow::Result<()> {
    for n in nodes {
        if !config.drives.iter().any(|d| d.node_id == *n) {
            let known: Vec<String> = config.drives.iter().map(|d| d.node_id.to_string()).collect();
            anyhow::bail!("{option} {n}: no configured drive has node id {n}; the drives are {}", known.join(","));
        }
    }
    Ok(())
}

pub fn run(args: &CommissionArgs) -> anyhow::Result<ExitCode> {
    let config = args.config.load()?;
    let od = load_od(&config)?;
    if let Some(dir) = &args.dcf_out {
        check_output_dir("--dcf-out", dir)?;
    }
    runtime()?.block_on(async {
        // SIGTERM/SIGINT/SIGHUP, caught before any work: the transfer under way ends,
        // nothing more is written, the report says what was done, and the exit code is 4.
        let signals = super::signals::Stop::install()?;
        let stop = Arc::clone(&signals.flag);
        let opened = args.bus.open(&config, &od, "commission")?;
        let (h, _task) = crate::bus::spawn_precise(opened.port, sdo_config(&config));
        let opts = Options {
            store: args.store,
            dcf_out: args.dcf_out.clone(),
            accept_unchecked_gains: args.accept_unchecked_gains,
            stop: Some(stop),
        };
        check_nodes("--nodes", &args.nodes, &config)?;
        let report = commission(&h, &config, &od, &opts, &args.nodes).await?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&report)?);
        } else {
            print!("{report}");
        }
        use super::exit::{self, DRIVES, GAINS_REFUSED, INTERRUPTED, OK};
        Ok(exit::exit(if report.interrupted() {
            INTERRUPTED
        } else if report.gains_refused() {
            GAINS_REFUSED
        } else if report.all_ok() {
            OK
        } else {
            DRIVES
        }))
    })
}
