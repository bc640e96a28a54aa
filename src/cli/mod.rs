//! The command line: one file per subcommand. Each returns an exit code or an error
//! for `main` to print once.

/// `println!` for the daemons (`run`, `demo`, `sim`), which keep SIGPIPE ignored: a
/// reader that has gone (`morphd demo | head -1`) loses the rest of their stdout, and
/// the daemon goes on (`println!` would panic).
macro_rules! say {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let _ = writeln!(std::io::stdout(), $($arg)*);
    }};
}
/// `print!` for the daemons, as [`say!`].
macro_rules! say_raw {
    ($($arg:tt)*) => {{
        use std::io::Write as _;
        let mut out = std::io::stdout();
        let _ = write!(out, $($arg)*);
        let _ = out.flush();
    }};
}

pub mod bench;
pub mod bus_arg;
pub mod commission;
pub mod demo;
pub mod diag;
pub mod exit;
pub mod gains;
pub mod identify;
pub mod monitor;
pub mod nmt;
pub mod notify;
pub mod od;
pub mod realtime;
pub mod report;
pub mod run;
pub mod scan;
pub mod sdo;
pub mod signals;
pub mod sim;
pub mod simulate;
pub mod verify;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Debug, Parser)]
#[command(
    name = "morphd",
    version,
    about = "Commission and supervise the four EPOS2 drives of a morphing wing over CANopen"
)]
pub struct Cli {
    /// How log lines (stderr) are written: `text` for people, `json` (one object per
    /// line) for a log collector. The level comes from MORPHD_LOG (or RUST_LOG), e.g.
    /// `MORPHD_LOG=debug` or `MORPHD_LOG=morphd::canopen=trace`; default `info`.
    #[arg(long, global = true, value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    Text,
    Json,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Convert the controller gains to EPOS units and check them against the drive's object dictionary.
    Gains(gains::GainsArgs),
    /// The whole job with no hardware: simulated drives, supervision, API, flight case 19.
    Demo(demo::DemoArgs),
    /// Supervise the drives: enable, SYNC, feedback, modes, setpoints, faults, API.
    Run(run::RunArgs),
    /// Commission the drives: identity, parameters, gains, PDOs; verify; store; DCF.
    Commission(commission::CommissionArgs),
    /// What is on the bus, read-only: every node that answers or sends a heartbeat, its
    /// identity, NMT state and error history, marked against the configuration.
    Scan(scan::ScanArgs),
    /// Compare the drives with the commissioning plan, writing nothing: each difference
    /// with the drive's and the planned value (gains in SI too); exit 3 if any.
    Verify(verify::VerifyArgs),
    /// Measure each drive's actuator (pitch, skin stiffness, inertia, friction) with small
    /// moves, one drive at a time; optionally write a configuration with what was measured.
    Identify(identify::IdentifyArgs),
    /// Read or write one object of one drive over SDO.
    Sdo(sdo::SdoArgs),
    /// Send an NMT command to one node or to all.
    Nmt(nmt::NmtArgs),
    /// Print decoded bus traffic, live or from a candump log.
    Monitor(monitor::MonitorArgs),
    /// Vet EDS/DCF files with morphd's own reader: `od check FILE...`, `od show FILE INDEX[:SUB]`.
    Od(od::OdArgs),
    /// Measure the communication layer.
    Bench(bench::BenchArgs),
    /// Run simulated EPOS2 drives on a SocketCAN interface until interrupted.
    Sim(sim::SimArgs),
    /// Run the actuator model offline; write the response as CSV and SVG.
    Simulate(simulate::SimulateArgs),
    /// Turn a recording (`run --record DIR`) into a self-contained HTML report: per drive
    /// setpoint, position and LVDT against time, faults, the final error per setpoint.
    Report(report::ReportArgs),
}

impl Command {
    /// A one-shot tool whose output goes to a terminal or a pipe (not a daemon).
    pub fn prints_a_stream(&self) -> bool {
        !matches!(self, Command::Run(_) | Command::Demo(_) | Command::Sim(_))
    }
}

/// Options every subcommand that reads a configuration shares.
#[derive(Debug, clap::Args)]
pub struct ConfigArg {
    /// Configuration file (default: the built-in configs/wing.toml).
    #[arg(long, short = 'c', value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Who closes the position loop, over the configuration's `[control]` strategy:
    /// drive_position (profile position mode on the drive) or host_cascade (velocity mode
    /// on the drive, the paper's position P loop closed by morphd at every SYNC).
    #[arg(long, value_name = "STRATEGY", value_parser = parse_strategy)]
    pub strategy: Option<crate::config::Strategy>,
}

fn parse_strategy(s: &str) -> Result<crate::config::Strategy, String> {
    crate::config::Strategy::parse(s)
        .ok_or_else(|| format!("unknown strategy {s:?}: accepted drive_position, host_cascade"))
}

impl ConfigArg {
    /// The configuration file (or the built-in one), with the command line's overrides.
    pub fn load(&self) -> anyhow::Result<crate::config::Config> {
        let mut config = crate::config::load_or_builtin(self.config.as_deref())?;
        if let Some(s) = self.strategy {
            config.control.strategy = s;
        }
        Ok(config)
    }
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Gains(args) => gains::run(&args),
        Command::Demo(args) => demo::run(&args),
        Command::Run(args) => run::run(&args),
        Command::Commission(args) => commission::run(&args),
        Command::Scan(args) => scan::run(&args),
        Command::Verify(args) => verify::run(&args),
        Command::Identify(args) => identify::run(&args),
        Command::Sdo(args) => sdo::run(&args),
        Command::Nmt(args) => nmt::run(&args),
        Command::Monitor(args) => monitor::run(&args),
        Command::Od(args) => od::run(&args),
        Command::Bench(args) => bench::run(&args),
        Command::Sim(args) => sim::run(&args),
        Command::Simulate(args) => simulate::run(&args),
        Command::Report(args) => report::run(&args),
    }
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    /// clap's own consistency check of every subcommand (duplicate options, bad
    /// defaults), which a release build does not run; and help text on every option.
    #[test]
    fn the_command_line_is_consistent_and_every_option_has_help() {
        let cmd = super::Cli::command();
        cmd.clone().debug_assert();
        let mut missing = Vec::new();
        fn walk(c: &clap::Command, path: &str, missing: &mut Vec<String>) {
            for a in c.get_arguments() {
                if a.get_help().is_none() && !matches!(a.get_id().as_str(), "help" | "version") {
                    missing.push(format!("{path} --{}", a.get_id()));
                }
            }
            for s in c.get_subcommands() {
                walk(s, &format!("{path} {}", s.get_name()), missing);
            }
        }
        walk(&cmd, "morphd", &mut missing);
        assert!(missing.is_empty(), "options without help text: {missing:?}");
    }
}
