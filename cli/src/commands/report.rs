//! `psc report DIR… [--out DIR]`: paper-style tables and figures (behaviour in `crate::report`).

use std::path::PathBuf;
use std::process::ExitCode;

use crate::error::EXIT_OK;
use crate::report::{self, FigureRenderer, Figures, NoFigures, ReportOptions};

/// Tables (Markdown, LaTeX, JSON, CSV) and figures from evaluated runs.
#[derive(Debug, clap::Args)]
pub struct ReportArgs {
    /// Run directories, or directories containing them (searched recursively).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Where to write (default: <first DIR>/report).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(args: ReportArgs) -> anyhow::Result<ExitCode> {
    let out = args.out.unwrap_or_else(|| args.dirs[0].join("report"));
    let opts = ReportOptions {
        dirs: args.dirs,
        out,
    };
    let rep = report::generate(&opts, figure_renderer().as_ref())?;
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

/// The figure renderer for this process: Python's `report_figures`, unless Python is not in use
/// (the fake backend, or a build without the `python` feature) — then figures are skipped with
/// that reason, and report.md says so.
pub fn figure_renderer() -> Box<dyn FigureRenderer> {
    if std::env::var("PSC_BACKEND").is_ok_and(|b| b == "fake") {
        return Box::new(NoFigures(
            "PSC_BACKEND=fake (no Python pipeline in this process)".into(),
        ));
    }
    if !cfg!(feature = "python") {
        return Box::new(NoFigures(
            "this psc was built without the `python` feature".into(),
        ));
    }
    // TODO(backbone): PythonRuntime::call_api("report_figures", &[data_json, out_dir]).
    Box::new(NoFigures(
        "the Python runtime is not wired into psc report yet".into(),
    ))
}
