//! A deterministic stand-in for the JAX pipeline, so that the loop, curriculum, checkpoints,
//! resume and sweeps can be tested without Python.
//!
//! It is a small simulation with real state, not a table of canned numbers: every env sits at a
//! context (τ fixed by env index as in the real env, a level ℓ and a bucket b), its episodes end
//! after a few iterations, the level follows a promote/demote rule and graduated envs draw (ℓ, b)
//! from the plan's `ctx_probs`; event realizations are drawn fresh or replayed from the plan's
//! buffers. Metrics are deterministic functions of the seed, the iteration and that state, so a
//! run that is saved, restored and continued produces exactly the metrics of an uninterrupted one
//! — and a restore that forgot part of the state would not.
//!
//! Testing aids, read from the environment by [`FakeOptions::from_env`]:
//! - `PSC_BACKEND=fake` makes `psc train/resume` use this backend (see [`crate::backend::create`]);
//! - `PSC_FAKE_NAN_AT=k` makes the metric `loss/value` NaN at iteration k (0-based);
//! - `PSC_FAKE_SLEEP_MS=ms` sleeps that long in every step (signal tests).

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use ndarray::Array3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::backend::Backend;
use crate::config::Config;
use crate::episode_fields::Run;
use crate::types::{
    Carried, Dims, EpisodeRecord, EventRealization, EventSpec, Plan, Spec, StepResult,
};

/// Metric names of the fake backend: a subset of the learner's real ones
/// (`crate::metric_names`, checked by a test), in the learner's order.
pub const FAKE_METRICS: [&str; 10] = [
    "loss/policy",
    "loss/value",
    "loss/safety",
    "ppo/kl",
    "ppo/lr",
    "ppo/entropy",
    "episode/return",
    "episode/length",
    "episode/safety_return",
    "episode/terrain_level",
];

/// File the fake backend's state is saved to inside the checkpoint's `python/` dir.
const STATE_FILE: &str = "fake_state.json";

/// Failure injection and pacing for tests.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FakeOptions {
    /// Make `loss/value` NaN at this (0-based) iteration.
    pub nan_at: Option<u64>,
    /// Sleep this long inside every step.
    pub sleep: Duration,
}

impl FakeOptions {
    /// Read `PSC_FAKE_NAN_AT` and `PSC_FAKE_SLEEP_MS`; malformed values are errors.
    pub fn from_env() -> anyhow::Result<FakeOptions> {
        let parse = |name: &str| -> anyhow::Result<Option<u64>> {
            match std::env::var(name) {
                Ok(v) => v
                    .trim()
                    .parse::<u64>()
                    .map(Some)
                    .with_context(|| format!("{name}={v}: expected an integer")),
                Err(_) => Ok(None),
            }
        };
        Ok(FakeOptions {
            nan_at: parse("PSC_FAKE_NAN_AT")?,
            sleep: Duration::from_millis(parse("PSC_FAKE_SLEEP_MS")?.unwrap_or(0)),
        })
    }
}

/// Per-env state of the fake simulation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct FakeEnv {
    level: u32,
    bucket: u32,
    /// Iterations left in the current episode.
    remaining: u32,
    /// Iterations the current episode has run.
    age: u32,
    graduated: bool,
    /// The current episode's event realizations (one per replayable event).
    events: Vec<EventRealization>,
}

/// Everything that must survive save/restore.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct FakeState {
    seed: u64,
    /// Completed iterations.
    iteration: u64,
    envs: Vec<FakeEnv>,
    /// A slowly changing "skill" that the metrics depend on (stands in for the policy params).
    skill: f64,
}

/// The fake backend.
#[derive(Debug)]
pub struct FakeBackend {
    spec: Spec,
    options: FakeOptions,
    steps_per_env: u64,
    state: FakeState,
    /// Every field a training record carries ([`EpisodeRecord::carried`]) at its zero.
    zero_fields: BTreeMap<&'static str, Carried>,
}

impl FakeBackend {
    /// Build from a config: the spec follows the config's dims, like the real backend's.
    pub fn new(cfg: &Config, options: FakeOptions) -> anyhow::Result<FakeBackend> {
        let dims = cfg.dims();
        let events = cfg.event_specs();
        let spec = Spec {
            api_version: crate::API_VERSION,
            metric_names: FAKE_METRICS.iter().map(|s| s.to_string()).collect(),
            dims,
            events: events.clone(),
            num_envs: cfg.env.num_envs,
            steps_per_iteration: cfg.steps_per_iteration(),
            device: "fake".to_string(),
        };
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let max_init = cfg.env.terrain.max_init_level.min(dims.l.saturating_sub(1)) as u32;
        let envs = (0..cfg.env.num_envs)
            .map(|_| FakeEnv {
                level: rng.random_range(0..=max_init),
                bucket: rng.random_range(0..dims.b as u32),
                remaining: rng.random_range(1..=3),
                age: 0,
                graduated: false,
                events: fresh_events(&mut rng, &events),
            })
            .collect();
        let zero_fields = crate::episode_fields::fields()?
            .iter()
            .filter(|f| EpisodeRecord::carries(f) && f.crosses() && f.runs.contains(&Run::Train))
            .map(|f| {
                let shape = f.shape_for(1, dims.e, dims.p)?;
                Ok((f.name.as_str(), Carried::zero(f, &shape[1..])))
            })
            .collect::<anyhow::Result<_>>()?;
        Ok(FakeBackend {
            spec,
            options,
            steps_per_env: cfg.steps_per_iteration() / (cfg.env.num_envs.max(1) as u64),
            state: FakeState { seed: cfg.seed, iteration: 0, envs, skill: 0.0 },
            zero_fields,
        })
    }

    fn dims(&self) -> Dims {
        self.spec.dims
    }
}

/// Draw a fresh realization of every replayable event (payload zero-padded to its own size).
fn fresh_events(rng: &mut ChaCha8Rng, events: &[EventSpec]) -> Vec<EventRealization> {
    events
        .iter()
        .map(|e| EventRealization {
            payload: (0..e.payload_size).map(|_| rng.random_range(-1.0f32..1.0)).collect(),
            replayed_slot: None,
        })
        .collect()
}

/// Draw from a discrete distribution given by non-negative weights; `None` if they sum to 0.
fn draw_index(rng: &mut ChaCha8Rng, weights: impl Iterator<Item = f32> + Clone) -> Option<usize> {
    let total: f64 = weights.clone().map(|w| w.max(0.0) as f64).sum();
    if total <= 0.0 {
        return None;
    }
    let mut u = rng.random_range(0.0..total);
    let mut last = None;
    for (i, w) in weights.enumerate() {
        let w = w.max(0.0) as f64;
        if w > 0.0 {
            last = Some(i);
            if u < w {
                return Some(i);
            }
            u -= w;
        }
    }
    last
}

impl Backend for FakeBackend {
    fn spec(&self) -> &Spec {
        &self.spec
    }

    fn step(&mut self, plan: &Plan) -> anyhow::Result<StepResult> {
        let started = Instant::now();
        if !self.options.sleep.is_zero() {
            std::thread::sleep(self.options.sleep);
        }
        let d = self.dims();
        anyhow::ensure!(
            plan.ctx_probs.shape() == [d.t, d.l, d.b],
            "plan.ctx_probs has shape {:?}, expected {:?}",
            plan.ctx_probs.shape(),
            [d.t, d.l, d.b]
        );
        let it = self.state.iteration;
        // One RNG stream per iteration, keyed by seed and iteration: a restored run continues
        // with the same draws.
        let mut rng =
            ChaCha8Rng::seed_from_u64(self.state.seed ^ it.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let n = self.state.envs.len();
        let mut occupancy = Array3::<f32>::zeros((d.t, d.l, d.b));
        let mut resets = Array3::<i32>::zeros((d.t, d.l, d.b));
        let mut episodes = Vec::new();
        let events = self.spec.events.clone();
        for (i, env) in self.state.envs.iter_mut().enumerate() {
            let tau = i * d.t / n;
            occupancy[[tau, env.level as usize, env.bucket as usize]] += self.steps_per_env as f32;
            env.age += 1;
            env.remaining = env.remaining.saturating_sub(1);
            if env.remaining > 0 {
                continue;
            }
            // The episode ends: emit its record.
            let terminated = rng.random_bool(0.3);
            let distance = rng.random_range(0.0f32..6.0);
            let score_cvar = (env.level as f32 + 1.0) * rng.random_range(0.1f32..1.0);
            let safety_return = score_cvar * rng.random_range(0.5f32..1.5);
            let mut realized = BTreeMap::new();
            for (spec, ev) in events.iter().zip(&env.events) {
                realized.insert(spec.name.clone(), ev.clone());
            }
            let command = [rng.random_range(-1.0f32..1.0), rng.random_range(-1.0f32..1.0), 0.0];
            let abs_gae = rng.random_range(0.0f32..2.0);
            let contacts: u32 = rng.random_range(0..5);
            // The fields psc carries without reading: the ones the fake models, every other
            // field of the registry its zero (so a new field needs nothing here).
            let mut carried = self.zero_fields.clone();
            for (name, value) in [
                ("terminated", Carried::bool(terminated)),
                ("distance", Carried::f32(distance)),
                ("command", Carried::f32s(&command)),
                ("collisions", Carried::count(u32::from(terminated))),
                ("contacts", Carried::count(contacts)),
            ] {
                if let Some(slot) = carried.get_mut(name) {
                    *slot = value;
                }
            }
            episodes.push(EpisodeRecord {
                iteration: it,
                env: i as u32,
                terrain_type: tau as u32,
                level: env.level,
                bucket: env.bucket,
                length: env.age * self.steps_per_env as u32,
                ret: (self.state.skill as f32) + distance - if terminated { 1.0 } else { 0.0 },
                safety_return,
                score_cvar,
                score_mean: 0.5 * score_cvar,
                abs_gae: Some(abs_gae),
                action_mse: None,
                graduated: env.graduated,
                events: realized,
                carried,
            });
            // Terrain progression (Isaac Lab's rule, simplified): far → up, short → down.
            let top = d.l as u32 - 1;
            if distance > 4.0 {
                if env.level == top {
                    env.graduated = true;
                } else {
                    env.level += 1;
                }
            } else if distance < 1.0 && env.level > 0 && !env.graduated {
                env.level -= 1;
            }
            env.bucket = rng.random_range(0..d.b as u32);
            if env.graduated {
                // Graduated envs draw (ℓ, b) from p^ctx(· | τ).
                let slice = plan.ctx_probs.index_axis(ndarray::Axis(0), tau);
                if let Some(k) = draw_index(&mut rng, slice.iter().copied()) {
                    env.level = (k / d.b) as u32;
                    env.bucket = (k % d.b) as u32;
                }
            }
            // Event draws: replay a buffered realization with evt_replay_prob, else fresh.
            let mut next = fresh_events(&mut rng, &events);
            for (e, ev) in next.iter_mut().enumerate() {
                if !rng.random_bool(plan.evt_replay_prob.clamp(0.0, 1.0) as f64) {
                    continue;
                }
                let (l, b) = (env.level as usize, env.bucket as usize);
                let probs = (0..d.r).map(|r| plan.evt_probs[[tau, l, b, e, r]]);
                if let Some(slot) = draw_index(&mut rng, probs) {
                    ev.payload = (0..events[e].payload_size)
                        .map(|p| plan.evt_payload[[tau, l, b, e, slot, p]])
                        .collect();
                    ev.replayed_slot = Some(slot as u32);
                }
            }
            env.events = next;
            env.age = 0;
            env.remaining = rng.random_range(1..=3);
            resets[[tau, env.level as usize, env.bucket as usize]] += 1;
        }
        // Metrics: deterministic functions of seed, iteration and state.
        let mean_level =
            self.state.envs.iter().map(|e| e.level as f64).sum::<f64>() / n.max(1) as f64;
        let mean_return = if episodes.is_empty() {
            0.0
        } else {
            episodes.iter().map(|e| e.ret as f64).sum::<f64>() / episodes.len() as f64
        };
        let x = it as f64;
        let phase = (self.state.seed % 97) as f64;
        let mut metrics = vec![
            (-0.01 * x).exp() * (0.3 + 0.1 * (x + phase).sin()),
            1.0 / (1.0 + 0.1 * x) + 0.01 * (x * 0.7 + phase).cos(),
            0.5 / (1.0 + 0.05 * x) + 0.01 * mean_level,
            0.01 * (1.0 + 0.2 * (x * 1.3).sin()),
            1.0e-3,
            1.0 - 0.001 * x,
            mean_return,
            episodes.iter().map(|e| e.length as f64).sum::<f64>() / episodes.len().max(1) as f64,
            episodes.iter().map(|e| e.safety_return as f64).sum::<f64>()
                / episodes.len().max(1) as f64,
            mean_level,
        ]
        .into_iter()
        .map(|v| v as f32)
        .collect::<Vec<f32>>();
        if self.options.nan_at == Some(it) {
            metrics[1] = f32::NAN;
        }
        self.state.skill += 0.05 * (1.0 + mean_level);
        self.state.iteration += 1;
        Ok(StepResult {
            metrics,
            episodes,
            occupancy,
            resets,
            python_seconds: started.elapsed().as_secs_f64(),
        })
    }

    fn save(&mut self, dir: &Path) -> anyhow::Result<()> {
        let path = dir.join(STATE_FILE);
        let text =
            serde_json::to_string(&self.state).context("serializing the fake backend state")?;
        std::fs::write(&path, text).with_context(|| format!("writing {}", path.display()))
    }

    fn restore(&mut self, dir: &Path) -> anyhow::Result<()> {
        let path = dir.join(STATE_FILE);
        let text = crate::files::read_to_string(&path)
            .with_context(|| format!("reading {}", path.display()))?;
        let state: FakeState =
            serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        anyhow::ensure!(
            state.envs.len() == self.state.envs.len(),
            "fake state in {} has {} envs, the config {}",
            path.display(),
            state.envs.len(),
            self.state.envs.len()
        );
        self.state = state;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_cfg() -> Config {
        Config::from_toml_str(
            "seed = 5\n[env]\nnum_envs = 12\n[env.terrain]\nnum_levels = 3\nnum_types = 4\nmax_init_level = 1\n\
             [curriculum]\nevent_buffer_size = 4\n",
        )
        .expect("cfg")
    }

    #[test]
    fn spec_follows_config() {
        let cfg = small_cfg();
        let fb = FakeBackend::new(&cfg, FakeOptions::default()).expect("fake");
        assert_eq!(fb.spec().dims, cfg.dims());
        assert_eq!(fb.spec().metric_names.len(), FAKE_METRICS.len());
        assert_eq!(fb.spec().steps_per_iteration, 12 * 24);
    }

    /// The fake speaks the real metric names (jax_pipeline/learner/metric_names.json), in the
    /// real order: what a test reads of a fake run it reads of a real one.
    #[test]
    fn metric_names_are_real_ones_in_the_real_order() {
        let real = crate::metric_names::registry().expect("registry").training(&[], &[]);
        let mut at = 0;
        for name in FAKE_METRICS {
            let pos = real.iter().position(|n| n == name);
            assert!(pos.is_some(), "{name} is not a metric of the learner");
            assert!(pos >= Some(at), "{name} out of the learner's order");
            at = pos.unwrap_or(0);
        }
    }

    /// Every fake record is a whole training line of the registry: each field a training run
    /// has, in its place, typed or carried (a carried field the fake does not model is its zero).
    #[test]
    fn records_have_every_training_field_of_the_registry() {
        let cfg = small_cfg();
        let mut fb = FakeBackend::new(&cfg, FakeOptions::default()).expect("fake");
        let plan = Plan::uniform(&cfg.dims());
        let mut want: Vec<String> = crate::episode_fields::fields()
            .expect("registry")
            .iter()
            .filter(|f| !f.events && f.runs.contains(&Run::Train))
            .map(|f| format!("\"{}\":", f.name))
            .collect();
        want.push("\"events\":".into());
        let mut seen = 0;
        for _ in 0..3 {
            for r in fb.step(&plan).expect("step").episodes {
                let line = serde_json::to_string(&r).expect("json");
                let at: Vec<usize> =
                    want.iter().map(|k| line.find(k.as_str()).expect(k.as_str())).collect();
                assert!(at.windows(2).all(|w| w[0] < w[1]), "{line}");
                let back: EpisodeRecord = serde_json::from_str(&line).expect("reads back");
                assert_eq!(back, r);
                seen += 1;
            }
        }
        assert!(seen > 0);
        // A registry field the fake does not model is carried at its zero.
        let contacts = crate::episode_fields::fields()
            .expect("registry")
            .iter()
            .find(|f| f.name == "contacts")
            .expect("contacts");
        assert_eq!(Carried::zero(contacts, &[]), Carried::count(0));
    }

    #[test]
    fn step_is_consistent_and_deterministic() {
        let cfg = small_cfg();
        let d = cfg.dims();
        let plan = Plan::uniform(&d);
        let run = |k: usize| {
            let mut fb = FakeBackend::new(&cfg, FakeOptions::default()).expect("fake");
            (0..k).map(|_| fb.step(&plan).expect("step")).collect::<Vec<_>>()
        };
        let a = run(6);
        let b = run(6);
        for (ra, rb) in a.iter().zip(&b) {
            assert_eq!(ra.metrics, rb.metrics);
            assert_eq!(ra.episodes, rb.episodes);
            assert_eq!(ra.occupancy, rb.occupancy);
        }
        for r in &a {
            // Every env step lands in exactly one context.
            assert_eq!(r.occupancy.sum(), cfg.steps_per_iteration() as f32);
            // Every completed episode is followed by exactly one new start.
            assert_eq!(r.resets.sum() as usize, r.episodes.len());
            for e in &r.episodes {
                assert!(
                    (e.terrain_type as usize) < d.t
                        && (e.level as usize) < d.l
                        && (e.bucket as usize) < d.b
                );
                assert_eq!(e.terrain_type as usize, e.env as usize * d.t / 12);
                assert_eq!(e.events.len(), d.e);
                assert_eq!(e.events["push"].payload.len(), 9);
            }
        }
        assert!(a.iter().map(|r| r.episodes.len()).sum::<usize>() > 0);
    }

    #[test]
    fn save_restore_continues_identically() {
        let cfg = small_cfg();
        let plan = Plan::uniform(&cfg.dims());
        let dir = tempfile::tempdir().expect("tmp");
        let mut a = FakeBackend::new(&cfg, FakeOptions::default()).expect("fake");
        for _ in 0..3 {
            a.step(&plan).expect("step");
        }
        a.save(dir.path()).expect("save");
        let next_a = a.step(&plan).expect("step");
        let mut b = FakeBackend::new(&cfg, FakeOptions::default()).expect("fake");
        b.restore(dir.path()).expect("restore");
        let next_b = b.step(&plan).expect("step");
        assert_eq!(next_a.metrics, next_b.metrics);
        assert_eq!(next_a.episodes, next_b.episodes);
        assert_eq!(next_a.occupancy, next_b.occupancy);
        assert_eq!(next_a.resets, next_b.resets);
        // A fresh backend (no restore) would differ: the state matters.
        let mut c = FakeBackend::new(&cfg, FakeOptions::default()).expect("fake");
        assert_ne!(c.step(&plan).expect("step").metrics, next_a.metrics);
    }

    #[test]
    fn replays_from_plan_buffers() {
        let cfg = small_cfg();
        let d = cfg.dims();
        let mut plan = Plan::uniform(&d);
        plan.evt_replay_prob = 1.0;
        plan.evt_payload.fill(0.25);
        // Only slot 2 of every buffer is filled.
        plan.evt_probs.slice_mut(ndarray::s![.., .., .., .., 2]).fill(1.0);
        let mut fb = FakeBackend::new(&cfg, FakeOptions::default()).expect("fake");
        let mut replayed = 0;
        for _ in 0..8 {
            for e in fb.step(&plan).expect("step").episodes {
                for ev in e.events.values() {
                    if let Some(slot) = ev.replayed_slot {
                        assert_eq!(slot, 2);
                        assert!(ev.payload.iter().all(|p| *p == 0.25));
                        replayed += 1;
                    }
                }
            }
        }
        assert!(replayed > 0);
    }

    #[test]
    fn nan_injection() {
        let cfg = small_cfg();
        let plan = Plan::uniform(&cfg.dims());
        let opts = FakeOptions { nan_at: Some(1), sleep: Duration::ZERO };
        let mut fb = FakeBackend::new(&cfg, opts).expect("fake");
        assert!(fb.step(&plan).expect("step").metrics.iter().all(|m| m.is_finite()));
        assert!(fb.step(&plan).expect("step").metrics[1].is_nan());
    }
}
