//! `morphd sim`: simulated EPOS2 drives on a SocketCAN interface until interrupted.

use std::process::ExitCode;

use anyhow::{Context, bail};

use super::ConfigArg;
use super::bus_arg::{BusArg, MEMORY_BUS, load_od, runtime};
use crate::bus::BusPort;
use crate::canopen::NodeId;
use crate::sim::faults::Fault;

#[derive(Debug, clap::Args)]
pub struct SimArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub bus: BusArg,
    /// Node ids to simulate, e.g. 1,2,3,4 (default: the configured drives).
    #[arg(long, value_delimiter = ',', value_parser = super::bus_arg::parse_node)]
    pub nodes: Vec<NodeId>,
    /// Inject a fault at start, as NODE:FAULT (e.g. 2:drop-sdo:3, 1:abort:0x60F9:1:0x06090031,
    /// 3:no-heartbeat, 4:emcy:0x8611, 1:jam, 2:delay-sdo:50, 3:input:6:high). Repeatable.
    #[arg(long, value_name = "NODE:FAULT")]
    pub fault: Vec<String>,
}

fn parse_fault(s: &str) -> anyhow::Result<(NodeId, Fault)> {
    Fault::parse_for_node(s).map_err(|e| anyhow::anyhow!("--fault: {e}"))
}

pub fn run(args: &SimArgs) -> anyhow::Result<ExitCode> {
    let config = args.config.load()?;
    let od = load_od(&config)?;
    let iface = args.bus.name(&config).to_string();
    if iface == MEMORY_BUS {
        bail!(
            "an in-process bus exists inside one process only: use `morphd demo`, or give a SocketCAN interface (--bus vcan0)"
        );
    }
    let nodes =
        if args.nodes.is_empty() { config.drives.iter().map(|d| d.node_id).collect() } else { args.nodes.clone() };
    let faults = args.fault.iter().map(|f| parse_fault(f)).collect::<anyhow::Result<Vec<_>>>()?;
    runtime()?.block_on(async {
        let port = BusPort::socketcan(&iface).with_context(|| format!("opening --bus {iface}"))?;
        let (handle, task) = crate::sim::runner::spawn(port, &config, od, &nodes);
        for (node, fault) in faults {
            handle.inject(node, fault);
        }
        let list: Vec<String> = nodes.iter().map(ToString::to_string).collect();
        tracing::info!("simulating EPOS2 node(s) {} on {iface}; Ctrl-C to stop", list.join(","));
        tokio::select! {
            r = task => r.context("simulator task")??,
            _ = tokio::signal::ctrl_c() => {}
            _ = terminate() => {}
        }
        Ok(ExitCode::SUCCESS)
    })
}

/// Resolves on SIGTERM (what `kill` and test harnesses send).
pub async fn terminate() {
    match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
        Ok(mut s) => {
            s.recv().await;
        }
        Err(_) => std::future::pending().await,
    }
}
