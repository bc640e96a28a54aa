//! `morphd gains`: the gain table and the gain check (a simulation of the drive's own
//! sampled loops), as text or JSON; exit 5 when a gain does not fit or the check fails.

use std::process::ExitCode;

use anyhow::Context;

use super::ConfigArg;
use crate::gains::{Factors, GainRow, gain_table, table::describe_out_of_range};

#[derive(Debug, clap::Args)]
pub struct GainsArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    /// Print one JSON object with a `gains` array instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: &GainsArgs) -> anyhow::Result<ExitCode> {
    let config = args.config.load()?;
    let od = match &config.eds {
        Some(path) => crate::od::eds::load(path)?,
        None => crate::od::epos2(),
    };
    let si = config.gains.resolve(&config.motor);
    let rows = gain_table(&si, &config.factors, &od).with_context(|| format!("gains of {}", config.source))?;
    let all_fit = rows.iter().all(|r| r.in_range);
    let tables = factor_tables(&si, &od)?;
    let od = std::sync::Arc::new(od);
    let check =
        crate::sim::check::check(&config, &od).with_context(|| format!("the gain check of {}", config.source))?;
    let true_plant = config.sim.plant.differences(&config);
    if args.json {
        let doc = serde_json::json!({
            "config": config.source,
            "true_plant_differs": true_plant,
            "all_in_range": all_fit,
            "gains": rows,
            "factor_tables": tables.iter().map(|(name, rows)| serde_json::json!({ "table": name, "gains": rows })).collect::<Vec<_>>(),
            "check_passed": check.pass(),
            "check": check,
        });
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        print!("{}", render_table(&rows));
        print!("{}", render_table_comparison(&tables));
        for r in rows.iter().filter(|r| r.factor != r.drive_factor) {
            println!(
                "warning: {} ({}) is converted with {:e} per unit, but an EPOS2 applies {:e}: {} units act as {} {}, not {} {}",
                r.name(),
                r.object,
                r.factor,
                r.drive_factor,
                r.epos,
                fmt_short(r.si_applied),
                r.si_unit,
                fmt_short(r.si),
                r.si_unit
            );
        }
        print!("{}", render_check(&check));
        if !true_plant.is_empty() {
            println!(
                "the simulated drives' true plant ([sim.plant]) is not this model: {}; the check runs the model, as it would on a real rig",
                true_plant.join(", ")
            );
        }
        println!("config: {}", config.source);
    }
    if all_fit && check.pass() {
        return Ok(ExitCode::SUCCESS);
    }
    for r in rows.iter().filter(|r| !r.in_range) {
        super::diag::error(&describe_out_of_range(r));
    }
    for f in check.failures() {
        super::diag::error(&format!("the gain check: {f}"));
    }
    super::diag::error(
        "nothing would be written to a drive: a gain is never clamped, and a gain set the drive's simulated loops refuse is not commissioned (morphd commission --accept-unchecked-gains overrides the check).",
    );
    Ok(super::exit::exit(super::exit::GAINS_REFUSED))
}

/// The check's verdicts, a loop a line, then the sensitivity lines.
pub fn render_check(c: &crate::sim::check::GainCheck) -> String {
    let mut out = format!(
        "gain check: the drive's own sampled loops simulated with these EPOS units (strategy {}):\n",
        c.strategy.name()
    );
    for v in &c.loops {
        let settle =
            v.settling_ms.map_or_else(|| "does not settle".to_string(), |ms| format!("settles (2 %) in {ms:.1} ms"));
        let margin = v.gain_margin.map_or_else(|| "-".to_string(), |m| format!("x{m}"));
        let fe = match (v.peak_following_error_counts, v.following_error_limit_counts) {
            (Some(fe), Some(limit)) => format!(", peak following error {fe:.0} counts (0x6065 = {limit})"),
            _ => String::new(),
        };
        let verdict = if v.pass() { "ok".to_string() } else { format!("FAILS: {}", v.failures.join("; ")) };
        out += &format!(
            "  {:<9} {}, overshoot {:.1} %, {settle}{fe}, gain margin {margin}: {verdict}\n",
            v.loop_.to_string(),
            if v.stable { "stable" } else { "UNSTABLE" },
            v.overshoot_pct
        );
        out += &format!("            ({})\n", v.test);
    }
    if c.strategy == crate::config::Strategy::DrivePosition {
        out += "  speed     not used by this strategy (the speed regulator 0x60F9 runs in the velocity modes only)\n";
    }
    if let Some(m) = &c.margins {
        out += &render_margins(m);
    }
    if let Some(r) = &c.responses {
        out += &render_responses(r);
    }
    out += "sensitivity (assumptions the paper does not give, halved and doubled; a failing line refuses the set):\n";
    for s in &c.sensitivity {
        let verdict = if s.pass { "passes".to_string() } else { format!("FAILS: {}", s.failures.join("; ")) };
        out += &format!("  {} x{} ({}): {verdict}\n", s.assumption, s.factor, s.value);
    }
    out
}

/// The position loop's time responses, one a line, with what they rest on.
fn render_responses(r: &crate::sim::check::responses::Responses) -> String {
    let mut out = String::from(
        "responses in time (the drive's regulators at the model plant, no profile; the last of each pair without anti-windup, shown, not judged):\n",
    );
    for x in &r.responses {
        let settles = x.settling_ms.map_or("does not settle".to_string(), |ms| format!("settles in {ms:.0} ms"));
        let peak = match x.peak_unit {
            "%" if x.name == "speed: load step" => format!("dip {:.1} %", x.peak),
            "%" => format!("overshoot {:.1} %", x.peak),
            "counts" => format!("peak deviation {:.1} counts", x.peak),
            _ => format!("overshoot {:.4} mm", x.peak),
        };
        let verdict = if x.informative {
            "shown".to_string()
        } else if x.failures.is_empty() {
            "ok".to_string()
        } else {
            format!("FAILS: {}", x.failures.join("; "))
        };
        out += &format!("  {:<39} {peak}, {settles}: {verdict}\n            ({})\n", x.name, x.test);
    }
    for a in &r.rests_on {
        out += &format!("  rests on: {a}\n");
    }
    out
}

/// The position loop's margins, a plant a line, with what they rest on.
fn render_margins(m: &crate::sim::check::margins::MarginCheck) -> String {
    let what = match m.loop_ {
        crate::gains::Loop::Speed => "velocity PI at 1 ms on the count difference",
        _ => "PID at 1 ms",
    };
    let mut out = format!(
        "{} loop margins (the drive's sampled loop: {what}, one sample late, on the current loop and the motor):\n",
        m.loop_
    );
    let opt = |v: Option<f64>, digits: usize| v.map_or_else(|| "-".to_string(), |x| format!("{x:.digits$}"));
    for p in &m.plants {
        let g = &p.margins;
        out += &format!(
            "  {:<36} {}, crossover {} rad/s, phase margin {} deg, gain margin {}, peak sensitivity {:.2}: {}\n",
            p.plant,
            if g.stable { "stable" } else { "UNSTABLE" },
            opt(g.crossover_rad_s, 0),
            opt(g.phase_margin_deg, 1),
            opt(g.gain_margin, 2),
            g.peak_sensitivity,
            if p.pass { "ok" } else { "FAILS" }
        );
    }
    out += &format!(
        "  standstill current ripple (one encoder count through {}): {:.2} A pk-pk\n",
        m.ripple_through, m.standstill_ripple_a
    );
    for a in &m.assumptions {
        out += &format!("  rests on: {a}\n");
    }
    out
}

/// The same SI gains converted with every named factor table.
fn factor_tables(
    si: &crate::gains::SiGains,
    od: &crate::od::ObjectDictionary,
) -> anyhow::Result<Vec<(&'static str, Vec<GainRow>)>> {
    Factors::TABLES.iter().map(|(name, f)| Ok((*name, gain_table(si, f, od)?))).collect()
}

/// Where the named factor tables would write different values: what each gives and what
/// the drive then applies.
pub fn render_table_comparison(tables: &[(&str, Vec<GainRow>)]) -> String {
    let Some((_, first)) = tables.first() else { return String::new() };
    let mut out = String::new();
    for (i, r) in first.iter().enumerate() {
        if tables.iter().all(|(_, rows)| rows[i].epos == r.epos) {
            continue;
        }
        out +=
            &format!("factor tables differ for the {} ({}), {} {}:\n", r.name(), r.object, fmt_short(r.si), r.si_unit);
        for (name, rows) in tables {
            let x = &rows[i];
            let note =
                if *name == "epos2" { "the drive's own (maxon application notes)" } else { "the paper's Eqs 26-28" };
            out += &format!(
                "  {name:<6} {:>9e} per unit -> {:>6} units; an EPOS2 applies {} {} ({:.1} x the design)  [{note}]\n",
                x.factor,
                x.epos,
                fmt_short(x.si_applied),
                x.si_unit,
                if x.si != 0.0 { x.si_applied / x.si } else { 0.0 },
            );
        }
    }
    out
}

fn fmt_short(x: f64) -> String {
    format!("{x:.6}").trim_end_matches('0').trim_end_matches('.').to_string()
}

/// The human table: one line a gain.
pub fn render_table(rows: &[GainRow]) -> String {
    let mut out = format!(
        "{:<9} {:<4} {:>12} {:<9} {:>9} {:>12} {:>7} {:>10}  {:<10} {:<11} {}\n",
        "loop", "term", "SI", "unit", "factor", "EPOS exact", "EPOS", "rounding", "object", "limits", "fits"
    );
    for r in rows {
        let rel = if r.si != 0.0 { format!("{:+.3}%", 100.0 * (r.si_applied - r.si) / r.si) } else { "0".into() };
        out += &format!(
            "{:<9} {:<4} {:>12} {:<9} {:>9} {:>12.3} {:>7} {:>10}  {:<10} {:<11} {}\n",
            r.loop_.to_string(),
            r.term.short(),
            fmt_short(r.si),
            r.si_unit,
            format!("{:e}", r.factor),
            r.epos_exact,
            r.epos,
            rel,
            r.object.to_string(),
            format!("{}..{}", r.low, r.high),
            if r.in_range { "yes" } else { "NO" }
        );
    }
    out
}
