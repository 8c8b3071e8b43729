//! The error type of `mesometry-formats`: what went wrong, in which file, and where.
use mesometry_core::CoreError;
use std::fmt;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Where in a file a problem was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Position {
    /// The problem concerns the file as a whole.
    Unknown,
    /// 1-based line of a text file.
    Line(u64),
    /// 1-based line and column of a text file (JSON).
    LineColumn {
        /// 1-based line.
        line: u64,
        /// 1-based column.
        column: u64,
    },
    /// 0-based byte offset into a binary file.
    Byte(u64),
}

impl Position {
    /// The line, when the position is a line of a text file.
    pub fn line(&self) -> Option<u64> {
        match *self {
            Position::Line(l) | Position::LineColumn { line: l, .. } => Some(l),
            _ => None,
        }
    }

    /// The byte offset, when the position is one.
    pub fn byte(&self) -> Option<u64> {
        match *self {
            Position::Byte(b) => Some(b),
            _ => None,
        }
    }
}

impl fmt::Display for Position {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Position::Unknown => Ok(()),
            Position::Line(l) => write!(f, "line {l}"),
            Position::LineColumn { line, column } => write!(f, "line {line}, column {column}"),
            Position::Byte(b) => write!(f, "byte {b}"),
        }
    }
}

/// `cloud.xyz: line 7` — the prefix of every message.
struct At<'a>(&'a Path, &'a Position);

impl fmt::Display for At<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.1 {
            Position::Unknown => write!(f, "{}", self.0.display()),
            p => write!(f, "{}: {p}", self.0.display()),
        }
    }
}

fn located<'a>(path: &'a Path, pos: &'a Position) -> At<'a> {
    At(path, pos)
}

/// Everything that can go wrong reading or writing a file. Every variant names the file;
/// those found while parsing also say where (line for text formats, byte offset for binary
/// ones). The `Display` form is a complete one-line message such as
/// `cloud.xyz: line 7: expected a number, found "abc"`.
#[derive(Debug, Error)]
pub enum FormatError {
    /// The operating system refused a read, write, create or rename.
    #[error("{}: {source}", .path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The file has no bytes, or (text formats) nothing but blank lines and comments.
    #[error("{}: file is empty (no data)", .path.display())]
    Empty {
        /// The file.
        path: PathBuf,
    },
    /// The file ends before the data it started to describe is complete: an ASCII PLY with
    /// fewer data lines than its header declares, a binary record cut short, JSON that
    /// stops mid-value.
    #[error("{}: truncated: {detail}", located(.path, .at))]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Where the data ran out.
        at: Position,
        /// What was being read.
        detail: String,
    },
    /// A field that must be a number is not one.
    #[error("{}: expected a number, found {found:?}", located(.path, .at))]
    NotANumber {
        /// The file.
        path: PathBuf,
        /// The line of the field.
        at: Position,
        /// The offending text (shortened to 40 characters).
        found: String,
    },
    /// A line has the wrong number of fields (columns).
    #[error("{}: expected {expected} fields, found {found}", located(.path, .at))]
    FieldCount {
        /// The file.
        path: PathBuf,
        /// The line.
        at: Position,
        /// What was expected, e.g. `3` or `3, 6 or more than 6`.
        expected: String,
        /// How many fields the line has.
        found: usize,
    },
    /// A coordinate or normal component is NaN or infinite.
    #[error("{}: coordinate is not finite: {found}", located(.path, .at))]
    NonFinite {
        /// The file.
        path: PathBuf,
        /// The line or record.
        at: Position,
        /// The value as found.
        found: String,
    },
    /// A header (PLY element count) declares more data than the rest of the file can
    /// possibly hold. Checked before anything is allocated from the declared count.
    #[error(
        "{}: header declares {declared} '{element}' records (at least {needed_bytes} bytes) \
         but only {available_bytes} bytes follow (file truncated or header corrupt)",
        located(.path, .at)
    )]
    HeaderClaimExceedsFile {
        /// The file.
        path: PathBuf,
        /// Where the element's data would begin.
        at: Position,
        /// The element (`vertex`, `face`, …).
        element: String,
        /// The declared record count.
        declared: u64,
        /// The fewest bytes that many records need.
        needed_bytes: u128,
        /// The bytes left in the file from `at`.
        available_bytes: u64,
    },
    /// A declared point count (NIST `.ds` first line) differs from the data that follows.
    #[error("{}: first line declares {declared} points but the file holds {found}", located(.path, .at))]
    CountMismatch {
        /// The file.
        path: PathBuf,
        /// The first line past the declared data, or the end of the file.
        at: Position,
        /// The count the file declares.
        declared: u64,
        /// The points actually present.
        found: u64,
    },
    /// The file's format cannot be told from its name, or is one this crate does not read
    /// or write.
    #[error("{}: unknown or unsupported format: {detail}", .path.display())]
    UnknownFormat {
        /// The file.
        path: PathBuf,
        /// Why (the extension, or the unsupported feature).
        detail: String,
    },
    /// A PLY header is malformed: wrong magic, bad `format` line, no vertex element, no
    /// `x`/`y`/`z` property, invalid UTF-8 in the header.
    #[error("{}: bad header: {detail}", located(.path, .at))]
    BadHeader {
        /// The file.
        path: PathBuf,
        /// The header line, when known.
        at: Position,
        /// What is wrong.
        detail: String,
    },
    /// The data is syntactically wrong in a way not covered by a more specific variant:
    /// a JSON syntax or schema error, a PLY data line or record the PLY parser rejects.
    #[error("{}: {detail}", located(.path, .at))]
    Malformed {
        /// The file.
        path: PathBuf,
        /// Where.
        at: Position,
        /// What is wrong.
        detail: String,
    },
    /// A model file parsed, but the model is inconsistent (a face refers to a missing
    /// feature, a triangle to a missing vertex, a surface has a negative radius, …).
    #[error("{}: invalid model: {source}", .path.display())]
    InvalidModel {
        /// The file.
        path: PathBuf,
        /// What `Model::validate` or a surface constructor said.
        #[source]
        source: CoreError,
    },
    /// The data given to a writer cannot be written to this format (non-finite
    /// coordinate, a scalar name the format cannot hold, a value outside `float32`'s range,
    /// mismatched lengths). Nothing is written.
    #[error("{}: cannot write: {detail}", .path.display())]
    Unwritable {
        /// The file that was to be written.
        path: PathBuf,
        /// Why.
        detail: String,
    },
    /// A read or write option is out of range (a unit scale that is not finite and
    /// positive).
    #[error("{}: invalid option: {detail}", .path.display())]
    InvalidOption {
        /// The file the operation was for.
        path: PathBuf,
        /// Which option and why.
        detail: String,
    },
    /// An image's samples are not 8- or 16-bit unsigned gray (RGB, palette, alpha, signed
    /// or floating-point samples, 1-bit…), or a NRRD header's `type` is not `uchar`/`ushort`.
    #[error("{}: unsupported pixel type: {found} (8- or 16-bit unsigned gray needed)", .path.display())]
    UnsupportedPixelType {
        /// The image (the section file, for a folder stack).
        path: PathBuf,
        /// The pixel type found, e.g. `RGB8`, `GrayF32`, `float`.
        found: String,
    },
    /// A section of a stack differs from the stack's first section in size or pixel type
    /// (a folder image, or a page of a multi-page TIFF).
    #[error("{}: {detail}", .path.display())]
    SectionMismatch {
        /// The section file (folder) or the multi-page file.
        path: PathBuf,
        /// 0-based section index in the stack.
        section: usize,
        /// What differs, naming the page or the reference section.
        detail: String,
    },
    /// The numbering of a folder's section files has a gap (`slice_002`, `slice_004`), a
    /// duplicate, or fewer sections than its `stack.json` declares.
    #[error("{}: missing section: {detail}", .path.display())]
    MissingSection {
        /// The folder.
        path: PathBuf,
        /// The missing number and the neighbouring files.
        detail: String,
    },
    /// A stack holds no sections (a folder without images, a header with a zero size).
    #[error("{}: no sections: {detail}", .path.display())]
    NoSections {
        /// The folder or file.
        path: PathBuf,
        /// Why.
        detail: String,
    },
}

/// The kind of a [`FormatError`], without its data — for tests and for callers that
/// branch on the kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FormatErrorKind {
    /// [`FormatError::Io`].
    Io,
    /// [`FormatError::Empty`].
    Empty,
    /// [`FormatError::Truncated`].
    Truncated,
    /// [`FormatError::NotANumber`].
    NotANumber,
    /// [`FormatError::FieldCount`].
    FieldCount,
    /// [`FormatError::NonFinite`].
    NonFinite,
    /// [`FormatError::HeaderClaimExceedsFile`].
    HeaderClaimExceedsFile,
    /// [`FormatError::CountMismatch`].
    CountMismatch,
    /// [`FormatError::UnknownFormat`].
    UnknownFormat,
    /// [`FormatError::BadHeader`].
    BadHeader,
    /// [`FormatError::Malformed`].
    Malformed,
    /// [`FormatError::InvalidModel`].
    InvalidModel,
    /// [`FormatError::Unwritable`].
    Unwritable,
    /// [`FormatError::InvalidOption`].
    InvalidOption,
    /// [`FormatError::UnsupportedPixelType`].
    UnsupportedPixelType,
    /// [`FormatError::SectionMismatch`].
    SectionMismatch,
    /// [`FormatError::MissingSection`].
    MissingSection,
    /// [`FormatError::NoSections`].
    NoSections,
}

impl FormatErrorKind {
    /// The kind's snake_case name (`not_a_number`), as used in test tables.
    pub fn name(self) -> &'static str {
        match self {
            FormatErrorKind::Io => "io",
            FormatErrorKind::Empty => "empty",
            FormatErrorKind::Truncated => "truncated",
            FormatErrorKind::NotANumber => "not_a_number",
            FormatErrorKind::FieldCount => "field_count",
            FormatErrorKind::NonFinite => "non_finite",
            FormatErrorKind::HeaderClaimExceedsFile => "header_claim_exceeds_file",
            FormatErrorKind::CountMismatch => "count_mismatch",
            FormatErrorKind::UnknownFormat => "unknown_format",
            FormatErrorKind::BadHeader => "bad_header",
            FormatErrorKind::Malformed => "malformed",
            FormatErrorKind::InvalidModel => "invalid_model",
            FormatErrorKind::Unwritable => "unwritable",
            FormatErrorKind::InvalidOption => "invalid_option",
            FormatErrorKind::UnsupportedPixelType => "unsupported_pixel_type",
            FormatErrorKind::SectionMismatch => "section_mismatch",
            FormatErrorKind::MissingSection => "missing_section",
            FormatErrorKind::NoSections => "no_sections",
        }
    }
}

impl fmt::Display for FormatErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FormatError {
    /// The kind of error.
    pub fn kind(&self) -> FormatErrorKind {
        use FormatError as E;
        use FormatErrorKind as K;
        match self {
            E::Io { .. } => K::Io,
            E::Empty { .. } => K::Empty,
            E::Truncated { .. } => K::Truncated,
            E::NotANumber { .. } => K::NotANumber,
            E::FieldCount { .. } => K::FieldCount,
            E::NonFinite { .. } => K::NonFinite,
            E::HeaderClaimExceedsFile { .. } => K::HeaderClaimExceedsFile,
            E::CountMismatch { .. } => K::CountMismatch,
            E::UnknownFormat { .. } => K::UnknownFormat,
            E::BadHeader { .. } => K::BadHeader,
            E::Malformed { .. } => K::Malformed,
            E::InvalidModel { .. } => K::InvalidModel,
            E::Unwritable { .. } => K::Unwritable,
            E::InvalidOption { .. } => K::InvalidOption,
            E::UnsupportedPixelType { .. } => K::UnsupportedPixelType,
            E::SectionMismatch { .. } => K::SectionMismatch,
            E::MissingSection { .. } => K::MissingSection,
            E::NoSections { .. } => K::NoSections,
        }
    }

    /// The file the error is about.
    pub fn path(&self) -> &Path {
        use FormatError as E;
        match self {
            E::Io { path, .. }
            | E::Empty { path }
            | E::Truncated { path, .. }
            | E::NotANumber { path, .. }
            | E::FieldCount { path, .. }
            | E::NonFinite { path, .. }
            | E::HeaderClaimExceedsFile { path, .. }
            | E::CountMismatch { path, .. }
            | E::UnknownFormat { path, .. }
            | E::BadHeader { path, .. }
            | E::Malformed { path, .. }
            | E::InvalidModel { path, .. }
            | E::Unwritable { path, .. }
            | E::InvalidOption { path, .. }
            | E::UnsupportedPixelType { path, .. }
            | E::SectionMismatch { path, .. }
            | E::MissingSection { path, .. }
            | E::NoSections { path, .. } => path,
        }
    }

    /// Where in the file, [`Position::Unknown`] when the error concerns the whole file.
    pub fn position(&self) -> Position {
        use FormatError as E;
        match self {
            E::Truncated { at, .. }
            | E::NotANumber { at, .. }
            | E::FieldCount { at, .. }
            | E::NonFinite { at, .. }
            | E::HeaderClaimExceedsFile { at, .. }
            | E::CountMismatch { at, .. }
            | E::BadHeader { at, .. }
            | E::Malformed { at, .. } => *at,
            _ => Position::Unknown,
        }
    }

    /// An I/O error on `path` (opening, reading, writing or renaming it).
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        FormatError::Io { path: path.to_owned(), source }
    }
}

/// Shortens offending text for a message: at most 40 characters, control characters
/// escaped by `{:?}` later.
pub(crate) fn excerpt(s: &str) -> String {
    const MAX: usize = 40;
    if s.chars().count() <= MAX {
        s.to_owned()
    } else {
        let mut t: String = s.chars().take(MAX).collect();
        t.push('…');
        t
    }
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, FormatError>;
