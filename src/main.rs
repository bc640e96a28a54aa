//! The morphd binary: parse arguments, run the subcommand, print any error once.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_env("MORPHD_LOG").unwrap_or_else(|_| "info".into()))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = morphd::cli::Cli::parse();
    if cli.command.prints_a_stream() {
        // `morphd monitor | head`, `morphd gains | head -3`: a reader that has gone ends
        // the tool quietly, as every Unix filter (Rust ignores SIGPIPE, so println! would
        // panic). Not for the daemons (`run`, `demo`, `sim`): their sockets and the drives
        // must never die of a closed pipe.
        // SAFETY: setting a signal's disposition to its default, before any thread starts.
        unsafe { libc::signal(libc::SIGPIPE, libc::SIG_DFL) };
    }
    match morphd::cli::run(cli) {
        Ok(code) => code,
        Err(e) => {
            // Our error messages usually carry their cause's text already: print a cause
            // only when it adds something.
            let mut shown = e.to_string();
            eprintln!("error: {shown}");
            for cause in e.chain().skip(1) {
                let text = cause.to_string();
                if !shown.contains(&text) {
                    eprintln!("  caused by: {text}");
                    shown.push_str(&text);
                }
            }
            ExitCode::FAILURE
        }
    }
}
