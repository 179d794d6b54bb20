//! `psc`: entry point. Parses arguments and dispatches to one function per subcommand.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let cli = psc::cli::Cli::parse();
    match psc::commands::run(cli) {
        Ok(code) => code,
        Err(err) => psc::error::report(&err),
    }
}
