//! The supervisor's sans-I/O core: the mode machine, the admission of requests, the
//! fault policy, the LVDT trim, set-point framing (one RPDO per drive, then one SYNC), and
//! the status as its output. Inputs: `handle_event`, `handle_request`, `handle_job_done`,
//! `handle_timeout` (each with `now`); outputs: `poll_action`, `poll_timeout`, `status`.
//! It never awaits, never reads the clock and never touches the bus: the shell in
//! `daemon::supervisor` executes its actions.
//!
//! This file holds the core's state and its entry points; each seam has a file:
//! `input` (what the bus says), `admission` (requests), `setpoint` with `handshake`
//! (set-points as edges the drives take), `stop` (quick stop, E-stop, fault reaction,
//! shutdown), `jobs` (procedures started and ended), `tick` with `trim` and `watch`
//! (the timers), `host` (the host's position loop), `foreign` (motion morphd did not
//! command), `link` (bus outages), `reference` (re-referencing), `emcy` (storms told in
//! sums), `repeats` (notices of one cause, such as late feedback, told in sums). Per-drive state is one `slot::DriveSlot` each; `DriveStatus` is built from it
//! in `status()` only.

mod admission;
pub mod budget;
mod emcy;
mod error_history;
mod foreign;
pub mod handshake;
mod host;
pub use crate::drive_plan::host_loop;
mod input;
mod jobs;
mod link;
pub mod policy;
mod reference;
mod repeats;
mod setpoint;
mod slot;
mod stop;
mod tick;
pub mod trim;
mod verified;
pub mod watch;

pub use super::failure::JobFailure;
pub use jobs::Job;

use std::collections::{BTreeSet, VecDeque};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::events::{Event, Kind};
use super::feedback::{Feedback, FeedbackDecoder};
use super::flight_cases::FlightCaseTable;
use super::status::{BusStatus, Counters, Counts, LOG_LINES, Mode, Status};
use crate::canopen::pdo::PdoConfig;
use crate::canopen::{Frame, NodeId};
use crate::config::{Config, Strategy};
use crate::od::Value;
use handshake::Handshake;
use slot::DriveSlot;
use watch::FeedbackWatch;

/// The period of the LVDT trim.
pub const TICK: Duration = Duration::from_millis(50);

/// What the shell must do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Send these frames, in order, as one batch.
    Send(Vec<Frame>),
    /// Run a job; only one runs at a time.
    Start(Job),
    /// Stop the running job at once (E-stop); it will not report back.
    Cancel,
    /// An NMT command to one node (a stopped node is brought to pre-operational so that
    /// it serves the SDO quick stop that follows).
    Nmt(crate::canopen::nmt::NmtCommand, NodeId),
    /// Write the quick stop controlword by SDO (for a drive that may ignore its RPDOs:
    /// outside NMT operational, or not seen stopping), then read its statusword; the
    /// result comes back through `handle_sdo_stop`.
    QuickStopBySdo(Vec<NodeId>),
    /// Read the error history 0x1003 of these drives (at the start, after an EMCY); the
    /// result comes back through `handle_error_history`.
    ReadErrorHistory(Vec<NodeId>),
    RecordFeedback {
        t_s: f64,
        feedback: Feedback,
    },
    RecordSetpoint {
        t_s: f64,
        mode: Mode,
        desired: Vec<f64>,
        targets: Vec<f64>,
    },
    /// An event for the recording's events.jsonl (already in the log and the status).
    RecordEvent(Event),
}

/// A request taken: done now, or started as a job whose reply comes with its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admitted {
    Done,
    Started,
}

/// Why a start with `--wait-for-reset` stands in E-stop (the status's `estop_cause`).
pub const WAITING_FOR_RESET: &str = "restarted: the drives are not enabled; press Reset to enable them";

pub struct Core {
    config: Arc<Config>,
    decoder: FeedbackDecoder,
    rpdos: Vec<PdoConfig>,
    table: Arc<FlightCaseTable>,
    mode: Mode,
    flight_case: Option<u32>,
    bus: BusStatus,
    counters: Counters,
    /// One record per drive, in the order of `config.drives`.
    drives: Vec<DriveSlot>,
    /// The operator's setpoints (dY_opt), while they stand.
    desired: Option<Vec<f64>>,
    /// The set-point handshake of every drive (profile position).
    handshake: Handshake,
    /// Targets accepted while a handshake was in flight: raised once every drive is idle
    /// (the latest wins; one it replaces is reported as superseded).
    pending: Option<Vec<f64>>,
    needs_commission: BTreeSet<NodeId>,
    /// Drives that rebooted since their last homing: their incremental encoder counts
    /// from wherever they stood at power-on, so no setpoint may move them before homing.
    unreferenced: BTreeSet<NodeId>,
    /// The API's bus budget for setpoints.
    budget: budget::Budget,
    job: Option<Job>,
    log: VecDeque<String>,
    /// The latest events, newest last (the status's `events`).
    events: VecDeque<Event>,
    /// Why the E-stop stands (the cause that entered it), while it stands.
    estop_cause: Option<String>,
    /// EMCYs per node and code since the start or the last reset (storms told in sums).
    emcy_seen: emcy::Tallies,
    /// Notices of one cause held and told as sums (`repeats`).
    repeats: repeats::Repeats,
    recording: Option<Counts>,
    actions: VecDeque<Action>,
    t0: Instant,
    next_tick: Instant,
    /// The watch on every drive's feedback TPDO (both strategies).
    watch: FeedbackWatch,
    shutting_down: bool,
    /// The time of the input being handled.
    now: Instant,
}

impl Core {
    /// `rpdos` are the drives' setpoint RPDOs, in the order of `config.drives`.
    pub fn new(
        config: Arc<Config>,
        decoder: FeedbackDecoder,
        rpdos: Vec<PdoConfig>,
        table: Arc<FlightCaseTable>,
        now: Instant,
    ) -> Core {
        let n = config.drives.len();
        let drives = config.drives.iter().map(|d| DriveSlot::new(d.node_id, d.name.clone())).collect();
        Core {
            decoder,
            rpdos,
            table,
            mode: Mode::Manual,
            flight_case: None,
            bus: BusStatus { name: String::new(), up: true, down_reason: None, outages: 0, kernel_drops: 0 },
            counters: Counters::default(),
            drives,
            desired: None,
            handshake: Handshake::new(n),
            pending: None,
            needs_commission: BTreeSet::new(),
            unreferenced: BTreeSet::new(),
            budget: budget::Budget::new(&config),
            job: None,
            log: VecDeque::new(),
            events: VecDeque::new(),
            estop_cause: None,
            emcy_seen: emcy::Tallies::new(),
            repeats: repeats::Repeats::new(),
            recording: None,
            actions: VecDeque::new(),
            t0: now,
            next_tick: now + TICK,
            watch: FeedbackWatch::new(n, config.network.sync_period, now),
            shutting_down: false,
            now,
            config,
        }
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The bus's name, for the status (its events name it too).
    pub fn set_bus_name(&mut self, name: &str) {
        self.bus.name = name.to_string();
    }

    /// The status: what the operator sees, built from the core's state.
    pub fn status(&self) -> Status {
        Status {
            t_s: self.t_s(self.now),
            mode: self.mode,
            estop_cause: (self.mode == Mode::Estop).then(|| self.estop_cause.clone()).flatten(),
            flight_case: self.flight_case,
            job: self.job.as_ref().map(Job::code),
            bus: self.bus.clone(),
            counters: self.counters.clone(),
            drives: self
                .drives
                .iter()
                .enumerate()
                .map(|(i, d)| {
                    let age = (d.feedback_samples > 0)
                        .then(|| self.now.saturating_duration_since(self.watch.last_seen(i)).as_secs_f64());
                    d.status(age)
                })
                .collect(),
            log: self.log.iter().cloned().collect(),
            events: self.events.iter().cloned().collect(),
            recording: self.recording,
        }
    }

    pub fn poll_action(&mut self) -> Option<Action> {
        self.actions.pop_front()
    }

    pub fn poll_timeout(&self) -> Instant {
        self.next_tick.min(self.watch.next_check())
    }

    /// Supervision starts now (the drives are enabled, SYNC runs): the feedback watch and
    /// the timers count from here.
    pub fn supervision_started(&mut self, now: Instant) {
        self.watch.restart(now);
        self.next_tick = now + TICK;
        let all = self.all_nodes();
        self.read_error_history(&all);
    }

    /// Started without enabling the drives (`run --wait-for-reset`): E-stop until the
    /// operator's reset enables them.
    pub fn wait_for_reset(&mut self) {
        self.mode = Mode::Estop;
        self.estop_cause = Some(WAITING_FOR_RESET.to_string());
        self.note(Event::warn(
            Kind::Service,
            "supervision started with the drives NOT enabled (--wait-for-reset): their feedback runs; POST /api/reset enables them",
        ));
    }

    /// Whether a controlword that powers a drive may leave morphd now: never while an
    /// E-stop stands (only the operator's reset, whose job leaves it, may enable), nor
    /// once the shutdown has begun.
    pub fn power_allowed(&self) -> bool {
        !self.shutting_down && (self.mode != Mode::Estop || matches!(self.job, Some(Job::Reset { .. })))
    }

    /// Watching for drives that go their own way: not in E-stop, no job, not stopping.
    fn supervising(&self) -> bool {
        self.job.is_none() && !self.shutting_down && self.mode != Mode::Estop
    }

    fn host(&self) -> bool {
        self.config.control.strategy == Strategy::HostCascade
    }

    /// An event (the shell reports what failed on its side this way too), stamped with
    /// the seconds since supervision started (as `t_s` in the recording): to the
    /// process's log at its level, to the status, and to the recording's events.jsonl.
    pub fn note(&mut self, mut e: Event) {
        e.t_s = self.t_s(self.now);
        e.trace();
        self.log.push_back(e.line());
        while self.log.len() > LOG_LINES {
            self.log.pop_front();
        }
        self.events.push_back(e.clone());
        while self.events.len() > LOG_LINES {
            self.events.pop_front();
        }
        self.actions.push_back(Action::RecordEvent(e));
    }

    pub fn set_recording(&mut self, counts: Option<Counts>) {
        self.recording = counts;
    }

    fn all_nodes(&self) -> Vec<NodeId> {
        self.config.drives.iter().map(|d| d.node_id).collect()
    }

    fn index_of(&self, node: NodeId) -> Option<usize> {
        self.config.drives.iter().position(|d| d.node_id == node)
    }

    fn t_s(&self, now: Instant) -> f64 {
        now.saturating_duration_since(self.t0).as_secs_f64()
    }

    /// What was last sent to every drive (mm), in the order of `config.drives`.
    fn sent(&self) -> Vec<f64> {
        self.drives.iter().map(|d| d.sent_mm).collect()
    }

    fn set_sent(&mut self, targets: &[f64]) {
        self.drives.iter_mut().zip(targets).for_each(|(d, &t)| d.sent_mm = t);
    }

    /// One RPDO per drive in `only` (all when `None`) with this controlword and, after it,
    /// the target in counts (profile position) or a velocity of 0 (the host's loop: a
    /// stop or a hold carries no motion).
    fn rpdo_frames(&self, controlword: u16, targets_mm: &[f64], only: Option<&[NodeId]>) -> Vec<Frame> {
        let cpm = self.config.mechanism.counts_per_mm();
        let host = self.host();
        // Targets are checked against the travel (at most 50 mm, `config::within`) before
        // they are sent: in counts far inside i64.
        #[allow(clippy::cast_possible_truncation, reason = "rounded, and within the travel: far inside i64")]
        let values: Vec<i64> = targets_mm.iter().map(|t| if host { 0 } else { (t * cpm).round() as i64 }).collect();
        self.frames(controlword, &values, only)
    }

    /// One RPDO per drive in `only` with this controlword and second value. The one
    /// choke point for RPDOs: a controlword that powers a drive never goes to a drive
    /// morphd quick-stopped, nor to any while an E-stop stands (`power_allowed`).
    fn frames(&self, controlword: u16, values: &[i64], only: Option<&[NodeId]>) -> Vec<Frame> {
        let powers = crate::cia402::Command::powers(controlword);
        let allowed = self.power_allowed();
        self.rpdos
            .iter()
            .zip(values)
            .zip(&self.config.drives)
            .enumerate()
            .filter(|(_, (_, d))| only.is_none_or(|o| o.contains(&d.node_id)))
            .filter(|(i, _)| !powers || (allowed && !self.handshake.excluded(*i)))
            .map(|(_, ((p, &v), _))| {
                p.frame(&[Value::Unsigned(controlword.into()), Value::Signed(v)])
                    .expect("the setpoint mapping was checked at start")
            })
            .collect()
    }
}

#[cfg(test)]
mod tests;
