//! Synthetic step results for the rust-side benchmark (`psc bench-rust-side`,
//! docs/perf_rust_side.md): one iteration's arrays exactly as `jax_pipeline/bridge.py` hands them
//! over (a JSON header and one little-endian blob per array), with a chosen number of completed
//! episodes and values drawn like an early-training iteration's (short episodes, every context,
//! a few graduated envs replaying events). [`SyntheticBackend`] replays such batches through the
//! same decoding the embedded backend uses ([`crate::backend::wire`]), so everything the run loop
//! does between two Python calls is measured without Python; the embedded backend replays the
//! same bytes through the real interpreter and bridge (`PythonSession::replay`).

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::backend::Backend;
use crate::backend::plan_delta::EventTablesSent;
use crate::backend::wire::{self, ArrayHeader, StepHeader};
use crate::config::Config;
use crate::episode_fields::{Dtype, Run};
use crate::types::{Plan, Spec, StepResult};

/// One step result on the wire: the bridge's JSON header and the arrays' bytes in its order.
#[derive(Debug, Clone)]
pub struct WireBatch {
    pub header: String,
    pub blobs: Vec<Vec<u8>>,
}

/// The spec a training session of `cfg` announces, with the learner's metric names for
/// `reward_terms` reward and `cost_terms` cost terms (their count is what the logs see).
pub fn spec(cfg: &Config, reward_terms: usize, cost_terms: usize) -> anyhow::Result<Spec> {
    let rewards: Vec<String> = (0..reward_terms).map(|k| format!("term_{k}")).collect();
    let costs: Vec<String> = (0..cost_terms).map(|k| format!("term_{k}")).collect();
    let rewards: Vec<&str> = rewards.iter().map(String::as_str).collect();
    let costs: Vec<&str> = costs.iter().map(String::as_str).collect();
    Ok(Spec {
        api_version: crate::API_VERSION,
        metric_names: crate::metric_names::registry()?.training(&rewards, &costs),
        dims: cfg.dims(),
        events: cfg.event_specs(),
        num_envs: cfg.env.num_envs,
        steps_per_iteration: cfg.steps_per_iteration(),
        device: "synthetic".to_string(),
    })
}

/// Little-endian bytes of 4-byte scalars.
fn bytes4<T: Copy>(values: &[T], le: impl Fn(T) -> [u8; 4]) -> Vec<u8> {
    let mut out = Vec::with_capacity(values.len() * 4);
    for &v in values {
        out.extend_from_slice(&le(v));
    }
    out
}

/// The arrays of one iteration in which `episodes` episodes completed: deterministic in `seed`
/// and `iteration`.
pub fn batch(spec: &Spec, iteration: u64, episodes: usize, seed: u64) -> anyhow::Result<WireBatch> {
    let d = spec.dims;
    let n = episodes;
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ iteration.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let num_envs = spec.num_envs.max(1);
    let steps_per_env = (spec.steps_per_iteration / num_envs as u64).max(1) as i32;
    // Env k of the iteration's episodes: every env ends one, the first ones a second (short) one.
    let env: Vec<i32> = (0..n).map(|k| (k % num_envs) as i32).collect();
    let terrain_type: Vec<i32> =
        env.iter().map(|&e| (e as usize * d.t / num_envs) as i32).collect();
    let level: Vec<i32> = (0..n).map(|_| rng.random_range(0..d.l as i32)).collect();
    let bucket: Vec<i32> = (0..n).map(|_| rng.random_range(0..d.b as i32)).collect();
    let length: Vec<i32> = (0..n).map(|_| rng.random_range(1..=steps_per_env * 4)).collect();
    let graduated: Vec<bool> = (0..n).map(|_| rng.random_bool(0.05)).collect();
    let mut headers = Vec::new();
    let mut blobs = Vec::new();
    let mut put = |name: String, dtype: &str, shape: Vec<usize>, bytes: Vec<u8>| {
        headers.push(ArrayHeader { name, dtype: dtype.to_string(), shape });
        blobs.push(bytes);
    };
    let metrics: Vec<f32> =
        (0..spec.metric_names.len()).map(|_| rng.random_range(-2.0..2.0)).collect();
    put("metrics".into(), "<f4", vec![metrics.len()], bytes4(&metrics, f32::to_le_bytes));
    // Occupancy: the iteration's env steps spread over the contexts; resets: episode starts.
    let contexts = d.num_contexts();
    let mut occupancy = vec![0f32; contexts];
    let mut resets = vec![0i32; contexts];
    for k in 0..n {
        let ctx = (terrain_type[k] as usize * d.l + level[k] as usize) * d.b + bucket[k] as usize;
        occupancy[ctx] += (spec.steps_per_iteration as f32) / n.max(1) as f32;
        resets[ctx] += 1;
    }
    let grid = vec![d.t, d.l, d.b];
    put("occupancy".into(), "<f4", grid.clone(), bytes4(&occupancy, f32::to_le_bytes));
    put("resets".into(), "<i4", grid, bytes4(&resets, i32::to_le_bytes));
    for f in crate::episode_fields::fields()?
        .iter()
        .filter(|f| f.crosses() && f.runs.contains(&Run::Train))
    {
        let shape = f.shape_for(n, d.e, d.p)?;
        let per: usize = shape[1..].iter().product();
        let name = format!("episodes/{}", f.name);
        let ints = |v: &[i32]| bytes4(v, i32::to_le_bytes);
        match (f.name.as_str(), f.dtype) {
            ("env", _) => put(name, "<i4", shape, ints(&env)),
            ("terrain_type", _) => put(name, "<i4", shape, ints(&terrain_type)),
            ("level", _) => put(name, "<i4", shape, ints(&level)),
            ("bucket", _) => put(name, "<i4", shape, ints(&bucket)),
            ("length", _) => put(name, "<i4", shape, ints(&length)),
            ("graduated", _) => {
                put(name, "|u1", shape, graduated.iter().map(|&g| u8::from(g)).collect())
            }
            ("payload", _) => {
                // Each event's own values, zero-padded to P.
                let mut v = vec![0f32; n * d.e * d.p];
                for k in 0..n {
                    for (e, ev) in spec.events.iter().enumerate() {
                        for j in 0..ev.payload_size {
                            v[(k * d.e + e) * d.p + j] = rng.random_range(-1.0..1.0);
                        }
                    }
                }
                put(name, "<f4", shape, bytes4(&v, f32::to_le_bytes));
            }
            ("replayed_slot", _) => {
                // Graduated envs replay a buffered realization with probability 0.4.
                let v: Vec<i32> = (0..n * d.e)
                    .map(|i| {
                        if graduated[i / d.e] && rng.random_bool(0.4) {
                            rng.random_range(0..d.r as i32)
                        } else {
                            -1
                        }
                    })
                    .collect();
                put(name, "<i4", shape, ints(&v));
            }
            (_, Dtype::F32) => {
                let v: Vec<f32> = (0..n * per).map(|_| rng.random_range(-3.0..3.0)).collect();
                put(name, "<f4", shape, bytes4(&v, f32::to_le_bytes));
            }
            (_, Dtype::I32) => {
                let v: Vec<i32> =
                    (0..n * per).map(|_| rng.random_range(0..steps_per_env)).collect();
                put(name, "<i4", shape, ints(&v));
            }
            (_, Dtype::Bool) => put(
                name,
                "|u1",
                shape,
                (0..n * per).map(|_| u8::from(rng.random_bool(0.7))).collect(),
            ),
            (_, Dtype::U64) => anyhow::bail!("{name}: psc reads no u64 arrays"),
        }
    }
    let header = serde_json::to_string(&StepHeader { python_seconds: 0.0, arrays: headers })?;
    Ok(WireBatch { header, blobs })
}

/// A backend that replays `batches` in turn, decoding each as the embedded backend decodes what
/// the bridge returns, and encoding each plan as it encodes one for the bridge.
pub struct SyntheticBackend {
    spec: Spec,
    batches: Vec<WireBatch>,
    next: usize,
    sent: EventTablesSent,
    /// How long a step takes on the device (slept: the loop's other threads run meanwhile).
    step_time: std::time::Duration,
    /// crc32c of every plan so far, when asked for (`save` writes it: a check that two builds plan
    /// alike; it costs a copy of the tables per step, so timings leave it off).
    plans_crc: Option<u32>,
}

impl std::fmt::Debug for SyntheticBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SyntheticBackend").field("batches", &self.batches.len()).finish()
    }
}

impl SyntheticBackend {
    /// `step_time`: how long each step sleeps (stands for the device's iteration, reported as
    /// the Python call's own time); `digest_plans`: keep the checksum of every plan.
    pub fn new(
        spec: Spec,
        batches: Vec<WireBatch>,
        step_time: std::time::Duration,
        digest_plans: bool,
    ) -> anyhow::Result<SyntheticBackend> {
        anyhow::ensure!(!batches.is_empty(), "no batches to replay");
        Ok(SyntheticBackend {
            spec,
            batches,
            next: 0,
            sent: EventTablesSent::default(),
            step_time,
            plans_crc: digest_plans.then_some(0),
        })
    }
}

impl Backend for SyntheticBackend {
    fn spec(&self) -> &Spec {
        &self.spec
    }

    fn step(&mut self, plan: &Plan) -> anyhow::Result<StepResult> {
        // What the embedded backend builds for the bridge (only its checksum is kept).
        let bytes = wire::plan_bytes(plan, &mut self.sent);
        if let Some(crc) = self.plans_crc {
            let mut crc = crc32c::crc32c_append(crc, &bytes.ctx);
            let payload: Vec<f32> = plan.evt_payload.iter().copied().collect();
            let probs: Vec<f32> = plan.evt_probs.iter().copied().collect();
            crc = crc32c::crc32c_append(crc, &wire::le_bytes(&payload));
            crc = crc32c::crc32c_append(crc, &wire::le_bytes(&probs));
            self.plans_crc = Some(crc32c::crc32c_append(crc, &plan.evt_replay_prob.to_le_bytes()));
        }
        let started = std::time::Instant::now();
        std::thread::sleep(self.step_time);
        let device = started.elapsed().as_secs_f64();
        let b = &self.batches[self.next % self.batches.len()];
        self.next += 1;
        let mut result = wire::step_result(&self.spec, &b.header, &b.blobs)?;
        result.python_seconds = device;
        Ok(result)
    }

    fn save(&mut self, dir: &Path) -> anyhow::Result<()> {
        let path = dir.join("synthetic.json");
        std::fs::write(
            &path,
            format!(
                "{{\"next\": {}, \"plans_crc32c\": {}}}\n",
                self.next,
                self.plans_crc.map_or("null".to_string(), |c| c.to_string())
            ),
        )
        .map_err(|e| anyhow::anyhow!("writing {}: {e}", path.display()))
    }

    fn restore(&mut self, _dir: &Path) -> anyhow::Result<()> {
        anyhow::bail!("the synthetic backend is not resumable")
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// A batch decodes, as the embedded backend decodes the bridge's, to `episodes` records in
    /// the config's contexts carrying every registry field; the same seed gives the same bytes.
    #[test]
    fn a_batch_decodes_to_its_records() {
        let cfg = Config::from_toml_str("").unwrap();
        let spec = spec(&cfg, 2, 1).unwrap();
        let b = batch(&spec, 3, 50, 7).unwrap();
        assert_eq!(batch(&spec, 3, 50, 7).unwrap().blobs, b.blobs);
        let r = wire::step_result(&spec, &b.header, &b.blobs).unwrap();
        assert_eq!(r.episodes.len(), 50);
        assert_eq!(r.metrics.len(), spec.metric_names.len());
        let d = spec.dims;
        for e in &r.episodes {
            assert!((e.terrain_type as usize) < d.t && (e.level as usize) < d.l);
            assert_eq!(e.events.len(), d.e);
            for (name, ev) in &e.events {
                let size = spec.events.iter().find(|s| &s.name == name).unwrap().payload_size;
                assert_eq!(ev.payload.len(), size);
            }
            assert!(e.carried.contains_key("command"));
        }
        assert_eq!(r.resets.iter().map(|&x| x as usize).sum::<usize>(), 50);
    }
}
