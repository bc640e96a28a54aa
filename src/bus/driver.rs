//! The one driver task per bus: it owns the port and the timers, feeds the sans-I/O
//! [`Master`] every received frame and deadline, sends what it asks, and hands events
//! to subscribers and SDO results to whoever asked. No frame is dropped: every channel
//! out of here is unbounded, and a subscriber that has gone is simply forgotten.
//!
//! The task outlives its interface (see [`Link`]): when the link goes down, subscribers
//! get `MasterEvent::Link(Down)`, every SDO request in progress fails with
//! `RequestError::BusDown`, and so does every request and send until the link is back
//! (`MasterEvent::Link(Up)`); what the master's timers produce meanwhile (SYNC, its
//! heartbeat) is not sent, and counted.

use std::collections::HashMap;
use std::time::{Duration, SystemTime};

use tokio::sync::{mpsc, oneshot};
use tokio::time::Instant;

use super::error::BusError;
use super::handle::{BusHandle, RequestError};
use super::link::{Input, Link, LinkEvent};
use super::port::BusPort;
use super::stats::SharedCounters;
use super::timer::Timer;
use crate::canopen::heartbeat::HeartbeatRule;
use crate::canopen::master::{Master, MasterEvent};
use crate::canopen::nmt::NmtCommand;
use crate::canopen::sdo::{RequestId, SdoConfig, SdoReply, SdoRequest};
use crate::canopen::{Frame, NodeId};

/// Which way a tapped frame went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TapDirection {
    Rx,
    Tx,
}

/// What the driver saw, for recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum TapFrame {
    CanOpen(Frame),
    /// A frame CANopen does not use (29-bit, an error frame), as candump writes its body
    /// (`12345678#DEADBEEF`, `20000080#...`): recorded, never decoded.
    Foreign(String),
}

/// A frame as the driver saw it, for recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tapped {
    pub wall: SystemTime,
    /// When the driver passed it, on tokio's clock (monotonic; virtual under a paused
    /// test clock), for intervals: `wall` may step.
    pub at: tokio::time::Instant,
    pub direction: TapDirection,
    pub frame: TapFrame,
}

impl Tapped {
    /// The CANopen frame, if it is one.
    pub fn canopen(&self) -> Option<&Frame> {
        match &self.frame {
            TapFrame::CanOpen(f) => Some(f),
            TapFrame::Foreign(_) => None,
        }
    }
}

pub(crate) enum Command {
    Sdo {
        node: NodeId,
        request: SdoRequest,
        reply: oneshot::Sender<Result<SdoReply, RequestError>>,
    },
    Send {
        frames: Vec<Frame>,
        done: oneshot::Sender<Result<(), RequestError>>,
    },
    Nmt {
        command: NmtCommand,
        target: Option<NodeId>,
    },
    Watch {
        node: NodeId,
        rule: HeartbeatRule,
    },
    Unwatch(NodeId),
    StartSync(Duration),
    StopSync,
    /// Open (true) or close the power gate (`Master::set_power_gate`).
    PowerGate(bool),
    StartHeartbeat {
        node: NodeId,
        period: Duration,
    },
    StopHeartbeat,
    Subscribe(mpsc::UnboundedSender<MasterEvent>),
    Tap(mpsc::UnboundedSender<Tapped>),
}

/// Starts the driver task of a bus. It ends when every handle is dropped or the
/// in-process bus is gone; a failing interface is retried, not an end.
pub fn spawn(port: BusPort, sdo: SdoConfig) -> (BusHandle, tokio::task::JoinHandle<Result<(), BusError>>) {
    spawn_with(port, sdo, Timer::Tokio)
}

/// As `spawn`, with the master's deadlines (SYNC, heartbeats, SDO timeouts) on a timerfd:
/// microsecond-accurate SYNC periods in real time (`bus::timer`). Not on a paused clock.
pub fn spawn_precise(port: BusPort, sdo: SdoConfig) -> (BusHandle, tokio::task::JoinHandle<Result<(), BusError>>) {
    spawn_with(port, sdo, Timer::precise())
}

fn spawn_with(
    port: BusPort,
    sdo: SdoConfig,
    timer: Timer,
) -> (BusHandle, tokio::task::JoinHandle<Result<(), BusError>>) {
    let (tx, rx) = mpsc::unbounded_channel();
    let name = port.name().to_string();
    let stats = SharedCounters::default();
    let task = tokio::spawn(run(Link::new(port), Master::new(sdo), rx, timer, std::sync::Arc::clone(&stats)));
    (BusHandle::new(tx, name, stats), task)
}

fn now() -> std::time::Instant {
    Instant::now().into_std()
}

struct Outlets {
    pending: HashMap<RequestId, oneshot::Sender<Result<SdoReply, RequestError>>>,
    subscribers: Vec<mpsc::UnboundedSender<MasterEvent>>,
    taps: Vec<mpsc::UnboundedSender<Tapped>>,
}

impl Outlets {
    fn tap(&mut self, direction: TapDirection, frame: TapFrame) {
        if self.taps.is_empty() {
            return;
        }
        let t = Tapped { wall: SystemTime::now(), at: tokio::time::Instant::now(), direction, frame };
        self.taps.retain(|tx| tx.send(t.clone()).is_ok());
    }

    fn event(&mut self, ev: MasterEvent) {
        if let MasterEvent::Sdo { node, completion } = &ev
            && let Some(reply) = self.pending.remove(&completion.id)
        {
            if let Err(e) = &completion.result {
                tracing::debug!(%node, "SDO {}: {e}", completion.object);
            }
            let _ = reply.send(completion.result.clone().map_err(RequestError::from));
            return;
        }
        match self.subscribers.as_slice() {
            [] => {}
            [one] => {
                if one.send(ev).is_err() {
                    self.subscribers.clear();
                }
            }
            _ => self.subscribers.retain(|tx| tx.send(ev.clone()).is_ok()),
        }
    }
}

fn bus_down(link: &Link) -> RequestError {
    RequestError::BusDown { bus: link.name().to_string(), reason: link.down_reason().unwrap_or("down").to_string() }
}

async fn run(
    mut link: Link,
    mut master: Master,
    mut commands: mpsc::UnboundedReceiver<Command>,
    mut timer: Timer,
    stats: SharedCounters,
) -> Result<(), BusError> {
    let mut out = Outlets { pending: HashMap::new(), subscribers: Vec::new(), taps: Vec::new() };
    let mut acks: Vec<oneshot::Sender<Result<(), RequestError>>> = Vec::new();
    // Frames not sent because the link was down (SYNC, the master's heartbeat, a batch).
    let mut unsent: u64 = 0;
    loop {
        let deadline = master.poll_timeout().map(Instant::from_std);
        tokio::select! {
            received = link.recv() => match received {
                Ok(Input::Frame(f)) => {
                    tracing::trace!(bus = link.name(), "rx {f}");
                    stats.lock().expect("stats").frame(&f, false, Instant::now().into_std());
                    out.tap(TapDirection::Rx, TapFrame::CanOpen(f));
                    master.handle_frame(f, now());
                }
                Ok(Input::Foreign(what)) => {
                    stats.lock().expect("stats").foreign();
                    tracing::debug!(bus = link.name(), "a frame CANopen does not use: {what}");
                    out.tap(TapDirection::Rx, TapFrame::Foreign(what));
                }
                Ok(Input::Link(ev)) => {
                    if let LinkEvent::Down { .. } = &ev {
                        // Every transfer in progress has failed: its requester hears it now.
                        master.abandon_sdo();
                        let e = bus_down(&link);
                        for (_, reply) in out.pending.drain() {
                            let _ = reply.send(Err(e.clone()));
                        }
                    }
                    if let LinkEvent::Up { .. } = &ev && unsent > 0 {
                        tracing::warn!(bus = link.name(), "{unsent} frame(s) were not sent while the link was down");
                        unsent = 0;
                    }
                    out.event(MasterEvent::Link(ev));
                }
                Err(_) => return Ok(()),
            },
            command = commands.recv() => {
                let Some(command) = command else { return Ok(()) };
                let t = now();
                let down = link.down_reason().is_some();
                match command {
                    Command::Sdo { reply, .. } if down => {
                        let _ = reply.send(Err(bus_down(&link)));
                    }
                    Command::Sdo { node, request, reply } => {
                        tracing::trace!(bus = link.name(), %node, "SDO request {request:?}");
                        stats.lock().expect("stats").sdo_requests += 1;
                        let id = master.sdo(node, request, t);
                        out.pending.insert(id, reply);
                    }
                    Command::Send { done, .. } if down => {
                        let _ = done.send(Err(bus_down(&link)));
                    }
                    Command::Send { frames, done } => {
                        frames.into_iter().for_each(|f| master.send(f));
                        acks.push(done);
                    }
                    Command::Nmt { command, target } => master.nmt(command, target),
                    Command::Watch { node, rule } => master.watch_heartbeat(node, rule, t),
                    Command::Unwatch(node) => master.unwatch_heartbeat(node),
                    Command::StartSync(period) => {
                        stats.lock().expect("stats").sync_period = Some(period);
                        master.start_sync(period, t);
                    }
                    Command::StopSync => master.stop_sync(),
                    Command::PowerGate(open) => {
                        tracing::debug!(bus = link.name(), "power gate {}", if open { "open" } else { "closed" });
                        master.set_power_gate(open);
                    }
                    Command::StartHeartbeat { node, period } => master.start_heartbeat(node, period, t),
                    Command::StopHeartbeat => master.stop_heartbeat(),
                    Command::Subscribe(tx) => out.subscribers.push(tx),
                    Command::Tap(tx) => out.taps.push(tx),
                }
            }
            () = timer.sleep_until(deadline) => master.handle_timeout(now()),
        }
        let mut failed = false;
        while let Some(f) = master.poll_transmit() {
            if failed || link.down_reason().is_some() {
                unsent += 1;
                continue;
            }
            match link.send(f).await {
                Ok(()) => {
                    if f.raw_id() == crate::canopen::cob::SYNC {
                        master.sync_sent(now());
                    }
                    tracing::trace!(bus = link.name(), "tx {f}");
                    stats.lock().expect("stats").frame(&f, true, Instant::now().into_std());
                    out.tap(TapDirection::Tx, TapFrame::CanOpen(f));
                }
                Err(BusError::Closed) => return Ok(()),
                Err(_) => {
                    failed = true;
                    unsent += 1;
                }
            }
        }
        for ack in acks.drain(..) {
            let _ = ack.send(if failed { Err(bus_down(&link)) } else { Ok(()) });
        }
        while let Some(ev) = master.poll_event() {
            if let MasterEvent::Sdo { completion, .. } = &ev {
                stats.lock().expect("stats").sdo_done(&completion.result.as_ref().map(|_| ()));
            }
            out.event(ev);
        }
        stats.lock().expect("stats").sdo_stale_replies = master.stale_sdo_replies();
    }
}
