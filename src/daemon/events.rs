//! What happened during supervision, as typed events: one per thing that happened
//! (a fault, a quick stop naming every node it went to, a mode change, a set-point with
//! its flight case, a refusal, an E-stop and who sent it).
//!
//! Each event goes three ways from one place (`Core::note`): the process's log, at a
//! level that fits it (faults and stops WARN or ERROR, so `journalctl -p warning` shows
//! them) with structured fields; the status (`log` lines and `events`, for the page's
//! history); and the recording's `events.jsonl` (for `morphd report`).

use serde::{Deserialize, Serialize};

use crate::canopen::NodeId;

/// How much an event matters to the crew; the log level it is written at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Severity {
    Info,
    Warn,
    Error,
}

/// What kind of thing happened (the `kind` field of the log and of `events.jsonl`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Kind {
    /// Supervision started or stopped, the recording, the service itself.
    Service,
    /// A mode change.
    Mode,
    /// A set-point taken, or one that was superseded or dropped before the drives took it.
    Setpoint,
    /// A request refused, with why.
    Refusal,
    /// A drive's fault, with its cause.
    Fault,
    /// An E-stop, with who sent it.
    Estop,
    /// A quick stop sent, and whether each drive confirmed it.
    Stop,
    /// A procedure on the drives (homing, reset, re-commissioning, re-referencing).
    Job,
    /// The bus link (down, back) and what could not be sent on it.
    Bus,
    /// A drive's state or readings (heartbeat back, feedback late, trim at its limit,
    /// EMCY reset, a reference checked).
    Drive,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Service => "service",
            Kind::Mode => "mode",
            Kind::Setpoint => "setpoint",
            Kind::Refusal => "refusal",
            Kind::Fault => "fault",
            Kind::Estop => "estop",
            Kind::Stop => "stop",
            Kind::Job => "job",
            Kind::Bus => "bus",
            Kind::Drive => "drive",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Event {
    /// Seconds since supervision started (the recording's time base).
    pub t_s: f64,
    pub severity: Severity,
    pub kind: Kind,
    /// Every node the event concerns (one line names them all).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub nodes: Vec<u8>,
    /// An EMCY error code, or the CANopen abort code of a failed transfer.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub code: Option<u32>,
    /// The mode the event left supervision in, where it is about modes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mode: Option<String>,
    /// The flight case of a set-point.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub flight_case: Option<u32>,
    /// A set-point's displacements, mm, one per drive.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub setpoint_mm: Option<Vec<f64>>,
    /// Who asked (an E-stop's client: peer address and user agent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    pub message: String,
}

impl Event {
    pub fn new(severity: Severity, kind: Kind, message: impl Into<String>) -> Event {
        Event {
            t_s: 0.0,
            severity,
            kind,
            nodes: Vec::new(),
            code: None,
            mode: None,
            flight_case: None,
            setpoint_mm: None,
            source: None,
            message: message.into(),
        }
    }

    pub fn info(kind: Kind, message: impl Into<String>) -> Event {
        Event::new(Severity::Info, kind, message)
    }

    pub fn warn(kind: Kind, message: impl Into<String>) -> Event {
        Event::new(Severity::Warn, kind, message)
    }

    pub fn error(kind: Kind, message: impl Into<String>) -> Event {
        Event::new(Severity::Error, kind, message)
    }

    pub fn nodes(mut self, nodes: &[NodeId]) -> Event {
        self.nodes = nodes.iter().map(|n| n.get()).collect();
        self
    }

    pub fn node(self, node: NodeId) -> Event {
        self.nodes(&[node])
    }

    pub fn code(mut self, code: u32) -> Event {
        self.code = Some(code);
        self
    }

    pub fn code_opt(mut self, code: Option<u32>) -> Event {
        self.code = code;
        self
    }

    pub fn mode(mut self, mode: impl ToString) -> Event {
        self.mode = Some(mode.to_string());
        self
    }

    pub fn setpoint(mut self, dy_mm: &[f64], flight_case: Option<u32>) -> Event {
        self.setpoint_mm = Some(dy_mm.to_vec());
        self.flight_case = flight_case;
        self
    }

    pub fn source(mut self, source: impl Into<String>) -> Event {
        self.source = Some(source.into());
        self
    }

    /// The line of the status's log: `[12.345 s] message`.
    pub fn line(&self) -> String {
        format!("[{:.3} s] {}", self.t_s, self.message)
    }

    /// Writes the event to the process's log at its level, with its fields (JSON
    /// lines carry them as fields; text lines as `key=value` after the message).
    pub fn trace(&self) {
        let nodes = self.nodes.iter().map(ToString::to_string).collect::<Vec<_>>().join(",");
        let code = self.code.map(|c| format!("0x{c:04X}"));
        macro_rules! at {
            ($level:expr) => {
                tracing::event!(
                    $level,
                    kind = self.kind.name(),
                    nodes = (!nodes.is_empty()).then_some(nodes.as_str()),
                    code = code.as_deref(),
                    mode = self.mode.as_deref(),
                    flight_case = self.flight_case,
                    source = self.source.as_deref(),
                    "{}",
                    self.message
                )
            };
        }
        match self.severity {
            Severity::Info => at!(tracing::Level::INFO),
            Severity::Warn => at!(tracing::Level::WARN),
            Severity::Error => at!(tracing::Level::ERROR),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_event_is_one_json_line_without_empty_fields_and_reads_back() {
        let n = |k| NodeId::new(k).unwrap();
        let mut e = Event::error(Kind::Fault, "node 2: EMCY 0x8611").nodes(&[n(2), n(3)]).code(0x8611);
        e.t_s = 3.25;
        let text = serde_json::to_string(&e).unwrap();
        assert_eq!(
            text,
            r#"{"t_s":3.25,"severity":"error","kind":"fault","nodes":[2,3],"code":34321,"message":"node 2: EMCY 0x8611"}"#
        );
        assert_eq!(serde_json::from_str::<Event>(&text).unwrap(), e);
        assert_eq!(e.line(), "[3.250 s] node 2: EMCY 0x8611");
    }
}
