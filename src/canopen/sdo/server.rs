//! The SDO server, sans I/O: it answers one client's requests against an
//! [`ObjectAccess`] (the dictionary with its rules), expedited and segmented, and block
//! transfer unless built without it ([`SdoServer::without_block_transfer`], as an EPOS2
//! is), with the standard abort codes. Used by the simulated drive.

use super::AbortCode;
use super::wire::{self, CS_ABORT, ClientCommand as Cc, Payload, TOGGLE, block};
use crate::canopen::ObjectIndex;

/// What the server needs from a dictionary. Errors are the abort code to answer with.
pub trait ObjectAccess {
    fn read(&mut self, at: ObjectIndex) -> Result<Vec<u8>, AbortCode>;
    fn write(&mut self, at: ObjectIndex, data: &[u8]) -> Result<(), AbortCode>;
    /// Whether a write could be accepted at all (exists, writable), checked before a
    /// segmented download takes its segments.
    fn check_writable(&mut self, _at: ObjectIndex) -> Result<(), AbortCode> {
        Ok(())
    }
}

#[derive(Debug, Default)]
enum State {
    #[default]
    Idle,
    Download {
        at: ObjectIndex,
        size: Option<usize>,
        buf: Vec<u8>,
        toggle: bool,
    },
    Upload {
        at: ObjectIndex,
        data: Vec<u8>,
        pos: usize,
        toggle: bool,
    },
    /// Block download: taking segments (`last_seen`: the last one came; the end is next).
    BlockDownload {
        at: ObjectIndex,
        size: Option<usize>,
        rx: block::Receiver,
        crc: bool,
    },
    /// Block upload initiated; waiting for the client's start.
    BlockUploadReady {
        at: ObjectIndex,
        data: Vec<u8>,
        blksize: u8,
        crc: bool,
    },
    /// A sub-block from byte `from` up to `sent` is out; waiting for its acknowledgement.
    BlockUploadSub {
        at: ObjectIndex,
        data: Vec<u8>,
        from: usize,
        sent: usize,
        crc: bool,
    },
    /// The end is out; waiting for the client's end response.
    BlockUploadEnd,
}

/// The largest download this server takes (a client's announced size is not trusted).
const MAX_DOWNLOAD: usize = 1 << 20;

/// The block size this server asks for.
const BLKSIZE: u8 = block::MAX_BLKSIZE;

/// One SDO server channel.
#[derive(Debug, Default)]
pub struct SdoServer {
    state: State,
    /// A device without block transfer (an EPOS2) answers a block initiate with abort
    /// 0x05040001, as a server does for a command specifier it does not know.
    no_block: bool,
}

impl SdoServer {
    pub fn new() -> Self {
        Self::default()
    }

    /// A server with expedited and segmented transfer only.
    pub fn without_block_transfer() -> Self {
        SdoServer { no_block: true, ..Self::default() }
    }

    pub fn supports_block_transfer(&self) -> bool {
        !self.no_block
    }

    /// Forgets any transfer in progress (NMT reset, reboot).
    pub fn reset(&mut self) {
        self.state = State::Idle;
    }

    /// Handles one request frame; returns the responses (none to a client abort, several
    /// for a block upload's sub-block).
    pub fn handle(&mut self, data: &[u8], access: &mut impl ObjectAccess) -> Vec<Payload> {
        if data.len() == 8 {
            let p = pad(data);
            if let Some(replies) = self.block(&p, access) {
                return replies;
            }
        }
        self.handle_one(data, access).into_iter().collect()
    }

    /// Block transfer: `None` when the frame is not part of one.
    fn block(&mut self, p: &Payload, access: &mut impl ObjectAccess) -> Option<Vec<Payload>> {
        let state = std::mem::take(&mut self.state);
        let in_block = matches!(
            state,
            State::BlockDownload { .. }
                | State::BlockUploadReady { .. }
                | State::BlockUploadSub { .. }
                | State::BlockUploadEnd
        );
        if p[0] == CS_ABORT && in_block {
            return Some(Vec::new());
        }
        let abort = |at, code| Some(vec![wire::abort(at, code)]);
        match state {
            State::BlockDownload { at, size, mut rx, crc } if !rx.last_seen => {
                let ack = rx.segment(p);
                if rx.buf.len() > MAX_DOWNLOAD {
                    return abort(at, AbortCode::OUT_OF_MEMORY);
                }
                self.state = State::BlockDownload { at, size, rx, crc };
                Some(ack.into_iter().collect())
            }
            State::BlockDownload { at, size, mut rx, crc } => match rx.end(p, crc, size) {
                Err((code, _)) => abort(at, code),
                Ok(data) => Some(vec![match access.write(at, &data) {
                    Ok(()) => block::end_response(),
                    Err(code) => wire::abort(at, code),
                }]),
            },
            State::BlockUploadReady { at, data, blksize, crc } => {
                if p[0] != block::CS_5 | 0x03 {
                    return abort(at, AbortCode::BAD_COMMAND);
                }
                let (frames, sent) = block::sub_block(&data, 0, blksize);
                self.state = State::BlockUploadSub { at, data, from: 0, sent, crc };
                Some(frames)
            }
            State::BlockUploadSub { at, data, from, sent, crc } => {
                if p[0] != block::CS_5 | 0x02 {
                    return abort(at, AbortCode::BAD_COMMAND);
                }
                let (ackseq, blksize) = (usize::from(p[1]), p[2]);
                let confirmed = (from + 7 * ackseq).min(sent);
                if confirmed == data.len() {
                    let (_, unused) = block::layout(data.len());
                    let c = if crc { block::crc16(&data) } else { 0 };
                    self.state = State::BlockUploadEnd;
                    return Some(vec![block::end(unused, c)]);
                }
                if blksize == 0 || blksize > block::MAX_BLKSIZE {
                    return abort(at, AbortCode::INVALID_BLOCK_SIZE);
                }
                let (frames, next) = block::sub_block(&data, confirmed, blksize);
                self.state = State::BlockUploadSub { at, data, from: confirmed, sent: next, crc };
                Some(frames)
            }
            State::BlockUploadEnd => {
                // The client's end response closes the transfer; nothing is answered.
                if p[0] & 0xE3 == block::CS_5 | 0x01 {
                    Some(Vec::new())
                } else {
                    abort(ObjectIndex::new(0, 0), AbortCode::BAD_COMMAND)
                }
            }
            // Initiates, from idle or over an unfinished expedited/segmented transfer.
            other => {
                let at = wire::object_of(p);
                let initiate = matches!(p[0] & 0xE0, block::CS_6 | block::CS_5) && p[0] & 0x03 == 0
                    || p[0] & 0xE0 == block::CS_6 && p[0] & 0x01 == 0;
                if self.no_block && initiate {
                    return abort(at, AbortCode::BAD_COMMAND);
                }
                match p[0] & 0xE0 {
                    block::CS_6 if p[0] & 0x01 == 0 => {
                        if let Err(code) = access.check_writable(at) {
                            return abort(at, code);
                        }
                        let size = (p[0] & 0x02 != 0).then(|| u32::from_le_bytes([p[4], p[5], p[6], p[7]]) as usize);
                        let crc = p[0] & 0x04 != 0;
                        self.state = State::BlockDownload {
                            at,
                            size,
                            rx: block::Receiver::new(size.unwrap_or(0).min(MAX_DOWNLOAD)),
                            crc,
                        };
                        Some(vec![block::download_initiate_response(at, BLKSIZE)])
                    }
                    block::CS_5 if p[0] & 0x03 == 0 => {
                        let blksize = p[4];
                        if blksize == 0 || blksize > block::MAX_BLKSIZE {
                            return abort(at, AbortCode::INVALID_BLOCK_SIZE);
                        }
                        match access.read(at) {
                            Err(code) => abort(at, code),
                            Ok(data) => {
                                let Ok(size) = u32::try_from(data.len()) else {
                                    return abort(at, AbortCode::LENGTH_TOO_HIGH);
                                };
                                self.state = State::BlockUploadReady { at, data, blksize, crc: p[0] & 0x04 != 0 };
                                Some(vec![block::upload_initiate_response(at, size)])
                            }
                        }
                    }
                    _ => {
                        self.state = other;
                        None
                    }
                }
            }
        }
    }

    fn handle_one(&mut self, data: &[u8], access: &mut impl ObjectAccess) -> Option<Payload> {
        if data.len() != 8 {
            let at = if data.len() >= 4 { wire::object_of(&pad(data)) } else { ObjectIndex::new(0, 0) };
            self.state = State::Idle;
            return Some(wire::abort(at, AbortCode::BAD_COMMAND));
        }
        let p = pad(data);
        match (Cc::of(p[0]), std::mem::take(&mut self.state)) {
            (Cc::Abort, _) => None,
            (Cc::InitiateDownload, _) => Some(self.initiate_download(&p, access)),
            (Cc::InitiateUpload, _) => Some(self.initiate_upload(&p, access)),
            (Cc::DownloadSegment, State::Download { at, size, mut buf, toggle }) => {
                let (t, last, chunk) = wire::decode_segment(&p).expect("segment command");
                if t != toggle {
                    return Some(wire::abort(at, AbortCode::TOGGLE_NOT_ALTERNATED));
                }
                buf.extend_from_slice(chunk);
                if buf.len() > MAX_DOWNLOAD {
                    return Some(wire::abort(at, AbortCode::OUT_OF_MEMORY));
                }
                if !last {
                    self.state = State::Download { at, size, buf, toggle: !toggle };
                    return Some(wire::download_segment_response(toggle));
                }
                if size.is_some_and(|s| s != buf.len()) {
                    return Some(wire::abort(at, AbortCode::LENGTH_MISMATCH));
                }
                Some(match access.write(at, &buf) {
                    Ok(()) => wire::download_segment_response(toggle),
                    Err(code) => wire::abort(at, code),
                })
            }
            (Cc::UploadSegment, State::Upload { at, data, pos, toggle }) => {
                if (p[0] & TOGGLE != 0) != toggle {
                    return Some(wire::abort(at, AbortCode::TOGGLE_NOT_ALTERNATED));
                }
                let end = (pos + 7).min(data.len());
                let last = end == data.len();
                let reply = wire::segment(&data[pos..end], toggle, last);
                if !last {
                    self.state = State::Upload { at, data, pos: end, toggle: !toggle };
                }
                Some(reply)
            }
            (_, state) => {
                // A segment with no transfer open, or a reserved command (0xE0).
                let at = match &state {
                    State::Download { at, .. } | State::Upload { at, .. } => *at,
                    _ => ObjectIndex::new(0, 0),
                };
                Some(wire::abort(at, AbortCode::BAD_COMMAND))
            }
        }
    }

    fn initiate_download(&mut self, p: &Payload, access: &mut impl ObjectAccess) -> Payload {
        let at = wire::object_of(p);
        let sized = p[0] & 0x01 != 0;
        if let Some(data) = wire::expedited_data(p) {
            return match access.write(at, data) {
                Ok(()) => wire::download_response(at),
                Err(code) => wire::abort(at, code),
            };
        }
        // Check the object exists and is writable before taking segments.
        if let Err(code) = access.check_writable(at) {
            return wire::abort(at, code);
        }
        let size = sized.then(|| u32::from_le_bytes([p[4], p[5], p[6], p[7]]) as usize);
        self.state = State::Download { at, size, buf: Vec::new(), toggle: false };
        wire::download_response(at)
    }

    fn initiate_upload(&mut self, p: &Payload, access: &mut impl ObjectAccess) -> Payload {
        let at = wire::object_of(p);
        match access.read(at) {
            Err(code) => wire::abort(at, code),
            Ok(data) if u32::try_from(data.len()).is_err() => wire::abort(at, AbortCode::LENGTH_TOO_HIGH),
            Ok(data) => {
                let reply = wire::upload_response(at, &data);
                if !(1..=4).contains(&data.len()) {
                    self.state = State::Upload { at, data, pos: 0, toggle: false };
                }
                reply
            }
        }
    }
}

fn pad(data: &[u8]) -> Payload {
    let mut p = [0u8; 8];
    let n = data.len().min(8);
    p[..n].copy_from_slice(&data[..n]);
    p
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::canopen::NodeId;
    use crate::canopen::sdo::client::{RequestId, SdoClient, SdoConfig, SdoReply, SdoRequest};
    use std::collections::HashMap;
    use std::time::Instant;

    #[derive(Default)]
    struct Map(HashMap<ObjectIndex, Vec<u8>>);

    impl ObjectAccess for Map {
        fn read(&mut self, at: ObjectIndex) -> Result<Vec<u8>, AbortCode> {
            self.0.get(&at).cloned().ok_or(AbortCode::NO_OBJECT)
        }
        fn write(&mut self, at: ObjectIndex, data: &[u8]) -> Result<(), AbortCode> {
            let slot = self.0.get_mut(&at).ok_or(AbortCode::NO_OBJECT)?;
            *slot = data.to_vec();
            Ok(())
        }
    }

    /// Runs one request through our client and this server, frame by frame.
    fn exchange(
        server: &mut SdoServer,
        map: &mut Map,
        req: SdoRequest,
    ) -> Result<SdoReply, crate::canopen::sdo::SdoError> {
        let now = Instant::now();
        let mut c = SdoClient::new(NodeId::new(1).unwrap(), SdoConfig::default());
        c.submit(RequestId(1), req, now);
        for _ in 0..1000 {
            if let Some(done) = c.poll_completion() {
                return done.result;
            }
            let f = c.poll_transmit().expect("client waits for nothing else");
            for r in server.handle(f.data(), map) {
                c.handle_frame(&r, now);
            }
        }
        panic!("no completion");
    }

    #[test]
    fn client_and_server_agree_expedited_and_segmented() {
        let name = ObjectIndex::new(0x1008, 0);
        let word = ObjectIndex::new(0x6040, 0);
        let mut map = Map::default();
        map.0.insert(name, b"EPOS2 simulated drive".to_vec());
        map.0.insert(word, vec![0, 0]);
        let mut s = SdoServer::new();
        assert_eq!(
            exchange(&mut s, &mut map, SdoRequest::Upload(name)),
            Ok(SdoReply::Uploaded(b"EPOS2 simulated drive".to_vec()))
        );
        assert_eq!(exchange(&mut s, &mut map, SdoRequest::Download(word, vec![0x0F, 0])), Ok(SdoReply::Downloaded));
        assert_eq!(map.0[&word], vec![0x0F, 0]);
        let long = b"a longer value than seven bytes, in five segments".to_vec();
        assert_eq!(exchange(&mut s, &mut map, SdoRequest::Download(name, long.clone())), Ok(SdoReply::Downloaded));
        assert_eq!(exchange(&mut s, &mut map, SdoRequest::Upload(name)), Ok(SdoReply::Uploaded(long)));
        let e = exchange(&mut s, &mut map, SdoRequest::Upload(ObjectIndex::new(0x5555, 0))).unwrap_err();
        assert_eq!(e.abort_code(), AbortCode::NO_OBJECT);
    }

    /// Like `exchange`, but drops the client's `drop_nth` frame (1-based) on the way.
    fn exchange_lossy(
        server: &mut SdoServer,
        map: &mut Map,
        req: SdoRequest,
        drop_nth: usize,
    ) -> Result<SdoReply, crate::canopen::sdo::SdoError> {
        let now = Instant::now();
        let mut c = SdoClient::new(NodeId::new(1).unwrap(), SdoConfig::default());
        c.submit(RequestId(1), req, now);
        let mut n = 0;
        for _ in 0..100_000 {
            if let Some(done) = c.poll_completion() {
                return done.result;
            }
            let Some(f) = c.poll_transmit() else { panic!("the client waits for nothing") };
            n += 1;
            if n == drop_nth {
                continue;
            }
            for r in server.handle(f.data(), map) {
                c.handle_frame(&r, now);
            }
        }
        panic!("no completion");
    }

    #[test]
    fn block_transfers_both_ways_with_crc() {
        let at = ObjectIndex::new(0x1F50, 1);
        for len in [0usize, 5, 7, 888, 889, 890, 2000] {
            let data: Vec<u8> = (0..len).map(|i| (i * 7 + 3) as u8).collect();
            let mut map = Map::default();
            map.0.insert(at, vec![]);
            let mut s = SdoServer::new();
            assert_eq!(
                exchange(&mut s, &mut map, SdoRequest::BlockDownload(at, data.clone())),
                Ok(SdoReply::Downloaded),
                "{len}"
            );
            assert_eq!(map.0[&at], data, "{len} bytes downloaded");
            assert_eq!(
                exchange(&mut s, &mut map, SdoRequest::BlockUpload(at)),
                Ok(SdoReply::Uploaded(data.clone())),
                "{len}"
            );
        }
    }

    #[test]
    fn a_lost_block_segment_is_sent_again() {
        let at = ObjectIndex::new(0x1F50, 1);
        let data: Vec<u8> = (0..300u32).map(|i| i as u8).collect();
        let mut map = Map::default();
        map.0.insert(at, vec![]);
        let mut s = SdoServer::new();
        // Frame 1 is the initiate; frame 6 is the fifth segment of the first sub-block.
        assert_eq!(
            exchange_lossy(&mut s, &mut map, SdoRequest::BlockDownload(at, data.clone()), 6),
            Ok(SdoReply::Downloaded)
        );
        assert_eq!(map.0[&at], data);
    }

    #[test]
    fn a_server_without_block_transfer_refuses_both_initiates_with_0x05040001() {
        let mut server = SdoServer::without_block_transfer();
        let mut d = Map::default();
        d.0.insert(ObjectIndex::new(0x60F6, 1), vec![0x67, 0x01]);
        // Block download initiate (CS 6, CRC, size 2) and block upload initiate (CS 5, blksize 127).
        for request in [[0xC6, 0xF6, 0x60, 0x01, 2, 0, 0, 0], [0xA4, 0xF6, 0x60, 0x01, 127, 0, 0, 0]] {
            let replies = server.handle(&request, &mut d);
            assert_eq!(replies, vec![wire::abort(ObjectIndex::new(0x60F6, 1), AbortCode::BAD_COMMAND)]);
        }
        assert!(!server.supports_block_transfer());
    }

    #[test]
    fn block_errors() {
        let at = ObjectIndex::new(0x1F50, 1);
        let mut map = Map::default();
        map.0.insert(at, b"hello block".to_vec());
        let mut s = SdoServer::new();
        let code = |r: Vec<Payload>| wire::abort_code(r.first().expect("a reply"));
        // A bad CRC at the end of a download.
        assert_eq!(s.handle(&block::download_initiate(at, 3), &mut map)[0][0] & 0xE0, 0xA0);
        assert_eq!(s.handle(&block::segment(1, true, b"abc"), &mut map)[0], block::ack(1, BLKSIZE));
        assert_eq!(code(s.handle(&block::end(4, 0xBEEF), &mut map)), AbortCode::CRC_ERROR);
        // A client announcing 4 GiB gets no 4 GiB buffer: the size is not trusted.
        assert_eq!(s.handle(&block::download_initiate(at, u32::MAX), &mut map)[0][0] & 0xE0, 0xA0);
        match &s.state {
            State::BlockDownload { rx, .. } => assert!(rx.buf.capacity() <= MAX_DOWNLOAD),
            other => panic!("{other:?}"),
        }
        s.reset();
        // An invalid block size on an upload initiate.
        assert_eq!(code(s.handle(&block::upload_initiate(at, 0), &mut map)), AbortCode::INVALID_BLOCK_SIZE);
        // Unknown object.
        assert_eq!(
            code(s.handle(&block::upload_initiate(ObjectIndex::new(0x5000, 0), 10), &mut map)),
            AbortCode::NO_OBJECT
        );
    }

    #[test]
    fn protocol_errors_get_their_abort_codes() {
        let at = ObjectIndex::new(0x1008, 0);
        let mut map = Map::default();
        map.0.insert(at, vec![1; 20]);
        let mut s = SdoServer::new();
        let code = |r: Vec<Payload>| wire::abort_code(r.first().expect("a reply"));
        // A segment with nothing open, an unknown command, a short frame.
        assert_eq!(code(s.handle(&[0x00, 1, 2, 3, 4, 5, 6, 7], &mut map)), AbortCode::BAD_COMMAND);
        assert_eq!(code(s.handle(&[0xE0, 0, 0, 0, 0, 0, 0, 0], &mut map)), AbortCode::BAD_COMMAND);
        assert_eq!(code(s.handle(&[0x40, 0x08, 0x10], &mut map)), AbortCode::BAD_COMMAND);
        // Upload segment with the wrong toggle.
        assert_eq!(s.handle(&wire::upload_request(at), &mut map)[0][0], 0x41);
        assert_eq!(code(s.handle(&wire::upload_segment_request(true), &mut map)), AbortCode::TOGGLE_NOT_ALTERNATED);
        // Download announcing 10 bytes and sending 3.
        assert_eq!(s.handle(&wire::download_initiate_segmented(at, 10), &mut map)[0][0], 0x60);
        assert_eq!(code(s.handle(&wire::segment(&[1, 2, 3], false, true), &mut map)), AbortCode::LENGTH_MISMATCH);
        // A client abort is not answered and closes the transfer.
        s.handle(&wire::upload_request(at), &mut map);
        assert!(s.handle(&wire::abort(at, AbortCode::TIMEOUT), &mut map).is_empty());
        assert_eq!(code(s.handle(&wire::upload_segment_request(false), &mut map)), AbortCode::BAD_COMMAND);
    }
}
