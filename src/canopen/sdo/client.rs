//! The SDO client of one node: expedited and segmented upload and download, each
//! reply matched to its request, a timeout that sends abort 0x05040000, and bounded
//! retries of reads. Sans-I/O: frames and `now` in, frames, completions and the next
//! deadline out.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use super::AbortCode;
use super::wire::{self, CS_ABORT, Payload, ServerCommand as Sc, TOGGLE, block};
use crate::canopen::frame::Frame;
use crate::canopen::{NodeId, ObjectIndex, cob};
use crate::od::objects::{CONTROLWORD, RESTORE_ALL, STORE_ALL};

/// Client settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SdoConfig {
    pub timeout: Duration,
    /// The timeout of a download to store (0x1010) or restore (0x1011) parameters, which a
    /// device confirms only once its non-volatile memory is written.
    pub store_timeout: Duration,
    /// Extra attempts for uploads (reads are idempotent; writes are never retried).
    pub upload_retries: u32,
    /// The largest segmented upload accepted, in bytes.
    pub max_upload: usize,
}

/// The default store timeout. ASSUMPTION: maxon's EPOS2 documents that 0x1010 writes to
/// EEPROM but not how long it takes; no EPOS2 figure was found. Devices that document it
/// take up to about 3 s (TR-Electronic's encoders: "approx. 3 s", off the bus meanwhile),
/// so 5 s; `[network] store_timeout_ms` sets it.
pub const STORE_TIMEOUT: Duration = Duration::from_secs(5);

impl SdoConfig {
    /// The timeout of `request`: the store timeout for a store or restore download.
    pub fn timeout_of(&self, request: &SdoRequest) -> Duration {
        match request {
            SdoRequest::Download(o, _) if [STORE_ALL.index, RESTORE_ALL.index].contains(&o.index) => {
                self.store_timeout.max(self.timeout)
            }
            _ => self.timeout,
        }
    }
}

impl Default for SdoConfig {
    fn default() -> Self {
        SdoConfig {
            timeout: Duration::from_millis(200),
            store_timeout: STORE_TIMEOUT,
            upload_retries: 2,
            max_upload: 1 << 20,
        }
    }
}

/// Identifies a request in its completion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct RequestId(pub u64);

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SdoRequest {
    Upload(ObjectIndex),
    Download(ObjectIndex, Vec<u8>),
    /// Block upload (CRC checked): for large objects.
    BlockUpload(ObjectIndex),
    /// Block download (CRC checked).
    BlockDownload(ObjectIndex, Vec<u8>),
}

impl SdoRequest {
    /// The controlword this request writes, if it downloads one that powers the drive
    /// (switch on, enable operation).
    pub fn powering_controlword(&self) -> Option<u16> {
        match self {
            SdoRequest::Download(o, data) | SdoRequest::BlockDownload(o, data) if *o == CONTROLWORD => {
                let word = u16::from_le_bytes([*data.first()?, *data.get(1).unwrap_or(&0)]);
                crate::cia402::Command::powers(word).then_some(word)
            }
            _ => None,
        }
    }

    pub fn object(&self) -> ObjectIndex {
        match self {
            SdoRequest::Upload(o)
            | SdoRequest::Download(o, _)
            | SdoRequest::BlockUpload(o)
            | SdoRequest::BlockDownload(o, _) => *o,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SdoReply {
    Uploaded(Vec<u8>),
    Downloaded,
}

/// Why a transfer failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SdoError {
    #[error("node {node}, {object}: the drive aborted the transfer with {code}")]
    Aborted { node: NodeId, object: ObjectIndex, code: AbortCode },
    #[error("node {node}, {object}: no answer within {timeout:?} after {attempts} attempt(s); abort 0x05040000 sent")]
    Timeout { node: NodeId, object: ObjectIndex, attempts: u32, timeout: Duration },
    #[error("node {node}, {object}: {detail}; abort {code} sent")]
    Protocol { node: NodeId, object: ObjectIndex, code: AbortCode, detail: String },
    /// Never sent: the controlword would power the drive while an E-stop stands.
    #[error(
        "node {node}, {object}: controlword 0x{word:04X} not sent: an E-stop stands, no drive is powered before a reset"
    )]
    Gated { node: NodeId, object: ObjectIndex, word: u16 },
    /// Never sent: more bytes than a transfer's 32-bit size field can announce.
    #[error("node {node}, {object}: {len} bytes are more than one SDO transfer carries (2^32 - 1); nothing was sent")]
    TooLarge { node: NodeId, object: ObjectIndex, len: usize },
}

/// A download's size field: `submit` has refused anything longer than 2^32 - 1 bytes.
fn size_of(data: &[u8]) -> u32 {
    u32::try_from(data.len()).expect("submit refuses downloads over 2^32 - 1 bytes")
}

impl SdoError {
    /// The abort code involved, whoever sent it.
    pub fn abort_code(&self) -> AbortCode {
        match self {
            SdoError::Aborted { code, .. } | SdoError::Protocol { code, .. } => *code,
            SdoError::Timeout { .. } => AbortCode::TIMEOUT,
            // Nothing went on the wire; this is the code a device gives for the same cause.
            SdoError::Gated { .. } => AbortCode::CANNOT_STORE_STATE,
            SdoError::TooLarge { .. } => AbortCode::LENGTH_TOO_HIGH,
        }
    }
}

/// A finished request.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SdoCompletion {
    pub id: RequestId,
    pub object: ObjectIndex,
    pub result: Result<SdoReply, SdoError>,
}

#[derive(Debug)]
enum State {
    UploadInitiate,
    UploadSegments {
        toggle: bool,
        buf: Vec<u8>,
        size: Option<usize>,
    },
    DownloadInitiate {
        expedited: bool,
    },
    /// Waiting for the acknowledgement of the segment that ends at `sent`.
    DownloadSegments {
        toggle: bool,
        sent: usize,
    },
    BlockDownloadInitiate,
    /// A sub-block is out; waiting for its acknowledgement. `acked`: bytes confirmed.
    BlockDownloadSub {
        acked: usize,
        sent: usize,
    },
    BlockDownloadEnd,
    BlockUploadInitiate,
    BlockUploadSub {
        rx: block::Receiver,
        size: Option<usize>,
        crc: bool,
    },
}

#[derive(Debug)]
struct Active {
    id: RequestId,
    request: SdoRequest,
    state: State,
    deadline: Instant,
    /// This request's timeout (`SdoConfig::timeout_of`).
    timeout: Duration,
    attempt: u32,
}

/// The SDO client for one server node.
#[derive(Debug)]
pub struct SdoClient {
    node: NodeId,
    config: SdoConfig,
    queue: VecDeque<(RequestId, SdoRequest)>,
    active: Option<Active>,
    transmit: VecDeque<Frame>,
    done: VecDeque<SdoCompletion>,
    /// Replies that answered no request in progress (late answers to a request that
    /// timed out, or of the wrong kind or object), dropped.
    stale: u64,
}

/// What to do with a frame received while a transfer is active.
enum Step {
    /// Not ours (a stale reply to an earlier request): drop it, and count it.
    Ignore,
    Send(Payload),
    SendMany(Vec<Payload>),
    /// Send a last frame (a block upload's end response), then finish.
    SendAndFinish(Payload, Result<SdoReply, SdoError>),
    Finish(Result<SdoReply, SdoError>),
    /// We abort with this code, and the transfer fails.
    Fail(AbortCode, String),
}

impl SdoClient {
    pub fn new(node: NodeId, config: SdoConfig) -> Self {
        SdoClient {
            node,
            config,
            queue: VecDeque::new(),
            active: None,
            transmit: VecDeque::new(),
            done: VecDeque::new(),
            stale: 0,
        }
    }

    pub fn node(&self) -> NodeId {
        self.node
    }

    /// Replies dropped because they answered no request in progress.
    pub fn stale_replies(&self) -> u64 {
        self.stale
    }

    pub fn is_idle(&self) -> bool {
        self.active.is_none() && self.queue.is_empty()
    }

    /// Queues a request; transfers to one node run one at a time, in order.
    pub fn submit(&mut self, id: RequestId, request: SdoRequest, now: Instant) {
        if let SdoRequest::Download(object, data) | SdoRequest::BlockDownload(object, data) = &request
            && u32::try_from(data.len()).is_err()
        {
            let (object, len) = (*object, data.len());
            let result = Err(SdoError::TooLarge { node: self.node, object, len });
            return self.done.push_back(SdoCompletion { id, object, result });
        }
        self.queue.push_back((id, request));
        self.start_next(now);
    }

    pub fn poll_transmit(&mut self) -> Option<Frame> {
        self.transmit.pop_front()
    }

    /// Fails every queued (not yet sent) request that would power the drive: an E-stop
    /// closed the power gate. A transfer already on the wire cannot be called back.
    pub fn fail_queued_powering(&mut self) {
        let node = self.node;
        let mut kept = VecDeque::new();
        for (id, request) in self.queue.drain(..) {
            match request.powering_controlword() {
                Some(word) => self.done.push_back(SdoCompletion {
                    id,
                    object: request.object(),
                    result: Err(SdoError::Gated { node, object: request.object(), word }),
                }),
                None => kept.push_back((id, request)),
            }
        }
        self.queue = kept;
    }

    /// A controlword that powers the drive is on the wire now (sent, not yet answered).
    pub fn powering_in_flight(&self) -> bool {
        self.active.as_ref().is_some_and(|a| a.request.powering_controlword().is_some())
    }

    /// Fails `request` at once, without sending it (the power gate is closed).
    pub fn refuse(&mut self, id: RequestId, request: &SdoRequest, word: u16) {
        let object = request.object();
        self.done.push_back(SdoCompletion {
            id,
            object,
            result: Err(SdoError::Gated { node: self.node, object, word }),
        });
    }

    pub fn poll_completion(&mut self) -> Option<SdoCompletion> {
        self.done.pop_front()
    }

    pub fn poll_timeout(&self) -> Option<Instant> {
        self.active.as_ref().map(|a| a.deadline)
    }

    fn send(&mut self, p: Payload) {
        self.transmit.push_back(Frame::new(cob::sdo_rx(self.node), &p).expect("8 bytes"));
    }

    fn start_next(&mut self, now: Instant) {
        if self.active.is_some() {
            return;
        }
        let Some((id, request)) = self.queue.pop_front() else { return };
        self.begin(id, request, 1, now);
    }

    fn begin(&mut self, id: RequestId, request: SdoRequest, attempt: u32, now: Instant) {
        let (state, first) = match &request {
            SdoRequest::Upload(o) => (State::UploadInitiate, wire::upload_request(*o)),
            SdoRequest::Download(o, data) if (1..=4).contains(&data.len()) => {
                (State::DownloadInitiate { expedited: true }, wire::download_expedited(*o, data))
            }
            SdoRequest::Download(o, data) => {
                (State::DownloadInitiate { expedited: false }, wire::download_initiate_segmented(*o, size_of(data)))
            }
            SdoRequest::BlockDownload(o, data) => {
                (State::BlockDownloadInitiate, block::download_initiate(*o, size_of(data)))
            }
            SdoRequest::BlockUpload(o) => (State::BlockUploadInitiate, block::upload_initiate(*o, block::MAX_BLKSIZE)),
        };
        self.send(first);
        let timeout = self.config.timeout_of(&request);
        self.active = Some(Active { id, request, state, deadline: now + timeout, timeout, attempt });
    }

    fn finish(&mut self, result: Result<SdoReply, SdoError>, now: Instant) {
        let a = self.active.take().expect("active transfer");
        self.done.push_back(SdoCompletion { id: a.id, object: a.request.object(), result });
        self.start_next(now);
    }

    /// A frame from the server (COB-ID 0x580 + node).
    pub fn handle_frame(&mut self, data: &[u8], now: Instant) {
        let Some(active) = self.active.as_mut() else {
            // Nothing asked: a late reply to a request that timed out.
            self.stale += 1;
            return;
        };
        let mut p = [0u8; 8];
        let n = data.len().min(8);
        p[..n].copy_from_slice(&data[..n]);
        if data.len() != 8 {
            // CiA 301 SDO frames are always 8 bytes; a short one cannot be trusted.
            let detail = format!("the server sent a {}-byte SDO frame (8 expected)", data.len());
            return self.apply(Step::Fail(AbortCode::BAD_COMMAND, detail), now);
        }
        let step = step(self.node, &self.config, active, &p);
        self.apply(step, now);
    }

    fn apply(&mut self, step: Step, now: Instant) {
        match step {
            Step::Ignore => self.stale += 1,
            Step::Send(p) => {
                self.send(p);
                if let Some(a) = self.active.as_mut() {
                    a.deadline = now + a.timeout;
                }
            }
            Step::SendMany(ps) => {
                ps.into_iter().for_each(|p| self.send(p));
                if let Some(a) = self.active.as_mut() {
                    a.deadline = now + a.timeout;
                }
            }
            Step::Finish(r) => self.finish(r, now),
            Step::SendAndFinish(p, r) => {
                self.send(p);
                self.finish(r, now);
            }
            Step::Fail(code, detail) => {
                let object = self.active.as_ref().expect("active").request.object();
                self.send(wire::abort(object, code));
                self.finish(Err(SdoError::Protocol { node: self.node, object, code, detail }), now);
            }
        }
    }

    /// Call when `now` has reached `poll_timeout()`.
    pub fn handle_timeout(&mut self, now: Instant) {
        let Some(a) = self.active.as_ref() else { return };
        if now < a.deadline {
            return;
        }
        let object = a.request.object();
        self.send(wire::abort(object, AbortCode::TIMEOUT));
        let a = self.active.take().expect("active");
        let idempotent = matches!(a.request, SdoRequest::Upload(_) | SdoRequest::BlockUpload(_));
        if idempotent && a.attempt <= self.config.upload_retries {
            self.begin(a.id, a.request, a.attempt + 1, now);
            return;
        }
        let err = SdoError::Timeout { node: self.node, object, attempts: a.attempt, timeout: a.timeout };
        self.active = Some(a);
        self.finish(Err(err), now);
    }
}

/// The transition for one 8-byte server frame.
fn step(node: NodeId, config: &SdoConfig, a: &mut Active, p: &Payload) -> Step {
    let object = a.request.object();
    if matches!(
        a.state,
        State::BlockUploadSub { .. }
            | State::BlockDownloadInitiate
            | State::BlockDownloadSub { .. }
            | State::BlockDownloadEnd
            | State::BlockUploadInitiate
    ) {
        return block_step(node, config, a, p);
    }
    let cs = Sc::of(p[0]);
    let segmenting = matches!(a.state, State::UploadSegments { .. } | State::DownloadSegments { .. });
    if cs == Sc::Abort && (wire::object_of(p) == object || segmenting) {
        // CiA 301: the server aborts its one transfer in progress. During the segments
        // an abort ends it whatever object it names (a server with one channel has no
        // other transfer to abort); before them, only an abort naming our object does.
        return Step::Finish(Err(SdoError::Aborted { node, object, code: wire::abort_code(p) }));
    }
    let initiate_kind = matches!(cs, Sc::InitiateUpload | Sc::InitiateDownload | Sc::Abort);
    if initiate_kind && wire::object_of(p) != object {
        return Step::Ignore; // a reply to some other request
    }
    match &mut a.state {
        State::UploadInitiate => match cs {
            Sc::InitiateUpload => {
                let sized = p[0] & 0x01 != 0;
                // 0x42 (unsized) carries 4 bytes; the caller knows the type's size.
                if let Some(data) = wire::expedited_data(p) {
                    return Step::Finish(Ok(SdoReply::Uploaded(data.to_vec())));
                }
                let size = sized.then(|| u32::from_le_bytes([p[4], p[5], p[6], p[7]]) as usize);
                if let Some(s) = size.filter(|&s| s > config.max_upload) {
                    return Step::Fail(
                        AbortCode::OUT_OF_MEMORY,
                        format!("the server announces {s} bytes, more than the {} accepted", config.max_upload),
                    );
                }
                a.state = State::UploadSegments { toggle: false, buf: Vec::with_capacity(size.unwrap_or(0)), size };
                Step::Send(wire::upload_segment_request(false))
            }
            // A download confirmation for our object answers an earlier download of it
            // that timed out (there are no transaction numbers in CiA 301): stale.
            Sc::InitiateDownload => Step::Ignore,
            _ => Step::Ignore, // a late segment of an earlier transfer
        },
        State::UploadSegments { toggle, buf, size } => match cs {
            Sc::UploadSegment => {
                let (t, last, data) = wire::decode_segment(p).expect("segment command");
                if t != *toggle {
                    return Step::Fail(
                        AbortCode::TOGGLE_NOT_ALTERNATED,
                        "the upload segment's toggle bit did not alternate".into(),
                    );
                }
                buf.extend_from_slice(data);
                if buf.len() > config.max_upload {
                    return Step::Fail(
                        AbortCode::OUT_OF_MEMORY,
                        format!("the upload exceeds {} bytes", config.max_upload),
                    );
                }
                if !last {
                    *toggle = !*toggle;
                    return Step::Send(wire::upload_segment_request(*toggle));
                }
                if let Some(s) = *size
                    && s != buf.len()
                {
                    return Step::Fail(
                        AbortCode::LENGTH_MISMATCH,
                        format!("the server announced {s} bytes and sent {}", buf.len()),
                    );
                }
                Step::Finish(Ok(SdoReply::Uploaded(std::mem::take(buf))))
            }
            Sc::InitiateUpload => Step::Ignore, // a duplicate initiate response
            _ => Step::Fail(AbortCode::BAD_COMMAND, format!("unexpected command 0x{:02X} during an upload", p[0])),
        },
        State::DownloadInitiate { expedited } => match cs {
            Sc::InitiateDownload if *expedited => Step::Finish(Ok(SdoReply::Downloaded)),
            Sc::InitiateDownload => {
                let SdoRequest::Download(_, data) = &a.request else { unreachable!("download state") };
                let end = data.len().min(7);
                let last = end == data.len();
                a.state = State::DownloadSegments { toggle: false, sent: end };
                Step::Send(wire::segment(&data[..end], false, last))
            }
            // An upload response for our object answers an earlier read that timed out.
            Sc::InitiateUpload => Step::Ignore,
            _ => Step::Ignore,
        },
        State::DownloadSegments { toggle, sent } => match cs {
            Sc::DownloadSegment => {
                if (p[0] & TOGGLE != 0) != *toggle {
                    return Step::Fail(
                        AbortCode::TOGGLE_NOT_ALTERNATED,
                        "the download acknowledgement's toggle bit did not alternate".into(),
                    );
                }
                let SdoRequest::Download(_, data) = &a.request else { unreachable!("download state") };
                if *sent == data.len() {
                    return Step::Finish(Ok(SdoReply::Downloaded));
                }
                *toggle = !*toggle;
                let end = (*sent + 7).min(data.len());
                let chunk = &data[*sent..end];
                let last = end == data.len();
                *sent = end;
                Step::Send(wire::segment(chunk, *toggle, last))
            }
            Sc::InitiateDownload => Step::Ignore, // a duplicate initiate response
            _ => Step::Fail(AbortCode::BAD_COMMAND, format!("unexpected command 0x{:02X} during a download", p[0])),
        },
        _ => unreachable!("block states are handled by block_step"),
    }
}

/// Block transfer transitions. Sub-block segments carry no command specifier, so in
/// those states every frame but an abort (byte 0 = 0x80, sequence 0) is a segment.
fn block_step(node: NodeId, config: &SdoConfig, a: &mut Active, p: &Payload) -> Step {
    let object = a.request.object();
    if p[0] == CS_ABORT {
        if wire::object_of(p) != object {
            return Step::Ignore;
        }
        return Step::Finish(Err(SdoError::Aborted { node, object, code: wire::abort_code(p) }));
    }
    let data: &[u8] = match &a.request {
        SdoRequest::BlockDownload(_, d) => d,
        _ => &[],
    };
    match &mut a.state {
        State::BlockDownloadInitiate => {
            if p[0] & 0xE3 != block::CS_5 || wire::object_of(p) != object {
                return Step::Ignore;
            }
            let blksize = p[4];
            if blksize == 0 || blksize > block::MAX_BLKSIZE {
                return Step::Fail(
                    AbortCode::INVALID_BLOCK_SIZE,
                    format!("the server asks for sub-blocks of {blksize} segments (1..127)"),
                );
            }
            let (frames, sent) = block::sub_block(data, 0, blksize);
            a.state = State::BlockDownloadSub { acked: 0, sent };
            Step::SendMany(frames)
        }
        State::BlockDownloadSub { acked, sent } => {
            if p[0] != block::CS_5 | 0x02 {
                return Step::Fail(
                    AbortCode::BAD_COMMAND,
                    format!("unexpected command 0x{:02X} during a block download", p[0]),
                );
            }
            let (ackseq, blksize) = (usize::from(p[1]), p[2]);
            let confirmed = (*acked + 7 * ackseq).min(*sent);
            if confirmed == data.len() && *sent == data.len() {
                let (_, unused) = block::layout(data.len());
                a.state = State::BlockDownloadEnd;
                return Step::Send(block::end(unused, block::crc16(data)));
            }
            if blksize == 0 || blksize > block::MAX_BLKSIZE {
                return Step::Fail(
                    AbortCode::INVALID_BLOCK_SIZE,
                    format!("the server asks for sub-blocks of {blksize} segments (1..127)"),
                );
            }
            // Resend from the first segment the server did not confirm.
            let (frames, next) = block::sub_block(data, confirmed, blksize);
            *acked = confirmed;
            *sent = next;
            Step::SendMany(frames)
        }
        State::BlockDownloadEnd => {
            if p[0] & 0xE3 == block::CS_5 | 0x01 {
                Step::Finish(Ok(SdoReply::Downloaded))
            } else {
                Step::Fail(AbortCode::BAD_COMMAND, format!("unexpected command 0x{:02X} ending a block download", p[0]))
            }
        }
        State::BlockUploadInitiate => {
            if p[0] & 0xE1 != block::CS_6 || wire::object_of(p) != object {
                return Step::Ignore;
            }
            let crc = p[0] & 0x04 != 0;
            let size = (p[0] & 0x02 != 0).then(|| u32::from_le_bytes([p[4], p[5], p[6], p[7]]) as usize);
            if let Some(s) = size.filter(|&s| s > config.max_upload) {
                return Step::Fail(
                    AbortCode::OUT_OF_MEMORY,
                    format!("the server announces {s} bytes, more than the {} accepted", config.max_upload),
                );
            }
            a.state = State::BlockUploadSub { rx: block::Receiver::new(size.unwrap_or(0)), size, crc };
            Step::Send(block::upload_start())
        }
        State::BlockUploadSub { rx, size, crc } => {
            if rx.last_seen {
                return match rx.end(p, *crc, *size) {
                    Ok(data) => Step::SendAndFinish(block::end_response(), Ok(SdoReply::Uploaded(data))),
                    Err((code, detail)) => Step::Fail(code, format!("block upload: {detail}")),
                };
            }
            let ack = rx.segment(p);
            if rx.buf.len() > config.max_upload + 7 {
                return Step::Fail(AbortCode::OUT_OF_MEMORY, format!("the upload exceeds {} bytes", config.max_upload));
            }
            ack.map_or(Step::Ignore, Step::Send)
        }
        _ => unreachable!("block_step is called in block states only"),
    }
}

#[cfg(test)]
mod tests;
