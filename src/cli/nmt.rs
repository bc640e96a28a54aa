//! `morphd nmt`: NMT node control, for one node or all.

use std::process::ExitCode;

use super::ConfigArg;
use super::bus_arg::{MasterBusArg, load_od, parse_node, runtime};
use crate::canopen::NodeId;
use crate::canopen::nmt::NmtCommand;
use crate::canopen::sdo::SdoConfig;

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum NmtVerb {
    Start,
    Stop,
    Preop,
    Reset,
    ResetComm,
}

#[derive(Debug, clap::Args)]
pub struct NmtArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub bus: MasterBusArg,
    /// The NMT command to send.
    pub command: NmtVerb,
    /// Only this node (1..=127); default: every node (broadcast).
    #[arg(long, value_parser = parse_node)]
    pub node: Option<NodeId>,
}

pub fn run(args: &NmtArgs) -> anyhow::Result<ExitCode> {
    let config = args.config.load()?;
    let od = load_od(&config)?;
    let command = match args.command {
        NmtVerb::Start => NmtCommand::Start,
        NmtVerb::Stop => NmtCommand::Stop,
        NmtVerb::Preop => NmtCommand::PreOperational,
        NmtVerb::Reset => NmtCommand::ResetNode,
        NmtVerb::ResetComm => NmtCommand::ResetCommunication,
    };
    runtime()?.block_on(async {
        let opened = args.bus.open(&config, &od, "nmt")?;
        let (h, _task) = crate::bus::spawn_precise(opened.port, SdoConfig::default());
        h.nmt(command, args.node).await?;
        match args.node {
            Some(n) => println!("NMT {command} sent to node {n} on {}", opened.name),
            None => println!("NMT {command} sent to all nodes on {}", opened.name),
        }
        Ok(ExitCode::SUCCESS)
    })
}
