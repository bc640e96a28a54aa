//! What must hold after every step of the world, whatever the seed:
//!
//! 1. **No two set-points between two SYNCs**: a drive is sent at most one RPDO with an
//!    enable-operation controlword between two SYNCs (a second would replace the first
//!    before the drive samples it, as it does at a SYNC).
//! 2. **Every accepted set-point is taken or reported**: the last accepted one is the
//!    target of every drive within the handshake budget of running host time, unless a
//!    later one replaced it (counted as superseded) or a stop, a fault, a job or a bus
//!    outage (each reported in the status) came after it.
//! 3. **An E-stop reaches the drives**: answered `Done`, every drive in operation enabled
//!    has left it within one SYNC period (a drive outside NMT operational, by SDO: within
//!    the SDO budget).
//! 4. **A stop is never undone**: while the E-stop stands and no reset runs, no drive
//!    enters operation enabled, except by another master's frames; such a drive is then
//!    reported (a fault on it) and stopped again.
//! 5. **No fault without a cause**: a drive fault or an E-stop morphd raised by itself
//!    comes only while one of the scenario's causes (a long stall, lost frames, a reboot,
//!    an EMCY, another master, a bus outage) is in force or was shortly before.

use std::time::{Duration, Instant};

use morphd::cia402::State;
use morphd::cia402::controlword as cw;
use morphd::daemon::core::Admitted;
use morphd::daemon::request::Request;
use morphd::daemon::status::Mode;

use super::rig::World;

/// How long after a cause ends its effects may still appear (a foreign move is seen only
/// when the drive stands at its target; a reboot's heartbeat loss comes 300 ms later).
const AFTERMATH: Duration = Duration::from_secs(3);

#[derive(Debug, Default, Clone)]
pub struct Stats {
    pub setpoints_accepted: u64,
    pub setpoints_taken: u64,
    pub setpoints_reported: u64,
    pub estops: u64,
    pub repowered_by_foreign: u64,
    pub faults: u64,
    /// Set-points lost while another master wrote to a drive (see `setpoint_taken`).
    pub lost_to_foreign: u64,
    /// Operator E-stops a drive did not take by RPDO within a SYNC period (then by SDO).
    pub stops_by_sdo: u64,
}

struct Obligation {
    at: Instant,
    targets: Vec<f64>,
    deadline: Instant,
    /// The drives' targets already were these when it was accepted (two flight cases
    /// with the same displacements): matching them says nothing about the set-points
    /// before it, so it is taken only once it is the oldest waiting.
    held: bool,
}

pub struct Checker {
    sync_period: Duration,
    ack_budget: Duration,
    mm_per_count: f64,
    scanned: usize,
    answers: usize,
    /// Per drive: the controlword and target of its last RPDO since the last SYNC.
    since_sync: Vec<Option<(u16, Vec<u8>)>>,
    /// Per drive: the last time the host sent it a controlword that powers it.
    host_powered: Vec<Option<Instant>>,
    /// Per drive: the host sent it a quick stop and the E-stop still stands.
    stop_sent: Vec<bool>,
    open: Vec<Obligation>,
    /// The core's superseded count, as last seen.
    superseded: u64,
    /// Set-points counted as reported when a fault, an E-stop or a job stood, that the
    /// core may still replace later (a fault on one drive with `quick_stop_faulty` leaves
    /// the others taking set-points): each such replacement is one of these.
    reported_waiting: u64,
    /// Set-points counted taken because the drives already held their targets (the same
    /// values as the one before): the core may still hold one waiting for its handshake,
    /// and a later set-point may then supersede it, losing nothing the drives show.
    held_taken: u64,
    /// E-stops answered `Done`: (drive, deadline) for every drive that must leave
    /// operation enabled.
    stops_due: Vec<(usize, Instant, bool)>,
    /// Drives powered by another master during an E-stop: (drive, when), until they are
    /// reported and stopped again.
    foreign_due: Vec<(usize, Instant)>,
    prev_state: Vec<State>,
    prev_fault: Vec<bool>,
    prev_mode: Mode,
    pub stats: Stats,
    pub violation: Option<String>,
}

impl Checker {
    pub fn new(w: &World) -> Checker {
        let n = w.sims.len();
        Checker {
            sync_period: w.config.network.sync_period,
            ack_budget: w.config.control.setpoint_ack_timeout,
            mm_per_count: 1.0 / w.config.mechanism.counts_per_mm(),
            scanned: w.sent_by_host.len(),
            answers: w.answers.len(),
            since_sync: vec![None; n],
            host_powered: vec![None; n],
            stop_sent: vec![false; n],
            open: Vec::new(),
            superseded: w.core.status().counters.setpoints_superseded,
            reported_waiting: 0,
            held_taken: 0,
            stops_due: Vec::new(),
            foreign_due: Vec::new(),
            prev_state: w.sims.iter().map(|s| s.snapshot().state).collect(),
            prev_fault: vec![false; n],
            prev_mode: w.core.mode(),
            stats: Stats::default(),
            violation: None,
        }
    }

    fn fail(&mut self, w: &World, what: String) {
        if self.violation.is_none() {
            let log = w.core.status().log;
            let tail: Vec<&str> = log.iter().rev().take(12).rev().map(String::as_str).collect();
            let frames: Vec<String> = w
                .sent_by_host
                .iter()
                .rev()
                .take_while(|(t, _)| {
                    w.now.duration_since(*t)
                        < Duration::from_millis(
                            std::env::var("MORPHD_WORLD_FRAMES_MS").ok().and_then(|v| v.parse().ok()).unwrap_or(80),
                        )
                })
                .map(|(t, f)| {
                    format!("{:.4} {:03X} {:02X?}", t.duration_since(w.t0).as_secs_f64(), f.raw_id(), f.data())
                })
                .collect::<Vec<_>>()
                .into_iter()
                .rev()
                .collect();
            self.violation = Some(format!(
                "at {:.4} s: {what}\nthe core's log:\n  {}\nthe host's frames of the last 80 ms:\n  {}",
                w.t_s(),
                tail.join("\n  "),
                frames.join("\n  ")
            ));
        }
    }

    /// Every invariant, after one step of the world.
    pub fn check(&mut self, w: &World) {
        self.rpdos_per_sync(w);
        let estop_now = self.answers(w);
        self.setpoint_taken(w);
        self.stops_delivered(w);
        self.never_repowered(w);
        self.faults_caused(w, estop_now);
    }

    fn rpdos_per_sync(&mut self, w: &World) {
        let held = w.core.mode() == Mode::Estop && !w.reset_running();
        if !held {
            self.stop_sent.iter_mut().for_each(|s| *s = false);
        }
        for k in self.scanned..w.sent_by_host.len() {
            let (at, f) = w.sent_by_host[k];
            let id = f.raw_id();
            if id == 0x080 {
                self.since_sync.iter_mut().for_each(|c| *c = None);
                continue;
            }
            let Some(i) = w.config.drives.iter().position(|d| id & 0x7F == u16::from(d.node_id.get())) else {
                continue;
            };
            let node = w.config.drives[i].node_id;
            let word = match id & !0x7F {
                0x200 => u16::from_le_bytes([f.data()[0], f.data()[1]]),
                // An expedited SDO download to the controlword.
                0x600 if f.data()[0] & 0xE0 == 0x20 && f.data()[1..4] == [0x40, 0x60, 0] => {
                    u16::from_le_bytes([f.data()[4], f.data()[5]])
                }
                _ => continue,
            };
            if morphd::cia402::Command::powers(word) {
                self.host_powered[i] = Some(at);
                if self.stop_sent[i] {
                    self.fail(
                        w,
                        format!("node {node} was sent controlword 0x{word:04X} (it powers the drive) after its E-stop"),
                    );
                }
            } else if word & cw::QUICK_STOP == 0 {
                self.stop_sent[i] = held;
            }
            if id & !0x7F != 0x200 {
                continue;
            }
            // The drive applies the last RPDO before a SYNC: a set-point (bit 4 high) must
            // not be replaced before one, or the drive never sees it. (A bit-4-low RPDO
            // replaced by a raise is lost harmlessly when the drive's bit 4 was low already;
            // when it was not, the set-point is not taken, which invariant 2 catches.)
            let target = &f.data()[2..];
            if let Some((old, old_target)) = &self.since_sync[i] {
                let bit4 = |w: u16| w & cw::NEW_SET_POINT != 0;
                // A stop (quick stop, disable voltage) may replace anything.
                let stop = word & cw::QUICK_STOP == 0 || word & cw::ENABLE_VOLTAGE == 0;
                let lost = !stop && bit4(*old) && (!bit4(word) || old_target.as_slice() != target);
                // Another master's controlword leaves the core a stale view of the drive's
                // bit 12: it may lower a set-point the drive did not take; the drive then
                // stands away from morphd's target, which is a fault (`core/foreign.rs`).
                let touched = w.foreign_touched_since(i, at.checked_sub(Duration::from_secs(6)).unwrap_or(w.t0));
                if lost && !touched {
                    self.fail(
                        w,
                        format!("node {node}: RPDO1 with controlword 0x{old:04X} replaced by 0x{word:04X} before a SYNC: the drive never sees the first"),
                    );
                }
            }
            self.since_sync[i] = Some((word, target.to_vec()));
        }
        self.scanned = w.sent_by_host.len();
    }

    /// New answers: set-point obligations and E-stops. True if an E-stop was answered.
    fn answers(&mut self, w: &World) -> bool {
        let mut estop = false;
        for a in &w.answers[self.answers..] {
            match (&a.request, &a.result) {
                (Request::Setpoint(dy), Ok(_)) => self.accepted(w, a.at, dy.clone()),
                (Request::FlightCase(id), Ok(_)) => {
                    let dy = w.table.get(*id).expect("accepted: in the table").dy_mm.clone();
                    self.accepted(w, a.at, dy);
                }
                (Request::Estop, result) => {
                    estop = true;
                    self.stats.estops += 1;
                    if result == &Ok(Admitted::Done) {
                        for (i, s) in w.sims.iter().enumerate() {
                            let snap = s.snapshot();
                            if snap.state == State::OperationEnabled {
                                // By RPDO within a SYNC period; a drive that ignores it (outside
                                // NMT operational, its RPDO not valid after a cut commissioning)
                                // by SDO, which may take an NMT pre-operational and a retry.
                                let by_sdo = snap.nmt != morphd::canopen::nmt::NmtState::Operational;
                                let budget = if by_sdo { Duration::from_millis(700) } else { self.sync_period };
                                self.stops_due.push((i, a.at + budget, !by_sdo));
                            }
                        }
                    }
                }
                _ => {}
            }
        }
        self.answers = w.answers.len();
        estop
    }

    fn accepted(&mut self, w: &World, at: Instant, targets: Vec<f64>) {
        self.stats.setpoints_accepted += 1;
        let deadline = at + 2 * self.ack_budget + Duration::from_millis(100);
        let half_count = 0.6 * self.mm_per_count;
        let held = w.sims.iter().zip(&targets).all(|(s, t)| (s.snapshot().target_mm - t).abs() < half_count);
        self.open.push(Obligation { at, targets, deadline: deadline.max(w.now), held });
    }

    /// Set-points accepted and not yet taken, in order: each is taken by every drive, or
    /// replaced while it waited (the core's superseded count says so), or reported.
    fn setpoint_taken(&mut self, w: &World) {
        let status = w.core.status();
        // Replaced while waiting: always the newest before the one that replaced it.
        let superseded = status.counters.setpoints_superseded;
        for _ in self.superseded..superseded {
            if self.open.len() >= 2 {
                let k = self.open.len() - 2;
                self.open.remove(k);
                self.stats.setpoints_reported += 1;
            } else if self.reported_waiting > 0 {
                self.reported_waiting -= 1;
            } else if self.held_taken > 0 {
                self.held_taken -= 1;
            } else {
                self.fail(w, "the core counts a set-point superseded that was not waiting".into());
            }
        }
        self.superseded = superseded;
        // Accepted only with none of these standing, so any of them came after it.
        let reported = status.mode == Mode::Estop
            || status.mode == Mode::Homing
            || w.job_running()
            || !status.bus.up
            || status.drives.iter().any(|d| d.fault.is_some());
        if reported {
            self.stats.setpoints_reported += self.open.len() as u64;
            self.reported_waiting += self.open.len() as u64;
            self.open.clear();
            return;
        }
        let half_count = 0.6 * self.mm_per_count;
        let targets: Vec<f64> = w.sims.iter().map(|s| s.snapshot().target_mm).collect();
        let matches = |ob: &Obligation| targets.iter().zip(&ob.targets).all(|(s, t)| (s - t).abs() < half_count);
        let taken = self.open.iter().enumerate().rev().find(|(k, ob)| matches(ob) && (!ob.held || *k == 0));
        if let Some(k) = taken.map(|(k, _)| k) {
            let foreign = w.foreign_touch.iter().flatten().any(|t| w.now.duration_since(*t) < AFTERMATH * 2);
            if k > 0 && foreign {
                // Another master's controlword leaves a stale set-point acknowledge that
                // the handshake cannot tell from the drive's own (it sees no SYNC
                // numbers): a set-point may be lost on that drive. A known limit.
                self.stats.lost_to_foreign += k as u64;
            } else if let Some(skipped) = self.open[..k].iter().find(|ob| !matches(ob)) {
                // One before it with the same targets is taken with it (world seed 672:
                // flight cases 29 and 2 are both [0, 0, 0, 0] mm, 20 ms apart; the core sends
                // the second as nothing new).
                let skipped = skipped.targets.clone();
                let taken = self.open[k].targets.clone();
                self.fail(
                    w,
                    format!("set-point {skipped:?} mm was never taken: the drives took {taken:?} mm after it"),
                );
            }
            let newest = k + 1 == self.open.len();
            // An earlier one with the same targets was taken with it: this one may still
            // be waiting in the core, as one the drives held when it came.
            let same_before = self.open[..k].iter().any(matches);
            let ob = self.open.remove(k);
            // Taken while the drives already held it: perhaps still waiting in the core.
            self.held_taken = if ob.held || same_before { self.held_taken + 1 } else { 0 };
            self.open.drain(..k);
            if newest {
                let wrong: Vec<String> = status
                    .drives
                    .iter()
                    .zip(&ob.targets)
                    .enumerate()
                    .filter(|(_, (d, t))| d.target_mm != Some(**t))
                    .map(|(i, (d, t))| format!("drive {i} took {t} mm, the status shows {:?}", d.target_mm))
                    .collect();
                if !wrong.is_empty() {
                    self.fail(w, wrong.join("; "));
                }
            }
            self.stats.setpoints_taken += 1;
        }
        let stall_end = w.stalled().then_some(w.stalled_until);
        let cause_end = w.cause_in_force(w.now);
        for ob in &mut self.open {
            // Host time only: a stalled host cannot hand a set-point on.
            if let Some(t) = stall_end {
                ob.deadline = ob.deadline.max(t + 2 * self.ack_budget + Duration::from_millis(100));
            }
            if let Some(end) = cause_end {
                ob.deadline = ob.deadline.max(end + AFTERMATH);
            }
        }
        if let Some(ob) = self.open.first()
            && w.now > ob.deadline
        {
            let wanted = ob.targets.clone();
            let ms = w.now.duration_since(ob.at).as_millis();
            self.fail(
                w,
                format!(
                    "set-point {wanted:?} mm accepted {ms} ms ago is not taken: the drives' targets are {targets:?} mm"
                ),
            );
        }
    }

    fn stops_delivered(&mut self, w: &World) {
        let mut late = None;
        let mut by_sdo = 0;
        self.stops_due.retain_mut(|(i, deadline, by_rpdo)| {
            let snap = w.sims[*i].snapshot();
            if snap.state != State::OperationEnabled {
                return false;
            }
            if w.now > *deadline {
                if *by_rpdo {
                    // Not taken by RPDO: the SDO fallback must get it.
                    *by_rpdo = false;
                    *deadline += Duration::from_millis(700);
                    by_sdo += 1;
                    return true;
                }
                late = Some((snap.node, snap.nmt));
                return false;
            }
            true
        });
        self.stats.stops_by_sdo += by_sdo;
        if let Some((node, nmt)) = late {
            self.fail(w, format!("node {node} ({nmt}) is still in operation enabled after the E-stop's budget"));
        }
    }

    fn never_repowered(&mut self, w: &World) {
        let held = w.core.mode() == Mode::Estop && !w.reset_running();
        let status = w.core.status();
        for (i, s) in w.sims.iter().enumerate() {
            let state = s.snapshot().state;
            let entered = state == State::OperationEnabled && self.prev_state[i] != State::OperationEnabled;
            self.prev_state[i] = state;
            if held && entered {
                let in_flight =
                    self.host_powered[i].is_some_and(|t| w.now.duration_since(t) < Duration::from_millis(20));
                if in_flight {
                    // Sent before the E-stop and still on its way: the stop behind it
                    // must take it back within a SYNC period.
                    self.stops_due.push((i, w.now + self.sync_period + Duration::from_millis(2), true));
                } else if w.foreign_power_since(i, w.now - Duration::from_millis(50)) {
                    self.stats.repowered_by_foreign += 1;
                    self.foreign_due.push((i, w.now));
                } else {
                    let node = s.node();
                    self.fail(w, format!("node {node} entered operation enabled while the E-stop stands"));
                }
            }
        }
        let mut unreported = None;
        self.foreign_due.retain(|&(i, since)| {
            let stopped = w.sims[i].snapshot().state != State::OperationEnabled;
            let reported = status.drives[i].fault.is_some();
            // Stopped at once by a stop still in progress (its SDO fallback): taken back
            // before it could move; otherwise it must be reported as well.
            let absorbed = stopped && w.now.duration_since(since) < Duration::from_millis(50);
            if (stopped && reported) || absorbed || !held {
                return false;
            }
            if w.now.duration_since(since) > Duration::from_millis(500) {
                unreported = Some((i, stopped, reported));
                return false;
            }
            true
        });
        if let Some((i, stopped, reported)) = unreported {
            let node = w.config.drives[i].node_id;
            self.fail(
                w,
                format!(
                    "node {node}, powered by another master during the E-stop, is {} and {} 500 ms later",
                    if stopped { "stopped" } else { "still in operation enabled" },
                    if reported { "reported" } else { "not reported" }
                ),
            );
        }
    }

    fn faults_caused(&mut self, w: &World, estop_requested: bool) {
        let status = w.core.status();
        let explained = w.cause_within(w.now, AFTERMATH);
        for (i, d) in status.drives.iter().enumerate() {
            let faulted = d.fault.is_some();
            if faulted && !self.prev_fault[i] {
                self.stats.faults += 1;
                if !explained {
                    let text = d.fault.clone().unwrap_or_default();
                    self.fail(w, format!("drive {i} faulted with no cause in the scenario: {text}"));
                }
            }
            self.prev_fault[i] = faulted;
        }
        if status.mode == Mode::Estop && self.prev_mode != Mode::Estop && !estop_requested && !explained {
            let log = status.log.iter().rev().take(3).cloned().collect::<Vec<_>>();
            self.fail(w, format!("E-stop with no cause in the scenario and no request; log: {log:?}"));
        }
        self.prev_mode = status.mode;
    }

    /// At the end of a run, after the rig was left alone: the last accepted set-point is
    /// every drive's target unless something reported came after it.
    pub fn finish(&mut self, w: &World) {
        self.check(w);
        if let Some(ob) = self.open.first() {
            let wanted = ob.targets.clone();
            self.fail(w, format!("the last set-point {wanted:?} mm was never taken"));
        }
    }
}
