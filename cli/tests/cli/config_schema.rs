//! The config schema through the real binary (`PSC_BACKEND=fake`): bad values are refused with exit
//! 2 naming the key and nothing is written — not even by `--overwrite` of a finished run, nor by a
//! sweep, which validates every run's config before its first directory (issue 31).

use crate::common;

use common::{FakeSandbox, code, files_under, stderr};

#[test]
fn overwrite_of_a_finished_run_with_a_bad_value_exits_2_and_leaves_the_run_untouched() {
    let sb = FakeSandbox::new();
    let o = sb.cmd(&["train", "--config", "cfg.toml", "--out", "run"]).output().expect("train");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let before = files_under(&sb.path("run"), None);
    for bad in ["curriculum.plr_beta=0", "env.noise_scale=nan", "env.terrain.tile_size=0"] {
        let o = sb
            .cmd(&["train", "--config", "cfg.toml", "--out", "run", "--overwrite", "--set", bad])
            .output()
            .expect("train");
        assert_eq!(code(&o), 2, "{bad}: {}", stderr(&o));
        let key = bad.split('=').next().unwrap_or_default();
        assert!(stderr(&o).contains(key), "{bad}: {}", stderr(&o));
        assert_eq!(
            files_under(&sb.path("run"), None),
            before,
            "{bad}: the finished run was changed"
        );
    }
}

#[test]
fn bad_values_write_nothing_for_train_and_sweep() {
    let sb = FakeSandbox::new();
    for bad in [
        "env.commands.standing_fraction=1.5",
        "env.events.push_interval_s=[15, 10]",
        "ppo.learning_rate=1.0",
        "safety_critic.num_quantiles=1",
        "eval.commands=[[100, 0, 0]]",
        "env.episode_length_s=1e-9",
    ] {
        let o = sb
            .cmd(&["train", "--config", "cfg.toml", "--out", "new", "--set", bad])
            .output()
            .expect("train");
        assert_eq!(code(&o), 2, "{bad}: {}", stderr(&o));
        assert!(!sb.path("new").exists(), "{bad}: a run dir was created");
    }
    std::fs::write(
        sb.path("sweep.toml"),
        "name = \"s\"\nbase = \"cfg.toml\"\nseeds = [1, 2]\n[methods.a]\n\"curriculum.method\" = \"plr\"\n\
         [methods.b]\n\"curriculum.method\" = \"psc\"\n",
    )
    .expect("spec");
    let o = sb
        .cmd(&["sweep", "sweep.toml", "--out", "runs", "--set", "curriculum.plr_beta=0"])
        .output()
        .expect("sweep");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("curriculum.plr_beta"), "{}", stderr(&o));
    assert!(!sb.path("runs").exists(), "the sweep created directories before refusing");
}

#[test]
fn overwrite_knows_a_run_dir_by_its_manifest_not_by_file_names() {
    let sb = FakeSandbox::new();
    let app = sb.path("app");
    std::fs::create_dir_all(&app).expect("mkdir");
    std::fs::write(app.join("manifest.json"), "{\"name\": \"my web app\"}").expect("write");
    std::fs::write(app.join("config.resolved.toml"), "x = 1\n").expect("write");
    let before = files_under(&app, None);
    let o = sb
        .cmd(&["train", "--config", "cfg.toml", "--out", "app", "--overwrite"])
        .output()
        .expect("train");
    assert_eq!(code(&o), 2, "{}", stderr(&o));
    assert!(stderr(&o).contains("not a PSC run directory"), "{}", stderr(&o));
    assert_eq!(files_under(&app, None), before);
}

#[test]
fn config_explain_prints_the_schema() {
    let sb = FakeSandbox::new();
    let o = sb.cmd(&["config", "--explain", "ppo.clip"]).output().expect("explain");
    assert_eq!(code(&o), 0, "{}", stderr(&o));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("ppo.clip") && out.contains("(0, 1)") && out.contains("0.2"), "{out}");
    let o = sb.cmd(&["config", "--explain", "ppo.clipp"]).output().expect("explain");
    assert_eq!(code(&o), 2);
}
