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

/// Run the subcommand the user asked for.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    commands::run(cli.command)
}
