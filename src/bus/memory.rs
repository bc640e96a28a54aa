//! The in-process bus: behaves like vcan (every frame reaches every other member, in
//! one global order; the sender does not receive its own frame). Optionally it models
//! a real bit rate, so a frame occupies the bus for its worst-case bit time.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll, Waker};
use std::time::Duration;

use tokio::sync::watch;
use tokio::time::Instant;

use super::error::BusError;
use crate::canopen::Frame;

pub use crate::canopen::frame::frame_bits;

/// One member's queue of frames from the others, and the waker of its receiver.
#[derive(Debug, Default)]
struct Inbox {
    frames: VecDeque<Frame>,
    waker: Option<Waker>,
}

impl Inbox {
    fn poll_recv(&mut self, cx: &mut Context<'_>) -> Poll<Frame> {
        match self.frames.pop_front() {
            Some(f) => Poll::Ready(f),
            None => {
                if !self.waker.as_ref().is_some_and(|w| w.will_wake(cx.waker())) {
                    self.waker = Some(cx.waker().clone());
                }
                Poll::Pending
            }
        }
    }
}

#[derive(Debug)]
struct Hub {
    ports: Vec<(u64, Arc<Mutex<Inbox>>, watch::Receiver<bool>)>,
    next_port: u64,
    free_at: Option<Instant>,
    frames: u64,
    /// Worst-case bits of every frame sent (`frame_bits`).
    bits: u64,
    /// Passive listeners ([`MemoryBus::analyser`]), by id: each frame is stamped and
    /// appended as it is put on the bus, and nobody is woken.
    analysers: Vec<(u64, Capture)>,
    next_analyser: u64,
}

/// What an [`Analyser`] has recorded.
#[derive(Debug)]
struct Capture {
    frames: Vec<(Instant, Frame)>,
    capacity: usize,
    /// Frames not kept because the capture was full.
    missed: u64,
}

/// A bus that lives in this process. Cheap to clone: clones are the same bus.
#[derive(Debug, Clone)]
pub struct MemoryBus {
    hub: Arc<Mutex<Hub>>,
    /// The modelled bit rate (`None`: no timing); fixed when the bus is made.
    bitrate: Option<u32>,
}

impl Default for MemoryBus {
    fn default() -> Self {
        Self::new()
    }
}

impl MemoryBus {
    /// A bus with no timing: a frame arrives as soon as it is sent.
    pub fn new() -> Self {
        MemoryBus {
            bitrate: None,
            hub: Arc::new(Mutex::new(Hub {
                ports: Vec::new(),
                next_port: 0,
                free_at: None,
                frames: 0,
                bits: 0,
                analysers: Vec::new(),
                next_analyser: 0,
            })),
        }
    }

    /// A bus that models `bitrate` bit/s: frames queue for the wire like on a real bus.
    pub fn with_bitrate(bitrate: u32) -> Self {
        MemoryBus { bitrate: Some(bitrate), ..Self::new() }
    }

    /// A new member of the bus.
    pub fn port(&self) -> MemoryPort {
        let inbox = Arc::new(Mutex::new(Inbox::default()));
        let (down_tx, down) = watch::channel(false);
        let mut hub = self.hub.lock().expect("hub");
        let id = hub.next_port;
        hub.next_port += 1;
        hub.ports.push((id, Arc::clone(&inbox), down.clone()));
        MemoryPort { id, bus: self.clone(), inbox, down, switch: Arc::new(down_tx), reported: false }
    }

    /// A passive listener, as a bus analyser with hardware timestamps is: it records
    /// each frame with the instant it was put on the bus (tokio's clock, taken under the
    /// bus's lock, so the stamps follow the bus's one order) and wakes nobody, so a
    /// measurement with it costs the members nothing but the stamp. It keeps up to
    /// `capacity` frames (counted, not kept, beyond); it stops recording when dropped.
    pub fn analyser(&self, capacity: usize) -> Analyser {
        let mut hub = self.hub.lock().expect("hub");
        let id = hub.next_analyser;
        hub.next_analyser += 1;
        hub.analysers.push((id, Capture { frames: Vec::with_capacity(capacity), capacity, missed: 0 }));
        Analyser { id, bus: self.clone() }
    }

    /// Frames sent on this bus so far.
    pub fn frames_sent(&self) -> u64 {
        self.hub.lock().expect("hub").frames
    }

    /// Their bits on the wire, worst-case stuffing (`frame_bits`), as the bit-rate model
    /// counts them.
    pub fn bits_sent(&self) -> u64 {
        self.hub.lock().expect("hub").bits
    }

    /// Puts `frame` in every other member's inbox under the bus's lock (one global
    /// order) and wakes their receivers once the lock is released: a receiver on another
    /// thread that wakes at once and sends does not find the bus locked by the waker
    /// (measured: two of three SYNCs in `bench cycle` cost the daemon a second wake-up,
    /// the futex of the contended lock, when the wakes were made under it).
    fn deliver(&self, from: u64, frame: Frame) {
        let mut wake: Vec<Waker> = Vec::new();
        {
            let mut hub = self.hub.lock().expect("hub");
            hub.frames += 1;
            hub.bits += u64::from(frame_bits(frame.len()));
            if !hub.analysers.is_empty() {
                let now = Instant::now();
                for (_, c) in &mut hub.analysers {
                    if c.frames.len() < c.capacity {
                        c.frames.push((now, frame));
                    } else {
                        c.missed += 1;
                    }
                }
            }
            // A member whose link is down hears nothing (like a SocketCAN interface that
            // is down); one that left the bus took its inbox with it (`Drop`).
            for (id, inbox, down) in &hub.ports {
                if *id == from || *down.borrow() {
                    continue;
                }
                let mut inbox = inbox.lock().expect("inbox");
                inbox.frames.push_back(frame);
                wake.extend(inbox.waker.take());
            }
        }
        wake.into_iter().for_each(Waker::wake);
    }
}

/// A passive listener of a [`MemoryBus`] ([`MemoryBus::analyser`]).
#[derive(Debug)]
pub struct Analyser {
    id: u64,
    bus: MemoryBus,
}

impl Analyser {
    /// Stops recording and gives what was recorded, in the bus's order, and how many
    /// frames did not fit.
    pub fn finish(self) -> (Vec<(Instant, Frame)>, u64) {
        self.detach().map_or_else(|| (Vec::new(), 0), |c| (c.frames, c.missed))
    }

    /// Takes the capture off the bus (`None` once taken).
    fn detach(&self) -> Option<Capture> {
        let mut hub = self.bus.hub.lock().ok()?;
        let k = hub.analysers.iter().position(|(id, _)| *id == self.id)?;
        Some(hub.analysers.swap_remove(k).1)
    }
}

impl Drop for Analyser {
    fn drop(&mut self) {
        self.detach();
    }
}

/// Takes one member's link down and up again, as `ip link set vcan0 down` does to a
/// SocketCAN interface: while it is down, the member's sends fail with ENETDOWN, it hears
/// nothing, and its next receive reports the error once. For fault-injection tests.
#[derive(Debug, Clone)]
pub struct LinkSwitch(Arc<watch::Sender<bool>>);

impl LinkSwitch {
    pub fn set_down(&self) {
        self.0.send_replace(true);
    }

    pub fn set_up(&self) {
        self.0.send_replace(false);
    }
}

/// One member of a [`MemoryBus`].
#[derive(Debug)]
pub struct MemoryPort {
    id: u64,
    bus: MemoryBus,
    inbox: Arc<Mutex<Inbox>>,
    down: watch::Receiver<bool>,
    switch: Arc<watch::Sender<bool>>,
    /// The link went down and the receiver has reported it.
    reported: bool,
}

fn link_down() -> BusError {
    BusError::Io { iface: "mem".into(), cause: std::io::Error::from_raw_os_error(100) } // ENETDOWN
}

impl MemoryPort {
    /// The switch of this member's link.
    pub fn link_switch(&self) -> LinkSwitch {
        LinkSwitch(Arc::clone(&self.switch))
    }

    /// Whether this member's link is up (what a reopen finds).
    pub fn link_up(&self) -> bool {
        !*self.down.borrow()
    }

    pub async fn send(&self, frame: Frame) -> Result<(), BusError> {
        if !self.link_up() {
            return Err(link_down());
        }
        let slot_end = self.bus.bitrate.map(|rate| {
            let mut hub = self.bus.hub.lock().expect("hub");
            let now = Instant::now();
            let start = hub.free_at.map_or(now, |f| f.max(now));
            let end =
                start + Duration::from_nanos(u64::from(frame_bits(frame.len())) * 1_000_000_000 / u64::from(rate));
            hub.free_at = Some(end);
            end
        });
        // tokio's timers have a 1 ms resolution: a sender waits only once it is more
        // than 1 ms ahead of the modelled wire, so throughput is the bit rate's and a
        // frame arrives at most 1 ms before its modelled end.
        if let Some(end) = slot_end {
            let early = end - Duration::from_millis(1);
            if early > Instant::now() {
                tokio::time::sleep_until(early).await;
            }
        }
        self.bus.deliver(self.id, frame);
        Ok(())
    }

    /// The next frame from another member (`Closed` only if the link switch is gone,
    /// which the port itself holds, so in practice never). A link
    /// taken down is reported once (ENETDOWN); after that this waits for frames, which
    /// come again once the link is up.
    pub async fn recv(&mut self) -> Result<Frame, BusError> {
        loop {
            let down = *self.down.borrow_and_update();
            if down && !self.reported {
                self.reported = true;
                return Err(link_down());
            }
            if !down {
                self.reported = false;
            }
            let inbox = &self.inbox;
            tokio::select! {
                f = std::future::poll_fn(|cx| inbox.lock().expect("inbox").poll_recv(cx)) => return Ok(f),
                changed = self.down.changed() => if changed.is_err() {
                    return Err(BusError::Closed);
                },
            }
        }
    }

    pub fn try_recv(&mut self) -> Option<Frame> {
        self.inbox.lock().expect("inbox").frames.pop_front()
    }
}

impl Drop for MemoryPort {
    fn drop(&mut self) {
        if let Ok(mut hub) = self.bus.hub.lock() {
            hub.ports.retain(|(id, _, _)| *id != self.id);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worst_case_bit_counts() {
        assert_eq!(frame_bits(8), 135);
        assert_eq!(frame_bits(0), 55);
    }

    #[tokio::test]
    async fn every_other_member_gets_every_frame_in_order() {
        let bus = MemoryBus::new();
        let a = bus.port();
        let mut b = bus.port();
        let mut c = bus.port();
        for i in 0..100u16 {
            a.send(Frame::internal(0x100 + i, &[i as u8])).await.unwrap();
        }
        b.send(Frame::internal(0x7FF, &[])).await.unwrap();
        for i in 0..100u16 {
            assert_eq!(b.recv().await.unwrap().raw_id(), 0x100 + i);
            assert_eq!(c.recv().await.unwrap().raw_id(), 0x100 + i);
        }
        assert_eq!(c.recv().await.unwrap().raw_id(), 0x7FF);
        assert!(b.try_recv().is_none(), "the sender does not hear itself");
        assert_eq!(bus.frames_sent(), 101);
        assert_eq!(bus.bits_sent(), 100 * u64::from(frame_bits(1)) + u64::from(frame_bits(0)));
    }

    #[tokio::test(start_paused = true)]
    async fn an_analyser_stamps_every_frame_in_the_bus_order_and_wakes_nobody() {
        let bus = MemoryBus::new();
        let a = bus.port();
        let mut b = bus.port();
        let analyser = bus.analyser(3);
        let t0 = Instant::now();
        a.send(Frame::internal(0x080, &[])).await.unwrap();
        tokio::time::sleep(Duration::from_millis(2)).await;
        b.send(Frame::internal(0x181, &[1])).await.unwrap();
        a.send(Frame::internal(0x182, &[2])).await.unwrap();
        a.send(Frame::internal(0x183, &[3])).await.unwrap();
        let (frames, missed) = analyser.finish();
        let seen: Vec<(Duration, u16)> = frames.iter().map(|(t, f)| (*t - t0, f.raw_id())).collect();
        assert_eq!(
            seen,
            vec![(Duration::ZERO, 0x080), (Duration::from_millis(2), 0x181), (Duration::from_millis(2), 0x182)]
        );
        assert_eq!(missed, 1, "the fourth frame did not fit and is counted");
        // Once finished it records nothing, and the members still hear each other.
        a.send(Frame::internal(0x184, &[4])).await.unwrap();
        assert_eq!(b.recv().await.unwrap().raw_id(), 0x080);
        assert_eq!(bus.hub.lock().unwrap().analysers.len(), 0);
    }

    #[tokio::test(start_paused = true)]
    async fn modelled_bitrate_spaces_frames() {
        let bus = MemoryBus::with_bitrate(1_000_000);
        let a = bus.port();
        let mut b = bus.port();
        let t0 = Instant::now();
        for _ in 0..1000 {
            a.send(Frame::internal(0x181, &[0; 8])).await.unwrap();
        }
        // 1000 frames of 135 bits at 1 Mbit/s: 135 ms on the wire, to within the 1 ms lead.
        let took = Instant::now() - t0;
        assert!(took >= Duration::from_millis(133) && took <= Duration::from_millis(135), "{took:?}");
        for _ in 0..1000 {
            b.recv().await.unwrap();
        }
    }

    #[tokio::test]
    async fn a_link_taken_down_fails_sends_reports_once_and_hears_nothing_until_up() {
        let bus = MemoryBus::new();
        let a = bus.port();
        let mut b = bus.port();
        let switch = b.link_switch();
        switch.set_down();
        assert!(b.send(Frame::internal(0x100, &[1])).await.is_err(), "a send on a down link fails");
        let e = b.recv().await.unwrap_err();
        assert!(e.to_string().contains("os error 100"), "{e}");
        a.send(Frame::internal(0x101, &[2])).await.unwrap();
        // Reported once; the frame sent while down never arrives.
        let waited = tokio::time::timeout(Duration::from_millis(20), b.recv()).await;
        assert!(waited.is_err(), "{waited:?}");
        switch.set_up();
        assert!(b.link_up());
        a.send(Frame::internal(0x102, &[3])).await.unwrap();
        assert_eq!(b.recv().await.unwrap().raw_id(), 0x102);
        b.send(Frame::internal(0x103, &[4])).await.unwrap();
    }
}
