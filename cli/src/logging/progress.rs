//! What the user sees while a run trains (the single printer of the run loop).
//!
//! On a terminal: an indicatif bar with iteration, env steps/s, ETA and the key metrics (return,
//! terrain level, safety-critic loss). Otherwise (CI, Slurm, pipes): one plain line every
//! `max(1, iterations / 50)` iterations, plus the first and last. Either way the plain lines and
//! every message also go to `RUN_DIR/log.txt`. `PSC_PROGRESS=plain` forces plain lines.

use std::fs::File;
use std::io::{IsTerminal as _, Write as _};
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use indicatif::{ProgressBar, ProgressStyle};

/// Which metrics the progress display shows, found by name in the backend's metric list.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct KeyMetrics {
    /// A student's action error (`psc distill`).
    pub action_mse: Option<usize>,
    pub ret: Option<usize>,
    pub level: Option<usize>,
    /// A student's teacher probes (`teacher/terrain_level`), shown beside the student's level.
    pub teacher_level: Option<usize>,
    pub safety_loss: Option<usize>,
}

impl KeyMetrics {
    /// The key metrics by their names in the one metric list (`crate::metric_names`); those the
    /// backend does not report are left out of the display.
    pub fn find(names: &[String]) -> KeyMetrics {
        use crate::metric_names as m;
        let at = |want: &str| names.iter().position(|n| n == want);
        KeyMetrics {
            action_mse: at(m::ACTION_MSE),
            ret: at(m::EPISODE_RETURN),
            level: at(m::TERRAIN_LEVEL),
            teacher_level: at(m::TEACHER_LEVEL),
            safety_loss: at(m::SAFETY_LOSS),
        }
    }

    /// `return 3.21  level 2.10  safety loss 0.123` for the metrics present.
    pub fn describe(&self, values: &[f32]) -> String {
        let mut parts = Vec::new();
        let mut add = |label: &str, idx: Option<usize>| {
            if let Some(v) = idx.and_then(|i| values.get(i)) {
                parts.push(format!("{label} {v:.3}"));
            }
        };
        add("action mse", self.action_mse);
        add("return", self.ret);
        add("level", self.level);
        add("teacher level", self.teacher_level);
        add("safety loss", self.safety_loss);
        parts.join("  ")
    }
}

/// The run's progress display.
#[derive(Debug)]
pub struct Progress {
    bar: Option<ProgressBar>,
    log: Option<File>,
    total: u64,
    plain_every: u64,
    started: Instant,
    start_iteration: u64,
    /// When this process's first iteration ended, and its number: the ETA's rate is measured from
    /// there, since the first iteration also compiles (minutes on a cold cache).
    first_done: Option<(Instant, u64)>,
}

impl Progress {
    /// A display for iterations `start..total`; `log_txt` receives the plain lines.
    pub fn new(total: u64, start: u64, log_txt: &Path) -> anyhow::Result<Progress> {
        let log = crate::files::append_regular(log_txt)
            .with_context(|| format!("opening {}", log_txt.display()))?;
        // Under `psc sweep` stderr already is RUN_DIR/log.txt: mirroring would write every
        // line twice (sweep/exec.rs).
        let log = (!same_file_as_stderr(&log)).then_some(log);
        let plain = std::env::var("PSC_PROGRESS").is_ok_and(|v| v == "plain");
        let bar = (!plain && std::io::stderr().is_terminal()).then(|| {
            let bar = ProgressBar::new(total);
            let style = ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30.cyan/blue} {pos}/{len} it  ETA {eta}  {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar());
            bar.set_style(style);
            bar.set_position(start);
            bar.reset_eta();
            // Keep the spinner and elapsed time moving while a long step (or compilation) runs.
            bar.enable_steady_tick(Duration::from_millis(200));
            bar
        });
        Ok(Progress {
            bar,
            log,
            total,
            plain_every: (total / 50).max(1),
            started: Instant::now(),
            start_iteration: start,
            first_done: None,
        })
    }

    /// Show that `done` iterations are complete.
    pub fn update(&mut self, done: u64, env_steps: u64, steps_per_s: f64, key: &str) {
        if self.first_done.is_none() {
            self.first_done = Some((Instant::now(), done));
        }
        let eta = self.eta(done);
        let line = format!(
            "iter {done}/{}  env steps {}  {:.0} steps/s  ETA {}  {key}",
            self.total,
            human_count(env_steps),
            steps_per_s,
            human_duration(eta)
        );
        let plain_due =
            done == self.start_iteration + 1 || done == self.total || done % self.plain_every == 0;
        match &self.bar {
            Some(bar) => {
                bar.set_position(done);
                bar.set_message(format!("{steps_per_s:.0} steps/s  {key}"));
                if plain_due {
                    self.log_only(&line);
                }
            }
            None if plain_due => self.println(&line),
            None => {}
        }
    }

    /// A message for the user (above the bar, or on stderr) and for `log.txt`.
    pub fn println(&mut self, msg: &str) {
        match &self.bar {
            Some(bar) => bar.println(msg),
            None => super::stderr_line(msg),
        }
        self.log_only(msg);
    }

    /// Stop drawing the bar (leave the final state on screen).
    pub fn finish(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.abandon();
        }
    }

    /// A line for `log.txt` only (e.g. the final error, which `main` prints on stderr).
    pub fn log_only(&mut self, msg: &str) {
        if let Some(f) = &mut self.log {
            // log.txt is a convenience copy; failing to write it must not stop the run.
            if writeln!(f, "{msg}").is_err() {
                self.log = None;
            }
        }
    }

    fn eta(&self, done: u64) -> Duration {
        let remaining = self.total.saturating_sub(done);
        match self.first_done {
            // After the first iteration: the rate of the iterations since (no compilation).
            Some((at, first)) if done > first => {
                eta_at_rate(at.elapsed().as_secs_f64(), done - first, remaining)
            }
            // Only the first iteration has run: its time, compilation and all, is all there is.
            _ => eta_at_rate(
                self.started.elapsed().as_secs_f64(),
                done.saturating_sub(self.start_iteration),
                remaining,
            ),
        }
    }
}

/// `remaining` iterations at the rate of `ran` iterations in `seconds` (zero before any ran).
fn eta_at_rate(seconds: f64, ran: u64, remaining: u64) -> Duration {
    if ran == 0 {
        return Duration::ZERO;
    }
    Duration::from_secs_f64(seconds / ran as f64 * remaining as f64)
}

/// 1234 → "1.2k", 589824000 → "589.8M".
pub fn human_count(n: u64) -> String {
    match n {
        0..1_000 => n.to_string(),
        1_000..1_000_000 => format!("{:.1}k", n as f64 / 1e3),
        1_000_000..1_000_000_000 => format!("{:.1}M", n as f64 / 1e6),
        _ => format!("{:.2}G", n as f64 / 1e9),
    }
}

/// 3725 s → "1h02m", 75 s → "1m15s", 9 s → "9s".
pub fn human_duration(d: Duration) -> String {
    let s = d.as_secs();
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

/// Whether `f` is the file stderr writes to (same device and inode).
fn same_file_as_stderr(f: &File) -> bool {
    use std::os::fd::AsFd as _;
    use std::os::unix::fs::MetadataExt as _;
    let Ok(err) = std::io::stderr().as_fd().try_clone_to_owned() else { return false };
    match (File::from(err).metadata(), f.metadata()) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn eta_leaves_out_the_compiling_first_iteration() {
        assert_eq!(eta_at_rate(10.0, 0, 5), Duration::ZERO);
        assert_eq!(eta_at_rate(10.0, 4, 6), Duration::from_secs(15));
        let dir = tempfile::tempdir().unwrap();
        let mut p = Progress::new(100, 0, &dir.path().join("log.txt")).unwrap();
        // A 60-s first iteration (compilation), then 10 iterations in 1 s: 89 left at 0.1 s each.
        // (Instants a minute back: the monotonic clock has run longer than that since boot.)
        let now = Instant::now();
        p.started = now - Duration::from_secs(61);
        p.first_done = Some((now - Duration::from_secs(1), 1));
        let eta = p.eta(11).as_secs_f64();
        assert!((8.8..=9.5).contains(&eta), "{eta}");
        // Before a second iteration, the first one's time is the estimate: 61 s × 99.
        p.first_done = Some((now, 1));
        assert!(p.eta(1).as_secs_f64() > 6000.0);
    }

    #[test]
    fn finds_key_metrics() {
        let names: Vec<String> = [
            "loss/policy",
            "loss/safety",
            "episode/safety_return",
            "episode/return",
            "episode/terrain_level",
        ]
        .map(String::from)
        .to_vec();
        let k = KeyMetrics::find(&names);
        assert_eq!(
            k,
            KeyMetrics {
                action_mse: None,
                ret: Some(3),
                level: Some(4),
                teacher_level: None,
                safety_loss: Some(1)
            }
        );
        assert_eq!(
            k.describe(&[0.0, 0.25, 9.0, 3.5, 1.0]),
            "return 3.500  level 1.000  safety loss 0.250"
        );
        // Names nothing emits are not guessed at: the display leaves them out.
        let other: Vec<String> =
            ["mean_task_return", "safety_critic_loss", "terrain/level"].map(String::from).to_vec();
        assert_eq!(KeyMetrics::find(&other), KeyMetrics::default());
        // A student: its own level, and its teacher probes' beside it.
        let student: Vec<String> = [
            "distill/action_mse",
            "teacher/terrain_level",
            "episode/return",
            "episode/terrain_level",
        ]
        .map(String::from)
        .to_vec();
        let k = KeyMetrics::find(&student);
        assert_eq!(
            (k.action_mse, k.ret, k.level, k.teacher_level),
            (Some(0), Some(2), Some(3), Some(1))
        );
        assert_eq!(
            k.describe(&[0.5, 2.0, 1.0, 1.5]),
            "action mse 0.500  return 1.000  level 1.500  teacher level 2.000"
        );
    }

    #[test]
    fn human_formats() {
        assert_eq!(human_count(999), "999");
        assert_eq!(human_count(1234), "1.2k");
        assert_eq!(human_count(589_824_000), "589.8M");
        assert_eq!(human_duration(Duration::from_secs(3725)), "1h02m");
        assert_eq!(human_duration(Duration::from_secs(75)), "1m15s");
        assert_eq!(human_duration(Duration::from_secs(9)), "9s");
    }
}
