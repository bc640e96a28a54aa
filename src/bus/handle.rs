//! `BusHandle`: what the rest of morphd uses to talk over a bus. Cheap to clone; every
//! call is a message to the bus's driver task.

use std::time::Duration;

use tokio::sync::{mpsc, oneshot};

use super::driver::{Command, Tapped};
use crate::canopen::heartbeat::HeartbeatRule;
use crate::canopen::master::MasterEvent;
use crate::canopen::nmt::NmtCommand;
use crate::canopen::sdo::{SdoError, SdoReply, SdoRequest};
use crate::canopen::{Frame, NodeId, ObjectIndex};
use crate::od::{DataType, Entry, LimitError, Value, ValueError};

/// Why a request through the handle failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RequestError {
    #[error(transparent)]
    Sdo(#[from] SdoError),
    #[error("node {node}, {object}: {cause}")]
    Value { node: NodeId, object: ObjectIndex, cause: ValueError },
    #[error("node {node}: refused before sending: {cause}")]
    Refused { node: NodeId, cause: LimitError },
    #[error("node {node}, {object}: {what} is not readable ({access})")]
    Access { node: NodeId, object: ObjectIndex, what: String, access: &'static str },
    #[error("bus {bus} is down ({reason}): nothing was sent")]
    BusDown { bus: String, reason: String },
    #[error("the bus driver has stopped")]
    Closed,
}

#[derive(Debug, Clone)]
pub struct BusHandle {
    tx: mpsc::UnboundedSender<Command>,
    name: String,
    stats: super::stats::SharedCounters,
}

impl BusHandle {
    pub(crate) fn new(tx: mpsc::UnboundedSender<Command>, name: String, stats: super::stats::SharedCounters) -> Self {
        BusHandle { tx, name, stats }
    }

    /// What the driver has counted so far (frames, SDO, SYNC), for `/metrics`.
    pub fn counters(&self) -> super::stats::BusCounters {
        self.stats.lock().expect("stats").clone()
    }

    /// The bus's name (`mem`, `can0`, ...).
    pub fn name(&self) -> &str {
        &self.name
    }

    fn command(&self, c: Command) -> Result<(), RequestError> {
        self.tx.send(c).map_err(|_| RequestError::Closed)
    }

    async fn sdo(&self, node: NodeId, request: SdoRequest) -> Result<SdoReply, RequestError> {
        let (reply, rx) = oneshot::channel();
        self.command(Command::Sdo { node, request, reply })?;
        rx.await.map_err(|_| RequestError::Closed)?
    }

    /// Raw SDO upload.
    pub async fn upload(&self, node: NodeId, object: ObjectIndex) -> Result<Vec<u8>, RequestError> {
        match self.sdo(node, SdoRequest::Upload(object)).await? {
            SdoReply::Uploaded(data) => Ok(data),
            SdoReply::Downloaded => unreachable!("an upload completes with data"),
        }
    }

    /// Raw SDO block upload (CRC checked).
    pub async fn upload_block(&self, node: NodeId, object: ObjectIndex) -> Result<Vec<u8>, RequestError> {
        match self.sdo(node, SdoRequest::BlockUpload(object)).await? {
            SdoReply::Uploaded(data) => Ok(data),
            SdoReply::Downloaded => unreachable!("an upload completes with data"),
        }
    }

    /// Raw SDO block download (CRC checked).
    pub async fn download_block(&self, node: NodeId, object: ObjectIndex, data: Vec<u8>) -> Result<(), RequestError> {
        self.sdo(node, SdoRequest::BlockDownload(object, data)).await.map(|_| ())
    }

    /// Raw SDO download.
    pub async fn download(&self, node: NodeId, object: ObjectIndex, data: Vec<u8>) -> Result<(), RequestError> {
        self.sdo(node, SdoRequest::Download(object, data)).await.map(|_| ())
    }

    /// Reads a typed value. An unsized expedited reply (4 bytes) is cut to the type's size.
    pub async fn read(&self, node: NodeId, object: ObjectIndex, data_type: DataType) -> Result<Value, RequestError> {
        let mut data = self.upload(node, object).await?;
        if let Some(n) = data_type.size()
            && data.len() == 4
            && n < 4
        {
            data.truncate(n);
        }
        Value::from_bytes(data_type, &data).map_err(|cause| RequestError::Value { node, object, cause })
    }

    /// Writes a value that must fit `data_type`; nothing is sent otherwise.
    pub async fn write(
        &self,
        node: NodeId,
        object: ObjectIndex,
        value: &Value,
        data_type: DataType,
    ) -> Result<(), RequestError> {
        let data = value.to_bytes(data_type).map_err(|cause| RequestError::Value { node, object, cause })?;
        self.download(node, object, data).await
    }

    /// Opens or closes the power gate: while it is closed (an E-stop stands) no SDO
    /// download of a controlword that powers a drive is sent; each fails at once with
    /// `SdoError::Gated`, and so does any already waiting in the driver. Commands reach
    /// the driver in order, so frames sent after this call see the gate as set.
    pub fn set_power_gate(&self, open: bool) -> Result<(), RequestError> {
        self.command(Command::PowerGate(open))
    }

    /// Writes a value checked against its dictionary entry (type and limits) first.
    pub async fn write_entry(&self, node: NodeId, entry: &Entry, value: &Value) -> Result<(), RequestError> {
        entry.check(value, Some(node.get())).map_err(|cause| RequestError::Refused { node, cause })?;
        self.write(node, entry.index, value, entry.data_type).await
    }

    /// Reads a value typed by its dictionary entry.
    pub async fn read_entry(&self, node: NodeId, entry: &Entry) -> Result<Value, RequestError> {
        if !entry.access.readable() {
            return Err(RequestError::Access {
                node,
                object: entry.index,
                what: entry.name.clone(),
                access: entry.access.as_str(),
            });
        }
        self.read(node, entry.index, entry.data_type).await
    }

    /// Sends frames back to back, in order; resolves once they are on the bus.
    pub async fn send(&self, frames: Vec<Frame>) -> Result<(), RequestError> {
        let (done, rx) = oneshot::channel();
        self.command(Command::Send { frames, done })?;
        rx.await.map_err(|_| RequestError::Closed)?
    }

    pub async fn nmt(&self, command: NmtCommand, target: Option<NodeId>) -> Result<(), RequestError> {
        self.command(Command::Nmt { command, target })?;
        // Round-trip an empty batch so the NMT frame is on the bus when this returns.
        self.send(Vec::new()).await
    }

    pub fn watch_heartbeat(&self, node: NodeId, rule: HeartbeatRule) -> Result<(), RequestError> {
        self.command(Command::Watch { node, rule })
    }

    pub fn unwatch_heartbeat(&self, node: NodeId) -> Result<(), RequestError> {
        self.command(Command::Unwatch(node))
    }

    pub fn start_sync(&self, period: Duration) -> Result<(), RequestError> {
        self.command(Command::StartSync(period))
    }

    pub fn stop_sync(&self) -> Result<(), RequestError> {
        self.command(Command::StopSync)
    }

    /// The master's own heartbeat, as `node`, every `period`.
    pub fn start_heartbeat(&self, node: NodeId, period: Duration) -> Result<(), RequestError> {
        self.command(Command::StartHeartbeat { node, period })
    }

    pub fn stop_heartbeat(&self) -> Result<(), RequestError> {
        self.command(Command::StopHeartbeat)
    }

    /// Every event from now on (heartbeat, EMCY, TPDO, other traffic), none dropped.
    pub fn subscribe(&self) -> Result<mpsc::UnboundedReceiver<MasterEvent>, RequestError> {
        let (tx, rx) = mpsc::unbounded_channel();
        self.command(Command::Subscribe(tx))?;
        Ok(rx)
    }

    /// Every frame received and sent from now on, with wall-clock time, for recording.
    pub fn tap(&self) -> Result<mpsc::UnboundedReceiver<Tapped>, RequestError> {
        let (tx, rx) = mpsc::unbounded_channel();
        self.command(Command::Tap(tx))?;
        Ok(rx)
    }
}
