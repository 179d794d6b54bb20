//! `psc report` through the real binary on hand-made run directories: the tables' numbers checked
//! by hand (mean, sample s.d., bold best, paired differences, t-interval), a missing evaluation
//! listed as MISSING in every table, mixed checkpoints and assignments flagged, figures skipped
//! with the reason.

use std::path::Path;
use std::process::Command;

const CONDS: [&str; 6] = ["clean_v1", "clean_v2", "clean_v3", "noise_v1", "noise_v2", "noise_v3"];

/// A run dir `root/<label>/seed_<seed>` with manifest, config and (if `success` is given) an
/// eval summary in docs/evaluation.md's schema.
fn make_run(
    root: &Path,
    label: &str,
    method: &str,
    seed: u64,
    ckpt: u64,
    success: Option<[f64; 6]>,
    spearman: Option<f64>,
) {
    let dir = root.join(label).join(format!("seed_{seed}"));
    std::fs::create_dir_all(&dir).expect("mkdir");
    std::fs::write(
        dir.join("config.resolved.toml"),
        format!("seed = {seed}\n[run]\niterations = 10\n[curriculum]\nmethod = \"{method}\"\n"),
    )
    .expect("config");
    std::fs::write(
        dir.join("manifest.json"),
        format!("{{\"iteration\": 10, \"finished\": true, \"method\": \"{method}\"}}"),
    )
    .expect("manifest");
    let Some(success) = success else { return };
    // The schema's example, on the six default conditions.
    let mut summary = psc::eval_summary::EvalSummary::from_json_str(include_str!(
        "../../../docs/data/eval_example/summary.json"
    ))
    .expect("example");
    let template = summary.conditions[0].1.clone();
    let undefined = psc::eval_summary::Diagnostics::undefined("no positive state");
    summary.conditions = CONDS
        .iter()
        .zip(success)
        .map(|(c, s)| {
            let mut r = template.clone();
            r.noisy = c.starts_with("noise");
            r.occupancy = c[7..].parse().expect("v");
            r.success_pct = Some(s);
            // Counts that agree with the percentage (`psc report` checks them).
            r.episodes = 1000;
            r.successes = (s * 10.0).round() as u64;
            r.failures = r.episodes - r.successes;
            assert_eq!(r.successes as f64 / 10.0, s, "a test percentage of 1000 episodes");
            r.assignment_sha256 = format!("hash-{}", &c[6..]);
            r.diagnostics = (!r.noisy).then(|| undefined.clone());
            (c.to_string(), r)
        })
        .collect();
    summary.checkpoint_id = format!("iter_{ckpt:06}");
    summary.checkpoint.iteration = Some(ckpt);
    let pooled = summary.diagnostics.as_mut().expect("pooled");
    pooled.pooled_conditions = vec!["clean_v1".into(), "clean_v2".into(), "clean_v3".into()];
    pooled.clean_pooled = undefined;
    if let Some(x) = spearman {
        *pooled.clean_pooled.metric_mut("spearman").expect("a diagnostic") =
            psc::eval_summary::Metric::value(x);
    }
    let summary = serde_json::to_string(&summary).expect("json");
    std::fs::create_dir_all(dir.join("eval")).expect("eval");
    std::fs::write(dir.join("eval/summary.json"), summary).expect("summary");
}

fn report(dirs: &[&Path], out: &Path) -> (i32, String, String) {
    let mut c = Command::new(env!("CARGO_BIN_EXE_psc"));
    c.arg("report").args(dirs).arg("--out").arg(out).env("PSC_BACKEND", "fake");
    let o = c.output().expect("psc report");
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// Clean conditions at `a`, noise conditions at `b`.
fn cn(a: f64, b: f64) -> Option<[f64; 6]> {
    Some([a, a, a, b, b, b])
}

#[test]
fn tables_by_hand_with_missing_runs_and_mixed_checkpoints() {
    let d = tempfile::tempdir().expect("tmp");
    let runs = d.path().join("runs");
    // PSC: per-seed means over the six conditions 93, 95, 91 → 93 ± 2 (clean 92/95/90 → 92.33).
    make_run(&runs, "psc", "psc", 13, 10, cn(92.0, 94.0), Some(0.7));
    make_run(&runs, "psc", "psc", 19, 10, cn(95.0, 95.0), Some(0.8));
    make_run(&runs, "psc", "psc", 23, 10, cn(90.0, 92.0), Some(0.9));
    // LP: 90, 94, 86 → 90 ± 4; Δ vs PSC: −3, −1, −5 → −3 ± 2.
    make_run(&runs, "lp", "lp", 13, 10, cn(90.0, 90.0), None);
    make_run(&runs, "lp", "lp", 19, 10, cn(93.0, 95.0), None);
    make_run(&runs, "lp", "lp", 23, 8, cn(86.0, 86.0), None);
    // Baseline: one evaluated seed, one trained but never evaluated, one seed with no run at all.
    make_run(&runs, "baseline", "baseline", 13, 10, cn(80.0, 70.0), None);
    make_run(&runs, "baseline", "baseline", 19, 10, None, None);
    let out = d.path().join("rep");
    let (code, stdout, stderr) = report(&[&runs], &out);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.trim().ends_with("report.md"), "{stdout}");
    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md");

    // Table 1, clean v1: Baseline 80 (n=1), LP (90, 93, 86) → 89.67 ± 3.51, PSC (92, 95, 90) →
    // 92.33 ± 2.52, bold.
    assert!(md.contains("| Clean | v1 | 80.00 (n=1) | 89.67 ± 3.51 | **92.33 ± 2.52** |"), "{md}");
    // Noise v1: LP (90, 95, 86) → 90.33 ± 4.51; PSC (94, 95, 92) → 93.67 ± 1.53.
    assert!(md.contains("| Noise | v1 | 70.00 (n=1) | 90.33 ± 4.51 | **93.67 ± 1.53** |"), "{md}");
    // Table 2.
    assert!(md.contains("| PSC | **93.00 ± 2.00** | — |"), "{md}");
    assert!(md.contains("| LP | 90.00 ± 4.00 | -3.00 ± 2.00 |"), "{md}");
    assert!(md.contains("| Baseline | 75.00 (n=1) | -18.00 (n=1) |"), "{md}");
    // Table 3: Spearman 0.7, 0.8, 0.9 → 0.800 ± 0.100, CI 0.8 ± 4.3027·0.1/√3 → [0.552, 1.048];
    // collision AUPRC gain undefined with its reason.
    assert!(md.contains("| PSC | Spearman(μ̂, G_t^c) | 0.800 ± 0.100 | [0.552, 1.048] |"), "{md}");
    assert!(md.contains("Collision AUPRC gain | undefined | undefined |"), "{md}");
    assert!(md.contains("no positive state"), "{md}");

    // Missing runs are listed under every table.
    let sections: Vec<&str> = md.split("### ").skip(1).collect();
    // Tables 1–3, then ours beside the paper's, paired PSC − Baseline, the three breakdowns and
    // the off-tile counts.
    assert_eq!(sections.len(), 9);
    for s in &sections[..2] {
        assert!(s.contains("MISSING: Baseline seed 19 — no eval/summary.json"), "{s}");
        assert!(s.contains("MISSING: Baseline seed 23 — no run directory"), "{s}");
    }
    // LP's seed 23 was evaluated at iteration 8: flagged.
    assert!(md.contains("MIXED CHECKPOINTS: runs of LP were evaluated at different checkpoints: iteration 10 (seeds 13, 19); iteration 8 (seeds 23)"), "{md}");
    assert!(
        md.contains("LP seed 23 was evaluated at iteration 8, not at its final iteration 10"),
        "{md}"
    );
    assert!(md.contains("Figures were skipped: PSC_BACKEND=fake"), "{md}");
    assert!(md.contains("| Baseline | 19 | 10/10 | — | MISSING: no eval/summary.json |"), "{md}");

    // LaTeX: bold best mean, the paper's ± form, escaped text.
    let tex = std::fs::read_to_string(out.join("tables.tex")).expect("tex");
    assert!(tex.contains("$\\mathbf{92.33{\\pm}2.52}$"), "{tex}");
    assert!(tex.contains("\\label{tab:psc_safety_ablation}"), "{tex}");
    assert!(tex.contains("$-3.00{\\pm}2.00$"), "{tex}");
    // JSON and CSV of everything.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).expect("json"))
            .expect("json");
    assert_eq!(summary["seeds"], serde_json::json!([13, 19, 23]));
    assert_eq!(summary["labels"], serde_json::json!(["baseline", "lp", "psc"]));
    let csv = std::fs::read_to_string(out.join("runs.csv")).expect("csv");
    assert_eq!(csv.lines().count(), 1 + 8 * 6);
    assert!(csv.contains("psc,psc,19,"), "{csv}");
}

#[test]
fn different_assignments_are_flagged_and_no_runs_is_bad_input() {
    let d = tempfile::tempdir().expect("tmp");
    let runs = d.path().join("runs");
    make_run(&runs, "psc", "psc", 13, 10, cn(92.0, 94.0), None);
    make_run(&runs, "lp", "lp", 13, 10, cn(90.0, 90.0), None);
    // Re-hash LP's clean_v2 as if evaluated on another grid.
    let p = runs.join("lp/seed_13/eval/summary.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).expect("r")).expect("j");
    v["conditions"]["clean_v2"]["assignment_sha256"] = serde_json::json!("other-grid");
    std::fs::write(&p, v.to_string()).expect("w");
    let out = d.path().join("rep");
    let (code, _, stderr) = report(&[&runs], &out);
    assert_eq!(code, 0, "{stderr}");
    let md = std::fs::read_to_string(out.join("report.md")).expect("md");
    assert!(md.contains("|  | v2 † |"), "{md}");
    assert!(md.contains("† clean_v2: runs were evaluated on 2 different assignments"), "{md}");

    let empty = d.path().join("empty");
    std::fs::create_dir_all(&empty).expect("mkdir");
    let (code, _, stderr) = report(&[&empty], &out);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("no runs under"), "{stderr}");
}

/// A method whose run has a `psc play` clip under `RUN_DIR/play/` gets it copied into the report
/// and linked; a method without one is not listed.
#[test]
fn a_play_clip_of_a_run_is_copied_into_the_report_and_linked() {
    let d = tempfile::tempdir().expect("tmp");
    let runs = d.path().join("runs");
    make_run(&runs, "psc", "psc", 13, 10, cn(92.0, 94.0), None);
    make_run(&runs, "psc", "psc", 19, 10, cn(91.0, 93.0), None);
    make_run(&runs, "lp", "lp", 13, 10, cn(90.0, 90.0), None);
    let play = runs.join("psc/seed_19/play");
    std::fs::create_dir_all(&play).expect("mkdir");
    std::fs::write(play.join("stairs.mp4"), b"not really an mp4").expect("clip");
    let out = d.path().join("rep");
    let (code, _, stderr) = report(&[&runs], &out);
    assert_eq!(code, 0, "{stderr}");
    let md = std::fs::read_to_string(out.join("report.md")).expect("md");
    let videos = &md[md.find("## Videos").expect("a videos section")..];
    assert!(
        videos.contains("(seed 19): [videos/psc_seed19.mp4](videos/psc_seed19.mp4)"),
        "{videos}"
    );
    assert!(!videos.contains("lp_seed"), "{videos}");
    assert_eq!(
        std::fs::read(out.join("videos/psc_seed19.mp4")).expect("copied"),
        b"not really an mp4"
    );
}

/// `--out RUN/eval` (or a run dir) would replace an evaluation: refused, nothing touched; writing a
/// report over an earlier report is fine.
#[test]
fn a_report_never_overwrites_an_evaluation_or_a_run_dir() {
    let d = tempfile::tempdir().expect("tmp");
    let runs = d.path().join("runs");
    make_run(&runs, "psc", "psc", 13, 10, cn(92.0, 94.0), None);
    let run = runs.join("psc/seed_13");
    let eval = run.join("eval/summary.json");
    let before = std::fs::read(&eval).expect("summary");
    for out in [run.join("eval"), run.clone()] {
        let (code, _, stderr) = report(&[&runs], &out);
        assert_eq!(code, 2, "{stderr}");
        assert!(stderr.contains("--out"), "{stderr}");
    }
    assert_eq!(std::fs::read(&eval).expect("summary"), before);
    assert!(!run.join("eval/report.md").exists() && !run.join("report.md").exists());
    let out = d.path().join("rep");
    assert_eq!(report(&[&runs], &out).0, 0);
    assert_eq!(report(&[&runs], &out).0, 0, "a report replaces an earlier report");
}

/// Rewrite the breakdowns of `root/<label>/seed_<seed>/eval/summary.json`: in every condition,
/// `by_type` = [(stairs, 2 columns, 10 episodes, `fails[0]` failures), (boxes, 1, 20, `fails[1]`)],
/// `by_command` = [((0, 0, 0), 30, `fails[0] + fails[1]`)], levels 0/1 with 15 episodes each and
/// `fails` failures, `off_tiles` = `off` (1 of them a failure). `None`: the summary predates them.
fn set_breakdowns(root: &Path, label: &str, seed: u64, fails: Option<[u64; 2]>, off: u64) {
    let path = root.join(label).join(format!("seed_{seed}")).join("eval/summary.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).expect("read")).expect("json");
    for (_, c) in v["conditions"].as_object_mut().expect("conditions") {
        let c = c.as_object_mut().expect("condition");
        for k in ["by_type", "by_command", "off_tiles", "off_tiles_failures", "failures_by_level"] {
            c.remove(k);
        }
        let Some([a, b]) = fails else {
            c.insert("episodes_by_level".into(), serde_json::json!([15, 15]));
            c.insert("success_pct_by_level".into(), serde_json::json!([100.0, 80.0]));
            continue;
        };
        c.insert("episodes_by_level".into(), serde_json::json!([15, 15]));
        c.insert("failures_by_level".into(), serde_json::json!([a, b]));
        c.insert(
            "success_pct_by_level".into(),
            serde_json::json!([100.0 * (15 - a) as f64 / 15.0, 100.0 * (15 - b) as f64 / 15.0]),
        );
        c.insert(
            "by_type".into(),
            serde_json::json!([
                {"type": "pyramid_stairs", "columns": 2, "episodes": 10, "successes": 10 - a, "failures": a},
                {"type": "boxes", "columns": 1, "episodes": 20, "successes": 20 - b, "failures": b},
            ]),
        );
        c.insert(
            "by_command".into(),
            serde_json::json!([{"command": [0.0, 0.0, 0.0], "episodes": 30, "successes": 30 - a - b, "failures": a + b}]),
        );
        c.insert("off_tiles".into(), serde_json::json!(off));
        c.insert("off_tiles_failures".into(), serde_json::json!(off.min(1)));
    }
    std::fs::write(&path, serde_json::to_string(&v).expect("json")).expect("write");
}

#[test]
fn comparison_tables_by_hand() {
    let d = tempfile::tempdir().expect("tmp");
    let runs = d.path().join("runs");
    // PSC − Baseline per seed: clean 92 − 80 = +12 (13), 95 − 84 = +11 (19); noise 90 − 70 = +20,
    // 93 − 70 = +23. Six-condition means: PSC 91, 94; Baseline 75, 77 → +16, +17.
    make_run(&runs, "psc", "psc", 13, 10, cn(92.0, 90.0), None);
    make_run(&runs, "psc", "psc", 19, 10, cn(95.0, 93.0), None);
    make_run(&runs, "baseline", "baseline", 13, 10, cn(80.0, 70.0), None);
    make_run(&runs, "baseline", "baseline", 19, 10, cn(84.0, 70.0), None);
    // Six conditions each: PSC 13 fails 0 of 10 stairs and 2 of 20 boxes per condition, PSC 19
    // 1 and 4; Baseline 13 5 and 10; Baseline 19's summary is an old one (no per-type counts).
    set_breakdowns(&runs, "psc", 13, Some([0, 2]), 3);
    set_breakdowns(&runs, "psc", 19, Some([1, 4]), 0);
    set_breakdowns(&runs, "baseline", 13, Some([5, 10]), 6);
    set_breakdowns(&runs, "baseline", 19, None, 0);
    let out = d.path().join("rep");
    let (code, _, stderr) = report(&[&runs], &out);
    assert_eq!(code, 0, "{stderr}");
    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md");

    // Ours beside the paper's Table 1, n in every cell; PLR and LP have no runs.
    assert!(md.contains("| Baseline (ours) | Baseline (paper) | PLR (ours) | PLR (paper) | LP (ours) | LP (paper) | PSC (ours) | PSC (paper) |"), "{md}");
    assert!(md.contains("| Clean | v1 | 82.00 ± 2.83 (n=2) | 91.94 ± 1.56 | — | 93.31 ± 3.13 | — | 94.40 ± 0.95 | 93.50 ± 2.12 (n=2) | 94.56 ± 1.08 |"), "{md}");
    assert!(md.contains("|  | v3 | 70.00 ± 0.00 (n=2) | 86.86 ± 3.56 | — | 87.78 ± 4.36 | — | 89.08 ± 2.30 | 91.50 ± 2.12 (n=2) | 89.92 ± 1.71 |"), "{md}");
    // Mean row: Baseline (75, 77) → 76.00 ± 1.41; paper Baseline (91.94 + … + 86.86) / 6 = 89.83.
    assert!(md.contains("| Mean | six | 76.00 ± 1.41 (n=2) | 89.83 | — | 90.85 | — | 92.26 | 92.50 ± 2.12 (n=2) | 93.05 |"), "{md}");
    // Paired PSC − Baseline: per seed, mean, s.d., range, n.
    assert!(
        md.contains("| Clean | v1 | +12.00 | +11.00 | +11.50 | 0.71 | [+11.00, +12.00] | 2 |"),
        "{md}"
    );
    assert!(
        md.contains("|  | v2 | +20.00 | +23.00 | +21.50 | 2.12 | [+20.00, +23.00] | 2 |"),
        "{md}"
    );
    assert!(
        md.contains(
            "| Mean | 6 conditions | +16.00 | +17.00 | +16.50 | 0.71 | [+16.00, +17.00] | 2 |"
        ),
        "{md}"
    );
    // Per type, pooled over six conditions: PSC stairs 100 and 90 % → 95.0 ± 7.1, 6 of 120 failed;
    // boxes 90 and 80 % → 85.0 ± 7.1, 36/240. Baseline: seed 13 only (50 %, 50 %), seed 19 has no
    // per-type counts.
    assert!(
        md.contains(
            "| pyramid_stairs (2 col.) | 50.0 (30/60 failed) (n=1) | 95.0 ± 7.1 (6/120 failed) |"
        ),
        "{md}"
    );
    assert!(
        md.contains("| boxes (1 col.) | 50.0 (60/120 failed) (n=1) | 85.0 ± 7.1 (36/240 failed) |"),
        "{md}"
    );
    assert!(
        md.contains("| (0, 0, 0) | 50.0 (90/180 failed) (n=1) | 88.3 ± 7.1 (42/360 failed) |"),
        "{md}"
    );
    // Per level 1: Baseline 33.3 % (13) and, from the old summary's success rate 80 %, 3 of 15
    // failed per condition (19) → 56.7 ± 33.0; PSC 86.7 and 73.3 %.
    assert!(
        md.contains("| level 1 | 56.7 ± 33.0 (78/180 failed) | 80.0 ± 9.4 (36/180 failed) |"),
        "{md}"
    );
    // Off the tiles, summed over seeds (1000 episodes per condition and seed; Baseline 19
    // predates it).
    assert!(
        md.contains(
            "| Clean | v1 | 6/1000 (0.6 %; 1 failed) (n=1) | 3/2000 (0.1 %; 1 failed) (n=2) |"
        ),
        "{md}"
    );
    let tex = std::fs::read_to_string(out.join("tables.tex")).expect("tex");
    assert!(tex.contains("\\label{tab:psc_paper_comparison}"), "{tex}");
}
