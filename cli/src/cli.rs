//! Command-line definitions (clap derive) — what the user typed, nothing resolved yet.
//!
//! The subcommands, their list and their dispatch live in `commands/` (`commands::Command`,
//! `commands::run`); this file is only the top-level parser. The command surface is the README's
//! "Usage": extend, don't rename.

use std::process::ExitCode;

use clap::Parser;

use crate::commands::{self, Command};

/// Predictive Safety Curricula: train, evaluate and compare quadruped locomotion curricula.
#[derive(Debug, Parser)]
#[command(name = "psc", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

/// psc takes UTF-8 only — every argument (paths included) and the current directory, which
/// relative paths are resolved against — or it is bad input (exit 2) before anything runs: it
/// records paths as text (manifests, summaries, logs, a sweep's child command lines, the Python
/// calls), and a path that is not text would be written as another path (U+FFFD in place of its
/// bytes) after the work was done.
pub fn check_utf8(
    args: &[std::ffi::OsString],
    cwd: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    for (i, arg) in args.iter().enumerate().skip(1) {
        if arg.to_str().is_none() {
            return Err(crate::error::bad_input(format!(
                "argument {i} ({}) is not valid UTF-8; psc takes UTF-8 paths and values only (it \
                 records paths as text): rename the file or directory",
                arg.to_string_lossy()
            )));
        }
    }
    if let Some(cwd) = cwd
        && cwd.to_str().is_none()
    {
        return Err(crate::error::bad_input(format!(
            "the current directory ({}) is not valid UTF-8; psc resolves relative paths against it \
             and records paths as text: run it from a directory whose path is UTF-8",
            cwd.display()
        )));
    }
    Ok(())
}

/// Run the subcommand the user asked for.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    commands::run(cli.command)
}
