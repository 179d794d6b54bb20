//! `psc config FILE [--set key=value]… [--json]`: print the resolved config (the file, its
//! overrides and every default) — exactly what `psc train` would write as `config.resolved.toml`
//! (or, with `--json`, hand to Python).

use std::path::PathBuf;
use std::process::ExitCode;

use crate::config::Config;

#[derive(Debug, clap::Args)]
pub struct ConfigArgs {
    /// Run config (TOML).
    #[arg(value_name = "FILE")]
    pub config: PathBuf,
    /// Override a config key (dotted path).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Print JSON (what Python's jax_pipeline.config.from_json parses) instead of TOML.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: ConfigArgs) -> anyhow::Result<ExitCode> {
    let cfg = Config::load(&args.config, &args.set)?;
    if args.json {
        println!("{}", cfg.to_json()?);
    } else {
        print!("{}", cfg.to_toml_string()?);
    }
    Ok(ExitCode::SUCCESS)
}
