//! Where a watched run's bytes come from: a file that a logger appends to (it may not exist yet,
//! and its last line may be incomplete), or any reader such as standard input.

use std::fs::File;
use std::io::{self, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::time::Duration;

/// What one poll of a source gave.
#[derive(Debug)]
pub enum Chunk {
    /// New bytes (never empty).
    Data(Vec<u8>),
    /// Nothing new within the wait.
    Nothing,
    /// The input ended (a reader's end of file; a followed file never ends by itself).
    End,
}

/// A source of bytes, polled by the watcher.
pub trait Source {
    /// New bytes, waiting at most about `wait` for them.
    fn poll(&mut self, wait: Duration) -> io::Result<Chunk>;
    /// The name used in messages (the file path, or `<stdin>`).
    fn name(&self) -> &Path;
}

/// Largest piece read at once from a followed file.
const READ_CHUNK: usize = 1 << 20;

/// Follows a file being appended to, like `tail -f`: a file that does not exist yet is waited
/// for; what has been read is never read again; a file that becomes shorter than what was read
/// (truncated or replaced) is an error.
#[derive(Debug)]
pub struct FollowFile {
    path: PathBuf,
    file: Option<File>,
    offset: u64,
    buf: Vec<u8>,
}

impl FollowFile {
    /// Follows `path` from its beginning.
    pub fn new(path: &Path) -> Self {
        FollowFile { path: path.to_path_buf(), file: None, offset: 0, buf: vec![0; READ_CHUNK] }
    }
}

impl Source for FollowFile {
    fn poll(&mut self, wait: Duration) -> io::Result<Chunk> {
        if self.file.is_none() {
            match File::open(&self.path) {
                Ok(f) => self.file = Some(f),
                Err(e) if e.kind() == io::ErrorKind::NotFound => {
                    std::thread::sleep(wait);
                    return Ok(Chunk::Nothing);
                }
                Err(e) => return Err(e),
            }
        }
        let Some(file) = self.file.as_mut() else { return Ok(Chunk::Nothing) };
        let len = file.metadata()?.len();
        if len < self.offset {
            return Err(io::Error::other(format!(
                "the file shrank from {} to {len} bytes while it was followed (truncated or replaced)",
                self.offset
            )));
        }
        if len == self.offset {
            std::thread::sleep(wait);
            return Ok(Chunk::Nothing);
        }
        file.seek(SeekFrom::Start(self.offset))?;
        let want = ((len - self.offset) as usize).min(self.buf.len());
        let n = file.read(&mut self.buf[..want])?;
        if n == 0 {
            std::thread::sleep(wait);
            return Ok(Chunk::Nothing);
        }
        self.offset += n as u64;
        Ok(Chunk::Data(self.buf[..n].to_vec()))
    }

    fn name(&self) -> &Path {
        &self.path
    }
}

/// Any reader (standard input, a pipe), read on a thread of its own so that the watcher can wait
/// with a timeout; ends at the reader's end of file.
pub struct ReaderSource {
    name: PathBuf,
    rx: Receiver<io::Result<Vec<u8>>>,
    ended: bool,
}

impl ReaderSource {
    /// Reads `reader` until its end, naming it `name` in messages.
    pub fn new<R: Read + Send + 'static>(mut reader: R, name: &str) -> Self {
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut buf = vec![0u8; 1 << 16];
            loop {
                match reader.read(&mut buf) {
                    Ok(0) => break,
                    Ok(n) => {
                        if tx.send(Ok(buf[..n].to_vec())).is_err() {
                            break;
                        }
                    }
                    Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
                    Err(e) => {
                        let _ = tx.send(Err(e));
                        break;
                    }
                }
            }
        });
        ReaderSource { name: PathBuf::from(name), rx, ended: false }
    }

    /// Standard input, named `<stdin>`.
    pub fn stdin() -> Self {
        ReaderSource::new(io::stdin(), "<stdin>")
    }
}

impl Source for ReaderSource {
    fn poll(&mut self, wait: Duration) -> io::Result<Chunk> {
        if self.ended {
            return Ok(Chunk::End);
        }
        match self.rx.recv_timeout(wait) {
            Ok(Ok(mut bytes)) => {
                // Take everything that is already waiting, so that a watcher that fell behind
                // catches up in one batch instead of one small read at a time.
                while bytes.len() < READ_CHUNK {
                    match self.rx.try_recv() {
                        Ok(Ok(more)) => bytes.extend_from_slice(&more),
                        Ok(Err(e)) => return Err(e),
                        Err(_) => break,
                    }
                }
                Ok(Chunk::Data(bytes))
            }
            Ok(Err(e)) => Err(e),
            Err(RecvTimeoutError::Timeout) => Ok(Chunk::Nothing),
            Err(RecvTimeoutError::Disconnected) => {
                self.ended = true;
                Ok(Chunk::End)
            }
        }
    }

    fn name(&self) -> &Path {
        &self.name
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    #[test]
    fn follows_a_file_that_appears_and_grows() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.csv");
        let mut s = FollowFile::new(&p);
        let w = Duration::from_millis(1);
        assert!(matches!(s.poll(w).unwrap(), Chunk::Nothing), "not there yet");
        let mut f = File::create(&p).unwrap();
        assert!(matches!(s.poll(w).unwrap(), Chunk::Nothing), "empty");
        f.write_all(b"time,a\n0,").unwrap();
        assert!(matches!(s.poll(w).unwrap(), Chunk::Data(d) if d == b"time,a\n0,"));
        f.write_all(b"1\n").unwrap();
        assert!(matches!(s.poll(w).unwrap(), Chunk::Data(d) if d == b"1\n"));
        assert!(matches!(s.poll(w).unwrap(), Chunk::Nothing));
        f.set_len(3).unwrap();
        assert!(s.poll(w).unwrap_err().to_string().contains("shrank"));
    }

    #[test]
    fn reader_source_ends_at_eof() {
        let mut s = ReaderSource::new(io::Cursor::new(b"abc".to_vec()), "<test>");
        let mut got = Vec::new();
        loop {
            match s.poll(Duration::from_millis(200)).unwrap() {
                Chunk::Data(d) => got.extend(d),
                Chunk::Nothing => {}
                Chunk::End => break,
            }
        }
        assert_eq!(got, b"abc");
        assert_eq!(s.name(), Path::new("<test>"));
    }
}
