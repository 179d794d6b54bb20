//! Cost of the curriculum at paper scale (20 types × 10 levels × 3 buckets, 4 events × 64 slots,
//! P = 9, every buffer full). Ignored by default (timing, release build):
//! `cargo test --release --no-default-features --test curriculum_scale -- --ignored --nocapture`
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::time::Instant;

use ndarray::Array3;
use psc::curriculum::{Curriculum, CurriculumConfig, Method, allocation_row};
use psc::types::{Dims, EpisodeRecord, EventRealization, EventSpec};

fn episodes(d: &Dims, events: &[EventSpec], iteration: u64, n: usize) -> Vec<EpisodeRecord> {
    (0..n)
        .map(|k| {
            let ctx = (k * 7919 + iteration as usize * 104_729) % d.num_contexts();
            let x = ((k as f32) * 0.37 + iteration as f32).sin().abs();
            let events: BTreeMap<String, EventRealization> = events
                .iter()
                .map(|e| {
                    let payload = (0..e.payload_size).map(|j| x + j as f32).collect();
                    (
                        e.name.clone(),
                        EventRealization { payload, replayed_slot: (k % 3 == 0).then_some(1) },
                    )
                })
                .collect();
            EpisodeRecord {
                iteration,
                env: k as u32,
                terrain_type: (ctx / (d.l * d.b)) as u32,
                level: ((ctx / d.b) % d.l) as u32,
                bucket: (ctx % d.b) as u32,
                length: 1000,
                ret: 10.0 * x,
                safety_return: 3.0 * x,
                score_cvar: x,
                score_mean: x / 2.0,
                abs_gae: Some(1.0 - x),
                action_mse: None,
                graduated: true,
                events,
                carried: BTreeMap::new(),
            }
        })
        .collect()
}

#[test]
#[ignore = "timing at paper scale; run in release with --ignored --nocapture"]
fn paper_scale_costs() {
    let d = Dims { t: 20, l: 10, b: 3, e: 4, r: 64, p: 9 };
    let events: Vec<EventSpec> = [("friction", 1), ("base_mass", 1), ("base_com", 3), ("push", 9)]
        .iter()
        .map(|(n, s)| EventSpec { name: n.to_string(), payload_size: *s })
        .collect();
    let occ = Array3::from_elem((d.t, d.l, d.b), 327.68f32);
    let resets = Array3::from_elem((d.t, d.l, d.b), 1);
    use clap::ValueEnum as _;
    for &method in Method::value_variants() {
        let cfg = CurriculumConfig { method, ..CurriculumConfig::default() };
        let mut c = Curriculum::new(&cfg, 0.05, d, &events, 196_608).unwrap();
        // Fill every score ring (128) and event ring (64): 600 contexts × 128 episodes.
        for it in 0..100 {
            c.observe(it, &episodes(&d, &events, it, 800), &occ, &resets).unwrap();
        }
        let records = episodes(&d, &events, 100, 200);
        let t = Instant::now();
        c.observe(100, &records, &occ, &resets).unwrap();
        let observe = t.elapsed();
        let t = Instant::now();
        let plan = c.plan();
        let plan_time = t.elapsed();
        let t = Instant::now();
        let json = serde_json::to_string(&c).unwrap();
        let save = t.elapsed();
        let t = Instant::now();
        let back: Curriculum = serde_json::from_str(&json).unwrap();
        let load = t.elapsed();
        assert_eq!(back.plan(), plan);
        let t = Instant::now();
        let row = serde_json::to_string(&allocation_row(100, &occ)).unwrap();
        let alloc = t.elapsed();
        println!(
            "{method:>14}: observe(200 episodes) {:>7.2} ms  plan {:>7.2} ms  state {:>5.1} MB  save {:>6.1} ms  \
             load {:>6.1} ms  allocation row {:>5.2} ms ({} bytes)",
            observe.as_secs_f64() * 1e3,
            plan_time.as_secs_f64() * 1e3,
            json.len() as f64 / 1e6,
            save.as_secs_f64() * 1e3,
            load.as_secs_f64() * 1e3,
            alloc.as_secs_f64() * 1e3,
            row.len()
        );
    }
}
