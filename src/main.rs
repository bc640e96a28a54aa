//! The morphd binary: parse arguments, run the subcommand, print any error once.

#![deny(unsafe_code)]

use std::process::ExitCode;

use clap::Parser;

/// The log: MORPHD_LOG, else RUST_LOG, else `info`; text or JSON lines on stderr.
///
/// Written by a thread of its own (`tracing_appender::non_blocking`): a reader that stalls
/// (a full pipe, a paused terminal, a stuck journal) must never stall the daemon's thread
/// and with it the SYNC, the heartbeat and the E-stop. Lines beyond the buffer (128 Ki
/// lines) are dropped rather than waited for. The guard flushes the rest when dropped.
fn init_log(format: morphd::cli::LogFormat) -> tracing_appender::non_blocking::WorkerGuard {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_env("MORPHD_LOG")
        .or_else(|_| EnvFilter::try_from_default_env())
        .unwrap_or_else(|_| EnvFilter::new("info"));
    let (writer, guard) = tracing_appender::non_blocking::NonBlockingBuilder::default()
        .lossy(true)
        .thread_name("morphd-log")
        .finish(std::io::stderr());
    let log = tracing_subscriber::fmt().with_env_filter(filter).with_writer(writer);
    match format {
        morphd::cli::LogFormat::Json => log.json().with_current_span(false).init(),
        morphd::cli::LogFormat::Text => log.with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr())).init(),
    }
    guard
}

/// (Unsafe allowed: two signal dispositions set before any thread starts.)
#[allow(unsafe_code)]
fn main() -> ExitCode {
    let cli = morphd::cli::Cli::parse();
    // A file-size limit (ulimit -f) makes a write fail with EFBIG instead of killing the
    // process: the recorder then stops at a line boundary and supervision goes on.
    // SAFETY: setting a signal's disposition, before any thread starts.
    unsafe { libc::signal(libc::SIGXFSZ, libc::SIG_IGN) };
    let log = init_log(cli.log_format);
    morphd::cli::diag::set_json(cli.log_format == morphd::cli::LogFormat::Json);
    if cli.command.prints_a_stream() {
        // `morphd monitor | head`, `morphd gains | head -3`: a reader that has gone ends
        // the tool quietly, as every Unix filter (Rust ignores SIGPIPE, so println! would
        // panic). Not for the daemons (`run`, `demo`, `sim`): their sockets and the drives
        // must never die of a closed pipe.
        // SAFETY: setting a signal's disposition to its default, before any thread starts.
        unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    }
    let format = cli.log_format;
    let result = morphd::cli::run(cli);
    // Every log line out before the final word.
    drop(log);
    match result {
        Ok(code) => code,
        Err(e) => {
            let code = morphd::cli::exit::code_of(&e);
            // An error that writes its cause into its message does not also give it as
            // its source (`#[error(transparent)]`, a `cause` field): each line of the
            // chain is said once, as it is.
            let lines: Vec<String> = e.chain().map(ToString::to_string).collect();
            let mut out = morphd::cli::diag::format_line(
                morphd::cli::diag::Level::Error,
                &lines[0],
                serde_json::json!({ "causes": &lines[1..], "exit_code": code }),
            );
            if format == morphd::cli::LogFormat::Text {
                for c in &lines[1..] {
                    out.push_str(&format!("  caused by: {c}\n"));
                }
            }
            // A closed stderr has no one to tell.
            let _ = std::io::Write::write_all(&mut std::io::stderr(), out.as_bytes());
            ExitCode::from(code)
        }
    }
}
