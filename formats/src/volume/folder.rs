//! Folders of section images: which files are sections, their order and numbering, the
//! image kind by content, and the `stack.json` sidecar.
use super::natural::{check_numbering, natural_cmp, NumberingGap};
use crate::error::{FormatError, Position, Result};
use serde::{Deserialize, Serialize};
use std::io::Read;
use std::path::{Path, PathBuf};

/// Name of the calibration sidecar a folder stack may carry.
pub const SIDECAR: &str = "stack.json";

/// The image kind of a file, from its first bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ImageKind {
    Tiff,
    Png,
}

impl ImageKind {
    pub fn name(self) -> &'static str {
        match self {
            ImageKind::Tiff => "TIFF",
            ImageKind::Png => "PNG",
        }
    }
}

fn is_image_name(name: &str) -> bool {
    // Dot files are skipped: `._slice_001.tif` resource forks from macOS copies are not
    // images, nor are editors' hidden temporaries.
    if name.starts_with('.') {
        return false;
    }
    let ext = Path::new(name).extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
    matches!(ext.as_deref(), Some("tif" | "tiff" | "png"))
}

/// The section images of `dir` (`.tif`, `.tiff`, `.png`, any case; dot files skipped) in
/// natural order of their names.
pub(crate) fn list_images(dir: &Path) -> Result<Vec<PathBuf>> {
    let io = |e| FormatError::io(dir, e);
    let mut files: Vec<(String, PathBuf)> = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let entry = entry.map_err(io)?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if !is_image_name(&name) {
            continue;
        }
        let path = entry.path();
        // Follows symbolic links: a folder of links to sections is a stack too.
        if std::fs::metadata(&path).map(|m| m.is_file()).unwrap_or(false) {
            files.push((name, path));
        }
    }
    files.sort_by(|a, b| natural_cmp(&a.0, &b.0));
    Ok(files.into_iter().map(|(_, p)| p).collect())
}

/// Fails when the files' numbering (their last run of digits) has a gap or a duplicate.
pub(crate) fn check_folder_numbering(dir: &Path, files: &[PathBuf]) -> Result<()> {
    let stems: Vec<String> = files.iter().map(|p| p.file_stem().unwrap_or_default().to_string_lossy().into_owned()).collect();
    let refs: Vec<&str> = stems.iter().map(String::as_str).collect();
    let name = |i: usize| files[i].file_name().unwrap_or_default().to_string_lossy().into_owned();
    match check_numbering(&refs) {
        None => Ok(()),
        Some(NumberingGap::Missing { missing, before, after }) => Err(FormatError::MissingSection {
            path: dir.to_owned(),
            detail: format!("number {missing} is absent: the numbering jumps from {} to {}", name(before), name(after)),
        }),
        Some(NumberingGap::Duplicate { number, first, second }) => Err(FormatError::MissingSection {
            path: dir.to_owned(),
            detail: format!("number {number} is used twice, by {} and {}: the order of sections is ambiguous", name(first), name(second)),
        }),
    }
}

/// The kind of an image from its magic bytes.
pub(crate) fn image_kind(path: &Path) -> Result<ImageKind> {
    let mut f = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
    let mut magic = [0u8; 8];
    let mut n = 0;
    while n < magic.len() {
        match f.read(&mut magic[n..]) {
            Ok(0) => break,
            Ok(k) => n += k,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(FormatError::io(path, e)),
        }
    }
    if n == 0 {
        return Err(FormatError::Empty { path: path.to_owned() });
    }
    let m = &magic[..n];
    if m.starts_with(b"II*\0") || m.starts_with(b"MM\0*") || m.starts_with(b"II+\0") || m.starts_with(b"MM\0+") {
        Ok(ImageKind::Tiff)
    } else if m.starts_with(b"\x89PNG\r\n\x1a\n") {
        Ok(ImageKind::Png)
    } else {
        Err(FormatError::Malformed {
            path: path.to_owned(),
            at: Position::Byte(0),
            detail: format!("not a TIFF or PNG image (starts with {:02x?})", m),
        })
    }
}

/// The `stack.json` sidecar: calibration and shape of a folder stack.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct Sidecar {
    /// Always `"mesometry-stack"`.
    #[serde(default)]
    pub format: Option<String>,
    /// In-plane pixel size, µm.
    #[serde(default)]
    pub pixel_um: Option<f64>,
    /// Section thickness, µm.
    #[serde(default)]
    pub slice_um: Option<f64>,
    /// Number of sections.
    #[serde(default)]
    pub sections: Option<usize>,
    /// (nx, ny).
    #[serde(default)]
    pub dims: Option<[usize; 2]>,
    /// 8 or 16.
    #[serde(default)]
    pub bit_depth: Option<u8>,
}

/// Reads `dir/stack.json` when present.
pub(crate) fn read_sidecar(dir: &Path) -> Result<Option<Sidecar>> {
    let path = dir.join(SIDECAR);
    let text = match std::fs::read(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(FormatError::io(&path, e)),
    };
    let s: Sidecar = serde_json::from_slice(&text).map_err(|e| FormatError::Malformed {
        path: path.clone(),
        at: Position::LineColumn { line: e.line() as u64, column: e.column() as u64 },
        detail: format!("stack sidecar: {e}"),
    })?;
    for (name, v) in [("pixel_um", s.pixel_um), ("slice_um", s.slice_um)] {
        if let Some(v) = v {
            if !(v.is_finite() && v > 0.0) {
                return Err(FormatError::Malformed {
                    path,
                    at: Position::Unknown,
                    detail: format!("stack sidecar: {name} = {v} is not a positive size in µm"),
                });
            }
        }
    }
    Ok(Some(s))
}
