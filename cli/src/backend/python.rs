//! The embedded Python backend — the ONLY module that uses pyo3.
//!
//! Responsibilities, in start-up order ([`PythonRuntime::start`]):
//! 1. find the virtualenv (`--venv` > `$VIRTUAL_ENV` > `./.venv`) and ask its interpreter for its
//!    version and site-packages (a subprocess: the embedded interpreter does not see a venv);
//! 2. set the JAX/XLA environment variables *before* the interpreter starts (JAX reads them at
//!    import): `JAX_PLATFORMS`, `XLA_PYTHON_CLIENT_PREALLOCATE`, `XLA_CLIENT_MEM_FRACTION`,
//!    `JAX_COMPILATION_CACHE_DIR`, `XLA_FLAGS`;
//! 3. start the interpreter (`Python::initialize`, no signal handlers), `site.addsitedir` the
//!    venv, add the repo's `jax_pipeline/` if the package is not installed;
//! 4. import `jax_pipeline.api`, refuse a different `API_VERSION` (bad input, with the fix);
//! 5. reset Python's SIGINT handler to SIG_DFL, so that the Rust handler installed afterwards
//!    (`runner::install_stop_flag`) owns Ctrl-C and Python never turns it into KeyboardInterrupt.
//!
//! Arrays cross the boundary as raw little-endian bytes: Rust hands `bytes` + shape, a small
//! Python bridge (below) wraps them with `numpy.frombuffer` and returns results as `tobytes()`
//! blobs with a JSON header (docs/architecture.md) — so the binary needs only pyo3's stable ABI
//! (abi3-py311), not the numpy C API. Every `PyErr` becomes an `anyhow::Error` carrying the
//! Python traceback in [`py_error`].
//!
//! The libpython the binary loads must be the one of the venv's base interpreter: `build.rs`
//! adds an rpath to the libpython found at build time (`PYO3_PYTHON`); elsewhere put that
//! interpreter's `lib/` on `LD_LIBRARY_PATH`. A version mismatch is detected and explained.

use std::ffi::CString;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use anyhow::Context as _;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyList, PyTuple};
use serde::Deserialize;

use crate::backend::Backend;
use crate::backend::plan_delta::EventTablesSent;
use crate::backend::wire::EventBytes;
use crate::config::{Config, Platform};
use crate::error::bad_input;
use crate::types::{Plan, Spec, StepResult};

/// How to start the interpreter: which venv, and the JAX/XLA settings of `[runtime]`.
#[derive(Debug, Clone, PartialEq)]
pub struct RuntimeSettings {
    /// The virtualenv (contains `bin/python`).
    pub venv: PathBuf,
    pub platform: Platform,
    pub preallocate: bool,
    pub mem_fraction: f64,
    /// `None`: no persistent compilation cache.
    pub cache_dir: Option<PathBuf>,
    pub xla_flags: String,
    /// Further variables for the interpreter's environment (e.g. `MUJOCO_GL` for rendering), set
    /// before it starts unless the user already set them.
    pub extra_env: Vec<(String, String)>,
}

impl RuntimeSettings {
    /// From a config's `[runtime]` section and the `--venv` flag.
    pub fn new(cfg: &Config, venv_flag: Option<&Path>) -> anyhow::Result<RuntimeSettings> {
        let rt = &cfg.runtime;
        Ok(RuntimeSettings {
            venv: find_venv(venv_flag)?,
            platform: rt.platform,
            preallocate: rt.preallocate,
            mem_fraction: rt.mem_fraction,
            cache_dir: rt.compilation_cache.then(|| compilation_cache_dir(&rt.cache_dir)),
            xla_flags: rt.xla_flags.clone(),
            extra_env: Vec::new(),
        })
    }

    /// With `MUJOCO_GL` for offscreen rendering, unless the user set it: `egl` where JAX runs on
    /// the GPU (or `auto` on a machine that shows one), `osmesa` (software) otherwise.
    pub fn with_mujoco_gl(mut self) -> RuntimeSettings {
        if std::env::var_os("MUJOCO_GL").is_none() {
            let gl = match self.platform {
                Platform::Gpu => "egl",
                Platform::Auto if gpu_visible() => "egl",
                _ => "osmesa",
            };
            self.extra_env.push(("MUJOCO_GL".to_string(), gl.to_string()));
        }
        self
    }
}

/// The venv to use: `--venv` > `$VIRTUAL_ENV` > `./.venv`. Bad input if none holds `bin/python`.
pub fn find_venv(flag: Option<&Path>) -> anyhow::Result<PathBuf> {
    let mut tried = Vec::new();
    let candidates: Vec<(String, PathBuf)> = match flag {
        Some(p) => vec![("--venv".to_string(), p.to_path_buf())],
        None => {
            let mut c = Vec::new();
            if let Ok(v) = std::env::var("VIRTUAL_ENV") {
                if !v.is_empty() {
                    c.push(("$VIRTUAL_ENV".to_string(), PathBuf::from(v)));
                }
            }
            c.push(("./.venv".to_string(), PathBuf::from(".venv")));
            c
        }
    };
    for (source, dir) in candidates {
        if dir.join("bin").join("python").exists() {
            return Ok(std::path::absolute(&dir).unwrap_or(dir));
        }
        tried.push(format!("{source} = {}", dir.display()));
    }
    Err(bad_input(format!(
        "Python environment not found; run `make venv` (or pass --venv DIR / set VIRTUAL_ENV). Tried: {}",
        tried.join(", ")
    )))
}

/// `[runtime].cache_dir` if set, else `$JAX_COMPILATION_CACHE_DIR`, else `~/.cache/psc/jax`.
fn compilation_cache_dir(configured: &str) -> PathBuf {
    if !configured.is_empty() {
        return PathBuf::from(configured);
    }
    if let Ok(dir) = std::env::var("JAX_COMPILATION_CACHE_DIR") {
        if !dir.is_empty() {
            return PathBuf::from(dir);
        }
    }
    let home = std::env::var("HOME").unwrap_or_else(|_| ".".to_string());
    PathBuf::from(home).join(".cache").join("psc").join("jax")
}

/// What the venv's own interpreter says about itself.
#[derive(Debug, Clone, Deserialize)]
struct VenvInfo {
    version: (u32, u32),
    site_dirs: Vec<String>,
    prefix: String,
}

fn query_venv(venv: &Path) -> anyhow::Result<VenvInfo> {
    let python = venv.join("bin").join("python");
    let code = "import sys, sysconfig, json; p = sysconfig.get_paths(); \
                print(json.dumps({'version': list(sys.version_info[:2]), \
                'site_dirs': list(dict.fromkeys([p['purelib'], p['platlib']])), 'prefix': sys.prefix}))";
    let out = std::process::Command::new(&python)
        .args(["-c", code])
        .output()
        .map_err(|e| bad_input(format!("cannot run {}: {e}; run `make venv`", python.display())))?;
    if !out.status.success() {
        return Err(bad_input(format!(
            "{} failed: {}; run `make venv`",
            python.display(),
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    serde_json::from_slice(&out.stdout)
        .with_context(|| format!("parsing what {} reported", python.display()))
}

/// Set a variable for the interpreter about to start.
fn set_env(key: &str, value: &str) {
    // SAFETY: called only in `PythonRuntime::start` before the interpreter (and any thread of
    // ours that reads the environment) exists; the CLI is single-threaded at that point.
    unsafe { std::env::set_var(key, value) };
}

fn remove_env(key: &str) {
    // SAFETY: as for `set_env`.
    unsafe { std::env::remove_var(key) };
}

/// The JAX/XLA environment of `s`, applied before `Python::initialize`. Variables the user set
/// explicitly are kept where the config has no opinion (`platform = "auto"`, empty `xla_flags`).
fn apply_jax_env(s: &RuntimeSettings) -> anyhow::Result<()> {
    match s.platform {
        Platform::Auto => {}
        Platform::Cpu => set_env("JAX_PLATFORMS", "cpu"),
        Platform::Gpu => set_env("JAX_PLATFORMS", "cuda"),
    }
    set_env("XLA_PYTHON_CLIENT_PREALLOCATE", if s.preallocate { "true" } else { "false" });
    // jaxlib reads XLA_CLIENT_MEM_FRACTION and still accepts the deprecated
    // XLA_PYTHON_CLIENT_MEM_FRACTION alone, but refuses the pair (and then JAX silently falls back
    // to the CPU): set the current name and remove the old one, also where the user exported it.
    set_env("XLA_CLIENT_MEM_FRACTION", &format!("{}", s.mem_fraction));
    remove_env("XLA_PYTHON_CLIENT_MEM_FRACTION");
    if let Some(dir) = &s.cache_dir {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating the JAX cache dir {}", dir.display()))?;
        set_env("JAX_COMPILATION_CACHE_DIR", &dir.to_string_lossy());
        // Cache every compiled program, including the quick ones of small CPU configs.
        if std::env::var_os("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS").is_none() {
            set_env("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0");
        }
    }
    for (key, value) in &s.extra_env {
        if std::env::var_os(key).is_none() {
            set_env(key, value);
        }
    }
    if !s.xla_flags.is_empty() {
        let existing = std::env::var("XLA_FLAGS").unwrap_or_default();
        let flags = if existing.is_empty() {
            s.xla_flags.clone()
        } else {
            format!("{existing} {}", s.xla_flags)
        };
        set_env("XLA_FLAGS", &flags);
    }
    Ok(())
}

/// Python helpers that do the numpy side of the byte-level array exchange: the package's
/// `jax_pipeline/bridge.py` (linted and tested there), compiled in, since it runs before the venv
/// is on `sys.path`.
const BRIDGE: &str = include_str!("../../../jax_pipeline/jax_pipeline/bridge.py");

/// Settings of the interpreter this process started (there is only one per process).
static STARTED: Mutex<Option<RuntimeSettings>> = Mutex::new(None);

/// The embedded interpreter with `jax_pipeline.api` imported.
pub struct PythonRuntime {
    api: Py<PyModule>,
    bridge: Py<PyModule>,
    /// The JAX backend the interpreter got.
    pub device: DeviceInfo,
}

/// `jax_pipeline.api.runtime_info()`: the JAX backend of this process.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct DeviceInfo {
    /// `cpu` or `gpu`.
    pub backend: String,
    pub devices: Vec<String>,
    pub jax_version: String,
    /// Why JAX has no GPU backend ("" when it has one).
    pub gpu_error: String,
}

impl DeviceInfo {
    /// One line for logs and the manifest: `gpu: cuda:0 NVIDIA H100 80GB HBM3 (jax 0.11.2)`.
    pub fn describe(&self) -> String {
        let first = self.devices.first().map(String::as_str).unwrap_or("no device");
        let more = if self.devices.len() > 1 {
            format!(" (+{} more)", self.devices.len() - 1)
        } else {
            String::new()
        };
        format!("{}: {first}{more} (jax {})", self.backend, self.jax_version)
    }
}

/// Whether this machine shows an NVIDIA GPU to processes (driver loaded, a device node present).
pub fn gpu_visible() -> bool {
    Path::new("/dev/nvidia0").exists()
        || std::fs::read_dir("/proc/driver/nvidia/gpus")
            .map(|mut d| d.next().is_some())
            .unwrap_or(false)
}

/// Never run silently on the wrong device: `gpu` needs JAX's GPU backend; `auto` on a machine that
/// shows a GPU that JAX could not use is an error naming JAX's reason (JAX itself would only log it
/// and fall back to the CPU). Bad input (exit 2): nothing has been written yet.
pub fn check_device(
    platform: Platform,
    device: &DeviceInfo,
    gpu_visible: bool,
) -> anyhow::Result<()> {
    let reason = if device.gpu_error.is_empty() {
        "no reason given".to_string()
    } else {
        device.gpu_error.clone()
    };
    match platform {
        Platform::Gpu if device.backend != "gpu" => Err(bad_input(format!(
            "runtime.platform = \"gpu\" but JAX has no GPU backend here (it got {}): {reason}",
            device.backend
        ))),
        Platform::Auto if gpu_visible && device.backend != "gpu" => Err(bad_input(format!(
            "this machine has an NVIDIA GPU but JAX cannot use it and would run on the {}: {reason}. \
             Install JAX's CUDA plugin in the venv (e.g. `pip install -U \"jax[cuda12]\"`), or set \
             --set runtime.platform=cpu to train on the CPU on purpose",
            device.backend
        ))),
        _ => Ok(()),
    }
}

impl std::fmt::Debug for PythonRuntime {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("PythonRuntime")
    }
}

impl PythonRuntime {
    /// Start the interpreter (once per process; later calls reuse it and must ask for the same
    /// settings) and import `jax_pipeline.api`, checking its `API_VERSION`.
    pub fn start(settings: &RuntimeSettings) -> anyhow::Result<PythonRuntime> {
        let mut started =
            STARTED.lock().map_err(|_| anyhow::anyhow!("Python start-up lock poisoned"))?;
        let info = query_venv(&settings.venv)?;
        match &*started {
            Some(first) if first != settings => {
                anyhow::bail!(
                    "Python was already started in this process with other settings ({first:?})"
                )
            }
            Some(_) => {}
            None => {
                apply_jax_env(settings)?;
                Python::initialize();
            }
        }
        let rt = Python::attach(|py| -> anyhow::Result<PythonRuntime> {
            let embedded: (u32, u32) = py_result(
                py,
                (|| -> PyResult<(u32, u32)> {
                    let v = py.import("sys")?.getattr("version_info")?;
                    Ok((v.getattr("major")?.extract()?, v.getattr("minor")?.extract()?))
                })(),
            )?;
            if embedded != info.version {
                return Err(bad_input(format!(
                    "the venv {} is Python {}.{}, but this psc embeds Python {}.{}; rebuild with \
                     `make build` (PYO3_PYTHON={}/bin/python) or put the venv's base interpreter's \
                     lib/ first on LD_LIBRARY_PATH",
                    info.prefix,
                    info.version.0,
                    info.version.1,
                    embedded.0,
                    embedded.1,
                    settings.venv.display()
                )));
            }
            let bridge = py_result(
                py,
                PyModule::from_code(py, &cstring(BRIDGE)?, c"psc_bridge.py", c"psc_bridge"),
            )?;
            let (pipeline_dir, force) = match repo_pipeline_dir() {
                Some((dir, force)) => (dir.to_string_lossy().into_owned(), force),
                None => (String::new(), false),
            };
            py_result(
                py,
                bridge
                    .getattr("setup")
                    .and_then(|f| f.call1((info.site_dirs.clone(), pipeline_dir, force))),
            )?;
            let api = py.import("jax_pipeline.api").map_err(|e| {
                bad_input(format!(
                    "cannot import jax_pipeline.api from the venv {}: {}; run `make venv`",
                    settings.venv.display(),
                    py_error(py, e)
                ))
            })?;
            let version: u32 = py_result(py, api.getattr("API_VERSION").and_then(|v| v.extract()))?;
            if version != crate::API_VERSION {
                return Err(bad_input(format!(
                    "jax_pipeline.api speaks API version {version}, this psc speaks {}; install the \
                     jax_pipeline that belongs to this psc (`make venv`) or rebuild psc (`make build`)",
                    crate::API_VERSION
                )));
            }
            let info: String = py_result(
                py,
                bridge
                    .getattr("call_api")
                    .and_then(|f| f.call1((&api, "runtime_info")))
                    .and_then(|v| v.extract()),
            )?;
            let device: DeviceInfo =
                serde_json::from_str(&info).context("parsing jax_pipeline.api.runtime_info")?;
            check_device(settings.platform, &device, gpu_visible())?;
            // After every import (importing `signal` installs Python's SIGINT handler).
            py_result(py, bridge.getattr("reset_sigint").and_then(|f| f.call0()))?;
            Ok(PythonRuntime { api: api.unbind(), bridge: bridge.unbind(), device })
        })?;
        *started = Some(settings.clone());
        Ok(rt)
    }

    /// `json.dumps(jax_pipeline.api.<name>(*args))` with string arguments, e.g.
    /// `call_api("render_terrain", &[config_json, out_png])`. Python exceptions become errors
    /// carrying the traceback.
    pub fn call_api(&self, name: &str, args: &[&str]) -> anyhow::Result<String> {
        Python::attach(|py| {
            let mut items: Vec<Py<PyAny>> = vec![
                self.api.clone_ref(py).into_any(),
                name.into_pyobject(py)?.into_any().unbind(),
            ];
            for a in args {
                items.push(a.into_pyobject(py)?.into_any().unbind());
            }
            let tuple = PyTuple::new(py, items)?;
            let out = self.bridge.bind(py).getattr("call_api")?.call1(tuple)?;
            out.extract::<String>()
        })
        .map_err(|e| Python::attach(|py| py_error(py, e)))
        .with_context(|| format!("jax_pipeline.api.{name} failed"))
    }
}

/// Python exception classes that are the user's input or set-up, not a bug: they become one
/// message without traceback. (module, class, bad input?) — bad input exits 2, the rest 1.
const USER_FACING_ERRORS: [(&str, &str, bool); 3] = [
    ("jax_pipeline.config", "ConfigError", true),
    ("jax_pipeline.learner.checkpoint", "CheckpointError", true),
    ("jax_pipeline.export.verify", "ExportVerificationError", false),
];

impl PythonRuntime {
    /// [`PythonRuntime::call_api`], except that the exceptions of [`USER_FACING_ERRORS`] become
    /// their message alone: a config/checkpoint problem (or a missing GL backend, a `ConfigError`)
    /// is bad input (exit 2); a failed export verification is a run failure (exit 1) whose message
    /// carries the numbers.
    pub fn call_api_checked(&self, name: &str, args: &[&str]) -> anyhow::Result<String> {
        let result = Python::attach(|py| -> Result<String, (Option<(String, bool)>, PyErr)> {
            let run = || -> PyResult<String> {
                let mut items: Vec<Py<PyAny>> = vec![
                    self.api.clone_ref(py).into_any(),
                    name.into_pyobject(py)?.into_any().unbind(),
                ];
                for a in args {
                    items.push(a.into_pyobject(py)?.into_any().unbind());
                }
                let tuple = PyTuple::new(py, items)?;
                self.bridge.bind(py).getattr("call_api")?.call1(tuple)?.extract::<String>()
            };
            run().map_err(|e| (user_facing(py, &e), e))
        });
        match result {
            Ok(text) => Ok(text),
            Err((Some((msg, true)), _)) => Err(bad_input(msg)),
            Err((Some((msg, false)), _)) => Err(anyhow::anyhow!(msg)),
            Err((None, e)) => Err(Python::attach(|py| py_error(py, e)))
                .with_context(|| format!("jax_pipeline.api.{name} failed")),
        }
    }
}

/// The message of `err` and whether it is bad input, if it is one of [`USER_FACING_ERRORS`].
fn user_facing(py: Python<'_>, err: &PyErr) -> Option<(String, bool)> {
    for (module, class, bad) in USER_FACING_ERRORS {
        let Ok(cls) = py.import(module).and_then(|m| m.getattr(class)) else { continue };
        if err.value(py).is_instance(&cls).unwrap_or(false) {
            return Some((err.value(py).to_string(), bad));
        }
    }
    None
}

/// `PyResult` → `anyhow::Result`, keeping the Python traceback.
fn py_result<T>(py: Python<'_>, r: PyResult<T>) -> anyhow::Result<T> {
    r.map_err(|e| py_error(py, e))
}

/// The one place a Python exception becomes a Rust error: its formatted traceback.
pub fn py_error(py: Python<'_>, err: PyErr) -> anyhow::Error {
    let formatted = (|| -> PyResult<String> {
        let tb = py.import("traceback")?;
        // (type, value, traceback): on Python 3.11 the traceback is not attached to the value.
        let lines = tb.getattr("format_exception")?.call1((
            err.get_type(py),
            err.value(py),
            err.traceback(py),
        ))?;
        let lines: Vec<String> = lines.extract()?;
        Ok(lines.concat())
    })();
    match formatted {
        Ok(text) => anyhow::anyhow!("Python error:\n{}", text.trim_end()),
        Err(_) => anyhow::anyhow!("Python error: {err}"),
    }
}

/// Whether `err` is a `jax_pipeline.config.ConfigError`.
fn is_config_error(py: Python<'_>, err: &PyErr) -> bool {
    py.import("jax_pipeline.config")
        .and_then(|m| m.getattr("ConfigError"))
        .map(|cls| err.value(py).is_instance(&cls).unwrap_or(false))
        .unwrap_or(false)
}

fn cstring(s: &str) -> anyhow::Result<CString> {
    CString::new(s).context("Python source contains a NUL byte")
}

/// The `jax_pipeline/` project dir to put on `sys.path`, and whether it takes precedence over an
/// installed package: `$PSC_JAX_PIPELINE` (precedence: a developer's override), else — only when
/// the package is not installed — the one next to the sources psc was built from, or
/// `./jax_pipeline`.
fn repo_pipeline_dir() -> Option<(PathBuf, bool)> {
    if let Ok(p) = std::env::var("PSC_JAX_PIPELINE") {
        if !p.is_empty() {
            return Some((PathBuf::from(p), true));
        }
    }
    [
        Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("jax_pipeline"),
        PathBuf::from("jax_pipeline"),
    ]
    .into_iter()
    .find(|p| p.join("jax_pipeline").join("__init__.py").is_file())
    .map(|p| (std::path::absolute(&p).unwrap_or(p), false))
}

/// `jax_pipeline.api.Session`: one training session living on the device.
pub struct PythonSession {
    session: Py<PyAny>,
    bridge: Py<PyModule>,
    spec: Spec,
    /// The event tables the session holds: a step sends only the rows that changed.
    sent: EventTablesSent,
}

impl std::fmt::Debug for PythonSession {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PythonSession").field("spec", &self.spec).finish()
    }
}

impl PythonSession {
    /// `api.Session(config_json)` and its `spec()`.
    pub fn new(rt: &PythonRuntime, cfg: &Config) -> anyhow::Result<PythonSession> {
        Self::open(rt, cfg, None)
    }

    /// `api.DistillSession(config_json, teacher_dir)`: a student run whose teacher's parameters
    /// are in `teacher_dir` (`RUN_DIR/teacher`).
    pub fn new_student(
        rt: &PythonRuntime,
        cfg: &Config,
        teacher_dir: &Path,
    ) -> anyhow::Result<PythonSession> {
        Self::open(rt, cfg, Some(teacher_dir))
    }

    fn open(
        rt: &PythonRuntime,
        cfg: &Config,
        teacher_dir: Option<&Path>,
    ) -> anyhow::Result<PythonSession> {
        let json = cfg.to_json()?;
        let (session, spec_json) = Python::attach(|py| -> anyhow::Result<(Py<PyAny>, String)> {
            let api = rt.api.bind(py);
            let created = match teacher_dir {
                None => api.getattr("Session").and_then(|cls| cls.call1((json,))),
                Some(dir) => api
                    .getattr("DistillSession")
                    .and_then(|f| f.call1((json, dir.to_string_lossy().into_owned()))),
            };
            let session = match created {
                Ok(s) => s,
                // The Python side's own config checks (jax_pipeline.config.ConfigError) are the
                // user's input, like Rust's: one message, exit 2.
                Err(e) if is_config_error(py, &e) => {
                    return Err(bad_input(format!("invalid config: {}", e.value(py))));
                }
                Err(e) => {
                    return Err(py_error(py, e).context("creating the jax_pipeline.api session"));
                }
            };
            let spec = rt.bridge.bind(py).getattr("spec_json").and_then(|f| f.call1((&session,)));
            let spec: String =
                py_result(py, spec.and_then(|s| s.extract())).context("Session.spec()")?;
            Ok((session.unbind(), spec))
        })?;
        let mut spec: Spec = serde_json::from_str(&spec_json)
            .with_context(|| format!("Session.spec() returned {spec_json}"))?;
        spec.device = rt.device.describe();
        Ok(PythonSession {
            session,
            bridge: rt.bridge.clone_ref_attached(),
            spec,
            sent: EventTablesSent::default(),
        })
    }

    /// A session that replays `batches` (`jax_pipeline.bench_rust_side.ReplaySession`) through
    /// the real interpreter and bridge: the rust-side benchmark's transfer (`psc bench-rust-side`).
    pub fn replay(
        rt: &PythonRuntime,
        spec: Spec,
        batches: &[crate::backend::synthetic::WireBatch],
        step_seconds: f64,
    ) -> anyhow::Result<PythonSession> {
        let spec_json = serde_json::to_string(&spec)?;
        let session = Python::attach(|py| -> PyResult<Py<PyAny>> {
            let items: Vec<(String, Vec<Bound<'_, PyBytes>>)> = batches
                .iter()
                .map(|b| (b.header.clone(), b.blobs.iter().map(|x| PyBytes::new(py, x)).collect()))
                .collect();
            let cls = py.import("jax_pipeline.bench_rust_side")?.getattr("ReplaySession")?;
            Ok(cls.call1((spec_json, items, step_seconds))?.unbind())
        })
        .map_err(|e| Python::attach(|py| py_error(py, e)))
        .context("creating jax_pipeline.bench_rust_side.ReplaySession")?;
        Ok(PythonSession {
            session,
            bridge: rt.bridge.clone_ref_attached(),
            spec,
            sent: EventTablesSent::default(),
        })
    }

    fn call_path(&self, method: &str, dir: &Path) -> anyhow::Result<()> {
        let path = dir.to_string_lossy().into_owned();
        Python::attach(|py| self.session.bind(py).call_method1(method, (path,)).map(|_| ()))
            .map_err(|e| Python::attach(|py| py_error(py, e)))
            .with_context(|| format!("Session.{method}({})", dir.display()))
    }
}

/// `clone_ref` without holding a `Python` token at the call site.
trait CloneRefAttached {
    fn clone_ref_attached(&self) -> Self;
}

impl<T> CloneRefAttached for Py<T> {
    fn clone_ref_attached(&self) -> Self {
        Python::attach(|py| self.clone_ref(py))
    }
}

impl Backend for PythonSession {
    fn spec(&self) -> &Spec {
        &self.spec
    }

    fn step(&mut self, plan: &Plan) -> anyhow::Result<StepResult> {
        let d = self.spec.dims;
        let bytes = crate::backend::wire::plan_bytes(plan, &mut self.sent);
        let called = Python::attach(|py| -> PyResult<(String, Vec<Vec<u8>>)> {
            let evt = match &bytes.events {
                EventBytes::Whole { payload, probs } => (
                    "whole",
                    PyBytes::new(py, payload),
                    plan.evt_payload.shape().to_vec(),
                    PyBytes::new(py, probs),
                    plan.evt_probs.shape().to_vec(),
                )
                    .into_pyobject(py)?
                    .into_any(),
                EventBytes::Rows { contexts, rows, payload, probs } => (
                    "rows",
                    PyBytes::new(py, contexts),
                    PyBytes::new(py, payload),
                    vec![*rows, d.e, d.r, d.p],
                    PyBytes::new(py, probs),
                    vec![*rows, d.e, d.r],
                )
                    .into_pyobject(py)?
                    .into_any(),
            };
            let args = (
                self.session.bind(py),
                PyBytes::new(py, &bytes.ctx),
                plan.ctx_probs.shape().to_vec(),
                evt,
                plan.evt_replay_prob,
            );
            let out = self.bridge.bind(py).getattr("step")?.call1(args)?;
            let header: String = out.get_item(0)?.extract()?;
            let list = out.get_item(1)?.cast_into::<PyList>()?;
            let mut blobs = Vec::with_capacity(list.len());
            for item in list.iter() {
                blobs.push(item.cast::<PyBytes>()?.as_bytes().to_vec());
            }
            Ok((header, blobs))
        });
        if called.is_err() {
            self.sent.forget(); // what the session holds is unknown now
        }
        let (header, blobs) =
            called.map_err(|e| Python::attach(|py| py_error(py, e))).context("Session.step")?;
        crate::backend::wire::step_result(&self.spec, &header, &blobs)
    }

    fn save(&mut self, dir: &Path) -> anyhow::Result<()> {
        self.call_path("save", dir)
    }

    fn restore(&mut self, dir: &Path) -> anyhow::Result<()> {
        self.call_path("restore", dir)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn settings(platform: Platform) -> RuntimeSettings {
        RuntimeSettings {
            venv: PathBuf::from("/nonexistent"),
            platform,
            preallocate: false,
            mem_fraction: 0.6,
            cache_dir: None,
            xla_flags: String::new(),
            extra_env: Vec::new(),
        }
    }

    /// jaxlib's CUDA plugin raises on XLA_CLIENT_MEM_FRACTION together with the deprecated
    /// XLA_PYTHON_CLIENT_MEM_FRACTION and JAX then falls back to the CPU: only the first may be set,
    /// also where the user exported the old one. (The only test touching these variables.)
    #[test]
    fn jax_env_sets_one_memory_fraction_variable() {
        set_env("XLA_PYTHON_CLIENT_MEM_FRACTION", "0.9");
        apply_jax_env(&settings(Platform::Gpu)).unwrap();
        assert_eq!(std::env::var("XLA_CLIENT_MEM_FRACTION").as_deref(), Ok("0.6"));
        assert!(std::env::var_os("XLA_PYTHON_CLIENT_MEM_FRACTION").is_none());
        assert_eq!(std::env::var("XLA_PYTHON_CLIENT_PREALLOCATE").as_deref(), Ok("false"));
        assert_eq!(std::env::var("JAX_PLATFORMS").as_deref(), Ok("cuda"));
    }

    fn device(backend: &str, gpu_error: &str) -> DeviceInfo {
        DeviceInfo {
            backend: backend.into(),
            devices: vec![format!("{backend}:0")],
            jax_version: "0.11.2".into(),
            gpu_error: gpu_error.into(),
        }
    }

    #[test]
    fn device_check_refuses_a_silent_cpu_fallback() {
        let cpu =
            device("cpu", "ValueError: XLA_CLIENT_MEM_FRACTION is specified together with ...");
        let gpu = device("gpu", "");
        // auto on a GPU machine whose GPU JAX cannot use: an error that carries JAX's reason
        let err = check_device(Platform::Auto, &cpu, true).unwrap_err();
        assert_eq!(crate::error::exit_code_for(&err), crate::error::EXIT_BAD_INPUT);
        assert!(
            format!("{err:#}").contains("XLA_CLIENT_MEM_FRACTION is specified together"),
            "{err:#}"
        );
        // gpu without a GPU backend: an error, on any machine
        assert!(check_device(Platform::Gpu, &cpu, false).is_err());
        assert!(check_device(Platform::Gpu, &cpu, true).is_err());
        // what is fine
        check_device(Platform::Auto, &cpu, false).unwrap();
        check_device(Platform::Auto, &gpu, true).unwrap();
        check_device(Platform::Cpu, &cpu, true).unwrap();
        check_device(Platform::Gpu, &gpu, true).unwrap();
        assert_eq!(gpu.describe(), "gpu: gpu:0 (jax 0.11.2)");
    }
}
