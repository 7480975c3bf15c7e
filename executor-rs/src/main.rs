//! `executor-rs`: see [`executor_rs::cli`] for the subcommands and exit codes.

use clap::Parser;

fn main() -> std::process::ExitCode {
    executor_rs::cli::main_with(executor_rs::cli::Cli::parse())
}
