//! The drives' error history (0x1003): read at the start of supervision and after each
//! new EMCY, so a fault a drive had before morphd started shows as more than a statusword
//! bit, and every fault's code history is in the status.

use super::slot::describe_history_entry;
use super::{Action, Core};
use crate::canopen::NodeId;
use crate::daemon::events::{Event, Kind};
use crate::daemon::failure::ProcedureError;

impl Core {
    /// Asks the shell to read 0x1003 of `nodes` (one read per drive at a time).
    pub(super) fn read_error_history(&mut self, nodes: &[NodeId]) {
        let mut asked = Vec::new();
        for &node in nodes {
            if let Some(i) = self.index_of(node)
                && !std::mem::replace(&mut self.drives[i].history_reading, true)
            {
                asked.push(node);
            }
        }
        if !asked.is_empty() {
            self.actions.push_back(Action::ReadErrorHistory(asked));
        }
    }

    /// A read of 0x1003 of `node` ended: the history, newest first, or why not.
    pub fn handle_error_history(&mut self, node: NodeId, result: Result<Vec<u32>, ProcedureError>) {
        let Some(i) = self.index_of(node) else { return };
        self.drives[i].history_reading = false;
        match result {
            Ok(list) => {
                let first = self.drives[i].error_history.is_none();
                if first && !list.is_empty() {
                    let entries: Vec<String> = list.iter().map(|&e| describe_history_entry(e)).collect();
                    let text = format!(
                        "node {node}: error history (0x1003) at the start, newest first: {}",
                        entries.join(", ")
                    );
                    self.note(Event::warn(Kind::Drive, text).node(node));
                }
                self.drives[i].error_history = Some(list);
            }
            Err(e) => {
                let text = format!("node {node}: the error history (0x1003) could not be read: {e}");
                self.note(Event::warn(Kind::Drive, text).node(node));
            }
        }
    }
}
