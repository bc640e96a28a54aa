//! The daemon on the in-process bus, its four drives simulated, commissioned and enabled:
//! what the API tests serve.

use std::sync::Arc;

use morphd::bus::{self, BusPort, MemoryBus};
use morphd::canopen::NodeId;
use morphd::canopen::sdo::SdoConfig;
use morphd::daemon::supervisor::{self, StartOptions, SupervisorHandle};

pub async fn daemon() -> SupervisorHandle {
    let bus = MemoryBus::new();
    let config = morphd::config::builtin();
    let od = Arc::new(morphd::od::epos2());
    let nodes: Vec<NodeId> = config.drives.iter().map(|d| d.node_id).collect();
    let (_sims, _t) = morphd::sim::runner::spawn(BusPort::Memory(bus.port()), &config, Arc::clone(&od), &nodes);
    let (h, _d) = bus::spawn(BusPort::Memory(bus.port()), SdoConfig::default());
    let opts =
        StartOptions { commission: true, record: None, stop: None, wait_for_reset: false, accept_unverified: false };
    supervisor::start(h, Arc::new(config), od, opts).await.unwrap()
}
