//! `psc report`: paper-style tables and figures from evaluated runs.
//!
//! - [`runs`]: discovering run directories and reading their eval summaries.
//! - [`build`]: the three tables (success per condition, safety-priority ablation, critic
//!   diagnostics) with MISSING runs, mixed-checkpoint and assignment checks.
//! - [`breakdown`]: ours beside the paper's Table 1, paired PSC − Baseline differences, success
//!   per level / sub-terrain kind / command, and the episodes that ended off the tiles.
//! - [`stats`]: mean ± sample s.d., paired differences, t-intervals, total variation.
//! - [`table`]: the table model and its Markdown / LaTeX renderings.
//! - [`figures`]: the figure data handed to the Python `report_figures`.
//!
//! Output (in `--out`, default `<first dir>/report`): `report.md` (everything, readable),
//! `tables.tex` (the tables as LaTeX booktabs), `summary.json` (runs, tables, warnings),
//! `runs.csv` (one row per run × condition, for other tools), `figures_data.json` and the figures.
//! Figures need Python; without it the tables are still written and report.md says why the
//! figures are absent.

pub mod breakdown;
pub mod build;
pub mod figures;
pub mod runs;
pub mod stats;
pub mod table;

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::error::bad_input;
use build::{Cohort, display_name};
use runs::DIAGNOSTICS;
use table::Table;

/// What `psc report` reads and where it writes.
#[derive(Debug, Clone)]
pub struct ReportOptions {
    pub dirs: Vec<PathBuf>,
    pub out: PathBuf,
}

/// What became of the figures.
#[derive(Debug, Clone, PartialEq)]
pub enum Figures {
    Written(Vec<PathBuf>),
    Skipped(String),
}

/// Draws the figures from the figure data (the Python `report_figures`), or says why it cannot.
pub trait FigureRenderer {
    fn render(&self, data_json: &str, out_dir: &Path) -> Figures;
}

/// A renderer that never draws, with the reason it gives.
pub struct NoFigures(pub String);

impl FigureRenderer for NoFigures {
    fn render(&self, _data_json: &str, _out_dir: &Path) -> Figures {
        Figures::Skipped(self.0.clone())
    }
}

/// What a report produced.
#[derive(Debug, Clone)]
pub struct ReportOutput {
    pub report_md: PathBuf,
    pub files: Vec<PathBuf>,
    pub warnings: Vec<String>,
    pub figures: Figures,
}

/// Build the report for the runs under `opts.dirs` into `opts.out`.
pub fn generate(
    opts: &ReportOptions,
    renderer: &dyn FigureRenderer,
) -> anyhow::Result<ReportOutput> {
    // A `report_with` sibling that does not exist yet is reported, not fatal.
    let (present, absent): (Vec<PathBuf>, Vec<PathBuf>) =
        opts.dirs.iter().cloned().partition(|d| d.is_dir());
    if present.is_empty() {
        return Err(bad_input(format!(
            "none of {} exists",
            opts.dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ")
        )));
    }
    let (found, mut warnings) = runs::discover(&present)?;
    if found.is_empty() {
        return Err(bad_input(format!(
            "no runs under {} (a run directory holds manifest.json and config.resolved.toml)",
            present.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ")
        )));
    }
    for d in &absent {
        warnings.push(format!("{} does not exist: its runs are not in this report", d.display()));
    }
    let cohort = Cohort::new(found);
    warnings.extend(cohort.warnings.iter().cloned());

    crate::run_dir::create_out_dir(&opts.out)?;
    let mut tables =
        vec![cohort.success_table(), cohort.ablation_table(), cohort.diagnostics_table()];
    tables.extend(cohort.student_table());
    // The comparison against the paper and where the failures are (docs/report.md, tables 5–10).
    tables.push(cohort.paper_table());
    // Only a cohort that trains both methods has a PSC − Baseline difference to show.
    if ["psc", "baseline"].iter().all(|m| cohort.labels.iter().any(|l| l == m)) {
        tables.push(cohort.paired_table("psc", "baseline"));
    }
    tables.extend(cohort.breakdown_tables());
    tables.push(cohort.off_tiles_table());

    let (fig_data, fig_notes) = figures::figure_data(&cohort);
    let fig_json = serde_json::to_string(&fig_data)?;
    let mut files = Vec::new();
    let data_path = opts.out.join("figures_data.json");
    write(&data_path, &fig_json)?;
    files.push(data_path);
    let figs = renderer.render(&fig_json, &opts.out);
    if let Figures::Skipped(why) = &figs {
        warnings.push(format!("figures skipped: {why}"));
    }
    let tv = figures::allocation_tv(&fig_data, "psc", "lp");

    let clips = copy_clips(&cohort, &opts.out)?;
    files.extend(clips.iter().map(|(_, _, p)| opts.out.join(p)));
    let mut md = markdown(opts, &cohort, &tables, &warnings, &figs, &fig_notes, tv.as_ref());
    md.push_str(&videos_markdown(&clips));
    let report_md = opts.out.join("report.md");
    write(&report_md, &md)?;
    files.push(report_md.clone());

    let tex: String = tables.iter().map(Table::latex).collect::<Vec<_>>().join("\n");
    let tex_path = opts.out.join("tables.tex");
    write(
        &tex_path,
        &format!(
            "% Written by `psc report`. Needs \\usepackage{{booktabs,multirow,graphicx}}.\n{tex}"
        ),
    )?;
    files.push(tex_path);

    let summary = serde_json::json!({
        "dirs": opts.dirs,
        "seeds": cohort.seeds,
        "labels": cohort.labels,
        "runs": cohort.runs.values().collect::<Vec<_>>(),
        "tables": tables,
        "allocation_tv_psc_vs_lp": tv.as_ref().map(|(per_seed, mean)| serde_json::json!({
            "per_seed": per_seed.iter().map(|(s, d)| serde_json::json!({"seed": s, "tv": d})).collect::<Vec<_>>(),
            "seed_mean": mean,
        })),
        "warnings": warnings,
        "figures": match &figs { Figures::Written(p) => serde_json::json!(p), Figures::Skipped(w) => serde_json::json!({"skipped": w}) },
    });
    let summary_path = opts.out.join("summary.json");
    write(&summary_path, &serde_json::to_string_pretty(&summary)?)?;
    files.push(summary_path);

    let csv_path = opts.out.join("runs.csv");
    write(&csv_path, &runs_csv(&cohort))?;
    files.push(csv_path);
    if let Figures::Written(p) = &figs {
        files.extend(p.iter().cloned());
    }
    Ok(ReportOutput { report_md, files, warnings, figures: figs })
}

/// Per method, the clip of its first run (lowest seed) that has one: the newest `RUN_DIR/play/*.mp4`
/// (`psc play RUN_DIR --video RUN_DIR/play/NAME.mp4`), copied to `<out>/videos/<label>_seed<S>.mp4`
/// so the report stays readable when moved. Returns (label, seed, path relative to `out`).
fn copy_clips(cohort: &Cohort, out: &Path) -> anyhow::Result<Vec<(String, u64, PathBuf)>> {
    let mut clips = Vec::new();
    for label in &cohort.labels {
        let found =
            cohort.runs.iter().filter(|((l, _), _)| l == label).find_map(|((_, seed), r)| {
                let newest = std::fs::read_dir(r.dir.join("play"))
                    .ok()?
                    .flatten()
                    .filter(|e| e.path().extension().is_some_and(|x| x == "mp4"))
                    .max_by_key(|e| e.metadata().and_then(|m| m.modified()).ok())?;
                Some((*seed, newest.path()))
            });
        if let Some((seed, src)) = found {
            let rel = PathBuf::from("videos").join(format!("{label}_seed{seed}.mp4"));
            std::fs::create_dir_all(out.join("videos"))
                .with_context(|| format!("cannot create {}", out.join("videos").display()))?;
            crate::files::copy(&src, out.join(&rel))
                .with_context(|| format!("cannot copy {}", src.display()))?;
            clips.push((label.clone(), seed, rel));
        }
    }
    Ok(clips)
}

fn videos_markdown(clips: &[(String, u64, PathBuf)]) -> String {
    let mut s = String::from("\n## Videos\n\n");
    if clips.is_empty() {
        s.push_str(
            "No run has a clip. `psc play RUN_DIR --video RUN_DIR/play/NAME.mp4` records one; the \
             report links the newest clip of each method's first run.\n",
        );
    }
    for (label, seed, rel) in clips {
        s.push_str(&format!(
            "- {} (seed {seed}): [{}]({})\n",
            display_name(label),
            rel.display(),
            rel.display()
        ));
    }
    s
}

fn write(path: &Path, text: &str) -> anyhow::Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("cannot write {}", path.display()))
}

fn markdown(
    opts: &ReportOptions,
    cohort: &Cohort,
    tables: &[Table],
    warnings: &[String],
    figs: &Figures,
    fig_notes: &[String],
    tv: Option<&(Vec<(u64, f64)>, f64)>,
) -> String {
    let mut s = String::from("# PSC report\n\n");
    s.push_str(&format!(
        "Written by `psc report` ({}) from {}.\n\n{} runs: {} × seeds {}.\n\n",
        crate::sweep::exec::utc_now(),
        opts.dirs.iter().map(|d| format!("`{}`", d.display())).collect::<Vec<_>>().join(", "),
        cohort.runs.len(),
        cohort.labels.iter().map(|l| display_name(l)).collect::<Vec<_>>().join(", "),
        cohort.seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(", ")
    ));
    if !warnings.is_empty() {
        s.push_str("## Warnings\n\n");
        for w in warnings {
            s.push_str(&format!("- {w}\n"));
        }
        s.push('\n');
    }
    s.push_str("## Tables\n\n");
    for t in tables {
        s.push_str(&t.markdown());
        s.push('\n');
    }
    s.push_str("## Late-training allocation\n\n");
    match tv {
        Some((per_seed, mean)) => s.push_str(&format!(
            "Total-variation distance between the seed-mean late-training allocations A_{{ℓ,t}} of PSC and LP: {mean:.3}; per seed: {}.\n\n",
            per_seed.iter().map(|(seed, d)| format!("{d:.3} (seed {seed})")).collect::<Vec<_>>().join(", ")
        )),
        None => s.push_str("Not computed: needs late-training allocations (allocation.jsonl) of both PSC and LP runs.\n\n"),
    }
    s.push_str("## Figures\n\n");
    match figs {
        Figures::Written(paths) => {
            for p in paths {
                let name = p.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                s.push_str(&format!("- [{name}]({name})\n"));
            }
        }
        Figures::Skipped(why) => s.push_str(&format!(
            "Figures were skipped: {why}. The data they would show is in `figures_data.json`; run `psc report` again where the Python pipeline is installed to draw them.\n"
        )),
    }
    for n in fig_notes {
        s.push_str(&format!("- note: {n}\n"));
    }
    s.push_str(
        "\n## Runs\n\nEvery run the report found, with the checkpoint its evaluation used.\n\n",
    );
    s.push_str(
        "| Method | Seed | Iterations | Evaluated checkpoint | Evaluation | Run dir |\n|---|---|---|---|---|---|\n",
    );
    for ((label, seed), r) in &cohort.runs {
        let its = match (r.iteration, r.configured_iterations) {
            (Some(i), Some(c)) => format!("{i}/{c}"),
            (Some(i), None) => i.to_string(),
            _ => "?".into(),
        };
        let ck = r.eval.as_ref().map_or_else(|| "—".into(), |e| e.checkpoint_id.clone());
        let ev = match (&r.eval, &r.eval_problem) {
            (Some(_), _) => "ok".to_string(),
            (None, Some(p)) => format!("MISSING: {p}"),
            (None, None) => "MISSING".into(),
        };
        s.push_str(&format!(
            "| {} | {seed} | {its} | {ck} | {ev} | `{}` |\n",
            display_name(label),
            r.dir.display()
        ));
    }
    s
}

/// One row per run × condition; diagnostics as columns (empty when absent or undefined).
fn runs_csv(cohort: &Cohort) -> String {
    let mut s = String::from(
        "label,method,seed,run_dir,checkpoint_id,condition,success_pct,episodes,assignment_sha256",
    );
    for &(k, _, _) in DIAGNOSTICS.iter() {
        s.push(',');
        s.push_str(k);
    }
    s.push('\n');
    let q = |x: &str| {
        if x.contains([',', '"', '\n']) {
            format!("\"{}\"", x.replace('"', "\"\""))
        } else {
            x.to_string()
        }
    };
    for ((label, seed), r) in &cohort.runs {
        let ck = r.eval.as_ref().map(|e| e.checkpoint_id.clone()).unwrap_or_default();
        for key in &cohort.conditions {
            let cond = key.name.as_str();
            let c = r.eval.as_ref().and_then(|e| e.condition(cond));
            let mut row = vec![
                q(label),
                q(&r.method),
                seed.to_string(),
                q(&r.dir.display().to_string()),
                q(&ck),
                cond.to_string(),
                c.and_then(|c| c.success_pct).map(|x| x.to_string()).unwrap_or_default(),
                c.map(|c| c.episodes.to_string()).unwrap_or_default(),
                c.map(|c| c.assignment_sha256.clone()).unwrap_or_default(),
            ];
            for &(k, _, _) in DIAGNOSTICS.iter() {
                let m = c.and_then(|c| c.diagnostics.as_ref()).and_then(|d| d.metric(k));
                row.push(m.and_then(|m| m.value).map(|v| v.to_string()).unwrap_or_default());
            }
            s.push_str(&row.join(","));
            s.push('\n');
        }
    }
    s
}
