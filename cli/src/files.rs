//! The one way psc opens a file it reads (a config, a sweep spec, a manifest, a log, a checkpoint
//! file, an evaluation summary) or appends to (a log): only a regular file, after symlinks.
//!
//! A FIFO, socket or device where a run file belongs would block the open or the read forever (a
//! FIFO without a writer) or never end (`/dev/zero`): it is opened with `O_NONBLOCK` — so the open
//! itself cannot block — checked with `fstat` on the open descriptor (no window between the check
//! and the read), and refused with an [`std::io::ErrorKind::InvalidInput`] error saying what it is, which is
//! bad input (exit 2) wherever it ends up (`crate::error::NotRegularFile`).
//!
//! `std::fs::read`, `std::fs::read_to_string` and `std::fs::File::open` are disallowed elsewhere in
//! the crate (clippy.toml), so a new reader cannot skip the check.

use std::fs::File;
use std::io::Read as _;
use std::os::fd::AsRawFd as _;
use std::os::unix::fs::{FileTypeExt as _, OpenOptionsExt as _};
use std::path::Path;

use crate::error::NotRegularFile;

/// What a non-regular file is, in words (`None`: a regular file).
fn kind(meta: &std::fs::Metadata) -> Option<&'static str> {
    let t = meta.file_type();
    if t.is_file() {
        None
    } else if t.is_dir() {
        Some("is a directory")
    } else if t.is_fifo() {
        Some("is a FIFO (named pipe), not a regular file")
    } else if t.is_socket() {
        Some("is a socket, not a regular file")
    } else if t.is_block_device() || t.is_char_device() {
        Some("is a device, not a regular file")
    } else {
        Some("is not a regular file")
    }
}

/// The error for a file that is not a regular one: [`std::io::ErrorKind::InvalidInput`] carrying a
/// [`NotRegularFile`], which makes it bad input (exit 2) however a caller wraps it.
fn not_regular(what: &str) -> std::io::Error {
    std::io::Error::new(std::io::ErrorKind::InvalidInput, NotRegularFile(what.to_string()))
}

/// `opts` with `O_NONBLOCK`, then the regular-file check, then blocking mode again.
fn open_with(path: &Path, opts: &mut std::fs::OpenOptions) -> std::io::Result<File> {
    let file = match opts.custom_flags(libc::O_NONBLOCK).open(path) {
        Ok(f) => f,
        // Opening a FIFO without a reader for writing (or a device without its hardware) with
        // O_NONBLOCK: ENXIO instead of blocking — it is not a regular file either.
        Err(e) if e.raw_os_error() == Some(libc::ENXIO) => {
            let what = std::fs::metadata(path).ok().and_then(|m| kind(&m));
            return Err(not_regular(what.unwrap_or("is not a regular file")));
        }
        Err(e) => return Err(e),
    };
    if let Some(what) = kind(&file.metadata()?) {
        return Err(not_regular(what));
    }
    // A regular file ignores O_NONBLOCK; cleared anyway so the descriptor is an ordinary one.
    let fd = file.as_raw_fd();
    // SAFETY: fcntl on a descriptor this function owns.
    unsafe {
        let flags = libc::fcntl(fd, libc::F_GETFL);
        if flags >= 0 {
            libc::fcntl(fd, libc::F_SETFL, flags & !libc::O_NONBLOCK);
        }
    }
    Ok(file)
}

/// Open `path` for reading if it is a regular file (after symlinks).
pub fn open_regular(path: impl AsRef<Path>) -> std::io::Result<File> {
    open_with(path.as_ref(), std::fs::OpenOptions::new().read(true))
}

/// Open the directory `path` (to fsync it); anything else is refused by the OS (`O_DIRECTORY`).
pub fn open_dir(path: impl AsRef<Path>) -> std::io::Result<File> {
    std::fs::OpenOptions::new().read(true).custom_flags(libc::O_DIRECTORY).open(path)
}

/// Open `path` for appending (created if missing) if it is, or becomes, a regular file.
pub fn append_regular(path: impl AsRef<Path>) -> std::io::Result<File> {
    open_with(path.as_ref(), std::fs::OpenOptions::new().create(true).append(true))
}

/// The bytes of a regular file.
pub fn read(path: impl AsRef<Path>) -> std::io::Result<Vec<u8>> {
    let mut f = open_regular(path)?;
    let mut buf = Vec::new();
    f.read_to_end(&mut buf)?;
    Ok(buf)
}

/// The text of a regular file (UTF-8).
pub fn read_to_string(path: impl AsRef<Path>) -> std::io::Result<String> {
    let mut f = open_regular(path)?;
    let mut text = String::new();
    f.read_to_string(&mut text)?;
    Ok(text)
}

/// Copy the regular file `from` to `to` (created or truncated); returns the bytes copied.
pub fn copy(from: impl AsRef<Path>, to: impl AsRef<Path>) -> std::io::Result<u64> {
    let mut src = open_regular(from)?;
    let mut dst = File::create(to)?;
    let n = std::io::copy(&mut src, &mut dst)?;
    // std::fs::copy keeps the permissions; so does this.
    dst.set_permissions(src.metadata()?.permissions())?;
    Ok(n)
}

/// Whether `path` is a regular file or absent (`Err`: it is something else, said in words) — for a
/// file psc will replace or create, where anything but a regular file is not psc's.
pub fn check_regular_or_absent(path: &Path) -> std::io::Result<()> {
    match std::fs::metadata(path) {
        Ok(meta) => match kind(&meta) {
            None => Ok(()),
            Some(what) => Err(not_regular(what)),
        },
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e),
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn mkfifo(path: &Path) {
        use std::os::unix::ffi::OsStrExt as _;
        let c = std::ffi::CString::new(path.as_os_str().as_bytes()).unwrap();
        // SAFETY: mkfifo on a NUL-terminated path this test owns.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o644) }, 0);
    }

    /// A FIFO without a writer is refused at once (a plain open would block forever), for reading
    /// and for appending; a regular file and a symlink to one are read.
    #[test]
    fn only_regular_files_are_opened() {
        let d = tempfile::tempdir().unwrap();
        let fifo = d.path().join("manifest.json");
        mkfifo(&fifo);
        for err in [read(&fifo).unwrap_err(), append_regular(&fifo).unwrap_err()] {
            assert_eq!(err.kind(), std::io::ErrorKind::InvalidInput);
            assert!(err.to_string().contains("FIFO"), "{err}");
        }
        assert!(check_regular_or_absent(&fifo).is_err());
        assert!(read_to_string(d.path()).unwrap_err().to_string().contains("directory"));
        assert!(read(Path::new("/dev/zero")).unwrap_err().to_string().contains("device"));
        let file = d.path().join("a.txt");
        std::fs::write(&file, "text").unwrap();
        std::os::unix::fs::symlink(&file, d.path().join("link")).unwrap();
        assert_eq!(read_to_string(d.path().join("link")).unwrap(), "text");
        check_regular_or_absent(&file).unwrap();
        check_regular_or_absent(&d.path().join("absent")).unwrap();
        // Appending keeps what is there, and the descriptor blocks again (a regular one).
        use std::io::Write as _;
        append_regular(&file).unwrap().write_all(b"+").unwrap();
        assert_eq!(read_to_string(&file).unwrap(), "text+");
    }
}
