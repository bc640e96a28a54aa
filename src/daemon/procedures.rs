//! The shell that runs the CiA 402 procedures (`cia402::enable`, `cia402::homing`) on a
//! drive over SDO: it reads, writes and waits; the state machines decide. And running one
//! on every drive at once.

use std::future::Future;

use tokio::time::Instant;

use crate::bus::{BusHandle, RequestError};
use crate::canopen::{NodeId, ObjectIndex};
use crate::cia402::enable::POLL;
use crate::cia402::{EnableStep, Enabler, Homing, HomingStep};
use crate::od::{DataType, Value};

use crate::od::objects::{
    CONTROLWORD, HOME_POSITION, HOMING_METHOD, MODES_OF_OPERATION as MODE, POSITION_ACTUAL, STATUSWORD,
};

pub use super::failure::{ProcedureError, ProcedureErrors};

/// Runs `f` on every node concurrently; all errors, together, in the order of `nodes`.
/// The per-drive tasks live in a `JoinSet`: dropping this future (an E-stop aborting the
/// job that awaits it) aborts every one of them, so no drive's procedure outlives it.
pub async fn on_all<F, Fut>(nodes: &[NodeId], f: F) -> Result<(), ProcedureErrors>
where
    F: Fn(NodeId) -> Fut,
    Fut: Future<Output = Result<(), ProcedureError>> + Send + 'static,
{
    let mut tasks = tokio::task::JoinSet::new();
    for (i, &n) in nodes.iter().enumerate() {
        let fut = f(n);
        tasks.spawn(async move { (i, fut.await) });
    }
    let mut errors = Vec::new();
    while let Some(joined) = tasks.join_next().await {
        match joined {
            Ok((_, Ok(()))) => {}
            Ok((i, Err(e))) => errors.push((i, e)),
            Err(e) => panic!("a drive procedure task failed: {e}"),
        }
    }
    errors.sort_by_key(|(i, _)| *i);
    if errors.is_empty() { Ok(()) } else { Err(ProcedureErrors(errors.into_iter().map(|(_, e)| e).collect())) }
}

async fn statusword(h: &BusHandle, node: NodeId) -> Result<u16, RequestError> {
    Ok(h.read(node, STATUSWORD, DataType::Unsigned16).await?.as_u16().unwrap_or(0))
}

async fn controlword(h: &BusHandle, node: NodeId, word: u16) -> Result<(), RequestError> {
    h.write(node, CONTROLWORD, &Value::Unsigned(word.into()), DataType::Unsigned16).await
}

fn now() -> std::time::Instant {
    Instant::now().into_std()
}

/// Takes one drive to the power state `machine` aims at, within its timeout.
pub async fn run_enabler(h: &BusHandle, node: NodeId, mut machine: Enabler) -> Result<(), ProcedureError> {
    let sdo = |error| ProcedureError::Sdo { node, error };
    loop {
        let word = statusword(h, node).await.map_err(sdo)?;
        match machine.next(word, now()) {
            EnableStep::Done => return Ok(()),
            EnableStep::Failed(error) => return Err(ProcedureError::Enable { node, error }),
            EnableStep::Wait => {}
            EnableStep::Write(words) => {
                for w in words {
                    controlword(h, node, w).await.map_err(sdo)?;
                }
            }
        }
        tokio::time::sleep(POLL).await;
    }
}

/// Takes one drive to operation enabled over SDO, within `timeout`.
pub async fn enable_drive(h: &BusHandle, node: NodeId, timeout: std::time::Duration) -> Result<(), ProcedureError> {
    run_enabler(h, node, Enabler::enable(now(), timeout)).await
}

/// What a procedure cut short by an E-stop may have left on a drive, put back before it
/// is enabled again: its mode of operation (a homing stopped mid-way leaves 0x6060 at
/// homing, where the next set-point's bit 4 would home the drive again, its present
/// position becoming zero, and bit 12 would read "homing attained", not a set-point
/// acknowledge) and the home position 0x2081 (a re-reference stopped mid-way leaves its
/// counts there for the next homing).
pub async fn restore_operation(h: &BusHandle, node: NodeId, mode: i8) -> Result<(), ProcedureError> {
    for (object, value, t) in restore_writes(mode) {
        h.write(node, object, &value, t).await.map_err(|error| ProcedureError::Sdo { node, error })?;
    }
    Ok(())
}

/// The writes of `restore_operation`, in order (the world simulation runs them too).
pub fn restore_writes(mode: i8) -> [(ObjectIndex, Value, DataType); 2] {
    [(HOME_POSITION, Value::Signed(0), DataType::Integer32), (MODE, Value::Signed(mode.into()), DataType::Integer8)]
}

/// Homing with method 35 on one drive; whatever happens, the mode goes back to
/// `restore_mode`.
pub async fn home_drive(
    h: &BusHandle,
    node: NodeId,
    timeout: std::time::Duration,
    restore_mode: i8,
) -> Result<(), ProcedureError> {
    let mut machine = Homing::then_mode(now(), timeout, restore_mode);
    let mut first_sdo_error = None;
    let mut polled = false;
    loop {
        let done = match machine.step() {
            HomingStep::Done => return Ok(()),
            HomingStep::Failed(error) => return Err(ProcedureError::Homing { node, error, sdo: first_sdo_error }),
            HomingStep::SetMode(m) => h.write(node, MODE, &Value::Signed(m.into()), DataType::Integer8).await,
            HomingStep::SetMethod(m) => {
                h.write(node, HOMING_METHOD, &Value::Signed(m.into()), DataType::Integer8).await
            }
            HomingStep::Controlword(w) => controlword(h, node, w).await,
            HomingStep::ReadStatusword => {
                if polled {
                    tokio::time::sleep(POLL).await;
                }
                polled = true;
                match statusword(h, node).await {
                    Ok(w) => {
                        machine.statusword(w, now());
                        continue;
                    }
                    Err(e) => Err(e),
                }
            }
        };
        match done {
            Ok(()) => machine.written(),
            Err(e) => {
                first_sdo_error.get_or_insert(e);
                machine.step_failed();
            }
        }
    }
}

/// Makes the drive's present position `counts` without motion: home position 0x2081 :=
/// counts, homing method 35 (the present position becomes the home position), 0x2081
/// back to 0 (so a later homing makes the present position zero again, as documented),
/// and the position actual value read back: it must be `counts`, to within one count.
pub async fn rereference_drive(
    h: &BusHandle,
    node: NodeId,
    counts: i32,
    timeout: std::time::Duration,
    restore_mode: i8,
) -> Result<(), ProcedureError> {
    let sdo = |error| ProcedureError::Sdo { node, error };
    h.write(node, HOME_POSITION, &Value::Signed(counts.into()), DataType::Integer32).await.map_err(sdo)?;
    let homed = home_drive(h, node, timeout, restore_mode).await;
    let back = h.write(node, HOME_POSITION, &Value::Signed(0), DataType::Integer32).await.map_err(sdo);
    homed?;
    back?;
    let actual = h.read(node, POSITION_ACTUAL, DataType::Integer32).await.map_err(sdo)?;
    // Out of i64's range is a mismatch all the same: saturated, the check below fails.
    let actual = actual.as_i128().map_or(i64::MAX, |v| i64::try_from(v).unwrap_or(i64::MAX));
    if (actual - i64::from(counts)).abs() > 1 {
        return Err(ProcedureError::Reference { node, wanted: counts, actual });
    }
    Ok(())
}
