//! `morphd bench`: figures a user waits for or relies on, each ending in one JSON line.
//! `sdo` (round trips to one drive), `commission` (against its bus-time bound),
//! `cycle` (the control cycle at a SYNC rate).

pub mod bound;
mod commission;
mod cycle;
mod sdo;

use std::process::ExitCode;

#[derive(Debug, clap::Subcommand)]
pub enum BenchWhat {
    /// Sequential expedited SDO reads of 0x1000:00; prints round trips per second.
    Sdo(sdo::SdoArgs),
    /// Commissions simulated drives on the in-process bus with its bit-rate model and a
    /// modelled drive reaction time, against the bus-time lower bound.
    Commission(commission::CommissionArgs),
    /// The supervisor's control cycle with simulated drives: SYNC regularity, feedback
    /// to setpoint latency, lost TPDOs, late RPDOs, CPU and memory.
    Cycle(cycle::CycleArgs),
}

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub what: BenchWhat,
}

pub fn run(args: &BenchArgs) -> anyhow::Result<ExitCode> {
    match &args.what {
        BenchWhat::Sdo(a) => sdo::run(a),
        BenchWhat::Commission(a) => commission::run(a),
        BenchWhat::Cycle(a) => cycle::run(a),
    }
}
