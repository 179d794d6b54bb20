//! The `cli/tests` suites as one test crate: one link and one unit beside the library's own
//! unit-test harness, which cargo then builds at the same time (as twelve crates the harness
//! waited for the others and built alone; CHANGELOG.md "`cli/tests` is one test crate").
//! `python_call_api.rs` stays its own crate: it sets process environment variables before
//! starting its interpreter.

// The tests read their fixtures and psc's outputs directly (clippy.toml is for the crate's readers).
#![allow(clippy::disallowed_methods, clippy::print_stdout)]

#[path = "../common/mod.rs"]
mod common;

mod config_schema;
mod curriculum_properties;
mod curriculum_replay;
mod curriculum_scale;
mod episodes_zst;
mod eval_cli;
mod module_graph;
mod python_backend;
mod report_tables;
mod robustness;
mod run_loop;
mod sweep_fake;
