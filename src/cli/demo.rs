//! `morphd demo`: the whole job with no hardware. The configured drives (the wing's
//! four) simulated on the in-process bus, commissioning, supervision with the API, and
//! flight case 19.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use super::ConfigArg;
use super::bus_arg::{BusArg, daemon_runtime, load_od};
use super::commission::sdo_config;
use super::run::{ListenArgs, serve, summary};
use crate::daemon::status::Mode;
use crate::daemon::supervisor::{self, Request, StartOptions};

#[derive(Debug, clap::Args)]
pub struct DemoArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub api: ListenArgs,
    /// Stop by itself after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
    /// The flight case to push once the drives are up.
    #[arg(long, default_value_t = 19)]
    pub case: u32,
    /// Record all bus traffic (candump log) and feedback/setpoints (CSV) into this folder.
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
}

pub fn run(args: &DemoArgs) -> anyhow::Result<ExitCode> {
    let config = Arc::new(args.config.load()?);
    let od = load_od(&config)?;
    let token = crate::api::token(&config).map_err(|e| anyhow::anyhow!(e))?;
    crate::api::check_listen(&args.api.listen, &token).map_err(|e| anyhow::anyhow!(e))?;
    if let Some(s) = args.seconds
        && !(s > 0.0 && s <= 86_400.0)
    {
        anyhow::bail!("--seconds {s} is not accepted: 0 < seconds <= 86400");
    }
    // The flight case must be in the table before any drive is touched.
    let table = crate::daemon::flight_cases::FlightCaseTable::for_config(&config)?;
    if table.get(args.case).is_none() {
        let ids: Vec<String> = table.cases.iter().map(|c| c.id.to_string()).collect();
        anyhow::bail!("--case {}: no such flight case in {} (it has {})", args.case, table.source, ids.join(", "));
    }
    daemon_runtime(config.supervision.realtime)?.block_on(async {
        let signals = super::signals::Stop::install()?;
        let listener = args.api.bind(&token).await?;
        let bus = BusArg { bus: Some(super::bus_arg::MEMORY_BUS.into()) };
        let opened = bus.open(&config, &od)?;
        super::realtime::apply(config.supervision.realtime)?;
        say!("morphd demo: {} simulated EPOS2 drives on an in-process bus (no CAN hardware needed)", config.drives.len());
        let (h, _driver) = crate::bus::spawn_precise(opened.port, sdo_config(&config));
        let sup = supervisor::start(h, Arc::clone(&config), od, StartOptions { commission: true, record: args.record.clone(), stop: None, wait_for_reset: false, accept_unverified: false }).await?;
        say!("commissioned and enabled; pushing flight case {}", args.case);
        sup.request(Request::Mode(Mode::FlightCase)).await?;
        sup.request(Request::FlightCase(args.case)).await?;
        let a = listener.local_addr()?;
        let j = "-H 'content-type: application/json'";
        let example: Vec<&str> = config.drives.iter().map(|_| "0.5").collect();
        let example = example.join(", ");
        say!("try:\n  curl http://{a}/api/status\n  curl http://{a}/api/flight-cases\n  curl -X POST http://{a}/api/flight-case -d '{{\"id\": 20}}' {j}\n  curl -X POST http://{a}/api/mode -d '{{\"mode\": \"manual\"}}' {j}\n  curl -X POST http://{a}/api/setpoint -d '{{\"dy_mm\": [{example}]}}' {j}\n  curl -X POST http://{a}/api/estop {j} ; curl -X POST http://{a}/api/reset {j}");
        let seconds = args.seconds;
        let status = sup.clone();
        let stop = async move {
            match seconds {
                Some(s) => {
                    tokio::select! {
                        _ = tokio::time::sleep(Duration::from_secs_f64(s)) => {}
                        _ = signals.stopped() => {}
                    }
                }
                None => signals.stopped().await,
            }
            say_raw!("{}", summary(&status.status()));
        };
        serve(sup, listener, &args.api, token, stop).await?;
        Ok(ExitCode::SUCCESS)
    })
}
