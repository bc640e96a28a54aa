//! Puts simulated drives on a bus: one task runs every node of one port, feeding them
//! frames and deadlines and sending what they produce. Tests and the demo steer the
//! nodes through a [`SimHandle`].

use std::sync::Arc;
use std::time::Duration;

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
    CpuTime(oneshot::Sender<Option<Duration>>),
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
            SimCommand::CpuTime(_) => write!(f, "CpuTime"),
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

    /// The CPU time the drives' own thread has used so far: `None` when they share the
    /// caller's runtime ([`spawn`]), where it cannot be told apart from the caller's.
    pub async fn cpu_time(&self) -> Option<Duration> {
        let (tx, rx) = oneshot::channel();
        self.tx.send(SimCommand::CpuTime(tx)).ok()?;
        rx.await.ok().flatten()
    }
}

fn nodes_at(config: &Config, od: &Arc<ObjectDictionary>, nodes: &[NodeId]) -> Vec<SimNode> {
    let now = Instant::now().into_std();
    let mut sims: Vec<SimNode> = nodes.iter().map(|&n| SimNode::new(n, config, Arc::clone(od), now)).collect();
    for (node, fault) in &config.sim.faults {
        if let Some(s) = sims.iter_mut().find(|s| s.node() == *node) {
            s.inject(fault.clone(), now);
        }
    }
    sims
}

/// Starts simulated drives for `nodes` on `port`, as a task of the caller's runtime (so a
/// test's paused clock is theirs too). The task ends when the handle and the port are
/// gone. Like a real drive, it outlives its interface: while the link is down the drives
/// run on (their own watch of the master's heartbeat stops them) and what they send is
/// lost.
pub fn spawn(
    port: BusPort,
    config: &Config,
    od: Arc<ObjectDictionary>,
    nodes: &[NodeId],
) -> (SimHandle, tokio::task::JoinHandle<Result<(), BusError>>) {
    let sims = nodes_at(config, &od, nodes);
    let (tx, rx) = mpsc::unbounded_channel();
    (SimHandle { tx }, tokio::spawn(run(Link::new(port), sims, rx, false)))
}

/// The SCHED_FIFO priority the simulated drives' thread takes where the system allows
/// it: above the daemon's real-time priority (40), as real drives are computers of their
/// own that the host's load never holds off, below a PREEMPT_RT kernel's interrupt
/// threads (50).
pub const SIM_PRIORITY: i32 = 45;

/// Starts simulated drives for `nodes` on `port` on a thread of their own with its own
/// runtime, as real drives are computers of their own: a daemon that is busy, or
/// stopped by a signal, does not also starve its drives (`--bus mem`, `demo`, `bench
/// cycle`). The thread runs SCHED_FIFO at [`SIM_PRIORITY`] where the system allows it
/// (root, CAP_SYS_NICE or an RLIMIT_RTPRIO of 45), so the host's other work does not make
/// the drives late either; elsewhere it runs at the normal policy, said at debug level,
/// and a starved thread drops regulation time rather than answering late ([`MAX_LAG`]).
/// Real time only. The thread ends when the handle and the port are gone.
pub fn spawn_thread(
    port: BusPort,
    config: &Config,
    od: Arc<ObjectDictionary>,
    nodes: &[NodeId],
) -> std::io::Result<SimHandle> {
    let sims = nodes_at(config, &od, nodes);
    let (tx, rx) = mpsc::unbounded_channel();
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    std::thread::Builder::new().name("sim-drives".into()).spawn(move || {
        match crate::sched::set_fifo(SIM_PRIORITY) {
            Ok(()) => tracing::debug!("the simulated drives' thread runs SCHED_FIFO priority {SIM_PRIORITY}"),
            Err(e) => tracing::debug!(
                "the simulated drives' thread runs at the normal policy (SCHED_FIFO {SIM_PRIORITY} refused: {e})"
            ),
        }
        if let Err(e) = rt.block_on(run(Link::new(port), sims, rx, true)) {
            tracing::warn!("the simulated drives stopped: {e}");
        }
    })?;
    Ok(SimHandle { tx })
}

/// How far a simulated drive's regulation may fall behind the host's clock, in real
/// time, before the cycles behind are dropped ([`SimNode::drop_lag`]): the most catching
/// up a frame waits for before it is answered. 20 ms: a tenth of the daemon's SDO
/// timeout, a fifth of the host loop's feedback timeout.
pub const MAX_LAG: Duration = Duration::from_millis(20);

/// How often dropped regulation time is told in the log: the first at once, then at most
/// one line per this interval with the total, so a starved host does not also flood the
/// log.
const TELL_DROPPED_EVERY: Duration = Duration::from_secs(10);

/// The dropped regulation time of a runner's drives, told now and then.
struct Dropped {
    total: Duration,
    told: Duration,
    told_at: Option<std::time::Instant>,
}

impl Dropped {
    fn note(&mut self, sims: &mut [SimNode], now: std::time::Instant) {
        let dropped: Duration = sims.iter_mut().map(|s| s.drop_lag(now, MAX_LAG)).sum();
        self.total += dropped;
        let due = self.told_at.is_none_or(|t| now >= t + TELL_DROPPED_EVERY);
        if self.total > self.told && due {
            tracing::warn!(
                "the simulated drives fell more than {} ms behind real time (a busy host): {} ms of their regulation dropped so far, the physics standing still over it",
                MAX_LAG.as_millis(),
                self.total.as_millis()
            );
            self.told = self.total;
            self.told_at = Some(now);
        }
    }
}

async fn run(
    mut port: Link,
    mut sims: Vec<SimNode>,
    mut commands: mpsc::UnboundedReceiver<SimCommand>,
    own_thread: bool,
) -> Result<(), BusError> {
    let mut commands_open = true;
    let mut dropped = Dropped { total: Duration::ZERO, told: Duration::ZERO, told_at: None };
    loop {
        let now = Instant::now().into_std();
        if own_thread {
            dropped.note(&mut sims, now);
        }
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
                    if own_thread {
                        dropped.note(&mut sims, now);
                    }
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
                Some(SimCommand::CpuTime(reply)) => {
                    let _ = reply.send(if own_thread { crate::cpu_time::cpu_time(crate::cpu_time::UsageWho::RUSAGE_THREAD) } else { None });
                }
            },
            () = timer => {
                let now = Instant::now().into_std();
                if own_thread {
                    dropped.note(&mut sims, now);
                }
                for s in sims.iter_mut() {
                    s.handle_timeout(now);
                }
            }
        }
    }
}
