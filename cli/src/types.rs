//! The data that crosses the Rust/Python boundary once per PPO iteration (docs/architecture.md).
//!
//! These types are the contract between the run loop, the curriculum bookkeeping and the backends
//! (the embedded JAX pipeline, or the fake backend used in tests). Nothing here knows about pyo3.
//!
//! Axis names follow the paper: `T` terrain types τ (columns of the terrain grid), `L` levels ℓ,
//! `B` command buckets b, `E` replayable event types, `R` replay slots per (context, event),
//! `P` the longest event payload (shorter payloads are zero-padded).

use std::collections::BTreeMap;

use ndarray::{Array3, Array5, Array6};
use serde::{Deserialize, Serialize};

/// Sizes of the context space and of the event-replay tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Dims {
    /// Terrain types τ (terrain-grid columns); p(τ) is fixed by env index.
    pub t: usize,
    /// Terrain levels ℓ (terrain-grid rows).
    pub l: usize,
    /// Command buckets b.
    pub b: usize,
    /// Replayable event types.
    pub e: usize,
    /// Replay slots per (context, event).
    pub r: usize,
    /// Payload length (the longest event payload; shorter ones are zero-padded).
    pub p: usize,
}

impl Dims {
    /// Number of contexts z = (τ, ℓ, b).
    pub fn num_contexts(&self) -> usize {
        self.t * self.l * self.b
    }
}

/// One replayable event type as announced by the backend's `spec()`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EventSpec {
    /// `friction`, `base_mass`, `base_com` or `push`.
    pub name: String,
    /// Number of meaningful entries in its payload vector (≤ `Dims::p`).
    pub payload_size: usize,
}

/// What the backend announces once, at construction.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Spec {
    /// The Python API version (must equal [`crate::API_VERSION`]).
    pub api_version: u32,
    /// Names of the entries of the per-iteration metrics vector, in order.
    pub metric_names: Vec<String>,
    pub dims: Dims,
    /// Replayable events, in the order of the `E` axis.
    pub events: Vec<EventSpec>,
    pub num_envs: usize,
    /// Env steps per PPO iteration (`num_envs × steps_per_env`).
    pub steps_per_iteration: u64,
    /// The compute device the session runs on, e.g. `gpu: cuda:0 NVIDIA H100 80GB HBM3` or
    /// `cpu: cpu:0` (recorded in the run manifest and printed at start).
    #[serde(default)]
    pub device: String,
}

/// Rust → Python: the sampling tables for the next iteration (docs/architecture.md "Python API").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// `[T, L, B]` p_j^ctx(ℓ, b | τ): each `[L, B]` slice sums to 1 over the admissible support and
    /// is 0 elsewhere. Used at the reset of every *graduated* env (and, for the Baseline, it is
    /// uniform, which is Isaac Lab's "solvers of the last row go to a random row").
    pub ctx_probs: Array3<f32>,
    /// `[T, L, B, E, R, P]` buffered event realizations.
    pub evt_payload: Array6<f32>,
    /// `[T, L, B, E, R]` replay probability of each slot; an all-zero `[R]` slice means the buffer is
    /// empty (always draw fresh).
    pub evt_probs: Array5<f32>,
    /// Probability that an event draw of a context-matched env reuses a buffered realization.
    pub evt_replay_prob: f32,
}

impl Plan {
    /// The plan of a run that has seen nothing yet: uniform contexts, empty event buffers.
    pub fn uniform(d: &Dims) -> Plan {
        let per_slice = 1.0 / (d.l * d.b) as f32;
        Plan {
            ctx_probs: Array3::from_elem((d.t, d.l, d.b), per_slice),
            evt_payload: Array6::zeros((d.t, d.l, d.b, d.e, d.r, d.p)),
            evt_probs: Array5::zeros((d.t, d.l, d.b, d.e, d.r)),
            evt_replay_prob: 0.0,
        }
    }
}

/// The realization of one replayable event in one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EventRealization {
    /// The random draws that fully determine the realization (length = the event's payload size).
    pub payload: Vec<f32>,
    /// The replay slot it was taken from, or `None` when it was drawn fresh.
    pub replayed_slot: Option<u32>,
}

/// One completed episode (one line of `episodes.jsonl`): the fields of the registry
/// `jax_pipeline/learner/episode_fields.json`, in its order (`episode_fields.rs` tests it).
///
/// A field `psc` reads (the curriculum, the run loop's checks, `psc curriculum replay`: the names
/// of [`EpisodeRecord::TYPED`] and the events) is a typed field here; every other field of the
/// registry is carried as it came ([`EpisodeRecord::carried`], typed by the registry's dtype and
/// shape), so a field psc does not read is the registry entry and its producer alone
/// (docs/contributing.md "Add an episode-record field"). Serde writes and reads the line as its
/// derive did for all the fields as typed ones: the keys in the registry's order (a field of
/// some runs only left out where absent), the same number formats, the same errors for a missing
/// typed key and a repeated or mistyped key; an unknown key is ignored, and so is the absence of a
/// carried one (a line from before the field existed).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeRecord {
    /// PPO iteration (0-based) during which the episode completed.
    pub iteration: u64,
    pub env: u32,
    /// Context z = (τ, ℓ, b) the episode ran in (0-based indices).
    pub terrain_type: u32,
    pub level: u32,
    pub bucket: u32,
    /// Episode length T_e in control steps.
    pub length: u32,
    /// Undiscounted task return (the key `return`).
    pub ret: f32,
    /// Realized discounted safety return G_0^c.
    pub safety_return: f32,
    /// Episode-mean CVaR readout s̄_e (Eq. task-score with s = R̂_α^disc).
    pub score_cvar: f32,
    /// Episode-mean mean readout (s = μ̂).
    pub score_mean: f32,
    /// Episode-mean |GAE| (PLR's score in training); absent from a student's records, which have
    /// no value function.
    pub abs_gae: Option<f32>,
    /// A student's episode-mean action MSE against its teacher (`psc distill`, where it is PLR's
    /// score); absent from training records.
    pub action_mse: Option<f32>,
    /// Whether the env had graduated (cleared the top level) when this episode started, so that
    /// its (ℓ, b) was drawn from `ctx_probs`.
    pub graduated: bool,
    /// Per replayable event (by name): its realization in this episode.
    pub events: BTreeMap<String, EventRealization>,
    /// The registry's other fields (psc reads none of them), by name: e.g. `terminated`,
    /// `distance`, `command`, `collisions`, `contacts`. A name the registry lacks is not written.
    pub carried: BTreeMap<&'static str, Carried>,
}

/// The value of a field [`EpisodeRecord`] carries without reading it: its scalars in row-major
/// order and its shape after the episode axis (`[]`: one scalar, written as a bare value; else
/// nested arrays).
#[derive(Debug, Clone, PartialEq)]
pub struct Carried {
    pub shape: Vec<usize>,
    pub values: Scalars,
}

/// The scalars of a [`Carried`] value, by the registry's dtype: `bool`, `i32` (a count or an
/// index: psc refuses a negative one and keeps it as `u32`), `f32`, `u64`.
#[derive(Debug, Clone, PartialEq)]
pub enum Scalars {
    Bool(Vec<bool>),
    Count(Vec<u32>),
    F32(Vec<f32>),
    U64(Vec<u64>),
}

impl Carried {
    pub fn bool(v: bool) -> Carried {
        Carried { shape: vec![], values: Scalars::Bool(vec![v]) }
    }

    pub fn count(v: u32) -> Carried {
        Carried { shape: vec![], values: Scalars::Count(vec![v]) }
    }

    pub fn f32(v: f32) -> Carried {
        Carried { shape: vec![], values: Scalars::F32(vec![v]) }
    }

    /// A one-axis array of f32.
    pub fn f32s(v: &[f32]) -> Carried {
        Carried { shape: vec![v.len()], values: Scalars::F32(v.to_vec()) }
    }

    /// The zero (false) value of `field` with the shape `shape` (after the episode axis): what a
    /// backend that does not produce the field records (the fake backend).
    pub fn zero(field: &crate::episode_fields::Field, shape: &[usize]) -> Carried {
        use crate::episode_fields::Dtype;
        let n = shape.iter().product();
        let values = match field.dtype {
            Dtype::Bool => Scalars::Bool(vec![false; n]),
            Dtype::I32 => Scalars::Count(vec![0; n]),
            Dtype::F32 => Scalars::F32(vec![0.0; n]),
            Dtype::U64 => Scalars::U64(vec![0; n]),
        };
        Carried { shape: shape.to_vec(), values }
    }
}

impl EpisodeRecord {
    /// The registry's fields that are typed fields of the record (the key `return` is `ret`); the
    /// events' fields (`payload`, `replayed_slot`) are its `events`. Every other field is carried.
    pub const TYPED: [&'static str; 13] = [
        "iteration",
        "env",
        "terrain_type",
        "level",
        "bucket",
        "length",
        "return",
        "safety_return",
        "score_cvar",
        "score_mean",
        "abs_gae",
        "action_mse",
        "graduated",
    ];

    /// Whether the registry's `field` is carried (neither typed nor part of the events).
    pub fn carries(field: &crate::episode_fields::Field) -> bool {
        !field.events && !Self::TYPED.contains(&field.name.as_str())
    }

    /// The episode scores the curriculum and the run loop require to be finite, by name: the
    /// registry's `finite` fields (`jax_pipeline/learner/episode_fields.json`, checked by a test
    /// in `episode_fields.rs`), a field this run kind does not have left out.
    pub fn scores(&self) -> impl Iterator<Item = (&'static str, f32)> {
        [
            ("return", Some(self.ret)),
            ("safety_return", Some(self.safety_return)),
            ("score_cvar", Some(self.score_cvar)),
            ("score_mean", Some(self.score_mean)),
            ("abs_gae", self.abs_gae),
            ("action_mse", self.action_mse),
        ]
        .into_iter()
        .filter_map(|(name, v)| Some((name, v?)))
    }
}

impl Serialize for EpisodeRecord {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::{Error as _, SerializeMap as _};
        let fields = crate::episode_fields::fields().map_err(S::Error::custom)?;
        let mut map = serializer.serialize_map(None)?;
        for f in fields.iter().filter(|f| !f.events) {
            let name = f.name.as_str();
            match name {
                "iteration" => map.serialize_entry(name, &self.iteration)?,
                "env" => map.serialize_entry(name, &self.env)?,
                "terrain_type" => map.serialize_entry(name, &self.terrain_type)?,
                "level" => map.serialize_entry(name, &self.level)?,
                "bucket" => map.serialize_entry(name, &self.bucket)?,
                "length" => map.serialize_entry(name, &self.length)?,
                "return" => map.serialize_entry(name, &self.ret)?,
                "safety_return" => map.serialize_entry(name, &self.safety_return)?,
                "score_cvar" => map.serialize_entry(name, &self.score_cvar)?,
                "score_mean" => map.serialize_entry(name, &self.score_mean)?,
                "abs_gae" | "action_mse" => {
                    let v = if name == "abs_gae" { self.abs_gae } else { self.action_mse };
                    if let Some(v) = v {
                        map.serialize_entry(name, &v)?;
                    }
                }
                "graduated" => map.serialize_entry(name, &self.graduated)?,
                _ => {
                    if let Some(v) = self.carried.get(name) {
                        map.serialize_entry(name, v)?;
                    }
                }
            }
        }
        map.serialize_entry("events", &self.events)?;
        map.end()
    }
}

/// One axis of a [`Carried`] value and the axes inside it, with its scalars: nested arrays.
struct Nested<'a, T> {
    shape: &'a [usize],
    values: &'a [T],
}

impl<T: Serialize> Serialize for Nested<'_, T> {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::{Error as _, SerializeTuple as _};
        let Some((&n, inner)) = self.shape.split_first() else {
            return match self.values {
                [v] => v.serialize(serializer),
                _ => Err(S::Error::custom("a scalar field holds other than one value")),
            };
        };
        let step: usize = inner.iter().product();
        if self.values.len() != n * step {
            return Err(S::Error::custom("a field's values do not fill its shape"));
        }
        let mut seq = serializer.serialize_tuple(n)?;
        for i in 0..n {
            let values = &self.values[i * step..(i + 1) * step];
            seq.serialize_element(&Nested { shape: inner, values })?;
        }
        seq.end()
    }
}

impl Serialize for Carried {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let shape = self.shape.as_slice();
        match &self.values {
            Scalars::Bool(v) => Nested { shape, values: v }.serialize(serializer),
            Scalars::Count(v) => Nested { shape, values: v }.serialize(serializer),
            Scalars::F32(v) => Nested { shape, values: v }.serialize(serializer),
            Scalars::U64(v) => Nested { shape, values: v }.serialize(serializer),
        }
    }
}

/// Reads one carried field's value as the registry types it (as serde reads `T`, `[T; k]`, …):
/// `dims` the axes (`None`: a named axis, any length), the scalars appended to `out` and each
/// axis' length set in `shape` (one slot per axis) the first time its depth is met; every later
/// array at that depth must have it.
struct NestedSeed<'a, T> {
    dims: &'a [Option<usize>],
    out: &'a mut Vec<T>,
    shape: &'a mut Vec<Option<usize>>,
    depth: usize,
}

impl<'de, T: Deserialize<'de>> serde::de::DeserializeSeed<'de> for NestedSeed<'_, T> {
    type Value = ();
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        match self.dims.get(self.depth) {
            None => {
                self.out.push(T::deserialize(d)?);
                Ok(())
            }
            Some(Some(k)) => d.deserialize_tuple(*k, self),
            Some(None) => d.deserialize_seq(self),
        }
    }
}

impl<'de, T: Deserialize<'de>> serde::de::Visitor<'de> for NestedSeed<'_, T> {
    type Value = ();
    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        match self.dims.get(self.depth) {
            Some(Some(k)) => write!(f, "an array of length {k}"),
            _ => f.write_str("a sequence"),
        }
    }
    fn visit_seq<A: serde::de::SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let want = self.dims.get(self.depth).copied().flatten();
        let mut i = 0usize;
        loop {
            if want == Some(i) {
                break;
            }
            let inner = NestedSeed {
                dims: self.dims,
                out: &mut *self.out,
                shape: &mut *self.shape,
                depth: self.depth + 1,
            };
            if seq.next_element_seed(inner)?.is_none() {
                match want {
                    Some(k) => {
                        return Err(serde::de::Error::invalid_length(
                            i,
                            &format!("an array of length {k}").as_str(),
                        ));
                    }
                    None => break,
                }
            }
            i += 1;
        }
        match self.shape.get(self.depth).copied().flatten() {
            None => {
                if let Some(slot) = self.shape.get_mut(self.depth) {
                    *slot = Some(i);
                }
            }
            Some(n) if n == i => {}
            Some(n) => {
                return Err(serde::de::Error::invalid_length(
                    i,
                    &format!("an array of length {n}").as_str(),
                ));
            }
        }
        Ok(())
    }
}

/// Reads the carried field `field` (its dtype and shape from the registry).
struct CarriedSeed<'a>(&'a crate::episode_fields::Field);

impl<'de> serde::de::DeserializeSeed<'de> for CarriedSeed<'_> {
    type Value = Carried;
    fn deserialize<D: serde::Deserializer<'de>>(self, d: D) -> Result<Carried, D::Error> {
        use crate::episode_fields::{Dim, Dtype};
        let dims: Vec<Option<usize>> = self
            .0
            .shape
            .iter()
            .map(|a| match a {
                Dim::Fixed(k) => Some(*k),
                Dim::Named(_) => None,
            })
            .collect();
        fn read<'de, T: Deserialize<'de>, D: serde::Deserializer<'de>>(
            d: D,
            dims: &[Option<usize>],
        ) -> Result<(Vec<T>, Vec<usize>), D::Error> {
            let (mut out, mut shape) = (Vec::new(), vec![None; dims.len()]);
            serde::de::DeserializeSeed::deserialize(
                NestedSeed { dims, out: &mut out, shape: &mut shape, depth: 0 },
                d,
            )?;
            // An axis with no entries leaves the ones inside it unseen: a fixed one has its
            // length, a named one 0.
            let shape = shape.iter().zip(dims).map(|(s, d)| s.or(*d).unwrap_or(0)).collect();
            Ok((out, shape))
        }
        let (values, shape) = match self.0.dtype {
            Dtype::Bool => read(d, &dims).map(|(v, s)| (Scalars::Bool(v), s))?,
            Dtype::I32 => read(d, &dims).map(|(v, s)| (Scalars::Count(v), s))?,
            Dtype::F32 => read(d, &dims).map(|(v, s)| (Scalars::F32(v), s))?,
            Dtype::U64 => read(d, &dims).map(|(v, s)| (Scalars::U64(v), s))?,
        };
        Ok(Carried { shape, values })
    }
}

impl<'de> Deserialize<'de> for EpisodeRecord {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Line;
        impl<'de> serde::de::Visitor<'de> for Line {
            type Value = EpisodeRecord;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("struct EpisodeRecord")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> Result<EpisodeRecord, A::Error> {
                use serde::de::Error as _;
                let fields = crate::episode_fields::fields().map_err(A::Error::custom)?;
                let (mut iteration, mut env, mut terrain_type, mut level, mut bucket, mut length) =
                    (None, None, None, None, None, None);
                let (mut ret, mut safety_return, mut score_cvar, mut score_mean) =
                    (None, None, None, None);
                // The scores of some runs only: `null` is absent, as for serde's `Option`.
                let (mut abs_gae, mut action_mse): (Option<Option<f32>>, Option<Option<f32>>) =
                    (None, None);
                let (mut graduated, mut events) = (None, None);
                let mut carried = BTreeMap::new();
                // Each key once (serde's duplicate-field error), then its value as its type.
                fn once<'de, T: Deserialize<'de>, A: serde::de::MapAccess<'de>>(
                    slot: &mut Option<T>,
                    name: &'static str,
                    map: &mut A,
                ) -> Result<(), A::Error> {
                    if slot.is_some() {
                        return Err(serde::de::Error::duplicate_field(name));
                    }
                    *slot = Some(map.next_value()?);
                    Ok(())
                }
                while let Some(key) = map.next_key::<String>()? {
                    match key.as_str() {
                        "iteration" => once(&mut iteration, "iteration", &mut map)?,
                        "env" => once(&mut env, "env", &mut map)?,
                        "terrain_type" => once(&mut terrain_type, "terrain_type", &mut map)?,
                        "level" => once(&mut level, "level", &mut map)?,
                        "bucket" => once(&mut bucket, "bucket", &mut map)?,
                        "length" => once(&mut length, "length", &mut map)?,
                        "return" => once(&mut ret, "return", &mut map)?,
                        "safety_return" => once(&mut safety_return, "safety_return", &mut map)?,
                        "score_cvar" => once(&mut score_cvar, "score_cvar", &mut map)?,
                        "score_mean" => once(&mut score_mean, "score_mean", &mut map)?,
                        "abs_gae" => once(&mut abs_gae, "abs_gae", &mut map)?,
                        "action_mse" => once(&mut action_mse, "action_mse", &mut map)?,
                        "graduated" => once(&mut graduated, "graduated", &mut map)?,
                        "events" => once(&mut events, "events", &mut map)?,
                        other => match fields.iter().find(|f| f.name == other) {
                            Some(f) if EpisodeRecord::carries(f) => {
                                let name = f.name.as_str();
                                if carried.contains_key(name) {
                                    return Err(A::Error::duplicate_field(name));
                                }
                                carried.insert(name, map.next_value_seed(CarriedSeed(f))?);
                            }
                            _ => {
                                map.next_value::<serde::de::IgnoredAny>()?;
                            }
                        },
                    }
                }
                // A missing key, in the registry's order: a typed one every run has (a field of
                // some runs only may be absent, and so may a carried one: a line written before
                // the field existed stays readable).
                for f in fields.iter().filter(|f| f.in_every_run() && !EpisodeRecord::carries(f)) {
                    if f.events {
                        continue;
                    }
                    let name = f.name.as_str();
                    let present = match name {
                        "iteration" => iteration.is_some(),
                        "env" => env.is_some(),
                        "terrain_type" => terrain_type.is_some(),
                        "level" => level.is_some(),
                        "bucket" => bucket.is_some(),
                        "length" => length.is_some(),
                        "return" => ret.is_some(),
                        "safety_return" => safety_return.is_some(),
                        "score_cvar" => score_cvar.is_some(),
                        "score_mean" => score_mean.is_some(),
                        "abs_gae" => abs_gae.is_some(),
                        "action_mse" => action_mse.is_some(),
                        "graduated" => graduated.is_some(),
                        _ => true,
                    };
                    if !present {
                        return Err(A::Error::missing_field(name));
                    }
                }
                let need = |name: &'static str| A::Error::missing_field(name);
                Ok(EpisodeRecord {
                    iteration: iteration.ok_or_else(|| need("iteration"))?,
                    env: env.ok_or_else(|| need("env"))?,
                    terrain_type: terrain_type.ok_or_else(|| need("terrain_type"))?,
                    level: level.ok_or_else(|| need("level"))?,
                    bucket: bucket.ok_or_else(|| need("bucket"))?,
                    length: length.ok_or_else(|| need("length"))?,
                    ret: ret.ok_or_else(|| need("return"))?,
                    safety_return: safety_return.ok_or_else(|| need("safety_return"))?,
                    score_cvar: score_cvar.ok_or_else(|| need("score_cvar"))?,
                    score_mean: score_mean.ok_or_else(|| need("score_mean"))?,
                    abs_gae: abs_gae.flatten(),
                    action_mse: action_mse.flatten(),
                    graduated: graduated.ok_or_else(|| need("graduated"))?,
                    events: events.ok_or_else(|| need("events"))?,
                    carried,
                })
            }
        }
        deserializer.deserialize_struct("EpisodeRecord", &[], Line)
    }
}

/// Python → Rust: what one iteration produced.
#[derive(Debug, Clone, PartialEq)]
pub struct StepResult {
    /// The metrics vector, ordered as `Spec::metric_names`.
    pub metrics: Vec<f32>,
    /// Episodes completed during this iteration.
    pub episodes: Vec<EpisodeRecord>,
    /// `[T, L, B]` env steps spent per context this iteration.
    pub occupancy: Array3<f32>,
    /// `[T, L, B]` episode starts per context this iteration.
    pub resets: Array3<i32>,
    /// Wall time of the Python call as measured inside Python (jitted step + device→host copy).
    pub python_seconds: f64,
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn field(json: &str) -> crate::episode_fields::Field {
        serde_json::from_str(json).unwrap()
    }

    fn read(f: &crate::episode_fields::Field, text: &str) -> Result<Carried, String> {
        let mut de = serde_json::Deserializer::from_str(text);
        serde::de::DeserializeSeed::deserialize(CarriedSeed(f), &mut de).map_err(|e| e.to_string())
    }

    /// A carried value of any rank is written as nested arrays, row-major, and read back with
    /// the registry's shape: a fixed axis must have its length, a named one (E, P) any.
    #[test]
    fn carried_values_of_any_shape_round_trip() {
        let grid = field(
            r#"{"name": "grid", "from": "episode", "dtype": "i32", "shape": [2, 3],
                "runs": ["train"], "doc": "d"}"#,
        );
        let v = Carried { shape: vec![2, 3], values: Scalars::Count(vec![1, 2, 3, 4, 5, 6]) };
        let text = serde_json::to_string(&v).unwrap();
        assert_eq!(text, "[[1,2,3],[4,5,6]]");
        assert_eq!(read(&grid, &text).unwrap(), v);
        let e = read(&grid, "[[1,2,3],[4,5]]").unwrap_err();
        assert!(e.starts_with("invalid length 2, expected an array of length 3"), "{e}");
        assert!(read(&grid, "[[1,2,3]]").unwrap_err().contains("expected an array of length 2"));
        let e = read(&grid, "[[1,2,3],[4,5,-6]]").unwrap_err();
        assert!(e.contains("expected u32"), "{e}");
        let per_event = field(
            r#"{"name": "x", "from": "episode", "dtype": "f32", "shape": ["E", 2],
                "runs": ["train"], "doc": "d"}"#,
        );
        let v = read(&per_event, "[[0.5,1.0],[2.0,0.1],[3.0,4.0]]").unwrap();
        assert_eq!(v.shape, [3, 2]);
        assert_eq!(serde_json::to_string(&v).unwrap(), "[[0.5,1.0],[2.0,0.1],[3.0,4.0]]");
        assert_eq!(read(&per_event, "[]").unwrap().shape, [0, 2]);
        let flag = field(
            r#"{"name": "f", "from": "step", "dtype": "bool", "shape": [], "runs": ["train"],
                "doc": "d"}"#,
        );
        assert_eq!(read(&flag, "true").unwrap(), Carried::bool(true));
        assert_eq!(Carried::zero(&grid, &[2, 3]).values, Scalars::Count(vec![0; 6]));
        // A value that does not fill its shape is not written.
        let bad = Carried { shape: vec![2], values: Scalars::F32(vec![1.0]) };
        assert!(serde_json::to_string(&bad).is_err());
    }
}
