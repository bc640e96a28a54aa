//! Step-by-step procedures on one drive over SDO (CiA 402 enable, homing), each with a
//! deadline and a message that says where it stuck; and running one on every drive.

use std::future::Future;
use std::time::Duration;

use tokio::time::Instant;

use crate::bus::BusHandle;
use crate::canopen::{NodeId, ObjectIndex};
use crate::cia402::{State, controlword as cw, statusword as sw};
use crate::od::{DataType, Value};

/// Runs `f` on every node concurrently; all errors, joined.
pub async fn on_all<F, Fut>(nodes: &[NodeId], f: F) -> Result<(), String>
where
    F: Fn(NodeId) -> Fut,
    Fut: Future<Output = Result<(), String>> + Send + 'static,
{
    let tasks: Vec<_> = nodes.iter().map(|&n| tokio::spawn(f(n))).collect();
    let mut errors = Vec::new();
    for t in tasks {
        match t.await {
            Ok(Ok(())) => {}
            Ok(Err(e)) => errors.push(e),
            Err(e) => errors.push(format!("a drive task failed: {e}")),
        }
    }
    if errors.is_empty() { Ok(()) } else { Err(errors.join("; ")) }
}

async fn write(h: &BusHandle, n: NodeId, o: ObjectIndex, v: Value, t: DataType) -> Result<(), String> {
    h.write(n, o, &v, t).await.map_err(|e| format!("node {n}: {e}"))
}

async fn controlword(h: &BusHandle, n: NodeId, word: u16) -> Result<(), String> {
    write(h, n, ObjectIndex::new(0x6040, 0), Value::Unsigned(word.into()), DataType::Unsigned16).await
}

async fn statusword(h: &BusHandle, n: NodeId) -> Result<u16, String> {
    let v = h.read(n, ObjectIndex::new(0x6041, 0), DataType::Unsigned16).await.map_err(|e| format!("node {n}: {e}"))?;
    Ok(v.as_i128().unwrap_or(0) as u16)
}

/// Takes one drive to operation enabled over SDO, step by step, within `timeout`.
pub async fn enable_drive(h: &BusHandle, node: NodeId, timeout: Duration) -> Result<(), String> {
    let deadline = Instant::now() + timeout;
    let mut last = None;
    loop {
        let word = statusword(h, node).await?;
        let state = State::from_statusword(word);
        if state == State::OperationEnabled {
            return Ok(());
        }
        if Instant::now() >= deadline {
            let tried = last.map(|c: u16| format!("; last controlword 0x{c:04X}")).unwrap_or_default();
            let hint = if state == State::Fault { ": the fault does not clear on reset" } else { "" };
            return Err(format!(
                "node {node} is still {state} (statusword 0x{word:04X}) after {timeout:?}{tried}{hint}"
            ));
        }
        if let Some(c) = state.next_command_towards(State::OperationEnabled) {
            // A fault reset is an edge: the bit must be low first.
            if c == cw::FAULT_RESET_CMD {
                controlword(h, node, 0).await?;
            }
            controlword(h, node, c).await?;
            last = Some(c);
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// Homing with method 35 (the present position becomes zero), then back to profile
/// position mode.
pub async fn home_drive(h: &BusHandle, n: NodeId, timeout: Duration) -> Result<(), String> {
    let at = ObjectIndex::new;
    write(h, n, at(0x6060, 0), Value::Signed(6), DataType::Integer8).await?;
    write(h, n, at(0x6098, 0), Value::Signed(35), DataType::Integer8).await?;
    controlword(h, n, cw::ENABLE_OPERATION_CMD).await?;
    // Bit 4 starts homing in mode 6.
    controlword(h, n, cw::ENABLE_OPERATION_CMD | cw::NEW_SET_POINT).await?;
    let deadline = Instant::now() + timeout;
    loop {
        let word = statusword(h, n).await?;
        if word & sw::BIT13 != 0 {
            return Err(format!("node {n}: homing error (statusword 0x{word:04X})"));
        }
        if word & sw::BIT12 != 0 {
            break;
        }
        if Instant::now() >= deadline {
            return Err(format!("node {n}: homing not attained within {timeout:?}"));
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    controlword(h, n, cw::ENABLE_OPERATION_CMD).await?;
    write(h, n, at(0x6060, 0), Value::Signed(1), DataType::Integer8).await
}
