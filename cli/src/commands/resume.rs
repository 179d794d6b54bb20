//! `psc resume` (placeholder until its issue lands).

use std::process::ExitCode;

#[derive(Debug, clap::Args)]
pub struct ResumeArgs {}

pub fn run(_args: ResumeArgs) -> anyhow::Result<ExitCode> {
    anyhow::bail!("psc resume is not built yet")
}
