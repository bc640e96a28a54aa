//! `morphd report DIR`: a recording made into one self-contained HTML file (inline SVG,
//! no scripts, no network): per drive the setpoint (dY_opt), the position and the LVDT
//! (dY_real) against time, the faults on the time line (a drive's statusword fault bit
//! first seen), and per setpoint (each flight case or manual setpoint) the final error
//! dY_opt - dY_real of every drive at the end of its segment: the paper's Fig. 14, made
//! from a real run. The recording's event log (`events.jsonl`) adds E-stops, faults
//! found by the host, refusals and the flight case of each setpoint.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};

use crate::daemon::events::Kind;
use crate::daemon::recorder::{EVENTS_FILE, FEEDBACK_FILE, FEEDBACK_HEADER, SETPOINT_FILE};
use crate::daemon::recording_dir::META_FILE;
use crate::sim::plot::{Panel, Series, svg};

pub mod events;
use events::EventLog;

#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// The recording folder (`run --record DIR`, or one of its run folders).
    pub dir: PathBuf,
    /// Where to write the report (default: DIR/report.html).
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
}

/// One feedback row.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Row {
    pub t_s: f64,
    pub node: u8,
    pub statusword: u16,
    pub position_mm: f64,
    pub lvdt_mm: f64,
}

/// One setpoint row: when, in which mode, dY_opt per drive.
#[derive(Debug, Clone, PartialEq)]
pub struct SetpointRow {
    pub t_s: f64,
    pub mode: String,
    pub dy_mm: Vec<f64>,
}

fn num<T: std::str::FromStr>(v: Option<&str>, file: &str, line: usize, what: &str) -> anyhow::Result<T> {
    let v = v.with_context(|| format!("{file}:{line}: no {what} column"))?;
    v.trim().parse().map_err(|_| anyhow::anyhow!("{file}:{line}: {what} {v:?} is not a number"))
}

/// The feedback rows; a row that does not read is named in `warnings` and skipped.
pub fn parse_feedback(text: &str, warnings: &mut Vec<String>) -> anyhow::Result<Vec<Row>> {
    let mut lines = text.lines();
    match lines.next() {
        Some(h) if h.trim() == FEEDBACK_HEADER => {}
        other => bail!("{FEEDBACK_FILE}:1: the header is {other:?}, not {FEEDBACK_HEADER:?}"),
    }
    let mut rows = Vec::new();
    for (k, l) in lines.enumerate() {
        let line = k + 2;
        let row = || -> anyhow::Result<Row> {
            let mut c = l.split(',');
            let t_s = num(c.next(), FEEDBACK_FILE, line, "t_s")?;
            let node = num(c.next(), FEEDBACK_FILE, line, "node")?;
            let statusword = num(c.next(), FEEDBACK_FILE, line, "statusword")?;
            let _counts: i64 = num(c.next(), FEEDBACK_FILE, line, "position_counts")?;
            let position_mm = num(c.next(), FEEDBACK_FILE, line, "position_mm")?;
            let _mv: f64 = num(c.next(), FEEDBACK_FILE, line, "lvdt_mv")?;
            let lvdt_mm = num(c.next(), FEEDBACK_FILE, line, "lvdt_mm")?;
            Ok(Row { t_s, node, statusword, position_mm, lvdt_mm })
        };
        match row() {
            Ok(r) => rows.push(r),
            Err(e) => warnings.push(format!("{e}: row skipped")),
        }
    }
    Ok(rows)
}

/// The setpoint rows (one per segment); a row that does not read is named in
/// `warnings` and skipped.
pub fn parse_setpoints(text: &str, warnings: &mut Vec<String>) -> anyhow::Result<(usize, Vec<SetpointRow>)> {
    let mut lines = text.lines();
    let header = lines.next().with_context(|| format!("{SETPOINT_FILE}:1: empty"))?;
    let drives = header.split(',').filter(|c| c.starts_with("dy")).count();
    if !header.starts_with("t_s,mode") || drives == 0 {
        bail!("{SETPOINT_FILE}:1: the header {header:?} is not t_s,mode,dy1_mm..,target1_mm..");
    }
    let mut rows = Vec::new();
    for (k, l) in lines.enumerate() {
        let line = k + 2;
        let row = || -> anyhow::Result<(f64, String, Vec<f64>)> {
            let mut c = l.split(',');
            let t_s = num(c.next(), SETPOINT_FILE, line, "t_s")?;
            let mode = c.next().with_context(|| format!("{SETPOINT_FILE}:{line}: no mode"))?.to_string();
            let dy_mm: Vec<f64> = (1..=drives)
                .map(|d| num(c.next(), SETPOINT_FILE, line, &format!("dy{d}_mm")))
                .collect::<Result<_, _>>()?;
            Ok((t_s, mode, dy_mm))
        };
        let (t_s, mode, dy_mm) = match row() {
            Ok(r) => r,
            Err(e) => {
                warnings.push(format!("{e}: row skipped"));
                continue;
            }
        };
        // A row with the same dY_opt (the LVDT trim moving the targets) continues the
        // segment of the one before.
        if rows.last().is_some_and(|p: &SetpointRow| p.mode == mode && p.dy_mm == dy_mm) {
            continue;
        }
        rows.push(SetpointRow { t_s, mode, dy_mm });
    }
    Ok((drives, rows))
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;")
}

/// The report's HTML. `nodes`: the drives' node ids in the configuration's order (from
/// meta.json, else the order they appear in the feedback).
/// `events`: the event log (empty for a recording without one); `warnings`: what could
/// not be read, shown at the top.
pub fn build(
    title: &str,
    nodes: &[u8],
    feedback: &[Row],
    setpoints: &[SetpointRow],
    events: &EventLog,
    warnings: &[String],
) -> String {
    let mut html = String::new();
    let _ = write!(
        html,
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{t}</title><style>body{{font-family:sans-serif;margin:16px}}table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}th{{background:#eee}}.bad{{color:#c00;font-weight:bold}}.warn{{color:#a60}}</style></head><body><h1>{t}</h1>",
        t = esc(title)
    );
    let end = feedback.last().map_or(0.0, |r| r.t_s);
    // Faults: the first row of each drive with the statusword's fault bit, per episode.
    let mut faults = Vec::new();
    for &n in nodes {
        let mut was = false;
        for r in feedback.iter().filter(|r| r.node == n) {
            let f = r.statusword & 0x0008 != 0;
            if f && !was {
                faults.push((r.t_s, n, r.statusword));
            }
            was = f;
        }
    }
    let _ = write!(html, "<p>{} feedback rows, {} setpoints, {:.1} s.</p>", feedback.len(), setpoints.len(), end);
    if events.present && !events.closed {
        let _ = write!(
            html,
            "<p class=\"bad\">This recording was cut short: its event log has no closing line (the daemon was killed, or a write failed: a full disk). What is here ends at {end:.3} s.</p>"
        );
    }
    if !warnings.is_empty() {
        html += "<h2>What could not be read</h2><ul>";
        for w in warnings {
            let _ = write!(html, "<li>{}</li>", esc(w));
        }
        html += "</ul>";
    }
    // E-stops and faults from the event log (host-detected faults show no fault bit).
    let stops: Vec<&crate::daemon::events::Event> =
        events.events.iter().filter(|e| matches!(e.kind, Kind::Estop | Kind::Fault)).collect();
    let _ = write!(
        html,
        "<h2>Final error per setpoint (dY_opt - dY_real at the end of its segment)</h2><table><tr><th>t [s]</th><th>mode</th><th>flight case</th>"
    );
    for (i, n) in nodes.iter().enumerate() {
        let _ = write!(html, "<th>drive {} (node {n}): dY_opt / dY_real / error [mm]</th>", i + 1);
    }
    html += "</tr>";
    for (k, sp) in setpoints.iter().enumerate() {
        let until = setpoints.get(k + 1).map_or(f64::INFINITY, |n| n.t_s);
        // The set-point's event has the same time (written to 4 decimals in the CSV).
        let case = events
            .events
            .iter()
            .find(|e| e.kind == Kind::Setpoint && e.setpoint_mm.is_some() && (e.t_s - sp.t_s).abs() < 6e-5)
            .and_then(|e| e.flight_case)
            .map_or_else(|| "-".to_string(), |c| c.to_string());
        let _ = write!(html, "<tr><td>{:.3}</td><td>{}</td><td>{case}</td>", sp.t_s, esc(&sp.mode));
        for (i, &n) in nodes.iter().enumerate() {
            let last = feedback.iter().rfind(|r| r.node == n && r.t_s >= sp.t_s && r.t_s < until);
            let want = sp.dy_mm.get(i).copied().unwrap_or(f64::NAN);
            match last {
                Some(r) => {
                    let e = want - r.lvdt_mm;
                    let class = if e.abs() > 0.05 { " class=\"bad\"" } else { "" };
                    let _ = write!(html, "<td{class}>{want:.3} / {:.3} / {e:+.3}</td>", r.lvdt_mm);
                }
                None => {
                    let _ = write!(html, "<td>{want:.3} / - / -</td>");
                }
            }
        }
        html += "</tr>";
    }
    html += "</table><p>Errors over 0.05 mm in red.</p><h2>Faults and E-stops</h2>";
    if faults.is_empty() && stops.is_empty() {
        html += if events.present {
            "<p>No E-stop, no fault: no drive showed its fault bit and supervision found none.</p>"
        } else {
            "<p>No drive showed its fault bit (this recording has no event log: E-stops and faults found by the host are not known).</p>"
        };
    } else {
        html += "<ul>";
        for e in &stops {
            let class = if e.kind == Kind::Estop { "warn" } else { "bad" };
            let _ = write!(html, "<li class=\"{class}\">{:.3} s: {}: {}</li>", e.t_s, e.kind.name(), esc(&e.message));
        }
        for (t, n, sw) in &faults {
            let _ = write!(html, "<li>{t:.3} s: node {n} fault (statusword 0x{sw:04X})</li>");
        }
        html += "</ul>";
    }
    html += &events::table(events);
    html += "<h2>Setpoint, position and LVDT per drive</h2>";
    for (i, &n) in nodes.iter().enumerate() {
        let mut setpoint = Vec::new();
        let mut prev: Option<f64> = None;
        for sp in setpoints {
            let v = sp.dy_mm.get(i).copied().unwrap_or(f64::NAN);
            if let Some(p) = prev {
                setpoint.push((sp.t_s, p));
            }
            setpoint.push((sp.t_s, v));
            prev = Some(v);
        }
        if let Some(p) = prev {
            setpoint.push((end, p));
        }
        let rows = feedback.iter().filter(|r| r.node == n);
        let position: Vec<(f64, f64)> = rows.clone().map(|r| (r.t_s, r.position_mm)).collect();
        let lvdt: Vec<(f64, f64)> = rows.map(|r| (r.t_s, r.lvdt_mm)).collect();
        let mut series = vec![
            Series { name: "setpoint dY_opt", color: "#d62728", points: setpoint },
            Series { name: "position", color: "#1f77b4", points: position },
            Series { name: "LVDT dY_real", color: "#2ca02c", points: lvdt },
        ];
        for (t, _, _) in faults.iter().filter(|f| f.1 == n) {
            series.push(Series { name: "fault", color: "#000000", points: vec![(*t, -3.0), (*t, 3.0)] });
        }
        for e in stops.iter().filter(|e| e.kind == Kind::Estop || e.nodes.contains(&n)) {
            let (name, color) = if e.kind == Kind::Estop { ("E-stop", "#ff7f0e") } else { ("fault", "#000000") };
            series.push(Series { name, color, points: vec![(e.t_s, -3.0), (e.t_s, 3.0)] });
        }
        let panel = Panel { y_label: "dY [mm]", series };
        html += &svg(&format!("drive {} (node {n})", i + 1), "t [s] since supervision started", &[panel]);
    }
    html += "</body></html>\n";
    html
}

/// A recording's file as text. Bytes that are not UTF-8 are named (file, line, byte
/// offset) in `warnings` and read as U+FFFD, so the rest of the file is still used.
fn read_text(path: &std::path::Path, name: &str, warnings: &mut Vec<String>) -> std::io::Result<String> {
    let bytes = std::fs::read(path)?;
    match String::from_utf8(bytes) {
        Ok(t) => Ok(t),
        Err(e) => {
            let at = e.utf8_error().valid_up_to();
            let bytes = e.into_bytes();
            let line = bytes[..at].iter().filter(|&&b| b == b'\n').count() + 1;
            warnings.push(format!(
                "{name}:{line}: byte {at} is not UTF-8 (and maybe more after it): read as U+FFFD, that row is skipped"
            ));
            Ok(String::from_utf8_lossy(&bytes).into_owned())
        }
    }
}

pub fn run(args: &ReportArgs) -> anyhow::Result<ExitCode> {
    let mut warnings = Vec::new();
    let mut read = |name: &str| -> anyhow::Result<String> {
        let p = args.dir.join(name);
        read_text(&p, name, &mut warnings)
            .with_context(|| format!("reading {} (is {} a recording?)", p.display(), args.dir.display()))
    };
    let feedback_text = read(FEEDBACK_FILE)?;
    let setpoint_text = read(SETPOINT_FILE)?;
    // Optional: older recordings have no event log, a copied one may lack its meta.json.
    let events_text = read(EVENTS_FILE).ok();
    let meta_text = read(META_FILE).ok();
    let feedback =
        parse_feedback(&feedback_text, &mut warnings).with_context(|| format!("in {}", args.dir.display()))?;
    let (drives, setpoints) =
        parse_setpoints(&setpoint_text, &mut warnings).with_context(|| format!("in {}", args.dir.display()))?;
    let events = events::parse_events(events_text.as_deref(), &mut warnings);
    let meta = events::parse_meta(meta_text.as_deref(), &mut warnings);
    let mut nodes = meta.nodes.clone();
    if nodes.is_empty() {
        for r in &feedback {
            if !nodes.contains(&r.node) {
                nodes.push(r.node);
            }
        }
        nodes.truncate(drives.max(1));
    }
    let title = if meta_text.is_some() {
        let or = |v: &Option<String>| v.clone().unwrap_or_else(|| "?".into());
        format!(
            "morphd recording of {} ({}, {}, morphd {})",
            or(&meta.start_utc),
            or(&meta.config_file),
            or(&meta.strategy),
            or(&meta.morphd_version)
        )
    } else {
        format!("morphd recording {}", args.dir.display())
    };
    for w in &warnings {
        super::diag::warning(&format!("{}: {w}", args.dir.display()));
    }
    if events.present && !events.closed {
        super::diag::warning(&format!(
            "{}: the recording was cut short (no closing line in {EVENTS_FILE}: the daemon was killed, or a write failed)",
            args.dir.display()
        ));
    }
    let html = build(&title, &nodes, &feedback, &setpoints, &events, &warnings);
    let out = args.out.clone().unwrap_or_else(|| args.dir.join("report.html"));
    std::fs::write(&out, html).with_context(|| format!("writing {}", out.display()))?;
    println!(
        "report written to {} ({} drives, {} setpoints, {} events)",
        out.display(),
        nodes.len(),
        setpoints.len(),
        events.events.len()
    );
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_report_by_hand() {
        let fb = format!(
            "{FEEDBACK_HEADER}\n0.01,1,567,0,0.0,2500,0.0\n0.5,1,1591,2000,0.49,2740,0.48\n0.9,1,1591,2000,0.49,2740,0.48\n0.95,1,8,2000,0.49,2740,0.48\n"
        );
        let mut w = Vec::new();
        let feedback = parse_feedback(&fb, &mut w).unwrap();
        assert_eq!(feedback.len(), 4);
        // The trim's new targets (same dY_opt) are one segment with the setpoint.
        let (drives, sp) =
            parse_setpoints("t_s,mode,dy1_mm,target1_mm\n0.1,manual,0.5,0.5\n0.3,manual,0.5,0.51\n", &mut w).unwrap();
        assert_eq!((drives, sp.len()), (1, 1));
        let html = build("t", &[1], &feedback, &sp, &EventLog::default(), &[]);
        assert!(html.contains("0.500 / 0.480 / +0.020"), "the final error of the segment");
        assert!(html.contains("0.950 s: node 1 fault (statusword 0x0008)"));
        assert_eq!(html.matches("<svg").count(), 1, "one plot per drive");
        assert!(w.is_empty(), "{w:?}");
        let e = parse_feedback("t_s,node\n", &mut w).unwrap_err().to_string();
        assert!(e.contains("feedback.csv:1: the header"), "{e}");
        // A bad row is named and skipped; the rows after it are read.
        let rows = parse_feedback(&format!("{FEEDBACK_HEADER}\n0.1,1,x,0,0,0,0\n0.2,1,7,0,0,0,0\n"), &mut w).unwrap();
        assert_eq!(rows.len(), 1);
        assert_eq!(w, vec!["feedback.csv:2: statusword \"x\" is not a number: row skipped"]);
    }
}
