//! `psc curriculum …` (placeholder until its issue lands).

use std::process::ExitCode;

#[derive(Debug, clap::Subcommand)]
pub enum CurriculumCommand {
    /// Recompute the curriculum tables from logged episode records.
    Replay {},
}

pub fn run(_cmd: CurriculumCommand) -> anyhow::Result<ExitCode> {
    anyhow::bail!("psc curriculum is not built yet")
}
