//! The step result as it crosses from Python: a JSON header naming each array (name, dtype,
//! shape) and one little-endian byte blob per array (`jax_pipeline/bridge.py`'s `step`), turned
//! into a [`StepResult`] here. No pyo3: the embedded backend hands the header and the blobs over,
//! and the rust-side benchmark (`psc bench-rust-side`) decodes the same bytes without Python.

use std::collections::BTreeMap;

use anyhow::Context as _;
use ndarray::{Array3, ArrayD, IxDyn};
use serde::{Deserialize, Serialize};

use crate::backend::plan_delta::{EventTables, EventTablesSent};
use crate::episode_fields::Dtype;
use crate::types::{Carried, EpisodeRecord, EventRealization, Plan, Scalars, Spec, StepResult};

/// Decode one step result: `header` the bridge's JSON header, `blobs` the arrays' bytes in its
/// order; `spec` the session's (event names and sizes, dims).
pub fn step_result(spec: &Spec, header: &str, blobs: &[Vec<u8>]) -> anyhow::Result<StepResult> {
    let d = spec.dims;
    let header: StepHeader = serde_json::from_str(header).context("parsing the step header")?;
    anyhow::ensure!(
        header.arrays.len() == blobs.len(),
        "step header lists {} arrays, got {}",
        header.arrays.len(),
        blobs.len()
    );
    let mut map = BTreeMap::new();
    for (h, bytes) in header.arrays.iter().zip(blobs) {
        map.insert(h.name.clone(), decode(h, bytes)?);
    }
    let blobs = Blobs(map);
    let grid = |a: &ArrayD<f32>| -> anyhow::Result<Array3<f32>> {
        a.clone()
            .into_dimensionality()
            .with_context(|| format!("occupancy has shape {:?}", a.shape()))
    };
    let occupancy = grid(blobs.f32("occupancy")?)?;
    let resets: Array3<i32> =
        blobs.i32("resets")?.clone().into_dimensionality().context("resets must be [T, L, B]")?;
    anyhow::ensure!(
        occupancy.shape() == [d.t, d.l, d.b],
        "occupancy has shape {:?}",
        occupancy.shape()
    );
    anyhow::ensure!(resets.shape() == [d.t, d.l, d.b], "resets has shape {:?}", resets.shape());
    Ok(StepResult {
        metrics: blobs.f32("metrics")?.iter().copied().collect(),
        episodes: episodes(spec, &blobs)?,
        occupancy,
        resets,
        python_seconds: header.python_seconds,
    })
}

/// Header of the arrays the bridge returns from `step`.
#[derive(Debug, Serialize, Deserialize)]
pub struct StepHeader {
    pub python_seconds: f64,
    pub arrays: Vec<ArrayHeader>,
}

/// One array of a step result: its name, numpy dtype string (`<f4`, `<i4`, `|u1`) and shape.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ArrayHeader {
    pub name: String,
    pub dtype: String,
    pub shape: Vec<usize>,
}

/// A decoded array of the step result.
#[derive(Debug, Clone)]
enum Blob {
    F32(ArrayD<f32>),
    I32(ArrayD<i32>),
    Bool(ArrayD<bool>),
}

impl Blob {
    /// Its element type in the episode-field registry's terms, and its shape.
    fn dtype_and_shape(&self) -> (Dtype, Vec<usize>) {
        match self {
            Blob::F32(a) => (Dtype::F32, a.shape().to_vec()),
            Blob::I32(a) => (Dtype::I32, a.shape().to_vec()),
            Blob::Bool(a) => (Dtype::Bool, a.shape().to_vec()),
        }
    }
}

fn decode(h: &ArrayHeader, bytes: &[u8]) -> anyhow::Result<Blob> {
    let n: usize = h.shape.iter().product();
    let shape = IxDyn(&h.shape);
    let width = if h.dtype == "|u1" { 1 } else { 4 };
    anyhow::ensure!(
        bytes.len() == n * width,
        "`{}`: {} bytes for shape {:?} of {}",
        h.name,
        bytes.len(),
        h.shape,
        h.dtype
    );
    let four = |c: &[u8]| [c[0], c[1], c[2], c[3]];
    Ok(match h.dtype.as_str() {
        "<f4" => Blob::F32(ArrayD::from_shape_vec(
            shape,
            bytes.chunks_exact(4).map(|c| f32::from_le_bytes(four(c))).collect(),
        )?),
        "<i4" => Blob::I32(ArrayD::from_shape_vec(
            shape,
            bytes.chunks_exact(4).map(|c| i32::from_le_bytes(four(c))).collect(),
        )?),
        "|u1" => {
            Blob::Bool(ArrayD::from_shape_vec(shape, bytes.iter().map(|b| *b != 0).collect())?)
        }
        other => anyhow::bail!("`{}`: unexpected dtype {other}", h.name),
    })
}

/// The arrays of one step result by name, with typed accessors that name what is wrong.
struct Blobs(BTreeMap<String, Blob>);

impl Blobs {
    fn get(&self, name: &str) -> anyhow::Result<&Blob> {
        self.0.get(name).with_context(|| format!("Session.step() result lacks `{name}`"))
    }
    fn f32(&self, name: &str) -> anyhow::Result<&ArrayD<f32>> {
        match self.get(name)? {
            Blob::F32(a) => Ok(a),
            _ => anyhow::bail!("`{name}` must be a float array"),
        }
    }
    fn i32(&self, name: &str) -> anyhow::Result<&ArrayD<i32>> {
        match self.get(name)? {
            Blob::I32(a) => Ok(a),
            _ => anyhow::bail!("`{name}` must be an integer array"),
        }
    }
    fn bool(&self, name: &str) -> anyhow::Result<&ArrayD<bool>> {
        match self.get(name)? {
            Blob::Bool(a) => Ok(a),
            _ => anyhow::bail!("`{name}` must be a boolean array"),
        }
    }
}

fn episodes(spec: &Spec, blobs: &Blobs) -> anyhow::Result<Vec<EpisodeRecord>> {
    // Which arrays, their dtypes and shapes: the registry's (learner/episode_fields.json).
    let arrays: BTreeMap<&str, (Dtype, Vec<usize>)> = blobs
        .0
        .iter()
        .filter_map(|(k, b)| Some((k.strip_prefix("episodes/")?, b.dtype_and_shape())))
        .collect();
    let n = crate::episode_fields::check_arrays(&arrays, spec.events.len(), spec.dims.p)?;
    // Every array as its flat row-major values (each was built from a Vec: contiguous).
    fn flat<'a, T>(a: &'a ArrayD<T>, name: &str) -> anyhow::Result<&'a [T]> {
        a.as_slice().with_context(|| format!("`episodes/{name}` is not contiguous"))
    }
    let f = |k: &str| flat(blobs.f32(&format!("episodes/{k}"))?, k);
    let i = |k: &str| flat(blobs.i32(&format!("episodes/{k}"))?, k);
    let b = |k: &str| flat(blobs.bool(&format!("episodes/{k}"))?, k);
    let env = i("env")?;
    let (terrain_type, level, bucket, length) =
        (i("terrain_type")?, i("level")?, i("bucket")?, i("length")?);
    let (ret, safety_return) = (f("return")?, f("safety_return")?);
    let (score_cvar, score_mean) = (f("score_cvar")?, f("score_mean")?);
    // PLR's signal: |GAE| in training, the action error in a student's records.
    let optional = |k: &str| -> anyhow::Result<Option<&[f32]>> {
        let name = format!("episodes/{k}");
        blobs.0.contains_key(&name).then(|| f(k)).transpose()
    };
    let (abs_gae, action_mse) = (optional("abs_gae")?, optional("action_mse")?);
    let graduated = b("graduated")?;
    // Every other field of the registry is carried as it is (psc reads none of them).
    let carried: Vec<Column<'_>> = crate::episode_fields::fields()?
        .iter()
        .filter(|f| EpisodeRecord::carries(f) && f.crosses())
        .filter(|f| blobs.0.contains_key(&format!("episodes/{}", f.name)))
        .map(|f| {
            let name = format!("episodes/{}", f.name);
            let (values, shape) = match f.dtype {
                Dtype::F32 => {
                    let a = blobs.f32(&name)?;
                    (Values::F32(flat(a, &f.name)?), a.shape())
                }
                Dtype::I32 => {
                    let a = blobs.i32(&name)?;
                    (Values::I32(flat(a, &f.name)?), a.shape())
                }
                Dtype::Bool => {
                    let a = blobs.bool(&name)?;
                    (Values::Bool(flat(a, &f.name)?), a.shape())
                }
                Dtype::U64 => anyhow::bail!("{name}: psc reads no u64 arrays"),
            };
            let shape = shape.get(1..).unwrap_or(&[]).to_vec();
            Ok(Column { name: f.name.as_str(), per: shape.iter().product(), shape, values })
        })
        .collect::<anyhow::Result<_>>()?;
    let payload = f("payload")?;
    let replayed = i("replayed_slot")?;
    let (e, p) = (spec.events.len(), spec.dims.p);
    let u = |v: i32, what: &str| -> anyhow::Result<u32> {
        u32::try_from(v).map_err(|_| anyhow::anyhow!("episodes/{what} = {v} is negative"))
    };
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let mut events = BTreeMap::new();
        for (ei, ev) in spec.events.iter().enumerate() {
            let slot = replayed[k * e + ei];
            let at = (k * e + ei) * p;
            events.insert(
                ev.name.clone(),
                EventRealization {
                    payload: payload[at..at + ev.payload_size].to_vec(),
                    replayed_slot: u32::try_from(slot).ok(),
                },
            );
        }
        out.push(EpisodeRecord {
            iteration: 0, // stamped by the run loop
            env: u(env[k], "env")?,
            terrain_type: u(terrain_type[k], "terrain_type")?,
            level: u(level[k], "level")?,
            bucket: u(bucket[k], "bucket")?,
            length: u(length[k], "length")?,
            ret: ret[k],
            safety_return: safety_return[k],
            score_cvar: score_cvar[k],
            score_mean: score_mean[k],
            abs_gae: abs_gae.map(|a| a[k]),
            action_mse: action_mse.map(|a| a[k]),
            graduated: graduated[k],
            events,
            carried: {
                // Inserted one by one (collecting would sort a temporary vector per record).
                let mut row = BTreeMap::new();
                for column in &carried {
                    row.insert(column.name, column.row(k)?);
                }
                row
            },
        });
    }
    Ok(out)
}

/// One carried field's values in a step result ([`EpisodeRecord::carried`]): `per` scalars an
/// episode, of the shape `shape` after the episode axis.
struct Column<'a> {
    name: &'static str,
    shape: Vec<usize>,
    per: usize,
    values: Values<'a>,
}

/// The flat row-major values of a [`Column`], by dtype.
enum Values<'a> {
    F32(&'a [f32]),
    I32(&'a [i32]),
    Bool(&'a [bool]),
}

impl Column<'_> {
    /// Episode `k`'s value: the row's scalars in row-major order, its shape after the episode
    /// axis. An `i32` is a count or an index: a negative one is refused.
    fn row(&self, k: usize) -> anyhow::Result<Carried> {
        let rows = k * self.per..(k + 1) * self.per;
        let values = match self.values {
            Values::F32(v) => Scalars::F32(v[rows].to_vec()),
            Values::Bool(v) => Scalars::Bool(v[rows].to_vec()),
            Values::I32(v) => Scalars::Count(
                v[rows]
                    .iter()
                    .map(|&x| {
                        u32::try_from(x).map_err(|_| {
                            anyhow::anyhow!("episodes/{} = {x} is negative", self.name)
                        })
                    })
                    .collect::<anyhow::Result<_>>()?,
            ),
        };
        Ok(Carried { shape: self.shape.clone(), values })
    }
}

/// Little-endian bytes of `values` (what the bridge's `np.frombuffer(..., "<f4")` reads).
pub fn le_bytes(values: &[f32]) -> Vec<u8> {
    // Into a sized buffer (a plain copy on a little-endian machine), not pushed value by value.
    let mut out = vec![0u8; values.len() * 4];
    for (bytes, v) in out.chunks_exact_mut(4).zip(values) {
        bytes.copy_from_slice(&v.to_le_bytes());
    }
    out
}

/// The event tables of a plan as bytes for the bridge ([`EventTables`]).
#[derive(Debug, Clone, PartialEq)]
pub enum EventBytes {
    Whole {
        payload: Vec<u8>,
        probs: Vec<u8>,
    },
    /// `rows` flat contexts (`<i4` each), their payload and probability rows.
    Rows {
        contexts: Vec<u8>,
        rows: usize,
        payload: Vec<u8>,
        probs: Vec<u8>,
    },
}

/// A plan as the bridge's `step` receives it: `ctx_probs` and the event tables as bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanBytes {
    pub ctx: Vec<u8>,
    pub events: EventBytes,
}

/// The bytes of `plan` for a session that holds what `sent` remembers (only the changed rows of
/// the event tables once it holds them); `sent` then remembers this plan's tables.
pub fn plan_bytes(plan: &Plan, sent: &mut EventTablesSent) -> PlanBytes {
    let ctx = le_bytes(&plan.ctx_probs.iter().copied().collect::<Vec<f32>>());
    let events = match sent.next(plan) {
        EventTables::Whole { payload, probs } => {
            EventBytes::Whole { payload: le_bytes(&payload), probs: le_bytes(&probs) }
        }
        EventTables::Rows { contexts, payload, probs } => EventBytes::Rows {
            contexts: contexts.iter().flat_map(|c| c.to_le_bytes()).collect(),
            rows: contexts.len(),
            payload: le_bytes(&payload),
            probs: le_bytes(&probs),
        },
    };
    PlanBytes { ctx, events }
}
