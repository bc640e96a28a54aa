//! Puts simulated drives on a bus: one task runs every node of one port, feeding them
//! frames and deadlines and sending what they produce. Tests and the demo steer the
//! nodes through a [`SimHandle`].

use std::sync::Arc;

use tokio::sync::{mpsc, oneshot};
use tokio::time::Instant;

use super::faults::Fault;
use super::node::{SimNode, Snapshot};
use crate::bus::link::{Input, Link};
use crate::bus::{BusError, BusPort};
use crate::canopen::NodeId;
use crate::config::Config;
use crate::od::ObjectDictionary;

enum SimCommand {
    Inject(NodeId, Fault),
    Snapshot(NodeId, oneshot::Sender<Option<Snapshot>>),
}

/// Steers the simulated drives of one runner.
#[derive(Debug, Clone)]
pub struct SimHandle {
    tx: mpsc::UnboundedSender<SimCommand>,
}

impl std::fmt::Debug for SimCommand {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            SimCommand::Inject(n, fault) => write!(f, "Inject({n}, {fault:?})"),
            SimCommand::Snapshot(n, _) => write!(f, "Snapshot({n})"),
        }
    }
}

impl SimHandle {
    pub fn inject(&self, node: NodeId, fault: Fault) {
        let _ = self.tx.send(SimCommand::Inject(node, fault));
    }

    pub async fn snapshot(&self, node: NodeId) -> Option<Snapshot> {
        let (tx, rx) = oneshot::channel();
        self.tx.send(SimCommand::Snapshot(node, tx)).ok()?;
        rx.await.ok().flatten()
    }
}

/// Starts simulated drives for `nodes` on `port`. The task ends when the handle and
/// the port are gone. Like a real drive, it outlives its interface: while the link is
/// down the drives run on (their own watch of the master's heartbeat stops them) and
/// what they send is lost.
pub fn spawn(
    port: BusPort,
    config: &Config,
    od: Arc<ObjectDictionary>,
    nodes: &[NodeId],
) -> (SimHandle, tokio::task::JoinHandle<Result<(), BusError>>) {
    let now = Instant::now().into_std();
    let mut sims: Vec<SimNode> = nodes.iter().map(|&n| SimNode::new(n, config, Arc::clone(&od), now)).collect();
    for (node, fault) in &config.sim.faults {
        if let Some(s) = sims.iter_mut().find(|s| s.node() == *node) {
            s.inject(fault.clone(), now);
        }
    }
    let (tx, rx) = mpsc::unbounded_channel();
    (SimHandle { tx }, tokio::spawn(run(Link::new(port), sims, rx)))
}

async fn run(
    mut port: Link,
    mut sims: Vec<SimNode>,
    mut commands: mpsc::UnboundedReceiver<SimCommand>,
) -> Result<(), BusError> {
    let mut commands_open = true;
    loop {
        let now = Instant::now().into_std();
        for s in sims.iter_mut() {
            while let Some(f) = s.poll_transmit(now) {
                // A frame sent while the link is down is lost, as on a real bus.
                if let Err(BusError::Closed) = port.send(f).await {
                    return Ok(());
                }
            }
        }
        let deadline = sims.iter().map(SimNode::poll_timeout).min().map(Instant::from_std);
        let timer = async {
            match deadline {
                Some(d) => tokio::time::sleep_until(d).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            received = port.recv() => match received {
                Ok(Input::Frame(f)) => {
                    let now = Instant::now().into_std();
                    for s in sims.iter_mut() {
                        s.handle_frame(f, now);
                    }
                }
                Ok(Input::Foreign(_) | Input::Link(_)) => {}
                Err(_) => return Ok(()),
            },
            command = commands.recv(), if commands_open => match command {
                None => commands_open = false,
                Some(SimCommand::Inject(node, fault)) => {
                    let now = Instant::now().into_std();
                    if let Some(s) = sims.iter_mut().find(|s| s.node() == node) {
                        s.inject(fault, now);
                    }
                }
                Some(SimCommand::Snapshot(node, reply)) => {
                    let now = Instant::now().into_std();
                    let snap = sims.iter_mut().find(|s| s.node() == node).map(|s| {
                        s.handle_timeout(now);
                        s.snapshot()
                    });
                    let _ = reply.send(snap);
                }
            },
            () = timer => {
                let now = Instant::now().into_std();
                for s in sims.iter_mut() {
                    s.handle_timeout(now);
                }
            }
        }
    }
}
