//! `psc curriculum replay RECORDS.jsonl [--method NAME] [--config FILE [--set k=v]…]
//! [--format json|table] [--top K]`:
//! recompute the curriculum tables offline from logged episode records, to see why the
//! curriculum chose what it chose (docs/curriculum.md).
//!
//! The records (RUN_DIR/episodes.jsonl, or the zstd-compressed episodes.jsonl.zst, one
//! `EpisodeRecord` per line, in iteration order) go
//! through the same [`Curriculum::observe`] the run loop uses, one update per `iteration` value.
//! The per-iteration occupancy and resets are not logged per episode; they are reconstructed from
//! the records ([`occupancy_from_episodes`]: steps and starts attributed to the iteration and
//! context where an episode ended), so staleness and the occupancy part of the support are
//! approximations of the live run's.
//!
//! With `--config` (e.g. RUN_DIR/config.resolved.toml) the grid, events, α, curriculum settings and
//! staleness increment (num_envs × steps_per_env) are the run's, and `--method` defaults to its
//! `curriculum.method`. Without it the context grid is inferred from the largest indices in the
//! records, the event types and payload sizes from their `events`, α is the paper's 0.05, the
//! curriculum settings are the defaults, and the staleness increment is the mean number of episode
//! steps per replayed iteration.

use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use serde::Serialize;

use crate::config::Config;
use crate::curriculum::{
    ContextRow, Curriculum, CurriculumConfig, Method, ReplayCandidate, occupancy_from_episodes,
};
use crate::error::bad_input;
use crate::types::{Dims, EpisodeRecord, EventSpec};

/// The paper's CVaR tail mass (safety_critic.alpha), used when no run config is given.
const DEFAULT_ALPHA: f64 = 0.05;

#[derive(Debug, clap::Subcommand)]
pub enum CurriculumCommand {
    /// Recompute the curriculum tables from logged episode records.
    Replay(ReplayArgs),
}

#[derive(Debug, clap::Args)]
pub struct ReplayArgs {
    /// Episode records, one JSON object per line (RUN_DIR/episodes.jsonl), in iteration order;
    /// a `.zst` file (RUN_DIR/episodes.jsonl.zst) is decompressed.
    pub records: PathBuf,
    /// Curriculum method to recompute the tables for (default with --config: its curriculum.method).
    #[arg(long, value_enum, required_unless_present = "config")]
    pub method: Option<Method>,
    /// Run config (e.g. RUN_DIR/config.resolved.toml): grid, events, α and curriculum settings.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Override a config key (`key=value`, dotted path), as for `psc train`.
    #[arg(long = "set", value_name = "KEY=VALUE", requires = "config")]
    pub overrides: Vec<String>,
    /// Output: JSON (machine-readable) or a readable table.
    #[arg(long, value_enum, default_value_t = Format::Json)]
    pub format: Format,
    /// Replay candidates listed per (context, event).
    #[arg(long, default_value_t = 3)]
    pub top: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Json,
    Table,
}

/// What `replay` prints (as JSON, or as the table).
#[derive(Debug, Serialize)]
struct ReplayReport {
    method: Method,
    /// The last iteration replayed.
    iteration: Option<u64>,
    iterations_replayed: usize,
    episodes: usize,
    contexts: Vec<ContextRow>,
    replay_candidates: Vec<ReplayCandidate>,
}

pub fn run(cmd: CurriculumCommand) -> anyhow::Result<ExitCode> {
    match cmd {
        CurriculumCommand::Replay(args) => replay(&args),
    }
}

/// How the curriculum is set up for a replay.
struct Setup {
    config: CurriculumConfig,
    alpha: f64,
    dims: Dims,
    events: Vec<EventSpec>,
    steps_per_iteration: u64,
}

fn replay(args: &ReplayArgs) -> anyhow::Result<ExitCode> {
    let setup = match &args.config {
        Some(path) => config_setup(path, &args.overrides, args.method)?,
        None => {
            let method =
                args.method.ok_or_else(|| bad_input("give --method NAME or --config FILE"))?;
            infer_setup(&args.records, method)?
        }
    };
    let mut curriculum = Curriculum::new(
        &setup.config,
        setup.alpha,
        setup.dims,
        &setup.events,
        setup.steps_per_iteration,
    )?;
    let (iterations_replayed, episodes) = feed(&mut curriculum, &args.records)?;
    if episodes == 0 {
        return Err(bad_input(format!("{} holds no episode records", args.records.display())));
    }
    let report = ReplayReport {
        method: curriculum.method(),
        iteration: curriculum.last_iteration(),
        iterations_replayed,
        episodes,
        contexts: curriculum.contexts(),
        replay_candidates: curriculum.replay_candidates(args.top),
    };
    let text = match args.format {
        Format::Json => serde_json::to_string_pretty(&report)? + "\n",
        Format::Table => table(&report),
    };
    // `psc curriculum replay … | head` closing the pipe early: exit 141, as every command.
    crate::logging::stdout(&text)?;
    Ok(ExitCode::SUCCESS)
}

/// The records of `path` (`.jsonl`, or `.jsonl.zst` decoded: [`crate::logging::read_jsonl_any`],
/// which says a torn last frame on stderr when `note`) with their 1-based line numbers (blank
/// lines skipped). A last line without its newline that does not parse is the write a live or
/// killed run was making: left out (said on stderr when `note`), as a torn last zstd frame is;
/// anywhere else such a line is bad input.
fn read_records(
    path: &Path,
    note: bool,
) -> anyhow::Result<impl Iterator<Item = anyhow::Result<(usize, EpisodeRecord)>>> {
    let shown = path.display().to_string();
    let mut reader = crate::logging::read_jsonl_any(path, note)?;
    let mut line_no = 0usize;
    let mut done = false;
    Ok(std::iter::from_fn(move || {
        loop {
            if done {
                return None;
            }
            line_no += 1;
            let mut text = String::new();
            match reader.read_line(&mut text) {
                Err(e) => {
                    done = true;
                    return Some(Err(bad_input(format!(
                        "{shown} line {line_no}: cannot read: {e}"
                    ))));
                }
                Ok(0) => return None,
                Ok(_) => {}
            }
            let complete = text.ends_with('\n');
            if text.trim().is_empty() {
                continue;
            }
            return match serde_json::from_str::<EpisodeRecord>(&text) {
                Ok(r) => Some(Ok((line_no, r))),
                Err(_) if !complete => {
                    if note {
                        crate::logging::stderr_line(&format!(
                            "note: {shown} ends in a partial line {line_no} (a live or killed run's \
                         write in progress); reading the {} line(s) before it",
                            line_no - 1
                        ));
                    }
                    None
                }
                Err(e) => {
                    done = true;
                    Some(Err(bad_input(format!(
                        "{shown} line {line_no}: not an episode record: {e}"
                    ))))
                }
            };
        }
    }))
}

/// The run config's grid, events, α and settings (`--method` overrides its method).
fn config_setup(
    path: &Path,
    overrides: &[String],
    method: Option<Method>,
) -> anyhow::Result<Setup> {
    let cfg = Config::load(path, overrides)?;
    let mut config = cfg.curriculum.clone();
    if let Some(m) = method {
        config.method = m;
    }
    Ok(Setup {
        config,
        alpha: cfg.safety_critic.alpha,
        dims: cfg.dims(),
        events: cfg.event_specs(),
        steps_per_iteration: cfg.steps_per_iteration(),
    })
}

/// Without a config, a first pass: the grid, events and staleness increment the records imply.
fn infer_setup(path: &Path, method: Method) -> anyhow::Result<Setup> {
    let (mut t, mut l, mut b) = (0usize, 0usize, 0usize);
    let mut payload_sizes: BTreeMap<String, usize> = BTreeMap::new();
    let mut iterations = 0usize;
    let mut last_iteration = None;
    let mut steps = 0u64;
    for item in read_records(path, false)? {
        let (_, r) = item?;
        t = t.max(r.terrain_type as usize + 1);
        l = l.max(r.level as usize + 1);
        b = b.max(r.bucket as usize + 1);
        for (name, realization) in &r.events {
            // The first record fixes an event's payload size; `observe` rejects the others.
            payload_sizes.entry(name.clone()).or_insert(realization.payload.len());
        }
        if last_iteration != Some(r.iteration) {
            iterations += 1;
            last_iteration = Some(r.iteration);
        }
        steps += u64::from(r.length);
    }
    if iterations == 0 {
        return Err(bad_input(format!("{} holds no episode records", path.display())));
    }
    let config = CurriculumConfig { method, ..CurriculumConfig::default() };
    let events: Vec<EventSpec> = payload_sizes
        .into_iter()
        .map(|(name, payload_size)| EventSpec { name, payload_size })
        .collect();
    let dims = Dims {
        t,
        l,
        b,
        e: events.len(),
        r: config.event_buffer_size,
        p: events.iter().map(|e| e.payload_size).max().unwrap_or(0),
    };
    Ok(Setup {
        config,
        alpha: DEFAULT_ALPHA,
        dims,
        events,
        steps_per_iteration: (steps as f64 / iterations as f64).round().max(1.0) as u64,
    })
}

/// Second pass: one `observe` per iteration. Returns (iterations, episodes) replayed.
fn feed(curriculum: &mut Curriculum, path: &Path) -> anyhow::Result<(usize, usize)> {
    let shown = path.display().to_string();
    let dims = curriculum.dims();
    let mut group: Vec<EpisodeRecord> = Vec::new();
    let (mut iterations, mut episodes) = (0, 0);
    let mut flush =
        |group: &mut Vec<EpisodeRecord>, curriculum: &mut Curriculum| -> anyhow::Result<()> {
            if let Some(first) = group.first() {
                let iteration = first.iteration;
                let (occupancy, resets) = occupancy_from_episodes(&dims, group);
                curriculum.observe(iteration, group, &occupancy, &resets)?;
                iterations += 1;
                episodes += group.len();
                group.clear();
            }
            Ok(())
        };
    for item in read_records(path, true)? {
        let (line_no, record) = item?;
        curriculum
            .check_record(&record)
            .map_err(|e| bad_input(format!("{shown} line {line_no}: {e}")))?;
        if let Some(current) = group.first().map(|r| r.iteration) {
            if record.iteration < current {
                return Err(bad_input(format!(
                    "{shown} line {line_no}: iteration {} after iteration {current}: records must be in iteration order",
                    record.iteration
                )));
            }
            if record.iteration > current {
                flush(&mut group, curriculum)?;
            }
        }
        group.push(record);
    }
    flush(&mut group, curriculum)?;
    Ok((iterations, episodes))
}

fn optional(x: Option<f64>) -> String {
    x.map_or_else(|| "-".to_string(), |v| format!("{v:.4}"))
}

/// The readable form of the report.
fn table(report: &ReplayReport) -> String {
    let mut s = String::new();
    let after = report.iteration.map_or_else(|| "-".to_string(), |i| i.to_string());
    s.push_str(&format!(
        "curriculum {} after iteration {after} ({} iterations, {} episodes replayed)\n\n",
        report.method, report.iterations_replayed, report.episodes
    ));
    s.push_str(&format!(
        "{:>5} {:>5} {:>6} {:>10} {:>11} {:>10} {:>10} {:>9} {:>8}\n",
        "type",
        "level",
        "bucket",
        "admissible",
        "probability",
        "score",
        "staleness",
        "coverage",
        "buffered"
    ));
    for c in &report.contexts {
        s.push_str(&format!(
            "{:>5} {:>5} {:>6} {:>10} {:>11.4} {:>10} {:>10} {:>9.4} {:>8}\n",
            c.terrain_type,
            c.level,
            c.bucket,
            if c.admissible { "yes" } else { "no" },
            c.probability,
            optional(c.score),
            c.staleness,
            c.coverage,
            c.buffered
        ));
    }
    if report.replay_candidates.is_empty() {
        s.push_str("\nno replay candidates\n");
        return s;
    }
    s.push_str(&format!(
        "\nreplay candidates\n{:>5} {:>5} {:>6} {:<12} {:>4} {:>11} {:>10}  payload\n",
        "type", "level", "bucket", "event", "slot", "probability", "score"
    ));
    for c in &report.replay_candidates {
        let payload: Vec<String> = c.payload.iter().map(|x| format!("{x:.3}")).collect();
        s.push_str(&format!(
            "{:>5} {:>5} {:>6} {:<12} {:>4} {:>11.4} {:>10}  [{}]\n",
            c.terrain_type,
            c.level,
            c.bucket,
            c.event,
            c.slot,
            c.probability,
            optional(c.score),
            payload.join(", ")
        ));
    }
    s
}
