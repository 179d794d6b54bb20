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
    if let Ok(text) = std::fs::read_to_string(&summary) {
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

/// The figure renderer for this process: Python's `report_figures`, unless Python is not in use
/// (the fake backend, or a build without the `python` feature) — then figures are skipped with
/// that reason, and report.md says so.
pub fn figure_renderer(venv: Option<PathBuf>) -> Box<dyn FigureRenderer> {
    if std::env::var(crate::backend::BACKEND_ENV).is_ok_and(|b| b == "fake") {
        return Box::new(NoFigures("PSC_BACKEND=fake (no Python pipeline in this process)".into()));
    }
    python_figures(venv)
}

#[cfg(feature = "python")]
fn python_figures(venv: Option<PathBuf>) -> Box<dyn FigureRenderer> {
    Box::new(PythonFigures { venv })
}

#[cfg(not(feature = "python"))]
fn python_figures(_venv: Option<PathBuf>) -> Box<dyn FigureRenderer> {
    Box::new(NoFigures("this psc was built without the `python` feature".into()))
}

/// `jax_pipeline.api.report_figures(data_json, out_dir)` in the embedded interpreter, on CPU
/// (figures need no accelerator, and must not take GPU memory from runs still training).
#[cfg(feature = "python")]
struct PythonFigures {
    venv: Option<PathBuf>,
}

#[cfg(feature = "python")]
impl FigureRenderer for PythonFigures {
    fn render(&self, data_json: &str, out_dir: &std::path::Path) -> Figures {
        use crate::backend::python::{PythonRuntime, RuntimeSettings};
        let cpu = "[runtime]\nplatform = \"cpu\"\npreallocate = false\ncompilation_cache = false\n";
        let started = crate::config::Config::from_toml_str(cpu)
            .and_then(|cfg| RuntimeSettings::new(&cfg, self.venv.as_deref()))
            .and_then(|settings| PythonRuntime::start(&settings));
        let rt = match started {
            Ok(rt) => rt,
            Err(e) => return Figures::Skipped(format!("Python is not available ({e:#})")),
        };
        let out = out_dir.to_string_lossy().into_owned();
        match rt.call_api("report_figures", &[data_json, &out]) {
            Ok(json) => match serde_json::from_str::<Vec<PathBuf>>(&json) {
                Ok(paths) if !paths.is_empty() => Figures::Written(paths),
                Ok(_) => Figures::Skipped("report_figures drew nothing (see figures.txt)".into()),
                Err(e) => Figures::Skipped(format!(
                    "report_figures returned {json:?}, not a list of paths: {e}"
                )),
            },
            Err(e) => Figures::Skipped(format!("report_figures failed: {e:#}")),
        }
    }
}
