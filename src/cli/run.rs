//! `morphd run`: supervision with the control API; also the serving part of `demo`.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use super::ConfigArg;
use super::bus_arg::{MasterBusArg, daemon_runtime, load_od};
use super::commission::sdo_config;
use super::signals::Stop;
use crate::api::{self, ApiState};
use crate::daemon::status::Status;
use crate::daemon::supervisor::{self, StartOptions, SupervisorHandle};

/// Where and how the control API listens (`run` and `demo`).
#[derive(Debug, Clone, clap::Args)]
pub struct ListenArgs {
    /// Address of the control API, IP:PORT or localhost:PORT (loopback unless a token
    /// is configured; `[::1]:8080` for IPv6).
    #[arg(long, default_value = "127.0.0.1:8080", value_parser = parse_listen)]
    pub listen: SocketAddr,
    /// A host name the API answers to besides IP addresses and localhost (as the
    /// browser's address bar has it, without the port); repeatable. Any other Host is
    /// refused, against DNS rebinding.
    #[arg(long = "allow-host", value_name = "NAME")]
    pub allow_host: Vec<String>,
    /// Connections open at once, of every kind; one more closes the oldest anonymous one
    /// (then the oldest that is not an event stream), never the new one (an E-stop).
    #[arg(long, default_value_t = api::server::DEFAULT_MAX_CONNECTIONS as u32, value_parser = clap::value_parser!(u32).range(4..=16384))]
    pub max_connections: u32,
    /// Connections open at once that no request with the guards (and the token) has
    /// passed yet: idle, half-open or without the token; one more closes the oldest of
    /// them, never the operator's page.
    #[arg(long, default_value_t = api::server::DEFAULT_MAX_ANONYMOUS as u32, value_parser = clap::value_parser!(u32).range(2..=16384))]
    pub max_anonymous: u32,
    /// `/api/events` streams (operator pages) at once; one more is refused (503), the
    /// open ones go on.
    #[arg(long, default_value_t = api::server::DEFAULT_MAX_STREAMS as u32, value_parser = clap::value_parser!(u32).range(1..=16384))]
    pub max_streams: u32,
    /// Milliseconds a client has to send a request's header before it is closed.
    #[arg(long, default_value_t = 10_000, value_parser = clap::value_parser!(u64).range(100..=600_000))]
    pub header_timeout_ms: u64,
}

/// `--listen`: an IP address and port, or `localhost:PORT` (the loopback address, IPv4).
pub fn parse_listen(s: &str) -> Result<SocketAddr, String> {
    if let Some(port) = s.strip_prefix("localhost:") {
        let port: u16 = port.parse().map_err(|_| format!("{s:?}: the port {port:?} is not 0..=65535"))?;
        return Ok(SocketAddr::from(([127, 0, 0, 1], port)));
    }
    s.parse().map_err(|_| {
        format!(
            "{s:?} is not accepted: an IP address and port (127.0.0.1:8080, 0.0.0.0:8080, [::1]:8080) or localhost:PORT"
        )
    })
}

impl ListenArgs {
    /// Checks the address against the token and binds it: before any drive is touched,
    /// so a port in use is an error with nothing commissioned.
    pub async fn bind(&self, token: &Option<String>) -> anyhow::Result<tokio::net::TcpListener> {
        api::check_listen(&self.listen, token).map_err(|e| anyhow::anyhow!(e))?;
        for name in &self.allow_host {
            if name.is_empty() || name.contains([':', '/', ' ']) {
                anyhow::bail!(
                    "--allow-host {name:?} is not accepted: a host name without port or scheme (wing-rig.lab)"
                );
            }
        }
        let listener = tokio::net::TcpListener::bind(self.listen).await.map_err(|e| {
            let hint = match e.kind() {
                std::io::ErrorKind::AddrInUse => {
                    "the port is taken: another morphd, or another service (ss -ltnp shows which)"
                }
                std::io::ErrorKind::PermissionDenied if self.listen.port() < 1024 => {
                    "a port below 1024 needs CAP_NET_BIND_SERVICE (AmbientCapabilities= in the unit): use 8080"
                }
                std::io::ErrorKind::AddrNotAvailable => "no interface of this host has that address",
                _ => "--listen takes IP:PORT, e.g. 127.0.0.1:8080",
            };
            anyhow::anyhow!("listening on {}: {e}; {hint}", self.listen)
        })?;
        let addr = listener.local_addr()?;
        tracing::info!(%addr, "bound {addr} for the control API: it serves once the drives are up");
        Ok(listener)
    }

    fn limits(&self) -> api::server::Limits {
        api::server::Limits {
            max_connections: self.max_connections as usize,
            max_anonymous: self.max_anonymous as usize,
            max_streams: self.max_streams as usize,
            header_read_timeout: std::time::Duration::from_millis(self.header_timeout_ms),
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub config: ConfigArg,
    #[command(flatten)]
    pub bus: MasterBusArg,
    #[command(flatten)]
    pub api: ListenArgs,
    /// Record all bus traffic (candump log) and feedback/setpoints (CSV) into this folder.
    #[arg(long, value_name = "DIR")]
    pub record: Option<PathBuf>,
    /// Do not commission first (the drives were commissioned and stored before): verify
    /// them against the plan instead (reads only). A drive that differs, or cannot be
    /// read, is not enabled: the run starts in E-stop naming its objects, and the reset
    /// commissions it.
    #[arg(long)]
    pub no_commission: bool,
    /// With --no-commission: enable drives that differ from the plan all the same (the
    /// expert's override; each difference is logged at WARN and in the events).
    #[arg(long, requires = "no_commission")]
    pub accept_unverified: bool,
    /// Commission, but do not enable the drives: start in E-stop and wait for POST
    /// /api/reset (for a service manager: a restart never restarts into motion).
    #[arg(long)]
    pub wait_for_reset: bool,
}

/// Serves the API on `listener` until `stop` resolves, then shuts the supervisor down.
pub async fn serve(
    sup: SupervisorHandle,
    listener: tokio::net::TcpListener,
    api_args: &ListenArgs,
    token: Option<String>,
    stop: impl std::future::Future<Output = ()> + Send + 'static,
) -> anyhow::Result<()> {
    let addr = listener.local_addr()?;
    if let Some(dir) = &sup.recording_dir {
        say!("recording into {}", dir.display());
    }
    say!("control API on http://{addr}/api/status");
    say!("operator page on http://{addr}/");
    let state = ApiState { sup: sup.clone(), token, hosts: api::guard::HostPolicy::new(&api_args.allow_host) };
    // Serving from here on: the service manager may say the service is up.
    super::notify::notify("READY=1");
    let watchdog = tokio::spawn(super::notify::watchdog(sup.clone()));
    api::server::serve(listener, api::router(state), api_args.limits(), stop).await;
    super::notify::notify("STOPPING=1");
    watchdog.abort();
    let report = sup.shutdown().await;
    if let Some(c) = report.counts {
        say!("{}", recording_summary(&c));
    }
    match report.stopped {
        Ok(()) => {
            say!("stopped: quick stop and disable sent to every drive");
            Ok(())
        }
        Err(e) => anyhow::bail!("shutdown: {e}"),
    }
}

/// The recording's closing line: never "complete" when frames were lost on the way.
pub fn recording_summary(c: &crate::daemon::recorder::Counts) -> String {
    let kernel_drops = c.kernel_drops;
    let mut line = format!(
        "recording closed: {} of {} frames written, {} feedback rows, {} setpoint rows, {} events",
        c.frames_written, c.frames_received, c.feedback_rows, c.setpoint_rows, c.event_rows
    );
    if c.failed {
        line += "; STOPPED early: a write failed (disk full?), the files end at the last whole line (see the log)";
    } else if kernel_drops > 0 {
        line += &format!(
            "; INCOMPLETE: the kernel dropped {kernel_drops} received frame(s) before morphd read them (SO_RXQ_OVFL)"
        );
    } else if c.frames_written < c.frames_received {
        line += "; INCOMPLETE: not every frame received was written";
    } else {
        line += "; complete (no frame dropped by the kernel or the recorder)";
    }
    line
}

/// A short table of the drives for the terminal.
pub fn summary(s: &Status) -> String {
    let mut out =
        format!("mode {}{}\n", s.mode, s.flight_case.map(|c| format!(", flight case {c}")).unwrap_or_default());
    out += &format!(
        "{:<5} {:<6} {:<20} {:>10} {:>10} {:>10} {:>9}  fault\n",
        "node", "name", "state", "setpoint", "position", "LVDT", "trim"
    );
    let mm = |v: Option<f64>| v.map(|x| format!("{x:.3}")).unwrap_or_else(|| "-".into());
    for d in &s.drives {
        out += &format!(
            "{:<5} {:<6} {:<20} {:>10} {:>10} {:>10} {:>9.3}  {}\n",
            d.node.to_string(),
            d.name,
            d.state.map(|x| x.to_string()).unwrap_or_else(|| "-".into()),
            mm(d.setpoint_mm),
            mm(d.position_mm),
            mm(d.lvdt_mm),
            d.trim_mm,
            d.fault.clone().unwrap_or_default()
        );
    }
    out
}

pub fn run(args: &RunArgs) -> anyhow::Result<ExitCode> {
    let config = Arc::new(args.config.load()?);
    let od = load_od(&config)?;
    let token = api::token(&config).map_err(|e| anyhow::anyhow!(e))?;
    api::check_listen(&args.api.listen, &token).map_err(|e| anyhow::anyhow!(e))?;
    daemon_runtime(config.supervision.realtime)?.block_on(async {
        // SIGINT, SIGTERM, SIGHUP: caught from here on, whatever the runtime is doing.
        let signals = Stop::install()?;
        let listener = args.api.bind(&token).await?;
        let opened = args.bus.open(&config, &od, "run")?;
        super::realtime::apply(config.supervision.realtime)?;
        let (h, _driver) = crate::bus::spawn_precise(opened.port, sdo_config(&config));
        // A signal during the start-up commissioning: the transfer under way ends,
        // nothing more is written, the report is printed, exit 4 (as `morphd commission`).
        let opts = StartOptions {
            commission: !args.no_commission,
            record: args.record.clone(),
            stop: Some(Arc::clone(&signals.flag)),
            wait_for_reset: args.wait_for_reset,
            accept_unverified: args.accept_unverified,
        };
        // The exit code follows the cause (cli::exit::code_of): interrupted 4, a gain
        // refusal 5, a drive that failed 3.
        let sup = supervisor::start(h, Arc::clone(&config), od, opts).await?;
        // From here on, `serve` answers the signals (quick stop, disable, exit 0); one
        // that came while the drives were being enabled is answered at once.
        say_raw!("{}", summary(&sup.status()));
        serve(sup, listener, &args.api, token, signals.stopped()).await?;
        Ok(ExitCode::SUCCESS)
    })
}

#[cfg(test)]
mod tests {
    use super::recording_summary;
    use crate::daemon::recorder::Counts;

    #[test]
    fn the_recording_summary_never_says_complete_when_frames_were_lost() {
        let c = Counts {
            frames_received: 100,
            frames_written: 100,
            feedback_rows: 40,
            setpoint_rows: 2,
            event_rows: 5,
            kernel_drops: 0,
            failed: false,
        };
        assert!(recording_summary(&c).ends_with("complete (no frame dropped by the kernel or the recorder)"));
        let dropped = recording_summary(&Counts { kernel_drops: 3, ..c });
        assert!(dropped.contains("INCOMPLETE: the kernel dropped 3 received frame(s)"), "{dropped}");
        assert!(!dropped.contains("; complete"));
        let stopped = recording_summary(&Counts { frames_written: 60, failed: true, ..c });
        assert!(stopped.contains("STOPPED early") && !stopped.contains("; complete"), "{stopped}");
        let short = recording_summary(&Counts { frames_written: 99, ..c });
        assert!(short.contains("INCOMPLETE: not every frame received was written"), "{short}");
    }
}
