//! Hand-computed cases for the curriculum as the run loop drives it (plan → observe → plan).
//! The formulas alone are tested next to their code (priority.rs, score.rs, progress.rs,
//! events.rs); these tests check that the bookkeeping feeds them the right signals.

use std::collections::BTreeMap;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::*;
use crate::error::{EXIT_BAD_INPUT, exit_code_for};
use crate::types::EventRealization;

const E: f64 = std::f64::consts::E;

fn events() -> Vec<EventSpec> {
    vec![
        EventSpec { name: "friction".into(), payload_size: 1 },
        EventSpec { name: "push".into(), payload_size: 3 },
    ]
}

fn dims(t: usize, l: usize, b: usize) -> Dims {
    Dims { t, l, b, e: 2, r: 4, p: 3 }
}

fn config(method: Method) -> CurriculumConfig {
    CurriculumConfig { method, event_buffer_size: 4, ..Default::default() }
}

fn new(method: Method, d: Dims) -> Curriculum {
    Curriculum::new(&config(method), 0.05, d, &events(), 100).unwrap()
}

fn record(tau: u32, level: u32, bucket: u32) -> EpisodeRecord {
    EpisodeRecord {
        iteration: 0,
        env: 0,
        terrain_type: tau,
        level,
        bucket,
        length: 10,
        ret: 0.0,
        safety_return: 0.0,
        score_cvar: 0.0,
        score_mean: 0.0,
        abs_gae: Some(0.0),
        action_mse: None,
        graduated: false,
        events: BTreeMap::new(),
        carried: BTreeMap::new(),
    }
}

fn with_event(
    mut r: EpisodeRecord,
    name: &str,
    payload: Vec<f32>,
    slot: Option<u32>,
) -> EpisodeRecord {
    r.events.insert(name.into(), EventRealization { payload, replayed_slot: slot });
    r
}

/// Occupancy and resets at every context: the whole grid visited, every level selected.
fn everywhere(d: Dims) -> (Array3<f32>, Array3<i32>) {
    (Array3::from_elem((d.t, d.l, d.b), 1.0), Array3::from_elem((d.t, d.l, d.b), 1))
}

fn nowhere(d: Dims) -> (Array3<f32>, Array3<i32>) {
    (Array3::zeros((d.t, d.l, d.b)), Array3::zeros((d.t, d.l, d.b)))
}

fn ctx_probs(c: &Curriculum, tau: usize) -> Vec<f64> {
    let plan = c.plan();
    plan.ctx_probs.slice(ndarray::s![tau, .., ..]).iter().map(|&p| f64::from(p)).collect()
}

fn assert_close(got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{got:?} vs {want:?}");
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-6, "{got:?} vs {want:?}");
    }
}

#[test]
fn fresh_plans() {
    let d = dims(2, 3, 2);
    // Adaptive methods start with E_τ = {level 0} × all buckets.
    let psc = new(Method::Psc, d);
    assert_close(&ctx_probs(&psc, 1), &[0.5, 0.5, 0.0, 0.0, 0.0, 0.0]);
    let plan = psc.plan();
    assert_eq!(plan.evt_replay_prob, 0.4);
    assert!(plan.evt_probs.iter().all(|&p| p == 0.0), "empty buffers → draw fresh");
    // The Baseline is exactly the uniform plan: all levels, no replay.
    assert_eq!(new(Method::Baseline, d).plan(), Plan::uniform(&d));
}

#[test]
fn support_grows_with_occupancy_records_and_graduation() {
    let d = dims(2, 4, 2);
    let mut c = new(Method::Psc, d);
    let (mut occ, resets) = nowhere(d);
    occ[[0, 2, 1]] = 24.0; // envs of τ = 0 are running at level 2 (no episode finished yet)
    c.observe(0, &[record(1, 1, 0)], &occ, &resets).unwrap();
    let admissible: Vec<bool> = c.contexts().iter().map(|r| r.admissible).collect();
    #[rustfmt::skip]
    assert_eq!(admissible, vec![
        true, true, true, true, true, true, false, false, // τ = 0: levels 0..=2
        true, true, true, true, false, false, false, false, // τ = 1: levels 0..=1
    ]);
    let p0 = ctx_probs(&c, 0);
    assert!(p0[6..].iter().all(|&p| p == 0.0));
    assert!((p0.iter().sum::<f64>() - 1.0).abs() < 1e-6);
    // A graduated env of τ = 1 admits the whole column; the support never shrinks.
    let mut graduate = record(1, 0, 1);
    graduate.graduated = true;
    graduate.env = 7;
    let (occ, resets) = nowhere(d);
    c.observe(1, &[graduate], &occ, &resets).unwrap();
    assert!(c.contexts()[8..].iter().all(|r| r.admissible));
    assert_eq!(c.contexts().iter().filter(|r| r.admissible).count(), 6 + 8);
    assert_eq!(c.summary().graduated_envs, 1);
    assert_eq!(c.summary().admissible_contexts, 14);
}

#[test]
fn staleness_and_coverage_hand_computed() {
    // One τ, three levels, steps_per_iteration = 100.
    let d = dims(1, 3, 1);
    let mut c = new(Method::Psc, d);
    let (occ, mut resets) = nowhere(d);
    resets[[0, 0, 0]] = 2;
    let episodes = [record(0, 0, 0), record(0, 0, 0), record(0, 0, 0), record(0, 2, 0)];
    c.observe(0, &episodes, &occ, &resets).unwrap();
    let rows = c.contexts();
    assert_eq!(rows.iter().map(|r| r.staleness).collect::<Vec<_>>(), vec![0, 100, 100]);
    assert_close(&rows.iter().map(|r| r.coverage).collect::<Vec<_>>(), &[0.25, 1.0, 0.5]);
    let (occ, mut resets) = nowhere(d);
    resets[[0, 1, 0]] = 1;
    c.observe(1, &[], &occ, &resets).unwrap();
    let rows = c.contexts();
    assert_eq!(rows.iter().map(|r| r.staleness).collect::<Vec<_>>(), vec![100, 0, 200]);
}

/// One τ, two levels × two buckets, every level selected in the iteration (staleness constant 0)
/// and two episodes per level (coverage constant 1/3): only the score moves the table.
fn safety_records() -> Vec<EpisodeRecord> {
    let mk = |level, bucket, cvar: f32, mean: f32, g: f32| {
        let mut r = record(0, level, bucket);
        (r.score_cvar, r.score_mean, r.safety_return) = (cvar, mean, g);
        r
    };
    vec![
        mk(0, 0, 1.0, 5.0, 1.0),
        mk(0, 1, 3.0, 1.0, 2.0),
        mk(1, 1, 2.0, 1.0, 0.0),
        mk(1, 1, 4.0, 1.0, 6.0),
    ]
}

#[test]
fn psc_and_ablations_differ_only_in_the_score() {
    let d = dims(1, 2, 2);
    let (occ, resets) = everywhere(d);
    let table = |method| {
        let mut c = new(method, d);
        c.observe(0, &safety_records(), &occ, &resets).unwrap();
        (ctx_probs(&c, 0), c.contexts().iter().map(|r| r.score).collect::<Vec<_>>())
    };
    // PSC: S = (1, 3, –, 3) → S̃ = (0, 1, 0, 1), P = 0.7·S̃, p = 0.3/4 + 0.7·P/ΣP.
    let (p, s) = table(Method::Psc);
    assert_eq!(s, vec![Some(1.0), Some(3.0), None, Some(3.0)]);
    assert_close(&p, &[0.075, 0.425, 0.075, 0.425]);
    // QC-mean: S = (5, 1, –, 1) → S̃ = (1, 0, 0, 0).
    let (p, _) = table(Method::QcMean);
    assert_close(&p, &[0.775, 0.075, 0.075, 0.075]);
    // Empirical CVaR, α = 0.05, n_z ≤ 2 < 1/α → the largest G_0^c: S = (1, 2, –, 6)
    // → S̃ = (0, 0.2, 0, 1), P = (0, 0.14, 0, 0.7).
    let (p, s) = table(Method::EmpiricalCvar);
    assert_eq!(s, vec![Some(1.0), Some(2.0), None, Some(6.0)]);
    assert_close(&p, &[0.075, 0.075 + 0.7 / 6.0, 0.075, 0.075 + 0.7 * 5.0 / 6.0]);
}

#[test]
fn psc_staleness_and_coverage_enter_the_priority() {
    // No scores at all (all zero): staleness and coverage decide. Two levels, one bucket:
    // level 0 selected every iteration and has 3 episodes; level 1 was never selected.
    let d = dims(1, 2, 1);
    let mut c = new(Method::Psc, d);
    let (mut occ, mut resets) = nowhere(d);
    occ[[0, 1, 0]] = 1.0; // level 1 admitted, but nothing started there
    resets[[0, 0, 0]] = 1;
    c.observe(0, &[record(0, 0, 0), record(0, 0, 0), record(0, 0, 0)], &occ, &resets).unwrap();
    // S̃ = 0 (constant 0 at level 0, unscored level 1); a = (0, 100) → ã = (0, 1);
    // u = (1/4, 1) → ũ = (0, 1). P = (0, 0.3), p = (0.15, 0.15 + 0.7).
    assert_close(&ctx_probs(&c, 0), &[0.15, 0.85]);
}

#[test]
fn plr_table_through_observe() {
    let d = dims(1, 1, 3);
    let cfg = CurriculumConfig { plr_beta: 1.0, plr_rho: 0.1, ..config(Method::Plr) };
    let mut c = Curriculum::new(&cfg, 0.05, d, &events(), 100).unwrap();
    let mut episodes = vec![record(0, 0, 0), record(0, 0, 1), record(0, 0, 2), record(0, 0, 2)];
    for (r, gae) in episodes.iter_mut().zip([0.2, 0.9, 0.4, 0.6]) {
        r.abs_gae = Some(gae);
    }
    let (occ, resets) = everywhere(d);
    c.observe(0, &episodes, &occ, &resets).unwrap();
    // Mean |GAE| (0.2, 0.9, 0.5) → ranks (3, 1, 2) → P_S = (2, 6, 3)/11; staleness all 0 → P_C
    // uniform; P = 0.9·P_S + 0.1/3.
    let want: Vec<f64> = [2.0, 6.0, 3.0].iter().map(|h| 0.9 * h / 11.0 + 0.1 / 3.0).collect();
    assert_close(&ctx_probs(&c, 0), &want);
}

#[test]
fn lp_table_changes_at_stage_boundaries() {
    let d = dims(1, 1, 2);
    let cfg = CurriculumConfig { lp_stage_iterations: 2, lp_beta: 0.5, ..config(Method::Lp) };
    let mut c = Curriculum::new(&cfg, 0.05, d, &events(), 100).unwrap();
    let (occ, resets) = everywhere(d);
    let episodes = |r0: f32, r1: f32| {
        let mut a = record(0, 0, 0);
        a.ret = r0;
        let mut b = with_event(record(0, 0, 1), "friction", vec![0.7], None);
        b.ret = r1;
        b.score_cvar = 5.0; // LP ignores episode scores for replay
        vec![a, b]
    };
    // Stage 0 (iterations 0, 1): R_0 = (1, 1). Stage 1 (2, 3): R_1 = (2, 0.5).
    c.observe(0, &episodes(1.0, 1.0), &occ, &resets).unwrap();
    c.observe(1, &episodes(1.0, 1.0), &occ, &resets).unwrap();
    assert_close(&ctx_probs(&c, 0), &[0.5, 0.5]);
    c.observe(2, &episodes(3.0, 0.5), &occ, &resets).unwrap();
    assert_close(&ctx_probs(&c, 0), &[0.5, 0.5]);
    c.observe(3, &episodes(1.0, 0.5), &occ, &resets).unwrap();
    // LP = (2 − 1, 0.5 − 1) = (1, −0.5) → softmax(2, −1).
    let z = E * E + 1.0 / E;
    assert_close(&ctx_probs(&c, 0), &[E * E / z, 1.0 / E / z]);
    assert_eq!(c.contexts()[1].score, Some(-0.5));
    // LP replays uniformly over the filled slots.
    let plan = c.plan();
    assert_eq!(plan.evt_probs.slice(ndarray::s![0, 0, 1, 0, ..]).to_vec(), vec![0.25; 4]);
    assert_eq!(c.summary().lp_stage, 2);
}

#[test]
fn baseline_never_replays_and_stays_uniform() {
    let d = dims(1, 2, 2);
    let mut c = new(Method::Baseline, d);
    let mut r = with_event(record(0, 0, 0), "friction", vec![0.7], Some(1));
    r.score_cvar = 3.0;
    let (occ, resets) = nowhere(d);
    c.observe(0, &[r], &occ, &resets).unwrap();
    assert_eq!(c.plan(), Plan::uniform(&d));
    assert!(c.replay_candidates(5).is_empty());
    assert!(c.contexts().iter().all(|r| r.admissible && r.score.is_none()));
    assert_eq!(c.summary().replayed_fraction, Some(1.0));
}

#[test]
fn event_replay_buffers_through_observe() {
    let d = dims(1, 1, 1);
    let mut c = new(Method::Psc, d);
    let (occ, resets) = everywhere(d);
    // Six episodes into a 4-slot buffer: scores 1..=6, friction payload = score / 10.
    // The last one reused slot 2 (replayed realizations are stored again like fresh ones).
    let episodes: Vec<EpisodeRecord> = (1..=6)
        .map(|k| {
            let slot = (k == 6).then_some(2);
            let mut r = with_event(record(0, 0, 0), "friction", vec![k as f32 / 10.0], slot);
            r = with_event(r, "push", vec![k as f32, 0.0, 1.0], None);
            r.score_cvar = k as f32;
            r
        })
        .collect();
    c.observe(0, &episodes, &occ, &resets).unwrap();
    let plan = c.plan();
    // FIFO: realizations 3..=6 remain, in physical slots (5, 6, 3, 4).
    let payload: Vec<f32> = plan.evt_payload.slice(ndarray::s![0, 0, 0, 0, .., 0]).to_vec();
    assert_eq!(payload, vec![0.5, 0.6, 0.3, 0.4]);
    let probs: Vec<f32> = plan.evt_probs.slice(ndarray::s![0, 0, 0, 0, ..]).to_vec();
    assert_eq!(probs, vec![5.0 / 18.0, 6.0 / 18.0, 3.0 / 18.0, 4.0 / 18.0]);
    // The push payload (size 3 = P) is copied whole; friction (size 1) is zero-padded.
    assert_eq!(
        plan.evt_payload.slice(ndarray::s![0, 0, 0, 1, 1, ..]).to_vec(),
        vec![6.0, 0.0, 1.0]
    );
    assert_eq!(
        plan.evt_payload.slice(ndarray::s![0, 0, 0, 0, 1, ..]).to_vec(),
        vec![0.6, 0.0, 0.0]
    );
    let top = c.replay_candidates(2);
    assert_eq!(top.len(), 4); // 2 events × top 2
    assert_eq!((top[0].event.as_str(), top[0].slot, top[0].score), ("friction", 1, Some(6.0)));
    assert_eq!((top[1].slot, top[1].payload.clone()), (0, vec![0.5]));
    assert!((top[0].probability - 6.0 / 18.0).abs() < 1e-12);
    let summary = c.summary();
    assert_eq!(summary.buffered_realizations, 8);
    assert_eq!(summary.replayed_fraction, Some(1.0 / 12.0));
}

#[test]
fn reference_sampler_replays_at_the_configured_rate() {
    let d = dims(1, 2, 1);
    let mut c = new(Method::Psc, d);
    let (occ, resets) = everywhere(d);
    let episodes: Vec<EpisodeRecord> = [1.0, 3.0]
        .iter()
        .map(|&s| {
            let mut r = with_event(record(0, 0, 0), "friction", vec![s], None);
            r.score_cvar = s;
            r
        })
        .collect();
    c.observe(0, &episodes, &occ, &resets).unwrap();
    let plan = c.plan();
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let draws = 40_000;
    let mut counts = [0usize; 4];
    let mut fresh = 0;
    for _ in 0..draws {
        match sample_event(&plan, (0, 0, 0), 0, &mut rng) {
            Some(slot) => counts[slot] += 1,
            None => fresh += 1,
        }
    }
    let rate = (draws - fresh) as f64 / draws as f64;
    // Binomial sd = sqrt(0.4·0.6/40000) ≈ 0.0024; 4 sd.
    assert!((rate - 0.4).abs() < 0.01, "replay rate {rate}");
    // Slots by score 1 : 3 → 0.25 / 0.75 of the replays; never an empty slot.
    let replays = (draws - fresh) as f64;
    assert!((counts[0] as f64 / replays - 0.25).abs() < 0.015, "{counts:?}");
    assert_eq!(counts[2] + counts[3], 0);
    // An empty buffer (level 1) and the push event (never seen) always draw fresh.
    assert!((0..1000).all(|_| sample_event(&plan, (0, 1, 0), 0, &mut rng).is_none()));
    assert!((0..1000).all(|_| sample_event(&plan, (0, 0, 0), 1, &mut rng).is_none()));
}

#[test]
fn bad_records_are_rejected_with_a_clear_message_and_no_change() {
    let d = dims(2, 3, 2);
    let mut c = new(Method::Psc, d);
    let (occ, resets) = everywhere(d);
    c.observe(0, &[record(0, 0, 0)], &occ, &resets).unwrap();
    let before = serde_json::to_string(&c).unwrap();
    let mut nan = record(0, 1, 0);
    nan.score_cvar = f32::NAN;
    let mut inf = record(0, 1, 0);
    inf.ret = f32::INFINITY;
    let cases: Vec<(EpisodeRecord, &str)> = vec![
        (record(2, 0, 0), "terrain_type 2 is outside 0..2"),
        (record(0, 3, 0), "level 3 is outside 0..3"),
        (record(0, 0, 5), "bucket 5 is outside 0..2"),
        (nan, "score_cvar is NaN"),
        (inf, "return is inf"),
        (with_event(record(0, 0, 0), "gravity", vec![1.0], None), "unknown event 'gravity'"),
        (with_event(record(0, 0, 0), "push", vec![1.0], None), "payload of 1 values, expected 3"),
        (with_event(record(0, 0, 0), "friction", vec![f32::NAN], None), "non-finite payload"),
        (with_event(record(0, 0, 0), "friction", vec![0.5], Some(4)), "replay slot 4"),
    ];
    for (bad, expected) in cases {
        let err = c.observe(1, &[record(0, 0, 1), bad], &occ, &resets).expect_err(expected);
        let msg = err.to_string();
        assert!(msg.contains(expected), "{msg}");
        assert!(msg.contains("episode record 1 of iteration 1"), "{msg}");
        assert_eq!(exit_code_for(&err), EXIT_BAD_INPUT);
        assert_eq!(
            serde_json::to_string(&c).unwrap(),
            before,
            "a rejected update must not change the state"
        );
    }
    let err = c.observe(0, &[], &occ, &resets).expect_err("iteration 0 again");
    assert!(err.to_string().contains("iterations must increase"), "{err}");
    let err = c.observe(1, &[], &Array3::zeros((2, 3, 1)), &resets).expect_err("wrong shape");
    assert!(err.to_string().contains("[T, L, B]"), "{err}");
    let mut negative = occ.clone();
    negative[[1, 1, 1]] = -1.0;
    assert!(c.observe(1, &[], &negative, &resets).is_err());
    assert_eq!(exit_code_for(&c.check_record(&record(9, 0, 0)).unwrap_err()), EXIT_BAD_INPUT);
}

#[test]
fn setup_is_checked() {
    let d = dims(1, 2, 1);
    let err =
        Curriculum::new(&config(Method::Psc), 0.05, Dims { r: 8, ..d }, &events(), 1).unwrap_err();
    assert!(err.to_string().contains("event_buffer_size = 4"), "{err}");
    assert!(Curriculum::new(&config(Method::Psc), 0.0, d, &events(), 1).is_err());
    assert!(Curriculum::new(&config(Method::Psc), 0.05, Dims { p: 2, ..d }, &events(), 1).is_err());
    assert!(Curriculum::new(&config(Method::Psc), 0.05, Dims { e: 1, ..d }, &events(), 1).is_err());
    let twice = [events()[0].clone(), events()[0].clone()];
    assert!(Curriculum::new(&config(Method::Psc), 0.05, d, &twice, 1).is_err());
}

/// A few iterations with every kind of signal, for the serde tests.
fn busy_iteration(it: u64) -> Vec<EpisodeRecord> {
    (0..5u32)
        .map(|k| {
            let mut r = with_event(
                record(k % 2, k % 3, k % 2),
                "friction",
                vec![0.1 * k as f32 + 0.3],
                None,
            );
            r = with_event(r, "push", vec![0.2, -0.1 * k as f32, 1.0 / 3.0], Some(k % 4));
            r.ret = 0.37 * k as f32 + it as f32 / 7.0;
            r.score_cvar = 0.1 + 0.3 * ((k as f32) * 1.7 + it as f32).sin().abs();
            r.score_mean = r.score_cvar / 3.0;
            r.safety_return = r.score_cvar * 2.1;
            r.abs_gae = Some(1.0 / (1.0 + k as f32 + it as f32));
            r.graduated = it > 2 && k == 1;
            r.env = k;
            r
        })
        .collect()
}

#[test]
fn serde_round_trip_restores_the_state_exactly() {
    let d = dims(2, 3, 2);
    use clap::ValueEnum as _;
    for &method in Method::value_variants() {
        let cfg = CurriculumConfig { lp_stage_iterations: 2, ..config(method) };
        let mut a = Curriculum::new(&cfg, 0.05, d, &events(), 96).unwrap();
        for it in 0..4 {
            let episodes = busy_iteration(it);
            let (occ, resets) = occupancy_from_episodes(&d, &episodes);
            a.observe(it, &episodes, &occ, &resets).unwrap();
        }
        let json = serde_json::to_string(&a).unwrap();
        let mut b: Curriculum = serde_json::from_str(&json).unwrap();
        assert_eq!(a, b, "{method}");
        assert_eq!(serde_json::to_string(&b).unwrap(), json);
        for it in 4..7 {
            let episodes = busy_iteration(it);
            let (occ, resets) = occupancy_from_episodes(&d, &episodes);
            a.observe(it, &episodes, &occ, &resets).unwrap();
            b.observe(it, &episodes, &occ, &resets).unwrap();
            assert_eq!(a.plan(), b.plan(), "{method} iteration {it}");
        }
        assert_eq!(a, b);
    }
}

#[test]
fn a_state_from_before_a_config_key_gets_its_default() {
    // A checkpoint's curriculum.json written before `replay_before_graduation` existed.
    let c = new(Method::Psc, dims(1, 2, 1));
    let mut json: serde_json::Value = serde_json::to_value(&c).unwrap();
    json["config"].as_object_mut().unwrap().remove("replay_before_graduation").unwrap();
    let back: Curriculum = serde_json::from_value(json.clone()).unwrap();
    assert_eq!(back, c);
    assert!(!back.config().replay_before_graduation);
    // A wrong value is still refused.
    json["config"]["epsilon"] = "high".into();
    assert!(serde_json::from_value::<Curriculum>(json).is_err());
}

#[test]
fn inconsistent_state_is_rejected_on_load() {
    let d = dims(1, 2, 1);
    let c = new(Method::Psc, d);
    let mut json: serde_json::Value = serde_json::to_value(&c).unwrap();
    json["scores"].as_array_mut().unwrap().pop();
    let err = serde_json::from_value::<Curriculum>(json).unwrap_err();
    assert!(err.to_string().contains("corrupt checkpoint"), "{err}");
    let mut json: serde_json::Value = serde_json::to_value(&c).unwrap();
    json["version"] = 99.into();
    assert!(serde_json::from_value::<Curriculum>(json).is_err());
    let mut json: serde_json::Value = serde_json::to_value(&c).unwrap();
    json["admitted_level"][0] = 2.into();
    assert!(serde_json::from_value::<Curriculum>(json).is_err());
}

#[test]
fn occupancy_reconstruction() {
    let d = dims(1, 2, 1);
    let mut a = record(0, 1, 0);
    a.length = 30;
    let mut b = record(0, 1, 0);
    b.length = 12;
    let (occ, resets) = occupancy_from_episodes(&d, &[a, b, record(5, 0, 0)]);
    assert_eq!(occ.iter().copied().collect::<Vec<_>>(), vec![0.0, 42.0]);
    assert_eq!(resets.iter().copied().collect::<Vec<_>>(), vec![0, 2]);
}

#[test]
fn json_floats_round_trip_bit_exactly() {
    // Without serde_json's `float_roundtrip` feature this value comes back one ulp off
    // (1.9166149520438005), and a restored LP stage sum would differ from the saved one.
    let x = 1.916_614_952_043_800_3_f64;
    let back: f64 = serde_json::from_str(&serde_json::to_string(&x).unwrap()).unwrap();
    assert_eq!(back.to_bits(), x.to_bits());
}

#[test]
fn a_replayed_realization_is_rescored_in_its_slot_not_duplicated() {
    let d = dims(1, 1, 1);
    let mut c = new(Method::Psc, d);
    let (occ, resets) = everywhere(d);
    // Iteration 0: two fresh friction draws, scores 1 and 3 → slots 0, 1.
    let fresh: Vec<EpisodeRecord> = [(0.7f32, 1.0f32), (0.9, 3.0)]
        .iter()
        .map(|&(mu, score)| {
            let mut r = with_event(record(0, 0, 0), "friction", vec![mu], None);
            r.score_cvar = score;
            r
        })
        .collect();
    c.observe(0, &fresh, &occ, &resets).unwrap();
    // Iteration 1: slot 1 (μ = 0.9) is replayed twice, scores 5 and 2: it stays one slot and
    // carries the latest score; the buffer still holds 2 realizations.
    let replays: Vec<EpisodeRecord> = [5.0f32, 2.0]
        .iter()
        .map(|&score| {
            let mut r = with_event(record(0, 0, 0), "friction", vec![0.9], Some(1));
            r.score_cvar = score;
            r
        })
        .collect();
    c.observe(1, &replays, &occ, &resets).unwrap();
    let plan = c.plan();
    let payload: Vec<f32> = plan.evt_payload.slice(ndarray::s![0, 0, 0, 0, .., 0]).to_vec();
    assert_eq!(payload, vec![0.7, 0.9, 0.0, 0.0]);
    let probs: Vec<f32> = plan.evt_probs.slice(ndarray::s![0, 0, 0, 0, ..]).to_vec();
    assert_eq!(probs, vec![1.0 / 3.0, 2.0 / 3.0, 0.0, 0.0]);
    assert_eq!(c.summary().buffered_realizations, 2);
}

/// The methods are the schema's spellings of `curriculum.method` (one list of names: a variant
/// without its schema value could never be configured, a value without a variant never parse).
#[test]
fn methods_are_the_schemas_values() {
    use clap::ValueEnum;
    let spec = crate::config::schema::SCHEMA.key("curriculum.method").expect("schema entry");
    let methods: Vec<&str> = Method::value_variants().iter().map(|m| m.name()).collect();
    let values: Vec<&str> = spec.values.iter().map(String::as_str).collect();
    assert_eq!(methods, values, "Method vs config_schema.toml's curriculum.method");
}

/// docs/curriculum.md, written by hand, has a row per method in its table of what each buffers
/// (in any order).
#[test]
fn the_docs_name_every_method() {
    use clap::ValueEnum;
    let methods: Vec<&str> = Method::value_variants().iter().map(|m| m.name()).collect();
    let curriculum = std::fs::read_to_string(crate::generated::repo_file("docs/curriculum.md"))
        .expect("docs/curriculum.md");
    let rows: Vec<&str> = curriculum
        .lines()
        .filter_map(|l| l.trim_start().strip_prefix("| `")?.split_once('`').map(|(name, _)| name))
        .filter(|name| methods.contains(name))
        .collect();
    let missing: Vec<&&str> = methods.iter().filter(|m| !rows.contains(m)).collect();
    assert!(missing.is_empty(), "docs/curriculum.md has no table row for {missing:?}");
}
