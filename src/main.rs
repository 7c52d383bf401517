//! The `tagloop` command line: a thin shell over the library. Each subcommand lives in
//! `src/cli/<name>.rs`, parses its arguments, calls the library and prints.

use clap::Parser;

mod cli;

/// Exit status of a command whose standard output was closed under it (`tagloop ... | head`):
/// 128 + SIGPIPE, what a shell reports for a tool the signal ended.
const BROKEN_PIPE_EXIT: u8 = 141;

/// Whether a panic's payload is `println!` finding its reader gone (any other failure to
/// print, e.g. a full disk under a redirect, stays a panic).
fn is_broken_pipe(payload: &(dyn std::any::Any + Send)) -> bool {
    let msg = payload
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| payload.downcast_ref::<&str>().copied());
    msg.is_some_and(|m| m.starts_with("failed printing to stdout") && m.contains("Broken pipe"))
}

fn main() -> std::process::ExitCode {
    // Rust ignores SIGPIPE, so a closed pipe makes `println!` panic; a reader that stops
    // early is not an error of the command: it ends quietly, as other tools do. (SIGPIPE stays
    // ignored: a MAVLink TCP peer that goes away is an error to report, not a signal.)
    let default_hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        if !is_broken_pipe(info.payload()) {
            default_hook(info);
        }
    }));
    let args = cli::Cli::parse();
    match std::panic::catch_unwind(|| cli::run(args)) {
        Ok(Ok(code)) => code,
        Ok(Err(e)) => {
            eprintln!("error: {}", cli::error_message(&e));
            std::process::ExitCode::from(1)
        }
        Err(panic) if is_broken_pipe(panic.as_ref()) => {
            std::process::ExitCode::from(BROKEN_PIPE_EXIT)
        }
        Err(panic) => std::panic::resume_unwind(panic),
    }
}
