//! One module per subcommand; [`run`] dispatches to them.

use std::process::ExitCode;

use crate::cli::{Cli, Command};

pub mod config;
pub mod curriculum;
pub mod distill;
pub mod eval;
pub mod export;
pub mod info;
pub mod model;
pub mod play;
pub mod report;
pub mod resume;
pub mod source;
pub mod sweep;
pub mod terrain;
pub mod train;

/// Run the subcommand the user asked for.
pub fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Train(args) => train::run(args),
        Command::Resume(args) => resume::run(args),
        Command::Distill(args) => distill::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::Report(args) => report::run(args),
        Command::Curriculum(cmd) => curriculum::run(cmd),
        Command::Info(args) => info::run(args),
        Command::Model(args) => model::run(args),
        Command::Export(args) => export::run(args),
        Command::Play(args) => play::run(args),
        Command::Terrain(args) => terrain::run(args),
        Command::Config(args) => config::run(args),
    }
}
