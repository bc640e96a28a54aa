//! Decoding the feedback TPDO (statusword, position actual, LVDT input) into engineering
//! units. The supervisor and the replay of a recorded log use the same decoder.

use serde::Serialize;

use crate::canopen::pdo::PdoMap;
use crate::canopen::{Frame, NodeId, cob};
use crate::config::Config;

/// One feedback sample of one drive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Feedback {
    pub node: NodeId,
    pub statusword: u16,
    pub position_counts: i32,
    pub position_mm: f64,
    pub lvdt_mv: i16,
    pub lvdt_mm: f64,
}

#[derive(Debug, Clone)]
pub struct FeedbackDecoder {
    map: PdoMap,
    counts_per_mm: f64,
    drives: Vec<(NodeId, crate::config::Lvdt)>,
}

impl FeedbackDecoder {
    pub fn new(config: &Config, map: PdoMap) -> Self {
        FeedbackDecoder {
            map,
            counts_per_mm: config.mechanism.counts_per_mm(),
            drives: config.drives.iter().map(|d| (d.node_id, d.lvdt)).collect(),
        }
    }

    /// The feedback in a frame, if it is the feedback TPDO1 of a configured drive.
    /// A TPDO1 of the wrong length is an error (it is not our mapping).
    pub fn decode(&self, frame: &Frame) -> Option<Result<Feedback, String>> {
        let cob::CobKind::Tpdo(1, node) = cob::classify(frame.id()) else { return None };
        let (_, lvdt) = self.drives.iter().find(|(n, _)| *n == node)?;
        Some(self.map.decode(frame.data()).map_err(|e| format!("node {node} TPDO1: {e}")).and_then(|values| {
            // Each value as the type the drive's statusword, position and analog input
            // have; a dictionary that maps them wider is not the mapping morphd plans.
            let v = |k: usize| values[k].1.as_i128().unwrap_or(0);
            let out_of_range =
                |what: &str, k| format!("node {node} TPDO1: the {what} {} is out of its type's range", v(k));
            let statusword = u16::try_from(v(0)).map_err(|_| out_of_range("statusword", 0))?;
            let counts = i32::try_from(v(1)).map_err(|_| out_of_range("position", 1))?;
            let mv = i16::try_from(v(2)).map_err(|_| out_of_range("analog input", 2))?;
            Ok(Feedback {
                node,
                statusword,
                position_counts: counts,
                position_mm: f64::from(counts) / self.counts_per_mm,
                lvdt_mv: mv,
                lvdt_mm: lvdt.displacement_mm(f64::from(mv)),
            })
        }))
    }
}
