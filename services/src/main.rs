//! The `imsl` command line: parses arguments and dispatches to the commands.

use clap::Parser;
use imsl_services::cli::Cli;
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = Cli::parse();
    match imsl_services::cli::commands::dispatch(cli.command) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("imsl: error: {}", imsl_services::error_line(&e));
            ExitCode::from(2)
        }
    }
}
