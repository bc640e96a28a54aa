//! The SocketCAN backend (socketcan 4, tokio): the only code that touches a CAN socket.

use std::time::Duration;

use socketcan::{EmbeddedFrame, Id, StandardId};

use super::error::{BusError, check_interface_name};
use crate::canopen::{CobId, Frame};

/// What came off the socket.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Received {
    Frame(Frame),
    /// A frame CANopen does not use here (29-bit id, error frame); kept for the log.
    Foreign(String),
}

pub struct SocketCanPort {
    iface: String,
    socket: socketcan::tokio::CanSocket,
}

impl std::fmt::Debug for SocketCanPort {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SocketCanPort({})", self.iface)
    }
}

impl SocketCanPort {
    pub fn open(iface: &str) -> Result<Self, BusError> {
        check_interface_name(iface)?;
        let socket = socketcan::tokio::CanSocket::open(iface).map_err(|e| BusError::from_io(iface, e))?;
        Ok(SocketCanPort { iface: iface.to_string(), socket })
    }

    pub fn iface(&self) -> &str {
        &self.iface
    }

    pub async fn send(&self, frame: Frame) -> Result<(), BusError> {
        let id = StandardId::new(frame.raw_id()).expect("11-bit");
        let f = if frame.is_remote() {
            socketcan::CanFrame::new_remote(id, frame.len()).expect("dlc <= 8")
        } else {
            socketcan::CanFrame::new(id, frame.data()).expect("<= 8 bytes")
        };
        // A full transmit queue (ENOBUFS) is transient on a real bus: retry briefly.
        let mut tries = 0;
        loop {
            match self.socket.write_frame(f).await {
                Ok(()) => return Ok(()),
                Err(e) if e.raw_os_error() == Some(105) && tries < 100 => {
                    tries += 1;
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
                Err(e) => return Err(BusError::from_io(&self.iface, e)),
            }
        }
    }

    pub async fn recv(&self) -> Result<Received, BusError> {
        let f = self.socket.read_frame().await.map_err(|e| BusError::from_io(&self.iface, e))?;
        Ok(match (f.id(), &f) {
            (Id::Standard(id), socketcan::CanFrame::Data(_)) => {
                Received::Frame(Frame::new(CobId::new(id.as_raw()).expect("11-bit"), f.data()).expect("<= 8 bytes"))
            }
            (Id::Standard(id), socketcan::CanFrame::Remote(_)) => {
                Received::Frame(Frame::remote(CobId::new(id.as_raw()).expect("11-bit"), f.dlc() as u8))
            }
            (_, socketcan::CanFrame::Error(e)) => Received::Foreign(format!("error frame {e:?}")),
            (Id::Extended(id), _) => Received::Foreign(format!("29-bit frame {:08X}#{:02X?}", id.as_raw(), f.data())),
        })
    }
}
