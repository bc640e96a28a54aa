//! `morphd simulate step|ramp`: one actuator offline, written as CSV and SVG (the
//! paper's Fig. 10 and Fig. 11): on the simulated EPOS2 as the daemon would commission
//! and drive it (`--model epos2`, the default) or on the paper's cascade (`--model paper`).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use super::ConfigArg;
use super::bus_arg::load_od;
use crate::sim::offline::{self, CSV_HEADER, GainSource, Scenario};
use crate::sim::plot::{Panel, Series, svg};

#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum Kind {
    /// A position step (Fig. 10).
    Step,
    /// Repeated ramps between -3 and +3 mm (Fig. 11).
    Ramp,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Model {
    /// The simulated EPOS2: its own sampled regulation (position PID + feedforward on the
    /// current in profile position mode), with the gains and profile the daemon writes.
    Epos2,
    /// The paper's continuous cascade (Fig. 7: position P -> speed PI -> current PI) with
    /// its K_Pp = 2 1/s: the reference for Figs. 10-11, not what a drive runs.
    Paper,
}

#[derive(Debug, clap::Args)]
pub struct SimulateArgs {
    /// What to simulate.
    pub kind: Kind,
    /// Which model runs.
    #[arg(long, value_enum, default_value_t = Model::Epos2)]
    pub model: Model,
    #[command(flatten)]
    pub config: ConfigArg,
    /// The time series, one row per sample.
    #[arg(long, value_name = "FILE")]
    pub csv: PathBuf,
    /// The plot.
    #[arg(long, value_name = "FILE")]
    pub svg: PathBuf,
    /// Length of the run in seconds (default: 10 for a step, 40 for the ramps).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// Step height in mm (within the actuation limits -3..+3).
    #[arg(long, default_value_t = 2.0, allow_negative_numbers = true)]
    pub step_mm: f64,
    /// The host stops sending setpoints at this time (s) for --stall-ms (a loaded or
    /// paused host); only with --model epos2.
    #[arg(long, value_name = "S")]
    pub stall_at: Option<f64>,
    /// How long the host stall lasts, ms.
    #[arg(long, value_name = "MS", default_value_t = 20.0)]
    pub stall_ms: f64,
    /// With --model paper: use the configured SI gains unrounded, even ones no drive
    /// would accept (the paper's Simulink model); default: the EPOS values a drive applies.
    #[arg(long)]
    pub si_gains: bool,
}

pub fn run(args: &SimulateArgs) -> anyhow::Result<ExitCode> {
    let config = args.config.load()?;
    let od = load_od(&config)?;
    if !(-3.0..=3.0).contains(&args.step_mm) || args.step_mm == 0.0 {
        anyhow::bail!(
            "--step-mm {} is not accepted: a non-zero step within the actuation limits -3..+3 mm",
            args.step_mm
        );
    }
    let (scenario, default_s) = match args.kind {
        Kind::Step => (Scenario::Step { height_mm: args.step_mm, at_s: 0.5 }, 10.0),
        Kind::Ramp => (Scenario::Ramp, 40.0),
    };
    let seconds = args.seconds.unwrap_or(default_s);
    if !(seconds > 0.0 && seconds <= 3600.0) {
        anyhow::bail!("--seconds {seconds} is not accepted: 0 < seconds <= 3600");
    }
    let mut faults = Vec::new();
    let samples = match args.model {
        Model::Paper => {
            let source = if args.si_gains { GainSource::Si } else { GainSource::Drive };
            let gains = offline::paper_gains(&config, &od, source)?;
            offline::run_paper(&config, gains, scenario, seconds, 0.005)
        }
        Model::Epos2 => {
            if args.si_gains {
                anyhow::bail!(
                    "--si-gains is only for --model paper: a drive applies whole EPOS units, which is what --model epos2 simulates"
                );
            }
            let first = config.drives.first().context("the configuration has no drive")?;
            let plan = crate::daemon::plan::plan(&config, &od, first)
                .with_context(|| format!("the commissioning plan of {} (what the drive would get)", first.name))?;
            let params: Vec<_> = plan.params.iter().map(|p| (p.object, p.value.clone())).collect();
            let stall = args.stall_at.map(|at| (at, args.stall_ms / 1000.0));
            let plant = crate::sim::plant::Plant::true_of(&config);
            let run = offline::run_epos2_on(plant, &config, od.clone(), &params, scenario, seconds, 0.005, stall);
            faults = run.faults;
            run.samples
        }
    };
    let mut csv = String::with_capacity(samples.len() * 64);
    csv.push_str(CSV_HEADER);
    csv.push('\n');
    for s in &samples {
        csv.push_str(&s.csv());
        csv.push('\n');
    }
    std::fs::write(&args.csv, csv).with_context(|| format!("writing {}", args.csv.display()))?;
    let pts = |f: fn(&offline::SimSample) -> f64| samples.iter().map(|s| (s.t_s, f(s))).collect::<Vec<_>>();
    let panels = [
        Panel {
            y_label: "linear position [mm]",
            series: vec![
                Series { name: "desired (reference)", color: "#d62728", points: pts(|s| s.reference_mm) },
                Series { name: "profile demand (drive)", color: "#ff7f0e", points: pts(|s| s.demand_mm) },
                Series { name: "obtained (actuator)", color: "#1f77b4", points: pts(|s| s.position_mm) },
                Series { name: "skin (LVDT)", color: "#2ca02c", points: pts(|s| s.skin_mm) },
            ],
        },
        Panel {
            y_label: "motor speed [rpm]",
            series: vec![
                Series {
                    name: match args.model {
                        Model::Paper => "reference (position controller output)",
                        Model::Epos2 => "profile velocity demand",
                    },
                    color: "#d62728",
                    points: pts(|s| s.speed_reference_rpm),
                },
                Series { name: "obtained", color: "#1f77b4", points: pts(|s| s.speed_rpm) },
            ],
        },
    ];
    let model = match args.model {
        Model::Epos2 => "simulated EPOS2, profile position mode",
        Model::Paper => "the paper's cascade",
    };
    let title = match args.kind {
        Kind::Step => format!("Position step of {} mm (cf. paper Fig. 10), {model}, {}", args.step_mm, config.source),
        Kind::Ramp => format!("Ramps between -3 and +3 mm (cf. paper Fig. 11), {model}, {}", config.source),
    };
    std::fs::write(&args.svg, svg(&title, "time [s]", &panels))
        .with_context(|| format!("writing {}", args.svg.display()))?;
    for (t, code) in &faults {
        println!(
            "the drive faulted at t = {t:.3} s: EMCY 0x{code:04X} ({}); it stays in fault, as a real EPOS2 would",
            crate::canopen::emcy::describe_epos2(*code)
        );
    }
    let last = samples.last().expect("at least one sample");
    println!(
        "{} samples over {seconds} s written to {} and {}; final position {:.4} mm for a reference of {:.4} mm",
        samples.len(),
        args.csv.display(),
        args.svg.display(),
        last.position_mm,
        last.reference_mm
    );
    Ok(ExitCode::SUCCESS)
}
