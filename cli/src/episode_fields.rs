//! The fields of an episode record, from the one list the Python side reads too
//! (`jax_pipeline/jax_pipeline/learner/episode_fields.json`, compiled in).
//!
//! Python builds each iteration's record buffer from the list and takes its host dtypes from it;
//! here [`check_arrays`] checks the `episodes` arrays of every `Session.step` result against it
//! (which arrays, their dtypes and shapes), and tests check that [`crate::types::EpisodeRecord`]
//! — the line of `episodes.jsonl`, written by the run loop and read back by `psc curriculum
//! replay` — has exactly the registry's keys in its order, that its finite scores
//! ([`crate::types::EpisodeRecord::scores`]) are the registry's, and that docs/architecture.md's
//! table of the fields is generated from it.

use std::collections::BTreeMap;
use std::sync::LazyLock;

use serde::Deserialize;

/// The registry file's text.
pub const JSON: &str = include_str!("../../jax_pipeline/jax_pipeline/learner/episode_fields.json");

/// Who fills a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// The run loop (no array crosses).
    Psc,
    /// The record buffer's env index.
    Buffer,
    /// An `EpisodeInfo` attribute of the env.
    Episode,
    /// A `StepOutput` attribute of the done step.
    Step,
    /// The learner's episode mean of one of its readouts.
    Readout,
}

/// The host array's element type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub enum Dtype {
    #[serde(rename = "u64")]
    U64,
    #[serde(rename = "i32")]
    I32,
    #[serde(rename = "f32")]
    F32,
    #[serde(rename = "bool")]
    Bool,
}

/// The kind of run whose records carry a field.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Run {
    /// `psc train`.
    Train,
    /// `psc distill`.
    Distill,
}

/// One axis after the leading episode axis: a fixed length, or `E` (events) / `P` (the longest
/// payload).
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
#[serde(untagged)]
pub enum Dim {
    Fixed(usize),
    Named(String),
}

/// One field of the registry (its `_doc` says what each entry means).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Field {
    pub name: String,
    pub from: Source,
    /// The `EpisodeInfo` / `StepOutput` attribute, when it is not `name`.
    #[serde(default)]
    pub attr: Option<String>,
    /// The learner's accumulator of a `readout` field.
    #[serde(default)]
    pub readout: Option<String>,
    pub dtype: Dtype,
    pub shape: Vec<Dim>,
    pub runs: Vec<Run>,
    /// One of the curriculum's episode scores, which must be finite.
    #[serde(default)]
    pub finite: bool,
    /// Part of the line's `events` object rather than a key of its own.
    #[serde(default)]
    pub events: bool,
    pub doc: String,
}

impl Field {
    /// Whether `Session.step` returns it (all but the run loop's own fields).
    pub fn crosses(&self) -> bool {
        self.from != Source::Psc
    }

    /// Whether every kind of run has it (else it is the field of some runs, absent in others).
    pub fn in_every_run(&self) -> bool {
        [Run::Train, Run::Distill].iter().all(|r| self.runs.contains(r))
    }

    /// The array shape for `n` episodes, `e` events and payloads of at most `p` values.
    pub fn shape_for(&self, n: usize, e: usize, p: usize) -> anyhow::Result<Vec<usize>> {
        let mut out = vec![n];
        for d in &self.shape {
            out.push(match d {
                Dim::Fixed(k) => *k,
                Dim::Named(s) if s == "E" => e,
                Dim::Named(s) if s == "P" => p,
                Dim::Named(s) => {
                    anyhow::bail!("episode_fields.json: {} has an unknown axis {s}", self.name)
                }
            });
        }
        Ok(out)
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct Registry {
    #[serde(rename = "_doc")]
    _doc: String,
    fields: Vec<Field>,
}

static FIELDS: LazyLock<Result<Vec<Field>, String>> = LazyLock::new(|| {
    serde_json::from_str::<Registry>(JSON).map(|r| r.fields).map_err(|e| e.to_string())
});

/// The registry's fields, in the order of an `episodes.jsonl` line (a test checks that the
/// compiled-in file parses).
pub fn fields() -> anyhow::Result<&'static [Field]> {
    FIELDS.as_ref().map(Vec::as_slice).map_err(|e| anyhow::anyhow!("episode_fields.json: {e}"))
}

/// Check the `episodes` arrays of a step result (field name → dtype and shape) against the
/// registry: every field all runs have is present, a field of some runs only may be, nothing
/// else is; each has its dtype and the shape `[n, …]`, `n` the length of `env`. Returns `n`.
pub fn check_arrays(
    arrays: &BTreeMap<&str, (Dtype, Vec<usize>)>,
    events: usize,
    payload: usize,
) -> anyhow::Result<usize> {
    let fields = fields()?;
    if let Some(name) = arrays.keys().find(|k| !fields.iter().any(|f| f.crosses() && f.name == **k))
    {
        anyhow::bail!(
            "Session.step() returned `episodes/{name}`, which is no field of \
             jax_pipeline/learner/episode_fields.json"
        );
    }
    let n = match arrays.get("env") {
        Some((_, shape)) => shape.first().copied().unwrap_or(0),
        None => anyhow::bail!("Session.step() result lacks `episodes/env`"),
    };
    for f in fields.iter().filter(|f| f.crosses()) {
        let Some((dtype, shape)) = arrays.get(f.name.as_str()) else {
            if f.in_every_run() {
                anyhow::bail!("Session.step() result lacks `episodes/{}`", f.name);
            }
            continue;
        };
        anyhow::ensure!(
            *dtype == f.dtype,
            "`episodes/{}` must be a {:?} array, got {dtype:?}",
            f.name,
            f.dtype
        );
        let want = f.shape_for(n, events, payload)?;
        anyhow::ensure!(
            *shape == want,
            "episodes/{} has shape {shape:?}, expected {want:?}",
            f.name
        );
    }
    Ok(n)
}

/// docs/architecture.md's table of the fields (between its markers), generated from the registry.
pub fn markdown_table() -> anyhow::Result<String> {
    let mut out = String::from("| key | dtype, shape | runs | meaning |\n|---|---|---|---|\n");
    for f in fields()? {
        let dtype = match f.dtype {
            Dtype::U64 => "u64",
            Dtype::I32 => "i32",
            Dtype::F32 => "f32",
            Dtype::Bool => "bool",
        };
        let mut dims = vec!["n".to_string()];
        dims.extend(f.shape.iter().map(|d| match d {
            Dim::Fixed(k) => k.to_string(),
            Dim::Named(s) => s.clone(),
        }));
        let shape = if f.crosses() {
            format!("{dtype}[{}]", dims.join(","))
        } else {
            format!("{dtype} (psc's own)")
        };
        let runs = if f.in_every_run() {
            "all".to_string()
        } else {
            let r: Vec<&str> = f
                .runs
                .iter()
                .map(|r| match r {
                    Run::Train => "train",
                    Run::Distill => "distill",
                })
                .collect();
            r.join(", ")
        };
        let mut meaning = f.doc.clone();
        if f.finite {
            meaning.push_str("; finite");
        }
        if f.events {
            meaning.push_str("; in `events`");
        }
        out.push_str(&format!("| `{}` | {shape} | {runs} | {meaning} |\n", f.name));
    }
    Ok(out)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::types::{Carried, EpisodeRecord, EventRealization};

    fn record() -> EpisodeRecord {
        EpisodeRecord {
            iteration: 4,
            env: 1,
            terrain_type: 2,
            level: 3,
            bucket: 1,
            length: 20,
            ret: 1.5,
            safety_return: 0.5,
            score_cvar: 0.75,
            score_mean: 0.25,
            abs_gae: Some(1.0),
            action_mse: None,
            graduated: false,
            events: [(
                "friction".to_string(),
                EventRealization { payload: vec![0.5], replayed_slot: Some(2) },
            )]
            .into(),
            carried: five_carried(),
        }
    }

    /// The carried fields of the old typed record, with values.
    fn five_carried() -> BTreeMap<&'static str, Carried> {
        [
            ("terminated", Carried::bool(true)),
            ("distance", Carried::f32(2.0)),
            ("command", Carried::f32s(&[0.5, 0.0, 0.25])),
            ("collisions", Carried::count(1)),
            ("contacts", Carried::count(2)),
        ]
        .into()
    }

    /// A record with every field of the registry: [`record`]'s, and any other carried field at
    /// its zero.
    fn full_record() -> EpisodeRecord {
        let mut r = record();
        for f in fields().unwrap().iter().filter(|f| EpisodeRecord::carries(f)) {
            let shape = f.shape_for(1, 1, 1).unwrap();
            r.carried.entry(f.name.as_str()).or_insert_with(|| Carried::zero(f, &shape[1..]));
        }
        r
    }

    /// The keys of an `episodes.jsonl` line of a run kind, in order: the registry's own-key
    /// fields of that run, then `events`.
    fn line_keys(run: Run) -> Vec<String> {
        let mut keys: Vec<String> = fields()
            .unwrap()
            .iter()
            .filter(|f| f.runs.contains(&run) && !f.events)
            .map(|f| f.name.clone())
            .collect();
        keys.push("events".into());
        keys
    }

    /// The keys of a JSON object in the order of the text (serde_json's map sorts them).
    fn keys_in_order(line: &str, candidates: &[String]) -> Vec<String> {
        let mut found: Vec<(usize, String)> = candidates
            .iter()
            .filter_map(|k| line.find(&format!("\"{k}\":")).map(|i| (i, k.clone())))
            .collect();
        found.sort();
        found.into_iter().map(|(_, k)| k).collect()
    }

    #[test]
    fn the_registry_parses_and_its_event_fields_are_the_records_events() {
        let f = fields().unwrap();
        assert!(f.len() > 10);
        let names: std::collections::BTreeSet<&str> = f.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names.len(), f.len(), "a field listed twice");
        let events: Vec<&str> = f.iter().filter(|f| f.events).map(|f| f.name.as_str()).collect();
        assert_eq!(events, ["payload", "replayed_slot"], "EventRealization's fields");
        for f in f {
            f.shape_for(1, 2, 3).unwrap();
        }
    }

    /// `EpisodeRecord` (what writes and reads episodes.jsonl) has the registry's fields, in its
    /// order, with its types: a training record and a student's.
    #[test]
    fn episode_record_is_the_registrys() {
        // Every own-key field of any run (the events object's inner keys are not line keys).
        let mut candidates: Vec<String> =
            fields().unwrap().iter().filter(|f| !f.events).map(|f| f.name.clone()).collect();
        candidates.push("events".into());
        let train = full_record();
        let mut student = full_record();
        (student.abs_gae, student.action_mse) = (None, Some(0.5));
        for (run, r) in [(Run::Train, &train), (Run::Distill, &student)] {
            let line = serde_json::to_string(r).unwrap();
            assert_eq!(keys_in_order(&line, &candidates), line_keys(run), "{run:?}: {line}");
            let v: serde_json::Value = serde_json::from_str(&line).unwrap();
            assert_eq!(v.as_object().unwrap().len(), line_keys(run).len(), "{line}");
            for f in fields().unwrap().iter().filter(|f| f.runs.contains(&run) && !f.events) {
                let x = &v[&f.name];
                let ok = match f.dtype {
                    Dtype::U64 | Dtype::I32 => x.is_u64(),
                    Dtype::F32 if f.shape.is_empty() => x.is_f64(),
                    Dtype::F32 => x.as_array().is_some_and(|a| a.iter().all(|y| y.is_f64())),
                    Dtype::Bool => x.is_boolean(),
                };
                assert!(ok, "{}: {x} is not {:?}{:?}", f.name, f.dtype, f.shape);
            }
            let back: EpisodeRecord = serde_json::from_str(&line).unwrap();
            assert_eq!(&back, r);
        }
    }

    /// Which fields psc reads: [`EpisodeRecord::TYPED`] (and the events) are the registry's, every
    /// finite score among them (the run loop checks those); the rest are carried.
    #[test]
    fn the_typed_fields_are_the_registrys_and_the_rest_are_carried() {
        let f = fields().unwrap();
        for name in EpisodeRecord::TYPED {
            assert!(f.iter().any(|f| f.name == name && !f.events), "{name} is no field");
        }
        for f in f.iter().filter(|f| f.finite) {
            assert!(!EpisodeRecord::carries(f), "{}: a finite score is read by psc", f.name);
        }
        // The five fields psc has never read are carried (more may follow; none of these may
        // become typed without a reader).
        for name in ["terminated", "distance", "command", "collisions", "contacts"] {
            assert!(f.iter().any(|f| f.name == name && EpisodeRecord::carries(f)), "{name}");
        }
    }

    /// The line is what the typed struct's derive wrote: keys in the registry's order, f32 in
    /// their shortest form, counts as integers; a field of some runs only left out where absent
    /// (the fields of the old struct: a field added since is not in this record, so not written).
    #[test]
    fn an_episode_line_is_byte_for_byte_the_old_format() {
        let want = r#"{"iteration":4,"env":1,"terrain_type":2,"level":3,"bucket":1,"length":20,"return":1.5,"terminated":true,"distance":2.0,"command":[0.5,0.0,0.25],"safety_return":0.5,"score_cvar":0.75,"score_mean":0.25,"abs_gae":1.0,"collisions":1,"contacts":2,"graduated":false,"events":{"friction":{"payload":[0.5],"replayed_slot":2}}}"#;
        assert_eq!(serde_json::to_string(&record()).unwrap(), want);
        let mut r = record();
        r.carried.insert("distance", Carried::f32(0.1));
        r.carried.insert("command", Carried::f32s(&[0.1, -1e-7, 3.0e10]));
        r.ret = 0.1;
        let line = serde_json::to_string(&r).unwrap();
        assert!(line.contains(r#""return":0.1,"#), "{line}");
        let carried = r#""distance":0.1,"command":[0.1,-1e-7,30000000000.0],"#;
        assert!(line.contains(carried), "{line}");
        assert_eq!(serde_json::from_str::<EpisodeRecord>(&line).unwrap(), r);
        let mut full = full_record();
        full.carried.insert("distance", Carried::f32(0.1));
        let line = serde_json::to_string(&full).unwrap();
        assert_eq!(serde_json::from_str::<EpisodeRecord>(&line).unwrap(), full);
    }

    /// Reading a line back: serde's errors for a missing typed key and a repeated or mistyped
    /// key, as the typed struct gave them; an unknown key is ignored, and so is a carried one's
    /// absence; `null` is an absent optional score.
    #[test]
    fn reading_a_line_names_the_bad_key() {
        let line = serde_json::to_string(&full_record()).unwrap();
        let read = |l: &str| serde_json::from_str::<EpisodeRecord>(l).map_err(|e| e.to_string());
        // A carried field may be absent (a line from before it existed): it is not carried.
        let mut no_distance = full_record();
        no_distance.carried.remove("distance");
        assert_eq!(read(&line.replace(r#""distance":2.0,"#, "")).unwrap(), no_distance);
        let e = read(&line.replace(r#""level":3,"#, "")).unwrap_err();
        assert!(e.starts_with("missing field `level`"), "{e}");
        let e = read(
            &line.replace(r#","events":{"friction":{"payload":[0.5],"replayed_slot":2}}"#, ""),
        )
        .unwrap_err();
        assert!(e.starts_with("missing field `events`"), "{e}");
        let e =
            read(&line.replace(r#""contacts":2,"#, r#""contacts":2,"contacts":2,"#)).unwrap_err();
        assert!(e.starts_with("duplicate field `contacts`"), "{e}");
        let e = read(&line.replace("[0.5,0.0,0.25]", "[0.5]")).unwrap_err();
        assert!(e.starts_with("invalid length 1, expected an array of length 3"), "{e}");
        let e = read(&line.replace("[0.5,0.0,0.25]", "\"x\"")).unwrap_err();
        assert!(e.starts_with("invalid type: string \"x\", expected an array of length 3"), "{e}");
        let e = read(&line.replace(r#""collisions":1"#, r#""collisions":-1"#)).unwrap_err();
        assert!(e.starts_with("invalid value: integer `-1`, expected u32"), "{e}");
        let e = read(&line.replace(r#""terminated":true"#, r#""terminated":1"#)).unwrap_err();
        assert!(e.starts_with("invalid type: integer `1`, expected a boolean"), "{e}");
        let e = read("3").unwrap_err();
        assert!(e.starts_with("invalid type: integer `3`, expected struct EpisodeRecord"), "{e}");
        let extra = line.replacen('{', r#"{"wind":[1,{"a":null}],"#, 1);
        assert_eq!(read(&extra).unwrap(), full_record());
        let mut no_gae = full_record();
        no_gae.abs_gae = None;
        assert_eq!(read(&line.replace(r#""abs_gae":1.0"#, r#""abs_gae":null"#)).unwrap(), no_gae);
    }

    #[test]
    fn the_finite_scores_are_the_registrys() {
        let want: Vec<&str> =
            fields().unwrap().iter().filter(|f| f.finite).map(|f| f.name.as_str()).collect();
        let mut r = record();
        let got: Vec<&str> = r.scores().map(|(n, _)| n).collect();
        assert_eq!(got, want.iter().filter(|n| **n != "action_mse").copied().collect::<Vec<_>>());
        (r.abs_gae, r.action_mse) = (None, Some(0.5));
        let got: Vec<&str> = r.scores().map(|(n, _)| n).collect();
        assert_eq!(got, want.iter().filter(|n| **n != "abs_gae").copied().collect::<Vec<_>>());
    }

    #[test]
    fn arrays_are_checked_against_the_registry() {
        let good = |n: usize| -> BTreeMap<&'static str, (Dtype, Vec<usize>)> {
            fields()
                .unwrap()
                .iter()
                .filter(|f| f.crosses() && f.runs.contains(&Run::Train))
                .map(|f| (f.name.as_str(), (f.dtype, f.shape_for(n, 2, 9).unwrap())))
                .collect()
        };
        assert_eq!(check_arrays(&good(3), 2, 9).unwrap(), 3);
        assert_eq!(check_arrays(&good(0), 2, 9).unwrap(), 0);
        let mut a = good(3);
        a.remove("score_mean");
        assert!(check_arrays(&a, 2, 9).unwrap_err().to_string().contains("episodes/score_mean"));
        let mut a = good(3);
        a.remove("abs_gae"); // a field of training runs only: may be absent
        check_arrays(&a, 2, 9).unwrap();
        let mut a = good(3);
        a.insert("extra", (Dtype::F32, vec![3]));
        assert!(check_arrays(&a, 2, 9).unwrap_err().to_string().contains("episodes/extra"));
        let mut a = good(3);
        a.insert("payload", (Dtype::F32, vec![3, 2, 8]));
        let e = check_arrays(&a, 2, 9).unwrap_err().to_string();
        assert!(e.contains("[3, 2, 8]") && e.contains("[3, 2, 9]"), "{e}");
        let mut a = good(3);
        a.insert("length", (Dtype::I32, vec![2]));
        assert!(check_arrays(&a, 2, 9).is_err());
        let mut a = good(3);
        a.insert("terminated", (Dtype::I32, vec![3]));
        assert!(check_arrays(&a, 2, 9).unwrap_err().to_string().contains("Bool"));
    }

    /// docs/architecture.md's table is generated: `PSC_BLESS=1 cargo test … episode_fields_docs`.
    #[test]
    fn episode_fields_docs_table_is_the_registrys() {
        crate::generated::check_generated(
            "docs/architecture.md",
            Some((
                "<!-- episode fields: generated from jax_pipeline/learner/episode_fields.json -->\n",
                "<!-- end of episode fields -->",
            )),
            &markdown_table().unwrap(),
            "episode-field table",
            "jax_pipeline/learner/episode_fields.json",
            "episode_fields_docs",
        );
    }
}
