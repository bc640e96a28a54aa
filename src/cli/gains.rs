//! `morphd gains`: the gain table, as text or JSON; exit 2 when a gain does not fit.

use std::process::ExitCode;

use anyhow::Context;

use super::ConfigArg;
use crate::gains::{GainRow, gain_table, table::describe_out_of_range};

#[derive(Debug, clap::Args)]
pub struct GainsArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    /// Print one JSON object with a `gains` array instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// Exit status when some gain does not fit its object.
pub const EXIT_OUT_OF_RANGE: u8 = 2;

pub fn run(args: &GainsArgs) -> anyhow::Result<ExitCode> {
    let config = crate::config::load_or_builtin(args.config.config.as_deref())?;
    let od = match &config.eds {
        Some(path) => crate::od::eds::load(path)?,
        None => crate::od::epos2(),
    };
    let si = config.gains.resolve(&config.motor);
    let rows = gain_table(&si, &config.factors, &od).with_context(|| format!("gains of {}", config.source))?;
    let all_fit = rows.iter().all(|r| r.in_range);
    if args.json {
        let doc = serde_json::json!({ "config": config.source, "all_in_range": all_fit, "gains": rows });
        println!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        print!("{}", render_table(&rows));
        println!("config: {}", config.source);
    }
    if all_fit {
        return Ok(ExitCode::SUCCESS);
    }
    for r in rows.iter().filter(|r| !r.in_range) {
        eprintln!("error: {}", describe_out_of_range(r));
    }
    eprintln!(
        "error: nothing would be written to a drive: a gain is never clamped. Change the gains or the factors in the configuration."
    );
    Ok(ExitCode::from(EXIT_OUT_OF_RANGE))
}

/// The human table: one line a gain.
pub fn render_table(rows: &[GainRow]) -> String {
    let mut out = format!(
        "{:<9} {:<4} {:>12} {:<8} {:>9} {:>12} {:>7} {:>10}  {:<10} {:<11} {}\n",
        "loop", "term", "SI", "unit", "factor", "EPOS exact", "EPOS", "rounding", "object", "limits", "fits"
    );
    for r in rows {
        let rel = if r.si != 0.0 { format!("{:+.3}%", 100.0 * (r.si_applied - r.si) / r.si) } else { "0".into() };
        out += &format!(
            "{:<9} {:<4} {:>12} {:<8} {:>9} {:>12.3} {:>7} {:>10}  {:<10} {:<11} {}\n",
            r.loop_.to_string(),
            r.term.to_string(),
            format!("{:.6}", r.si).trim_end_matches('0').trim_end_matches('.').to_string(),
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
