//! `PythonRuntime::start` + `call_api` in-process (what `psc eval`/`report`/`terrain` use):
//! string arguments in, `json.dumps` of the result out (numpy values converted), exceptions as
//! errors with the traceback. One test: one interpreter per process.
#![cfg(feature = "python")]
#![allow(clippy::disallowed_methods, clippy::print_stdout)]

mod common;

use psc::backend::python::{PythonRuntime, RuntimeSettings};
use psc::config::{Config, Platform};

#[test]
fn call_api_round_trip() {
    let Some(venv) = common::test_venv() else { return };
    let dir = tempfile::tempdir().expect("tmp");
    let pipeline = common::write_pipeline(dir.path());
    // SAFETY: set before the interpreter starts; this test binary runs only this test.
    unsafe { std::env::set_var("PSC_JAX_PIPELINE", &pipeline) };
    let cfg = Config::from_toml_str("[runtime]\nplatform = \"cpu\"\ncompilation_cache = false\n")
        .expect("cfg");
    let settings = RuntimeSettings::new(&cfg, Some(&venv)).expect("settings");
    assert_eq!(settings.platform, Platform::Cpu);
    let rt = PythonRuntime::start(&settings).expect("start");
    let png = dir.path().join("t.png");
    let out = rt
        .call_api("render_terrain", &[&cfg.to_json().expect("json"), &png.to_string_lossy()])
        .expect("call");
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    assert_eq!(v["shape"], serde_json::json!([2, 3]));
    assert_eq!(v["max"], 0.5);
    assert!(png.is_file());
    // A second start in the same process reuses the interpreter.
    let rt2 = PythonRuntime::start(&settings).expect("restart");
    let err = rt2.call_api("render_terrain", &["not json", "x"]).expect_err("bad json");
    let msg = format!("{err:#}");
    assert!(
        msg.contains("jax_pipeline.api.render_terrain failed") && msg.contains("JSONDecodeError"),
        "{msg}"
    );
    let err = rt2.call_api("no_such_function", &[]).expect_err("missing");
    assert!(format!("{err:#}").contains("AttributeError"), "{err:#}");
    assert_eq!(std::env::var("JAX_PLATFORMS").as_deref(), Ok("cpu"));
}
