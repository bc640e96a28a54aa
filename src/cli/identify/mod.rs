//! `morphd identify`: measure each drive's actuator on the rig (pitch, skin stiffness,
//! inertia, friction), one drive at a time inside a small window, and optionally write a
//! configuration with what was measured (the gains derived again and checked). Nothing is
//! commissioned with the measured values: that is `morphd commission` with the new file.

mod output;

use std::path::PathBuf;
use std::process::ExitCode;

use super::ConfigArg;
use super::bus_arg::{MasterBusArg, load_od, runtime};
use super::commission::sdo_config;
use super::exit::{self, DRIVES, GAINS_REFUSED, INTERRUPTED, OK};
use crate::daemon::identify::{IdentifyError, RECORD_PERIOD, Referencing, identify_drive};
use crate::ident::plan::Options;

#[derive(Debug, clap::Args)]
pub struct IdentifyArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub bus: MasterBusArg,
    /// Only these configured drives: --nodes 2 or --nodes 1,3 (default: every one, in turn).
    #[arg(long, value_delimiter = ',', value_parser = super::bus_arg::parse_node)]
    pub nodes: Vec<crate::canopen::NodeId>,
    /// Print the result as JSON: a list with one object per drive, each parameter under its
    /// configuration key ({"value": x, "ci95": [lo, hi]}).
    #[arg(long)]
    pub json: bool,
    /// Write the configuration with the measured values (the mean over the drives) to
    /// FILE, its gains derived again by the configured methods and checked. Relative paths
    /// in it are read as in the original.
    #[arg(long, value_name = "FILE")]
    pub write_config: Option<PathBuf>,
    /// Write each drive's 1 ms recording (CSV), the result (JSON) and a plot of measured
    /// against fitted responses (HTML with SVG) into this folder.
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// Home a drive that is not referenced where it stands (method 35) instead of refusing it.
    #[arg(long)]
    pub home: bool,
    /// Commission the drives with the configuration first (as `morphd commission`, verified);
    /// without it they must already verify against it.
    #[arg(long)]
    pub commission: bool,
    /// Half-width of the travel window around where each drive stands, skin mm (LVDT);
    /// default 0.3, accepted 0.05 to 2.
    #[arg(long, value_name = "MM")]
    pub window_mm: Option<f64>,
    /// The current a drive may draw during the experiments, A (default: half the motor's
    /// continuous current).
    #[arg(long, value_name = "A")]
    pub max_current_a: Option<f64>,
    /// Speed of the slow moves (pitch and stiffness), mm/s; default 0.5, accepted 0.05 to 5.
    #[arg(long, value_name = "MM_S")]
    pub slow_mm_s: Option<f64>,
}

pub fn run(args: &IdentifyArgs) -> anyhow::Result<ExitCode> {
    let rt = runtime()?;
    let _guard = rt.enter();
    let stop = super::signals::Stop::install()?;
    let config = args.config.load()?;
    let od = load_od(&config)?;
    super::commission::check_nodes("--nodes", &args.nodes, &config)?;
    let defaults = Options::defaults(&config);
    let opts = Options {
        window_mm: args.window_mm.unwrap_or(defaults.window_mm),
        max_current_a: args.max_current_a.unwrap_or(defaults.max_current_a),
        slow_mm_s: args.slow_mm_s.unwrap_or(defaults.slow_mm_s),
    };
    opts.check(&config)?;
    let source = output::source_text(&args.config)?;
    if let Some(out) = &args.write_config {
        output::check_config_target(out, args.config.config.as_deref())?;
    }
    if let Some(dir) = &args.record {
        super::commission::check_output_dir("--record", dir)?;
    }
    let drives: Vec<&crate::config::DriveConfig> =
        config.drives.iter().filter(|d| args.nodes.is_empty() || args.nodes.contains(&d.node_id)).collect();
    rt.block_on(async {
        let opened = args.bus.open(&config, &od, "identify")?;
        let (h, _task) = crate::bus::spawn_precise(opened.port, sdo_config(&config));
        let nodes: Vec<_> = drives.iter().map(|d| d.node_id).collect();
        let mut refused: Vec<IdentifyError> = Vec::new();
        if args.commission {
            let copts = crate::daemon::commission::Options { stop: Some(stop.flag.clone()), ..Default::default() };
            let report = crate::daemon::commission::commission(&h, &config, &od, &copts, &nodes).await?;
            if !report.all_ok() {
                print!("{report}");
                anyhow::bail!("commissioning before the identification failed: nothing was moved");
            }
        } else {
            let v = crate::daemon::verify::verify(&h, &config, &od, &nodes).await?;
            for d in v.drives.iter().filter(|d| !d.matches()) {
                refused.push(IdentifyError::Refused {
                    node: d.node,
                    why: "it does not hold this configuration's commissioning (`morphd verify` lists the differences): commission it first, or give --commission".into(),
                });
            }
        }
        if let Some(period) = config.network.master_heartbeat {
            h.start_heartbeat(config.network.master_node_id, period)?;
        }
        h.start_sync(RECORD_PERIOD)?;
        let referencing = if args.home { Referencing::HomeHere } else { Referencing::Require };
        let mut results = Vec::new();
        let mut interrupted = false;
        for d in &drives {
            if let Some(e) = refused.iter().position(|e| e.node() == Some(d.node_id)) {
                results.push(Err(refused.remove(e)));
                continue;
            }
            if interrupted || stop.is_set() {
                results.push(Err(IdentifyError::Interrupted { node: d.node_id }));
                interrupted = true;
                continue;
            }
            tracing::info!("identifying node {} ({}): one drive at a time", d.node_id, d.name);
            let r = identify_drive(&h, &config, &od, d, &opts, referencing, stop.flag.clone()).await;
            if let Err(e) = &r {
                super::diag::error(&e.to_string());
                interrupted |= matches!(e, IdentifyError::Interrupted { .. } | IdentifyError::Closed);
            }
            results.push(r);
        }
        let _ = h.stop_sync();
        let report = output::Report::new(&config, &opts, &results);
        if args.json {
            println!("{}", serde_json::to_string_pretty(&report.json())?);
        } else {
            print!("{report}");
        }
        if let Some(dir) = &args.record {
            output::record(dir, &config, &report, &results)?;
        }
        if interrupted {
            return Ok(exit::exit(INTERRUPTED));
        }
        if results.iter().any(Result::is_err) {
            if args.write_config.is_some() {
                super::diag::error("--write-config: not written, as not every drive was identified");
            }
            return Ok(exit::exit(DRIVES));
        }
        if let Some(out) = &args.write_config {
            let passed = output::write_config(out, &source, &config, &od, &report).await?;
            if !passed {
                return Ok(exit::exit(GAINS_REFUSED));
            }
        }
        Ok(exit::exit(OK))
    })
}
