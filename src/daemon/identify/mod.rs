//! The executor of `morphd identify`: runs `ident::plan` on one drive at a time over SDO,
//! records its feedback at every 1 ms SYNC from the bus driver's tap (TPDO1: statusword,
//! position, LVDT; a TPDO2 of its own: position, current), guards the window and the
//! current bound on every frame, and hands the recording to `ident::fit`. Whatever
//! happens (a guard, a stop signal, an SDO error), the drive is quick-stopped if it was
//! moving, disabled, and given back what the identification changed (mode, profile,
//! TPDO2, NMT pre-operational).

mod session;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use serde::Serialize;

use crate::bus::{BusHandle, RequestError};
use crate::canopen::NodeId;
use crate::cia402::statusword as sw;
use crate::config::{Config, DriveConfig};
use crate::ident::plan::{self, Options, PlanError, Scale};
use crate::ident::{DynamicFit, FitError, Known, Sample, StaticFit};
use crate::od::objects::{POSITION_ACTUAL, STATUSWORD};
use crate::od::{DataType, ObjectDictionary};

use super::procedures::ProcedureError;
use session::Session;

/// What the identification of one drive measured.
#[derive(Debug, Clone, Serialize)]
pub struct Identified {
    pub node: NodeId,
    pub name: String,
    /// Where it started: position actual (counts) and skin (LVDT, mm).
    pub start_counts: i32,
    pub start_skin_mm: f64,
    pub probe_pitch_mm_per_rev: f64,
    pub statics: StaticFit,
    pub dynamics: DynamicFit,
    /// The largest distance of the skin from its start and the largest current seen.
    pub max_excursion_mm: f64,
    pub peak_current_a: f64,
    /// SYNCs whose two TPDOs did not both arrive.
    pub lost_samples: usize,
    #[serde(skip)]
    pub samples: Vec<Sample>,
}

#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    #[error("node {node}: refused: {why}")]
    Refused { node: NodeId, why: String },
    #[error("node {node}: {what}: {error}")]
    Sdo { node: NodeId, what: &'static str, error: RequestError },
    #[error("node {node}: quick-stopped: {why}")]
    Guard { node: NodeId, why: String },
    #[error("node {node}: interrupted by a stop signal: the drive was quick-stopped and disabled")]
    Interrupted { node: NodeId },
    #[error(
        "node {node}: the drive left operation enabled by itself (statusword 0x{statusword:04X}, {:?}): a fault, a quick-stop input or another master",
        crate::cia402::State::from_statusword(*statusword)
    )]
    DriveStopped { node: NodeId, statusword: u16 },
    #[error("node {node}: {error}")]
    Fit { node: NodeId, error: FitError },
    #[error("node {node}: {error}")]
    Plan { node: NodeId, error: PlanError },
    #[error("node {node}: the move to {target} counts did not end within {timeout:?} (statusword 0x{statusword:04X})")]
    LegTimeout { node: NodeId, target: i32, timeout: Duration, statusword: u16 },
    #[error("node {node}: no feedback for {0:?}: is the drive NMT operational and the SYNC running?", .waited)]
    NoFeedback { node: NodeId, waited: Duration },
    #[error("node {node}: {error}")]
    Procedure { node: NodeId, error: ProcedureError },
    #[error("the bus driver has stopped")]
    Closed,
}

impl IdentifyError {
    pub fn node(&self) -> Option<NodeId> {
        match self {
            IdentifyError::Refused { node, .. }
            | IdentifyError::Sdo { node, .. }
            | IdentifyError::Guard { node, .. }
            | IdentifyError::Interrupted { node }
            | IdentifyError::DriveStopped { node, .. }
            | IdentifyError::Fit { node, .. }
            | IdentifyError::Plan { node, .. }
            | IdentifyError::LegTimeout { node, .. }
            | IdentifyError::NoFeedback { node, .. } => Some(*node),
            IdentifyError::Procedure { node, .. } => Some(*node),
            IdentifyError::Closed => None,
        }
    }
}

/// How identify treats a drive that is not referenced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Referencing {
    /// Refuse it (the default: a position that means nothing cannot be checked against
    /// the drive's travel).
    Require,
    /// Home it first (method 35: where it stands becomes zero).
    HomeHere,
}

/// The SYNC period of the recording.
pub const RECORD_PERIOD: Duration = Duration::from_millis(1);

/// Identifies one drive. The SYNC (1 ms) and the master heartbeat must be running.
pub async fn identify_drive(
    h: &BusHandle,
    config: &Config,
    od: &Arc<ObjectDictionary>,
    drive: &DriveConfig,
    opts: &Options,
    referencing: Referencing,
    stop: Arc<AtomicBool>,
) -> Result<Identified, IdentifyError> {
    let node = drive.node_id;
    let sdo = |what| move |error| IdentifyError::Sdo { node, what, error };
    let word = h.read(node, STATUSWORD, DataType::Unsigned16).await.map_err(sdo("reading the statusword"))?;
    let word = word.as_u16().unwrap_or(0);
    if word & sw::FAULT != 0 {
        return Err(IdentifyError::Refused {
            node,
            why: format!("in fault (statusword 0x{word:04X}): clear the fault first (`morphd run` resets it)"),
        });
    }
    if word & sw::HOME_REFERENCED == 0 && referencing == Referencing::Require {
        return Err(IdentifyError::Refused {
            node,
            why: format!(
                "not referenced (statusword 0x{word:04X}, bit 15 clear): home it first, or give --home to make where it stands its zero"
            ),
        });
    }
    let referenced = word & sw::HOME_REFERENCED != 0;
    if referenced {
        // Before anything is enabled: a drive that cannot move its window is left alone.
        check_travel(config, drive, position(h, node).await?, opts)?;
    }
    let mut s = Session::open(h, config, od, drive, opts, Arc::clone(&stop)).await?;
    // A stop signal ends the run wherever it is: between frames (the session's pump sees
    // it), and as much in the enabling, the homing or an SDO transfer, which no frame
    // interrupts (the run is dropped there, then the drive is stopped and given back).
    let result = tokio::select! {
        r = run(&mut s, config, opts, !referenced) => r,
        () = stop_signal(&stop) => Err(IdentifyError::Interrupted { node }),
    };
    let cleanup = s.close(result.is_err()).await;
    let identified = result?;
    cleanup?;
    Ok(identified)
}

async fn run(s: &mut Session<'_>, config: &Config, opts: &Options, home: bool) -> Result<Identified, IdentifyError> {
    let node = s.node;
    s.enable().await?;
    if home {
        super::procedures::home_drive(s.h, node, Duration::from_secs(10), 1)
            .await
            .map_err(|error| IdentifyError::Procedure { node, error })?;
        tracing::info!("node {node}: homed (method 35): where it stands is now 0");
    }
    let p0 = position(s.h, node).await?;
    check_travel(config, s.drive, p0, opts)?;
    s.start_recording().await?;
    let cpr = f64::from(config.mechanism.encoder_counts_per_rev);
    let km = config.sim.mechanism_stiffness_n_per_mm;
    let ks_guess = config.sim.skin_stiffness_n_per_mm;
    let plan_err = |error| IdentifyError::Plan { node, error };
    let fit_err = |error| IdentifyError::Fit { node, error };
    let divider = |ks: f64| if km > 0.0 { km / (km + ks) } else { 1.0 };
    let known = |velocity_rpm: u32, ks: f64| Known {
        torque_constant_nm_per_a: config.motor.torque_constant_nm_per_a,
        counts_per_rev: cpr,
        mechanism_stiffness_n_per_mm: km,
        skin_stiffness_n_per_mm: ks,
        slow_counts_s: f64::from(velocity_rpm) / 60.0 * cpr,
    };
    // The probe, on the configured pitch.
    let configured =
        Scale { pitch_mm_per_rev: config.mechanism.travel_mm_per_rev, divider: divider(ks_guess), counts_per_rev: cpr };
    let legs = plan::probe(opts, configured.pitch_mm_per_rev).map_err(plan_err)?;
    for leg in &legs {
        s.leg(leg, &configured).await?;
    }
    let probe_pitch =
        crate::ident::fit::probe_pitch(s.samples(), &known(legs[0].velocity_rpm, ks_guess)).map_err(fit_err)?;
    tracing::info!("node {node}: probe: pitch {probe_pitch:.4} mm/rev");
    // The slow moves, on the probe's pitch.
    let probed = Scale { pitch_mm_per_rev: probe_pitch, ..configured };
    let legs = plan::slow_moves(opts, probe_pitch).map_err(plan_err)?;
    for leg in &legs {
        s.leg(leg, &probed).await?;
    }
    let statics =
        crate::ident::fit::fit_static(s.samples(), &known(legs[0].velocity_rpm, ks_guess)).map_err(fit_err)?;
    tracing::info!(
        "node {node}: slow moves: pitch {:.4} mm/rev, skin {:.2} N/mm",
        statics.travel_mm_per_rev.value,
        statics.skin_stiffness_n_per_mm.value
    );
    let measured =
        Scale { pitch_mm_per_rev: statics.travel_mm_per_rev.value, divider: statics.divider, counts_per_rev: cpr };
    let ks = statics.skin_stiffness_n_per_mm.value;
    let gentle = plan::gentle_moves(opts, config, &measured, ks).map_err(plan_err)?;
    let from = s.next_leg();
    fast_stage(s, &gentle, &measured, 2).await?;
    let peak = s.samples().iter().filter(|x| x.leg >= from).map(|x| x.current_a.abs()).fold(0.0, f64::max);
    tracing::info!("node {node}: gentle fast moves: {peak:.3} A at most");
    let legs = plan::fast_moves(opts, config, &measured, ks, &gentle[0], peak).map_err(plan_err)?;
    fast_stage(s, &legs, &measured, 4).await?;
    let dynamics = crate::ident::fit::fit_dynamic(
        s.samples(),
        &known(legs[0].velocity_rpm, statics.skin_stiffness_n_per_mm.value),
        &statics,
    )
    .map_err(fit_err)?;
    tracing::info!("node {node}: fast moves: inertia {:.3e} kg m^2", dynamics.inertia_kg_m2.value);
    let (max_excursion_mm, peak_current_a, lost_samples) = s.extremes();
    Ok(Identified {
        node,
        name: s.drive.name.clone(),
        start_counts: p0,
        start_skin_mm: s.start_skin_mm(),
        probe_pitch_mm_per_rev: probe_pitch,
        statics,
        dynamics,
        max_excursion_mm,
        peak_current_a,
        lost_samples,
        samples: s.samples().to_vec(),
    })
}

/// Runs a stage of fast moves, again (up to three times in all) while fewer than `need`
/// of its moves were recorded without a hole the integrals cannot bridge (a host that
/// stalled for more than a few ms).
async fn fast_stage(s: &mut Session<'_>, legs: &[plan::Leg], scale: &Scale, need: usize) -> Result<(), IdentifyError> {
    for attempt in 1..=3 {
        let from = s.next_leg();
        for leg in legs {
            s.leg(leg, scale).await?;
        }
        let usable = crate::ident::fit::usable_moves(s.samples(), crate::ident::Phase::Dynamic, from);
        if usable >= need {
            return Ok(());
        }
        tracing::warn!(
            "node {}: {usable} of {} fast moves recorded without a hole in the feedback (attempt {attempt} of 3){}",
            s.node,
            legs.len(),
            if attempt < 3 { ": again" } else { "" }
        );
    }
    Ok(())
}

/// Resolves once `stop` is set (polled every 5 ms: the flag is all a signal handler sets).
async fn stop_signal(stop: &AtomicBool) {
    while !stop.load(std::sync::atomic::Ordering::SeqCst) {
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
}

async fn position(h: &BusHandle, node: NodeId) -> Result<i32, IdentifyError> {
    let p = h.read(node, POSITION_ACTUAL, DataType::Integer32).await.map_err(|error| IdentifyError::Sdo {
        node,
        what: "reading the position",
        error,
    })?;
    p.as_i128().and_then(|v| i32::try_from(v).ok()).ok_or_else(|| IdentifyError::Refused {
        node,
        why: format!("its position actual value {p:?} is not an INTEGER32"),
    })
}

/// The window, at twice its width in counts of the configured pitch (the true pitch is
/// not known yet), must lie inside the drive's configured travel.
fn check_travel(config: &Config, drive: &DriveConfig, p0: i32, opts: &Options) -> Result<(), IdentifyError> {
    let cpm = config.mechanism.counts_per_mm();
    let at_mm = f64::from(p0) / cpm;
    let margin = 2.0 * opts.window_mm;
    if at_mm - margin < drive.travel_min_mm || at_mm + margin > drive.travel_max_mm {
        return Err(IdentifyError::Refused {
            node: drive.node_id,
            why: format!(
                "outside its travel window: it stands at {at_mm:.3} mm ({p0} counts) and identification needs {margin:.2} mm either side inside the travel {} .. {} mm ([[drives]] travel_min_mm, travel_max_mm)",
                drive.travel_min_mm, drive.travel_max_mm
            ),
        });
    }
    Ok(())
}
