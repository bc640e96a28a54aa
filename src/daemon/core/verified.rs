//! Started without commissioning (`run --no-commission`): the drives were verified
//! against the plan instead. A drive that differs, or could not be read, is not enabled:
//! a fault naming its objects, the E-stop stands with that cause, and the operator's reset
//! commissions it with the plan before it enables every drive. `--accept-unverified`
//! (the expert's override) says the differences at WARN and goes on.

use super::Core;
use crate::canopen::NodeId;
use crate::daemon::events::{Event, Kind};
use crate::daemon::status::Mode;
use crate::daemon::verification::Verification;

impl Core {
    /// What the verification at the start found; `accepted`: `--accept-unverified`.
    pub fn verified(&mut self, v: &Verification, accepted: bool) {
        let mut held: Vec<NodeId> = Vec::new();
        for d in v.drives.iter().filter(|d| !d.matches()) {
            let list = d.summary();
            if accepted {
                let text = format!(
                    "node {}: differs from the commissioning plan, enabled anyway (--accept-unverified): {list}",
                    d.node
                );
                self.note(Event::warn(Kind::Drive, text).node(d.node));
                continue;
            }
            held.push(d.node);
            let text = format!("not verified against the commissioning plan, so not enabled: {list}");
            if let Some(i) = self.index_of(d.node) {
                self.drives[i].fault = Some(text.clone());
            }
            self.needs_commission.insert(d.node);
            self.note(Event::error(Kind::Fault, format!("node {}: {text}", d.node)).node(d.node));
        }
        if held.is_empty() {
            let n: usize = v.drives.iter().map(|d| d.checked).sum();
            let text = format!("every drive verified against the commissioning plan ({n} objects read)");
            return self.note(Event::info(Kind::Service, text));
        }
        let list: Vec<String> = held.iter().map(ToString::to_string).collect();
        self.mode = Mode::Estop;
        self.estop_cause = Some(format!(
            "node(s) {} differ from the commissioning plan (see their faults): no drive is enabled; POST /api/reset commissions them with the plan, then enables every drive (or restart with --accept-unverified)",
            list.join(",")
        ));
    }
}
