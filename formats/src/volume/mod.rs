//! Section stacks: reading and writing the block-face images of serial-sectioning
//! microscopy (DVI) one section at a time.
//!
//! Four layouts ([`StackFormat`]):
//! - a **folder** of 2-D images, one per section — TIFF (8/16-bit gray, uncompressed,
//!   LZW, Deflate or PackBits) or PNG (8/16-bit gray) — taken in natural order of the
//!   file names (`slice2` before `slice10`, see [`natural_cmp`]), with an optional
//!   `stack.json` sidecar giving the pixel size and section thickness;
//! - a **multi-page TIFF**, one page per section;
//! - **NRRD**: a `.nhdr` header with a detached raw data file, or a `.nrrd` with the
//!   samples after the header (see the `nrrd` module notes for the fields read).
//!
//! Streaming: a [`StackReader`] holds at most one decoded section (a byte buffer reused
//! from call to call); a raw NRRD section is one seek and one read. A [`StackWriter`]
//! writes each section as it is given and keeps nothing but a scratch buffer.
//!
//! Checks: every section must have the first one's size and pixel type; a folder's file
//! numbers (the last run of digits in the names, when all names share one pattern) must
//! be consecutive; RGB, palette, alpha, signed or floating-point samples are refused
//! ([`FormatError::UnsupportedPixelType`], not converted); a header claiming more data
//! than its file holds is refused before anything is allocated from its sizes. Every
//! error names the file — for a folder, the section file.
//!
//! Calibration ([`StackInfo::pixel_um`], [`StackInfo::slice_um`]), all in µm: from a
//! folder's `stack.json`; else from an ImageJ-style TIFF description (`unit=micron`,
//! `spacing=` and `XResolution` in pixels per unit, as Fiji writes and as this writer
//! writes); from a NRRD's `spacings` / `space directions` (micrometres unless a unit is
//! given). Absent otherwise: then the caller supplies it (the command line's `--pixel`
//! and `--slice`).
use crate::error::{FormatError, Position, Result};
use std::fs::File;
use std::io::{BufReader, BufWriter, Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

mod folder;
mod natural;
mod nrrd;
mod png_stack;
mod tiff_stack;

pub use folder::SIDECAR;
pub use natural::natural_cmp;
use tiff_stack::{page_shape, read_page, tiff_error, widen, Order, PageShape};

/// How a section stack is stored.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StackFormat {
    /// A folder of single-image TIFF files, one per section.
    TiffFolder,
    /// A folder of PNG files, one per section.
    PngFolder,
    /// One TIFF file, one page per section.
    MultiPageTiff,
    /// A NRRD header (`.nhdr` with a detached `.raw` data file, or `.nrrd` with the data
    /// attached), raw encoding.
    Nrrd,
}

impl StackFormat {
    /// A short name for messages: `TIFF folder`, `PNG folder`, `multi-page TIFF`, `NRRD`.
    pub fn name(self) -> &'static str {
        match self {
            StackFormat::TiffFolder => "TIFF folder",
            StackFormat::PngFolder => "PNG folder",
            StackFormat::MultiPageTiff => "multi-page TIFF",
            StackFormat::Nrrd => "NRRD",
        }
    }

    fn is_folder(self) -> bool {
        matches!(self, StackFormat::TiffFolder | StackFormat::PngFolder)
    }
}

impl std::fmt::Display for StackFormat {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Shape, sample width and calibration of a stack.
#[derive(Debug, Clone, PartialEq)]
pub struct StackInfo {
    /// Section size (nx, ny): columns i, rows j.
    pub dims: [usize; 2],
    /// Number of sections (the cutting axis, k).
    pub sections: usize,
    /// Bits per sample: 8 or 16.
    pub bit_depth: u8,
    /// In-plane pixel size, µm, when the stack records it.
    pub pixel_um: Option<f64>,
    /// Section thickness, µm, when the stack records it.
    pub slice_um: Option<f64>,
    /// How the stack is stored.
    pub format: StackFormat,
}

impl StackInfo {
    /// Samples in one section, nx·ny.
    pub fn section_len(&self) -> usize {
        self.dims[0] * self.dims[1]
    }
}

/// The format of the stack at `path`: an existing folder is a TIFF or PNG folder by the
/// content of its first image (a folder without images is taken as a TIFF folder, the
/// writer's default; reading it fails with [`FormatError::NoSections`]); `.tif`/`.tiff` is a
/// multi-page TIFF (a single page is a one-section stack); `.nrrd`/`.nhdr` is NRRD; a
/// path that does not exist and has no extension is a TIFF folder to be written.
///
/// # Example
/// ```
/// use mesometry_formats::volume::{format_from_path, StackFormat};
/// use std::path::Path;
/// assert_eq!(format_from_path(Path::new("scan.TIF")).unwrap(), StackFormat::MultiPageTiff);
/// assert_eq!(format_from_path(Path::new("scan.nhdr")).unwrap(), StackFormat::Nrrd);
/// assert!(format_from_path(Path::new("scan.docx")).is_err());
/// ```
pub fn format_from_path(path: &Path) -> Result<StackFormat> {
    if path.is_dir() {
        let files = folder::list_images(path)?;
        return match files.first() {
            None => Ok(StackFormat::TiffFolder),
            Some(f) => Ok(match folder::image_kind(f)? {
                folder::ImageKind::Tiff => StackFormat::TiffFolder,
                folder::ImageKind::Png => StackFormat::PngFolder,
            }),
        };
    }
    let ext = path.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
    match ext.as_deref() {
        Some("tif" | "tiff") => Ok(StackFormat::MultiPageTiff),
        Some("nrrd" | "nhdr") => Ok(StackFormat::Nrrd),
        Some("png") => Err(FormatError::UnknownFormat {
            path: path.to_owned(),
            detail: "a single PNG image is not a stack: give the folder of section images".into(),
        }),
        None if !path.exists() => Ok(StackFormat::TiffFolder),
        Some(e) => Err(FormatError::UnknownFormat {
            path: path.to_owned(),
            detail: format!("'.{e}' is not a section-stack format (use a folder of .tif/.png images, .tif, .nrrd or .nhdr)"),
        }),
        None => Err(FormatError::UnknownFormat {
            path: path.to_owned(),
            detail: "not a folder and no extension (use a folder of .tif/.png images, .tif, .nrrd or .nhdr)".into(),
        }),
    }
}

/// Where the sections come from.
enum Source {
    Folder { files: Vec<PathBuf>, kind: folder::ImageKind, shape: PageShape },
    MultiPage { decoder: Box<tiff::decoder::Decoder<BufReader<File>>>, file_len: u64, shape: PageShape },
    Raw { file: File, data_path: PathBuf, offset: u64, big_endian: bool },
}

/// Reads a section stack one section at a time.
///
/// # Example
/// ```
/// use mesometry_formats::volume::{StackFormat, StackReader, StackWriter};
/// let dir = tempfile::tempdir().unwrap();
/// let path = dir.path().join("scan.nhdr");
/// let mut w = StackWriter::create(&path, StackFormat::Nrrd, [3, 2], 8, 1.77, 0.55).unwrap();
/// for k in 0..4u16 {
///     w.write_section(&[k, 1, 2, 3, 4, 255]).unwrap();
/// }
/// w.finish(4).unwrap();
///
/// let mut r = StackReader::open(&path).unwrap();
/// assert_eq!(r.info().dims, [3, 2]);
/// assert_eq!(r.info().sections, 4);
/// assert_eq!(r.info().pixel_um, Some(1.77));
/// let mut section = vec![0u16; 6];
/// r.read_section(2, &mut section).unwrap();
/// assert_eq!(section, [2, 1, 2, 3, 4, 255]);
/// ```
pub struct StackReader {
    path: PathBuf,
    info: StackInfo,
    source: Source,
    /// The one decoded section (bytes) the reader keeps.
    buf: Vec<u8>,
}

impl std::fmt::Debug for StackReader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StackReader").field("path", &self.path).field("info", &self.info).finish_non_exhaustive()
    }
}

/// Prefixes a page number to a per-page error's detail.
fn on_page(e: FormatError, page: usize) -> FormatError {
    match e {
        FormatError::Malformed { path, at, detail } => FormatError::Malformed { path, at, detail: format!("page {page}: {detail}") },
        FormatError::Truncated { path, at, detail } => FormatError::Truncated { path, at, detail: format!("page {page}: {detail}") },
        FormatError::UnknownFormat { path, detail } => FormatError::UnknownFormat { path, detail: format!("page {page}: {detail}") },
        FormatError::UnsupportedPixelType { path, found } => FormatError::UnsupportedPixelType { path, found: format!("{found} on page {page}") },
        other => other,
    }
}

fn mismatch_detail(got: PageShape, want: PageShape) -> String {
    format!(
        "{}×{} pixels, {}-bit, but the stack's sections are {}×{} pixels, {}-bit",
        got.nx, got.ny, got.bit_depth, want.nx, want.ny, want.bit_depth
    )
}

fn file_name(p: &Path) -> String {
    p.file_name().unwrap_or(p.as_os_str()).to_string_lossy().into_owned()
}

fn open_tiff(path: &Path) -> Result<(tiff::decoder::Decoder<BufReader<File>>, u64)> {
    let f = File::open(path).map_err(|e| FormatError::io(path, e))?;
    let len = f.metadata().map_err(|e| FormatError::io(path, e))?.len();
    if len == 0 {
        return Err(FormatError::Empty { path: path.to_owned() });
    }
    let mut reader = BufReader::new(f);
    tiff_stack::check_directory_counts(&mut reader, len, path)?;
    reader.seek(SeekFrom::Start(0)).map_err(|e| FormatError::io(path, e))?;
    let dec = tiff::decoder::Decoder::new(reader).map_err(|e| tiff_error(path, e))?;
    Ok((dec, len))
}

impl StackReader {
    /// Opens a stack: a folder (its images in natural order of their names), a multi-page
    /// TIFF or a NRRD header. Reads every section's header (not its pixels) to check sizes
    /// and pixel types, so a bad stack fails here, naming the file.
    pub fn open(path: impl AsRef<Path>) -> Result<StackReader> {
        let path = path.as_ref();
        if !path.exists() {
            return Err(FormatError::io(path, std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder")));
        }
        match format_from_path(path)? {
            StackFormat::TiffFolder | StackFormat::PngFolder => Self::open_folder(path),
            StackFormat::MultiPageTiff => Self::open_multipage(path),
            StackFormat::Nrrd => Self::open_nrrd(path),
        }
    }

    fn open_folder(dir: &Path) -> Result<StackReader> {
        let files = folder::list_images(dir)?;
        let Some(first) = files.first() else {
            return Err(FormatError::NoSections { path: dir.to_owned(), detail: "no .tif, .tiff or .png images in the folder".into() });
        };
        folder::check_folder_numbering(dir, &files)?;
        let kind = folder::image_kind(first)?;
        let mut shape: Option<PageShape> = None;
        let mut calibration = (None, None);
        for (k, f) in files.iter().enumerate() {
            let this = folder::image_kind(f)?;
            if this != kind {
                return Err(FormatError::SectionMismatch {
                    path: f.clone(),
                    section: k,
                    detail: format!("a {} image, but the stack's first section {} is {}", this.name(), file_name(first), kind.name()),
                });
            }
            let s = match kind {
                folder::ImageKind::Tiff => {
                    let (mut dec, _) = open_tiff(f)?;
                    let s = page_shape(&mut dec, f)?;
                    if k == 0 {
                        calibration = tiff_stack::imagej_calibration(&mut dec);
                    }
                    s
                }
                folder::ImageKind::Png => png_stack::png_shape(f)?,
            };
            match shape {
                None => shape = Some(s),
                Some(want) if want != s => {
                    return Err(FormatError::SectionMismatch {
                        path: f.clone(),
                        section: k,
                        detail: format!("{} (first section: {})", mismatch_detail(s, want), file_name(first)),
                    })
                }
                Some(_) => {}
            }
        }
        let shape = shape.expect("at least one file was checked");
        let (mut pixel_um, mut slice_um) = calibration;
        if let Some(side) = folder::read_sidecar(dir)? {
            let side_path = dir.join(SIDECAR);
            let wrong = |detail: String| FormatError::Malformed { path: side_path.clone(), at: Position::Unknown, detail };
            if let Some(n) = side.sections {
                if n > files.len() {
                    return Err(FormatError::MissingSection {
                        path: dir.to_owned(),
                        detail: format!(
                            "{SIDECAR} declares {n} sections but the folder holds {} images (the last is {})",
                            files.len(),
                            file_name(files.last().expect("non-empty"))
                        ),
                    });
                }
                if n < files.len() {
                    return Err(wrong(format!("declares {n} sections but the folder holds {} images", files.len())));
                }
            }
            if let Some(d) = side.dims {
                if d != [shape.nx, shape.ny] {
                    return Err(wrong(format!("declares {}×{} pixels but the images are {}×{}", d[0], d[1], shape.nx, shape.ny)));
                }
            }
            if let Some(b) = side.bit_depth {
                if b != shape.bit_depth {
                    return Err(wrong(format!("declares {b}-bit samples but the images are {}-bit", shape.bit_depth)));
                }
            }
            pixel_um = side.pixel_um.or(pixel_um);
            slice_um = side.slice_um.or(slice_um);
        }
        let format = match kind {
            folder::ImageKind::Tiff => StackFormat::TiffFolder,
            folder::ImageKind::Png => StackFormat::PngFolder,
        };
        let info = StackInfo { dims: [shape.nx, shape.ny], sections: files.len(), bit_depth: shape.bit_depth, pixel_um, slice_um, format };
        Ok(StackReader { path: dir.to_owned(), info, source: Source::Folder { files, kind, shape }, buf: Vec::new() })
    }

    fn open_multipage(path: &Path) -> Result<StackReader> {
        let (mut dec, file_len) = open_tiff(path)?;
        let shape = page_shape(&mut dec, path).map_err(|e| on_page(e, 0))?;
        let (pixel_um, slice_um) = tiff_stack::imagej_calibration(&mut dec);
        let mut pages = 1usize;
        while dec.more_images() {
            dec.next_image().map_err(|e| on_page(tiff_error(path, e), pages))?;
            let s = page_shape(&mut dec, path).map_err(|e| on_page(e, pages))?;
            if s != shape {
                return Err(FormatError::SectionMismatch {
                    path: path.to_owned(),
                    section: pages,
                    detail: format!("page {pages}: {} (page 0)", mismatch_detail(s, shape)),
                });
            }
            pages += 1;
        }
        let info = StackInfo {
            dims: [shape.nx, shape.ny],
            sections: pages,
            bit_depth: shape.bit_depth,
            pixel_um,
            slice_um,
            format: StackFormat::MultiPageTiff,
        };
        Ok(StackReader { path: path.to_owned(), info, source: Source::MultiPage { decoder: Box::new(dec), file_len, shape }, buf: Vec::new() })
    }

    fn open_nrrd(path: &Path) -> Result<StackReader> {
        let h = nrrd::read_header(path)?;
        let file = File::open(&h.data_path).map_err(|e| FormatError::io(&h.data_path, e))?;
        let info = StackInfo {
            dims: [h.sizes[0], h.sizes[1]],
            sections: h.sizes[2],
            bit_depth: h.bit_depth,
            pixel_um: h.pixel_um,
            slice_um: h.slice_um,
            format: StackFormat::Nrrd,
        };
        Ok(StackReader {
            path: path.to_owned(),
            info,
            source: Source::Raw { file, data_path: h.data_path, offset: h.data_offset, big_endian: h.big_endian },
            buf: Vec::new(),
        })
    }

    /// Shape, sample width and calibration of the stack.
    pub fn info(&self) -> &StackInfo {
        &self.info
    }

    /// The file section `k` is read from, for messages: the section image of a folder,
    /// the TIFF of a multi-page stack, the data file of a NRRD.
    pub fn section_path(&self, k: usize) -> PathBuf {
        match &self.source {
            Source::Folder { files, .. } => files.get(k).cloned().unwrap_or_else(|| self.path.clone()),
            Source::MultiPage { .. } => self.path.clone(),
            Source::Raw { data_path, .. } => data_path.clone(),
        }
    }

    /// Reads section `k` (0-based) into `out` (nx·ny samples, index i + nx·j), 8-bit
    /// samples widened to `u16`.
    pub fn read_section(&mut self, k: usize, out: &mut [u16]) -> Result<()> {
        let n = self.info.section_len();
        if k >= self.info.sections {
            return Err(FormatError::InvalidOption {
                path: self.path.clone(),
                detail: format!("section {k} requested, the stack has sections 0…{}", self.info.sections - 1),
            });
        }
        if out.len() != n {
            return Err(FormatError::InvalidOption {
                path: self.path.clone(),
                detail: format!("section buffer holds {} samples, a {}×{} section needs {n}", out.len(), self.info.dims[0], self.info.dims[1]),
            });
        }
        match &mut self.source {
            Source::Folder { files, kind, shape } => {
                let f = &files[k];
                let got = match kind {
                    folder::ImageKind::Tiff => {
                        let (mut dec, len) = open_tiff(f)?;
                        let s = page_shape(&mut dec, f)?;
                        if s == *shape {
                            read_page(&mut dec, f, s, len, &mut self.buf, out)?;
                        }
                        s
                    }
                    folder::ImageKind::Png => png_stack::read_png(f, *shape, &mut self.buf, out)?,
                };
                // Checked at open; checked again since the file may have changed since.
                if got != *shape {
                    return Err(FormatError::SectionMismatch { path: f.clone(), section: k, detail: mismatch_detail(got, *shape) });
                }
            }
            Source::MultiPage { decoder, file_len, shape } => {
                decoder.seek_to_image(k).map_err(|e| on_page(tiff_error(&self.path, e), k))?;
                let s = page_shape(decoder, &self.path).map_err(|e| on_page(e, k))?;
                if s != *shape {
                    return Err(FormatError::SectionMismatch {
                        path: self.path.clone(),
                        section: k,
                        detail: format!("page {k}: {}", mismatch_detail(s, *shape)),
                    });
                }
                read_page(decoder, &self.path, s, *file_len, &mut self.buf, out).map_err(|e| on_page(e, k))?;
            }
            Source::Raw { file, data_path, offset, big_endian } => {
                let bytes = n * usize::from(self.info.bit_depth / 8);
                let at = *offset + (k as u64) * bytes as u64;
                self.buf.resize(bytes, 0);
                file.seek(SeekFrom::Start(at)).map_err(|e| FormatError::io(data_path, e))?;
                file.read_exact(&mut self.buf).map_err(|e| {
                    if e.kind() == std::io::ErrorKind::UnexpectedEof {
                        FormatError::Truncated {
                            path: data_path.clone(),
                            at: Position::Byte(at),
                            detail: format!("section {k} ({bytes} bytes) is cut short: the file shrank after it was opened"),
                        }
                    } else {
                        FormatError::io(data_path, e)
                    }
                })?;
                let order = if *big_endian { Order::Big } else { Order::Little };
                widen(&self.buf, self.info.bit_depth, order, out);
            }
        }
        Ok(())
    }
}

/// A temporary sibling name `.<name>.tmp-<pid>-<n>` in the target's folder.
fn temp_sibling(target: &Path) -> PathBuf {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let name = target.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| "stack".into());
    let tmp = format!(".{name}.tmp-{}-{n}", std::process::id());
    match target.parent() {
        Some(dir) if !dir.as_os_str().is_empty() => dir.join(tmp),
        _ => PathBuf::from(tmp),
    }
}

/// A file shared between the TIFF encoder and the writer, so the writer can flush and
/// sync it (and see write errors) once the encoder is done.
#[derive(Clone)]
struct SharedFile(Arc<Mutex<BufWriter<File>>>);

impl SharedFile {
    fn with<T>(&self, f: impl FnOnce(&mut BufWriter<File>) -> std::io::Result<T>) -> std::io::Result<T> {
        let mut g = self.0.lock().map_err(|_| std::io::Error::other("writer lock poisoned"))?;
        f(&mut g)
    }
}

impl Write for SharedFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.with(|w| w.write(buf))
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.with(|w| w.flush())
    }
}

impl Seek for SharedFile {
    fn seek(&mut self, pos: SeekFrom) -> std::io::Result<u64> {
        self.with(|w| w.seek(pos))
    }
}

enum Sink {
    Folder { dir: PathBuf, encoded: Vec<u8> },
    MultiPage { file: SharedFile, encoder: Option<tiff::encoder::TiffEncoder<SharedFile>>, tmp: PathBuf },
    Nrrd { data: BufWriter<File>, data_tmp: PathBuf, data_final: PathBuf, header_tmp: Option<PathBuf>, sections_at: u64 },
}

/// Writes a section stack one section at a time, atomically: everything goes into a
/// temporary sibling (folder or file) renamed into place by [`StackWriter::finish`];
/// dropped without `finish`, or on any error, the temporary is removed and the target
/// left as it was.
///
/// Output: folders hold `section_0000.tif` … (uncompressed, with the ImageJ calibration)
/// or `section_0000.png` …, plus `stack.json`; a multi-page TIFF is uncompressed with the
/// ImageJ calibration on every page (classic TIFF, so at most 4 GiB); NRRD is raw
/// little-endian, `.nhdr` with a detached `<name>.raw`, `.nrrd` attached.
///
/// # Example
/// ```
/// use mesometry_formats::volume::{StackFormat, StackReader, StackWriter};
/// let dir = tempfile::tempdir().unwrap();
/// let out = dir.path().join("stack");
/// let mut w = StackWriter::create(&out, StackFormat::TiffFolder, [2, 2], 16, 1.77, 0.55).unwrap();
/// w.write_section(&[0, 1000, 40000, 65535]).unwrap();
/// w.finish(1).unwrap();
/// assert!(out.join("section_0000.tif").is_file());
/// let r = StackReader::open(&out).unwrap();
/// assert_eq!((r.info().bit_depth, r.info().slice_um), (16, Some(0.55)));
/// ```
pub struct StackWriter {
    target: PathBuf,
    format: StackFormat,
    dims: [usize; 2],
    bit_depth: u8,
    pixel_um: f64,
    slice_um: f64,
    written: usize,
    sink: Sink,
    /// Temporaries removed on drop unless committed (a folder is removed recursively).
    temps: Vec<PathBuf>,
    committed: bool,
    scratch: Vec<u8>,
}

impl std::fmt::Debug for StackWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("StackWriter")
            .field("target", &self.target)
            .field("format", &self.format)
            .field("dims", &self.dims)
            .field("written", &self.written)
            .finish_non_exhaustive()
    }
}

impl Drop for StackWriter {
    fn drop(&mut self) {
        if self.committed {
            return;
        }
        if let Sink::MultiPage { encoder, .. } = &mut self.sink {
            // The encoder holds the file; drop it first.
            *encoder = None;
        }
        for t in &self.temps {
            if t.is_dir() {
                let _ = std::fs::remove_dir_all(t);
            } else {
                let _ = std::fs::remove_file(t);
            }
        }
    }
}

/// Per-page bytes beyond the samples in a written multi-page TIFF: IFD, description,
/// strip offset and count arrays (8 bytes a strip, at most one strip a row).
fn tiff_page_overhead(ny: usize) -> u64 {
    1024 + 8 * ny as u64
}

impl StackWriter {
    /// Starts writing a stack of `dims` = (nx, ny) sections with `bit_depth` 8 or 16,
    /// pixel size `pixel_um` and section thickness `slice_um` (µm). A folder target must
    /// not exist or be an empty folder; a file target is replaced on `finish`.
    pub fn create(
        path: impl AsRef<Path>,
        format: StackFormat,
        dims: [usize; 2],
        bit_depth: u8,
        pixel_um: f64,
        slice_um: f64,
    ) -> Result<StackWriter> {
        let target = path.as_ref().to_owned();
        let opt = |detail: String| FormatError::InvalidOption { path: target.clone(), detail };
        if target.file_name().is_none() {
            return Err(opt("output path has no file or folder name".into()));
        }
        if bit_depth != 8 && bit_depth != 16 {
            return Err(opt(format!("bit depth {bit_depth}: 8 or 16 needed")));
        }
        if dims[0] == 0 || dims[1] == 0 {
            return Err(opt(format!("section size {}×{} is empty", dims[0], dims[1])));
        }
        if format != StackFormat::Nrrd && (dims[0] > u32::MAX as usize || dims[1] > u32::MAX as usize) {
            return Err(opt(format!("section size {}×{} exceeds what TIFF and PNG can hold", dims[0], dims[1])));
        }
        if dims[0].checked_mul(dims[1]).and_then(|n| n.checked_mul(2)).is_none() {
            return Err(opt(format!("section size {}×{} is too large", dims[0], dims[1])));
        }
        for (name, v) in [("pixel size", pixel_um), ("section thickness", slice_um)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(opt(format!("{name} {v} µm is not a finite positive number")));
            }
        }
        let io = |e| FormatError::io(&target, e);
        let (sink, temps) = match format {
            StackFormat::TiffFolder | StackFormat::PngFolder => {
                if target.exists() {
                    let empty_dir = target.is_dir() && std::fs::read_dir(&target).map_err(io)?.next().is_none();
                    if !empty_dir {
                        return Err(FormatError::Unwritable {
                            path: target.clone(),
                            detail: "already exists (a stack folder is written only where nothing, or an empty folder, is)".into(),
                        });
                    }
                }
                let dir = temp_sibling(&target);
                std::fs::create_dir(&dir).map_err(io)?;
                (Sink::Folder { dir: dir.clone(), encoded: Vec::new() }, vec![dir])
            }
            StackFormat::MultiPageTiff => {
                if target.is_dir() {
                    return Err(FormatError::Unwritable { path: target.clone(), detail: "is a folder; a multi-page TIFF is a file".into() });
                }
                let tmp = temp_sibling(&target);
                let f = File::options().write(true).create_new(true).open(&tmp).map_err(io)?;
                let file = SharedFile(Arc::new(Mutex::new(BufWriter::with_capacity(1 << 20, f))));
                let temps = vec![tmp.clone()];
                let encoder = match tiff::encoder::TiffEncoder::new(file.clone()) {
                    Ok(e) => e,
                    Err(e) => {
                        let _ = std::fs::remove_file(&tmp);
                        return Err(tiff_error(&target, e));
                    }
                };
                (Sink::MultiPage { file, encoder: Some(encoder), tmp }, temps)
            }
            StackFormat::Nrrd => {
                if target.is_dir() {
                    return Err(FormatError::Unwritable { path: target.clone(), detail: "is a folder; a NRRD stack is a file".into() });
                }
                let ext = target.extension().map(|e| e.to_string_lossy().to_ascii_lowercase());
                let detached = match ext.as_deref() {
                    Some("nhdr") => true,
                    Some("nrrd") => false,
                    _ => return Err(opt("a NRRD stack is written as .nhdr (detached .raw data) or .nrrd (attached)".into())),
                };
                if detached {
                    let data_final = target.with_extension("raw");
                    let data_tmp = temp_sibling(&data_final);
                    let f = File::options().write(true).create_new(true).open(&data_tmp).map_err(io)?;
                    let header_tmp = temp_sibling(&target);
                    let temps = vec![data_tmp.clone(), header_tmp.clone()];
                    (
                        Sink::Nrrd { data: BufWriter::with_capacity(1 << 20, f), data_tmp, data_final, header_tmp: Some(header_tmp), sections_at: 0 },
                        temps,
                    )
                } else {
                    let data_tmp = temp_sibling(&target);
                    let f = File::options().write(true).create_new(true).open(&data_tmp).map_err(io)?;
                    let mut data = BufWriter::with_capacity(1 << 20, f);
                    let (text, at) = nrrd::header_text(dims, bit_depth, pixel_um, slice_um, None);
                    let temps = vec![data_tmp.clone()];
                    if let Err(e) = data.write_all(text.as_bytes()) {
                        let _ = std::fs::remove_file(&data_tmp);
                        return Err(io(e));
                    }
                    (Sink::Nrrd { data, data_tmp, data_final: target.clone(), header_tmp: None, sections_at: at as u64 }, temps)
                }
            }
        };
        Ok(StackWriter { target, format, dims, bit_depth, pixel_um, slice_um, written: 0, sink, temps, committed: false, scratch: Vec::new() })
    }

    /// Sections written so far.
    pub fn sections_written(&self) -> usize {
        self.written
    }

    /// Appends the next section (nx·ny samples, index i + nx·j). For an 8-bit stack every
    /// sample must be ≤ 255.
    pub fn write_section(&mut self, section: &[u16]) -> Result<()> {
        let [nx, ny] = self.dims;
        let k = self.written;
        if section.len() != nx * ny {
            return Err(FormatError::Unwritable {
                path: self.target.clone(),
                detail: format!("section {k} has {} samples, a {nx}×{ny} section needs {}", section.len(), nx * ny),
            });
        }
        if self.bit_depth == 8 {
            if let Some(p) = section.iter().position(|&v| v > 255) {
                return Err(FormatError::Unwritable {
                    path: self.target.clone(),
                    detail: format!("section {k}: sample {} at pixel ({}, {}) exceeds the 8-bit range", section[p], p % nx, p / nx),
                });
            }
        }
        let section_bytes = (nx * ny * usize::from(self.bit_depth / 8)) as u64;
        let meta = tiff_stack::PageMeta { dims: self.dims, bit_depth: self.bit_depth, pixel_um: self.pixel_um, slice_um: self.slice_um };
        match &mut self.sink {
            Sink::Folder { dir, encoded } => {
                let ext = if self.format == StackFormat::PngFolder { "png" } else { "tif" };
                let file = dir.join(format!("section_{k:04}.{ext}"));
                let f = if self.format == StackFormat::PngFolder {
                    png_stack::write_png(&file, self.dims, self.bit_depth, section, &mut self.scratch)?
                } else {
                    let mut cur = std::io::Cursor::new(std::mem::take(encoded));
                    cur.get_mut().clear();
                    {
                        let mut enc = tiff::encoder::TiffEncoder::new(&mut cur).map_err(|e| tiff_error(&file, e))?;
                        tiff_stack::write_page(&mut enc, &file, meta, section, &mut self.scratch)?;
                    }
                    let mut f = File::options().write(true).create_new(true).open(&file).map_err(|e| FormatError::io(&file, e))?;
                    f.write_all(cur.get_ref()).map_err(|e| FormatError::io(&file, e))?;
                    *encoded = cur.into_inner();
                    f
                };
                f.sync_data().map_err(|e| FormatError::io(&file, e))?;
            }
            Sink::MultiPage { encoder, .. } => {
                let per_page = section_bytes + tiff_page_overhead(ny);
                if (k as u64 + 1) * per_page + 16 > u64::from(u32::MAX) {
                    return Err(FormatError::Unwritable {
                        path: self.target.clone(),
                        detail: format!("section {k} would take the multi-page TIFF past 4 GiB; write a folder or NRRD instead"),
                    });
                }
                let enc = encoder.as_mut().ok_or_else(|| FormatError::Unwritable { path: self.target.clone(), detail: "writer already failed".into() })?;
                let r = tiff_stack::write_page(enc, &self.target, meta, section, &mut self.scratch);
                if r.is_err() {
                    // A half-written page leaves the file unusable: refuse further sections.
                    *encoder = None;
                }
                r?;
            }
            Sink::Nrrd { data, .. } => {
                self.scratch.clear();
                if self.bit_depth == 8 {
                    self.scratch.extend(section.iter().map(|&v| v as u8));
                } else {
                    self.scratch.extend(section.iter().flat_map(|v| v.to_le_bytes()));
                }
                data.write_all(&self.scratch).map_err(|e| FormatError::io(&self.target, e))?;
            }
        }
        self.written += 1;
        Ok(())
    }

    /// Completes the stack: checks that `sections_expected` sections were written, writes
    /// the sidecar or header, syncs and renames the temporary into place. On error nothing
    /// is left behind.
    pub fn finish(mut self, sections_expected: usize) -> Result<()> {
        self.finish_inner(sections_expected)?;
        self.committed = true;
        Ok(())
    }

    fn finish_inner(&mut self, expected: usize) -> Result<()> {
        let target = self.target.clone();
        let io = |e| FormatError::io(&target, e);
        if self.written != expected {
            return Err(FormatError::Unwritable {
                path: target.clone(),
                detail: format!("{} sections were written but {expected} were expected; nothing is kept", self.written),
            });
        }
        if self.written == 0 {
            return Err(FormatError::NoSections { path: target.clone(), detail: "no section was written; nothing is kept".into() });
        }
        match &mut self.sink {
            Sink::Folder { dir, .. } => {
                let side = folder::Sidecar {
                    format: Some("mesometry-stack".into()),
                    pixel_um: Some(self.pixel_um),
                    slice_um: Some(self.slice_um),
                    sections: Some(self.written),
                    dims: Some(self.dims),
                    bit_depth: Some(self.bit_depth),
                };
                let text = serde_json::to_vec_pretty(&side).map_err(|e| FormatError::Unwritable { path: target.clone(), detail: e.to_string() })?;
                let side_path = dir.join(SIDECAR);
                let mut f = File::options().write(true).create_new(true).open(&side_path).map_err(|e| FormatError::io(&side_path, e))?;
                f.write_all(&text).and_then(|_| f.write_all(b"\n")).and_then(|_| f.sync_all()).map_err(|e| FormatError::io(&side_path, e))?;
                // Renaming onto an empty folder replaces it; onto anything else fails.
                std::fs::rename(&*dir, &target).map_err(io)?;
            }
            Sink::MultiPage { file, encoder, tmp } => {
                drop(encoder.take());
                file.with(|w| {
                    w.flush()?;
                    w.get_ref().sync_all()
                })
                .map_err(io)?;
                std::fs::rename(&*tmp, &target).map_err(io)?;
            }
            Sink::Nrrd { data, data_tmp, data_final, header_tmp, sections_at } => {
                data.flush().map_err(io)?;
                match header_tmp {
                    None => {
                        // Attached: fill in the reserved section count.
                        let f = data.get_mut();
                        f.seek(SeekFrom::Start(*sections_at)).map_err(io)?;
                        f.write_all(nrrd::sections_field(self.written).as_bytes()).map_err(io)?;
                        f.sync_all().map_err(io)?;
                        std::fs::rename(&*data_tmp, &target).map_err(io)?;
                    }
                    Some(htmp) => {
                        data.get_ref().sync_all().map_err(|e| FormatError::io(data_final, e))?;
                        let raw_name = file_name(data_final);
                        let (mut text, at) = nrrd::header_text(self.dims, self.bit_depth, self.pixel_um, self.slice_um, Some(&raw_name));
                        text.replace_range(at..at + nrrd::SECTIONS_FIELD, &self.written.to_string());
                        let mut h = File::options().write(true).create_new(true).open(&*htmp).map_err(io)?;
                        h.write_all(text.as_bytes()).and_then(|_| h.sync_all()).map_err(io)?;
                        // Data first: a header never points at missing data.
                        std::fs::rename(&*data_tmp, &*data_final).map_err(|e| FormatError::io(data_final, e))?;
                        std::fs::rename(&*htmp, &target).map_err(io)?;
                    }
                }
            }
        }
        Ok(())
    }

    /// Where the stack is written.
    pub fn path(&self) -> &Path {
        &self.target
    }

    /// True when the writer writes a folder of images.
    pub fn is_folder(&self) -> bool {
        self.format.is_folder()
    }
}
