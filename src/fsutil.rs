//! File access rules shared by every reader and writer of checkup.
//!
//! **Reading.** [`open_regular`] opens only regular files: a FIFO would block the open (or the
//! read) forever and a device such as `/dev/zero` never ends, so either is an error naming the
//! kind of file. [`read_regular`] also bounds how many bytes are read.
//!
//! **Writing.** Every file checkup writes goes to a temporary file `.NAME.PID.tmp` in the same
//! folder and is renamed over the target only once it is complete and flushed, so an interrupted
//! run never leaves a truncated model, study or data file behind. The rules around that:
//!
//! * Only a regular file or a new name is written: an existing FIFO, device, socket or folder of
//!   that name is an error, never replaced (as root, replacing `/dev/null` would break the system).
//! * An advisory lock ([`OutputLock`], `flock` on `.NAME.lock` beside the target, removed when
//!   released) is held while writing; a second process writing the same name at the same time
//!   fails with [`io::ErrorKind::WouldBlock`] and a message saying so. A command that writes
//!   several files that belong together (`train`: the bundle and its losses) holds the lock for the
//!   whole command; within one process the lock is re-entrant, so its writes still go through.
//! * Temporary files `.NAME.PID.tmp` left by a process that no longer exists (killed during a
//!   write) are removed by the next write of `NAME` (a process lists each folder once, at its
//!   first write there).

use std::collections::HashMap;
use std::fs::{self, File, OpenOptions};
use std::io::{self, BufWriter, Read, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// What kind of file `m` describes, for messages (`a FIFO`, `a character device`, ...).
fn kind_of(m: &fs::Metadata) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    let t = m.file_type();
    if t.is_file() {
        "a regular file"
    } else if t.is_dir() {
        "a folder"
    } else if t.is_fifo() {
        "a FIFO"
    } else if t.is_char_device() {
        "a character device"
    } else if t.is_block_device() {
        "a block device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    }
}

fn not_regular(m: &fs::Metadata) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, format!("not a regular file ({})", kind_of(m)))
}

/// Opens `path` for reading if it is a regular file (symbolic links followed). A FIFO, device,
/// socket or folder is an [`io::ErrorKind::InvalidInput`] error saying which it is. The open
/// itself does not block: it is non-blocking, and the file type is checked on the opened file.
/// The largest text table read whole: a manifest or a `channels.csv` (64 MiB).
pub const MAX_TABLE_BYTES: u64 = 64 << 20;

pub fn open_regular(path: &Path) -> io::Result<File> {
    use std::os::unix::fs::OpenOptionsExt;
    // Checked before opening too, so a FIFO is not even opened (opening one wakes a writer).
    let m = fs::metadata(path)?;
    if !m.is_file() {
        return Err(not_regular(&m));
    }
    let file = OpenOptions::new().read(true).custom_flags(libc::O_NONBLOCK).open(path)?;
    let m = file.metadata()?;
    if !m.is_file() {
        return Err(not_regular(&m));
    }
    Ok(file)
}

/// Reads the whole of the regular file `path`, refusing one longer than `max` bytes (an
/// [`io::ErrorKind::InvalidData`] error naming the limit) without reading past it.
pub fn read_regular(path: &Path, max: u64) -> io::Result<Vec<u8>> {
    let file = open_regular(path)?;
    let len = file.metadata()?.len();
    let too_large =
        || io::Error::new(io::ErrorKind::InvalidData, format!("the file is larger than the limit of {max} bytes"));
    if len > max {
        return Err(too_large());
    }
    // The length can change while reading: read at most one byte past the limit to tell.
    let mut bytes = Vec::with_capacity(usize::try_from(len).unwrap_or(0));
    file.take(max.saturating_add(1)).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max {
        return Err(too_large());
    }
    Ok(bytes)
}

/// [`read_regular`] as UTF-8 text (invalid UTF-8 is an [`io::ErrorKind::InvalidData`] error).
pub fn read_regular_string(path: &Path, max: u64) -> io::Result<String> {
    String::from_utf8(read_regular(path, max)?)
        .map_err(|_| io::Error::new(io::ErrorKind::InvalidData, "the file is not valid UTF-8"))
}

/// The folder and file name of a write target.
fn split_target(path: &Path) -> io::Result<(&Path, &std::ffi::OsStr)> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, format!("{}: not a file path", path.display())))?;
    Ok((dir, name))
}

/// Checks that `path` may be written: it does not exist, or it is a regular file (through any
/// symbolic link). Anything else is an [`io::ErrorKind::InvalidInput`] error.
pub fn check_writable_target(path: &Path) -> io::Result<()> {
    match fs::metadata(path) {
        Ok(m) if m.is_file() => Ok(()),
        Ok(m) => Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("{} (checkup writes only over a regular file or a new name)", not_regular(&m)),
        )),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e),
    }
}

/// Lock files this process holds, with how many [`OutputLock`]s share each (re-entrancy).
static HELD: Mutex<Option<HashMap<PathBuf, usize>>> = Mutex::new(None);

fn held<R>(f: impl FnOnce(&mut HashMap<PathBuf, usize>) -> R) -> R {
    let mut g = HELD.lock().unwrap_or_else(|p| p.into_inner());
    f(g.get_or_insert_with(HashMap::new))
}

/// The advisory lock on one output name; see the module documentation. Released on drop.
#[derive(Debug)]
pub struct OutputLock {
    lock_path: PathBuf,
    /// The locked file; `None` for a nested lock of a name this process already holds.
    file: Option<File>,
}

impl OutputLock {
    /// Takes the lock on writing `target`, without waiting: if another process holds it, the
    /// error ([`io::ErrorKind::WouldBlock`]) says so. Re-entrant within this process.
    pub fn acquire(target: &Path) -> io::Result<OutputLock> {
        let (dir, name) = split_target(target)?;
        let lock_path = dir.join(format!(".{}.lock", name.to_string_lossy()));
        let nested = held(|h| match h.get_mut(&lock_path) {
            Some(n) => {
                *n += 1;
                true
            }
            None => false,
        });
        if nested {
            return Ok(OutputLock { lock_path, file: None });
        }
        // The holder removes the lock file when it releases: a file opened just before that is
        // no longer the lock file, so after locking, check the name still leads to it.
        for _ in 0..16 {
            let file = OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&lock_path)?;
            match file.try_lock() {
                Ok(()) => {}
                Err(fs::TryLockError::WouldBlock) => {
                    return Err(io::Error::new(
                        io::ErrorKind::WouldBlock,
                        format!(
                            "another process is writing {} (it holds {}); wait for it to finish",
                            target.display(),
                            lock_path.display()
                        ),
                    ));
                }
                Err(fs::TryLockError::Error(e)) => return Err(e),
            }
            if same_file(&file, &lock_path) {
                held(|h| h.insert(lock_path.clone(), 1));
                return Ok(OutputLock { lock_path, file: Some(file) });
            }
        }
        Err(io::Error::other(format!("{}: the lock file keeps changing", lock_path.display())))
    }
}

fn same_file(file: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

impl Drop for OutputLock {
    fn drop(&mut self) {
        let last = held(|h| match h.get_mut(&self.lock_path) {
            Some(n) if *n > 1 => {
                *n -= 1;
                false
            }
            _ => {
                h.remove(&self.lock_path);
                true
            }
        });
        if last && self.file.is_some() {
            // Removed while still locked, so no other process can hold a lock on this file.
            let _ = fs::remove_file(&self.lock_path);
        }
    }
}

/// Whether process `pid` exists (on this machine, in this pid namespace).
fn process_alive(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else { return false };
    // SAFETY: signal 0 only checks that the process exists and may be signalled.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || io::Error::last_os_error().raw_os_error() != Some(libc::ESRCH)
}

/// The temporary files `.NAME.PID.tmp` of other processes in each folder this process has
/// written to, by `NAME`: listed once per folder (a simulator writing thousands of runs into one
/// folder must not list it once per file), consumed by the writes of each name.
type Temps = HashMap<PathBuf, HashMap<String, Vec<(u32, PathBuf)>>>;
static TEMPS: Mutex<Option<Temps>> = Mutex::new(None);

/// `.NAME.PID.tmp` as (NAME, PID).
fn parse_temp(file_name: &str) -> Option<(&str, u32)> {
    let (name, pid) = file_name.strip_prefix('.')?.strip_suffix(".tmp")?.rsplit_once('.')?;
    Some((name, pid.parse().ok()?))
}

/// Removes the `.NAME.PID.tmp` files in `dir` of processes that no longer exist.
fn remove_stale_temps(dir: &Path, name: &str) {
    let mut g = TEMPS.lock().unwrap_or_else(|p| p.into_inner());
    let by_name = g.get_or_insert_with(HashMap::new).entry(dir.to_path_buf()).or_insert_with(|| {
        let mut m: HashMap<String, Vec<(u32, PathBuf)>> = HashMap::new();
        for e in fs::read_dir(dir).into_iter().flatten().flatten() {
            let file_name = e.file_name();
            if let Some((n, pid)) = file_name.to_str().and_then(parse_temp)
                && pid != std::process::id()
            {
                m.entry(n.to_string()).or_default().push((pid, e.path()));
            }
        }
        m
    });
    for (pid, path) in by_name.remove(name).unwrap_or_default() {
        if !process_alive(pid) && fs::symlink_metadata(&path).is_ok_and(|m| m.is_file()) {
            let _ = fs::remove_file(path);
        }
    }
}

/// Writes `path` atomically: `write` fills a buffered temporary file next to `path`, which is
/// synced and renamed over `path`, under the output's [`OutputLock`]. `path` must be a regular
/// file or a new name ([`check_writable_target`]). On any error the temporary file is removed
/// and `path` is left as it was.
pub fn write_atomic<F>(path: &Path, write: F) -> io::Result<()>
where
    F: FnOnce(&mut BufWriter<File>) -> io::Result<()>,
{
    let (dir, name) = split_target(path)?;
    check_writable_target(path)?;
    let _lock = OutputLock::acquire(path)?;
    let name = name.to_string_lossy();
    remove_stale_temps(dir, &name);
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    // A leftover of this pid (an earlier process with the same id) is replaced; anything but a
    // regular file of that name is not.
    if fs::symlink_metadata(&tmp).is_ok_and(|m| m.is_file()) {
        fs::remove_file(&tmp)?;
    }
    let mut created = false;
    let result = (|| {
        let file = OpenOptions::new().write(true).create_new(true).open(&tmp)?;
        created = true;
        let mut w = BufWriter::new(file);
        write(&mut w)?;
        let f = w.into_inner().map_err(|e| e.into_error())?;
        f.sync_all()?;
        check_writable_target(path)?;
        fs::rename(&tmp, path)
    })();
    if result.is_err() && created {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Writes `bytes` to `path` atomically.
pub fn write_bytes_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    write_atomic(path, |w| w.write_all(bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mkfifo(p: &Path) {
        use std::os::unix::ffi::OsStrExt;
        let c = std::ffi::CString::new(p.as_os_str().as_bytes()).unwrap();
        // SAFETY: a valid NUL-terminated path.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    }

    #[test]
    fn replaces_whole_file_and_leaves_no_temp() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_bytes_atomic(&p, b"first").unwrap();
        write_bytes_atomic(&p, b"second").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"second");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1, "no temp or lock file stays");
    }

    #[test]
    fn failed_write_keeps_old_content() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        write_bytes_atomic(&p, b"old").unwrap();
        let r = write_atomic(&p, |w| {
            w.write_all(b"partial")?;
            Err(io::Error::other("boom"))
        });
        assert!(r.is_err());
        assert_eq!(fs::read(&p).unwrap(), b"old");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn only_regular_files_are_read() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("f");
        mkfifo(&fifo);
        let e = open_regular(&fifo).unwrap_err();
        assert_eq!(e.kind(), io::ErrorKind::InvalidInput);
        assert!(e.to_string().contains("FIFO"), "{e}");
        let e = read_regular(Path::new("/dev/zero"), 1 << 20).unwrap_err();
        assert!(e.to_string().contains("character device"), "{e}");
        assert!(read_regular(dir.path(), 10).unwrap_err().to_string().contains("folder"));
        let p = dir.path().join("a");
        fs::write(&p, b"12345").unwrap();
        assert_eq!(read_regular(&p, 5).unwrap(), b"12345");
        assert!(read_regular(&p, 4).unwrap_err().to_string().contains("limit of 4 bytes"));
    }

    #[test]
    fn only_regular_files_or_new_names_are_written() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("f");
        mkfifo(&fifo);
        let e = write_bytes_atomic(&fifo, b"x").unwrap_err();
        assert!(e.to_string().contains("FIFO"), "{e}");
        let m = fs::symlink_metadata(&fifo).unwrap();
        assert!(std::os::unix::fs::FileTypeExt::is_fifo(&m.file_type()), "the FIFO is still there");
        let e = write_bytes_atomic(Path::new("/dev/null"), b"x").unwrap_err();
        assert!(e.to_string().contains("character device"), "{e}");
        let sub = dir.path().join("sub");
        fs::create_dir(&sub).unwrap();
        assert!(write_bytes_atomic(&sub, b"x").unwrap_err().to_string().contains("folder"));
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 2, "no temp or lock file stays");
    }

    #[test]
    fn a_second_process_cannot_take_a_held_lock() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.ckp");
        let lock = OutputLock::acquire(&p).unwrap();
        // Nested in this process: allowed, and writing still works.
        write_bytes_atomic(&p, b"x").unwrap();
        let lock_file = dir.path().join(".m.ckp.lock");
        assert!(lock_file.exists());
        // Another open file description (what another process has) cannot lock it.
        let other = File::options().read(true).write(true).open(&lock_file).unwrap();
        assert!(matches!(other.try_lock(), Err(fs::TryLockError::WouldBlock)));
        drop(other);
        drop(lock);
        assert!(!lock_file.exists(), "the lock file is removed on release");
        let again = OutputLock::acquire(&p).unwrap();
        drop(again);
    }

    #[test]
    fn temp_names_parse() {
        assert_eq!(parse_temp(".m.ckp.123.tmp"), Some(("m.ckp", 123)));
        assert_eq!(parse_temp(".a.12x.tmp"), None);
        assert_eq!(parse_temp("m.ckp.123.tmp"), None);
        assert_eq!(parse_temp(".m.ckp.lock"), None);
    }

    #[test]
    fn stale_temps_of_dead_processes_are_removed() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.ckp");
        // A process that has exited: its pid is free (until reused, which a test cannot rule
        // out, but a just-reaped child's pid is not handed out again at once).
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let dead = child.id();
        child.wait().unwrap();
        let stale = dir.path().join(format!(".m.ckp.{dead}.tmp"));
        fs::write(&stale, b"half").unwrap();
        // A live process's temp (pid 1 exists) and another name's temp stay.
        let live = dir.path().join(".m.ckp.1.tmp");
        fs::write(&live, b"busy").unwrap();
        let other = dir.path().join(format!(".n.ckp.{dead}.tmp"));
        fs::write(&other, b"other").unwrap();
        write_bytes_atomic(&p, b"x").unwrap();
        assert!(!stale.exists());
        assert!(live.exists() && other.exists());
    }
}
