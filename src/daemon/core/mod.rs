//! The supervisor's sans-I/O core: the mode machine, the admission of requests, the
//! fault policy, the LVDT trim, set-point framing (one RPDO per drive, then one SYNC), and
//! the status as its output. Inputs: `handle_event`, `handle_request`, `handle_job_done`,
//! `handle_timeout` (each with `now`); outputs: `poll_action`, `poll_timeout`, `status`.
//! It never awaits, never reads the clock and never touches the bus: the shell in
//! `daemon::supervisor` executes its actions.

pub mod budget;
mod emcy;
mod foreign;
pub mod handshake;
pub use crate::drive_plan::host_loop;
mod link;
pub mod policy;
mod reference;
mod setpoint;
pub mod trim;
pub mod watch;

use std::collections::{BTreeSet, VecDeque};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::events::{Event, Kind, Severity};
use super::feedback::{Feedback, FeedbackDecoder};
use super::flight_cases::FlightCaseTable;
use super::request::{Refusal, Request};
use super::status::{BusStatus, Counters, Counts, DriveStatus, LOG_LINES, Mode, Status};
use crate::canopen::heartbeat::HeartbeatEvent;
use crate::canopen::master::MasterEvent;
use crate::canopen::nmt::NmtState;
use crate::canopen::pdo::PdoConfig;
use crate::canopen::sync::sync_frame;
use crate::canopen::{Frame, NodeId};
use crate::cia402::{State, controlword as cw, statusword as sw};
use crate::config::{Config, Feedback as FeedbackSource, Strategy};
use crate::od::Value;
use handshake::Handshake;
use watch::{FeedbackWatch, Lateness};

/// The period of the LVDT trim.
pub const TICK: Duration = Duration::from_millis(50);

/// A long procedure the shell runs on the drives (SDO sequences); its end comes back
/// through `handle_job_done`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Job {
    /// Homing (method 35) on these drives.
    Homing(Vec<NodeId>),
    /// Commission `recommission` again (they rebooted), then bring up `enable`.
    Reset { recommission: Vec<NodeId>, enable: Vec<NodeId> },
    /// Commission these again and leave them disabled (after a bus outage): the
    /// operator's reset enables them.
    Recommission(Vec<NodeId>),
    /// Make each drive's position these counts (its LVDT's reading): home position
    /// 0x2081, then homing method 35; no motion.
    Rereference(Vec<(NodeId, i32)>),
}

impl Job {
    fn name(&self) -> &'static str {
        self.names().1
    }

    /// Its name in the status (`Status::job`).
    fn code(&self) -> &'static str {
        self.names().0
    }

    /// (its code in the status, its name in a sentence), in one table.
    fn names(&self) -> (&'static str, &'static str) {
        match self {
            Job::Homing(_) => ("homing", "homing"),
            Job::Reset { .. } => ("reset", "a reset"),
            Job::Recommission(_) => ("recommissioning", "re-commissioning"),
            Job::Rereference(_) => ("rereferencing", "re-referencing"),
        }
    }
}

/// How a job ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum JobFailure {
    /// Re-commissioning failed: the drives stay marked for it.
    Commissioning(String),
    /// A procedure (enable, homing) or the bus failed.
    Procedure(String),
}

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
    drives: Vec<DriveStatus>,
    /// The operator's setpoints (dY_opt), while they stand.
    desired: Option<Vec<f64>>,
    trim: Vec<f64>,
    /// What was last sent to the drives.
    sent: Vec<f64>,
    /// The set-point handshake of every drive (profile position).
    handshake: Handshake,
    /// Targets accepted while a handshake was in flight: raised once every drive is idle
    /// (the latest wins; one it replaces is reported as superseded).
    pending: Option<Vec<f64>>,
    needs_commission: BTreeSet<NodeId>,
    /// Drives that rebooted since their last homing: their incremental encoder counts
    /// from wherever they stood at power-on, so no setpoint may move them before homing.
    unreferenced: BTreeSet<NodeId>,
    /// Per drive: re-referenced from its LVDT, the position it was given (mm); its next
    /// feedback must agree with its LVDT (`reference::verify`).
    verify_reference: Vec<Option<f64>>,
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
    recording: Option<Counts>,
    actions: VecDeque<Action>,
    t0: Instant,
    next_tick: Instant,
    /// The watch on every drive's feedback TPDO (both strategies).
    watch: FeedbackWatch,
    /// Per drive: seen in NMT operational / operation enabled since supervision (re)started;
    /// leaving it without morphd asking is then a fault.
    armed_nmt: Vec<bool>,
    armed_402: Vec<bool>,
    shutting_down: bool,
    /// The time of the input being handled.
    now: Instant,
    /// Drives sent a quick stop and not yet seen stopping, with when it was sent and
    /// how many times the SDO fallback went out.
    stopping: Vec<Option<(Instant, u8)>>,
}

/// SDO quick stops a drive not seen stopping gets before morphd says it gave up.
const SDO_STOP_ATTEMPTS: u8 = 5;

/// Whether a drive in `state` has taken a quick stop: stopping (quick stop active) or
/// out of the states a single controlword turns into torque (switched on, operation
/// enabled). A drive seen switched on after a stop has not taken it yet: a procedure's
/// "switch on" may still be ahead of the stop on the bus.
fn stop_confirmed_by(state: State) -> bool {
    !matches!(state, State::SwitchedOn | State::OperationEnabled)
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
        let drives = config
            .drives
            .iter()
            .map(|d| DriveStatus {
                node: d.node_id,
                name: d.name.clone(),
                nmt: None,
                state: None,
                statusword: None,
                setpoint_mm: None,
                target_mm: None,
                position_mm: None,
                lvdt_mm: None,
                trim_mm: 0.0,
                trim_at_limit: false,
                target_reached: false,
                fault: None,
                stop_unconfirmed: false,
                feedback_samples: 0,
                feedback_age_s: None,
            })
            .collect();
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
            trim: vec![0.0; n],
            sent: vec![0.0; n],
            handshake: Handshake::new(n),
            pending: None,
            needs_commission: BTreeSet::new(),
            unreferenced: BTreeSet::new(),
            verify_reference: vec![None; n],
            budget: budget::Budget::new(&config),
            job: None,
            log: VecDeque::new(),
            events: VecDeque::new(),
            estop_cause: None,
            emcy_seen: emcy::Tallies::new(),
            recording: None,
            actions: VecDeque::new(),
            t0: now,
            next_tick: now + TICK,
            watch: FeedbackWatch::new(n, config.network.sync_period, now),
            armed_nmt: vec![false; n],
            armed_402: vec![false; n],
            shutting_down: false,
            now,
            stopping: vec![None; n],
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
                .map(|(i, d)| DriveStatus {
                    feedback_age_s: (d.feedback_samples > 0)
                        .then(|| self.now.saturating_duration_since(self.watch.last_seen(i)).as_secs_f64()),
                    ..d.clone()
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

    /// One RPDO per drive in `only` (all when `None`) with this controlword and, after it,
    /// the target in counts (profile position) or a velocity of 0 (the host's loop: a
    /// stop or a hold carries no motion).
    fn rpdo_frames(&self, controlword: u16, targets_mm: &[f64], only: Option<&[NodeId]>) -> Vec<Frame> {
        let cpm = self.config.mechanism.counts_per_mm();
        let host = self.host();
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

    /// Whether the host's loop drives the motion now (a setpoint stands, no E-stop, no
    /// homing, no job).
    fn host_loop_active(&self) -> bool {
        self.host()
            && self.desired.is_some()
            && self.job.is_none()
            && matches!(self.mode, Mode::Manual | Mode::FlightCase)
    }

    /// Strategy `host_cascade`: drive `i`'s new feedback closes its position loop.
    fn host_step(&mut self, i: usize) {
        if !self.host_loop_active() {
            return;
        }
        let d = &self.drives[i];
        let measured = match self.config.control.feedback {
            FeedbackSource::Lvdt => d.lvdt_mm,
            FeedbackSource::Encoder => d.position_mm,
        };
        let (Some(measured), Some(State::OperationEnabled)) = (measured, d.state) else { return };
        let c = &self.config;
        let rpm = host_loop::velocity_rpm(
            c.control.position_kp_per_s,
            self.sent[i],
            measured,
            c.mechanism.travel_mm_per_rev,
            f64::from(c.motor.max_speed_rpm),
        );
        let node = d.node;
        let mut values = vec![0; self.drives.len()];
        values[i] = rpm;
        let frames = self.frames(cw::ENABLE_OPERATION_CMD, &values, Some(&[node]));
        self.actions.push_back(Action::Send(frames));
    }

    /// How long a drive's feedback may be missing before it is a fault. `host_cascade`:
    /// `control.host_feedback_timeout_ms` (the host closes the loop and holds the drive
    /// at once). `drive_position`: the drives close their own loops, so the budget is
    /// theirs: the master heartbeat consumer time they were given (0x1016: period x loss
    /// factor), after which they stop by themselves; without a master heartbeat, the
    /// drives' own heartbeat loss time.
    pub fn feedback_budget(&self) -> Duration {
        let n = &self.config.network;
        if self.host() {
            self.config.control.host_feedback_timeout
        } else {
            n.master_heartbeat.unwrap_or(n.heartbeat_period) * n.heartbeat_loss_factor
        }
    }

    /// The feedback watch, once per SYNC period (both strategies): a drive whose feedback
    /// is late is held at once (the host's loop) or shown stale (its values carry their
    /// age), and a fault with the configured reaction once it is late by the budget.
    fn watch_feedback(&mut self, now: Instant) {
        let budget = self.feedback_budget();
        let found = self.watch.check(now, budget);
        if found.is_empty() || !self.supervising() {
            return;
        }
        let hold = self.host_loop_active();
        let (mut held, mut stale) = (Vec::new(), Vec::new());
        for lateness in found {
            match lateness {
                Lateness::Overdue { index, behind } => {
                    let node = self.drives[index].node;
                    let key = if self.host() {
                        "control.host_feedback_timeout_ms"
                    } else {
                        "the drives' master heartbeat consumer time"
                    };
                    let text = format!(
                        "feedback lost: no feedback TPDO for {} ms (budget {} ms, {key})",
                        behind.as_millis(),
                        budget.as_millis()
                    );
                    self.fault(node, text);
                }
                Lateness::Late { index, behind } if hold => {
                    // Hold: velocity 0 until the feedback comes back.
                    let node = self.drives[index].node;
                    let frames = self.frames(cw::ENABLE_OPERATION_CMD, &vec![0; self.drives.len()], Some(&[node]));
                    self.actions.push_back(Action::Send(frames));
                    held.push((node, behind));
                }
                Lateness::Late { index, behind } => stale.push((self.drives[index].node, behind)),
            }
        }
        // One line per stall, naming every drive it concerns.
        for (list, what) in [(held, "holding"), (stale, "values stale")] {
            if list.is_empty() {
                continue;
            }
            let nodes: Vec<NodeId> = list.iter().map(|(n, _)| *n).collect();
            let ms = list.iter().map(|(_, b)| b.as_millis()).max().unwrap_or(0);
            let names: Vec<String> = nodes.iter().map(ToString::to_string).collect();
            self.note(
                Event::info(
                    Kind::Drive,
                    format!("node(s) {}: feedback TPDO late (up to {ms} ms): {what}", names.join(",")),
                )
                .nodes(&nodes),
            );
        }
    }

    fn quick_stop(&mut self, nodes: &[NodeId], why: &str) {
        self.quick_stop_noted(nodes, why, Event::warn(Kind::Stop, String::new()));
    }

    /// A quick stop, said by `template` (its kind and source) with the nodes and why.
    fn quick_stop_noted(&mut self, nodes: &[NodeId], why: &str, template: Event) {
        if !self.bus.up {
            // Nothing can be sent: the stop goes out when the bus is back (`link_event`).
            self.forget_set_points(nodes);
            for &node in nodes {
                if let Some(i) = self.index_of(node) {
                    self.stopping[i] = None;
                    self.drives[i].stop_unconfirmed = true;
                }
            }
            let list: Vec<String> = nodes.iter().map(ToString::to_string).collect();
            let text = format!(
                "quick stop on node(s) {} NOT sent ({why}): bus {} is down; it goes out when the bus is back",
                list.join(","),
                self.bus.name
            );
            return self.note(Event { severity: Severity::Error, message: text, ..template }.nodes(nodes));
        }
        let mut frames =
            self.rpdo_frames(cw::QUICK_STOP_CMD | cw::SWITCH_ON | cw::ENABLE_OPERATION, &self.sent, Some(nodes));
        frames.push(sync_frame());
        self.actions.push_back(Action::Send(frames));
        self.forget_set_points(nodes);
        let list: Vec<String> = nodes.iter().map(ToString::to_string).collect();
        let text = format!("quick stop on node(s) {}: {why}", list.join(","));
        self.note(Event { message: text, ..template }.nodes(nodes));
        // A drive outside NMT operational ignores its RPDOs: the controlword goes by SDO
        // too, at once; any other not seen stopping within a SYNC period gets it too.
        let now = self.now;
        let mut by_sdo = Vec::new();
        for &node in nodes {
            let Some(i) = self.index_of(node) else { continue };
            // A running job (a reset enabling the drives) may have powered it since its
            // last feedback, and a drive outside NMT operational sends none: only a stop
            // confirmed after this one counts then.
            let operational = self.drives[i].nmt == Some(NmtState::Operational);
            let stopped = self.job.is_none() && operational && self.drives[i].state.is_some_and(stop_confirmed_by);
            if self.drives[i].nmt == Some(NmtState::Stopped) {
                // A stopped node serves no SDO (and ignores RPDOs): pre-operational first.
                self.actions.push_back(Action::Nmt(crate::canopen::nmt::NmtCommand::PreOperational, node));
            }
            if !operational {
                by_sdo.push(node);
            }
            self.stopping[i] = (!stopped).then_some((now, u8::from(!operational)));
            self.drives[i].stop_unconfirmed = !stopped;
        }
        if !by_sdo.is_empty() {
            self.actions.push_back(Action::QuickStopBySdo(by_sdo));
        }
    }

    /// Once per input: a drive sent a quick stop and not seen stopping within one SYNC
    /// period gets the controlword by SDO too.
    fn confirm_stops(&mut self, now: Instant) {
        let period = self.config.network.sync_period;
        let mut by_sdo = Vec::new();
        for i in 0..self.drives.len() {
            if let Some((sent, 0)) = self.stopping[i]
                && now >= sent + period
            {
                self.stopping[i] = Some((sent, 1));
                by_sdo.push(self.drives[i].node);
            }
        }
        if !by_sdo.is_empty() {
            let list: Vec<String> = by_sdo.iter().map(ToString::to_string).collect();
            let text = format!("node(s) {} not seen stopping: quick stop by SDO", list.join(","));
            self.note(Event::warn(Kind::Stop, text).nodes(&by_sdo));
            self.actions.push_back(Action::QuickStopBySdo(by_sdo));
        }
    }

    /// The SDO quick stop of `node`: its statusword read after it, or why it failed.
    pub fn handle_sdo_stop(&mut self, node: NodeId, result: Result<u16, String>) {
        let Some(i) = self.index_of(node) else { return };
        match result {
            Ok(word) if stop_confirmed_by(State::from_statusword(word)) => {
                self.stopping[i] = None;
                self.drives[i].stop_unconfirmed = false;
                self.note(
                    Event::info(Kind::Stop, format!("node {node}: stop confirmed over SDO (statusword 0x{word:04X})"))
                        .node(node),
                );
            }
            Ok(word) => {
                let text = format!("node {node} did not confirm the quick stop: statusword 0x{word:04X}");
                self.note(Event::warn(Kind::Stop, text).node(node));
                self.retry_sdo_stop(i);
            }
            Err(e) => {
                self.note(
                    Event::warn(Kind::Stop, format!("node {node} did not confirm the quick stop: {e}")).node(node),
                );
                self.retry_sdo_stop(i);
            }
        }
    }

    /// A drive still not seen stopping after an SDO quick stop gets it again, after an
    /// NMT pre-operational (a node that another master put in NMT stopped, unseen by its
    /// heartbeat yet, serves no SDO), up to `SDO_STOP_ATTEMPTS` times; then it is said.
    fn retry_sdo_stop(&mut self, i: usize) {
        let node = self.drives[i].node;
        let Some((sent, attempts)) = self.stopping[i] else { return };
        if attempts >= SDO_STOP_ATTEMPTS {
            let text = format!(
                "node {node}: quick stop NOT confirmed after {attempts} SDO attempts: check the drive (its own watch of the master's heartbeat is the last stop)"
            );
            return self.note(Event::error(Kind::Stop, text).node(node));
        }
        self.stopping[i] = Some((sent, attempts + 1));
        self.actions.push_back(Action::Nmt(crate::canopen::nmt::NmtCommand::PreOperational, node));
        self.actions.push_back(Action::QuickStopBySdo(vec![node]));
    }

    /// A reset failed: the E-stop stands again, so the drives it did enable are stopped
    /// again; each is confirmed by a feedback after this stop (one enabled just before
    /// may not have been seen powered yet).
    fn reset_failed(&mut self) {
        let all = self.all_nodes();
        self.quick_stop(&all, "the reset failed: the E-stop stands");
        if self.bus.up {
            let now = self.now;
            for i in 0..self.drives.len() {
                self.stopping[i] = Some(self.stopping[i].unwrap_or((now, 0)));
                self.drives[i].stop_unconfirmed = true;
            }
        }
    }

    /// E-stop: a quick stop on every drive, and a running job stops at once. Already in
    /// E-stop (a second drive's fault, say), the stop goes out again, said at INFO: the
    /// journal's warnings hold one line per E-stop.
    fn estop(&mut self, why: &str) {
        let kind = if self.mode == Mode::Estop { Event::info(Kind::Stop, "") } else { Event::warn(Kind::Estop, "") };
        self.estop_noted(why, kind);
    }

    /// The operator's E-stop, and who sent it: always an E-stop event.
    fn estop_from(&mut self, why: &str, source: Option<&str>) {
        let mut template = Event::warn(Kind::Estop, "");
        template.source = source.map(str::to_string);
        self.estop_noted(why, template);
    }

    fn estop_noted(&mut self, why: &str, template: Event) {
        if self.mode != Mode::Estop || self.estop_cause.is_none() {
            self.estop_cause = Some(why.to_string());
        }
        let all = self.all_nodes();
        let template = template.mode(Mode::Estop);
        self.quick_stop_noted(&all, why, template);
        self.mode = Mode::Estop;
        if let Some(job) = self.job.take() {
            if let Job::Reset { recommission, .. } | Job::Recommission(recommission) = &job {
                self.needs_commission.extend(recommission.iter().copied());
            }
            self.actions.push_back(Action::Cancel);
            self.note(Event::warn(Kind::Job, format!("{} stopped by the E-stop", job.name())).mode(Mode::Estop));
        }
    }

    fn fault(&mut self, node: NodeId, text: String) {
        self.fault_coded(node, text, None);
    }

    /// A fault with an EMCY error code (the log's and the recording's `code`).
    fn fault_coded(&mut self, node: NodeId, text: String, code: Option<u32>) {
        let Some(i) = self.index_of(node) else { return };
        // The first fault is the cause; later ones (the CiA 402 fault bit that follows an
        // EMCY, say) are logged but do not replace it.
        let first = self.drives[i].fault.is_none();
        if first {
            self.drives[i].fault = Some(text.clone());
        }
        let severity = if first { Severity::Error } else { Severity::Warn };
        self.note(Event::new(severity, Kind::Fault, format!("node {node}: {text}")).node(node).code_opt(code));
        if !first {
            return;
        }
        let r = policy::reaction(self.config.supervision.fault_reaction, node, &self.all_nodes());
        if r.estop {
            self.estop(&text);
        } else if !r.stop.is_empty() {
            self.quick_stop(&r.stop, &text);
        }
    }

    pub fn handle_event(&mut self, ev: MasterEvent, now: Instant) {
        self.now = now;
        match ev {
            MasterEvent::Pdo { frame, .. } => self.feedback(&frame, now),
            MasterEvent::Heartbeat(HeartbeatEvent::State { node, state }) => {
                let Some(i) = self.index_of(node) else { return };
                self.drives[i].nmt = Some(state);
                if state == NmtState::Operational {
                    self.armed_nmt[i] = true;
                } else if std::mem::take(&mut self.armed_nmt[i]) && self.supervising() {
                    // Stopped or sent to pre-operational by someone else (another NMT
                    // master): it ignores its RPDOs now, and the skin would twist.
                    self.fault(node, format!("left NMT operational without morphd asking (now {state})"));
                }
            }
            MasterEvent::Heartbeat(HeartbeatEvent::Lost { node, silent }) => {
                self.counters.heartbeat_losses += 1;
                if let Some(i) = self.index_of(node) {
                    self.drives[i].nmt = None;
                }
                self.fault(node, format!("heartbeat lost (silent for {} ms)", silent.as_millis()));
            }
            MasterEvent::Heartbeat(HeartbeatEvent::NeverHeard { node, waited }) => {
                self.fault(node, format!("no heartbeat within {} ms of the start", waited.as_millis()));
            }
            MasterEvent::Heartbeat(HeartbeatEvent::BootUp(node)) => {
                let Some(i) = self.index_of(node) else {
                    // Another device on the bus: none of ours to commission.
                    return self.note(
                        Event::warn(Kind::Drive, format!("node {node} (not a configured drive) booted")).node(node),
                    );
                };
                self.needs_commission.insert(node);
                self.unreferenced.insert(node);
                self.drives[i].nmt = Some(NmtState::PreOperational);
                self.fault(
                    node,
                    "the drive rebooted: it is commissioned again at the next reset, and must be homed before it moves"
                        .into(),
                );
            }
            MasterEvent::Heartbeat(HeartbeatEvent::Recovered(node)) => {
                self.note(Event::info(Kind::Drive, format!("node {node}: heartbeat back")).node(node))
            }
            MasterEvent::Heartbeat(HeartbeatEvent::Malformed { node, data }) => {
                let bytes: Vec<String> = data.iter().map(|b| format!("{b:02X}")).collect();
                let text = format!("node {node}: malformed heartbeat [{}]", bytes.join(" "));
                self.note(Event::warn(Kind::Drive, text).node(node))
            }
            MasterEvent::Emcy(e) => {
                self.counters.emcy += 1;
                self.emcy(e, now)
            }
            MasterEvent::BadEmcy(e) => {
                let node = e.node;
                self.note(Event::warn(Kind::Drive, e.to_string()).node(node))
            }
            MasterEvent::Link(ev) => self.link_event(ev, now),
            MasterEvent::Sdo { .. } | MasterEvent::Other(_) => {}
        }
    }

    /// A drive's TPDO1 is not the mapping morphd wrote: it rebooted unseen (its boot-up
    /// lost) or someone reconfigured it. Like a reboot: a fault, commissioned again at the
    /// next reset, and its position zero is not trusted. Said once, not per frame.
    fn foreign_mapping(&mut self, frame: &Frame, error: String) {
        let node = crate::canopen::cob::classify(frame.id());
        let crate::canopen::cob::CobKind::Tpdo(_, node) = node else {
            return self.note(Event::warn(Kind::Drive, error));
        };
        if self.index_of(node).is_none() || self.needs_commission.contains(&node) {
            return;
        }
        self.needs_commission.insert(node);
        self.unreferenced.insert(node);
        self.fault(
            node,
            format!(
                "{error}: not the mapping morphd wrote (a reboot whose boot-up was lost, or another master): it is commissioned again at the next reset, and must be re-referenced or homed before it moves"
            ),
        );
    }

    fn feedback(&mut self, frame: &Frame, now: Instant) {
        let Some(decoded) = self.decoder.decode(frame) else { return };
        let f = match decoded {
            Ok(f) => f,
            Err(e) => return self.foreign_mapping(frame, e),
        };
        self.actions.push_back(Action::RecordFeedback { t_s: self.t_s(now), feedback: f });
        let Some(i) = self.index_of(f.node) else { return };
        self.handshake_step(i, f.statusword, now);
        let d = &mut self.drives[i];
        let was = d.statusword.is_some_and(|w| w & sw::FAULT != 0);
        d.statusword = Some(f.statusword);
        d.state = Some(State::from_statusword(f.statusword));
        d.position_mm = Some(f.position_mm);
        d.lvdt_mm = Some(f.lvdt_mm);
        d.target_reached = f.statusword & sw::TARGET_REACHED != 0;
        d.feedback_samples += 1;
        self.watch.seen(i, now);
        self.verify_reference(i);
        let state = State::from_statusword(f.statusword);
        if self.stopping[i].is_some() && stop_confirmed_by(state) {
            self.stopping[i] = None;
            self.drives[i].stop_unconfirmed = false;
        }
        if !was && f.statusword & sw::FAULT != 0 {
            self.fault(f.node, format!("CiA 402 fault (statusword 0x{:04X})", f.statusword));
        } else if state == State::OperationEnabled {
            self.armed_402[i] = true;
        } else if f.statusword & sw::FAULT == 0 && std::mem::take(&mut self.armed_402[i]) && self.supervising() {
            self.fault(
                f.node,
                format!("left operation enabled without a fault (now {state}, statusword 0x{:04X})", f.statusword),
            );
        }
        self.check_foreign(i);
        self.host_step(i);
    }

    /// A request, at `now`. E-stop is taken in every mode and stops a running job.
    pub fn handle_request(&mut self, r: Request, now: Instant) -> Result<Admitted, Refusal> {
        self.handle_request_from(r, None, now)
    }

    /// A request and who sent it (for the event log); a refusal is an event too.
    pub fn handle_request_from(
        &mut self,
        r: Request,
        source: Option<String>,
        now: Instant,
    ) -> Result<Admitted, Refusal> {
        let moves = matches!(r, Request::Setpoint(_) | Request::FlightCase(_));
        let what = r.describe();
        let result = self.take_request(r, source.as_deref(), now);
        if moves {
            match result {
                Ok(_) => self.counters.setpoints_accepted += 1,
                Err(_) => self.counters.setpoints_refused += 1,
            }
        }
        if let Err(e) = &result {
            let severity = if matches!(e, Refusal::EstopNotSent { .. }) { Severity::Error } else { Severity::Info };
            let mut ev = Event::new(severity, Kind::Refusal, format!("{what} refused: {e}")).mode(self.mode);
            if let Some(s) = &source {
                ev = ev.source(s.clone());
            }
            self.note(ev);
        }
        result
    }

    fn take_request(&mut self, r: Request, source: Option<&str>, now: Instant) -> Result<Admitted, Refusal> {
        self.now = now;
        let mode = self.mode;
        if r == Request::Estop {
            let why = match source {
                Some(s) => format!("E-stop by the operator ({s})"),
                None => "E-stop by the operator".to_string(),
            };
            self.estop_from(&why, source);
            if !self.bus.up {
                return Err(Refusal::EstopNotSent {
                    bus: self.bus.name.clone(),
                    reason: self.bus.down_reason.clone().unwrap_or_default(),
                });
            }
            return Ok(Admitted::Done);
        }
        if let Some(refusal) = self.bus_refusal() {
            return Err(refusal);
        }
        if let Some(job) = &self.job {
            return Err(Refusal::Busy { running: job.name() });
        }
        match r {
            Request::Estop => unreachable!("taken above"),
            Request::Reset => {
                let recommission: Vec<NodeId> = std::mem::take(&mut self.needs_commission).into_iter().collect();
                self.start(Job::Reset { recommission, enable: self.all_nodes() });
                Ok(Admitted::Started)
            }
            _ if mode == Mode::Estop => Err(Refusal::InEstop),
            Request::Setpoint(dy) if mode == Mode::Manual => {
                self.apply_setpoints(dy.clone(), now)?;
                self.note(Event::info(Kind::Setpoint, format!("set-point {dy:?} mm")).setpoint(&dy, None).mode(mode));
                Ok(Admitted::Done)
            }
            Request::Setpoint(_) => Err(Refusal::WrongMode { what: "setpoints", needed: Mode::Manual, actual: mode }),
            Request::FlightCase(id) if mode == Mode::FlightCase => {
                let case = self
                    .table
                    .get(id)
                    .cloned()
                    .ok_or_else(|| Refusal::UnknownFlightCase { id, table: self.table.source.clone() })?;
                self.apply_setpoints(case.dy_mm.clone(), now)?;
                self.flight_case = Some(id);
                let text = format!(
                    "flight case {id}: Ma {}, alpha {} deg, delta {} deg -> {:?} mm",
                    case.mach, case.alpha_deg, case.delta_deg, case.dy_mm
                );
                self.note(Event::info(Kind::Setpoint, text).setpoint(&case.dy_mm, Some(id)).mode(mode));
                Ok(Admitted::Done)
            }
            Request::FlightCase(_) => {
                Err(Refusal::WrongMode { what: "flight cases", needed: Mode::FlightCase, actual: mode })
            }
            Request::Rereference => self.rereference().map(|()| Admitted::Started),
            Request::Mode(Mode::Estop) => Err(Refusal::EstopIsNotAMode),
            Request::Mode(Mode::Homing) => {
                self.mode = Mode::Homing;
                // A set-point still waiting for the handshake is of the old zero: sent
                // after the homing it would move the drives to it in the new frame.
                if let Some(targets) = self.pending.take() {
                    let text = format!("set-point {targets:?} mm dropped by the homing before the drives took it");
                    self.note(Event::warn(Kind::Setpoint, text).setpoint(&targets, None));
                }
                self.start(Job::Homing(self.all_nodes()));
                Ok(Admitted::Started)
            }
            Request::Mode(m) => {
                self.mode = m;
                self.flight_case = None;
                self.note(Event::info(Kind::Mode, format!("mode {m}")).mode(m));
                Ok(Admitted::Done)
            }
        }
    }

    fn start(&mut self, job: Job) {
        // The job changes the drives' states itself: watched again once they are back.
        self.armed_nmt.iter_mut().for_each(|a| *a = false);
        self.armed_402.iter_mut().for_each(|a| *a = false);
        self.job = Some(job.clone());
        self.actions.push_back(Action::Start(job));
    }

    /// The running job ended (a cancelled job never reports). Returns the reply to the
    /// request that started it.
    pub fn handle_job_done(&mut self, result: Result<(), JobFailure>, now: Instant) -> Result<(), Refusal> {
        let Some(job) = self.job.take() else {
            return Err(Refusal::Cancelled { what: "the procedure" });
        };
        self.watch.restart(now);
        match (job, result) {
            (Job::Homing(_), result) => {
                self.mode = Mode::Manual;
                if let Err(JobFailure::Procedure(e) | JobFailure::Commissioning(e)) = result {
                    return Err(Refusal::Failed(e));
                }
                self.sent = vec![0.0; self.config.drives.len()];
                self.desired = None;
                self.unreferenced.clear();
                // The homing's own controlwords (bit 4 is its start) went by SDO.
                self.handshake.reset();
                // What is shown must be what stands: no operator setpoint, each drive
                // holding its (new) zero.
                for d in self.drives.iter_mut() {
                    d.setpoint_mm = None;
                    d.target_mm = Some(0.0);
                    d.trim_mm = 0.0;
                    d.trim_at_limit = false;
                }
                self.trim = vec![0.0; self.config.drives.len()];
                self.note(
                    Event::info(Kind::Job, "homing done: every actuator's present position is its zero (method 35)")
                        .mode(Mode::Manual),
                );
                Ok(())
            }
            (Job::Reset { recommission, .. }, Err(JobFailure::Commissioning(report))) => {
                self.needs_commission.extend(recommission);
                self.reset_failed();
                Err(Refusal::Failed(format!("re-commissioning failed:\n{report}")))
            }
            (Job::Reset { recommission, .. }, Err(JobFailure::Procedure(e))) => {
                // Which of its drives were commissioned before it failed is not known here:
                // the next reset commissions them all again (the writes are idempotent).
                self.needs_commission.extend(recommission);
                self.reset_failed();
                Err(Refusal::Failed(e))
            }
            (Job::Recommission(nodes), Err(JobFailure::Commissioning(e) | JobFailure::Procedure(e))) => {
                self.needs_commission.extend(nodes.iter().copied());
                let text = format!("re-commissioning after the bus outage failed; a reset tries again:\n{e}");
                self.note(Event::error(Kind::Job, text).nodes(&nodes));
                Err(Refusal::Failed(e))
            }
            (Job::Rereference(_), Err(JobFailure::Commissioning(e) | JobFailure::Procedure(e))) => {
                Err(Refusal::Failed(format!("re-referencing failed: {e}")))
            }
            (Job::Rereference(done), Ok(())) => {
                self.handshake.reset();
                self.rereferenced(&done);
                Ok(())
            }
            (Job::Recommission(nodes), Ok(())) => {
                let list: Vec<String> = nodes.iter().map(ToString::to_string).collect();
                let text = format!(
                    "re-commissioned node(s) {} after the bus outage; they stay disabled until POST /api/reset",
                    list.join(",")
                );
                self.note(Event::info(Kind::Job, text).nodes(&nodes));
                Ok(())
            }
            (Job::Reset { recommission, .. }, Ok(())) => {
                if !recommission.is_empty() {
                    let list: Vec<String> = recommission.iter().map(ToString::to_string).collect();
                    let text = format!("re-commissioned node(s) {} after their reboot", list.join(","));
                    self.note(Event::info(Kind::Job, text).nodes(&recommission));
                }
                self.desired = None;
                self.rejoin_set_points();
                // The reset enabled every drive: no stop is pending any more.
                for i in 0..self.drives.len() {
                    self.stopping[i] = None;
                    self.drives[i].stop_unconfirmed = false;
                }
                self.trim = vec![0.0; self.config.drives.len()];
                self.mode = Mode::Manual;
                self.flight_case = None;
                for d in self.drives.iter_mut() {
                    d.fault = None;
                    d.trim_mm = 0.0;
                    d.trim_at_limit = false;
                    d.setpoint_mm = None;
                    d.target_mm = None;
                }
                self.watch.restart(now);
                self.estop_cause = None;
                // Told what is left of an EMCY storm; a new one after the reset is a fault again.
                self.tell_emcy_repeats(now + emcy::REPEAT_EVERY);
                self.emcy_seen.clear();
                self.note(Event::info(Kind::Job, "reset: drives enabled again, mode manual").mode(Mode::Manual));
                Ok(())
            }
        }
    }

    /// The timers: stops to confirm, the feedback watch and the set-point acknowledge
    /// (once per SYNC period), the LVDT trim (each tick).
    pub fn handle_timeout(&mut self, now: Instant) {
        self.now = now;
        self.confirm_stops(now);
        self.tell_emcy_repeats(now);
        self.watch_feedback(now);
        self.handshake_overdue(now);
        if now < self.next_tick {
            return;
        }
        while self.next_tick <= now {
            self.next_tick += TICK;
        }
        if !self.handshake.ready() || self.pending.is_some() {
            // The trim waits for the set-point in flight.
            return;
        }
        let per_s = self.config.supervision.lvdt_trim_per_s;
        // A host loop on the LVDT already closes on the skin: no trim on top of it.
        if self.host() && self.config.control.feedback == FeedbackSource::Lvdt {
            return;
        }
        let (Some(desired), true) = (self.desired.clone(), per_s > 0.0) else { return };
        if !matches!(self.mode, Mode::Manual | Mode::FlightCase) {
            return;
        }
        let max = self.config.supervision.lvdt_trim_max_mm;
        let mut targets = self.sent.clone();
        for i in 0..self.drives.len() {
            // "Target reached" counts once the drive has acknowledged the set-point last
            // raised (it is about that set-point, however many TPDOs were missed since).
            let about_this = self.handshake.acked(i) && !self.handshake.excluded(i);
            let (Some(lvdt), true) = (self.drives[i].lvdt_mm, self.drives[i].target_reached && about_this) else {
                continue;
            };
            let (t, at_limit) = trim::step(self.trim[i], desired[i], lvdt, per_s, TICK.as_secs_f64(), max);
            self.trim[i] = t;
            let d = &self.config.drives[i];
            targets[i] = trim::target(desired[i], t, d.travel_min_mm, d.travel_max_mm);
            let newly_at_limit = at_limit && !self.drives[i].trim_at_limit;
            self.drives[i].trim_mm = t;
            self.drives[i].trim_at_limit = at_limit;
            if newly_at_limit {
                let node = self.drives[i].node;
                let text = format!("node {node}: LVDT trim at its limit {max} mm (supervision.lvdt_trim_max_mm)");
                self.note(Event::warn(Kind::Drive, text).node(node));
            }
        }
        let cpm = self.config.mechanism.counts_per_mm();
        if targets.iter().zip(&self.sent).any(|(a, b)| ((a - b) * cpm).abs() >= 1.0) {
            self.send_targets(targets, now);
        }
    }

    /// Shutdown, first half: a quick stop on every drive.
    pub fn begin_shutdown(&mut self) {
        self.shutting_down = true;
        let all = self.all_nodes();
        self.quick_stop_noted(&all, "shutdown", Event::info(Kind::Stop, ""));
    }

    /// Shutdown, second half (after the drives had time to stop): power stages off.
    pub fn finish_shutdown(&mut self) {
        if !self.bus.up {
            let text = format!("shutdown: bus {} is down: no stop or disable could be sent", self.bus.name);
            return self.note(Event::error(Kind::Service, text));
        }
        let mut frames = self.rpdo_frames(cw::DISABLE_VOLTAGE, &self.sent, None);
        frames.push(sync_frame());
        self.actions.push_back(Action::Send(frames));
        self.note(Event::info(Kind::Service, "shutdown: quick stop and disable sent"));
    }

    /// After the shutdown: whether the stop reached the drives, said without claiming
    /// what did not happen.
    pub fn shutdown_outcome(&self) -> Result<(), String> {
        if !self.bus.up {
            return Err(format!(
                "bus {} is down ({}): no quick stop or disable reached the drives; only their own watch of the master's heartbeat (0x1016) stops them",
                self.bus.name,
                self.bus.down_reason.clone().unwrap_or_default()
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
