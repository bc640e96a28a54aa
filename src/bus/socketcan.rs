//! The SocketCAN backend: the only code that touches a CAN socket. It uses the
//! `socketcan` crate's socket (open, bind, options, frame types) under tokio's `AsyncFd`,
//! and reads with `recvmsg` (nix) itself, because the crate does not hand out the kernel's
//! drop counter (`SO_RXQ_OVFL`): every received frame comes with the number of frames
//! the kernel has dropped on this socket so far (its receive queue was full).

use std::os::fd::AsRawFd;
use std::time::Duration;

use socketcan::{EmbeddedFrame, Id, Socket, SocketOptions, StandardId};
use tokio::io::Interest;
use tokio::io::unix::AsyncFd;

use super::error::{BusError, check_interface_name};
use crate::canopen::{CobId, Frame};

/// What came off the socket.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Received {
    Frame(Frame),
    /// A frame CANopen does not use here (29-bit id, error frame), as candump writes
    /// its body (`12345678#DEADBEEF`): recorded, not decoded.
    Foreign(String),
    /// The controller went bus-off (an error frame said so): the link is down.
    BusOff,
}

pub struct SocketCanPort {
    iface: String,
    socket: AsyncFd<socketcan::CanSocket>,
    /// The kernel's drop counter of this socket, as of the last frame read.
    dropped: u32,
}

impl std::fmt::Debug for SocketCanPort {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "SocketCanPort({})", self.iface)
    }
}

/// Error frames asked of the kernel: bus-off (the link is down) and controller problems
/// (logged); not every bit error of a noisy bus.
const ERROR_MASK: u32 = libc::CAN_ERR_BUSOFF | libc::CAN_ERR_CRTL | libc::CAN_ERR_RESTARTED;

impl SocketCanPort {
    /// (Unsafe allowed: registering the socket with tokio's reactor, below.)
    #[allow(unsafe_code)]
    pub fn open(iface: &str) -> Result<Self, BusError> {
        check_interface_name(iface)?;
        let io = |e| BusError::from_io(iface, e);
        let socket = socketcan::CanSocket::open(iface).map_err(io)?;
        socket.set_nonblocking(true).map_err(io)?;
        socket.set_error_filter(ERROR_MASK).map_err(io)?;
        nix::sys::socket::setsockopt(&socket, nix::sys::socket::sockopt::RxqOvfl, &1).map_err(|e| io(e.into()))?;
        // SAFETY: the socket owns its descriptor, which stays open and the same until the
        // AsyncFd (which owns the socket) is dropped.
        let socket = unsafe { AsyncFd::register(socket) }.map_err(|e| io(e.into_parts().1))?;
        Ok(SocketCanPort { iface: iface.to_string(), socket, dropped: 0 })
    }

    pub fn iface(&self) -> &str {
        &self.iface
    }

    /// Frames the kernel dropped on this socket since it was opened (`SO_RXQ_OVFL`, as
    /// of the last frame read).
    pub fn kernel_drops(&self) -> u32 {
        self.dropped
    }

    /// Sets the socket's receive buffer (`SO_RCVBUF`); tests make it small to provoke drops.
    pub fn set_receive_buffer(&self, bytes: usize) -> Result<(), BusError> {
        nix::sys::socket::setsockopt(self.socket.get_ref(), nix::sys::socket::sockopt::RcvBuf, &bytes)
            .map_err(|e| BusError::from_io(&self.iface, e.into()))
    }

    pub async fn send(&self, frame: Frame) -> Result<(), BusError> {
        let id = StandardId::new(frame.raw_id()).expect("11-bit");
        let f = if frame.is_remote() {
            socketcan::CanFrame::new_remote(id, frame.len()).expect("dlc <= 8")
        } else {
            socketcan::CanFrame::new(id, frame.data()).expect("<= 8 bytes")
        };
        // A full transmit queue (ENOBUFS) is transient on a real bus: retry briefly. If it
        // stays full for 100 ms (no other node acknowledges, say), that is a link failure.
        let mut tries = 0;
        loop {
            match self.socket.async_io(Interest::WRITABLE, |s| s.write_frame(&f)).await {
                Ok(()) => return Ok(()),
                Err(e) if e.raw_os_error() == Some(libc::ENOBUFS) && tries < 100 => {
                    tries += 1;
                    tokio::time::sleep(Duration::from_millis(1)).await;
                }
                Err(e) => return Err(BusError::from_io(&self.iface, e)),
            }
        }
    }

    pub async fn recv(&mut self) -> Result<Received, BusError> {
        let (raw, dropped) = self
            .socket
            .async_io(Interest::READABLE, |s| read_with_drops(s.as_raw_fd()))
            .await
            .map_err(|e| BusError::from_io(&self.iface, e))?;
        if let Some(d) = dropped {
            self.dropped = d;
        }
        let (can_id, f) = frame_of(&raw);
        Ok(match (f.id(), &f) {
            (Id::Standard(id), socketcan::CanFrame::Data(_)) => {
                Received::Frame(Frame::new(CobId::new(id.as_raw()).expect("11-bit"), f.data()).expect("<= 8 bytes"))
            }
            (Id::Standard(id), socketcan::CanFrame::Remote(_)) => {
                Received::Frame(Frame::remote(CobId::new(id.as_raw()).expect("11-bit"), f.dlc() as u8))
            }
            (_, socketcan::CanFrame::Error(_)) if can_id & libc::CAN_ERR_BUSOFF != 0 => Received::BusOff,
            (_, socketcan::CanFrame::Error(_)) | (Id::Extended(_), _) => Received::Foreign(format!("{f:X}")),
        })
    }
}

/// Whether a Linux interface is administratively up and has its carrier (what a reopen
/// after a failure waits for): `/sys/class/net/IFACE/flags` has IFF_UP and `operstate`
/// is not `down` (a vcan interface reports `unknown` when up; a CAN controller in
/// bus-off has no carrier).
pub fn interface_up(iface: &str) -> Result<bool, BusError> {
    check_interface_name(iface)?;
    let dir = std::path::Path::new("/sys/class/net").join(iface);
    let read = |name: &str| std::fs::read_to_string(dir.join(name)).map(|s| s.trim().to_string());
    let flags = match read("flags") {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(BusError::NoSuchInterface { iface: iface.to_string() });
        }
        Err(e) => return Err(BusError::from_io(iface, e)),
    };
    let flags = u32::from_str_radix(flags.trim_start_matches("0x"), 16).unwrap_or(0);
    let oper = read("operstate").unwrap_or_default();
    Ok(flags & libc::IFF_UP as u32 != 0 && !matches!(oper.as_str(), "down" | "lowerlayerdown" | "notpresent"))
}

/// The size of a classic CAN frame as the kernel hands it over (`struct can_frame`).
const CAN_MTU: usize = 16;

/// One `recvmsg` (nix): the frame's bytes as the kernel wrote them and, when it
/// attached it, the socket's drop counter (`SO_RXQ_OVFL`).
fn read_with_drops(fd: std::os::fd::RawFd) -> std::io::Result<([u8; CAN_MTU], Option<u32>)> {
    use nix::sys::socket::{ControlMessageOwned, MsgFlags, recvmsg};
    let mut buf = [0u8; CAN_MTU];
    let mut control = nix::cmsg_space!(u32);
    let mut iov = [std::io::IoSliceMut::new(&mut buf)];
    let msg = recvmsg::<()>(fd, &mut iov, Some(&mut control), MsgFlags::empty())?;
    let n = msg.bytes;
    let dropped = msg
        .cmsgs()?
        .filter_map(|c| match c {
            ControlMessageOwned::RxqOvfl(d) => Some(d),
            _ => None,
        })
        .last();
    if n != CAN_MTU {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("a {n}-byte read is not a CAN frame"),
        ));
    }
    Ok((buf, dropped))
}

/// A `struct can_frame` read off the socket as the socketcan crate's frame: the id word
/// (native byte order, flags in its top bits), the length at byte 4, the data from byte 8.
fn frame_of(raw: &[u8; CAN_MTU]) -> (u32, socketcan::CanFrame) {
    let can_id = u32::from_ne_bytes([raw[0], raw[1], raw[2], raw[3]]);
    let len = usize::from(raw[4]).min(8);
    let data = &raw[8..8 + len];
    let id: Id = if can_id & libc::CAN_EFF_FLAG != 0 {
        socketcan::ExtendedId::new(can_id & libc::CAN_EFF_MASK).expect("masked to 29 bits").into()
    } else {
        StandardId::new((can_id & libc::CAN_SFF_MASK) as u16).expect("masked to 11 bits").into()
    };
    let frame = if can_id & libc::CAN_ERR_FLAG != 0 {
        socketcan::CanFrame::Error(socketcan::CanErrorFrame::new_error(can_id, &raw[8..16]).expect("8 bytes"))
    } else if can_id & libc::CAN_RTR_FLAG != 0 {
        socketcan::CanFrame::new_remote(id, len).expect("dlc <= 8")
    } else {
        socketcan::CanFrame::new(id, data).expect("<= 8 bytes")
    };
    (can_id, frame)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `struct can_frame` as the kernel writes it.
    fn raw(can_id: u32, data: &[u8]) -> [u8; CAN_MTU] {
        let mut b = [0u8; CAN_MTU];
        b[..4].copy_from_slice(&can_id.to_ne_bytes());
        b[4] = u8::try_from(data.len()).unwrap();
        b[8..8 + data.len()].copy_from_slice(data);
        b
    }

    #[test]
    fn the_kernels_frame_bytes_decode_as_candump_writes_them() {
        let cases = [
            (raw(0x181, &[0x37, 0x02, 0xAA]), "181#3702AA"),
            (raw(0x701 | libc::CAN_RTR_FLAG, &[]), "701#R"),
            (raw(0x1234_5678 | libc::CAN_EFF_FLAG, &[0xDE, 0xAD]), "12345678#DEAD"),
            (raw(libc::CAN_ERR_FLAG | libc::CAN_ERR_BUSOFF, &[0; 8]), "20000040#0000000000000000"),
        ];
        for (bytes, candump) in cases {
            let (_, f) = frame_of(&bytes);
            assert_eq!(format!("{f:X}"), candump);
        }
        // A remote frame's length is its DLC, not data: "#R" followed by it.
        let (_, f) = frame_of(&raw(0x701 | libc::CAN_RTR_FLAG, &[]));
        assert!(matches!(f, socketcan::CanFrame::Remote(_)));
        let (id, f) = frame_of(&raw(libc::CAN_ERR_FLAG | libc::CAN_ERR_BUSOFF, &[0; 8]));
        assert!(matches!(f, socketcan::CanFrame::Error(_)) && id & libc::CAN_ERR_BUSOFF != 0);
    }
}
