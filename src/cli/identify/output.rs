//! What `morphd identify` prints and writes: the table or JSON per drive, the recording
//! folder, and the configuration with the measured values.

use std::fmt;
use std::path::Path;
use std::sync::Arc;

use anyhow::Context;
use serde_json::json;

use crate::config::Config;
use crate::daemon::identify::{Identified, IdentifyError};
use crate::ident::Estimate;
use crate::ident::config_edit::{self, Setting};
use crate::ident::plan::Options;
use crate::od::ObjectDictionary;

/// The configuration's text, for `--write-config`.
pub fn source_text(arg: &super::ConfigArg) -> anyhow::Result<String> {
    match &arg.config {
        Some(p) => crate::input_file::read_text(p).with_context(|| format!("reading {}", p.display())),
        None => Ok(crate::config::WING_TOML.to_string()),
    }
}

/// `--write-config FILE` must not be the configuration it starts from (that would lose
/// what was assumed) and its folder must exist.
pub fn check_config_target(out: &Path, input: Option<&Path>) -> anyhow::Result<()> {
    if let Some(i) = input
        && (out == i || (out.exists() && std::fs::canonicalize(out).ok() == std::fs::canonicalize(i).ok()))
    {
        anyhow::bail!(
            "--write-config {}: that is the configuration being read; give another file (the original stays as the record of what was assumed)",
            out.display()
        );
    }
    let dir = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !dir.is_dir() {
        anyhow::bail!("--write-config {}: the folder {} does not exist", out.display(), dir.display());
    }
    if out.is_dir() {
        anyhow::bail!("--write-config {}: a folder; give a file name", out.display());
    }
    Ok(())
}

/// One parameter of one drive beside the configured value.
struct Param {
    key: &'static str,
    unit: &'static str,
    est: Estimate,
    configured: Option<f64>,
}

struct Row {
    node: u8,
    name: String,
    outcome: Result<(Vec<Param>, serde_json::Value), String>,
}

pub struct Report {
    rows: Vec<Row>,
    window_mm: f64,
    max_current_a: f64,
}

fn params(config: &Config, d: &Identified) -> Vec<Param> {
    let st = &d.statics;
    let dy = &d.dynamics;
    vec![
        Param {
            key: "travel_mm_per_rev",
            unit: "mm/rev",
            est: st.travel_mm_per_rev,
            configured: Some(config.mechanism.travel_mm_per_rev),
        },
        Param {
            key: "skin_stiffness_n_per_mm",
            unit: "N/mm",
            est: st.skin_stiffness_n_per_mm,
            configured: Some(config.sim.skin_stiffness_n_per_mm),
        },
        Param {
            key: "inertia_kg_m2",
            unit: "kg m^2",
            est: dy.inertia_kg_m2,
            configured: Some(config.motor.inertia_kg_m2),
        },
        Param {
            key: "friction_nm_s_per_rad",
            unit: "N m s/rad",
            est: dy.friction_nm_s_per_rad,
            configured: Some(config.motor.friction_nm_s_per_rad),
        },
        Param { key: "coulomb_friction_nm", unit: "N m", est: dy.coulomb_friction_nm, configured: None },
    ]
}

impl Report {
    pub fn new(config: &Config, opts: &Options, results: &[Result<Identified, IdentifyError>]) -> Report {
        let mut rows = Vec::new();
        for (d, r) in
            config.drives.iter().filter(|d| results.iter().any(|r| node_of(r) == Some(d.node_id))).zip(results)
        {
            let outcome = match r {
                Ok(i) => {
                    let extra = json!({
                        "residuals": {
                            "pitch_mm_rms": i.statics.pitch_residual_mm,
                            "load_a_rms": i.statics.load_residual_a,
                            "balance_share": i.dynamics.residual / i.dynamics.balance_rms.max(f64::MIN_POSITIVE),
                        },
                        "divider": i.statics.divider,
                        "probe_pitch_mm_per_rev": i.probe_pitch_mm_per_rev,
                        "start_counts": i.start_counts,
                        "start_skin_mm": i.start_skin_mm,
                        "max_excursion_mm": i.max_excursion_mm,
                        "peak_current_a": i.peak_current_a,
                        "samples": i.samples.len(),
                        "lost_samples": i.lost_samples,
                    });
                    Ok((params(config, i), extra))
                }
                Err(e) => Err(e.to_string()),
            };
            rows.push(Row { node: d.node_id.get(), name: d.name.clone(), outcome });
        }
        Report { rows, window_mm: opts.window_mm, max_current_a: opts.max_current_a }
    }

    /// A list with one object per drive.
    pub fn json(&self) -> serde_json::Value {
        serde_json::Value::Array(
            self.rows
                .iter()
                .map(|r| {
                    let mut o = serde_json::Map::new();
                    o.insert("node".into(), json!(r.node));
                    o.insert("name".into(), json!(r.name));
                    match &r.outcome {
                        Ok((ps, extra)) => {
                            let mut configured = serde_json::Map::new();
                            for p in ps {
                                let mut e = json!({"value": p.est.value, "ci95": p.est.ci95});
                                if p.est.held_at_zero {
                                    e["held_at_zero"] = json!(true);
                                }
                                o.insert(p.key.into(), e);
                                configured.insert(p.key.into(), json!(p.configured));
                            }
                            o.insert("configured".into(), serde_json::Value::Object(configured));
                            if let serde_json::Value::Object(m) = extra {
                                o.extend(m.clone());
                            }
                        }
                        Err(e) => {
                            o.insert("error".into(), json!(e));
                        }
                    }
                    serde_json::Value::Object(o)
                })
                .collect(),
        )
    }

    /// The mean of each written parameter over the identified drives, with the drives'
    /// own values (for the comment).
    fn means(&self) -> Vec<Mean> {
        let keys = ["travel_mm_per_rev", "skin_stiffness_n_per_mm", "inertia_kg_m2", "friction_nm_s_per_rad"];
        keys.iter()
            .map(|&k| {
                let per: Vec<(u8, Estimate)> = self
                    .rows
                    .iter()
                    .filter_map(|r| r.outcome.as_ref().ok().map(|(ps, _)| (r.node, ps)))
                    .filter_map(|(n, ps)| ps.iter().find(|p| p.key == k).map(|p| (n, p.est)))
                    .collect();
                let mean = per.iter().map(|(_, e)| e.value).sum::<f64>() / per.len().max(1) as f64;
                (k, mean, per)
            })
            .collect()
    }
}

/// A parameter's key, its mean over the drives, and each drive's estimate.
type Mean = (&'static str, f64, Vec<(u8, Estimate)>);

fn node_of(r: &Result<Identified, IdentifyError>) -> Option<crate::canopen::NodeId> {
    match r {
        Ok(i) => Some(i.node),
        Err(e) => e.node(),
    }
}

fn sig(x: f64) -> String {
    if x != 0.0 && (x.abs() < 1e-3 || x.abs() >= 1e4) { format!("{x:.4e}") } else { format!("{x:.4}") }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "identification, one drive at a time, within +-{} mm of skin (LVDT) and {} A:",
            self.window_mm, self.max_current_a
        )?;
        for r in &self.rows {
            match &r.outcome {
                Err(e) => writeln!(f, "node {} ({}): not identified: {e}", r.node, r.name)?,
                Ok((ps, extra)) => {
                    writeln!(f, "node {} ({}):", r.node, r.name)?;
                    for p in ps {
                        let mut conf =
                            p.configured.map_or("the model has none".to_string(), |c| format!("configured {}", sig(c)));
                        if p.est.held_at_zero {
                            conf += "; fitted below 0, held at 0";
                        }
                        writeln!(
                            f,
                            "  {:<24} {:>11} {:<10} 95 % {} .. {}   ({conf})",
                            p.key,
                            sig(p.est.value),
                            p.unit,
                            sig(p.est.ci95[0]),
                            sig(p.est.ci95[1])
                        )?;
                    }
                    let res = &extra["residuals"];
                    writeln!(
                        f,
                        "  residuals: LVDT against encoder {:.4} mm, load current {:.4} A, the fast moves' torque balance {:.1} % of its RMS; skin at most {:.3} mm from its start, current at most {:.3} A; {} samples, {} lost",
                        res["pitch_mm_rms"].as_f64().unwrap_or(f64::NAN),
                        res["load_a_rms"].as_f64().unwrap_or(f64::NAN),
                        100.0 * res["balance_share"].as_f64().unwrap_or(f64::NAN),
                        extra["max_excursion_mm"].as_f64().unwrap_or(f64::NAN),
                        extra["peak_current_a"].as_f64().unwrap_or(f64::NAN),
                        extra["samples"],
                        extra["lost_samples"],
                    )?;
                }
            }
        }
        writeln!(
            f,
            "the pitch is corrected by the linkage's divider k_m / (k_m + k_s) with k_m = [sim] mechanism_stiffness_n_per_mm (an ASSUMPTION: the LVDT cannot tell it from the pitch); the torque constant is the motor's datasheet value"
        )
    }
}

/// The recording folder: `node-N.csv` per drive, `identify.json`, `identify.html`.
pub fn record(
    dir: &Path,
    config: &Config,
    report: &Report,
    results: &[Result<Identified, IdentifyError>],
) -> anyhow::Result<()> {
    let write = |name: &str, text: String| {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("--record: writing {}", p.display()))
    };
    write("identify.json", serde_json::to_string_pretty(&report.json())?)?;
    let mut html = String::from(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>morphd identify</title></head><body><h1>morphd identify</h1>\n",
    );
    for i in results.iter().flatten() {
        let mut csv = String::from("t_s,phase,counts,current_a,skin_mm\n");
        for s in &i.samples {
            csv.push_str(&format!(
                "{:.6},{},{},{:.3},{:.5}\n",
                s.t_s,
                s.phase.name(),
                s.counts,
                s.current_a,
                s.skin_mm
            ));
        }
        write(&format!("node-{}.csv", i.node), csv)?;
        html.push_str(&plot(config, i));
    }
    html.push_str("</body></html>\n");
    write("identify.html", html)
}

/// Measured against fitted: the skin (LVDT) against what the encoder gives at the fitted
/// pitch and divider, and the fast moves' torque against the fitted inertia and friction.
fn plot(config: &Config, i: &Identified) -> String {
    // Every 4th sample: the figure stays light (a drive's recording is ~7,000 samples).
    let every = |k: &usize| k.is_multiple_of(4);
    use crate::sim::plot::{Panel, Series, svg};
    let cpr = f64::from(config.mechanism.encoder_counts_per_rev);
    let first = i.samples.first().copied();
    let (c0, y0) = first.map_or((0.0, 0.0), |s| (s.counts, s.skin_mm));
    let mm_per_count = i.statics.travel_mm_per_rev.value * i.statics.divider / cpr;
    let known = crate::ident::Known {
        torque_constant_nm_per_a: config.motor.torque_constant_nm_per_a,
        counts_per_rev: cpr,
        mechanism_stiffness_n_per_mm: config.sim.mechanism_stiffness_n_per_mm,
        skin_stiffness_n_per_mm: i.statics.skin_stiffness_n_per_mm.value,
        slow_counts_s: 1.0,
    };
    let moves = crate::ident::fit::position_fit(&i.samples, &known, &i.statics, &i.dynamics);
    let panels = [
        Panel {
            y_label: "skin [mm]",
            series: vec![
                Series {
                    name: "LVDT",
                    color: "#1f77b4",
                    points: i
                        .samples
                        .iter()
                        .enumerate()
                        .filter(|(k, _)| every(k))
                        .map(|(_, s)| (s.t_s, s.skin_mm))
                        .collect(),
                },
                Series {
                    name: "encoder x fitted pitch",
                    color: "#d62728",
                    points: i
                        .samples
                        .iter()
                        .enumerate()
                        .filter(|(k, _)| every(k))
                        .map(|(_, s)| (s.t_s, y0 + (s.counts - c0) * mm_per_count))
                        .collect(),
                },
            ],
        },
        Panel {
            y_label: "current [A]",
            series: vec![Series {
                name: "current actual",
                color: "#2ca02c",
                points: i
                    .samples
                    .iter()
                    .enumerate()
                    .filter(|(k, _)| every(k))
                    .map(|(_, s)| (s.t_s, s.current_a))
                    .collect(),
            }],
        },
        Panel {
            y_label: "fast moves, from each start [rad]",
            series: vec![
                Series { name: "encoder", color: "#1f77b4", points: moves.iter().map(|p| (p.0, p.1)).collect() },
                Series {
                    name: "the measured current through the fitted model",
                    color: "#d62728",
                    points: moves.iter().map(|p| (p.0, p.2)).collect(),
                },
            ],
        },
    ];
    format!(
        "<h2>node {} ({})</h2>\n{}\n",
        i.node,
        i.name,
        svg(&format!("node {}: measured and fitted", i.node), "time [s]", &panels)
    )
}

/// Writes the configuration with the means; checks it (the gains derived again by the
/// configured methods, in range and passing the gain check). Returns whether it passed.
pub async fn write_config(
    out: &Path,
    source: &str,
    config: &Config,
    od: &Arc<ObjectDictionary>,
    report: &Report,
) -> anyhow::Result<bool> {
    let mut settings = Vec::new();
    for (key, mean, per) in report.means() {
        let full = match key {
            "travel_mm_per_rev" => "mechanism.travel_mm_per_rev",
            "skin_stiffness_n_per_mm" => "sim.skin_stiffness_n_per_mm",
            "inertia_kg_m2" => "motor.inertia_kg_m2",
            _ => "motor.friction_nm_s_per_rad",
        };
        let was = match key {
            "travel_mm_per_rev" => config.mechanism.travel_mm_per_rev,
            "skin_stiffness_n_per_mm" => config.sim.skin_stiffness_n_per_mm,
            "inertia_kg_m2" => config.motor.inertia_kg_m2,
            _ => config.motor.friction_nm_s_per_rad,
        };
        if mean.is_nan() || mean <= 0.0 {
            super::super::diag::warning(&format!(
                "--write-config: {full} kept at {was}: the measured mean {} is not positive (the fit cannot tell it from zero)",
                sig(mean)
            ));
            continue;
        }
        for (n, e) in &per {
            if !e.contains(mean) {
                super::super::diag::warning(&format!(
                    "--write-config: node {n}'s {key} {} (95 % {} .. {}) does not hold the mean {} written: the configuration has one value for every drive",
                    sig(e.value),
                    sig(e.ci95[0]),
                    sig(e.ci95[1]),
                    sig(mean)
                ));
            }
        }
        let each: Vec<String> = per.iter().map(|(n, e)| format!("{n} ({})", sig(e.value))).collect();
        settings.push(Setting {
            key: full,
            value: mean,
            note: format!("morphd identify: the mean over nodes {}; was {}", each.join(", "), sig(was)),
        });
    }
    let text = config_edit::apply(source, &config.source, &settings)?;
    let dir = match config.source.as_str() {
        crate::config::BUILT_IN_NAME => None,
        p => Path::new(p).parent().map(|d| if d.as_os_str().is_empty() { Path::new(".") } else { d }),
    };
    let shown = out.display().to_string();
    let checked = crate::config::parse(&text, &shown, dir)
        .with_context(|| format!("--write-config {shown}: the rewritten configuration"))?;
    std::fs::write(out, &text).with_context(|| format!("--write-config: writing {shown}"))?;
    let si = checked.gains.resolve(&checked.motor);
    let rows = crate::gains::gain_table(&si, &checked.factors, od)?;
    let in_range = rows.iter().all(|r| r.in_range);
    let for_check = (checked.clone(), Arc::clone(od));
    let check = tokio::task::spawn_blocking(move || crate::sim::check::check(&for_check.0, &for_check.1)).await??;
    let passed = in_range && check.pass();
    if passed {
        tracing::info!(
            "--write-config {shown}: written; its gains, derived again, are in range and pass the gain check"
        );
    } else {
        for r in rows.iter().filter(|r| !r.in_range) {
            super::super::diag::error(&format!("--write-config {shown}: {} is out of the drive's range", r.name()));
        }
        for f in check.failures() {
            super::super::diag::error(&format!("--write-config {shown}: the gain check: {f}"));
        }
        super::super::diag::error(&format!(
            "--write-config {shown}: written, but its gains do not pass: do not commission it as it is"
        ));
    }
    Ok(passed)
}
