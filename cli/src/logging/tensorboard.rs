//! A TensorBoard event-file writer for scalars, written here (no protobuf dependency).
//!
//! An event file is a sequence of TFRecords: `u64 length`, `u32 masked_crc32c(length bytes)`,
//! `data`, `u32 masked_crc32c(data)` (little-endian; CRC32C, masked as
//! `((crc >> 15) | (crc << 17)) + 0xa282ead8`). Each record's data is a serialized
//! `tensorboard.Event`: `double wall_time = 1; int64 step = 2;` and one of
//! `string file_version = 3` (the first record: "brain.Event:2"), `Summary summary = 5`
//! (`repeated Value value = 1`, `Value{string tag = 1; float simple_value = 2}`) or
//! `SessionLog session_log = 7` (`status = 1`, START = 1; field 6 is the deprecated
//! `log_message`). The protobuf is encoded by hand.
//!
//! A resumed run writes a new file that opens with a SessionLog START at the resumed step, so
//! TensorBoard drops the points the killed run logged after its last checkpoint.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::Context as _;

/// Writes one event file.
pub struct EventWriter {
    path: PathBuf,
    out: BufWriter<File>,
}

impl std::fmt::Debug for EventWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EventWriter").field("path", &self.path).finish()
    }
}

impl EventWriter {
    /// Create a new event file in `dir` (created if needed) and write the file-version record.
    /// Its name `events.out.tfevents.<secs>.<host>.<pid>.0` sorts after every file already in
    /// `dir` (TensorBoard reads files in name order).
    pub fn create(dir: &Path) -> anyhow::Result<EventWriter> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let now = crate::run_dir::unix_now();
        let last = last_file_secs(dir);
        let secs = (now as u64).max(last.map_or(0, |s| s + 1));
        let host = hostname();
        let path =
            dir.join(format!("events.out.tfevents.{secs:010}.{host}.{}.0", std::process::id()));
        let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        let mut w = EventWriter { path, out: BufWriter::new(file) };
        w.write_event(&encode_event(now, 0, EventBody::FileVersion("brain.Event:2")))?;
        w.flush()?;
        Ok(w)
    }

    /// The file this writer appends to.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// One event holding several scalars at `step`.
    pub fn add_scalars(
        &mut self,
        step: i64,
        wall_time: f64,
        values: &[(&str, f32)],
    ) -> anyhow::Result<()> {
        self.write_event(&encode_event(wall_time, step, EventBody::Summary(values)))
    }

    /// A SessionLog START at `step`: readers discard earlier-logged points with step ≥ `step`.
    pub fn session_start(&mut self, step: i64, wall_time: f64) -> anyhow::Result<()> {
        self.write_event(&encode_event(wall_time, step, EventBody::SessionStart))
    }

    pub fn flush(&mut self) -> anyhow::Result<()> {
        self.out.flush().with_context(|| format!("writing {}", self.path.display()))
    }

    fn write_event(&mut self, data: &[u8]) -> anyhow::Result<()> {
        self.out
            .write_all(&tfrecord(data))
            .with_context(|| format!("writing {}", self.path.display()))
    }
}

/// The seconds field of the newest `events.out.tfevents.<secs>.…` file in `dir`.
fn last_file_secs(dir: &Path) -> Option<u64> {
    std::fs::read_dir(dir)
        .ok()?
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.strip_prefix("events.out.tfevents.")?.split('.').next()?.parse::<u64>().ok()
        })
        .max()
}

fn hostname() -> String {
    let raw = crate::files::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .or_else(|| std::env::var("HOSTNAME").ok())
        .unwrap_or_else(|| "localhost".to_string());
    let clean: String =
        raw.trim().chars().filter(|c| c.is_ascii_alphanumeric() || *c == '-').collect();
    if clean.is_empty() { "localhost".to_string() } else { clean }
}

/// What an event carries besides wall time and step.
pub enum EventBody<'a> {
    FileVersion(&'a str),
    Summary(&'a [(&'a str, f32)]),
    SessionStart,
}

/// Serialize a `tensorboard.Event`.
pub fn encode_event(wall_time: f64, step: i64, body: EventBody<'_>) -> Vec<u8> {
    let mut out = Vec::new();
    // wall_time: field 1, wire type 1 (64-bit).
    out.push(0x09);
    out.extend_from_slice(&wall_time.to_le_bytes());
    // step: field 2, wire type 0 (varint; int64 negative values are 10-byte two's complement).
    out.push(0x10);
    put_varint(&mut out, step as u64);
    match body {
        EventBody::FileVersion(v) => put_bytes(&mut out, 3, v.as_bytes()),
        EventBody::Summary(values) => {
            let mut summary = Vec::new();
            for (tag, value) in values {
                let mut v = Vec::new();
                put_bytes(&mut v, 1, tag.as_bytes());
                // simple_value: field 2, wire type 5 (32-bit).
                v.push(0x15);
                v.extend_from_slice(&value.to_le_bytes());
                put_bytes(&mut summary, 1, &v);
            }
            put_bytes(&mut out, 5, &summary);
        }
        EventBody::SessionStart => {
            // session_log (field 7) = SessionLog { status (field 1) = START (1) }.
            put_bytes(&mut out, 7, &[0x08, 0x01]);
        }
    }
    out
}

fn put_varint(out: &mut Vec<u8>, mut v: u64) {
    while v >= 0x80 {
        out.push((v as u8 & 0x7f) | 0x80);
        v >>= 7;
    }
    out.push(v as u8);
}

/// A length-delimited field (wire type 2).
fn put_bytes(out: &mut Vec<u8>, field: u32, bytes: &[u8]) {
    put_varint(out, u64::from(field << 3 | 2));
    put_varint(out, bytes.len() as u64);
    out.extend_from_slice(bytes);
}

/// TFRecord framing of one record.
pub fn tfrecord(data: &[u8]) -> Vec<u8> {
    let len = (data.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(data.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc32c(&len).to_le_bytes());
    out.extend_from_slice(data);
    out.extend_from_slice(&masked_crc32c(data).to_le_bytes());
    out
}

/// TFRecord's masked CRC32C.
pub fn masked_crc32c(data: &[u8]) -> u32 {
    let crc = crc32c::crc32c(data);
    // ((crc >> 15) | (crc << 17)) + 0xa282ead8
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_check_value() {
        // The standard CRC-32C check value.
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        // ((0xE3069283 >> 15) | (0xE3069283 << 17)) + 0xa282ead8 mod 2^32, by hand.
        assert_eq!(masked_crc32c(b"123456789"), 0xC78A_B0E5);
    }

    #[test]
    fn varint_hand_cases() {
        let enc = |v: u64| {
            let mut o = Vec::new();
            put_varint(&mut o, v);
            o
        };
        assert_eq!(enc(0), vec![0x00]);
        assert_eq!(enc(1), vec![0x01]);
        assert_eq!(enc(300), vec![0xAC, 0x02]);
        assert_eq!(enc(u64::MAX).len(), 10);
    }

    #[test]
    fn scalar_event_bytes() {
        let e = encode_event(1.5, 3, EventBody::Summary(&[("a", 2.0)]));
        let mut want = vec![0x09];
        want.extend_from_slice(&1.5f64.to_le_bytes());
        want.extend_from_slice(&[0x10, 0x03]);
        // summary (field 5) ← value (field 1) ← {tag "a", simple_value 2.0}
        let value = [0x0a, 0x01, b'a', 0x15, 0x00, 0x00, 0x00, 0x40];
        want.extend_from_slice(&[0x2a, 10, 0x0a, 8]);
        want.extend_from_slice(&value);
        assert_eq!(e, want);
    }

    #[test]
    fn session_start_bytes() {
        let e = encode_event(0.0, 5, EventBody::SessionStart);
        assert_eq!(&e[9..], &[0x10, 0x05, 0x3a, 0x02, 0x08, 0x01]);
    }

    #[test]
    fn file_version_and_framing() {
        let e = encode_event(0.0, 0, EventBody::FileVersion("brain.Event:2"));
        assert_eq!(&e[e.len() - 15..], b"\x1a\x0dbrain.Event:2");
        let rec = tfrecord(&e);
        assert_eq!(rec.len(), e.len() + 16);
        assert_eq!(u64::from_le_bytes(rec[0..8].try_into().expect("8")), e.len() as u64);
        assert_eq!(
            u32::from_le_bytes(rec[8..12].try_into().expect("4")),
            masked_crc32c(&rec[0..8])
        );
        let n = rec.len();
        assert_eq!(u32::from_le_bytes(rec[n - 4..].try_into().expect("4")), masked_crc32c(&e));
    }

    #[test]
    fn files_sort_in_creation_order() {
        let tmp = tempfile::tempdir().expect("tmp");
        let a = EventWriter::create(tmp.path()).expect("a");
        let b = EventWriter::create(tmp.path()).expect("b");
        assert!(b.path().file_name() > a.path().file_name());
    }

    #[test]
    fn unwritable_dir_is_an_error() {
        let tmp = tempfile::tempdir().expect("tmp");
        let file = tmp.path().join("f");
        std::fs::write(&file, "x").expect("w");
        assert!(EventWriter::create(&file.join("tb")).is_err());
    }
}
