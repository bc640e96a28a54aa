//! One drive's identification session: what it changes on the drive (and gives back),
//! the recording from the tap, the guards, and the profiled moves.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use tokio::sync::mpsc::UnboundedReceiver;
use tokio::time::Instant;

use super::IdentifyError;
use crate::bus::driver::{TapDirection, Tapped};
use crate::bus::{BusHandle, RequestError};
use crate::canopen::nmt::NmtCommand;
use crate::canopen::pdo::{Direction, PdoConfig, PdoMap, Transmission};
use crate::canopen::{NodeId, ObjectIndex, cob};
use crate::cia402::{State, controlword as cw, statusword as sw};
use crate::config::{Config, DriveConfig};
use crate::ident::plan::{Leg, Options, Scale};
use crate::ident::{Phase, Sample};
use crate::od::objects::{
    self as o, CONTROLWORD, CURRENT_ACTUAL, MODES_OF_OPERATION as MODE, POSITION_ACTUAL, PROFILE_ACCELERATION,
    PROFILE_DECELERATION, PROFILE_VELOCITY, QUICK_STOP_DECELERATION, TARGET_POSITION, VELOCITY_ACTUAL,
};
use crate::od::{DataType, ObjectDictionary, Value};

/// The objects the session writes, read first and written back at the end, in order.
fn saved_objects() -> Vec<(ObjectIndex, DataType)> {
    let comm = o::TPDO_COMMUNICATION + 1;
    vec![
        (MODE, DataType::Integer8),
        (PROFILE_VELOCITY, DataType::Unsigned32),
        (PROFILE_ACCELERATION, DataType::Unsigned32),
        (PROFILE_DECELERATION, DataType::Unsigned32),
        (QUICK_STOP_DECELERATION, DataType::Unsigned32),
        (ObjectIndex::new(comm, o::PDO_TRANSMISSION), DataType::Unsigned8),
    ]
}

/// The share of the window at which the guard stops the drive.
const GUARD_SHARE: f64 = 0.9;

pub(super) struct Session<'a> {
    pub h: &'a BusHandle,
    pub node: NodeId,
    pub drive: &'a DriveConfig,
    opts: Options,
    stop: Arc<AtomicBool>,
    enable_timeout: Duration,
    /// The drive's configured travel in counts (what its software limits are).
    travel_counts: (f64, f64),
    counts_per_rev: f64,
    /// Skin mm per count on the scale the present move was planned with, and the move's
    /// profile velocity in counts/s.
    skin_mm_per_count: f64,
    profile_counts_s: f64,
    /// The quick stop deceleration the drive has now, and the configuration's.
    quick_stop_rpm_s: f64,
    configured_quick_stop: u32,
    saved: Vec<(ObjectIndex, DataType, Value)>,
    /// TPDO2 as found: COB-ID and mapping entries.
    tpdo2_cob: u32,
    tpdo2_map: Vec<u32>,
    enabled: bool,
    tap: UnboundedReceiver<Tapped>,
    tpdo1: PdoMap,
    tpdo2: PdoMap,
    // The recording.
    recording: bool,
    phase: Phase,
    leg: u32,
    t0: Option<Instant>,
    slot: Option<f64>,
    part1: Option<(f64, f64)>,
    part2: Option<f64>,
    samples: Vec<Sample>,
    lost: usize,
    status: u16,
    /// TPDO1s decoded so far.
    status_count: u64,
    skin0: f64,
    max_excursion: f64,
    peak_current: f64,
}

impl<'a> Session<'a> {
    /// Reads what it will change, maps TPDO2 (position, current at every SYNC) and starts
    /// the node (NMT operational).
    pub async fn open(
        h: &'a BusHandle,
        config: &Config,
        od: &Arc<ObjectDictionary>,
        drive: &'a DriveConfig,
        opts: &Options,
        stop: Arc<AtomicBool>,
    ) -> Result<Session<'a>, IdentifyError> {
        let node = drive.node_id;
        let sdo = |what| move |error| IdentifyError::Sdo { node, what, error };
        let mut saved = Vec::new();
        for (at, t) in saved_objects() {
            let v = h.read(node, at, t).await.map_err(sdo("reading what identification changes"))?;
            saved.push((at, t, v));
        }
        let comm = o::TPDO_COMMUNICATION + 1;
        let map_index = o::TPDO_MAPPING + 1;
        let read_u = |v: Value| v.as_i128().and_then(|v| u32::try_from(v).ok()).unwrap_or(0);
        let tpdo2_cob = read_u(
            h.read(node, ObjectIndex::new(comm, o::PDO_COB_ID), DataType::Unsigned32)
                .await
                .map_err(sdo("reading TPDO2's COB-ID"))?,
        );
        let count = read_u(
            h.read(node, ObjectIndex::new(map_index, 0), DataType::Unsigned8)
                .await
                .map_err(sdo("reading TPDO2's mapping"))?,
        );
        let mut tpdo2_map = Vec::new();
        for i in 0..count.min(8) as usize {
            let at = ObjectIndex::new(map_index, crate::canopen::pdo::mapping_sub(i));
            tpdo2_map
                .push(read_u(h.read(node, at, DataType::Unsigned32).await.map_err(sdo("reading TPDO2's mapping"))?));
        }
        let tpdo1 = crate::drive_plan::feedback_map(od).map_err(|e| IdentifyError::Refused {
            node,
            why: format!("the feedback TPDO cannot be mapped from the dictionary: {e}"),
        })?;
        let tpdo2_config = PdoConfig {
            direction: Direction::Tpdo,
            number: 2,
            cob_id: PdoConfig::default_cob_id(Direction::Tpdo, 2, node),
            transmission: Transmission::every_sync(1).expect("1 is in 1..=240"),
            inhibit_100us: None,
            map: PdoMap::from_od(od, &[POSITION_ACTUAL, CURRENT_ACTUAL]).map_err(|e| IdentifyError::Refused {
                node,
                why: format!("position and current cannot be mapped to a TPDO from the dictionary: {e}"),
            })?,
        };
        let tap = h.tap().map_err(|_| IdentifyError::Closed)?;
        let s = Session {
            h,
            node,
            drive,
            opts: *opts,
            stop,
            enable_timeout: config.supervision.enable_timeout,
            travel_counts: {
                let cpm = config.mechanism.counts_per_mm();
                ((drive.travel_min_mm * cpm).round(), (drive.travel_max_mm * cpm).round())
            },
            counts_per_rev: f64::from(config.mechanism.encoder_counts_per_rev),
            skin_mm_per_count: 1.0 / config.mechanism.counts_per_mm(),
            profile_counts_s: 0.0,
            quick_stop_rpm_s: f64::from(config.profile.quick_stop_deceleration_rpm_s),
            configured_quick_stop: config.profile.quick_stop_deceleration_rpm_s,
            saved,
            tpdo2_cob,
            tpdo2_map,
            enabled: false,
            tap,
            tpdo1,
            tpdo2: tpdo2_config.map.clone(),
            recording: false,
            phase: Phase::Probe,
            leg: 0,
            t0: None,
            slot: None,
            part1: None,
            part2: None,
            samples: Vec::new(),
            lost: 0,
            status: 0,
            status_count: 0,
            skin0: 0.0,
            max_excursion: 0.0,
            peak_current: 0.0,
        };
        h.nmt(NmtCommand::PreOperational, Some(node)).await.map_err(sdo("NMT pre-operational"))?;
        for (at, v, t) in tpdo2_config.writes().map_err(|e| IdentifyError::Refused { node, why: e.to_string() })? {
            s.write(at, v, t, "mapping TPDO2 (position, current)").await?;
        }
        h.nmt(NmtCommand::Start, Some(node)).await.map_err(sdo("NMT start"))?;
        Ok(s)
    }

    async fn write(&self, at: ObjectIndex, v: Value, t: DataType, what: &'static str) -> Result<(), IdentifyError> {
        let node = self.node;
        self.h.write(node, at, &v, t).await.map_err(|error| IdentifyError::Sdo { node, what, error })
    }

    /// Profile position mode, then operation enabled.
    pub async fn enable(&mut self) -> Result<(), IdentifyError> {
        self.write(MODE, Value::Signed(1), DataType::Integer8, "setting profile position mode").await?;
        self.enabled = true;
        crate::daemon::procedures::enable_drive(self.h, self.node, self.enable_timeout)
            .await
            .map_err(|error| IdentifyError::Procedure { node: self.node, error })
    }

    /// The index the next move's samples will carry.
    pub fn next_leg(&self) -> u32 {
        self.leg + 1
    }

    pub fn samples(&self) -> &[Sample] {
        &self.samples
    }

    pub fn start_skin_mm(&self) -> f64 {
        self.skin0
    }

    /// The largest skin excursion from the start (mm), the largest current (A), and the
    /// SYNCs with a TPDO missing.
    pub fn extremes(&self) -> (f64, f64, usize) {
        (self.max_excursion, self.peak_current, self.lost)
    }

    /// From now on samples are kept and guarded; the start is the first complete sample.
    pub async fn start_recording(&mut self) -> Result<(), IdentifyError> {
        // Frames from before (the enabling, the homing) are read first, unguarded.
        self.drain()?;
        self.recording = true;
        let waited = Duration::from_millis(500);
        let deadline = Instant::now() + waited;
        self.pump(deadline, |s| !s.samples.is_empty()).await.map_err(|e| match e {
            IdentifyError::LegTimeout { .. } => IdentifyError::NoFeedback { node: self.node, waited },
            e => e,
        })?;
        self.skin0 = self.samples[0].skin_mm;
        Ok(())
    }

    /// One profiled move: the target, the set-point handshake (bit 12 seen high in a
    /// TPDO sampled after bit 4 went high, then low after bit 4 went low), and the wait
    /// for target reached.
    pub async fn leg(&mut self, leg: &Leg, scale: &Scale) -> Result<(), IdentifyError> {
        self.phase = leg.phase;
        self.leg += 1;
        self.skin_mm_per_count = 1.0 / scale.counts(1.0);
        self.profile_counts_s = f64::from(leg.velocity_rpm) / 60.0 * scale.counts_per_rev;
        let start = self.samples.first().map_or(0.0, |s| s.counts);
        let from = self.samples.last().map_or(0.0, |s| s.counts);
        let target = self.checked_target(start + scale.counts(leg.skin_mm).round())?;
        let u32v = |v: u32| Value::Unsigned(u64::from(v));
        self.write(PROFILE_VELOCITY, u32v(leg.velocity_rpm), DataType::Unsigned32, "profile velocity").await?;
        self.write(PROFILE_ACCELERATION, u32v(leg.acceleration_rpm_s), DataType::Unsigned32, "profile acceleration")
            .await?;
        self.write(PROFILE_DECELERATION, u32v(leg.acceleration_rpm_s), DataType::Unsigned32, "profile deceleration")
            .await?;
        // A quick stop brakes at least 1.5 times as hard as the move accelerates (inside
        // the current bound the fast moves are planned for), so the guard's stop stays
        // inside the window at the fast moves' speeds too.
        let quick = leg.acceleration_rpm_s.saturating_mul(3) / 2;
        let quick = quick.max(self.configured_quick_stop);
        if f64::from(quick) != self.quick_stop_rpm_s {
            self.write(QUICK_STOP_DECELERATION, u32v(quick), DataType::Unsigned32, "quick stop deceleration").await?;
            self.quick_stop_rpm_s = f64::from(quick);
        }
        self.write(TARGET_POSITION, Value::Signed(i64::from(target)), DataType::Integer32, "target position").await?;
        let word = cw::ENABLE_OPERATION | 0x07 | cw::NEW_SET_POINT | cw::CHANGE_IMMEDIATELY;
        self.sdo_then(CONTROLWORD, u64::from(word), "new set-point").await?;
        let seen = self.status_count;
        let ack = Duration::from_millis(500);
        self.pump(Instant::now() + ack, |s| s.status_count > seen && s.status & sw::SET_POINT_ACKNOWLEDGE != 0)
            .await
            .map_err(|e| self.timeout_as(e, target, ack))?;
        self.sdo_then(CONTROLWORD, u64::from(cw::ENABLE_OPERATION | 0x07), "set-point handshake").await?;
        let seen = self.status_count;
        // The profile's time, thrice, and 2 s to settle.
        let counts_s = f64::from(leg.velocity_rpm) / 60.0 * scale.counts_per_rev;
        let accel_s = f64::from(leg.velocity_rpm) / f64::from(leg.acceleration_rpm_s.max(1));
        let expected = ((f64::from(target) - from).abs() / counts_s.max(1.0) + 2.0 * accel_s).min(60.0);
        let timeout = Duration::from_secs_f64(3.0 * expected) + Duration::from_secs(2);
        self.pump(Instant::now() + timeout, |s| {
            s.status_count > seen && s.status & sw::SET_POINT_ACKNOWLEDGE == 0 && s.status & sw::TARGET_REACHED != 0
        })
        .await
        .map_err(|e| self.timeout_as(e, target, timeout))
    }

    /// A move's target, checked before it is sent: inside the drive's configured travel
    /// (its software limits, in counts of the configured pitch).
    fn checked_target(&self, counts: f64) -> Result<i32, IdentifyError> {
        let (lo, hi) = self.travel_counts;
        if !(counts.is_finite() && (lo..=hi).contains(&counts)) {
            return Err(IdentifyError::Guard {
                node: self.node,
                why: format!(
                    "a move's target of {counts} counts is outside the drive's travel {lo} .. {hi} counts: nothing was sent"
                ),
            });
        }
        #[allow(
            clippy::cast_possible_truncation,
            reason = "whole, and inside the travel, which fits i32: checked above"
        )]
        Ok(counts as i32)
    }

    fn timeout_as(&self, e: IdentifyError, target: i32, timeout: Duration) -> IdentifyError {
        match e {
            IdentifyError::LegTimeout { .. } => {
                IdentifyError::LegTimeout { node: self.node, target, timeout, statusword: self.status }
            }
            e => e,
        }
    }

    /// Writes an object over SDO and reads the tap up to the drive's answer, so every TPDO
    /// taken after this was sampled after the drive applied the write.
    async fn sdo_then(&mut self, at: ObjectIndex, v: u64, what: &'static str) -> Result<(), IdentifyError> {
        self.write(at, Value::Unsigned(v), DataType::Unsigned16, what).await?;
        self.drain()
    }

    /// Takes every frame tapped so far. The driver taps a received frame before it
    /// completes the request it answers, so after an SDO transfer returns this has read
    /// the answer and everything before it.
    fn drain(&mut self) -> Result<(), IdentifyError> {
        while let Ok(t) = self.tap.try_recv() {
            self.take(t)?;
        }
        Ok(())
    }

    /// Takes tapped frames until `done`, the deadline (`LegTimeout`, filled in by the
    /// caller), a guard, or a stop signal.
    async fn pump(&mut self, deadline: Instant, done: impl Fn(&Self) -> bool) -> Result<(), IdentifyError> {
        loop {
            if self.stop.load(Ordering::SeqCst) {
                return Err(IdentifyError::Interrupted { node: self.node });
            }
            if done(self) {
                return Ok(());
            }
            match tokio::time::timeout_at(deadline, self.tap.recv()).await {
                Err(_) => {
                    return Err(IdentifyError::LegTimeout {
                        node: self.node,
                        target: 0,
                        timeout: Duration::ZERO,
                        statusword: self.status,
                    });
                }
                Ok(None) => return Err(IdentifyError::Closed),
                Ok(Some(t)) => self.take(t)?,
            }
        }
    }

    fn take(&mut self, t: Tapped) -> Result<(), IdentifyError> {
        let Some(f) = t.canopen() else { return Ok(()) };
        let id = f.raw_id();
        let node = self.node;
        match t.direction {
            TapDirection::Tx if id == cob::SYNC => {
                self.close_slot();
                let t0 = *self.t0.get_or_insert(t.at);
                self.slot = Some(t.at.duration_since(t0).as_secs_f64());
            }
            TapDirection::Rx if id == cob::tpdo(1, node).raw() => {
                let values = self.tpdo1.decode(f.data()).map_err(|e| IdentifyError::Guard {
                    node,
                    why: format!("its feedback TPDO does not decode ({e}): the drive's mapping is not the plan's"),
                })?;
                let int = |i: usize| values.get(i).and_then(|(_, v)| v.as_i128()).unwrap_or(0);
                // The mapping's types: UNSIGNED16, INTEGER32, INTEGER16.
                let num = |i: usize| i32::try_from(int(i)).map_or(f64::NAN, f64::from);
                self.status = u16::try_from(int(0)).unwrap_or(0);
                self.status_count += 1;
                let skin = self.drive.lvdt.displacement_mm(num(2));
                if self.enabled && self.recording {
                    let state = State::from_statusword(self.status);
                    if state != State::OperationEnabled {
                        return Err(IdentifyError::DriveStopped { node, statusword: self.status });
                    }
                }
                if self.recording {
                    self.part1 = Some((num(1), skin));
                    if self.samples.is_empty() {
                        self.skin0 = skin;
                    }
                    let away = (skin - self.skin0).abs();
                    self.max_excursion = self.max_excursion.max(away);
                    // Tripped before the window's edge by what the quick stop needs to brake
                    // from the present speed (and 3 ms of reaction), so the skin stays
                    // inside it; and at 90 % of it in any case (the moves go to 80 %).
                    let braking = self.braking_mm();
                    if (away + braking > self.opts.window_mm || away > GUARD_SHARE * self.opts.window_mm)
                        && !self.samples.is_empty()
                    {
                        return Err(IdentifyError::Guard {
                            node,
                            why: format!(
                                "the skin (LVDT) is {away:.3} mm from where it started and would brake {braking:.3} mm more: the window is {} mm (--window-mm)",
                                self.opts.window_mm
                            ),
                        });
                    }
                }
            }
            TapDirection::Rx if id == cob::tpdo(2, node).raw() && self.recording => {
                let values = self
                    .tpdo2
                    .decode(f.data())
                    .map_err(|e| IdentifyError::Guard { node, why: format!("its TPDO2 does not decode ({e})") })?;
                let milliamps = values.get(1).and_then(|(_, v)| v.as_i128()).and_then(|v| i16::try_from(v).ok());
                let amps = milliamps.map_or(f64::NAN, f64::from) / 1000.0;
                self.peak_current = self.peak_current.max(amps.abs());
                self.part2 = Some(amps);
                if amps.is_nan() || amps.abs() > self.opts.max_current_a {
                    return Err(IdentifyError::Guard {
                        node,
                        why: format!(
                            "its current {amps:.3} A passed the bound of {} A (--max-current-a)",
                            self.opts.max_current_a
                        ),
                    });
                }
            }
            _ => {}
        }
        if let (Some(t), Some((counts, skin)), Some(current)) = (self.slot, self.part1, self.part2)
            && self.recording
        {
            self.samples.push(Sample {
                t_s: t,
                phase: self.phase,
                leg: self.leg,
                counts,
                current_a: current,
                skin_mm: skin,
            });
            self.slot = None;
            self.part1 = None;
            self.part2 = None;
        }
        Ok(())
    }

    /// How far the skin goes before the drive stands after a quick stop now, mm: its
    /// speed braked at the quick stop deceleration, plus 3 ms at that speed. The speed is
    /// the larger of the encoder's over the last 10 samples through the scale the move was
    /// planned on, and the LVDT's over the last 50 (longer: the LVDT is noisy). The
    /// encoder's is taken at most 1.2 times the move's profile velocity, which the drive's
    /// profile does not pass: samples bunched by a stall (a simulated drive's thread that
    /// catches up) would otherwise show speeds the drive never had.
    fn braking_mm(&self) -> f64 {
        let n = self.samples.len();
        let rate = |back: usize, f: fn(&Sample) -> f64| {
            if n <= back {
                return 0.0;
            }
            let (a, b) = (&self.samples[n - 1 - back], &self.samples[n - 1]);
            let dt = b.t_s - a.t_s;
            if dt > 0.0 { ((f(b) - f(a)) / dt).abs() } else { 0.0 }
        };
        let counts_s = rate(10, |s| s.counts).min(1.2 * self.profile_counts_s);
        let skin_mm_s = (counts_s * self.skin_mm_per_count).max(rate(50, |s| s.skin_mm));
        let stop_s = counts_s / self.counts_per_rev * 60.0 / self.quick_stop_rpm_s.max(1.0);
        skin_mm_s * (0.5 * stop_s + 0.003)
    }

    fn close_slot(&mut self) {
        if self.slot.is_some() && self.recording {
            self.lost += 1;
        }
        self.part1 = None;
        self.part2 = None;
    }

    /// Stops (quick stop first if `failed` and the drive was enabled), disables, and
    /// gives back what the session changed; the node ends NMT pre-operational.
    pub async fn close(&mut self, failed: bool) -> Result<(), IdentifyError> {
        let node = self.node;
        let mut first: Option<IdentifyError> = None;
        let mut keep = |r: Result<(), IdentifyError>| {
            if let Err(e) = r {
                tracing::warn!("node {node}: putting the drive back: {e}");
                first.get_or_insert(e);
            }
        };
        if self.enabled {
            if failed {
                keep(
                    self.write(
                        CONTROLWORD,
                        Value::Unsigned(u64::from(cw::QUICK_STOP_CMD)),
                        DataType::Unsigned16,
                        "quick stop",
                    )
                    .await,
                );
                // Braking on the quick stop ramp, then power off.
                let deadline = Instant::now() + Duration::from_secs(2);
                while Instant::now() < deadline {
                    match self.h.read(node, VELOCITY_ACTUAL, DataType::Integer32).await {
                        Ok(v) if v.as_i128().is_some_and(|v| v.abs() < 5) => break,
                        Ok(_) => tokio::time::sleep(Duration::from_millis(10)).await,
                        Err(_) => break,
                    }
                }
                keep(
                    self.write(
                        CONTROLWORD,
                        Value::Unsigned(u64::from(cw::DISABLE_VOLTAGE)),
                        DataType::Unsigned16,
                        "disable voltage",
                    )
                    .await,
                );
            } else {
                keep(
                    self.write(CONTROLWORD, Value::Unsigned(u64::from(cw::SHUTDOWN)), DataType::Unsigned16, "shutdown")
                        .await,
                );
            }
            self.enabled = false;
        }
        let put_back = async {
            let sdo = |what| move |error: RequestError| IdentifyError::Sdo { node, what, error };
            self.h.nmt(NmtCommand::PreOperational, Some(node)).await.map_err(sdo("NMT pre-operational"))?;
            for (at, t, v) in self.saved.clone() {
                self.write(at, v, t, "putting back what identification changed").await?;
            }
            let comm = ObjectIndex::new(o::TPDO_COMMUNICATION + 1, o::PDO_COB_ID);
            let map = o::TPDO_MAPPING + 1;
            let u = |v: u64| Value::Unsigned(v);
            self.write(comm, u(u64::from(self.tpdo2_cob | 0x8000_0000)), DataType::Unsigned32, "TPDO2's COB-ID")
                .await?;
            self.write(ObjectIndex::new(map, 0), u(0), DataType::Unsigned8, "TPDO2's mapping").await?;
            for (i, &m) in self.tpdo2_map.iter().enumerate() {
                let at = ObjectIndex::new(map, crate::canopen::pdo::mapping_sub(i));
                self.write(at, u(u64::from(m)), DataType::Unsigned32, "TPDO2's mapping").await?;
            }
            self.write(
                ObjectIndex::new(map, 0),
                u(self.tpdo2_map.len() as u64),
                DataType::Unsigned8,
                "TPDO2's mapping",
            )
            .await?;
            self.write(comm, u(u64::from(self.tpdo2_cob)), DataType::Unsigned32, "TPDO2's COB-ID").await
        };
        keep(put_back.await);
        match first {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}
