//! The recording's event log (`events.jsonl`) and `meta.json` as the report reads them:
//! every line that is not an event is named (file:line, what is wrong) and skipped, the
//! rest is read; a log without its closing line says the recording was cut short.

use std::fmt::Write as _;

use crate::daemon::events::{Event, Kind, Severity};
use crate::daemon::recorder::{CLOSED_MESSAGE, EVENTS_FILE};
use crate::daemon::recording_dir::META_FILE;

/// The event log as read.
#[derive(Debug, Default)]
pub struct EventLog {
    pub events: Vec<Event>,
    /// The file was there (older recordings have none).
    pub present: bool,
    /// Its last event is the recorder's closing line.
    pub closed: bool,
}

/// Reads `events.jsonl`; `warnings` gets one line per line skipped.
pub fn parse_events(text: Option<&str>, warnings: &mut Vec<String>) -> EventLog {
    let Some(text) = text else { return EventLog::default() };
    let mut log = EventLog { present: true, ..EventLog::default() };
    for (k, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        match serde_json::from_str::<Event>(line) {
            Ok(e) if e.t_s.is_finite() => log.events.push(e),
            Ok(e) => warnings.push(format!("{EVENTS_FILE}:{}: t_s {} is not a time: line skipped", k + 1, e.t_s)),
            Err(e) => warnings.push(format!("{EVENTS_FILE}:{}: not an event ({e}): line skipped", k + 1)),
        }
    }
    log.closed = log.events.last().is_some_and(|e| e.kind == Kind::Service && e.message.starts_with(CLOSED_MESSAGE));
    log
}

/// What of `meta.json` the report uses, checked: a field of the wrong type is named and
/// left out, not taken.
#[derive(Debug, Default)]
pub struct Meta {
    pub start_utc: Option<String>,
    pub config_file: Option<String>,
    pub strategy: Option<String>,
    pub morphd_version: Option<String>,
    pub nodes: Vec<u8>,
}

pub fn parse_meta(text: Option<&str>, warnings: &mut Vec<String>) -> Meta {
    let mut meta = Meta::default();
    let Some(text) = text else { return meta };
    let doc: serde_json::Value = match serde_json::from_str(text) {
        Ok(v) => v,
        Err(e) => {
            warnings.push(format!("{META_FILE}:{}:{}: not JSON ({e}): its fields are not used", e.line(), e.column()));
            return meta;
        }
    };
    let Some(obj) = doc.as_object() else {
        warnings.push(format!("{META_FILE}: not a JSON object: its fields are not used"));
        return meta;
    };
    let mut text_field = |key: &str| match obj.get(key) {
        None => None,
        Some(serde_json::Value::String(s)) => Some(s.clone()),
        Some(other) => {
            warnings.push(format!("{META_FILE}: {key} is {other}, not a text: not used"));
            None
        }
    };
    meta.start_utc = text_field("start_utc");
    meta.config_file = text_field("config_file");
    meta.strategy = text_field("strategy");
    meta.morphd_version = text_field("morphd_version");
    match obj.get("drives") {
        None => {}
        Some(serde_json::Value::Array(drives)) => {
            for (i, d) in drives.iter().enumerate() {
                match d["node"].as_u64() {
                    Some(n @ 1..=127) => meta.nodes.push(n as u8),
                    _ => {
                        warnings.push(format!(
                            "{META_FILE}: drives[{i}].node is {}, not a node id 1..=127: the drive list comes from the feedback",
                            d["node"]
                        ));
                        meta.nodes.clear();
                        break;
                    }
                }
            }
        }
        Some(other) => warnings.push(format!("{META_FILE}: drives is {other}, not a list: not used")),
    }
    meta
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// The table of every event, notable ones marked.
pub fn table(log: &EventLog) -> String {
    let mut html = String::from("<h2>Events</h2>");
    if !log.present {
        html += "<p>This recording has no event log (events.jsonl: recordings made before it existed).</p>";
        return html;
    }
    html += "<table><tr><th>t [s]</th><th>severity</th><th>kind</th><th>nodes</th><th>code</th><th>what</th><th>who</th></tr>";
    for e in &log.events {
        let class = match e.severity {
            Severity::Error => " class=\"bad\"",
            Severity::Warn => " class=\"warn\"",
            Severity::Info => "",
        };
        let nodes: Vec<String> = e.nodes.iter().map(ToString::to_string).collect();
        let code = e.code.map(|c| format!("0x{c:04X}")).unwrap_or_default();
        let _ = write!(
            html,
            "<tr{class}><td>{:.3}</td><td>{:?}</td><td>{}</td><td>{}</td><td>{code}</td><td style=\"text-align:left\">{}</td><td>{}</td></tr>",
            e.t_s,
            e.severity,
            e.kind.name(),
            nodes.join(","),
            esc(&e.message),
            esc(e.source.as_deref().unwrap_or(""))
        );
    }
    html += "</table>";
    html
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_lines_are_named_and_skipped_and_a_log_without_its_closing_line_is_cut_short() {
        let mut w = Vec::new();
        let text = concat!(
            r#"{"t_s":1.0,"severity":"warn","kind":"estop","nodes":[1,2],"message":"quick stop on node(s) 1,2: E-stop by the operator"}"#,
            "\n{\"t_s\":2.0,\"severity\":\"error\"\n",
            r#"{"t_s":3.0,"severity":"error","kind":"fault","nodes":[2],"code":34321,"message":"node 2: EMCY 0x8611"}"#,
            "\n"
        );
        let log = parse_events(Some(text), &mut w);
        assert_eq!(log.events.len(), 2);
        assert!(!log.closed);
        assert_eq!(w.len(), 1);
        assert!(w[0].starts_with("events.jsonl:2: not an event"), "{w:?}");
        let html = table(&log);
        assert!(html.contains("E-stop by the operator") && html.contains("0x8611"), "{html}");
        let closed = format!(
            "{text}{{\"t_s\":4.0,\"severity\":\"info\",\"kind\":\"service\",\"message\":\"{CLOSED_MESSAGE}: 1 of 1\"}}\n"
        );
        assert!(parse_events(Some(&closed), &mut w).closed);
    }

    #[test]
    fn a_garbage_meta_json_is_named_and_not_used() {
        let mut w = Vec::new();
        let m = parse_meta(Some("{\"drives\": [{\"node\": 900}], \"strategy\": 3"), &mut w);
        assert!(m.nodes.is_empty() && m.strategy.is_none());
        assert!(w[0].starts_with("meta.json:1:"), "{w:?}");
        let mut w = Vec::new();
        let m = parse_meta(Some(r#"{"drives": [{"node": 900}], "strategy": 3, "start_utc": "x"}"#), &mut w);
        assert_eq!(m.start_utc.as_deref(), Some("x"));
        assert!(m.strategy.is_none() && m.nodes.is_empty());
        assert_eq!(w.len(), 2, "{w:?}");
        assert!(w.iter().any(|l| l.contains("drives[0].node is 900")), "{w:?}");
        let mut w = Vec::new();
        parse_meta(Some("[1, 2]"), &mut w);
        assert!(w[0].contains("not a JSON object"), "{w:?}");
    }
}
