//! The `tagloop` command line: a thin shell over the library (see `tagloop::cli`).

use clap::Parser;

fn main() -> std::process::ExitCode {
    let cli = tagloop_cli::Cli::parse();
    match tagloop_cli::run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::from(1)
        }
    }
}

#[path = "cli/mod.rs"]
mod tagloop_cli;
