//! A bus member of either backend, behind one type (no trait objects, no async traits).

use super::error::BusError;
use super::memory::MemoryPort;
use super::socketcan::{Received, SocketCanPort};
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
            BusPort::Memory(m) => {
                m.send(frame).await;
                Ok(())
            }
            BusPort::SocketCan(s) => s.send(frame).await,
        }
    }

    pub async fn recv(&mut self) -> Result<Received, BusError> {
        match self {
            BusPort::Memory(m) => m.recv().await.map(Received::Frame).ok_or(BusError::Closed),
            BusPort::SocketCan(s) => s.recv().await,
        }
    }
}
