//! What the sweep shows while it runs, and the one place that prints for it.
//!
//! On a terminal: an indicatif `MultiProgress` with an overall line (runs done / running / failed)
//! and one line per running run with its current iteration, read from the tail of the child's
//! `RUN_DIR/metrics.jsonl` (falling back to `manifest.json`). Without a terminal (CI, Slurm,
//! pipes) the bars are hidden and each start/finish is printed as a plain line instead, so logs
//! stay readable. Results (plan tables, the end summary) go to stdout, status lines to stderr.

use std::io::{Read, Seek, SeekFrom};
use std::path::Path;
use std::time::Duration;

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};

/// The sweep's printer: the only code that writes to the terminal during a sweep.
pub struct Printer {
    multi: MultiProgress,
    overall: Option<ProgressBar>,
    visible: bool,
}

impl Printer {
    /// Bars only when stderr is a terminal.
    pub fn new() -> Printer {
        let target = ProgressDrawTarget::stderr_with_hz(4);
        let visible = !target.is_hidden();
        Printer { multi: MultiProgress::with_draw_target(target), overall: None, visible }
    }

    /// A status line (stderr), printed above the bars.
    pub fn status(&self, line: &str) {
        if self.visible {
            let _ = self.multi.println(line);
        } else {
            crate::logging::stderr_line(line);
        }
    }

    /// A result line (stdout). A closed stdout (`| head`) is not an error worth a panic.
    pub fn result(&self, text: &str) {
        let print = || {
            use std::io::Write as _;
            let _ = writeln!(std::io::stdout(), "{text}");
        };
        if self.visible { self.multi.suspend(print) } else { print() }
    }

    /// Start the overall bar for `total` runs.
    pub fn start_overall(&mut self, total: u64) {
        if !self.visible {
            return;
        }
        let bar = self.multi.add(ProgressBar::new(total));
        bar.set_style(
            ProgressStyle::with_template("{prefix:.bold} [{bar:30}] {pos}/{len} runs  {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
        );
        bar.set_prefix("sweep");
        self.overall = Some(bar);
    }

    /// Update the overall line.
    pub fn set_counts(&self, finished: u64, done: usize, running: usize, failed: usize) {
        if let Some(bar) = &self.overall {
            bar.set_position(finished);
            bar.set_message(format!("done {done} · running {running} · failed {failed}"));
        }
    }

    /// A line for one running run (hidden without a terminal).
    pub fn run_bar(&self, name: &str, iterations: u64) -> RunBar {
        let bar = if self.visible {
            let bar = self.multi.add(ProgressBar::new(iterations));
            bar.set_style(
                ProgressStyle::with_template("  {prefix:<28} [{bar:20}] {pos}/{len} it.  {msg}")
                    .unwrap_or_else(|_| ProgressStyle::default_bar())
                    .progress_chars("=> "),
            );
            bar.set_prefix(name.to_string());
            bar.enable_steady_tick(Duration::from_millis(500));
            Some(bar)
        } else {
            None
        };
        RunBar { bar }
    }

    /// Remove the bars (before the end summary).
    pub fn finish(&self) {
        if let Some(bar) = &self.overall {
            bar.finish_and_clear();
        }
        let _ = self.multi.clear();
    }
}

impl Default for Printer {
    fn default() -> Self {
        Printer::new()
    }
}

/// The line of one running run.
pub struct RunBar {
    bar: Option<ProgressBar>,
}

impl RunBar {
    pub fn update(&self, iteration: Option<u64>, msg: &str) {
        if let Some(bar) = &self.bar {
            if let Some(it) = iteration {
                bar.set_position(it);
            }
            bar.set_message(msg.to_string());
        }
    }
}

impl Drop for RunBar {
    fn drop(&mut self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

/// Iterations completed by a running run: the `iteration` of the last complete line of
/// `metrics.jsonl` (0-based, so +1), else `manifest.json`'s count.
pub fn current_iteration(run_dir: &Path) -> Option<u64> {
    last_jsonl_value(&run_dir.join("metrics.jsonl"))
        .and_then(|v| v.get("iteration").and_then(serde_json::Value::as_u64))
        .map(|i| i + 1)
        .or_else(|| crate::sweep::status::manifest_iteration(run_dir))
}

/// The last complete JSON line of a JSON-lines file, reading only its tail.
pub fn last_jsonl_value(path: &Path) -> Option<serde_json::Value> {
    let mut f = crate::files::open_regular(path).ok()?;
    let len = f.metadata().ok()?.len();
    let start = len.saturating_sub(64 * 1024);
    f.seek(SeekFrom::Start(start)).ok()?;
    let mut buf = String::new();
    f.read_to_string(&mut buf).ok()?;
    // Only lines terminated by '\n' are complete (a writer may be half-way through the last one).
    let complete = &buf[..buf.rfind('\n')?];
    complete
        .lines()
        .rev()
        .filter(|l| !l.trim().is_empty())
        .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_last_complete_metrics_line() {
        let d = tempfile::tempdir().unwrap();
        assert_eq!(current_iteration(d.path()), None);
        std::fs::write(d.path().join("manifest.json"), r#"{"iteration": 3}"#).unwrap();
        assert_eq!(current_iteration(d.path()), Some(3));
        std::fs::write(
            d.path().join("metrics.jsonl"),
            "{\"iteration\": 0}\n{\"iteration\": 4}\n{\"iteration\": 5, \"lo",
        )
        .unwrap();
        assert_eq!(current_iteration(d.path()), Some(5));
    }
}
