//! The `imsl` command line: parses arguments and dispatches to the commands.

use clap::Parser;
use imsl_services::cli::{Cli, Command};
use std::process::ExitCode;

fn main() -> ExitCode {
    let cli = Cli::parse();
    // A supervisor stops on SIGINT/SIGTERM with its outputs from its first instant on.
    if matches!(cli.command, Command::Launch(_))
        || matches!(&cli.command, Command::Run(a) if a.mode == imsl_services::run::mode::Mode::Processes)
    {
        imsl_transport::install_signal_handlers();
    }
    // What dead runs left (a killed supervisor's shared memory) goes before anything starts;
    // `imsl clean` does it itself and reports it, a service leaves it to its supervisor.
    if !matches!(cli.command, Command::Clean | Command::Node(_)) {
        imsl_transport::quiet_iceoryx2_logs();
        imsl_services::supervise::clean::sweep();
    }
    match imsl_services::cli::commands::dispatch(cli.command) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("imsl: error: {}", imsl_services::error_line(&e));
            ExitCode::from(2)
        }
    }
}
