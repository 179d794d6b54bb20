//! `psc`: entry point. Parses arguments and dispatches to one function per subcommand.

use std::process::ExitCode;

use clap::Parser;

fn main() -> ExitCode {
    let args: Vec<std::ffi::OsString> = std::env::args_os().collect();
    let checked = psc::cli::check_utf8(&args, std::env::current_dir().ok().as_deref());
    let result = checked.and_then(|()| psc::cli::run(psc::cli::Cli::parse_from(args)));
    match result {
        Ok(code) => code,
        Err(err) => {
            let code = psc::error::exit_code_for(&err);
            // A reader that closed stdout left on purpose: no message (error.rs).
            if code != psc::error::EXIT_STDOUT_CLOSED {
                psc::logging::stderr_line(&psc::error::message(&err));
            }
            ExitCode::from(code)
        }
    }
}
