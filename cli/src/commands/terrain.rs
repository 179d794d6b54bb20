//! `psc terrain` (placeholder until its issue lands).

use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct TerrainArgs {}

pub fn run(_args: TerrainArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("psc terrain is not built yet")
}
