//! The SDO server, sans I/O: it answers one client's requests against an
//! [`ObjectAccess`] (the dictionary with its rules), expedited and segmented, with the
//! standard abort codes. Used by the simulated drive.

use super::AbortCode;
use super::wire::{self, CS_1, CS_2, CS_3, CS_ABORT, CS_MASK, CS_SEGMENT_DATA, Payload, TOGGLE};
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
}

/// One SDO server channel.
#[derive(Debug, Default)]
pub struct SdoServer {
    state: State,
}

impl SdoServer {
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets any transfer in progress (NMT reset, reboot).
    pub fn reset(&mut self) {
        self.state = State::Idle;
    }

    /// Handles one request frame; returns the response, if any (none to a client abort).
    pub fn handle(&mut self, data: &[u8], access: &mut impl ObjectAccess) -> Option<Payload> {
        if data.len() != 8 {
            let at = if data.len() >= 4 { wire::object_of(&pad(data)) } else { ObjectIndex::new(0, 0) };
            self.state = State::Idle;
            return Some(wire::abort(at, AbortCode::BAD_COMMAND));
        }
        let p = pad(data);
        let cs = p[0] & CS_MASK;
        match (cs, std::mem::take(&mut self.state)) {
            (CS_ABORT, _) => None,
            (CS_1, _) => Some(self.initiate_download(&p, access)),
            (CS_2, _) => Some(self.initiate_upload(&p, access)),
            (CS_SEGMENT_DATA, State::Download { at, size, mut buf, toggle }) => {
                let (t, last, chunk) = wire::decode_segment(&p).expect("segment command");
                if t != toggle {
                    return Some(wire::abort(at, AbortCode::TOGGLE_NOT_ALTERNATED));
                }
                buf.extend_from_slice(chunk);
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
            (CS_3, State::Upload { at, data, pos, toggle }) => {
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
                // A segment with no transfer open, or a command we do not implement
                // (block transfer 0xA0/0xC0, reserved 0xE0).
                let at = match &state {
                    State::Download { at, .. } | State::Upload { at, .. } => *at,
                    State::Idle => ObjectIndex::new(0, 0),
                };
                Some(wire::abort(at, AbortCode::BAD_COMMAND))
            }
        }
    }

    fn initiate_download(&mut self, p: &Payload, access: &mut impl ObjectAccess) -> Payload {
        let at = wire::object_of(p);
        let expedited = p[0] & 0x02 != 0;
        let sized = p[0] & 0x01 != 0;
        if expedited {
            let len = if sized { 4 - ((p[0] >> 2) & 0x03) as usize } else { 4 };
            return match access.write(at, &p[4..4 + len]) {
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
            if let Some(r) = server.handle(f.data(), map) {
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

    #[test]
    fn protocol_errors_get_their_abort_codes() {
        let at = ObjectIndex::new(0x1008, 0);
        let mut map = Map::default();
        map.0.insert(at, vec![1; 20]);
        let mut s = SdoServer::new();
        let code = |r: Option<Payload>| wire::abort_code(&r.expect("a reply"));
        // A segment with nothing open, an unknown command, a short frame.
        assert_eq!(code(s.handle(&[0x00, 1, 2, 3, 4, 5, 6, 7], &mut map)), AbortCode::BAD_COMMAND);
        assert_eq!(code(s.handle(&[0xE0, 0, 0, 0, 0, 0, 0, 0], &mut map)), AbortCode::BAD_COMMAND);
        assert_eq!(code(s.handle(&[0x40, 0x08, 0x10], &mut map)), AbortCode::BAD_COMMAND);
        // Upload segment with the wrong toggle.
        assert_eq!(s.handle(&wire::upload_request(at), &mut map).unwrap()[0], 0x41);
        assert_eq!(code(s.handle(&wire::upload_segment_request(true), &mut map)), AbortCode::TOGGLE_NOT_ALTERNATED);
        // Download announcing 10 bytes and sending 3.
        assert_eq!(s.handle(&wire::download_initiate_segmented(at, 10), &mut map).unwrap()[0], 0x60);
        assert_eq!(code(s.handle(&wire::segment(&[1, 2, 3], false, true), &mut map)), AbortCode::LENGTH_MISMATCH);
        // A client abort is not answered and closes the transfer.
        s.handle(&wire::upload_request(at), &mut map);
        assert_eq!(s.handle(&wire::abort(at, AbortCode::TIMEOUT), &mut map), None);
        assert_eq!(code(s.handle(&wire::upload_segment_request(false), &mut map)), AbortCode::BAD_COMMAND);
    }
}
