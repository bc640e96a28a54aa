//! The whole rig in one deterministic process: the supervisor's core, the master's
//! protocol core, the simulated EPOS2s and a CAN bus between them, on a virtual clock.
//! The host (the master, the core and the shell around them) can stall; frames to the
//! host can be dropped; another master can put frames on the bus; the link can go down.
//! Nothing here reads the real clock, so a seed replays exactly.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use morphd::canopen::heartbeat::HeartbeatRule;
use morphd::canopen::master::{LinkEvent, Master, MasterEvent};
use morphd::canopen::nmt::NmtCommand;
use morphd::canopen::sdo::{SdoConfig, SdoError, SdoReply};
use morphd::canopen::{Frame, NodeId};
use morphd::config::Config;
use morphd::daemon::core::{Action, Admitted, Core, Job, JobFailure};
use morphd::daemon::failure::{ProcedureError, ProcedureErrors};
use morphd::daemon::feedback::FeedbackDecoder;
use morphd::daemon::flight_cases::FlightCaseTable;
use morphd::daemon::plan;
use morphd::daemon::request::{Refusal, Request};
use morphd::od::{ObjectDictionary, Value, objects};
use morphd::sim::node::SimNode;

use super::exec::{Op, Outcome, Task};

/// SplitMix64: small, seedable, the same everywhere.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    pub fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn f(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub fn below(&mut self, n: u64) -> u64 {
        self.next() % n.max(1)
    }
    pub fn chance(&mut self, p: f64) -> bool {
        self.f() < p
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum From {
    Host,
    Node(usize),
    Foreign,
}

/// A request's answer, as the world saw it.
#[derive(Debug, Clone)]
pub struct Answer {
    pub at: Instant,
    pub request: Request,
    pub result: Result<Admitted, Refusal>,
}

pub struct World {
    pub now: Instant,
    pub t0: Instant,
    pub config: Arc<Config>,
    od: Arc<ObjectDictionary>,
    pub core: Core,
    pub master: Master,
    pub sims: Vec<SimNode>,
    bus: VecDeque<(Instant, Frame, From)>,
    bus_free: Instant,
    host_rx: VecDeque<Frame>,
    pub stalled_until: Instant,
    pub link_down: bool,
    /// Probability that a frame to the host is lost (a full kernel receive queue).
    pub rx_drop: f64,
    pub rng: Rng,
    job: Vec<Task>,
    job_errors: Vec<ProcedureError>,
    job_running: bool,
    stops: Vec<Task>,
    pending: VecDeque<Request>,
    pub answers: Vec<Answer>,
    gate_open: bool,
    /// Every frame the host sent, with its time (for the invariants).
    pub sent_by_host: Vec<(Instant, Frame)>,
    /// The core hears the bus once supervision starts (as `supervisor::start` subscribes).
    supervising: bool,
    /// The job the tasks run, while they do.
    current: Option<Job>,
    pub table: Arc<FlightCaseTable>,
    /// The drives' set-point RPDOs (another master can forge them).
    pub rpdos: Vec<morphd::canopen::pdo::PdoConfig>,
    /// What the scenario did that may rightly fault a drive: (from, until, what).
    pub causes: Vec<(Instant, Instant, String)>,
    /// Per drive: the last time another master sent it a frame that can power it.
    pub foreign_power: Vec<Option<Instant>>,
    /// Per drive: the last time another master sent it anything.
    pub foreign_touch: Vec<Option<Instant>>,
}

impl World {
    /// Four drives commissioned, started and enabled; SYNC and supervision running.
    pub fn new(mut config: Config, seed: u64) -> World {
        // The world checks set-points exactly: the LVDT trim (which moves targets by
        // itself) is off.
        config.supervision.lvdt_trim_per_s = 0.0;
        let config = Arc::new(config);
        let od = Arc::new(morphd::od::epos2());
        let t0 = Instant::now();
        let sims = config.drives.iter().map(|d| SimNode::new(d.node_id, &config, Arc::clone(&od), t0)).collect();
        let sdo = SdoConfig {
            timeout: config.network.sdo_timeout,
            upload_retries: config.network.sdo_retries,
            ..SdoConfig::default()
        };
        let decoder = FeedbackDecoder::new(&config, plan::feedback_map(&od).unwrap());
        let rpdos: Vec<_> = config
            .drives
            .iter()
            .map(|d| plan::setpoint_pdo(&od, d.node_id, config.control.strategy).unwrap())
            .collect();
        let table = Arc::new(FlightCaseTable::for_config(&config).unwrap());
        let core = Core::new(Arc::clone(&config), decoder, rpdos.clone(), Arc::clone(&table), t0);
        let n = config.drives.len();
        let mut w = World {
            now: t0,
            t0,
            config,
            od,
            core,
            master: Master::new(sdo),
            sims,
            bus: VecDeque::new(),
            bus_free: t0,
            host_rx: VecDeque::new(),
            stalled_until: t0,
            link_down: false,
            rx_drop: 0.0,
            rng: Rng::new(seed),
            job: Vec::new(),
            job_errors: Vec::new(),
            job_running: false,
            stops: Vec::new(),
            pending: VecDeque::new(),
            answers: Vec::new(),
            gate_open: true,
            sent_by_host: Vec::new(),
            supervising: false,
            current: None,
            table,
            rpdos,
            causes: Vec::new(),
            foreign_power: vec![None; n],
            foreign_touch: vec![None; n],
        };
        // Bring-up, as `supervisor::start`: commission, heartbeats, NMT start, enable.
        let nodes: Vec<NodeId> = w.config.drives.iter().map(|d| d.node_id).collect();
        for (i, &n) in nodes.iter().enumerate() {
            let mut ops = w.commission_ops(i);
            ops.extend([Op::Nmt(NmtCommand::Start), Op::Enable]);
            w.job.push(Task::new(n, ops));
        }
        w.job_running = true;
        let rule = HeartbeatRule {
            period: w.config.network.heartbeat_period,
            loss_factor: w.config.network.heartbeat_loss_factor,
            boot_timeout: w.config.network.boot_timeout,
        };
        for &n in &nodes {
            w.master.watch_heartbeat(n, rule, t0);
        }
        if let Some(p) = w.config.network.master_heartbeat {
            w.master.start_heartbeat(w.config.network.master_node_id, p, t0);
        }
        let deadline = t0 + Duration::from_secs(5);
        while w.job_running && w.now < deadline {
            w.run_for(Duration::from_millis(1));
        }
        assert!(w.job_errors.is_empty() && !w.job_running, "bring-up failed: {:?}", w.job_errors);
        w.master.start_sync(w.config.network.sync_period, w.now);
        w.supervising = true;
        w.core.supervision_started(w.now);
        w.run_for(Duration::from_millis(50));
        w
    }

    /// The SDO writes of commissioning drive `i` (power stage off first), as the plan
    /// says; no read-back (the real commissioning's is tested elsewhere).
    fn commission_ops(&self, i: usize) -> Vec<Op> {
        let p = plan::plan(&self.config, &self.od, &self.config.drives[i]).unwrap();
        let bytes = |o, v: &Value| {
            let t = self.od.entry(o).unwrap_or_else(|| panic!("{o} not in the EDS")).data_type;
            v.to_bytes(t).unwrap()
        };
        let mut ops = vec![Op::Write(objects::CONTROLWORD, vec![0, 0])];
        for prm in &p.params {
            ops.push(Op::Write(prm.object, bytes(prm.object, &prm.value)));
        }
        for &(o, v) in &p.disabled {
            ops.push(Op::Write(o, v.to_le_bytes().to_vec()));
        }
        for pdo in &p.pdos {
            for (o, v, t) in pdo.writes().unwrap() {
                ops.push(Op::Write(o, v.to_bytes(t).unwrap()));
            }
        }
        ops
    }

    pub fn t_s(&self) -> f64 {
        self.now.duration_since(self.t0).as_secs_f64()
    }

    pub fn stalled(&self) -> bool {
        self.now < self.stalled_until
    }

    /// A request as the API would pass it; taken when the host next runs.
    pub fn request(&mut self, r: Request) {
        self.pending.push_back(r);
    }

    /// Puts a frame of another master for drive `node` on the bus; `powers`: it may power
    /// the drive.
    pub fn foreign(&mut self, f: Frame, node: usize, powers: bool) {
        if powers {
            self.foreign_power[node] = Some(self.now);
        }
        self.foreign_touch[node] = Some(self.now);
        self.transmit(f, From::Foreign);
    }

    /// Something that may rightly fault a drive, in force from now for `d`.
    pub fn cause(&mut self, d: Duration, what: String) {
        self.causes.push((self.now, self.now + d, what));
    }

    /// The end of the latest cause in force at `t`.
    pub fn cause_in_force(&self, t: Instant) -> Option<Instant> {
        self.causes.iter().filter(|(a, b, _)| *a <= t && t <= *b).map(|(_, b, _)| *b).max()
    }

    /// Whether a cause was in force at `t` or ended less than `aftermath` before.
    pub fn cause_within(&self, t: Instant, aftermath: Duration) -> bool {
        self.causes.iter().any(|(a, b, _)| *a <= t && t <= *b + aftermath)
    }

    pub fn foreign_power_since(&self, i: usize, t: Instant) -> bool {
        self.foreign_power[i].is_some_and(|f| f >= t)
    }

    pub fn foreign_touched_since(&self, i: usize, t: Instant) -> bool {
        self.foreign_touch[i].is_some_and(|f| f >= t)
    }

    pub fn job_running(&self) -> bool {
        self.job_running
    }

    pub fn reset_running(&self) -> bool {
        self.job_running && matches!(self.current, Some(Job::Reset { .. }))
    }

    pub fn link(&mut self, up: bool) {
        if up != self.link_down {
            return;
        }
        self.link_down = !up;
        let bus = "world".to_string();
        let ev = if up {
            LinkEvent::Up { bus, outage: Duration::ZERO }
        } else {
            // Every transfer in progress has failed, as the bus driver says.
            self.master.abandon_sdo();
            let err = || morphd::canopen::sdo::SdoError::Timeout {
                node: NodeId::new(1).unwrap(),
                object: objects::STATUSWORD,
                attempts: 0,
                timeout: Duration::ZERO,
            };
            for t in self.job.iter_mut().chain(self.stops.iter_mut()) {
                t.fail_pending(err());
            }
            LinkEvent::Down { bus, reason: "the world took it down".into() }
        };
        self.core.handle_event(MasterEvent::Link(ev), self.now);
        self.drain();
    }

    fn transmit(&mut self, f: Frame, from: From) {
        if self.link_down && from == From::Host {
            return;
        }
        let bits = morphd::canopen::frame::frame_bits(f.len());
        let start = self.bus_free.max(self.now);
        let end =
            start + Duration::from_nanos(u64::from(bits) * 1_000_000_000 / u64::from(self.config.bus.bitrate.max(1)));
        self.bus_free = end;
        if from == From::Host {
            self.sent_by_host.push((self.now, f));
        }
        self.bus.push_back((end, f, from));
    }

    fn deliver(&mut self) {
        while self.bus.front().is_some_and(|(t, _, _)| *t <= self.now) {
            let (_, f, from) = self.bus.pop_front().expect("checked");
            for (i, s) in self.sims.iter_mut().enumerate() {
                if from != From::Node(i) {
                    s.handle_frame(f, self.now);
                }
            }
            if from != From::Host && !self.link_down && !self.rng.chance(self.rx_drop) {
                self.host_rx.push_back(f);
            }
        }
    }

    fn sims_run(&mut self) {
        let now = self.now;
        let mut out = Vec::new();
        for (i, s) in self.sims.iter_mut().enumerate() {
            if s.poll_timeout() <= now {
                s.handle_timeout(now);
            }
            while let Some(f) = s.poll_transmit(now) {
                out.push((f, i));
            }
        }
        for (f, i) in out {
            self.transmit(f, From::Node(i));
        }
    }

    /// Executes the core's actions, the power gate first (as the real shell).
    fn drain(&mut self) {
        let open = self.core.power_allowed();
        if open != self.gate_open {
            self.gate_open = open;
            self.master.set_power_gate(open);
        }
        while let Some(a) = self.core.poll_action() {
            match a {
                Action::Send(frames) => {
                    if !self.link_down {
                        frames.into_iter().for_each(|f| self.master.send(f));
                    }
                }
                Action::Start(job) => self.start(job),
                Action::Cancel => {
                    self.current = None;
                    self.job.clear();
                    self.job_errors.clear();
                    self.job_running = false;
                }
                Action::Nmt(c, n) => self.master.nmt(c, Some(n)),
                Action::QuickStopBySdo(nodes) => {
                    for n in nodes {
                        let word = morphd::cia402::controlword::QUICK_STOP_CMD;
                        self.stops.push(Task::new(
                            n,
                            vec![Op::Write(objects::CONTROLWORD, word.to_le_bytes().to_vec()), Op::ReadStatusword],
                        ));
                    }
                }
                Action::ReadErrorHistory(nodes) => {
                    // Not under test here: answered from the simulated drive's own store
                    // (the supervisor reads it over SDO; tests/supervisor.rs checks that).
                    for n in nodes {
                        let Some(sim) = self.sims.iter().find(|s| s.node() == n) else { continue };
                        let at = |sub| morphd::canopen::ObjectIndex::new(objects::ERROR_HISTORY, sub);
                        let count = sim.store().unsigned(at(0)).min(254) as u8;
                        let list = (1..=count).map(|k| sim.store().unsigned(at(k)) as u32).collect();
                        self.core.handle_error_history(n, Ok(list));
                    }
                }
                Action::RecordFeedback { .. } | Action::RecordSetpoint { .. } | Action::RecordEvent(_) => {}
            }
        }
    }

    fn start(&mut self, job: Job) {
        self.current = Some(job.clone());
        let mode = plan::mode_of(self.config.control.strategy);
        let index = |n: NodeId| self.config.drives.iter().position(|d| d.node_id == n).unwrap();
        let tasks: Vec<Task> = match job {
            Job::Homing(nodes) => nodes.into_iter().map(|n| Task::new(n, vec![Op::Home(mode)])).collect(),
            Job::Recommission(nodes) => {
                nodes.into_iter().map(|n| Task::new(n, self.commission_ops(index(n)))).collect()
            }
            Job::Reset { recommission, enable, stop_first } => enable
                .into_iter()
                .map(|n| {
                    // The stop still in flight first, on this drive's own task (the
                    // supervisor delivers all of them before anything else; per drive is
                    // what the invariants need: its stop lands before its enable).
                    let mut ops = Vec::new();
                    if stop_first.contains(&n) {
                        let word = morphd::cia402::controlword::QUICK_STOP_CMD;
                        ops.push(Op::Nmt(NmtCommand::PreOperational));
                        ops.push(Op::Write(objects::CONTROLWORD, word.to_le_bytes().to_vec()));
                        ops.push(Op::ReadStatusword);
                        ops.push(Op::StopConfirmed);
                    }
                    if recommission.contains(&n) {
                        ops.extend(self.commission_ops(index(n)));
                    }
                    ops.push(Op::Nmt(NmtCommand::Start));
                    for (o, v, t) in morphd::daemon::procedures::restore_writes(mode) {
                        ops.push(Op::Write(o, v.to_bytes(t).unwrap()));
                    }
                    ops.push(Op::Enable);
                    Task::new(n, ops)
                })
                .collect(),
            Job::Rereference(list) => list
                .into_iter()
                .map(|(n, counts)| {
                    let home = objects::HOME_POSITION;
                    Task::new(
                        n,
                        vec![
                            Op::Write(home, counts.to_le_bytes().to_vec()),
                            Op::Home(mode),
                            Op::Write(home, 0i32.to_le_bytes().to_vec()),
                        ],
                    )
                })
                .collect(),
        };
        self.job = tasks;
        self.job_errors.clear();
        self.job_running = true;
    }

    fn sdo_done(&mut self, node: NodeId, id: morphd::canopen::sdo::RequestId, result: Result<SdoReply, SdoError>) {
        let now = self.now;
        for t in self.job.iter_mut().filter(|t| t.node == node) {
            if let Some(outcome) = t.completed(id, result.clone(), now) {
                t.finish(outcome);
            }
        }
        for t in self.stops.iter_mut().filter(|t| t.node == node) {
            if let Some(outcome) = t.completed(id, result.clone(), now) {
                t.finish(outcome);
            }
        }
    }

    /// Steps every task; ended jobs and stops report to the core.
    fn tasks(&mut self) {
        let timeout = self.config.supervision.enable_timeout;
        let now = self.now;
        for t in self.job.iter_mut().chain(self.stops.iter_mut()) {
            if t.ended.is_none()
                && let Some(outcome) = t.step(&mut self.master, now, timeout)
            {
                t.finish(outcome);
            }
        }
        let mut i = 0;
        while i < self.stops.len() {
            if let Some(outcome) = self.stops[i].ended.take() {
                let node = self.stops.remove(i).node;
                let word = outcome.map(|w| w.expect("a stop task ends with its statusword read"));
                self.core.handle_sdo_stop(node, word);
            } else {
                i += 1;
            }
        }
        for t in self.job.iter_mut() {
            if let Some(Err(e)) = &t.ended {
                self.job_errors.push(e.clone());
                t.ended = Some(Ok(None));
            }
        }
        if self.job_running && self.job.iter().all(|t| t.ended.is_some()) {
            self.job_running = false;
            self.current = None;
            self.job.clear();
            let result = if self.job_errors.is_empty() {
                Ok(())
            } else {
                Err(JobFailure::Procedure(ProcedureErrors(std::mem::take(&mut self.job_errors))))
            };
            let _ = self.core.handle_job_done(result, now);
        }
    }

    /// The host's turn: frames in, timers, requests, actions, frames out.
    fn host(&mut self) {
        let now = self.now;
        while let Some(f) = self.host_rx.pop_front() {
            self.master.handle_frame(f, now);
        }
        if self.master.poll_timeout().is_some_and(|t| t <= now) {
            self.master.handle_timeout(now);
        }
        for _ in 0..8 {
            let mut events = Vec::new();
            while let Some(ev) = self.master.poll_event() {
                events.push(ev);
            }
            let quiet = events.is_empty();
            for ev in events {
                match ev {
                    MasterEvent::Sdo { node, completion } => self.sdo_done(node, completion.id, completion.result),
                    ev if self.supervising => self.core.handle_event(ev, now),
                    _ => {}
                }
            }
            if self.supervising && self.core.poll_timeout() <= now {
                self.core.handle_timeout(now);
            }
            while let Some(r) = self.pending.pop_front() {
                let result = self.core.handle_request(r.clone(), now);
                self.answers.push(Answer { at: now, request: r, result });
            }
            self.drain();
            self.tasks();
            self.drain();
            if quiet {
                break;
            }
        }
        while let Some(f) = self.master.poll_transmit() {
            self.transmit(f, From::Host);
        }
    }

    /// The next instant anything happens.
    fn next_event(&self, end: Instant) -> Instant {
        let mut t = end;
        for s in &self.sims {
            t = t.min(s.poll_timeout());
        }
        if let Some((a, _, _)) = self.bus.front() {
            t = t.min(*a);
        }
        if self.stalled() {
            t = t.min(self.stalled_until);
        } else {
            if !self.host_rx.is_empty() || !self.pending.is_empty() {
                t = t.min(self.now);
            }
            if let Some(m) = self.master.poll_timeout() {
                t = t.min(m);
            }
            if self.supervising {
                t = t.min(self.core.poll_timeout());
            }
            for task in self.job.iter().chain(self.stops.iter()) {
                if let Some(w) = task.wake() {
                    t = t.min(w);
                }
            }
        }
        t.max(self.now)
    }

    /// Runs the world for `d`, calling `check` after every step.
    pub fn run_checked(&mut self, d: Duration, check: &mut dyn FnMut(&World)) {
        let end = self.now + d;
        loop {
            let next = self.next_event(end);
            self.now = next;
            self.deliver();
            self.sims_run();
            if !self.stalled() {
                self.host();
            }
            check(self);
            if self.now >= end {
                break;
            }
        }
    }

    pub fn run_for(&mut self, d: Duration) {
        self.run_checked(d, &mut |_| {});
    }

    /// The host stops (SIGSTOP, a page fault storm, a busy core) for `d` from now.
    pub fn stall(&mut self, d: Duration) {
        self.stalled_until = self.stalled_until.max(self.now + d);
    }
}

impl Task {
    pub fn finish(&mut self, outcome: Outcome) {
        if self.ended.is_none() {
            self.ended = Some(outcome);
        }
    }
}
