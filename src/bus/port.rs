//! A bus member of either backend, behind one type (no trait objects, no async traits).

use super::error::BusError;
use super::memory::MemoryPort;
use super::socketcan::{Received, SocketCanPort, interface_up};
use crate::canopen::Frame;

#[derive(Debug)]
pub enum BusPort {
    Memory(MemoryPort),
    SocketCan(SocketCanPort),
}

impl BusPort {
    /// Opens a SocketCAN interface by name (`can0`, `vcan0`, ...).
    pub fn socketcan(iface: &str) -> Result<BusPort, BusError> {
        Ok(BusPort::SocketCan(SocketCanPort::open(iface)?))
    }

    pub fn name(&self) -> &str {
        match self {
            BusPort::Memory(_) => "mem",
            BusPort::SocketCan(s) => s.iface(),
        }
    }

    pub async fn send(&self, frame: Frame) -> Result<(), BusError> {
        match self {
            BusPort::Memory(m) => m.send(frame).await,
            BusPort::SocketCan(s) => s.send(frame).await,
        }
    }

    pub async fn recv(&mut self) -> Result<Received, BusError> {
        match self {
            BusPort::Memory(m) => m.recv().await.map(Received::Frame),
            BusPort::SocketCan(s) => s.recv().await,
        }
    }

    /// Frames the kernel dropped on this port's socket since it was opened (0 on the
    /// in-process bus, which drops nothing).
    pub fn kernel_drops(&self) -> u32 {
        match self {
            BusPort::Memory(_) => 0,
            BusPort::SocketCan(s) => s.kernel_drops(),
        }
    }

    /// After a failure: opens the interface again if it is up (a new socket, so the
    /// kernel's drop counter starts again from 0); an error says why not yet.
    pub fn reopen(&mut self) -> Result<(), BusError> {
        match self {
            BusPort::Memory(m) if m.link_up() => Ok(()),
            BusPort::Memory(_) => Err(BusError::LinkDown { iface: "mem".into() }),
            BusPort::SocketCan(s) => {
                let iface = s.iface().to_string();
                if !interface_up(&iface)? {
                    return Err(BusError::LinkDown { iface });
                }
                *s = SocketCanPort::open(&iface)?;
                Ok(())
            }
        }
    }
}
