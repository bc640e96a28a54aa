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
    /// configured drives simulated on it. Default: the `[bus]` interface of the configuration.
    #[arg(long, value_name = "IFACE")]
    pub bus: Option<String>,
}

/// `--bus IFACE` for the commands that act as the bus's master, with `--force`.
#[derive(Debug, Clone, clap::Args)]
pub struct MasterBusArg {
    #[command(flatten)]
    pub bus: BusArg,
    /// Go ahead although another morphd holds the interface (its lock): for experts, as
    /// the drives' single SDO channel would then serve two masters.
    #[arg(long)]
    pub force: bool,
}

impl MasterBusArg {
    pub fn name<'a>(&'a self, config: &'a Config) -> &'a str {
        self.bus.name(config)
    }

    /// Takes the interface's lock (not for `mem`, which is this process's own), then opens it.
    pub fn open(&self, config: &Config, od: &Arc<ObjectDictionary>, command: &str) -> anyhow::Result<OpenedBus> {
        let name = self.name(config);
        let lock = if name == MEMORY_BUS { None } else { crate::bus::lock::acquire(name, command, self.force)? };
        let mut opened = self.bus.open(config, od)?;
        opened.lock = lock;
        Ok(opened)
    }
}

/// An opened bus: the port for the tool, and the simulated drives when it is `mem`.
pub struct OpenedBus {
    pub port: BusPort,
    pub name: String,
    pub sims: Option<SimHandle>,
    pub memory: Option<MemoryBus>,
    /// The interface lock of a master command, held while the bus is.
    pub lock: Option<crate::bus::lock::InterfaceLock>,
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
            // The drives on a thread of their own: a busy tool does not starve them.
            let sims = runner::spawn_thread(BusPort::Memory(bus.port()), config, Arc::clone(od), &nodes)
                .context("starting the simulated drives' thread")?;
            return Ok(OpenedBus { port, name, sims: Some(sims), memory: Some(bus), lock: None });
        }
        let port = BusPort::socketcan(&name).with_context(|| format!("opening --bus {name}"))?;
        Ok(OpenedBus { port, name, sims: None, memory: None, lock: None })
    }
}

/// Loads the configured object dictionary (or the built-in EPOS2 one).
pub fn load_od(config: &Config) -> anyhow::Result<Arc<ObjectDictionary>> {
    Ok(Arc::new(match &config.eds {
        Some(path) => crate::od::eds::load(path)?,
        None => crate::od::epos2(),
    }))
}

/// The runtime of the one-shot tools and the simulated drives (`sdo`, `nmt`,
/// `commission`, `monitor`, `sim`, `bench sdo`): one thread. Every frame then goes
/// port -> driver -> caller without a wake-up on another thread (measured in the vcan
/// lane: a multi-thread runtime per process cost more than the protocol).
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_current_thread().enable_all().build().context("starting the async runtime")
}

/// The daemon's runtime (`run`, `demo`, `bench cycle`): one thread for the bus driver,
/// the supervisor and the API (the gain check and file work go to its blocking pool).
/// Measured with `bench cycle` (4 drives, 1 kHz, the drives on their own thread): two
/// workers cost the daemon twice the CPU (25-31 % of a core against 15-16 %, nearly all
/// of it cross-thread wake-ups) and lost 300-1,100 TPDOs in 10 s against 16-76.
///
/// With `[supervision] realtime = true` (`realtime`), the blocking pool's threads keep the
/// normal policy when the thread that runs the runtime is made real time
/// ([`super::realtime::apply`], once the bus and its simulated drives are up).
pub fn daemon_runtime(realtime: bool) -> anyhow::Result<tokio::runtime::Runtime> {
    let mut b = tokio::runtime::Builder::new_current_thread();
    if realtime {
        b.on_thread_start(super::realtime::leave);
    }
    b.enable_all().build().context("starting the async runtime")
}

/// Parses `--node N` (1..=127).
pub fn parse_node(s: &str) -> Result<NodeId, String> {
    s.parse()
}
