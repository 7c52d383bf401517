//! Subcommands. Each lives in its own file and only parses arguments, calls the library and
//! prints; `--json` prints one JSON object per result line.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(name = "tagloop", version, about = "Vision-in-the-loop quadrotor perception pipeline (Beard 2008)")]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Closed-loop vision simulation (default scenario: circle).
    Sim(NotYet),
    /// Render one camera frame from a pose.
    Render(NotYet),
    /// Detect tags in image files.
    Detect(NotYet),
    /// Record an image sequence (EuRoC layout).
    Record(NotYet),
    /// Evaluate estimation on a recorded sequence.
    Eval(NotYet),
    /// Benchmarks: dynamics, render, detect, latency.
    Bench(NotYet),
}

/// Placeholder arguments for a subcommand that a later issue fills in.
#[derive(clap::Args, Debug)]
pub struct NotYet {
    #[arg(trailing_var_arg = true, allow_hyphen_values = true, hide = true)]
    pub rest: Vec<String>,
    #[arg(long)]
    pub json: bool,
}

pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let name = match cli.command {
        Command::Sim(_) => "sim",
        Command::Render(_) => "render",
        Command::Detect(_) => "detect",
        Command::Record(_) => "record",
        Command::Eval(_) => "eval",
        Command::Bench(_) => "bench",
    };
    eprintln!("tagloop {name}: not built yet");
    Ok(ExitCode::from(2))
}
