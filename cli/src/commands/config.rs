//! `psc config FILE [--set key=value]… [--json]`: print the resolved config (the file, its
//! overrides and every default) — exactly what `psc train` would write as `config.resolved.toml`
//! (or, with `--json`, hand to Python). `psc config --explain [KEY]`: the config schema (every
//! key's type, default, valid range or set, unit and meaning;
//! jax_pipeline/jax_pipeline/config_schema.toml).

use std::path::PathBuf;
use std::process::ExitCode;

use crate::config::{Config, schema};
use crate::error::bad_input;

#[derive(Debug, clap::Args)]
pub struct ConfigArgs {
    /// Run config (TOML); not needed with --explain.
    #[arg(value_name = "FILE", required_unless_present = "explain")]
    pub config: Option<PathBuf>,
    /// Override a config key (dotted path).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Print JSON (what Python's jax_pipeline.config.from_json parses) instead of TOML.
    #[arg(long)]
    pub json: bool,
    /// Explain the schema: every key, one key (`ppo.clip`) or a section's keys (`env.terrain`).
    #[arg(long, value_name = "KEY", num_args = 0..=1, default_missing_value = "")]
    pub explain: Option<String>,
}

pub fn run(args: ConfigArgs) -> anyhow::Result<ExitCode> {
    if let Some(key) = &args.explain {
        let text = schema::explain(key).ok_or_else(|| {
            bad_input(format!(
                "--explain {key}: no such config key or section (`psc config --explain` lists them)"
            ))
        })?;
        crate::logging::stdout_line(&text)?;
        return Ok(ExitCode::SUCCESS);
    }
    let Some(path) = &args.config else {
        return Err(bad_input("psc config: FILE is required (or --explain [KEY])"));
    };
    let cfg = Config::load(path, &args.set)?;
    if args.json {
        crate::logging::stdout_line(&cfg.to_json()?)?;
    } else {
        crate::logging::stdout(&cfg.to_toml_string()?)?;
    }
    Ok(ExitCode::SUCCESS)
}
