//! Commissioning: for each drive, concurrently, check presence and identity, go
//! pre-operational, write what the plan says (only what differs, so a second run changes
//! nothing), read every value back, store on request, and write a DCF of what is on the
//! drive. It touches configuration objects only and never enables the power stage.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use super::plan::{DrivePlan, holds, plan};
use crate::bus::{BusHandle, RequestError};
use crate::canopen::nmt::NmtCommand;
use crate::canopen::pdo::PdoConfig;
use crate::canopen::sdo::AbortCode;
use crate::canopen::{NodeId, ObjectIndex};
use crate::cia402::State;
use crate::config::Config;
use crate::od::{DataType, ObjectDictionary, Value, objects};

pub use super::commission_report::{CommissionError, DriveReport, Outcome, Report, Step};

fn abort_of(e: &RequestError) -> Option<AbortCode> {
    match e {
        RequestError::Sdo(e) => Some(e.abort_code()),
        _ => None,
    }
}

#[derive(Debug, Clone, Default)]
pub struct Options {
    pub store: bool,
    pub dcf_out: Option<PathBuf>,
    /// Write gains the check refuses (a warning goes to the log and the report).
    pub accept_unchecked_gains: bool,
    /// Set on SIGTERM/SIGINT: the transfer under way ends, nothing more is written, the
    /// drive stays as it is (its power stage was switched off before the first write).
    pub stop: Option<Arc<AtomicBool>>,
}

/// The drives' SDO chains kept abreast: a drive may be at most [`PACE_SLACK`] requests
/// ahead of the slowest drive still commissioning. On a CAN bus the lower node id wins
/// every arbitration, so without it node 1 finished first and the last drives ran their
/// last round trips alone, each waiting on its drive's reaction with the bus idle
/// (measured with `bench commission`: eight drives 30 ms over the bus bound, 1.09 x).
#[derive(Debug, Default)]
struct Pace {
    /// Requests made per drive; `None` once a drive is done (or failed).
    made: std::sync::Mutex<Vec<Option<u64>>>,
    moved: tokio::sync::Notify,
}

/// How many requests a drive may run ahead of the slowest one.
const PACE_SLACK: u64 = 1;

impl Pace {
    fn new(n: usize) -> Pace {
        Pace { made: std::sync::Mutex::new(vec![Some(0); n]), moved: tokio::sync::Notify::new() }
    }

    /// Waits until drive `k` is not ahead, then counts its request.
    async fn turn(&self, k: usize) {
        loop {
            let notified = self.moved.notified();
            {
                let mut made = self.made.lock().expect("pace");
                let slowest = made.iter().flatten().min().copied().unwrap_or(0);
                if let Some(mine) = made[k].as_mut()
                    && *mine <= slowest + PACE_SLACK
                {
                    *mine += 1;
                    drop(made);
                    self.moved.notify_waiters();
                    return;
                }
                if made[k].is_none() {
                    return;
                }
            }
            notified.await;
        }
    }

    /// Drive `k` makes no more requests.
    fn done(&self, k: usize) {
        if let Ok(mut made) = self.made.lock() {
            made[k] = None;
        }
        self.moved.notify_waiters();
    }
}

/// Marks a drive done in `Pace` however its job ends (a panic included), so no other
/// drive waits for it.
struct PaceDone(Arc<Pace>, usize);

impl Drop for PaceDone {
    fn drop(&mut self) {
        self.0.done(self.1);
    }
}

struct DriveJob<'a> {
    h: &'a BusHandle,
    od: &'a ObjectDictionary,
    node: NodeId,
    /// This drive's place in `pace`.
    slot: usize,
    pace: &'a Pace,
    report: DriveReport,
    /// The first drive's: where it tells the others how long its first SDO round trip
    /// took (see `commission`, the stagger).
    first_round_trip: Option<tokio::sync::watch::Sender<Option<std::time::Duration>>>,
}

impl DriveJob<'_> {
    /// A failed step, with the request error's abort code.
    fn failed(
        &self,
        step: Step,
        object: Option<ObjectIndex>,
        value: Option<&Value>,
        e: Option<&RequestError>,
        message: String,
    ) -> CommissionError {
        CommissionError {
            node: self.node,
            step,
            object,
            value: value.map(ToString::to_string),
            abort_code: e.and_then(abort_of),
            message,
        }
    }

    fn entry_type(&self, at: ObjectIndex) -> DataType {
        self.od.entry(at).map_or(DataType::Unsigned32, |e| e.data_type)
    }

    async fn read(&self, at: ObjectIndex) -> Result<Value, RequestError> {
        self.pace.turn(self.slot).await;
        let r = match self.od.entry(at) {
            Some(e) => self.h.read_entry(self.node, e).await,
            None => self.h.read(self.node, at, DataType::Unsigned32).await,
        };
        match &r {
            Ok(v) => tracing::debug!(node = %self.node, "read {at} = {v}"),
            Err(e) => tracing::debug!(node = %self.node, "read {at} failed: {e}"),
        }
        r
    }

    /// Err when a signal asked to stop: says where, what was written and what was not.
    fn stopped(&self, opts: &Options, at: &str, power_off: bool) -> Result<(), Outcome> {
        if !opts.stop.as_ref().is_some_and(|s| s.load(Ordering::SeqCst)) {
            return Ok(());
        }
        let r = &self.report;
        Err(Outcome::Interrupted(format!(
            "stopped by a signal {at}: {} written, {} already right; the rest not written, not verified, not stored{}",
            r.written,
            r.unchanged,
            if power_off { "; the power stage is off" } else { "; the drive was not touched" }
        )))
    }

    async fn write(&self, at: ObjectIndex, v: &Value) -> Result<(), RequestError> {
        self.pace.turn(self.slot).await;
        let r = match self.od.entry(at) {
            Some(e) => self.h.write_entry(self.node, e, v).await,
            None => self.h.write(self.node, at, v, DataType::Unsigned32).await,
        };
        match &r {
            Ok(()) => tracing::debug!(node = %self.node, "wrote {at} := {v}"),
            Err(e) => tracing::debug!(node = %self.node, "writing {at} := {v} failed: {e}"),
        }
        r
    }

    /// An EPOS2 takes motor and sensor data only with its power stage off: a drive that is
    /// not in switch on disabled (or fault) gets "disable voltage" first, and must show
    /// switch on disabled before anything is written.
    async fn power_stage_off(&mut self) -> Result<(), CommissionError> {
        let at = objects::STATUSWORD;
        let state = |v: Value| State::from_statusword(v.as_u16().unwrap_or(0));
        let read_failed = |j: &Self, e: RequestError| {
            j.failed(Step::PowerStageOff, Some(at), None, Some(&e), format!("reading the statusword: {e}"))
        };
        let now = match self.read(at).await {
            Ok(v) => state(v),
            Err(e) => return Err(read_failed(self, e)),
        };
        if matches!(now, State::SwitchOnDisabled | State::Fault | State::NotReadyToSwitchOn) {
            return Ok(());
        }
        let off = Value::Unsigned(u64::from(crate::cia402::controlword::DISABLE_VOLTAGE));
        if let Err(e) = self.write(objects::CONTROLWORD, &off).await {
            let m = format!("disable voltage (controlword 0x0000) before the motor data: {e}");
            return Err(self.failed(Step::PowerStageOff, Some(objects::CONTROLWORD), Some(&off), Some(&e), m));
        }
        let after = match self.read(at).await {
            Ok(v) => state(v),
            Err(e) => return Err(read_failed(self, e)),
        };
        if after != State::SwitchOnDisabled {
            let m = format!(
                "the drive was {now} and is {after} after disable voltage; motor and sensor data need switch on disabled"
            );
            return Err(self.failed(Step::PowerStageOff, Some(at), None, None, m));
        }
        tracing::info!(node = %self.node, "power stage off for commissioning (was {now})");
        Ok(())
    }

    /// Writes `v` unless the drive already holds it.
    async fn ensure(&mut self, at: ObjectIndex, v: &Value, what: &str) -> Result<(), CommissionError> {
        let current = match self.read(at).await {
            Ok(c) => c,
            Err(e) => {
                return Err(self.failed(Step::Read, Some(at), None, Some(&e), format!("reading {at} ({what}): {e}")));
            }
        };
        if holds(at, &current, v) {
            self.report.unchanged += 1;
            return Ok(());
        }
        if let Err(e) = self.write(at, v).await {
            return Err(self.failed(
                Step::Write,
                Some(at),
                Some(v),
                Some(&e),
                format!("writing {at} ({what}) = {v}: {e}"),
            ));
        }
        self.report.written += 1;
        Ok(())
    }

    async fn pdo(&mut self, pdo: &PdoConfig) -> Result<(), CommissionError> {
        let want = pdo.final_values();
        let mut differs = false;
        for (at, v) in &want {
            match self.read(*at).await {
                Ok(got) => differs |= !holds(*at, &got, v),
                Err(e) => return Err(self.failed(Step::Read, Some(*at), None, Some(&e), format!("reading {at}: {e}"))),
            }
        }
        if !differs {
            self.report.unchanged += want.len();
            return Ok(());
        }
        let writes = pdo.writes().map_err(|e| self.failed(Step::PdoSequence, None, None, None, e.to_string()))?;
        for (at, v, t) in writes {
            debug_assert_eq!(t, self.entry_type(at));
            if let Err(e) = self.write(at, &v).await {
                let m = format!("PDO sequence: writing {at} = 0x{:X}: {e}", v.as_i128().unwrap_or(0));
                return Err(self.failed(Step::PdoSequence, Some(at), Some(&v), Some(&e), m));
            }
        }
        self.report.written += want.len();
        Ok(())
    }

    async fn verify(&mut self, expected: &[(ObjectIndex, Value)]) -> Result<(), CommissionError> {
        for (at, v) in expected {
            let got = match self.read(*at).await {
                Ok(g) => g,
                Err(e) => {
                    return Err(self.failed(
                        Step::ReadBack,
                        Some(*at),
                        Some(v),
                        Some(&e),
                        format!("read-back of {at}: {e}"),
                    ));
                }
            };
            if !holds(*at, &got, v) {
                let m = format!("read-back of {at}: the drive holds {got}, {v} was written");
                return Err(self.failed(Step::ReadBack, Some(*at), Some(v), None, m));
            }
            self.report.verified += 1;
        }
        Ok(())
    }

    async fn dcf(&mut self, dir: &Path, bitrate: u32) -> Result<PathBuf, CommissionError> {
        let mut values = BTreeMap::new();
        for e in crate::od::dcf::readable_entries(self.od) {
            // An object the drive does not have is left out of the DCF, not invented.
            if let Ok(v) = self.h.read_entry(self.node, e).await {
                values.insert(e.index, v);
            }
        }
        let text = crate::od::dcf::write(self.od, self.node, &self.report.name, bitrate / 1000, &values);
        let path = dir.join(format!("node{}-{}.dcf", self.node, self.report.name));
        std::fs::write(&path, text)
            .map_err(|e| self.failed(Step::Dcf, None, None, None, format!("writing {}: {e}", path.display())))?;
        Ok(path)
    }

    async fn run(&mut self, p: &DrivePlan, config: &Config, opts: &Options) -> Result<(), Outcome> {
        let id = &config.identity;
        // NMT first: a drive left in Stopped answers no SDO and would look absent.
        if let Err(e) = self.h.nmt(NmtCommand::PreOperational, Some(self.node)).await {
            return Err(Outcome::Failed(self.failed(Step::PreOperational, None, None, Some(&e), e.to_string())));
        }
        let t0 = tokio::time::Instant::now();
        let vendor = self.h.read(self.node, objects::VENDOR_ID, DataType::Unsigned32).await;
        if let Some(tx) = self.first_round_trip.take() {
            // An unanswered read measured nothing: the others start at once.
            let _ = tx.send(Some(if vendor.is_ok() { t0.elapsed() } else { std::time::Duration::ZERO }));
        }
        let vendor = match vendor {
            Ok(v) => v,
            Err(RequestError::Sdo(crate::canopen::sdo::SdoError::Timeout { .. })) => {
                return Err(Outcome::Absent(format!("node {} does not answer SDO (0x1018:01)", self.node)));
            }
            Err(e) => {
                let m = format!("reading the identity: {e}");
                return Err(Outcome::Failed(self.failed(Step::Identity, Some(objects::VENDOR_ID), None, Some(&e), m)));
            }
        };
        let product = match self.h.read(self.node, objects::PRODUCT_CODE, DataType::Unsigned32).await {
            Ok(p) => p,
            Err(e) => {
                let m = format!("reading {}: {e}", objects::PRODUCT_CODE);
                return Err(Outcome::Failed(self.failed(
                    Step::Identity,
                    Some(objects::PRODUCT_CODE),
                    None,
                    Some(&e),
                    m,
                )));
            }
        };
        if !holds(objects::VENDOR_ID, &vendor, &Value::Unsigned(u64::from(id.vendor_id)))
            || !holds(objects::PRODUCT_CODE, &product, &Value::Unsigned(u64::from(id.product_code)))
        {
            return Err(Outcome::WrongIdentity(format!(
                "vendor 0x{:08X}, product 0x{:08X}; the configuration expects vendor 0x{:08X}, product 0x{:08X}: nothing was written",
                vendor.as_i128().unwrap_or(0),
                product.as_i128().unwrap_or(0),
                id.vendor_id,
                id.product_code
            )));
        }
        self.stopped(opts, "before anything was written", false)?;
        self.power_stage_off().await.map_err(Outcome::Failed)?;
        for prm in &p.params {
            self.stopped(opts, &format!("before {} ({})", prm.object, prm.what), true)?;
            self.ensure(prm.object, &prm.value, prm.what).await.map_err(Outcome::Failed)?;
        }
        for &(at, cob) in &p.disabled {
            let current = match self.read(at).await {
                Ok(c) => c,
                Err(e) => {
                    return Err(Outcome::Failed(self.failed(
                        Step::Read,
                        Some(at),
                        None,
                        Some(&e),
                        format!("reading {at}: {e}"),
                    )));
                }
            };
            let invalid = current.as_i128().unwrap_or(0) & 0x8000_0000 != 0;
            if invalid {
                self.report.unchanged += 1;
            } else {
                self.ensure(at, &Value::Unsigned(u64::from(cob)), "PDO switched off").await.map_err(Outcome::Failed)?;
            }
        }
        for pdo in &p.pdos {
            self.stopped(opts, "before the PDO mappings", true)?;
            self.pdo(pdo).await.map_err(Outcome::Failed)?;
        }
        let mut expected: Vec<(ObjectIndex, Value)> = p.params.iter().map(|x| (x.object, x.value.clone())).collect();
        for pdo in &p.pdos {
            expected.extend(pdo.final_values());
        }
        self.verify(&expected).await.map_err(Outcome::Failed)?;
        if opts.store {
            self.stopped(opts, "before the store", true)?;
            let save = Value::Unsigned(objects::SAVE);
            if let Err(e) = self.write(objects::STORE_ALL, &save).await {
                let m = format!("storing (0x1010:01 = \"save\"): {e}");
                return Err(Outcome::Failed(self.failed(
                    Step::Store,
                    Some(objects::STORE_ALL),
                    Some(&save),
                    Some(&e),
                    m,
                )));
            }
            self.report.stored = true;
        }
        if let Some(dir) = &opts.dcf_out {
            self.report.dcf = Some(self.dcf(dir, config.bus.bitrate).await.map_err(Outcome::Failed)?);
        }
        Ok(())
    }
}

/// Commissions the drives of `nodes` (all configured drives when empty), concurrently.
pub async fn commission(
    h: &BusHandle,
    config: &Config,
    od: &Arc<ObjectDictionary>,
    opts: &Options,
    nodes: &[NodeId],
) -> Result<Report, super::plan::PlanError> {
    let mut plans = Vec::new();
    for d in &config.drives {
        if nodes.is_empty() || nodes.contains(&d.node_id) {
            plans.push(plan(config, od, d)?);
        }
    }
    // No gain reaches a drive before a simulation of its own sampled loops has shown the
    // set sound (the gains are the same for every drive: one check).
    // It takes a few hundred ms of CPU: off the runtime, so signals and the bus driver
    // are served meanwhile.
    let check = {
        let (config, od) = (config.clone(), od.clone());
        tokio::task::spawn_blocking(move || crate::sim::check::check(&config, &od))
            .await
            .expect("the gain check does not panic")
            .map_err(super::plan::PlanError::Gains)?
    };
    let mut unchecked = None;
    if !check.pass() {
        let failures = check.failures();
        if !opts.accept_unchecked_gains {
            tracing::error!("the gain check refuses the gain set: {}", failures.join("; "));
            let drives = plans
                .iter()
                .map(|p| DriveReport {
                    node: p.node,
                    name: p.name.clone(),
                    outcome: Outcome::GainsRefused(failures.clone()),
                    written: 0,
                    unchanged: 0,
                    verified: 0,
                    stored: false,
                    dcf: None,
                })
                .collect();
            return Ok(Report { drives, gain_check: Some(check), unchecked_gains_written: None });
        }
        tracing::warn!("writing gains that fail the gain check (--accept-unchecked-gains): {}", failures.join("; "));
        unchecked = Some(failures);
    }
    if let Some(dir) = &opts.dcf_out {
        let _ = std::fs::create_dir_all(dir);
    }
    // The stagger: every drive's chain runs at once, one SDO request in flight per drive.
    // Started together, chains of identical steps lock into step, and every round trip of
    // one drive then waits behind a frame of another (measured with `bench commission`:
    // two drives 1.17 x the lower bound, exactly one frame more per round trip). So drive
    // k of n starts k/n of the first drive's first round trip later, and their frames fall
    // into each other's waits for the drive. It costs at most one round trip.
    let n = plans.len();
    let pace = Arc::new(Pace::new(n));
    let (rt_tx, rt_rx) = tokio::sync::watch::channel(None::<std::time::Duration>);
    let mut rt_tx = Some(rt_tx);
    let jobs = plans.into_iter().enumerate().map(|(k, p)| {
        let (h, od, config, opts, pace) = (h.clone(), Arc::clone(od), config.clone(), opts.clone(), Arc::clone(&pace));
        let first_round_trip = rt_tx.take();
        let mut rt_rx = rt_rx.clone();
        tokio::spawn(async move {
            let done = PaceDone(Arc::clone(&pace), k);
            if k > 0 {
                // Drive 0 gone before it measured (the sender dropped): start at once.
                let rt = rt_rx.wait_for(Option::is_some).await.map(|v| v.unwrap_or_default()).unwrap_or_default();
                let (k, n) = (u32::try_from(k), u32::try_from(n));
                let (k, n) = (k.expect("drives have node ids 1..=127"), n.expect("likewise"));
                tokio::time::sleep(rt * k / n).await;
            }
            let report = DriveReport {
                node: p.node,
                name: p.name.clone(),
                outcome: Outcome::Ok,
                written: 0,
                unchanged: 0,
                verified: 0,
                stored: false,
                dcf: None,
            };
            let mut job = DriveJob { h: &h, od: &od, node: p.node, slot: k, pace: &pace, report, first_round_trip };
            let t0 = tokio::time::Instant::now();
            tracing::info!(node = %p.node, drive = %p.name, "node {} ({}): commissioning", p.node, p.name);
            let result = job.run(&p, &config, &opts).await;
            drop(done);
            match result {
                Err(outcome @ Outcome::Interrupted(_)) => {
                    // Said once, by the report; the log says where it stood.
                    let (w, n, name) = (job.report.written, p.node, &p.name);
                    tracing::warn!(node = %n, drive = %name, "node {n} ({name}): commissioning interrupted after {w} write(s)");
                    job.report.outcome = outcome;
                }
                Err(outcome) => {
                    tracing::error!(node = %p.node, drive = %p.name, "node {} ({}): commissioning: {outcome}", p.node, p.name);
                    job.report.outcome = outcome;
                }
                Ok(()) => {
                    let r = &job.report;
                    tracing::info!(
                        node = %p.node,
                        drive = %p.name,
                        "node {} ({}): commissioned in {} ms: {} written, {} unchanged, {} verified{}",
                        p.node,
                        p.name,
                        t0.elapsed().as_millis(),
                        r.written,
                        r.unchanged,
                        r.verified,
                        if r.stored { ", stored" } else { "" }
                    );
                }
            }
            job.report
        })
    });
    let jobs: Vec<_> = jobs.collect();
    let mut drives = Vec::new();
    for j in jobs {
        drives.push(j.await.expect("commissioning task"));
    }
    Ok(Report { drives, gain_check: Some(check), unchecked_gains_written: unchecked })
}

#[cfg(test)]
mod pace_tests {
    use super::*;
    use std::time::Duration;

    /// A drive runs at most `PACE_SLACK` requests ahead of the slowest one still
    /// commissioning; once that one is done (or its job is dropped), nothing holds it.
    #[tokio::test(start_paused = true)]
    async fn a_drive_waits_for_the_slowest_and_not_for_one_that_is_gone() {
        let pace = Arc::new(Pace::new(2));
        for _ in 0..=PACE_SLACK {
            pace.turn(0).await;
        }
        let ahead = {
            let p = Arc::clone(&pace);
            tokio::spawn(async move { p.turn(0).await })
        };
        tokio::time::sleep(Duration::from_millis(10)).await;
        assert!(!ahead.is_finished(), "drive 0 is {} requests ahead", PACE_SLACK + 1);
        pace.turn(1).await;
        tokio::time::timeout(Duration::from_millis(10), ahead).await.expect("released by drive 1's request").unwrap();
        // Drive 1's job ends (here: its guard dropped): drive 0 runs on alone.
        drop(PaceDone(Arc::clone(&pace), 1));
        for _ in 0..10 {
            tokio::time::timeout(Duration::from_millis(10), pace.turn(0))
                .await
                .expect("not held by a drive that is gone");
        }
    }
}
