//! SDO frame layouts shared by client and server. Where canopen-rs has a codec that is
//! correct for a case, it is used; command bytes it does not accept (unsized uploads
//! 0x40/0x42, every abort code) are handled here.

use canopen_rs::Address;

use crate::canopen::ObjectIndex;
use crate::canopen::sdo::AbortCode;

pub type Payload = [u8; 8];

/// Command specifier field (bits 5..7 of byte 0).
pub const CS_MASK: u8 = 0xE0;
/// Client: download segment / Server: upload segment.
pub const CS_SEGMENT_DATA: u8 = 0x00;
/// Server: download segment response. Client: initiate download.
pub const CS_1: u8 = 0x20;
/// Client: initiate upload / Server: initiate upload response.
pub const CS_2: u8 = 0x40;
/// Client: upload segment / Server: initiate download response.
pub const CS_3: u8 = 0x60;
pub const CS_ABORT: u8 = 0x80;
pub const TOGGLE: u8 = 0x10;

fn addr(at: ObjectIndex) -> Address {
    Address::new(at.index, at.sub)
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

/// An expedited download of 1..=4 bytes.
pub fn download_expedited(at: ObjectIndex, data: &[u8]) -> Payload {
    debug_assert!((1..=4).contains(&data.len()));
    let mut p = [0u8; 8];
    p[0] = CS_1 | (((4 - data.len()) as u8) << 2) | 0x03;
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
        p[0] = CS_2 | (((4 - data.len()) as u8) << 2) | 0x03;
        p[4..4 + data.len()].copy_from_slice(data);
    } else {
        p[0] = CS_2 | 0x01;
        p[4..8].copy_from_slice(&(data.len() as u32).to_le_bytes());
    }
    p
}
