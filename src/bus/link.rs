//! A bus link that outlives its interface: when the port fails (the interface taken
//! down, the controller bus-off, a transmit queue that stays full), the link reports it
//! once, fails every send at once while down, tries to open the interface again every
//! [`RETRY`], and reports when it is back. It also turns the kernel's per-socket drop
//! counter into a running total for the bus. Used by the master's driver task and by the
//! simulated drives' runner alike (a real drive outlives its bus too).

use std::collections::VecDeque;
use std::time::Duration;

use tokio::time::Instant;

use super::error::BusError;
use super::port::BusPort;
use super::socketcan::Received;
use crate::canopen::Frame;
pub use crate::canopen::master::LinkEvent;

/// How often a link that is down tries to open its interface again.
pub const RETRY: Duration = Duration::from_millis(250);

/// What the link gives its owner.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Input {
    Frame(Frame),
    /// A frame CANopen does not use (29-bit, an error frame other than bus-off).
    Foreign(String),
    Link(LinkEvent),
}

#[derive(Debug)]
struct Down {
    since: Instant,
    reason: String,
    next_retry: Instant,
}

#[derive(Debug)]
pub struct Link {
    port: BusPort,
    name: String,
    down: Option<Down>,
    /// What the next receives give, before reading the port again.
    queue: VecDeque<Input>,
    /// Drops counted on sockets closed since (each reopen starts a new counter).
    drops_before: u64,
    drops_reported: u64,
}

impl Link {
    pub fn new(port: BusPort) -> Link {
        let name = port.name().to_string();
        Link { port, name, down: None, queue: VecDeque::new(), drops_before: 0, drops_reported: 0 }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    /// Why the link is down, if it is.
    pub fn down_reason(&self) -> Option<&str> {
        self.down.as_ref().map(|d| d.reason.as_str())
    }

    /// Frames the kernel dropped on this bus so far.
    pub fn kernel_drops(&self) -> u64 {
        self.drops_before + u64::from(self.port.kernel_drops())
    }

    fn go_down(&mut self, reason: String) {
        if self.down.is_some() {
            return;
        }
        tracing::error!(bus = %self.name, "the bus link is down: {reason}");
        let now = Instant::now();
        self.down = Some(Down { since: now, reason: reason.clone(), next_retry: now + RETRY });
        self.queue.push_back(Input::Link(LinkEvent::Down { bus: self.name.clone(), reason }));
    }

    /// Sends a frame; fails at once while the link is down. `Closed` means the bus itself
    /// is gone (the in-process bus dropped), any other error that the link went down.
    pub async fn send(&mut self, frame: Frame) -> Result<(), BusError> {
        if self.down.is_some() {
            return Err(BusError::LinkDown { iface: self.name.clone() });
        }
        match self.port.send(frame).await {
            Ok(()) => Ok(()),
            Err(BusError::Closed) => Err(BusError::Closed),
            Err(e) => {
                self.go_down(e.to_string());
                Err(e)
            }
        }
    }

    /// The next frame or link event. While down, it waits for the next retry and tries
    /// to open the interface again. Cancel-safe (for `select!`). Errs only with `Closed`.
    pub async fn recv(&mut self) -> Result<Input, BusError> {
        loop {
            if let Some(input) = self.queue.pop_front() {
                return Ok(input);
            }
            if let Some(d) = &self.down {
                tokio::time::sleep_until(d.next_retry).await;
                let before = u64::from(self.port.kernel_drops());
                match self.port.reopen() {
                    Ok(()) => {
                        let d = self.down.take().expect("down");
                        self.drops_before += before;
                        let outage = d.since.elapsed();
                        tracing::warn!(bus = %self.name, "the bus link is back after {} ms", outage.as_millis());
                        self.queue.push_back(Input::Link(LinkEvent::Up { bus: self.name.clone(), outage }));
                    }
                    Err(e) => {
                        let d = self.down.as_mut().expect("down");
                        d.next_retry += RETRY;
                        tracing::debug!(bus = %self.name, "reopening: {e}");
                    }
                }
                continue;
            }
            let received = self.port.recv().await;
            let drops = self.kernel_drops();
            if drops > self.drops_reported {
                self.drops_reported = drops;
                // Debug only: the supervisor tells it once per burst (its event log sums
                // repeats); a tool without one has the count in its result.
                tracing::debug!(bus = %self.name, "the kernel dropped received frames: {drops} so far");
                // The drop count first, then the frame that came after the drops.
                self.queue.push_back(Input::Link(LinkEvent::KernelDrops { bus: self.name.clone(), total: drops }));
            }
            match received {
                Ok(Received::Frame(f)) => self.queue.push_back(Input::Frame(f)),
                Ok(Received::Foreign(what)) => self.queue.push_back(Input::Foreign(what)),
                Ok(Received::BusOff) => self.go_down("the CAN controller is bus-off".into()),
                Err(BusError::Closed) => return Err(BusError::Closed),
                Err(e) => self.go_down(e.to_string()),
            }
        }
    }
}
