//! The supervisor's async shell: it owns the channels, the timer, the bus handle, the
//! recorder and the running job, feeds every input to the sans-I/O `core::Core` and
//! executes what the core asks. All decisions (modes, admission, fault policy, the trim,
//! set-point framing) are the core's. A job (homing, a reset with re-commissioning) runs
//! in a task of its own, so E-stop and fault events are never queued behind it.

use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use tokio::sync::{broadcast, mpsc, oneshot};
use tokio::task::JoinHandle;
use tokio::time::Instant;

use super::commission::{Options, Report, commission};
use super::core::{Action, Admitted, Core, Job, JobFailure};
use super::events::{Event, Kind};
use super::feedback::FeedbackDecoder;
use super::flight_cases::FlightCaseTable;
use super::history::{self, History, Sample};
use super::plan;
use super::procedures::{self, ProcedureError, ProcedureErrors};
use super::recorder::{Counts, Recorder};
pub use super::request::{Refusal, Request};
use super::status::{Mode, Status};
use crate::bus::{BusHandle, Tapped};
use crate::canopen::NodeId;
use crate::canopen::heartbeat::HeartbeatRule;
use crate::canopen::master::MasterEvent;
use crate::canopen::nmt::NmtCommand;
use crate::canopen::pdo::PdoError;
use crate::config::Config;
use crate::od::ObjectDictionary;

/// The answer to a request: the mode the supervisor was in once it had taken it.
type Reply = oneshot::Sender<Result<Mode, Refusal>>;

/// What a shutdown did: the recording's counts, and whether the stop reached the drives.
#[derive(Debug, Clone, PartialEq)]
pub struct ShutdownReport {
    pub counts: Option<Counts>,
    /// `Err` says what did not happen (the bus was down, a drive did not confirm).
    pub stopped: Result<(), String>,
}

/// The handle the API and the CLI use.
#[derive(Debug, Clone)]
pub struct SupervisorHandle {
    tx: mpsc::UnboundedSender<(Request, Option<String>, Reply)>,
    shutdown: mpsc::UnboundedSender<oneshot::Sender<ShutdownReport>>,
    pub status: Arc<Mutex<Status>>,
    pub table: Arc<FlightCaseTable>,
    /// Where this run is recorded (`--record DIR` itself, or a run folder inside it).
    pub recording_dir: Option<PathBuf>,
    /// The bus, for its driver's counters (`/metrics`).
    pub bus: BusHandle,
    /// The status every `history::PERIOD` (for `/api/events`); a slow reader skips.
    published: broadcast::Sender<Arc<Status>>,
    history: Arc<Mutex<History>>,
}

impl SupervisorHandle {
    /// Sends a request; `Ok` carries the mode once it was taken (a job's: once it ended).
    pub async fn request(&self, r: Request) -> Result<Mode, Refusal> {
        self.request_from(r, None).await
    }

    /// A request with who sent it (an API client's address and user agent), for the
    /// event log: an E-stop says who pressed it.
    pub async fn request_from(&self, r: Request, source: Option<String>) -> Result<Mode, Refusal> {
        let (tx, rx) = oneshot::channel();
        self.tx.send((r, source, tx)).map_err(|_| Refusal::Stopped)?;
        rx.await.map_err(|_| Refusal::Stopped)?
    }

    pub fn status(&self) -> Status {
        self.status.lock().expect("status").clone()
    }

    /// The status as it is published, every `history::PERIOD`, from now on.
    pub fn subscribe(&self) -> broadcast::Receiver<Arc<Status>> {
        self.published.subscribe()
    }

    /// The samples of the last `seconds`.
    pub fn history(&self, seconds: f64) -> Vec<Sample> {
        self.history.lock().expect("history").last(seconds)
    }

    /// Quick stop, disable, flush the recording; returns what was recorded and whether
    /// the drives were reached.
    pub async fn shutdown(&self) -> ShutdownReport {
        let gone = || ShutdownReport { counts: None, stopped: Err("the supervisor had already stopped".into()) };
        let (tx, rx) = oneshot::channel();
        if self.shutdown.send(tx).is_err() {
            return gone();
        }
        rx.await.unwrap_or_else(|_| gone())
    }
}

#[derive(Debug, Clone, Default)]
pub struct StartOptions {
    pub commission: bool,
    pub record: Option<PathBuf>,
    /// Set on SIGTERM/SIGINT: the start-up commissioning stops after its transfer under way.
    pub stop: Option<Arc<std::sync::atomic::AtomicBool>>,
    /// Do not enable the drives: start in E-stop and wait for the operator's reset (a
    /// service manager's restart must never restart into motion).
    pub wait_for_reset: bool,
    /// Without commissioning (`commission` false), enable drives that differ from the
    /// plan or cannot be verified (`run --accept-unverified`; logged, in the events).
    pub accept_unverified: bool,
}

#[derive(Debug, thiserror::Error)]
pub enum StartError {
    #[error(transparent)]
    Plan(#[from] plan::PlanError),
    #[error("commissioning failed; nothing was started:\n{0}")]
    Commission(Box<Report>),
    #[error("the gain check refuses the gains; nothing was written or started:\n{0}")]
    GainsRefused(Box<Report>),
    #[error("stopped by a signal during commissioning; nothing was started:\n{0}")]
    Interrupted(Box<Report>),
    #[error(transparent)]
    Table(#[from] super::flight_cases::TableError),
    #[error("enabling the drives: {0}")]
    Enable(ProcedureErrors),
    /// The setpoint or feedback PDO the configuration asks for does not fit the dictionary.
    #[error("the drives' PDOs: {0}")]
    Pdo(PdoError),
    #[error("recording to {dir}: {error}")]
    Record { dir: String, error: std::io::Error },
    #[error("the bus driver has stopped")]
    Bus,
}

fn now() -> std::time::Instant {
    Instant::now().into_std()
}

/// NMT start, the mode of operation put back, and CiA 402 enable for these nodes,
/// concurrently.
async fn bring_up(h: &BusHandle, config: &Config, nodes: &[NodeId]) -> Result<(), ProcedureErrors> {
    start_nodes(h, config, nodes, true).await
}

/// NMT start and the mode of operation put back; CiA 402 enable too if `enable`. Without
/// it (`--wait-for-reset`) the drives send their feedback (PDOs run in NMT operational)
/// and stay disabled: the crew sees the skin before the reset enables anything.
async fn start_nodes(h: &BusHandle, config: &Config, nodes: &[NodeId], enable: bool) -> Result<(), ProcedureErrors> {
    let timeout = config.supervision.enable_timeout;
    let mode = plan::mode_of(config.control.strategy);
    let h = h.clone();
    procedures::on_all(nodes, move |n| {
        let h = h.clone();
        async move {
            h.nmt(NmtCommand::Start, Some(n)).await.map_err(|error| ProcedureError::Sdo { node: n, error })?;
            procedures::restore_operation(&h, n, mode).await?;
            if enable { procedures::enable_drive(&h, n, timeout).await } else { Ok(()) }
        }
    })
    .await
}

/// Runs a job on the drives; what the core gets back.
async fn run_job(h: BusHandle, config: Arc<Config>, od: Arc<ObjectDictionary>, job: Job) -> Result<(), JobFailure> {
    match job {
        Job::Homing(nodes) => {
            let timeout = config.supervision.enable_timeout;
            let mode = plan::mode_of(config.control.strategy);
            let h2 = h.clone();
            procedures::on_all(&nodes, move |n| {
                let h = h2.clone();
                async move { procedures::home_drive(&h, n, timeout, mode).await }
            })
            .await
            .map_err(JobFailure::Procedure)
        }
        Job::Rereference(list) => {
            let timeout = config.supervision.enable_timeout;
            let mode = plan::mode_of(config.control.strategy);
            let counts: std::collections::HashMap<NodeId, i32> = list.iter().copied().collect();
            let nodes: Vec<NodeId> = list.iter().map(|(n, _)| *n).collect();
            procedures::on_all(&nodes, move |n| {
                let h = h.clone();
                let c = counts[&n];
                async move { procedures::rereference_drive(&h, n, c, timeout, mode).await }
            })
            .await
            .map_err(JobFailure::Procedure)
        }
        Job::Recommission(nodes) => {
            if nodes.is_empty() {
                return Ok(());
            }
            let report = commission(&h, &config, &od, &Options::default(), &nodes).await.map_err(JobFailure::Plan)?;
            if report.all_ok() { Ok(()) } else { Err(JobFailure::Commissioning(Box::new(report))) }
        }
        Job::Reset { recommission, enable, stop_first } => {
            if !stop_first.is_empty() {
                let h2 = h.clone();
                procedures::on_all(&stop_first, move |n| {
                    let h = h2.clone();
                    async move {
                        // A node another master put in NMT stopped serves no SDO.
                        h.nmt(NmtCommand::PreOperational, Some(n))
                            .await
                            .map_err(|error| ProcedureError::Sdo { node: n, error })?;
                        let statusword = quick_stop_by_sdo(h, n).await?;
                        // Stopping (quick stop active) or off counts, as for the core's own stops.
                        use crate::cia402::State;
                        if matches!(State::from_statusword(statusword), State::SwitchedOn | State::OperationEnabled) {
                            return Err(ProcedureError::StopNotConfirmed { node: n, statusword });
                        }
                        Ok(())
                    }
                })
                .await
                .map_err(JobFailure::Procedure)?;
            }
            if !recommission.is_empty() {
                let report =
                    commission(&h, &config, &od, &Options::default(), &recommission).await.map_err(JobFailure::Plan)?;
                if !report.all_ok() {
                    return Err(JobFailure::Commissioning(Box::new(report)));
                }
            }
            bring_up(&h, &config, &enable).await.map_err(JobFailure::Procedure)
        }
    }
}

/// Starts supervision on a bus whose driver `h` is running.
pub async fn start(
    h: BusHandle,
    config: Arc<Config>,
    od: Arc<ObjectDictionary>,
    opts: StartOptions,
) -> Result<SupervisorHandle, StartError> {
    let n = config.drives.len();
    let table = Arc::new(FlightCaseTable::for_config(&config)?);
    // The recording starts first: a bad folder is refused before any drive is touched,
    // and the commissioning's frames are in bus.log (the tap is unbounded: they wait
    // there until the shell writes them).
    let tap = match &opts.record {
        Some(_) => Some(h.tap().map_err(|_| StartError::Bus)?),
        None => None,
    };
    let recorder = match &opts.record {
        Some(dir) => {
            let err = |error| StartError::Record { dir: dir.display().to_string(), error };
            let start = std::time::SystemTime::now();
            // Never over an earlier recording: a non-empty folder gets a run folder inside.
            let chosen = super::recording_dir::choose(dir, start).map_err(err)?;
            std::fs::write(
                chosen.join(super::recording_dir::META_FILE),
                super::recording_dir::meta(&config, &od, h.name(), start),
            )
            .map_err(err)?;
            if chosen != *dir {
                tracing::warn!("{} is not empty: recording into {}", dir.display(), chosen.display());
            }
            Some(Recorder::create(&chosen, h.name(), n).map_err(err)?)
        }
        None => None,
    };
    let recording_dir = recorder.as_ref().map(|r| r.dir().to_path_buf());
    if opts.commission {
        let options = Options { stop: opts.stop.clone(), ..Options::default() };
        let report = commission(&h, &config, &od, &options, &[]).await?;
        if report.interrupted() {
            return Err(StartError::Interrupted(Box::new(report)));
        }
        if report.gains_refused() {
            return Err(StartError::GainsRefused(Box::new(report)));
        }
        if !report.all_ok() {
            return Err(StartError::Commission(Box::new(report)));
        }
    }
    // Not commissioned here: verified, so nothing is enabled that differs from the plan.
    let verification = if opts.commission { None } else { Some(super::verify::verify(&h, &config, &od, &[]).await?) };
    let events = h.subscribe().map_err(|_| StartError::Bus)?;
    let rule = HeartbeatRule {
        period: config.network.heartbeat_period,
        loss_factor: config.network.heartbeat_loss_factor,
        boot_timeout: config.network.boot_timeout,
    };
    let rpdos = config
        .drives
        .iter()
        .map(|d| plan::setpoint_pdo(&od, d.node_id, config.control.strategy))
        .collect::<Result<Vec<_>, _>>()
        .map_err(StartError::Pdo)?;
    let decoder = FeedbackDecoder::new(&config, plan::feedback_map(&od).map_err(StartError::Pdo)?);
    let mut core = Core::new(Arc::clone(&config), decoder, rpdos, Arc::clone(&table), now());
    core.set_bus_name(h.name());
    core.set_recording(recorder.as_ref().map(|r| r.counts));
    for d in &config.drives {
        h.watch_heartbeat(d.node_id, rule).map_err(|_| StartError::Bus)?;
    }
    if let Some(period) = config.network.master_heartbeat {
        // From now on the drives watch it (0x1016): if this host dies, they stop.
        h.start_heartbeat(config.network.master_node_id, period).map_err(|_| StartError::Bus)?;
    }
    let unverified: Vec<&super::verify::DriveVerification> = match &verification {
        Some(v) if !opts.accept_unverified => v.drives.iter().filter(|d| !d.matches()).collect(),
        _ => Vec::new(),
    };
    // An unverified drive is not even NMT-started (its PDOs may not be ours); the others
    // run their feedback, and no drive is enabled while one is unverified.
    let nodes: Vec<NodeId> =
        config.drives.iter().map(|d| d.node_id).filter(|n| !unverified.iter().any(|u| u.node == *n)).collect();
    let enable = !opts.wait_for_reset && unverified.is_empty();
    start_nodes(&h, &config, &nodes, enable).await.map_err(StartError::Enable)?;
    h.start_sync(config.network.sync_period).map_err(|_| StartError::Bus)?;
    core.supervision_started(now());
    if let Some(v) = &verification {
        core.verified(v, opts.accept_unverified);
    }
    if !unverified.is_empty() {
        // `Core::verified` stood the E-stop with the differences as its cause.
    } else if opts.wait_for_reset {
        core.wait_for_reset();
    } else {
        core.note(Event::info(Kind::Service, "supervision started: drives in operation enabled, SYNC running"));
    }
    let status = Arc::new(Mutex::new(core.status()));
    let (tx, rx) = mpsc::unbounded_channel();
    let (shutdown_tx, shutdown_rx) = mpsc::unbounded_channel();
    let (published, _) = broadcast::channel(16);
    let history = Arc::new(Mutex::new(History::default()));
    let handle = SupervisorHandle {
        tx,
        shutdown: shutdown_tx,
        status: Arc::clone(&status),
        table,
        recording_dir,
        bus: h.clone(),
        published: published.clone(),
        history: Arc::clone(&history),
    };
    let (job_tx, job_rx) = mpsc::unbounded_channel();
    let (stop_tx, stop_rx) = mpsc::unbounded_channel();
    let shell = Shell {
        core,
        h,
        config,
        od,
        status,
        recorder,
        job: None,
        pending: None,
        job_tx,
        stop_tx,
        published,
        history,
        recording_failure_noted: false,
        gate_open: true,
    };
    tokio::spawn(shell.run(events, rx, shutdown_rx, tap, job_rx, stop_rx));
    Ok(handle)
}

struct Shell {
    core: Core,
    h: BusHandle,
    config: Arc<Config>,
    od: Arc<ObjectDictionary>,
    status: Arc<Mutex<Status>>,
    recorder: Option<Recorder>,
    /// The running job's task, and the reply waiting for its end.
    job: Option<JoinHandle<()>>,
    pending: Option<Reply>,
    job_tx: mpsc::UnboundedSender<Result<(), JobFailure>>,
    /// SDO quick stops and error-history reads report here.
    stop_tx: mpsc::UnboundedSender<SdoDone>,
    published: broadcast::Sender<Arc<Status>>,
    history: Arc<Mutex<History>>,
    recording_failure_noted: bool,
    /// The power gate as last set in the bus driver (`Core::power_allowed`).
    gate_open: bool,
}

/// What an SDO task of the shell brings back to the core.
enum SdoDone {
    /// A quick stop by SDO: the statusword read after it.
    Stop(NodeId, Result<u16, ProcedureError>),
    /// The error history 0x1003, newest first.
    History(NodeId, Result<Vec<u32>, ProcedureError>),
}

/// The error history 0x1003 of `node`: its count, then each entry, newest first.
async fn read_error_history(h: BusHandle, node: NodeId) -> Result<Vec<u32>, ProcedureError> {
    use crate::od::{DataType, objects};
    let sdo = |error| ProcedureError::Sdo { node, error };
    let at = |sub| crate::canopen::ObjectIndex::new(objects::ERROR_HISTORY, sub);
    let count = h.read(node, at(0), DataType::Unsigned8).await.map_err(sdo)?.as_u16().unwrap_or(0);
    let mut out = Vec::new();
    for sub in 1..=u8::try_from(count.min(254)).expect("at most 254") {
        let v = h.read(node, at(sub), DataType::Unsigned32).await.map_err(sdo)?;
        out.push(v.as_i128().and_then(|v| u32::try_from(v).ok()).unwrap_or(0));
    }
    Ok(out)
}

/// The quick stop controlword by SDO, then the statusword: for a drive that may ignore
/// its RPDOs.
async fn quick_stop_by_sdo(h: BusHandle, node: NodeId) -> Result<u16, ProcedureError> {
    use crate::od::{DataType, Value, objects};
    let word = Value::Unsigned(crate::cia402::controlword::QUICK_STOP_CMD.into());
    let sdo = |error| ProcedureError::Sdo { node, error };
    h.write(node, objects::CONTROLWORD, &word, DataType::Unsigned16).await.map_err(sdo)?;
    let sw = h.read(node, objects::STATUSWORD, DataType::Unsigned16).await.map_err(sdo)?;
    Ok(sw.as_u16().unwrap_or(0))
}

impl Shell {
    /// A recording that stopped (disk full) is said once in the status's log.
    fn note_recording_failure(&mut self) {
        if let Some(r) = self.recorder.as_ref()
            && let Some(why) = r.failed()
            && !self.recording_failure_noted
        {
            self.recording_failure_noted = true;
            self.core.note(Event::error(Kind::Service, why));
        }
    }

    /// Executes everything the core asked, then publishes its status. The power gate
    /// follows the core first: an E-stop closes it before its quick stop is sent, so no
    /// powering controlword of a procedure still in flight leaves after the stop.
    async fn drain(&mut self) {
        let open = self.core.power_allowed();
        if open != self.gate_open {
            self.gate_open = open;
            if self.h.set_power_gate(open).is_err() {
                self.core.note(Event::error(Kind::Bus, "the bus driver has stopped: the power gate could not be set"));
            }
        }
        while let Some(action) = self.core.poll_action() {
            match action {
                Action::Send(frames) => {
                    if let Err(e) = self.h.send(frames).await {
                        self.core.note(Event::error(Kind::Bus, format!("frames could not be sent: {e}")));
                    }
                }
                Action::Start(job) => {
                    let tx = self.job_tx.clone();
                    let (h, config, od) = (self.h.clone(), Arc::clone(&self.config), Arc::clone(&self.od));
                    self.job = Some(tokio::spawn(async move {
                        let _ = tx.send(run_job(h, config, od, job).await);
                    }));
                }
                Action::Cancel => {
                    if let Some(j) = self.job.take() {
                        j.abort();
                    }
                    if let Some(reply) = self.pending.take() {
                        let _ = reply.send(Err(Refusal::Cancelled { what: "the procedure" }));
                    }
                }
                Action::Nmt(command, node) => {
                    if let Err(e) = self.h.nmt(command, Some(node)).await {
                        let text = format!("NMT {command} to node {node} could not be sent: {e}");
                        self.core.note(Event::error(Kind::Bus, text).node(node));
                    }
                }
                Action::QuickStopBySdo(nodes) => {
                    for node in nodes {
                        let (h, tx) = (self.h.clone(), self.stop_tx.clone());
                        tokio::spawn(async move {
                            let _ = tx.send(SdoDone::Stop(node, quick_stop_by_sdo(h, node).await));
                        });
                    }
                }
                Action::ReadErrorHistory(nodes) => {
                    for node in nodes {
                        let (h, tx) = (self.h.clone(), self.stop_tx.clone());
                        tokio::spawn(async move {
                            let _ = tx.send(SdoDone::History(node, read_error_history(h, node).await));
                        });
                    }
                }
                Action::RecordFeedback { t_s, feedback } => {
                    if let Some(r) = self.recorder.as_mut() {
                        r.feedback(t_s, &feedback);
                    }
                }
                Action::RecordEvent(e) => {
                    if let Some(r) = self.recorder.as_mut() {
                        r.event(&e);
                    }
                }
                Action::RecordSetpoint { t_s, mode, desired, targets } => {
                    if let Some(r) = self.recorder.as_mut() {
                        r.setpoint(t_s, &mode.to_string(), &desired, &targets);
                    }
                }
            }
        }
        self.note_recording_failure();
        let drops = self.core.status_bus().kernel_drops;
        self.core.set_recording(self.recorder.as_ref().map(|r| Counts { kernel_drops: drops, ..r.counts }));
        *self.status.lock().expect("status") = self.core.status();
    }

    /// The reply goes after the actions ran and the status is published: whoever hears
    /// "done" and then reads the status sees what the request did (and an E-stop's
    /// frames are on the bus when its reply is).
    async fn request(&mut self, r: Request, source: Option<String>, reply: Reply) {
        let result = self.core.handle_request_from(r, source, now());
        self.drain().await;
        match result {
            Ok(Admitted::Done) => {
                let _ = reply.send(Ok(self.core.mode()));
            }
            Ok(Admitted::Started) => self.pending = Some(reply),
            Err(e) => {
                let _ = reply.send(Err(e));
            }
        }
    }

    async fn stop(
        &mut self,
        events: &mut mpsc::UnboundedReceiver<MasterEvent>,
        tap: &mut Option<mpsc::UnboundedReceiver<Tapped>>,
    ) -> ShutdownReport {
        let counts = self.stop_and_flush(events, tap).await;
        ShutdownReport { counts, stopped: self.core.shutdown_outcome() }
    }

    async fn stop_and_flush(
        &mut self,
        events: &mut mpsc::UnboundedReceiver<MasterEvent>,
        tap: &mut Option<mpsc::UnboundedReceiver<Tapped>>,
    ) -> Option<Counts> {
        if let Some(j) = self.job.take() {
            j.abort();
        }
        self.core.begin_shutdown();
        self.drain().await;
        tokio::time::sleep(Duration::from_millis(100)).await;
        self.core.finish_shutdown();
        self.drain().await;
        let _ = self.h.stop_sync();
        // A round trip through the driver: every frame it has seen is now in the tap and
        // its event in `events`; record both, so the log and the CSV end together.
        let _ = self.h.send(Vec::new()).await;
        while let Ok(ev) = events.try_recv() {
            if let MasterEvent::Pdo { .. } | MasterEvent::Link(_) = ev {
                self.core.handle_event(ev, now());
            }
        }
        self.drain().await;
        let drops = self.core.status_bus().kernel_drops;
        let (Some(r), Some(tap)) = (self.recorder.as_mut(), tap.as_mut()) else { return None };
        let c = r.finish(tap);
        Some(Counts { kernel_drops: drops, ..c })
    }

    /// The core's timers: every event already come is seen first (a stalled process
    /// wakes with both ready, and the feedback that came must not be judged missing).
    fn timeout(&mut self, events: &mut mpsc::UnboundedReceiver<MasterEvent>) {
        while let Ok(ev) = events.try_recv() {
            self.core.handle_event(ev, now());
        }
        self.core.handle_timeout(now());
        if let Some(r) = self.recorder.as_mut() {
            r.flush_batched();
        }
    }

    async fn run(
        mut self,
        mut events: mpsc::UnboundedReceiver<MasterEvent>,
        mut requests: mpsc::UnboundedReceiver<(Request, Option<String>, Reply)>,
        mut shutdown: mpsc::UnboundedReceiver<oneshot::Sender<ShutdownReport>>,
        mut tap: Option<mpsc::UnboundedReceiver<Tapped>>,
        mut jobs: mpsc::UnboundedReceiver<Result<(), JobFailure>>,
        mut stops: mpsc::UnboundedReceiver<SdoDone>,
    ) {
        let mut requests_open = true;
        let mut publish = tokio::time::interval(history::PERIOD);
        publish.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        // One timer, moved only when the core's deadline moves: a new `sleep_until` per
        // turn registers afresh with tokio's timer, and one earlier than the runtime's
        // planned wake-up makes it wake its own thread (an eventfd write and one more
        // `epoll_wait` per SYNC at 1 kHz, measured with perf in `bench cycle`).
        let timer = tokio::time::sleep_until(Instant::from_std(self.core.poll_timeout()));
        tokio::pin!(timer);
        loop {
            let tick = Instant::from_std(self.core.poll_timeout());
            // A fired timer is armed again, even for the same deadline.
            if timer.deadline() != tick || timer.is_elapsed() {
                timer.as_mut().reset(tick);
            }
            tokio::select! {
                // Events first: the feedback that has come must be seen before a timeout
                // judges it missing (a stalled process wakes with both ready).
                biased;
                ev = events.recv() => match ev {
                    Some(ev) => {
                        self.core.handle_event(ev, now());
                        // The core's timers fell due while the thread was awake anyway:
                        // they run now (as when the timer fires: every event already come
                        // first) rather than when tokio's 1 ms timer fires, whose re-arming
                        // then made tokio wake its own thread (`reregister`).
                        if now() >= self.core.poll_timeout() {
                            self.timeout(&mut events);
                        }
                        self.drain().await;
                    }
                    None => return,
                },
                r = requests.recv(), if requests_open => match r {
                    Some((r, source, reply)) => self.request(r, source, reply).await,
                    None => requests_open = false,
                },
                Some(done) = stops.recv() => {
                    match done {
                        SdoDone::Stop(node, result) => self.core.handle_sdo_stop(node, result),
                        SdoDone::History(node, result) => self.core.handle_error_history(node, result),
                    }
                    self.drain().await;
                }
                Some(result) = jobs.recv() => {
                    self.job = None;
                    let reply = self.core.handle_job_done(result, now());
                    if let Some(pending) = self.pending.take() {
                        let _ = pending.send(reply.map(|()| self.core.mode()));
                    }
                    self.drain().await;
                }
                t = async { tap.as_mut().expect("guarded").recv().await }, if tap.is_some() => {
                    if let (Some(t), Some(r)) = (t, self.recorder.as_mut()) {
                        r.frame(&t);
                        self.note_recording_failure();
                    }
                }
                // Every handle gone (None) is a shutdown too.
                done = shutdown.recv() => {
                    let report = self.stop(&mut events, &mut tap).await;
                    if let Some(done) = done {
                        let _ = done.send(report);
                    }
                    return;
                }
                _ = publish.tick() => {
                    let s = self.core.status();
                    self.history.lock().expect("history").push(Sample::of(&s));
                    // No page listening is no error.
                    let _ = self.published.send(Arc::new(s));
                }
                () = timer.as_mut() => {
                    self.timeout(&mut events);
                    self.drain().await;
                }
            }
        }
    }
}
