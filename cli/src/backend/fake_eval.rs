//! `psc eval` under `PSC_BACKEND=fake`: a deterministic stand-in for the Python evaluation, so
//! that sweeps and reports can be tested end to end without Python.
//!
//! It writes `RUN_DIR/eval/summary.json` in the schema of docs/evaluation.md §5 (plus
//! `"backend": "fake"`, which `psc report` flags). What is real: the checkpoint it "evaluates" is
//! located and verified like the real one (last complete checkpoint, or `--checkpoint ITER`), and
//! each condition's `assignment_sha256` is computed from the documented grid (largest-remainder
//! level counts, τ_i = i mod T, commands shifted once per lcm(T, C) envs) — so it equals the
//! Python evaluator's. The success rates and diagnostics are pseudo-random numbers derived from
//! (seed, method, condition, checkpoint iteration): deterministic, and not results of anything.

use std::path::Path;

use anyhow::Context as _;
use sha2::{Digest, Sha256};

use crate::checkpoint;
use crate::config::Config;
use crate::error::bad_input;
use crate::run_dir::{RunDir, checkpoint_name, write_atomic};

/// Per-level env counts for occupancy exponent `v`: quotas N·(ℓ+1)^(v−1)/Σ (paper's ℓ = 1 … L) rounded by largest
/// remainder, ties to the lower level (docs/evaluation.md §1), in exact integer arithmetic.
pub fn level_counts(v: u32, num_levels: usize, num_envs: usize) -> Vec<usize> {
    // the paper's 1-based levels: index l gets (l + 2)^(v − 1), as evaluation/grid.py
    let w: Vec<u128> = (0..num_levels).map(|l| (l as u128 + 2).pow(v.saturating_sub(1))).collect();
    let total: u128 = w.iter().sum();
    let n = num_envs as u128;
    let mut counts: Vec<usize> = w.iter().map(|wl| (n * wl / total) as usize).collect();
    let left = num_envs - counts.iter().sum::<usize>();
    let mut order: Vec<usize> = (0..num_levels).collect();
    order.sort_by(|&a, &b| (n * w[b] % total).cmp(&(n * w[a] % total)).then(a.cmp(&b)));
    for &l in order.iter().take(left) {
        counts[l] += 1;
    }
    counts
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 { a } else { gcd(b, a % b) }
}

/// sha256 of the canonical assignment bytes of one occupancy condition.
pub fn assignment_sha256(cfg: &Config, v: u32) -> String {
    let n = cfg.eval.num_envs;
    let t = cfg.env.terrain.num_types;
    let c = cfg.eval.commands.len().max(1);
    let counts = level_counts(v, cfg.env.terrain.num_levels, n);
    let level: Vec<i32> =
        counts.iter().enumerate().flat_map(|(l, &k)| std::iter::repeat_n(l as i32, k)).collect();
    let lcm = t / gcd(t, c) * c;
    let mut h = Sha256::new();
    h.update(format!("psc-eval-assignment-v1 n={n}\n").as_bytes());
    for l in &level {
        h.update(l.to_le_bytes());
    }
    for i in 0..n {
        h.update(((i % t) as i32).to_le_bytes());
    }
    for i in 0..n {
        let k = i % (t * c);
        let cmd = cfg.eval.commands.get((k + k / lcm) % c).copied().unwrap_or([0.0; 3]);
        for x in cmd {
            h.update((x as f32).to_le_bytes());
        }
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// A number in [0, 1) from a label (the fake's only source of variation).
fn unit(parts: &str) -> f64 {
    let d = Sha256::digest(parts.as_bytes());
    let x = u64::from_le_bytes([d[0], d[1], d[2], d[3], d[4], d[5], d[6], d[7]]);
    (x >> 11) as f64 / (1u64 << 53) as f64
}

/// Evaluate `run_dir` (fake): write `eval/summary.json` and `eval/conditions.csv`.
pub fn evaluate(
    run_dir: &Path,
    checkpoint_iter: Option<u64>,
    overrides: &[String],
) -> anyhow::Result<()> {
    let run = RunDir::open(run_dir)?;
    for o in overrides {
        if !o.trim_start().starts_with("eval.") {
            return Err(bad_input(format!(
                "--set {o}: only eval.* keys may be overridden at evaluation"
            )));
        }
    }
    let cfg = Config::load(&run.config_resolved(), overrides)?;
    let manifest = run.read_manifest()?;
    let ck_dir = match checkpoint_iter {
        Some(it) => run.checkpoint(it),
        None => {
            let rel = manifest.last_checkpoint.clone().ok_or_else(|| {
                bad_input(format!(
                    "{} has no complete checkpoint yet: train it first",
                    run_dir.display()
                ))
            })?;
            run.root().join(rel)
        }
    };
    if !ck_dir.join(checkpoint::MANIFEST_FILE).is_file() {
        return Err(bad_input(format!("no complete checkpoint at {}", ck_dir.display())));
    }
    let ck = checkpoint::verify(&ck_dir)?;
    let manifest_sha256 = checkpoint::sha256_file(&ck_dir.join(checkpoint::MANIFEST_FILE))?;
    let method = cfg.curriculum.method.name();
    let id = checkpoint_name(ck.iteration);
    let key =
        |cond: &str, what: &str| format!("{}|{method}|{cond}|{}|{what}", cfg.seed, ck.iteration);

    let mut conditions = serde_json::Map::new();
    let mut csv = String::from(
        "condition,noisy,occupancy,episodes,successes,failures,success_pct,assignment_sha256\n",
    );
    let mut pcts = Vec::new();
    for noisy in [false, true] {
        for &v in &cfg.eval.occupancy {
            let name = format!("{}_v{v}", if noisy { "noise" } else { "clean" });
            let u = unit(&key(&name, "success"));
            let target = 80.0 + 15.0 * u
                - 1.5 * f64::from(v.saturating_sub(1))
                - if noisy { 2.0 } else { 0.0 };
            let episodes = (cfg.eval.num_envs as u64).max(1) * 2;
            let successes = ((episodes as f64) * target / 100.0).round() as u64;
            let pct = 100.0 * successes as f64 / episodes as f64;
            pcts.push(pct);
            let hash = assignment_sha256(&cfg, v);
            let mut c = serde_json::json!({
                "noisy": noisy, "occupancy": v,
                "noise_scale": cfg.env.noise_scale
                    * if noisy { cfg.eval.noise_multiplier } else { cfg.eval.clean_noise_scale },
                "num_envs": cfg.eval.num_envs, "steps": cfg.eval.steps,
                "level_counts": level_counts(v, cfg.env.terrain.num_levels, cfg.eval.num_envs),
                "assignment_sha256": hash,
                "episodes": episodes, "successes": successes, "failures": episodes - successes,
                "success_pct": pct, "failure_causes": {"base_contact": episodes - successes},
                "incomplete_at_cutoff": cfg.eval.num_envs,
            });
            if !noisy {
                c["diagnostics"] = fake_diagnostics(&|what: &str| unit(&key(&name, what)));
            }
            csv.push_str(&format!(
                "{name},{noisy},{v},{episodes},{successes},{},{pct},{hash}\n",
                episodes - successes
            ));
            conditions.insert(name, c);
        }
    }
    let summary = serde_json::json!({
        "summary_version": 1,
        "backend": "fake",
        "checkpoint": {"id": id, "dir": ck_dir, "manifest_sha256": manifest_sha256,
                       "iteration": ck.iteration, "env_steps": ck.env_steps},
        "config": {"seed": cfg.seed, "method": method, "eval": cfg.eval},
        "conditions": conditions,
        "mean_success_pct": pcts.iter().sum::<f64>() / pcts.len().max(1) as f64,
        "diagnostics": {"clean_pooled": fake_diagnostics(&|what: &str| unit(&key("clean_pooled", what))),
                        "pooled_conditions": ["clean_v1", "clean_v2", "clean_v3"]},
    });
    let eval_dir = run.eval_dir();
    std::fs::create_dir_all(&eval_dir)
        .with_context(|| format!("creating {}", eval_dir.display()))?;
    write_atomic(&eval_dir.join("conditions.csv"), csv.as_bytes())?;
    write_atomic(
        &eval_dir.join("summary.json"),
        serde_json::to_string_pretty(&summary)?.as_bytes(),
    )?;
    #[allow(clippy::print_stderr)]
    {
        eprintln!(
            "fake evaluation of {} at {id} → {}",
            run_dir.display(),
            eval_dir.join("summary.json").display()
        );
    }
    Ok(())
}

fn fake_diagnostics(u: &dyn Fn(&str) -> f64) -> serde_json::Value {
    let m = |x: f64| serde_json::json!({"value": x});
    serde_json::json!({
        "spearman_mean_return": m(0.6 + 0.3 * u("spearman")),
        "collision": {"auprc_gain": m(0.05 + 0.05 * u("col_auprc")), "top_decile_lift": m(5.0 + 2.0 * u("col_lift"))},
        "contact": {"auprc_gain": m(0.4 + 0.1 * u("con_auprc")), "top_decile_lift": m(2.5 + 0.5 * u("con_lift"))},
    })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn level_counts_match_the_documented_table() {
        assert_eq!(level_counts(1, 10, 1000), vec![100; 10]);
        assert_eq!(level_counts(2, 10, 1000), vec![31, 46, 62, 77, 92, 108, 123, 138, 154, 169]);
        assert_eq!(level_counts(3, 10, 1000), vec![8, 18, 32, 49, 71, 97, 127, 160, 198, 240]);
        assert_eq!(level_counts(2, 3, 36), vec![8, 12, 16]);
        assert_eq!(level_counts(3, 3, 36), vec![5, 11, 20]);
    }

    #[test]
    fn assignment_hashes_equal_the_python_evaluators() {
        // From jax_pipeline/evaluation/grid.py (assign + assignment_sha256, 1-based occupancy levels), computed
        // for these configs: the fake evaluation must name the same assignment as the real one.
        let paper = Config::from_toml_str("").unwrap();
        let quick = Config::load(
            &Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/quickstart.toml"),
            &[],
        )
        .unwrap();
        let cases = [
            (&quick, 1, "9c33bc8c17bdf47320ab22945d12dd657eb409250894ec5fbfbfde427ba272df"),
            (&quick, 3, "a4a93ee6a0c87ac705b7cd59b28fa490965c69d11361af2420d6ce6cc4e859bf"),
            (&paper, 1, "1d1c4c693835681f72e6828b89fcf2d3114f90bd93dcc7b9fc5544e14c62f832"),
            (&paper, 2, "ab4239d777bb60048846b32338a7cc4cff4243fc252c75d1834c8ee6373676e1"),
            (&paper, 3, "1b28a7238efe0bffe82c2050075ce6bc97a7919b039b3ade6553ce5617f2fff3"),
        ];
        for (cfg, v, want) in cases {
            assert_eq!(assignment_sha256(cfg, v), want, "v={v}");
        }
    }
}
