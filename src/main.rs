//! The `tagloop` command line: a thin shell over the library. Each subcommand lives in
//! `src/cli/<name>.rs`, parses its arguments, calls the library and prints.

use clap::Parser;

mod cli;

fn main() -> std::process::ExitCode {
    let args = cli::Cli::parse();
    match cli::run(args) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", cli::error_message(&e));
            std::process::ExitCode::from(1)
        }
    }
}
