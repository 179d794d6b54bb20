//! One module per subcommand, the list of them ([`Command`]) and the dispatch ([`run`]). A
//! command uses the libraries of the crate, never another command. Each subcommand's argument
//! struct lives next to its behaviour in `<name>.rs`; a new command is that file, its `mod` line,
//! its variant and its line in [`run`] here, and its line in the README's "Usage".

pub mod bench_rust_side;
pub mod config;
pub mod curriculum;
pub mod distill;
pub mod eval;
pub mod export;
pub mod info;
pub mod model;
pub mod play;
pub mod report;
pub mod resume;
pub mod sweep;
pub mod terrain;
pub mod train;

use std::process::ExitCode;

use clap::Subcommand;

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Train one run from a config file.
    Train(train::TrainArgs),
    /// Continue a run from its last complete checkpoint.
    Resume(resume::ResumeArgs),
    /// Distill a student (robot observations, recurrent policy) from a trained teacher with DAgger.
    Distill(distill::DistillArgs),
    /// Evaluate a run on the six-condition grid (clean/noise × occupancy v ∈ {1,2,3}).
    Eval(eval::EvalArgs),
    /// Train, evaluate and report a cohort of runs from a sweep spec.
    Sweep(sweep::SweepArgs),
    /// Paper-style tables and figures from evaluated runs.
    Report(report::ReportArgs),
    /// Inspect the curriculum offline.
    #[command(subcommand)]
    Curriculum(curriculum::CurriculumCommand),
    /// What a run directory holds and how far it got.
    Info(info::InfoArgs),
    /// Write a shipped model: a run dir with one parameters-only checkpoint (a few MB), its config
    /// and evaluation — evaluable by `psc eval`, not resumable.
    Model(model::ModelArgs),
    /// Export a checkpoint's policy for a robot: ONNX (verified against JAX), safetensors weights
    /// and the observation/action interface as JSON.
    Export(export::ExportArgs),
    /// Roll a policy out deterministically in one terrain cell: trajectory (.npz) and MP4 video.
    Play(play::PlayArgs),
    /// Render the terrain of a config as a PNG heatmap.
    Terrain(terrain::TerrainArgs),
    /// Print the resolved config (file + --set overrides + defaults).
    Config(config::ConfigArgs),
    /// What the run loop spends between two Python step calls (docs/perf_rust_side.md).
    #[command(hide = true)]
    BenchRustSide(bench_rust_side::BenchRustSideArgs),
}

/// Run the subcommand the user asked for.
pub fn run(command: Command) -> anyhow::Result<ExitCode> {
    match command {
        Command::Train(args) => train::run(args),
        Command::Resume(args) => resume::run(args),
        Command::Distill(args) => distill::run(args),
        Command::Eval(args) => eval::run(args),
        Command::Sweep(args) => sweep::run(args),
        Command::Report(args) => report::run(args),
        Command::Curriculum(cmd) => curriculum::run(cmd),
        Command::Info(args) => info::run(args),
        Command::Model(args) => model::run(args),
        Command::Export(args) => export::run(args),
        Command::Play(args) => play::run(args),
        Command::Terrain(args) => terrain::run(args),
        Command::Config(args) => config::run(args),
        Command::BenchRustSide(args) => bench_rust_side::run(args),
    }
}
