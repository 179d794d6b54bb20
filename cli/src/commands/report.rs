//! `psc report DIR… [--out DIR]`: paper-style tables and figures (behaviour in `crate::report`).

use std::path::PathBuf;
use std::process::ExitCode;

use crate::backend::python_api::figure_renderer;
use crate::error::EXIT_OK;
use crate::report::{self, Figures, ReportOptions};

/// Tables (Markdown, LaTeX, JSON, CSV) and figures from evaluated runs.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Run directories, or directories containing them (searched recursively).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Where to write (default: <first DIR>/report).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Python virtualenv holding jax_pipeline, for the figures (default: $VIRTUAL_ENV, else ./.venv).
    #[arg(long, value_name = "DIR")]
    pub venv: Option<PathBuf>,
}

/// The report writes `summary.json`, `report.md`, … into `out`: refuse a directory whose files are
/// not a report's (a run dir, or a run's `eval/` with its evaluation `summary.json`), so that
/// `psc report --out RUN/eval` cannot replace an evaluation.
fn refuse_foreign_out(out: &std::path::Path) -> anyhow::Result<()> {
    use crate::error::bad_input;
    if out.join("manifest.json").is_file() || out.join("config.resolved.toml").is_file() {
        return Err(bad_input(format!(
            "--out {}: this is a run directory; write the report somewhere else (default: DIR/report)",
            out.display()
        )));
    }
    let summary = out.join("summary.json");
    if let Ok(text) = crate::files::read_to_string(&summary) {
        let is_report = serde_json::from_str::<serde_json::Value>(&text)
            .is_ok_and(|v| v.get("tables").is_some() && v.get("labels").is_some());
        if !is_report {
            return Err(bad_input(format!(
                "--out {}: its summary.json is not a report's (an evaluation summary?) and would be \
                 replaced; write the report somewhere else",
                out.display()
            )));
        }
    }
    Ok(())
}

pub fn run(args: ReportArgs) -> anyhow::Result<ExitCode> {
    let out = args.out.unwrap_or_else(|| args.dirs[0].join("report"));
    refuse_foreign_out(&out)?;
    let opts = ReportOptions { dirs: args.dirs, out };
    let rep = report::generate(&opts, figure_renderer(args.venv.clone()).as_ref())?;
    let printer = crate::sweep::progress::Printer::new();
    for w in &rep.warnings {
        printer.status(&format!("warning: {w}"));
    }
    if let Figures::Written(p) = &rep.figures {
        printer.status(&format!("{} figures", p.len()));
    }
    printer.result(&rep.report_md.display().to_string());
    Ok(ExitCode::from(EXIT_OK))
}
