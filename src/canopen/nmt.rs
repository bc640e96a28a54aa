//! NMT: node-control commands, NMT states and the heartbeat/boot-up frame, using
//! canopen-rs's codecs.

use std::fmt;

use serde::Serialize;

use super::{Frame, NodeId, cob};

/// NMT node-control commands (CiA 301 section 7.2.8.3.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum NmtCommand {
    Start,
    Stop,
    PreOperational,
    ResetNode,
    ResetCommunication,
}

impl NmtCommand {
    fn wire(self) -> canopen_rs::NmtCommand {
        match self {
            NmtCommand::Start => canopen_rs::NmtCommand::StartRemoteNode,
            NmtCommand::Stop => canopen_rs::NmtCommand::StopRemoteNode,
            NmtCommand::PreOperational => canopen_rs::NmtCommand::EnterPreOperational,
            NmtCommand::ResetNode => canopen_rs::NmtCommand::ResetNode,
            NmtCommand::ResetCommunication => canopen_rs::NmtCommand::ResetCommunication,
        }
    }

    fn from_wire(c: canopen_rs::NmtCommand) -> NmtCommand {
        match c {
            canopen_rs::NmtCommand::StartRemoteNode => NmtCommand::Start,
            canopen_rs::NmtCommand::StopRemoteNode => NmtCommand::Stop,
            canopen_rs::NmtCommand::EnterPreOperational => NmtCommand::PreOperational,
            canopen_rs::NmtCommand::ResetNode => NmtCommand::ResetNode,
            canopen_rs::NmtCommand::ResetCommunication => NmtCommand::ResetCommunication,
        }
    }

    /// The command frame for one node, or for all (`None`).
    pub fn frame(self, target: Option<NodeId>) -> Frame {
        let node = match target {
            Some(n) => canopen_rs::NodeId::new(n.get()).expect("1..=127"),
            None => canopen_rs::NodeId::BROADCAST,
        };
        Frame::internal(cob::NMT, &canopen_rs::nmt::encode_command(self.wire(), node))
    }

    /// Decodes an NMT frame: the command and its target (`None`: every node).
    pub fn decode(data: &[u8]) -> Option<(NmtCommand, Option<NodeId>)> {
        let bytes: [u8; 2] = data.try_into().ok()?;
        let (c, n) = canopen_rs::nmt::decode_command(&bytes).ok()?;
        let target = if n.raw() == 0 { None } else { Some(NodeId::new(n.raw()).ok()?) };
        Some((NmtCommand::from_wire(c), target))
    }
}

impl fmt::Display for NmtCommand {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            NmtCommand::Start => "start",
            NmtCommand::Stop => "stop",
            NmtCommand::PreOperational => "enter pre-operational",
            NmtCommand::ResetNode => "reset node",
            NmtCommand::ResetCommunication => "reset communication",
        })
    }
}

/// A node's NMT state as its heartbeat reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum NmtState {
    /// The boot-up message (state byte 0).
    BootUp,
    Stopped,
    Operational,
    PreOperational,
}

impl NmtState {
    pub fn heartbeat_byte(self) -> u8 {
        match self {
            NmtState::BootUp => 0x00,
            NmtState::Stopped => 0x04,
            NmtState::Operational => 0x05,
            NmtState::PreOperational => 0x7F,
        }
    }

    /// Decodes a heartbeat frame's data (one byte; the toggle bit 7 is ignored).
    pub fn from_heartbeat(data: &[u8]) -> Option<NmtState> {
        let [byte] = data else { return None };
        Some(match canopen_rs::nmt::decode_heartbeat(&[*byte]).ok()? {
            canopen_rs::NmtState::Initialising => NmtState::BootUp,
            canopen_rs::NmtState::Stopped => NmtState::Stopped,
            canopen_rs::NmtState::Operational => NmtState::Operational,
            canopen_rs::NmtState::PreOperational => NmtState::PreOperational,
        })
    }

    pub fn heartbeat_frame(self, node: NodeId) -> Frame {
        Frame::new(cob::heartbeat(node), &[self.heartbeat_byte()]).expect("1 byte")
    }
}

impl fmt::Display for NmtState {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            NmtState::BootUp => "boot-up",
            NmtState::Stopped => "stopped",
            NmtState::Operational => "operational",
            NmtState::PreOperational => "pre-operational",
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn command_frames() {
        let n = NodeId::new(3).unwrap();
        let f = NmtCommand::Start.frame(Some(n));
        assert_eq!((f.raw_id(), f.data()), (0, &[0x01, 0x03][..]));
        assert_eq!(NmtCommand::ResetCommunication.frame(None).data(), &[0x82, 0x00]);
        assert_eq!(NmtCommand::PreOperational.frame(None).data(), &[0x80, 0x00]);
        assert_eq!(NmtCommand::decode(&[0x81, 0x05]), Some((NmtCommand::ResetNode, Some(NodeId::new(5).unwrap()))));
        assert_eq!(NmtCommand::decode(&[0x02, 0x00]), Some((NmtCommand::Stop, None)));
        assert_eq!(NmtCommand::decode(&[0x99, 0x00]), None);
        assert_eq!(NmtCommand::decode(&[0x01]), None);
    }

    #[test]
    fn heartbeat_states() {
        assert_eq!(NmtState::from_heartbeat(&[0x00]), Some(NmtState::BootUp));
        assert_eq!(NmtState::from_heartbeat(&[0x7F]), Some(NmtState::PreOperational));
        assert_eq!(NmtState::from_heartbeat(&[0x85]), Some(NmtState::Operational)); // toggle bit
        assert_eq!(NmtState::from_heartbeat(&[0x33]), None);
        assert_eq!(NmtState::from_heartbeat(&[]), None);
        let f = NmtState::Stopped.heartbeat_frame(NodeId::new(2).unwrap());
        assert_eq!((f.raw_id(), f.data()), (0x702, &[0x04][..]));
    }
}
