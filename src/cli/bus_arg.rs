//! `--bus IFACE`: a SocketCAN interface, or `mem`, an in-process bus with the configured
//! drives simulated on it (so every tool works with no hardware).

use std::sync::Arc;

use anyhow::Context;

use crate::bus::{BusPort, MemoryBus};
use crate::canopen::NodeId;
use crate::config::Config;
use crate::od::ObjectDictionary;
use crate::sim::runner::{self, SimHandle};

/// The name that selects the in-process bus.
pub const MEMORY_BUS: &str = "mem";

#[derive(Debug, Clone, clap::Args)]
pub struct BusArg {
    /// CAN interface (can0, vcan0, ...), or `mem` for an in-process bus with the
    /// configured drives simulated on it. Default: [bus] interface of the configuration.
    #[arg(long, value_name = "IFACE")]
    pub bus: Option<String>,
}

/// An opened bus: the port for the tool, and the simulated drives when it is `mem`.
pub struct OpenedBus {
    pub port: BusPort,
    pub name: String,
    pub sims: Option<SimHandle>,
    pub memory: Option<MemoryBus>,
}

impl BusArg {
    pub fn name<'a>(&'a self, config: &'a Config) -> &'a str {
        self.bus.as_deref().unwrap_or(&config.bus.interface)
    }

    /// Opens the bus; for `mem`, starts simulated drives for the configured node ids.
    /// Needs a tokio runtime.
    pub fn open(&self, config: &Config, od: &Arc<ObjectDictionary>) -> anyhow::Result<OpenedBus> {
        let name = self.name(config).to_string();
        if name == MEMORY_BUS {
            let bus = MemoryBus::new();
            // The tool's port first, so it hears the drives' boot-up messages.
            let port = BusPort::Memory(bus.port());
            let nodes: Vec<NodeId> = config.drives.iter().map(|d| d.node_id).collect();
            let (sims, _task) = runner::spawn(BusPort::Memory(bus.port()), config, Arc::clone(od), &nodes);
            return Ok(OpenedBus { port, name, sims: Some(sims), memory: Some(bus) });
        }
        let port = BusPort::socketcan(&name).with_context(|| format!("opening --bus {name}"))?;
        Ok(OpenedBus { port, name, sims: None, memory: None })
    }
}

/// Loads the configured object dictionary (or the built-in EPOS2 one).
pub fn load_od(config: &Config) -> anyhow::Result<Arc<ObjectDictionary>> {
    Ok(Arc::new(match &config.eds {
        Some(path) => crate::od::eds::load(path)?,
        None => crate::od::epos2(),
    }))
}

pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// Parses `--node N` (1..=127).
pub fn parse_node(s: &str) -> Result<NodeId, String> {
    s.parse()
}
