//! Property tests of the curriculum tables (proptest): every table is a distribution over its
//! support, uninformative signals give uniform tables, more predicted risk never lowers a
//! context's PSC probability, and the serialized state continues exactly like the original.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;

use ndarray::Array3;
use proptest::prelude::*;
use psc::curriculum::priority::{ContextSignals, Transform, context_distribution};
use psc::curriculum::{Curriculum, CurriculumConfig, Method};
use psc::types::{Dims, EpisodeRecord, EventRealization, EventSpec, Plan};

/// Every method, as the enum declares them (a new method is drawn here without an edit).
fn methods() -> Vec<Method> {
    use clap::ValueEnum as _;
    Method::value_variants().to_vec()
}

fn events() -> Vec<EventSpec> {
    vec![
        EventSpec { name: "friction".into(), payload_size: 1 },
        EventSpec { name: "push".into(), payload_size: 2 },
    ]
}

/// Raw draws for one episode; context indices are reduced modulo the grid in the test.
#[derive(Debug, Clone)]
struct RawEpisode {
    context: (u32, u32, u32),
    scores: (f32, f32, f32, f32, f32),
    graduated: bool,
    friction: Option<(f32, Option<u32>)>,
    push: Option<(f32, f32)>,
}

fn raw_episode() -> impl Strategy<Value = RawEpisode> {
    (
        (0u32..100, 0u32..100, 0u32..100),
        (-2.0f32..5.0, 0.0f32..5.0, 0.0f32..5.0, 0.0f32..5.0, 0.0f32..5.0),
        prop::bool::weighted(0.1),
        prop::option::of((0.4f32..1.2, prop::option::of(0u32..100))),
        prop::option::of((-1.0f32..1.0, -1.0f32..1.0)),
    )
        .prop_map(|(context, scores, graduated, friction, push)| RawEpisode {
            context,
            scores,
            graduated,
            friction,
            push,
        })
}

fn to_record(raw: &RawEpisode, d: &Dims, iteration: u64, env: u32) -> EpisodeRecord {
    let (ret, safety_return, score_cvar, score_mean, abs_gae) = raw.scores;
    let mut events = BTreeMap::new();
    if let Some((mu, slot)) = raw.friction {
        let replayed_slot = slot.map(|s| s % d.r as u32);
        events
            .insert("friction".to_string(), EventRealization { payload: vec![mu], replayed_slot });
    }
    if let Some((x, y)) = raw.push {
        events.insert(
            "push".to_string(),
            EventRealization { payload: vec![x, y], replayed_slot: None },
        );
    }
    EpisodeRecord {
        iteration,
        env,
        terrain_type: raw.context.0 % d.t as u32,
        level: raw.context.1 % d.l as u32,
        bucket: raw.context.2 % d.b as u32,
        length: 1 + (env % 7),
        ret,
        safety_return,
        score_cvar,
        score_mean,
        abs_gae: Some(abs_gae),
        action_mse: None,
        graduated: raw.graduated,
        events,
        carried: BTreeMap::new(),
    }
}

#[derive(Debug, Clone)]
struct Setup {
    cfg: CurriculumConfig,
    dims: Dims,
}

fn setup() -> impl Strategy<Value = Setup> {
    (
        prop::sample::select(methods()),
        (1usize..=2, 1usize..=4, 1usize..=3, 1usize..=4),
        (0.0f64..=1.0, 0.0f64..1.0, 0.0f64..1.0, 0.0f64..1.0),
        (0.05f64..2.0, 0.0f64..=1.0, 0.1f64..2.0, 1u64..=3, 1usize..=5),
        0.0f64..=1.0,
    )
        .prop_map(
            |(method, (t, l, b, r), (epsilon, ls, la, lu), (pb, rho, lb, stage, n), replay)| {
                Setup {
                    cfg: CurriculumConfig {
                        method,
                        epsilon,
                        lambda_score: ls,
                        lambda_staleness: la,
                        lambda_coverage: lu,
                        buffer_size: n,
                        plr_beta: pb,
                        plr_rho: rho,
                        lp_beta: lb,
                        lp_stage_iterations: stage,
                        event_buffer_size: r,
                        event_replay_prob: replay,
                        replay_before_graduation: false,
                    },
                    dims: Dims { t, l, b, e: 2, r, p: 2 },
                }
            },
        )
}

/// One iteration: episodes plus a random occupancy/reset mask.
fn iteration() -> impl Strategy<Value = (Vec<RawEpisode>, Vec<(bool, bool)>)> {
    (
        prop::collection::vec(raw_episode(), 0..8),
        prop::collection::vec((any::<bool>(), any::<bool>()), 24),
    )
}

fn arrays(d: &Dims, mask: &[(bool, bool)]) -> (Array3<f32>, Array3<i32>) {
    let mut occ = Array3::zeros((d.t, d.l, d.b));
    let mut resets = Array3::zeros((d.t, d.l, d.b));
    for (i, (o, r)) in occ.iter_mut().zip(resets.iter_mut()).enumerate() {
        let (visited, started) = mask[i % mask.len()];
        *o = if visited { 24.0 } else { 0.0 };
        *r = i32::from(visited && started);
    }
    (occ, resets)
}

/// Every `[L, B]` slice sums to 1 over the admissible contexts and is 0 outside them; every
/// non-empty replay row sums to 1; a method that does not replay events (`replays_events`: the
/// Baseline) has an empty replay table, the others replay with the config's probability.
fn check_plan(c: &Curriculum, plan: &Plan) -> Result<(), TestCaseError> {
    let d = c.dims();
    let rows = c.contexts();
    for tau in 0..d.t {
        let mut total = 0.0;
        for row in rows.iter().filter(|r| r.terrain_type == tau) {
            let p = plan.ctx_probs[[tau, row.level, row.bucket]];
            prop_assert!(p >= 0.0 && p.is_finite());
            prop_assert_eq!(p, row.probability as f32);
            if row.admissible {
                total += f64::from(p);
            } else {
                prop_assert_eq!(p, 0.0, "probability outside the support: {:?}", row);
            }
        }
        prop_assert!((total - 1.0).abs() < 1e-5, "τ = {} sums to {}", tau, total);
    }
    for row in plan.evt_probs.lanes(ndarray::Axis(4)) {
        let s: f32 = row.iter().sum();
        prop_assert!(row.iter().all(|&p| p >= 0.0));
        prop_assert!(s == 0.0 || (s - 1.0).abs() < 1e-5, "replay row sums to {}", s);
    }
    if !c.method().replays_events() {
        prop_assert_eq!(plan.evt_replay_prob, 0.0);
        prop_assert!(plan.evt_probs.iter().all(|&p| p == 0.0));
    } else {
        prop_assert_eq!(plan.evt_replay_prob, c.config().event_replay_prob as f32);
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 160, ..ProptestConfig::default() })]

    #[test]
    fn tables_are_distributions_over_the_support_and_serde_continues_exactly(
        s in setup(),
        stream in prop::collection::vec(iteration(), 1..7),
        save_after in 0usize..7,
    ) {
        let mut a = Curriculum::new(&s.cfg, 0.05, s.dims, &events(), 24).unwrap();
        check_plan(&a, &a.plan())?;
        let mut b: Option<Curriculum> = None;
        for (it, (raw, mask)) in stream.iter().enumerate() {
            let episodes: Vec<EpisodeRecord> =
                raw.iter().enumerate().map(|(k, r)| to_record(r, &s.dims, it as u64, k as u32)).collect();
            let (occ, resets) = arrays(&s.dims, mask);
            a.observe(it as u64, &episodes, &occ, &resets).unwrap();
            let plan = a.plan();
            check_plan(&a, &plan)?;
            if let Some(restored) = b.as_mut() {
                restored.observe(it as u64, &episodes, &occ, &resets).unwrap();
                prop_assert_eq!(&restored.plan(), &plan);
            }
            if it == save_after {
                let json = serde_json::to_string(&a).unwrap();
                let restored: Curriculum = serde_json::from_str(&json).unwrap();
                prop_assert_eq!(&restored, &a);
                b = Some(restored);
            }
        }
        if let Some(restored) = b {
            prop_assert_eq!(serde_json::to_string(&restored).unwrap(), serde_json::to_string(&a).unwrap());
        }
    }

    #[test]
    fn all_equal_signals_give_uniform_tables(
        s in setup(),
        value in 0.0f32..5.0,
        per_context in 1usize..3,
        iterations in 1u64..4,
    ) {
        // Every context gets the same number of identical episodes every iteration, from graduated
        // envs (full support), and every level is selected every iteration (staleness 0).
        let d = s.dims;
        let mut c = Curriculum::new(&s.cfg, 0.05, d, &events(), 24).unwrap();
        let occ = Array3::from_elem((d.t, d.l, d.b), 24.0);
        let resets = Array3::from_elem((d.t, d.l, d.b), 1);
        for it in 0..iterations {
            let mut episodes = Vec::new();
            for ctx in 0..d.num_contexts() {
                for k in 0..per_context {
                    let raw = RawEpisode {
                        context: ((ctx / (d.l * d.b)) as u32, ((ctx / d.b) % d.l) as u32, (ctx % d.b) as u32),
                        scores: (value, value, value, value, value),
                        graduated: true,
                        friction: Some((0.8, None)),
                        push: None,
                    };
                    episodes.push(to_record(&raw, &d, it, (ctx * per_context + k) as u32));
                }
            }
            c.observe(it, &episodes, &occ, &resets).unwrap();
        }
        let uniform = 1.0 / (d.l * d.b) as f32;
        for &p in c.plan().ctx_probs.iter() {
            prop_assert!((p - uniform).abs() < 1e-6, "{} vs uniform {}", p, uniform);
        }
    }

    #[test]
    fn more_risk_never_lowers_a_psc_probability(
        raw in prop::collection::vec(
            (any::<bool>(), prop::option::of(0.0f64..10.0), 0.0f64..1000.0, 0.01f64..=1.0), 1..9),
        weights in (0.0f64..=1.0, 0.0f64..1.0, 0.0f64..1.0, 0.0f64..1.0),
        pick in 0usize..9,
        delta in 1e-6f64..5.0,
    ) {
        let support: Vec<bool> = raw.iter().map(|r| r.0).collect();
        let signals: Vec<ContextSignals> =
            raw.iter().map(|r| ContextSignals { score: r.1, staleness: r.2, coverage: r.3 }).collect();
        let scored_in_support: Vec<usize> =
            (0..raw.len()).filter(|&i| support[i] && signals[i].score.is_some()).collect();
        prop_assume!(!scored_in_support.is_empty());
        let z = scored_in_support[pick % scored_in_support.len()];
        let (epsilon, lambda_score, lambda_staleness, lambda_coverage) = weights;
        let psc = Transform::SafetyMixture { epsilon, lambda_score, lambda_staleness, lambda_coverage };
        let before = context_distribution(&support, &signals, psc);
        let mut riskier = signals.clone();
        riskier[z].score = riskier[z].score.map(|s| s + delta);
        let after = context_distribution(&support, &riskier, psc);
        prop_assert!(after[z] >= before[z] - 1e-12, "p(z) fell from {} to {}", before[z], after[z]);
    }

    #[test]
    fn more_predicted_risk_in_the_records_never_lowers_a_context_probability(
        stream in prop::collection::vec(raw_episode(), 1..16),
        pick in 0usize..16,
        delta in 0.01f32..3.0,
    ) {
        // The same episodes through the whole PSC bookkeeping, once with one context's CVaR
        // readouts raised: staleness, coverage and support are unchanged, only S(z) grows.
        let d = Dims { t: 1, l: 3, b: 2, e: 2, r: 4, p: 2 };
        let cfg = CurriculumConfig { event_buffer_size: 4, ..CurriculumConfig::default() };
        let episodes: Vec<EpisodeRecord> =
            stream.iter().enumerate().map(|(k, r)| to_record(r, &d, 0, k as u32)).collect();
        let z = &episodes[pick % episodes.len()];
        let (zl, zb) = (z.level as usize, z.bucket as usize);
        let mut riskier = episodes.clone();
        for r in riskier.iter_mut().filter(|r| r.level as usize == zl && r.bucket as usize == zb) {
            r.score_cvar += delta;
        }
        let occ = Array3::zeros((1, 3, 2));
        let resets = Array3::zeros((1, 3, 2));
        let mut base = Curriculum::new(&cfg, 0.05, d, &events(), 24).unwrap();
        base.observe(0, &episodes, &occ, &resets).unwrap();
        let mut risky = Curriculum::new(&cfg, 0.05, d, &events(), 24).unwrap();
        risky.observe(0, &riskier, &occ, &resets).unwrap();
        let (p0, p1) = (base.plan().ctx_probs[[0, zl, zb]], risky.plan().ctx_probs[[0, zl, zb]]);
        prop_assert!(p1 >= p0 - 1e-6, "p(z) fell from {} to {}", p0, p1);
    }
}
