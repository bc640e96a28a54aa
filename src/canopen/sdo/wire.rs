//! SDO frame layouts shared by client and server. Where canopen-rs has a codec that is
//! correct for a case, it is used; command bytes it does not accept (unsized uploads
//! 0x40/0x42, every abort code) are handled here.

use canopen_rs::Address;

use crate::canopen::ObjectIndex;
use crate::canopen::sdo::AbortCode;

pub type Payload = [u8; 8];

/// Command specifier field (bits 5..7 of byte 0). The same value means different things
/// in a request and in a response: decode with [`ClientCommand`] or [`ServerCommand`].
const CS_MASK: u8 = 0xE0;
const CS_1: u8 = 0x20;
/// A server's initiate upload response.
const CS_2: u8 = 0x40;
pub const CS_ABORT: u8 = 0x80;
pub const TOGGLE: u8 = 0x10;

/// What a request (client to server) asks: CiA 301's client command specifier.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClientCommand {
    DownloadSegment,
    InitiateDownload,
    InitiateUpload,
    UploadSegment,
    Abort,
    BlockUpload,
    BlockDownload,
    Reserved,
}

impl ClientCommand {
    pub fn of(byte0: u8) -> ClientCommand {
        match byte0 & CS_MASK {
            0x00 => ClientCommand::DownloadSegment,
            0x20 => ClientCommand::InitiateDownload,
            0x40 => ClientCommand::InitiateUpload,
            0x60 => ClientCommand::UploadSegment,
            0x80 => ClientCommand::Abort,
            0xA0 => ClientCommand::BlockUpload,
            0xC0 => ClientCommand::BlockDownload,
            _ => ClientCommand::Reserved,
        }
    }
}

/// What a response (server to client) says: CiA 301's server command specifier.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServerCommand {
    UploadSegment,
    DownloadSegment,
    InitiateUpload,
    InitiateDownload,
    Abort,
    BlockDownload,
    BlockUpload,
    Reserved,
}

impl ServerCommand {
    pub fn of(byte0: u8) -> ServerCommand {
        match byte0 & CS_MASK {
            0x00 => ServerCommand::UploadSegment,
            0x20 => ServerCommand::DownloadSegment,
            0x40 => ServerCommand::InitiateUpload,
            0x60 => ServerCommand::InitiateDownload,
            0x80 => ServerCommand::Abort,
            0xA0 => ServerCommand::BlockDownload,
            0xC0 => ServerCommand::BlockUpload,
            _ => ServerCommand::Reserved,
        }
    }
}

fn addr(at: ObjectIndex) -> Address {
    Address::new(at.index, at.sub)
}

/// The data of an expedited initiate frame (download request, upload response): bytes
/// 4.. of the payload, `4 - n` of them when bit 0 says the size is indicated (n in bits
/// 2-3), all four when not (the reader knows the type's size); `None` when not expedited.
pub fn expedited_data(p: &Payload) -> Option<&[u8]> {
    if p[0] & 0x02 == 0 {
        return None;
    }
    let len = if p[0] & 0x01 != 0 { 4 - ((p[0] >> 2) & 0x03) as usize } else { 4 };
    Some(&p[4..4 + len])
}

/// The object a frame of the initiate or abort kind names.
pub fn object_of(p: &Payload) -> ObjectIndex {
    ObjectIndex::new(u16::from_le_bytes([p[1], p[2]]), p[3])
}

pub fn abort(at: ObjectIndex, code: AbortCode) -> Payload {
    let mut p = [0u8; 8];
    p[0] = CS_ABORT;
    p[1..3].copy_from_slice(&at.index.to_le_bytes());
    p[3] = at.sub;
    p[4..8].copy_from_slice(&code.0.to_le_bytes());
    p
}

pub fn abort_code(p: &Payload) -> AbortCode {
    AbortCode(u32::from_le_bytes([p[4], p[5], p[6], p[7]]))
}

pub fn upload_request(at: ObjectIndex) -> Payload {
    canopen_rs::sdo::encode_upload_request(addr(at))
}

pub fn upload_segment_request(toggle: bool) -> Payload {
    canopen_rs::sdo::encode_upload_segment_request(toggle)
}

/// The bytes of an expedited transfer's 4 that `len` (1..=4) leaves unused: its `n` field.
fn unused_of_four(len: usize) -> u8 {
    u8::try_from(4 - len).expect("an expedited transfer carries 1..=4 bytes")
}

/// An expedited download of 1..=4 bytes.
pub fn download_expedited(at: ObjectIndex, data: &[u8]) -> Payload {
    debug_assert!((1..=4).contains(&data.len()));
    let mut p = [0u8; 8];
    p[0] = CS_1 | (unused_of_four(data.len()) << 2) | 0x03;
    p[1..3].copy_from_slice(&at.index.to_le_bytes());
    p[3] = at.sub;
    p[4..4 + data.len()].copy_from_slice(data);
    p
}

pub fn download_initiate_segmented(at: ObjectIndex, size: u32) -> Payload {
    canopen_rs::sdo::encode_download_initiate_segmented(addr(at), size)
}

/// A data segment (client download segment or server upload segment) of 0..=7 bytes.
pub fn segment(data: &[u8], toggle: bool, last: bool) -> Payload {
    canopen_rs::sdo::encode_data_segment(data, toggle, last).expect("segments are cut to 7 bytes")
}

/// Decodes a data segment: (toggle, last, data).
pub fn decode_segment(p: &Payload) -> Option<(bool, bool, &[u8])> {
    canopen_rs::sdo::decode_data_segment(p).ok().map(|s| (s.toggle, s.last, s.data))
}

pub fn download_response(at: ObjectIndex) -> Payload {
    canopen_rs::sdo::encode_download_response(addr(at))
}

pub fn download_segment_response(toggle: bool) -> Payload {
    canopen_rs::sdo::encode_download_segment_response(toggle)
}

/// Server upload-initiate response: expedited for 1..=4 bytes, else segmented with size.
pub fn upload_response(at: ObjectIndex, data: &[u8]) -> Payload {
    let mut p = [0u8; 8];
    p[1..3].copy_from_slice(&at.index.to_le_bytes());
    p[3] = at.sub;
    if (1..=4).contains(&data.len()) {
        p[0] = CS_2 | (unused_of_four(data.len()) << 2) | 0x03;
        p[4..4 + data.len()].copy_from_slice(data);
    } else {
        p[0] = CS_2 | 0x01;
        let size = u32::try_from(data.len()).expect("the server refuses uploads over 2^32 - 1 bytes");
        p[4..8].copy_from_slice(&size.to_le_bytes());
    }
    p
}

/// Block transfer (CiA 301 section 7.2.4.3.9-16).
pub mod block {
    use super::Payload;
    use crate::canopen::ObjectIndex;
    use crate::canopen::sdo::AbortCode;

    /// Client: block download (ccs 6). Server: block upload (scs 6).
    pub const CS_6: u8 = 0xC0;
    /// Client: block upload (ccs 5). Server: block download (scs 5).
    pub const CS_5: u8 = 0xA0;
    /// The largest number of segments in a sub-block.
    pub const MAX_BLKSIZE: u8 = 127;

    /// CRC-16 of block transfers: polynomial 0x1021, initial value 0 (CRC-16/XMODEM).
    pub fn crc16(data: &[u8]) -> u16 {
        let mut crc: u16 = 0;
        for &b in data {
            crc ^= u16::from(b) << 8;
            for _ in 0..8 {
                crc = if crc & 0x8000 != 0 { (crc << 1) ^ 0x1021 } else { crc << 1 };
            }
        }
        crc
    }

    fn with_object(cmd: u8, at: ObjectIndex) -> Payload {
        let mut p = [0u8; 8];
        p[0] = cmd;
        p[1..3].copy_from_slice(&at.index.to_le_bytes());
        p[3] = at.sub;
        p
    }

    /// Client initiates a block download of `size` bytes, with CRC.
    pub fn download_initiate(at: ObjectIndex, size: u32) -> Payload {
        let mut p = with_object(CS_6 | 0x04 | 0x02, at);
        p[4..8].copy_from_slice(&size.to_le_bytes());
        p
    }

    /// Server accepts a block download: CRC supported, `blksize` segments per sub-block.
    pub fn download_initiate_response(at: ObjectIndex, blksize: u8) -> Payload {
        let mut p = with_object(CS_5 | 0x04, at);
        p[4] = blksize;
        p
    }

    /// Client initiates a block upload with CRC, `blksize` segments per sub-block, no
    /// protocol switch.
    pub fn upload_initiate(at: ObjectIndex, blksize: u8) -> Payload {
        let mut p = with_object(CS_5 | 0x04, at);
        p[4] = blksize;
        p
    }

    /// Server answers a block upload initiate: CRC supported, size indicated.
    pub fn upload_initiate_response(at: ObjectIndex, size: u32) -> Payload {
        let mut p = with_object(CS_6 | 0x04 | 0x02, at);
        p[4..8].copy_from_slice(&size.to_le_bytes());
        p
    }

    /// Client: start the upload (after the initiate response).
    pub fn upload_start() -> Payload {
        [CS_5 | 0x03, 0, 0, 0, 0, 0, 0, 0]
    }

    /// One segment of a sub-block: sequence number 1..=127, bit 7 on the last of the transfer.
    pub fn segment(seq: u8, last: bool, data: &[u8]) -> Payload {
        let mut p = [0u8; 8];
        p[0] = seq | if last { 0x80 } else { 0 };
        p[1..1 + data.len()].copy_from_slice(data);
        p
    }

    /// The receiver's acknowledgement of a sub-block (either direction: cs/ss 2).
    pub fn ack(ackseq: u8, blksize: u8) -> Payload {
        [CS_5 | 0x02, ackseq, blksize, 0, 0, 0, 0, 0]
    }

    /// The sender's end: how many bytes of the last segment are not data, and the CRC.
    /// `cs` is CS_6 (client download end) or CS_6 (server upload end): both are 110.
    pub fn end(unused: u8, crc: u16) -> Payload {
        let c = crc.to_le_bytes();
        [CS_6 | (unused << 2) | 0x01, c[0], c[1], 0, 0, 0, 0, 0]
    }

    /// The receiver's end response.
    pub fn end_response() -> Payload {
        [CS_5 | 0x01, 0, 0, 0, 0, 0, 0, 0]
    }

    /// The frames of one sub-block of `data` from byte `from`, at most `blksize` segments,
    /// and where it ends.
    pub fn sub_block(data: &[u8], from: usize, blksize: u8) -> (Vec<Payload>, usize) {
        let mut frames = Vec::new();
        let mut at = from;
        for seq in 1..=blksize {
            let end = (at + 7).min(data.len());
            let last = end == data.len();
            frames.push(segment(seq, last, &data[at..end]));
            at = end;
            if last {
                break;
            }
        }
        (frames, at)
    }

    /// The receiving side of a block transfer (the client's upload, the server's download):
    /// it takes segments in sequence and acknowledges each sub-block at its end.
    #[derive(Debug, Clone, PartialEq, Eq)]
    pub struct Receiver {
        pub buf: Vec<u8>,
        next_seq: u8,
        /// The transfer's last segment came in sequence: the end frame is next.
        pub last_seen: bool,
    }

    impl Receiver {
        pub fn new(capacity: usize) -> Self {
            Receiver { buf: Vec::with_capacity(capacity), next_seq: 1, last_seen: false }
        }

        /// One segment; the acknowledgement to send when it ends the sub-block. The
        /// sub-block ends at its last segment or at the block size, in sequence or not:
        /// the acknowledgement names the last good one and the sender resends after it.
        pub fn segment(&mut self, p: &Payload) -> Option<Payload> {
            let seq = p[0] & 0x7F;
            let last = p[0] & 0x80 != 0;
            if seq == self.next_seq {
                self.buf.extend_from_slice(&p[1..8]);
                self.next_seq += 1;
                self.last_seen = last;
            }
            if !(last || seq == MAX_BLKSIZE) {
                return None;
            }
            let ackseq = self.next_seq - 1;
            self.next_seq = 1;
            Some(ack(ackseq, MAX_BLKSIZE))
        }

        /// The end frame: the data (without the last segment's unused bytes), checked
        /// against the CRC (when both sides use it) and the announced size.
        pub fn end(&mut self, p: &Payload, crc: bool, size: Option<usize>) -> Result<Vec<u8>, (AbortCode, String)> {
            if p[0] & 0xE3 != CS_6 | 0x01 {
                return Err((
                    AbortCode::BAD_COMMAND,
                    format!("unexpected command 0x{:02X} ending a block transfer", p[0]),
                ));
            }
            let unused = usize::from((p[0] >> 2) & 0x07);
            let keep = self.buf.len().saturating_sub(unused);
            self.buf.truncate(keep);
            if crc && crc16(&self.buf) != u16::from_le_bytes([p[1], p[2]]) {
                return Err((AbortCode::CRC_ERROR, "the block's CRC does not match its data".into()));
            }
            if let Some(s) = size
                && s != self.buf.len()
            {
                return Err((AbortCode::LENGTH_MISMATCH, format!("{s} bytes announced and {} sent", self.buf.len())));
            }
            Ok(std::mem::take(&mut self.buf))
        }
    }

    /// Segments needed for `len` bytes (at least one) and the unused bytes of the last.
    pub fn layout(len: usize) -> (usize, u8) {
        let segments = len.div_ceil(7).max(1);
        let unused = u8::try_from(segments * 7 - len).expect("0..=6 bytes of the last segment");
        (segments, unused)
    }

    #[cfg(test)]
    mod tests {
        use super::*;

        #[test]
        fn crc_known_answer_and_layout() {
            assert_eq!(crc16(b"123456789"), 0x31C3);
            assert_eq!(crc16(b""), 0);
            assert_eq!(layout(0), (1, 7));
            assert_eq!(layout(7), (1, 0));
            assert_eq!(layout(8), (2, 6));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// One command field, two meanings: 0x60 asks for an upload segment, and answers an
    /// initiate download.
    #[test]
    fn the_same_specifier_decodes_by_direction() {
        assert_eq!(ClientCommand::of(0x60), ClientCommand::UploadSegment);
        assert_eq!(ServerCommand::of(0x60), ServerCommand::InitiateDownload);
        assert_eq!(ClientCommand::of(0x23), ClientCommand::InitiateDownload);
        assert_eq!(ServerCommand::of(0x20), ServerCommand::DownloadSegment);
        assert_eq!(ClientCommand::of(0x40), ClientCommand::InitiateUpload);
        assert_eq!(ServerCommand::of(0x4B), ServerCommand::InitiateUpload);
        assert_eq!(ClientCommand::of(0xA4), ClientCommand::BlockUpload);
        assert_eq!(ServerCommand::of(0xA4), ServerCommand::BlockDownload);
        assert_eq!(ClientCommand::of(0x80), ClientCommand::Abort);
        assert_eq!(ServerCommand::of(0xE0), ServerCommand::Reserved);
    }
}
