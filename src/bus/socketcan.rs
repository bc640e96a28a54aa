//! The SocketCAN backend: the only code that touches a CAN socket. It uses the
//! `socketcan` crate's socket (open, bind, options, frame types) under tokio's `AsyncFd`,
//! and reads with `recvmsg` itself, because the crate does not hand out the kernel's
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
        let f = socketcan::CanFrame::from(raw);
        Ok(match (f.id(), &f) {
            (Id::Standard(id), socketcan::CanFrame::Data(_)) => {
                Received::Frame(Frame::new(CobId::new(id.as_raw()).expect("11-bit"), f.data()).expect("<= 8 bytes"))
            }
            (Id::Standard(id), socketcan::CanFrame::Remote(_)) => {
                Received::Frame(Frame::remote(CobId::new(id.as_raw()).expect("11-bit"), f.dlc() as u8))
            }
            (_, socketcan::CanFrame::Error(_)) if raw.can_id & libc::CAN_ERR_BUSOFF != 0 => Received::BusOff,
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

/// One `recvmsg`: the frame and, when the kernel attached it, its drop counter.
/// (Unsafe allowed: the frame is read straight into libc's `can_frame`, which the
/// socketcan crate converts, and the control message walked with the CMSG macros.)
#[allow(unsafe_code)]
fn read_with_drops(fd: std::os::fd::RawFd) -> std::io::Result<(libc::can_frame, Option<u32>)> {
    // SAFETY: can_frame is plain old data; all-zero is a valid value.
    let mut frame: libc::can_frame = unsafe { std::mem::zeroed() };
    let mut iov =
        libc::iovec { iov_base: (&mut frame as *mut libc::can_frame).cast(), iov_len: size_of::<libc::can_frame>() };
    // Room for one u32 control message (and some to spare), 8-byte aligned.
    let mut control = [0u64; 8];
    // SAFETY: msghdr is plain old data.
    let mut msg: libc::msghdr = unsafe { std::mem::zeroed() };
    msg.msg_iov = &mut iov;
    msg.msg_iovlen = 1;
    msg.msg_control = control.as_mut_ptr().cast();
    msg.msg_controllen = size_of_val(&control) as _;
    // SAFETY: fd is a socket; msg points at live buffers of the sizes given.
    let n = unsafe { libc::recvmsg(fd, &mut msg, 0) };
    if n < 0 {
        return Err(std::io::Error::last_os_error());
    }
    if n as usize != size_of::<libc::can_frame>() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("a {n}-byte read is not a CAN frame"),
        ));
    }
    let mut dropped = None;
    // SAFETY: the CMSG_* walk stays within msg_control as the kernel filled it.
    unsafe {
        let mut c = libc::CMSG_FIRSTHDR(&msg);
        while !c.is_null() {
            if (*c).cmsg_level == libc::SOL_SOCKET
                && (*c).cmsg_type == libc::SO_RXQ_OVFL
                && (*c).cmsg_len as usize >= libc::CMSG_LEN(size_of::<u32>() as u32) as usize
            {
                dropped = Some(std::ptr::read_unaligned(libc::CMSG_DATA(c).cast::<u32>()));
            }
            c = libc::CMSG_NXTHDR(&msg, c);
        }
    }
    Ok((frame, dropped))
}
