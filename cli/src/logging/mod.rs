//! Everything a run writes while it trains: `metrics.jsonl`, `episodes.jsonl`, `allocation.jsonl`,
//! TensorBoard scalars, and the progress shown to the user (bar on a TTY, plain lines otherwise,
//! mirrored into `log.txt`). Formats are documented in docs/runs.md.
//!
//! Every JSONL line carries an `iteration` field and is flushed as it is written (the episode
//! log's a thread encodes, and they are appended an iteration at a time: [`EpisodeLog`]), so a killed run
//! leaves whole lines (plus at most one partial last line), and [`truncate_jsonl`] can cut a log
//! back to a checkpoint on resume.
//!
//! `episodes.jsonl.zst` (`run.episode_log_format = "jsonl.zst"`, [`ZstdJsonlWriter`]) holds the
//! same lines as a sequence of independent zstd frames: one frame is finished and fsynced at every
//! log sync (before every checkpoint), so a kill leaves whole frames plus at most one torn last
//! frame, and [`truncate_jsonl_zst`] cuts it back like the plain log.

use std::fs::File;
use std::io::{BufWriter, Read as _, Write as _};
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use serde::Serialize;
use serde::ser::SerializeMap as _;

use crate::config::EpisodeLogFormat;

pub mod progress;
pub mod tensorboard;

/// Write one line to stderr without ever failing: a closed pipe (`psc … | tee log` after tee died,
/// `| head`) or a full device must not stop a run before its checkpoint. After the first failed
/// write nothing more is attempted (log.txt keeps the lines).
pub fn stderr_line(msg: &str) {
    use std::sync::atomic::{AtomicBool, Ordering};
    static BROKEN: AtomicBool = AtomicBool::new(false);
    if BROKEN.load(Ordering::Relaxed) {
        return;
    }
    let mut err = std::io::stderr().lock();
    if writeln!(err, "{msg}").and_then(|()| err.flush()).is_err() {
        BROKEN.store(true, Ordering::Relaxed);
    }
}

/// Write a command's result (a table, JSON, a config) to stdout — every result psc prints goes
/// through here (`clippy::print_stdout` is denied elsewhere). A broken pipe (`psc info RUN | head
/// -1`) is [`crate::error::StdoutClosed`]: exit 141 without a message or a panic; any other write
/// error is an error of its own. (A stdout closed outright, `>&-`, is /dev/null to a Rust
/// program: its output is dropped.)
pub fn stdout(text: &str) -> anyhow::Result<()> {
    let mut out = std::io::stdout().lock();
    match out.write_all(text.as_bytes()).and_then(|()| out.flush()) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => {
            Err(anyhow::Error::new(crate::error::StdoutClosed))
        }
        Err(e) => Err(anyhow::Error::new(e).context("writing to stdout")),
    }
}

/// [`stdout`] of `text` and a newline.
pub fn stdout_line(text: &str) -> anyhow::Result<()> {
    stdout(&format!("{text}\n"))
}

/// Appends one JSON object per line and flushes each line.
#[derive(Debug)]
pub struct JsonlWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl JsonlWriter {
    /// Open `path` for appending (created if missing).
    pub fn append(path: &Path) -> anyhow::Result<JsonlWriter> {
        let file = crate::files::append_regular(path)
            .with_context(|| format!("opening {}", path.display()))?;
        Ok(JsonlWriter { path: path.to_path_buf(), out: BufWriter::new(file) })
    }

    /// Write one line.
    pub fn write<T: Serialize>(&mut self, value: &T) -> anyhow::Result<()> {
        serde_json::to_writer(&mut self.out, value)
            .with_context(|| format!("writing {}", self.path.display()))?;
        self.out.write_all(b"\n").with_context(|| format!("writing {}", self.path.display()))?;
        self.out.flush().with_context(|| format!("writing {}", self.path.display()))
    }

    /// Make what was written durable (before a checkpoint points past it).
    pub fn sync(&mut self) -> anyhow::Result<()> {
        self.out.flush().with_context(|| format!("writing {}", self.path.display()))?;
        self.out.get_ref().sync_data().with_context(|| format!("syncing {}", self.path.display()))
    }
}

/// Appends JSON lines to `episodes.jsonl.zst` as a sequence of independent zstd frames: a frame
/// is started at the first line after a sync and finished (then fsynced) by [`Self::sync`], so
/// everything before a sync is in complete frames and a kill can tear only the frame after it.
/// Lines are not flushed one by one (that would cost the compression): between syncs they reach
/// the file a compressed block at a time. Dropping the writer finishes an open frame (best effort:
/// a run that stops on an error keeps its last lines).
pub struct ZstdJsonlWriter {
    path: PathBuf,
    /// The file between frames (None while a frame is open, or after a failed finish).
    file: Option<File>,
    /// The frame being written since the last sync.
    frame: Option<zstd::stream::write::Encoder<'static, File>>,
    line: Vec<u8>,
}

impl std::fmt::Debug for ZstdJsonlWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZstdJsonlWriter")
            .field("path", &self.path)
            .field("frame_open", &self.frame.is_some())
            .finish()
    }
}

impl ZstdJsonlWriter {
    /// Open `path` for appending frames (created if missing).
    pub fn append(path: &Path) -> anyhow::Result<ZstdJsonlWriter> {
        let file = crate::files::append_regular(path)
            .with_context(|| format!("opening {}", path.display()))?;
        Ok(ZstdJsonlWriter {
            path: path.to_path_buf(),
            file: Some(file),
            frame: None,
            line: Vec::new(),
        })
    }

    fn broken(&self) -> anyhow::Error {
        anyhow::anyhow!("{}: not writable after an earlier error", self.path.display())
    }

    /// Write one line into the open frame (starting one if none is).
    pub fn write<T: Serialize>(&mut self, value: &T) -> anyhow::Result<()> {
        self.line.clear();
        serde_json::to_writer(&mut self.line, value)
            .with_context(|| format!("writing {}", self.path.display()))?;
        self.line.push(b'\n');
        if self.frame.is_none() {
            let file = self.file.take().ok_or_else(|| self.broken())?;
            let enc = frame_encoder(file)
                .with_context(|| format!("starting a zstd frame in {}", self.path.display()))?;
            self.frame = Some(enc);
        }
        let enc = self.frame.as_mut().ok_or_else(|| anyhow::anyhow!("no open frame"))?;
        enc.write_all(&self.line).with_context(|| format!("writing {}", self.path.display()))
    }

    /// Finish the open frame (if any) and fsync: what was written is durable and decodes.
    pub fn sync(&mut self) -> anyhow::Result<()> {
        if let Some(enc) = self.frame.take() {
            let file = enc
                .finish()
                .with_context(|| format!("finishing a zstd frame in {}", self.path.display()))?;
            self.file = Some(file);
        }
        let file = self.file.as_ref().ok_or_else(|| self.broken())?;
        file.sync_data().with_context(|| format!("syncing {}", self.path.display()))
    }
}

impl Drop for ZstdJsonlWriter {
    fn drop(&mut self) {
        if let Some(enc) = self.frame.take() {
            let _ = enc.finish();
        }
    }
}

/// The episode log in the run's format (`run.episode_log_format`): the inline writers, which the
/// run loop's [`EpisodeLog`] reproduces byte for byte (a test compares them).
#[cfg(test)]
#[derive(Debug)]
enum EpisodeWriter {
    Plain(JsonlWriter),
    Zstd(ZstdJsonlWriter),
}

#[cfg(test)]
impl EpisodeWriter {
    fn append(path: &Path, format: EpisodeLogFormat) -> anyhow::Result<EpisodeWriter> {
        Ok(match format {
            EpisodeLogFormat::Jsonl => EpisodeWriter::Plain(JsonlWriter::append(path)?),
            EpisodeLogFormat::JsonlZst => EpisodeWriter::Zstd(ZstdJsonlWriter::append(path)?),
        })
    }
    fn sync(&mut self) -> anyhow::Result<()> {
        match self {
            EpisodeWriter::Plain(w) => w.sync(),
            EpisodeWriter::Zstd(w) => w.sync(),
        }
    }
}

/// What the run loop asks of the episode log's encoding thread; each job is answered with the
/// bytes to append to the file.
enum EpisodeJob {
    /// One iteration's records, as lines (zstd: the compressed output they produced so far).
    Encode(Vec<crate::types::EpisodeRecord>),
    /// zstd: finish the open frame (nothing for the plain log).
    Finish,
}

/// Turns records into the log's bytes on the encoding thread: lines, or a zstd frame over them.
struct EpisodeEncoder {
    zstd: bool,
    frame: Option<zstd::stream::write::Encoder<'static, Vec<u8>>>,
}

impl EpisodeEncoder {
    fn encode(&mut self, records: &[crate::types::EpisodeRecord]) -> anyhow::Result<Vec<u8>> {
        let mut lines = Vec::with_capacity(records.len() * 700);
        for r in records {
            serde_json::to_writer(&mut lines, r)?;
            lines.push(b'\n');
        }
        if !self.zstd {
            return Ok(lines);
        }
        if records.is_empty() {
            return Ok(Vec::new());
        }
        let enc = match &mut self.frame {
            Some(enc) => enc,
            frame => frame.insert(frame_encoder(Vec::new()).context("starting a zstd frame")?),
        };
        enc.write_all(&lines).context("compressing")?;
        Ok(std::mem::take(enc.get_mut()))
    }

    fn finish(&mut self) -> anyhow::Result<Vec<u8>> {
        match self.frame.take() {
            Some(enc) => enc.finish().context("finishing a zstd frame"),
            None => Ok(Vec::new()),
        }
    }
}

/// The episode log. At 9,000 episodes an iteration its lines are 6 MB, most of the run loop's own
/// time when serialized (and compressed) inline (docs/perf_rust_side.md): a thread of its own
/// encodes each iteration's records while the next iteration runs, and the run loop appends the
/// bytes at its next write or sync. Every file-system call stays on the loop's thread, in a fixed
/// order (tests/test_fault_injection.py kills and fails each one), and the file's bytes are exactly
/// those of writing each line as it comes (`episodes.jsonl`: flushed per iteration rather than per
/// line; `.zst`: one frame per log sync, as [`ZstdJsonlWriter`] writes). Dropping the log appends
/// what was handed over (and finishes the open frame), best effort.
struct EpisodeLog {
    path: PathBuf,
    file: File,
    jobs: Option<std::sync::mpsc::Sender<EpisodeJob>>,
    done: std::sync::mpsc::Receiver<anyhow::Result<Vec<u8>>>,
    /// Jobs handed over whose bytes are not yet in the file.
    pending: usize,
    thread: Option<std::thread::JoinHandle<()>>,
    /// After a failed write nothing more is written.
    broken: bool,
}

impl std::fmt::Debug for EpisodeLog {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EpisodeLog").field("path", &self.path).finish()
    }
}

impl EpisodeLog {
    fn open(path: &Path, format: EpisodeLogFormat) -> anyhow::Result<EpisodeLog> {
        let file = crate::files::append_regular(path)
            .with_context(|| format!("opening {}", path.display()))?;
        let (jobs, queue) = std::sync::mpsc::channel::<EpisodeJob>();
        let (answers, done) = std::sync::mpsc::channel();
        let mut encoder =
            EpisodeEncoder { zstd: format == EpisodeLogFormat::JsonlZst, frame: None };
        let thread = std::thread::Builder::new()
            .name("psc-episode-log".to_string())
            .spawn(move || {
                for job in queue {
                    let bytes = match job {
                        EpisodeJob::Encode(records) => encoder.encode(&records),
                        EpisodeJob::Finish => encoder.finish(),
                    };
                    if answers.send(bytes).is_err() {
                        break;
                    }
                }
            })
            .with_context(|| format!("starting the thread that encodes {}", path.display()))?;
        Ok(EpisodeLog {
            path: path.to_path_buf(),
            file,
            jobs: Some(jobs),
            done,
            pending: 0,
            thread: Some(thread),
            broken: false,
        })
    }

    fn broken(&self) -> anyhow::Error {
        anyhow::anyhow!("{}: not writable after an earlier error", self.path.display())
    }

    fn send(&mut self, job: EpisodeJob) -> anyhow::Result<()> {
        let gone = || anyhow::anyhow!("{}: the episode log's thread stopped", self.path.display());
        self.jobs.as_ref().ok_or_else(gone)?.send(job).map_err(|_| gone())?;
        self.pending += 1;
        Ok(())
    }

    /// Append the bytes of every job handed over (waiting for the thread).
    fn drain(&mut self) -> anyhow::Result<()> {
        if self.broken {
            return Err(self.broken());
        }
        while self.pending > 0 {
            let what = || format!("writing {}", self.path.display());
            let bytes = self
                .done
                .recv()
                .map_err(|_| anyhow::anyhow!("the episode log's thread stopped"))
                .and_then(|b| b)
                .with_context(what);
            self.pending -= 1;
            let written = bytes.and_then(|b| (&self.file).write_all(&b).with_context(what));
            if written.is_err() {
                self.broken = true;
            }
            written?;
        }
        Ok(())
    }

    /// Append the last iteration's lines, then hand this one's over.
    fn write(&mut self, records: Vec<crate::types::EpisodeRecord>) -> anyhow::Result<()> {
        self.drain()?;
        self.send(EpisodeJob::Encode(records))
    }

    /// Append everything handed over (finishing the open zstd frame), then fsync.
    fn sync(&mut self) -> anyhow::Result<()> {
        self.send(EpisodeJob::Finish)?;
        self.drain()?;
        self.file.sync_data().with_context(|| format!("syncing {}", self.path.display()))
    }
}

impl Drop for EpisodeLog {
    fn drop(&mut self) {
        if !self.broken && self.send(EpisodeJob::Finish).is_ok() {
            let _ = self.drain();
        }
        self.jobs = None; // the thread's queue ends
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Cut the episode log of format `format` at `path` back to the iterations before
/// `next_iteration` ([`truncate_jsonl`] / [`truncate_jsonl_zst`]; a missing file is fine).
pub fn truncate_episodes(
    path: &Path,
    format: EpisodeLogFormat,
    next_iteration: u64,
) -> anyhow::Result<usize> {
    let cut = plan_episodes_cut(path, format, next_iteration)?;
    cut.apply()
}

fn plan_episodes_cut(
    path: &Path,
    format: EpisodeLogFormat,
    next_iteration: u64,
) -> anyhow::Result<LogCut> {
    match format {
        EpisodeLogFormat::Jsonl => plan_cut(path, next_iteration, Coverage::Ordered, true, false),
        EpisodeLogFormat::JsonlZst => plan_cut(path, next_iteration, Coverage::Ordered, true, true),
    }
}

/// A checked cut of one log, not yet written: the bytes the file will hold (None: the file is
/// missing and stays so).
#[derive(Debug)]
pub struct LogCut {
    path: PathBuf,
    bytes: Option<Vec<u8>>,
    /// Lines kept.
    pub kept: usize,
}

impl LogCut {
    /// Rewrite the file atomically with the kept lines; returns their number.
    pub fn apply(self) -> anyhow::Result<usize> {
        if let Some(bytes) = &self.bytes {
            crate::run_dir::write_atomic(&self.path, bytes)?;
        }
        Ok(self.kept)
    }
}

/// The cuts of every JSONL log of `run` back to the iterations before `next_iteration`
/// (`metrics.jsonl`, `allocation.jsonl`, the episode log in `format`), all checked before any is
/// written: a damaged log refuses the resume with every file as it was.
fn plan_run_cuts(
    run: &crate::run_dir::RunDir,
    format: EpisodeLogFormat,
    next_iteration: u64,
) -> anyhow::Result<Vec<LogCut>> {
    Ok(vec![
        plan_cut(&run.metrics(), next_iteration, Coverage::EveryIteration, false, false)?,
        plan_cut(&run.allocation(), next_iteration, Coverage::EveryIteration, true, false)?,
        plan_episodes_cut(&run.episodes_in(format), format, next_iteration)?,
    ])
}

/// Check, writing nothing, that every JSONL log of `run` covers the iterations before
/// `next_iteration` and is in order to its end (what [`RunLogs::open`] will cut): bad input
/// naming the file and line otherwise.
pub fn check_logs_cover(
    run: &crate::run_dir::RunDir,
    format: EpisodeLogFormat,
    next_iteration: u64,
) -> anyhow::Result<()> {
    plan_run_cuts(run, format, next_iteration).map(drop)
}

/// The lines of a JSONL log for reading: a `*.zst` file is decoded ([`decode_zst_frames`]: a torn
/// last frame is left out and, when `note`, said on stderr), anything else is read as it is.
/// A file that cannot be read, or a damaged frame, is bad input.
pub fn read_jsonl_any(path: &Path, note: bool) -> anyhow::Result<Box<dyn std::io::BufRead>> {
    let shown = path.display();
    if path.extension().is_some_and(|e| e == "zst") {
        let bytes = crate::files::read(path)
            .map_err(|e| crate::error::bad_input(format!("cannot open {shown}: {e}")))?;
        let log = decode_zst_frames(&bytes, path)?;
        if let (Some(at), true) = (log.torn_at, note) {
            stderr_line(&format!(
                "note: {shown} ends in an incomplete zstd frame at byte {at} (a live or killed run: \
                 lines after its last log sync); reading its {} complete frame(s)",
                log.frames.len()
            ));
        }
        Ok(Box::new(std::io::Cursor::new(log.text)))
    } else {
        let file = crate::files::open_regular(path)
            .map_err(|e| crate::error::bad_input(format!("cannot open {shown}: {e}")))?;
        Ok(Box::new(std::io::BufReader::new(file)))
    }
}

/// How a JSONL log's `iteration` fields must cover the iterations before a resume point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Coverage {
    /// One line per iteration, 0, 1, 2, … (`metrics.jsonl`, `allocation.jsonl`).
    EveryIteration,
    /// Any number of lines per iteration, in non-decreasing order (`episodes.jsonl`).
    Ordered,
}

/// Cut a JSONL log back to the lines whose `iteration` is < `next_iteration`, after checking that
/// what it keeps is exactly what the run wrote before its checkpoint. Only a partial last line
/// (no newline: the write a kill interrupted) may be dropped; an unparsable or blank line anywhere
/// else, a line without `iteration`, iterations out of order, or (for
/// [`Coverage::EveryIteration`]) a gap or a missing file is refused as bad input naming the file
/// and line, and the file is left as it is. Rewrites atomically; returns the number of lines kept.
/// A missing file is fine when nothing is to be kept (`next_iteration == 0`) or `missing_ok`
/// (`episodes.jsonl` of a run that logs none; `allocation.jsonl`, which a run dir moved between
/// machines may leave behind: docs/gpu.md "A run longer than a call"); such a log may also start
/// after iteration 0 (the one a resume without it wrote from its checkpoint on), and is then
/// checked from its first line.
pub fn truncate_jsonl(
    path: &Path,
    next_iteration: u64,
    coverage: Coverage,
    missing_ok: bool,
) -> anyhow::Result<usize> {
    plan_cut(path, next_iteration, coverage, missing_ok, false)?.apply()
}

/// [`truncate_jsonl`] for `episodes.jsonl.zst`: the complete frames are decoded (a torn last frame,
/// which a kill after the last log sync leaves, is dropped; a frame that fails to decode before it
/// is refused as bad input naming the file and byte offset), the decompressed lines are checked
/// and cut exactly as the plain log's are (except that a partial last line is refused: frames
/// hold whole lines), and the file is rewritten atomically as one frame holding the kept lines
/// (empty when none are kept). Returns the number of lines kept.
pub fn truncate_jsonl_zst(
    path: &Path,
    next_iteration: u64,
    coverage: Coverage,
    missing_ok: bool,
) -> anyhow::Result<usize> {
    plan_cut(path, next_iteration, coverage, missing_ok, true)?.apply()
}

/// The checks of [`truncate_jsonl`] (`zst`: of [`truncate_jsonl_zst`]) and the bytes the log is
/// to hold, without writing.
fn plan_cut(
    path: &Path,
    next_iteration: u64,
    coverage: Coverage,
    missing_ok: bool,
    zst: bool,
) -> anyhow::Result<LogCut> {
    let Some(bytes) = read_log(path, next_iteration, missing_ok)? else {
        return Ok(LogCut { path: path.to_path_buf(), bytes: None, kept: 0 });
    };
    let (bytes, kept) = if zst {
        let log = decode_zst_frames(&bytes, path)?;
        let shown = format!("{} (decompressed)", path.display());
        let (kept, count) =
            cut_lines(&log.text, &shown, next_iteration, coverage, false, missing_ok)?;
        let frame = if kept.is_empty() { Vec::new() } else { compress_frame(kept.as_bytes())? };
        (frame, count)
    } else {
        let shown = path.display().to_string();
        let (kept, count) = cut_lines(&bytes, &shown, next_iteration, coverage, true, missing_ok)?;
        (kept.into_bytes(), count)
    };
    Ok(LogCut { path: path.to_path_buf(), bytes: Some(bytes), kept })
}

/// The bytes of a log to cut back; None when it is missing and that is fine (nothing to keep, or
/// `missing_ok`).
fn read_log(path: &Path, next_iteration: u64, missing_ok: bool) -> anyhow::Result<Option<Vec<u8>>> {
    match crate::files::read(path) {
        Ok(t) => Ok(Some(t)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            if next_iteration > 0 && !missing_ok {
                return Err(crate::error::bad_input(format!(
                    "{} is missing, but the checkpoint is at iteration {next_iteration}: the run's \
                     log does not cover it (restore the file, or start the run again)",
                    path.display()
                )));
            }
            Ok(None)
        }
        Err(e) => Err(e).with_context(|| format!("reading {}", path.display())),
    }
}

/// The checks and cut of [`truncate_jsonl`] on a log's text (`shown` names it in errors); a
/// partial last line is dropped only when `partial_last_ok`. A log that may be missing
/// (`late_start_ok`) may also start after iteration 0: the file a resume without it began at its
/// checkpoint (one line per iteration from there on, checked as any other). Returns the kept
/// lines and their number.
fn cut_lines(
    text: &[u8],
    shown: &str,
    next_iteration: u64,
    coverage: Coverage,
    partial_last_ok: bool,
    late_start_ok: bool,
) -> anyhow::Result<(String, usize)> {
    let refuse = |line_no: usize, what: &str| {
        crate::error::bad_input(format!(
            "{shown} line {line_no}: {what}; resume keeps iterations 0..{next_iteration} of this log \
             and will not cut it silently (repair or remove the line, or resume from an earlier \
             checkpoint with --checkpoint)"
        ))
    };
    let complete = text.is_empty() || text.ends_with(b"\n");
    let segments: Vec<&[u8]> = text.split(|b| *b == b'\n').collect();
    // `split` yields one empty segment after a final newline: not a line.
    let n = if complete { segments.len() - 1 } else { segments.len() };
    let mut kept = String::new();
    let mut count = 0;
    // The last kept iteration, and the last one seen (kept or not).
    let mut last: Option<u64> = None;
    let mut seen: Option<u64> = None;
    for (i, line) in segments[..n].iter().enumerate() {
        let line_no = i + 1;
        let partial_last = !complete && i + 1 == n;
        let parsed = serde_json::from_slice::<serde_json::Value>(line).ok();
        let Some(value) = parsed else {
            if partial_last && partial_last_ok {
                break;
            }
            return Err(refuse(
                line_no,
                if line.is_empty() {
                    "blank line"
                } else if partial_last {
                    "not JSON (a partial last line, which a complete zstd frame never holds)"
                } else {
                    "not JSON"
                },
            ));
        };
        let Some(it) = value.get("iteration").and_then(serde_json::Value::as_u64) else {
            return Err(refuse(line_no, "no `iteration` field"));
        };
        // Every line to the end of the file is checked, those after the checkpoint too: a line
        // out of order anywhere (a later iteration in the middle) is damage, never a place to cut.
        let in_order = match (coverage, seen) {
            (Coverage::EveryIteration, None) => it == 0 || late_start_ok,
            (Coverage::EveryIteration, Some(prev)) => it == prev + 1,
            (Coverage::Ordered, None) => true,
            (Coverage::Ordered, Some(prev)) => it >= prev,
        };
        if !in_order {
            let expected = match (coverage, seen) {
                (_, None) => "0".to_string(),
                (Coverage::EveryIteration, Some(p)) => (p + 1).to_string(),
                (Coverage::Ordered, Some(p)) => format!("{p} or later"),
            };
            return Err(refuse(
                line_no,
                &format!(
                    "iteration {it} where {expected} was expected (a gap, a repeat or a line out \
                     of order)"
                ),
            ));
        }
        seen = Some(it);
        if it >= next_iteration {
            continue;
        }
        kept.push_str(std::str::from_utf8(line).map_err(|_| refuse(line_no, "not UTF-8"))?);
        kept.push('\n');
        count += 1;
        last = Some(it);
    }
    // A late-starting log that keeps nothing (it starts at or after the checkpoint) is as good
    // as a missing one.
    let nothing_kept_ok = late_start_ok && last.is_none();
    if coverage == Coverage::EveryIteration
        && next_iteration > 0
        && last != Some(next_iteration - 1)
        && !nothing_kept_ok
    {
        return Err(crate::error::bad_input(format!(
            "{shown} ends at iteration {}, but the checkpoint is at iteration {next_iteration}: the log \
             does not cover the checkpointed iterations (resume from an earlier checkpoint with \
             --checkpoint, or start the run again)",
            last.map_or_else(|| "(none)".to_string(), |l| l.to_string())
        )));
    }
    Ok((kept, count))
}

/// zstd level of `episodes.jsonl.zst`: zstd's default, a cheap level for a log written inside the
/// training loop. On the fake quickstart's lines as one frame (zstd CLI) level 3 gives 26,182
/// bytes, 9 gives 24,203 and 19 gives 21,000 (of 126,656); the slow high levels were not worth it.
pub const EPISODE_ZSTD_LEVEL: i32 = 3;

/// A new frame encoder over `out`, with a content checksum (so a damaged frame fails to decode
/// instead of yielding wrong lines).
fn frame_encoder<W: std::io::Write>(
    out: W,
) -> std::io::Result<zstd::stream::write::Encoder<'static, W>> {
    let mut enc = zstd::stream::write::Encoder::new(out, EPISODE_ZSTD_LEVEL)?;
    enc.include_checksum(true)?;
    Ok(enc)
}

/// `data` as one complete zstd frame.
pub fn compress_frame(data: &[u8]) -> anyhow::Result<Vec<u8>> {
    let mut enc = frame_encoder(Vec::new()).context("starting a zstd frame")?;
    enc.write_all(data).context("compressing")?;
    enc.finish().context("finishing a zstd frame")
}

/// What [`decode_zst_frames`] found in a `.jsonl.zst` log.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ZstLog {
    /// The decompressed content of the complete frames, in order.
    pub text: Vec<u8>,
    /// The complete frames as (byte offset, compressed size), in order.
    pub frames: Vec<(usize, usize)>,
    /// The byte offset of a torn (incomplete) last frame, which was left out.
    pub torn_at: Option<usize>,
}

/// Decode a sequence of zstd frames (`episodes.jsonl.zst`). A last frame cut short (the input ends
/// inside it: a kill while it was being written) is left out and reported in `torn_at`; a frame
/// that fails to decode otherwise (bad magic, corrupt block, checksum mismatch) is refused as bad
/// input naming `path`, the frame and its byte offset.
pub fn decode_zst_frames(bytes: &[u8], path: &Path) -> anyhow::Result<ZstLog> {
    let mut text = Vec::new();
    let mut pos = 0;
    let mut frames = Vec::new();
    while pos < bytes.len() {
        let rest = &bytes[pos..];
        let before = text.len();
        let decoded = zstd::stream::read::Decoder::with_buffer(rest)
            .map(zstd::stream::read::Decoder::single_frame)
            .and_then(|mut d| d.read_to_end(&mut text));
        let size = match decoded {
            Ok(_) => zstd::zstd_safe::find_frame_compressed_size(rest).ok(),
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
                text.truncate(before);
                return Ok(ZstLog { text, frames, torn_at: Some(pos) });
            }
            Err(_) => None,
        };
        let Some(size) = size.filter(|s| (1..=rest.len()).contains(s)) else {
            let e = decoded.err().map_or_else(|| "bad frame size".to_string(), |e| e.to_string());
            return Err(crate::error::bad_input(format!(
                "{}: zstd frame {} (byte {pos} of {}) does not decode ({e}): the log is damaged \
                 before its last sync (restore the file, or start the run again)",
                path.display(),
                frames.len() + 1,
                bytes.len()
            )));
        };
        frames.push((pos, size));
        pos += size;
    }
    Ok(ZstLog { text, frames, torn_at: None })
}

/// One line of `metrics.jsonl`: the bookkeeping fields first, then every named metric in the
/// backend's order.
#[derive(Debug, Clone)]
pub struct MetricsLine<'a> {
    /// 0-based iteration.
    pub iteration: u64,
    /// Env steps after this iteration (cumulative).
    pub env_steps: u64,
    /// Unix time at the end of the iteration.
    pub wall_time: f64,
    /// Wall seconds of the iteration: backend step + Rust bookkeeping + logging (the previous
    /// iteration's write, since a line cannot time its own); checkpoint writes are left out.
    pub iteration_seconds: f64,
    /// Env steps per wall second of this iteration.
    pub steps_per_s: f64,
    /// Seconds inside Python (jitted step + device→host copy) as Python measured them.
    pub python_seconds: f64,
    /// The rest: crossing the boundary, curriculum bookkeeping, logging.
    pub rust_seconds: f64,
    pub names: &'a [String],
    pub values: &'a [f32],
}

/// Fields of `metrics.jsonl` that measure time and so differ between otherwise identical runs.
pub const TIMING_FIELDS: [&str; 5] =
    ["wall_time", "iteration_seconds", "steps_per_s", "python_seconds", "rust_seconds"];

impl Serialize for MetricsLine<'_> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(7 + self.names.len()))?;
        m.serialize_entry("iteration", &self.iteration)?;
        m.serialize_entry("env_steps", &self.env_steps)?;
        m.serialize_entry("wall_time", &self.wall_time)?;
        m.serialize_entry("iteration_seconds", &self.iteration_seconds)?;
        m.serialize_entry("steps_per_s", &self.steps_per_s)?;
        m.serialize_entry("python_seconds", &self.python_seconds)?;
        m.serialize_entry("rust_seconds", &self.rust_seconds)?;
        // f32 values serialize as f32 (shortest round-trip form: 0.1, not 0.10000000149).
        for (name, value) in self.names.iter().zip(self.values) {
            m.serialize_entry(name, value)?;
        }
        m.end()
    }
}

/// One line of `allocation.jsonl`: where the iteration's env steps went. The normalized views
/// (`env_steps`, `level` = A(ℓ), `type_level` = A_{ℓ,τ} indexed `[τ][ℓ]`) are the curriculum's
/// [`crate::curriculum::AllocationRow`] (its per-τ `context` view is left out: it is `occupancy`
/// normalized per τ, and at paper scale it would triple the file); the raw `[T][L][B]`
/// `occupancy` (env steps) and `resets` (episode starts) follow.
pub fn allocation_line(
    iteration: u64,
    occupancy: &ndarray::Array3<f32>,
    resets: &ndarray::Array3<i32>,
) -> serde_json::Value {
    let row = crate::curriculum::allocation_row(iteration, occupancy);
    serde_json::json!({
        "iteration": iteration,
        "env_steps": row.env_steps,
        "level": row.level,
        "type_level": row.type_level,
        "occupancy": nested3(occupancy),
        "resets": nested3(resets),
    })
}

/// `[T][L][B]` nested lists (ndarray's own serde form is {v, dim, data}).
pub fn nested3<T: Copy + Serialize>(a: &ndarray::Array3<T>) -> Vec<Vec<Vec<T>>> {
    a.outer_iter().map(|m| m.outer_iter().map(|r| r.to_vec()).collect()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_line_format() {
        let names = vec!["loss/value".to_string(), "episode/return".to_string()];
        let values = vec![0.1f32, -2.5];
        let line = MetricsLine {
            iteration: 3,
            env_steps: 96,
            wall_time: 10.0,
            iteration_seconds: 0.5,
            steps_per_s: 192.0,
            python_seconds: 0.4,
            rust_seconds: 0.1,
            names: &names,
            values: &values,
        };
        let text = serde_json::to_string(&line).expect("json");
        assert!(text.starts_with("{\"iteration\":3,\"env_steps\":96,"), "{text}");
        assert!(text.ends_with("\"loss/value\":0.1,\"episode/return\":-2.5}"), "{text}");
    }

    #[test]
    fn truncate_keeps_done_iterations_and_drops_partial_line() {
        let tmp = tempfile::tempdir().expect("tmp");
        let p = tmp.path().join("e.jsonl");
        std::fs::write(&p, "{\"iteration\":0}\n{\"iteration\":1,\"x\":1}\n{\"iteration\":1,\"x\":2}\n{\"iteration\":2}\n{\"iter").expect("w");
        assert_eq!(truncate_jsonl(&p, 2, Coverage::Ordered, true).expect("t"), 3);
        assert_eq!(
            crate::files::read_to_string(&p).expect("r"),
            "{\"iteration\":0}\n{\"iteration\":1,\"x\":1}\n{\"iteration\":1,\"x\":2}\n"
        );
        assert_eq!(truncate_jsonl(&p, 0, Coverage::Ordered, true).expect("t"), 0);
        assert_eq!(crate::files::read_to_string(&p).expect("r"), "");
        let missing = tmp.path().join("missing");
        assert_eq!(truncate_jsonl(&missing, 5, Coverage::Ordered, true).expect("t"), 0);
        let m = tmp.path().join("m.jsonl");
        std::fs::write(&m, "{\"iteration\":0}\n{\"iteration\":1}\n{\"iteration\":2}\n{\"itera")
            .expect("w");
        assert_eq!(truncate_jsonl(&m, 2, Coverage::EveryIteration, false).expect("t"), 2);
    }

    /// Resume never cuts a log silently: every damaged case is refused (bad input, exit 2) with
    /// the file and line named, and the file stays as it was.
    #[test]
    fn truncate_refuses_logs_that_do_not_cover_the_checkpoint() {
        let tmp = tempfile::tempdir().expect("tmp");
        let m = tmp.path().join("metrics.jsonl");
        let cases: [(&str, Coverage, &str); 9] = [
            // a later iteration's line in the middle used to cut the log there, silently
            (
                "{\"iteration\":0}\n{\"iteration\":0}\n{\"iteration\":5}\n{\"iteration\":1}\n{\"iteration\":2}\n",
                Coverage::Ordered,
                "line 4: iteration 1 where 5 or later",
            ),
            // out of order after the checkpoint is damage too, not a place to cut
            (
                "{\"iteration\":0}\n{\"iteration\":1}\n{\"iteration\":2}\n{\"iteration\":4}\n{\"iteration\":3}\n",
                Coverage::Ordered,
                "line 5: iteration 3 where 4 or later",
            ),
            (
                "{\"iteration\":0}\n{\"iteration\":1}\n{\"iteration\":2}\n{\"iteration\":3}\n{\"iteration\":7}\n",
                Coverage::EveryIteration,
                "line 5: iteration 7 where 4",
            ),
            // a corrupt line 3 used to leave iterations [0, 1] + whatever followed
            (
                "{\"iteration\":0}\n{\"iteration\":1}\nxx\n{\"iteration\":3}\n",
                Coverage::EveryIteration,
                "line 3: not JSON",
            ),
            ("{\"iteration\":0}\n\n{\"iteration\":1}\n", Coverage::Ordered, "line 2: blank line"),
            (
                "{\"iteration\":0}\n{\"iteration\":2}\n{\"iteration\":3}\n",
                Coverage::EveryIteration,
                "iteration 2 where 1",
            ),
            (
                "{\"iteration\":0}\n{\"iteration\":0}\n{\"iteration\":1}\n",
                Coverage::EveryIteration,
                "iteration 0 where 1",
            ),
            (
                "{\"iteration\":1}\n{\"iteration\":0}\n",
                Coverage::Ordered,
                "iteration 0 where 1 or later",
            ),
            (
                "{\"iteration\":0}\n{\"iteration\":1}\n",
                Coverage::EveryIteration,
                "ends at iteration 1",
            ),
        ];
        for (text, coverage, needle) in cases {
            std::fs::write(&m, text).expect("w");
            let err = truncate_jsonl(&m, 3, coverage, false).expect_err(text);
            assert_eq!(crate::error::exit_code_for(&err), crate::error::EXIT_BAD_INPUT, "{err}");
            assert!(format!("{err}").contains(needle), "{text:?}: {err}");
            assert!(format!("{err}").contains("metrics.jsonl"), "{err}");
            assert_eq!(crate::files::read_to_string(&m).expect("r"), text, "left as it was");
        }
        let err =
            truncate_jsonl(&tmp.path().join("gone.jsonl"), 3, Coverage::EveryIteration, false)
                .expect_err("missing");
        assert!(format!("{err}").contains("is missing"), "{err}");
        // not a NotFound: an unreadable path (a directory) is an error, never "missing"
        let dir = tmp.path().join("dir.jsonl");
        std::fs::create_dir(&dir).expect("mkdir");
        assert!(truncate_jsonl(&dir, 3, Coverage::Ordered, true).is_err());
    }

    /// A log that may be missing (`allocation.jsonl`) may start late: a resume without it begins a
    /// new one at its checkpoint, and the next resume keeps that one (it refused it, 2026-12-21).
    /// From its first line on it is checked as any other; a log that must be complete may not.
    #[test]
    fn truncate_keeps_a_late_starting_log_that_may_be_missing() {
        let tmp = tempfile::tempdir().expect("tmp");
        let a = tmp.path().join("allocation.jsonl");
        let text = "{\"iteration\":3}\n{\"iteration\":4}\n{\"iteration\":5}\n{\"iteration\":6}\n";
        std::fs::write(&a, text).expect("w");
        assert_eq!(truncate_jsonl(&a, 5, Coverage::EveryIteration, true).expect("t"), 2);
        assert_eq!(
            crate::files::read_to_string(&a).expect("r"),
            "{\"iteration\":3}\n{\"iteration\":4}\n"
        );
        // starting at or after the checkpoint: nothing to keep, as for a missing file
        std::fs::write(&a, text).expect("w");
        assert_eq!(truncate_jsonl(&a, 3, Coverage::EveryIteration, true).expect("t"), 0);
        assert_eq!(crate::files::read_to_string(&a).expect("r"), "");
        // a gap after the late start is still refused, and so is a late start of a complete log
        for (text, missing_ok, needle) in [
            (
                "{\"iteration\":3}\n{\"iteration\":5}\n{\"iteration\":6}\n",
                true,
                "iteration 5 where 4",
            ),
            (
                "{\"iteration\":3}\n{\"iteration\":4}\n{\"iteration\":5}\n",
                false,
                "iteration 3 where 0",
            ),
        ] {
            std::fs::write(&a, text).expect("w");
            let err = truncate_jsonl(&a, 6, Coverage::EveryIteration, missing_ok).expect_err(text);
            assert!(format!("{err}").contains(needle), "{text:?}: {err}");
            assert_eq!(crate::files::read_to_string(&a).expect("r"), text, "left as it was");
        }
    }

    fn line(it: u64, x: u64) -> serde_json::Value {
        serde_json::json!({"iteration": it, "x": x, "pad": "some repeated text to compress"})
    }

    /// The complete frames of a `.zst` log, as (offset, size).
    fn frames(bytes: &[u8]) -> Vec<(usize, usize)> {
        decode_zst_frames(bytes, Path::new("test.zst")).expect("decodes").frames
    }

    /// The zstd writer's frames decode (one by one, and as one stream) to exactly the plain
    /// writer's bytes; each sync finishes one frame, a sync with nothing new adds none, and
    /// dropping the writer finishes the open frame.
    #[test]
    fn zstd_writer_frames_decode_to_the_plain_log() {
        let tmp = tempfile::tempdir().expect("tmp");
        let (pp, zp) = (tmp.path().join("e.jsonl"), tmp.path().join("e.jsonl.zst"));
        {
            let mut plain = JsonlWriter::append(&pp).expect("open");
            let mut z = ZstdJsonlWriter::append(&zp).expect("open");
            for it in 0..6 {
                for x in 0..3 {
                    plain.write(&line(it, x)).expect("w");
                    z.write(&line(it, x)).expect("w");
                }
                if it % 2 == 1 {
                    z.sync().expect("sync");
                    z.sync().expect("sync again: no empty frame");
                }
            }
            z.write(&line(6, 0)).expect("w");
            plain.write(&line(6, 0)).expect("w");
        }
        let bytes = crate::files::read(&zp).expect("r");
        let log = decode_zst_frames(&bytes, &zp).expect("decode");
        assert_eq!((log.frames.len(), log.torn_at), (4, None));
        assert_eq!(log.text, crate::files::read(&pp).expect("r"));
        assert_eq!(zstd::stream::decode_all(&bytes[..]).expect("stream"), log.text);
        assert_eq!(frames(&bytes).len(), 4);
        // Appending to an existing file adds frames.
        let mut z = ZstdJsonlWriter::append(&zp).expect("open");
        z.write(&line(7, 0)).expect("w");
        z.sync().expect("sync");
        let log = decode_zst_frames(&crate::files::read(&zp).expect("r"), &zp).expect("decode");
        assert_eq!(log.frames.len(), 5);
        assert_eq!(log.text.iter().filter(|b| **b == b'\n').count(), 6 * 3 + 2);
    }

    /// Resume on a `.zst` log: complete frames are cut exactly as the plain log is, a torn last
    /// frame is dropped, and the file becomes one frame holding the kept lines.
    #[test]
    fn truncate_zst_cuts_like_plain_and_drops_a_torn_last_frame() {
        let tmp = tempfile::tempdir().expect("tmp");
        let zp = tmp.path().join("episodes.jsonl.zst");
        let text = |lines: &[(u64, u64)]| -> Vec<u8> {
            lines
                .iter()
                .flat_map(|&(it, x)| {
                    let mut l = serde_json::to_vec(&line(it, x)).expect("json");
                    l.push(b'\n');
                    l
                })
                .collect()
        };
        let mut bytes = compress_frame(&text(&[(0, 0), (1, 0)])).expect("f");
        bytes.extend(compress_frame(&text(&[(1, 1), (2, 0), (3, 0)])).expect("f"));
        let torn = compress_frame(&text(&[(3, 1), (4, 0), (4, 1)])).expect("f");
        for cut in [1, 3, 4, 9, torn.len() - 1] {
            let mut damaged = bytes.clone();
            damaged.extend_from_slice(&torn[..cut]);
            std::fs::write(&zp, &damaged).expect("w");
            let log = decode_zst_frames(&damaged, &zp).expect("decode");
            assert_eq!((log.frames.len(), log.torn_at), (2, Some(bytes.len())), "cut {cut}");
            assert_eq!(truncate_jsonl_zst(&zp, 3, Coverage::Ordered, true).expect("t"), 4);
            let kept = crate::files::read(&zp).expect("r");
            assert_eq!(frames(&kept).len(), 1, "one frame");
            let log = decode_zst_frames(&kept, &zp).expect("decode");
            assert_eq!(log.text, text(&[(0, 0), (1, 0), (1, 1), (2, 0)]));
        }
        // The same cut as the plain log's.
        let pp = tmp.path().join("episodes.jsonl");
        std::fs::write(&pp, text(&[(0, 0), (1, 0), (1, 1), (2, 0), (3, 0)])).expect("w");
        assert_eq!(truncate_jsonl(&pp, 2, Coverage::Ordered, true).expect("t"), 3);
        assert_eq!(truncate_jsonl_zst(&zp, 2, Coverage::Ordered, true).expect("t"), 3);
        assert_eq!(
            decode_zst_frames(&crate::files::read(&zp).expect("r"), &zp).expect("d").text,
            crate::files::read(&pp).expect("r")
        );
        // Nothing kept: an empty file (no frames); missing is fine.
        assert_eq!(truncate_jsonl_zst(&zp, 0, Coverage::Ordered, true).expect("t"), 0);
        assert_eq!(crate::files::read(&zp).expect("r"), b"");
        assert_eq!(truncate_jsonl_zst(&zp, 4, Coverage::Ordered, true).expect("t"), 0);
        let missing = tmp.path().join("missing.jsonl.zst");
        assert_eq!(truncate_jsonl_zst(&missing, 5, Coverage::Ordered, true).expect("t"), 0);
    }

    /// A frame that fails to decode before the last one (a damaged checksum or magic), or a bad
    /// line inside a complete frame, is refused as bad input naming the file; the file stays.
    #[test]
    fn truncate_zst_refuses_a_damaged_frame() {
        let tmp = tempfile::tempdir().expect("tmp");
        let zp = tmp.path().join("episodes.jsonl.zst");
        let one = |it: u64| {
            let mut l = serde_json::to_vec(&line(it, 0)).expect("json");
            l.push(b'\n');
            compress_frame(&l).expect("f")
        };
        let good: Vec<u8> = [one(0), one(1), one(2)].concat();
        let f = frames(&good);
        let (second, size) = f[1];
        let mut checksum = good.clone();
        checksum[second + size - 1] ^= 0x55;
        let mut magic = good.clone();
        magic[second] ^= 0xff;
        for damaged in [checksum, magic] {
            std::fs::write(&zp, &damaged).expect("w");
            let err = truncate_jsonl_zst(&zp, 2, Coverage::Ordered, true).expect_err("damaged");
            assert_eq!(crate::error::exit_code_for(&err), crate::error::EXIT_BAD_INPUT, "{err}");
            let msg = format!("{err}");
            assert!(msg.contains("episodes.jsonl.zst: zstd frame 2 (byte"), "{msg}");
            assert_eq!(crate::files::read(&zp).expect("r"), damaged, "left as it was");
        }
        let bad_line = [one(0), compress_frame(b"{\"iteration\":1}\nxx\n").expect("f")].concat();
        std::fs::write(&zp, &bad_line).expect("w");
        let err = truncate_jsonl_zst(&zp, 2, Coverage::Ordered, true).expect_err("bad line");
        assert!(
            format!("{err}").contains("episodes.jsonl.zst (decompressed) line 3: not JSON"),
            "{err}"
        );
        let partial = compress_frame(b"{\"iteration\":0}\n{\"iteration\":1").expect("f");
        std::fs::write(&zp, &partial).expect("w");
        let err = truncate_jsonl_zst(&zp, 2, Coverage::Ordered, true).expect_err("partial line");
        assert!(format!("{err}").contains("line 2: not JSON (a partial last line"), "{err}");
    }

    /// Records of a fake run's iterations (every registry field, events included).
    fn fake_records(iterations: u64) -> Vec<Vec<crate::types::EpisodeRecord>> {
        use crate::backend::Backend as _;
        let cfg = crate::config::Config::from_toml_str("").expect("default config");
        let mut fake =
            crate::backend::fake::FakeBackend::new(&cfg, Default::default()).expect("fake");
        let plan = crate::types::Plan::uniform(&fake.spec().dims);
        (0..iterations).map(|_| fake.step(&plan).expect("step").episodes).collect()
    }

    /// The episode log's thread writes exactly the bytes of writing each line in place, in both
    /// formats; `sync` returns once they are in the file, and dropping the log writes the rest.
    #[test]
    fn the_episode_log_thread_writes_the_inline_bytes() {
        let tmp = tempfile::tempdir().expect("tmp");
        let iterations = fake_records(6);
        for format in [EpisodeLogFormat::Jsonl, EpisodeLogFormat::JsonlZst] {
            let (inline, threaded) = (tmp.path().join("inline"), tmp.path().join("threaded"));
            {
                let mut w = EpisodeWriter::append(&inline, format).expect("open");
                let mut log = EpisodeLog::open(&threaded, format).expect("open");
                for (i, records) in iterations.iter().enumerate() {
                    for r in records {
                        match &mut w {
                            EpisodeWriter::Plain(p) => p.write(r).expect("w"),
                            EpisodeWriter::Zstd(z) => z.write(r).expect("w"),
                        }
                    }
                    log.write(records.clone()).expect("hand over");
                    if i == 2 {
                        w.sync().expect("sync");
                        log.sync().expect("sync");
                        assert_eq!(
                            std::fs::read(&threaded).expect("r"),
                            std::fs::read(&inline).expect("r"),
                            "{format:?} after a sync"
                        );
                    }
                }
            }
            assert_eq!(
                std::fs::read(&threaded).expect("r"),
                std::fs::read(&inline).expect("r"),
                "{format:?} after drop"
            );
            std::fs::remove_file(&inline).expect("rm");
            std::fs::remove_file(&threaded).expect("rm");
        }
    }

    #[test]
    fn nested3_layout() {
        let a = ndarray::Array3::from_shape_fn((2, 1, 3), |(t, l, b)| (t * 10 + l * 3 + b) as i32);
        assert_eq!(nested3(&a), vec![vec![vec![0, 1, 2]], vec![vec![10, 11, 12]]]);
        let tmp = tempfile::tempdir().expect("tmp");
        let mut w = JsonlWriter::append(&tmp.path().join("a.jsonl")).expect("open");
        w.write(&serde_json::json!({"iteration": 0})).expect("w");
        w.write(&serde_json::json!({"iteration": 1})).expect("w");
        assert_eq!(
            crate::files::read_to_string(tmp.path().join("a.jsonl")).expect("r").lines().count(),
            2
        );
    }
}

/// All per-iteration logs of a run, opened for appending.
#[derive(Debug)]
pub struct RunLogs {
    metrics: JsonlWriter,
    episodes: Option<EpisodeLog>,
    allocation: JsonlWriter,
    tb: tensorboard::EventWriter,
}

/// What one iteration produced, as the logs see it.
#[derive(Debug)]
pub struct IterationRecord<'a> {
    pub metrics: MetricsLine<'a>,
    /// Handed over to the episode log's thread.
    pub episodes: Vec<crate::types::EpisodeRecord>,
    pub occupancy: &'a ndarray::Array3<f32>,
    pub resets: &'a ndarray::Array3<i32>,
}

impl RunLogs {
    /// Open the logs of `run`. When resuming at `resume_at` (the next iteration), the JSONL logs
    /// are first cut back to the iterations before it and the new TensorBoard file starts with a
    /// SessionLog START there. The episode log (when `episode_log`) is written in `format`.
    pub fn open(
        run: &crate::run_dir::RunDir,
        episode_log: bool,
        format: EpisodeLogFormat,
        resume_at: Option<u64>,
    ) -> anyhow::Result<RunLogs> {
        let episodes = run.episodes_in(format);
        if let Some(next) = resume_at {
            // All three are checked before the first is cut: a refused resume changes no file.
            for cut in plan_run_cuts(run, format, next)? {
                cut.apply()?;
            }
        }
        let mut tb = tensorboard::EventWriter::create(&run.tb_dir())?;
        if let Some(next) = resume_at {
            tb.session_start(next as i64, crate::run_dir::unix_now())?;
            tb.flush()?;
        }
        Ok(RunLogs {
            metrics: JsonlWriter::append(&run.metrics())?,
            episodes: if episode_log { Some(EpisodeLog::open(&episodes, format)?) } else { None },
            allocation: JsonlWriter::append(&run.allocation())?,
            tb,
        })
    }

    /// fsync the JSONL logs (finishing the open frame of `episodes.jsonl.zst`): called before a
    /// checkpoint is published, so that a checkpoint never points past logs a crash could lose.
    pub fn sync(&mut self) -> anyhow::Result<()> {
        self.metrics.sync()?;
        if let Some(w) = &mut self.episodes {
            w.sync()?;
        }
        self.allocation.sync()?;
        self.tb.flush()
    }

    /// Write one iteration to every log.
    pub fn write(&mut self, rec: IterationRecord<'_>) -> anyhow::Result<()> {
        let m = &rec.metrics;
        self.metrics.write(m)?;
        let episodes = rec.episodes.len();
        if let Some(w) = &mut self.episodes {
            w.write(rec.episodes)?;
        }
        self.allocation.write(&allocation_line(m.iteration, rec.occupancy, rec.resets))?;
        let mut scalars: Vec<(&str, f32)> =
            m.names.iter().map(String::as_str).zip(m.values.iter().copied()).collect();
        scalars.push(("perf/steps_per_s", m.steps_per_s as f32));
        scalars.push(("perf/python_seconds", m.python_seconds as f32));
        scalars.push(("perf/rust_seconds", m.rust_seconds as f32));
        scalars.push(("perf/episodes", episodes as f32));
        self.tb.add_scalars(m.iteration as i64, m.wall_time, &scalars)?;
        self.tb.flush()
    }
}
