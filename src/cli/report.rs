//! `morphd report DIR`: a recording made into one self-contained HTML file (inline SVG,
//! no scripts, no network): per drive the setpoint (dY_opt), the position and the LVDT
//! (dY_real) against time, the faults on the time line (a drive's statusword fault bit
//! first seen), and per setpoint (each flight case or manual setpoint) the final error
//! dY_opt - dY_real of every drive at the end of its segment: the paper's Fig. 14, made
//! from a real run.

use std::fmt::Write as _;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};

use crate::daemon::recorder::{FEEDBACK_FILE, FEEDBACK_HEADER, SETPOINT_FILE};
use crate::daemon::recording_dir::META_FILE;
use crate::sim::plot::{Panel, Series, svg};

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

pub fn parse_feedback(text: &str) -> anyhow::Result<Vec<Row>> {
    let mut lines = text.lines();
    match lines.next() {
        Some(h) if h.trim() == FEEDBACK_HEADER => {}
        other => bail!("{FEEDBACK_FILE}:1: the header is {other:?}, not {FEEDBACK_HEADER:?}"),
    }
    let mut rows = Vec::new();
    for (k, l) in lines.enumerate() {
        let line = k + 2;
        let mut c = l.split(',');
        let t_s = num(c.next(), FEEDBACK_FILE, line, "t_s")?;
        let node = num(c.next(), FEEDBACK_FILE, line, "node")?;
        let statusword = num(c.next(), FEEDBACK_FILE, line, "statusword")?;
        let _counts: i64 = num(c.next(), FEEDBACK_FILE, line, "position_counts")?;
        let position_mm = num(c.next(), FEEDBACK_FILE, line, "position_mm")?;
        let _mv: f64 = num(c.next(), FEEDBACK_FILE, line, "lvdt_mv")?;
        let lvdt_mm = num(c.next(), FEEDBACK_FILE, line, "lvdt_mm")?;
        rows.push(Row { t_s, node, statusword, position_mm, lvdt_mm });
    }
    Ok(rows)
}

pub fn parse_setpoints(text: &str) -> anyhow::Result<(usize, Vec<SetpointRow>)> {
    let mut lines = text.lines();
    let header = lines.next().with_context(|| format!("{SETPOINT_FILE}:1: empty"))?;
    let drives = header.split(',').filter(|c| c.starts_with("dy")).count();
    if !header.starts_with("t_s,mode") || drives == 0 {
        bail!("{SETPOINT_FILE}:1: the header {header:?} is not t_s,mode,dy1_mm..,target1_mm..");
    }
    let mut rows = Vec::new();
    for (k, l) in lines.enumerate() {
        let line = k + 2;
        let mut c = l.split(',');
        let t_s = num(c.next(), SETPOINT_FILE, line, "t_s")?;
        let mode = c.next().with_context(|| format!("{SETPOINT_FILE}:{line}: no mode"))?.to_string();
        let dy_mm: Vec<f64> =
            (1..=drives).map(|d| num(c.next(), SETPOINT_FILE, line, &format!("dy{d}_mm"))).collect::<Result<_, _>>()?;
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
pub fn build(title: &str, nodes: &[u8], feedback: &[Row], setpoints: &[SetpointRow]) -> String {
    let mut html = String::new();
    let _ = write!(
        html,
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>{t}</title><style>body{{font-family:sans-serif;margin:16px}}table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:3px 8px;text-align:right}}th{{background:#eee}}.bad{{color:#c00;font-weight:bold}}</style></head><body><h1>{t}</h1>",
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
    let _ = write!(
        html,
        "<h2>Final error per setpoint (dY_opt - dY_real at the end of its segment)</h2><table><tr><th>t [s]</th><th>mode</th>"
    );
    for (i, n) in nodes.iter().enumerate() {
        let _ = write!(html, "<th>drive {} (node {n}): dY_opt / dY_real / error [mm]</th>", i + 1);
    }
    html += "</tr>";
    for (k, sp) in setpoints.iter().enumerate() {
        let until = setpoints.get(k + 1).map_or(f64::INFINITY, |n| n.t_s);
        let _ = write!(html, "<tr><td>{:.3}</td><td>{}</td>", sp.t_s, esc(&sp.mode));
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
    html += "</table><p>Errors over 0.05 mm in red.</p><h2>Faults</h2>";
    if faults.is_empty() {
        html += "<p>No drive showed its fault bit.</p>";
    } else {
        html += "<ul>";
        for (t, n, sw) in &faults {
            let _ = write!(html, "<li>{t:.3} s: node {n} fault (statusword 0x{sw:04X})</li>");
        }
        html += "</ul>";
    }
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
        let panel = Panel { y_label: "dY [mm]", series };
        html += &svg(&format!("drive {} (node {n})", i + 1), "t [s] since supervision started", &[panel]);
    }
    html += "</body></html>\n";
    html
}

pub fn run(args: &ReportArgs) -> anyhow::Result<ExitCode> {
    let read = |name: &str| -> anyhow::Result<String> {
        let p = args.dir.join(name);
        std::fs::read_to_string(&p)
            .with_context(|| format!("reading {} (is {} a recording?)", p.display(), args.dir.display()))
    };
    let feedback = parse_feedback(&read(FEEDBACK_FILE)?).with_context(|| format!("in {}", args.dir.display()))?;
    let (drives, setpoints) =
        parse_setpoints(&read(SETPOINT_FILE)?).with_context(|| format!("in {}", args.dir.display()))?;
    let meta: Option<serde_json::Value> = read(META_FILE).ok().and_then(|t| serde_json::from_str(&t).ok());
    let mut nodes: Vec<u8> = meta
        .as_ref()
        .and_then(|m| {
            m["drives"].as_array().map(|d| d.iter().filter_map(|x| x["node"].as_u64().map(|n| n as u8)).collect())
        })
        .unwrap_or_default();
    if nodes.is_empty() {
        for r in &feedback {
            if !nodes.contains(&r.node) {
                nodes.push(r.node);
            }
        }
        nodes.truncate(drives.max(1));
    }
    let title = match &meta {
        Some(m) => format!(
            "morphd recording of {} ({}, {}, morphd {})",
            m["start_utc"].as_str().unwrap_or("?"),
            m["config_file"].as_str().unwrap_or("?"),
            m["strategy"].as_str().unwrap_or("?"),
            m["morphd_version"].as_str().unwrap_or("?")
        ),
        None => format!("morphd recording {}", args.dir.display()),
    };
    let html = build(&title, &nodes, &feedback, &setpoints);
    let out = args.out.clone().unwrap_or_else(|| args.dir.join("report.html"));
    std::fs::write(&out, html).with_context(|| format!("writing {}", out.display()))?;
    println!("report written to {} ({} drives, {} setpoints)", out.display(), nodes.len(), setpoints.len());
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
        let feedback = parse_feedback(&fb).unwrap();
        assert_eq!(feedback.len(), 4);
        // The trim's new targets (same dY_opt) are one segment with the setpoint.
        let (drives, sp) =
            parse_setpoints("t_s,mode,dy1_mm,target1_mm\n0.1,manual,0.5,0.5\n0.3,manual,0.5,0.51\n").unwrap();
        assert_eq!((drives, sp.len()), (1, 1));
        let html = build("t", &[1], &feedback, &sp);
        assert!(html.contains("0.500 / 0.480 / +0.020"), "the final error of the segment");
        assert!(html.contains("0.950 s: node 1 fault (statusword 0x0008)"));
        assert_eq!(html.matches("<svg").count(), 1, "one plot per drive");
        let e = parse_feedback("t_s,node\n").unwrap_err().to_string();
        assert!(e.contains("feedback.csv:1: the header"), "{e}");
        let e = parse_feedback(&format!("{FEEDBACK_HEADER}\n0.1,1,x,0,0,0,0\n")).unwrap_err().to_string();
        assert!(e.contains("feedback.csv:2: statusword \"x\" is not a number"), "{e}");
    }
}
