//! Atomic file output: write to a temporary file beside the target, then rename over it,
//! so a reader never sees a half-written file and a failed write leaves nothing behind.
use crate::error::{FormatError, Result};
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Removes the temporary file unless the write was committed — also when the writer
/// closure panics.
struct TempGuard {
    path: PathBuf,
    committed: bool,
}

impl Drop for TempGuard {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

fn temp_path_for(target: &Path) -> PathBuf {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = target.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "out".into());
    let tmp = format!(".{name}.tmp-{}-{n}", std::process::id());
    match target.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir.join(tmp),
        _ => PathBuf::from(tmp),
    }
}

/// Writes `path` atomically: `body` writes into a buffered temporary file in the same
/// directory (so the final rename cannot cross file systems); on success the data is
/// flushed, synced and renamed onto `path`. On any error the temporary file is removed and
/// `path` is left as it was.
pub fn write_atomically<F>(path: &Path, body: F) -> Result<()>
where
    F: FnOnce(&mut BufWriter<File>) -> Result<()>,
{
    if path.as_os_str().is_empty() || path.file_name().is_none() {
        return Err(FormatError::InvalidOption { path: path.to_owned(), detail: "output path has no file name".into() });
    }
    if path.is_dir() {
        return Err(FormatError::io(
            path,
            std::io::Error::new(std::io::ErrorKind::IsADirectory, "output path is a directory"),
        ));
    }
    let tmp = temp_path_for(path);
    let file = OpenOptions::new().write(true).create_new(true).open(&tmp).map_err(|e| FormatError::io(path, e))?;
    let mut guard = TempGuard { path: tmp, committed: false };
    let mut w = BufWriter::with_capacity(1 << 16, file);
    body(&mut w)?;
    w.flush().map_err(|e| FormatError::io(path, e))?;
    let file = w.into_inner().map_err(|e| FormatError::io(path, e.into_error()))?;
    // Without the sync a crash after the rename could leave an empty file under the final name.
    file.sync_all().map_err(|e| FormatError::io(path, e))?;
    drop(file);
    std::fs::rename(&guard.path, path).map_err(|e| FormatError::io(path, e))?;
    guard.committed = true;
    Ok(())
}

/// Wraps an I/O error from writing into the temporary file as a [`FormatError::Io`] on
/// the target path.
pub(crate) fn wio(path: &Path) -> impl Fn(std::io::Error) -> FormatError + '_ {
    move |e| FormatError::io(path, e)
}
