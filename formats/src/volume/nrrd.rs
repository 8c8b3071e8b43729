//! NRRD volumes (`.nrrd` with the data attached after the header's blank line, `.nhdr`
//! with a detached `data file`), raw encoding, 8- or 16-bit unsigned samples.
//!
//! Read fields: `type`, `dimension` (must be 3), `sizes` (x, y, sections — x fastest),
//! `encoding` (`raw` only), `endian`, `spacings` or `space directions` (vector lengths),
//! `units` / `space units`, `kinds`, `data file`, `line skip`, `byte skip` (−1: data at the
//! end of the file). Spacings without a unit are taken to be **micrometres**, mesometry's
//! unit; `mm`, `nm`, `m` … are converted. Other fields are ignored. Per-key `key:=value`
//! pairs and `#` comments are skipped.
use super::tiff_stack::unit_to_um;
use crate::error::{FormatError, Position, Result};
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};

/// The longest header read: a NRRD header is a few hundred bytes; a file without a blank
/// line in its first MiB is not one.
const MAX_HEADER: u64 = 1 << 20;

/// A parsed NRRD header and where its samples are.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct NrrdHeader {
    /// (nx, ny, sections).
    pub sizes: [usize; 3],
    pub bit_depth: u8,
    pub big_endian: bool,
    pub pixel_um: Option<f64>,
    pub slice_um: Option<f64>,
    /// The file holding the samples (the header itself when attached).
    pub data_path: PathBuf,
    /// Byte offset of the first sample in `data_path`.
    pub data_offset: u64,
}

fn bad(path: &Path, line: u64, detail: impl Into<String>) -> FormatError {
    FormatError::BadHeader { path: path.to_owned(), at: Position::Line(line), detail: detail.into() }
}

/// Lengths of the vectors of a `space directions` value (`(1.77,0,0) (0,1.77,0) none`);
/// `None` for a `none` axis.
fn direction_lengths(v: &str) -> std::result::Result<Vec<Option<f64>>, String> {
    let mut out = Vec::new();
    let mut rest = v.trim();
    while !rest.is_empty() {
        if let Some(r) = rest.strip_prefix("none") {
            out.push(None);
            rest = r.trim_start();
        } else if let Some(r) = rest.strip_prefix('(') {
            let close = r.find(')').ok_or("unclosed '(' in space directions")?;
            let mut sq = 0.0;
            for c in r[..close].split(',') {
                let x: f64 = c.trim().parse().map_err(|_| format!("space direction component {:?} is not a number", c.trim()))?;
                sq += x * x;
            }
            let len = sq.sqrt();
            out.push((len.is_finite() && len > 0.0).then_some(len));
            rest = r[close + 1..].trim_start();
        } else {
            return Err(format!("cannot read space directions at {:?}", rest.chars().take(20).collect::<String>()));
        }
    }
    Ok(out)
}

/// The quoted strings of a `units` / `space units` value.
fn quoted(v: &str) -> Vec<String> {
    v.split('"').skip(1).step_by(2).map(str::to_owned).collect()
}

/// Reads and checks the header at `path`; checks that the data holds every sample the
/// `sizes` declare before anything is allocated from them.
pub(crate) fn read_header(path: &Path) -> Result<NrrdHeader> {
    let file = std::fs::File::open(path).map_err(|e| FormatError::io(path, e))?;
    let file_len = file.metadata().map_err(|e| FormatError::io(path, e))?.len();
    if file_len == 0 {
        return Err(FormatError::Empty { path: path.to_owned() });
    }
    let mut r = BufReader::new(file).take(MAX_HEADER);
    let mut line_buf = Vec::new();
    let mut consumed = 0u64;
    let mut lineno = 0u64;
    let mut ended_by_blank = false;

    let mut ty: Option<u8> = None;
    let mut dimension: Option<usize> = None;
    let mut sizes: Option<Vec<u64>> = None;
    let mut encoding: Option<String> = None;
    let mut endian: Option<bool> = None;
    let mut spacings: Option<Vec<Option<f64>>> = None;
    let mut directions: Option<Vec<Option<f64>>> = None;
    let mut units: Option<Vec<String>> = None;
    let mut space_units: Option<Vec<String>> = None;
    let mut data_file: Option<String> = None;
    let mut byte_skip: i64 = 0;
    let mut line_skip: u64 = 0;

    loop {
        line_buf.clear();
        let n = r.read_until(b'\n', &mut line_buf).map_err(|e| FormatError::io(path, e))?;
        if n == 0 {
            break;
        }
        consumed += n as u64;
        lineno += 1;
        let Ok(text) = std::str::from_utf8(&line_buf) else {
            return Err(bad(path, lineno, "header line is not UTF-8 text"));
        };
        let line = text.trim_end_matches(['\n', '\r']);
        if lineno == 1 {
            if !(line.starts_with("NRRD000") && line.len() == 8) {
                return Err(bad(path, 1, format!("not a NRRD file: first line {:?}, expected NRRD0001…NRRD0005", crate::error::excerpt(line))));
            }
            continue;
        }
        if line.is_empty() {
            ended_by_blank = true;
            break;
        }
        if line.starts_with('#') {
            continue;
        }
        // `key:=value` pairs carry no field; a field's value may itself contain ":=".
        if let Some(kv) = line.find(":=") {
            if line.find(": ").is_none_or(|f| kv < f) {
                continue;
            }
        }
        let Some((field, value)) = line.split_once(':') else {
            return Err(bad(path, lineno, format!("expected 'field: value', found {:?}", crate::error::excerpt(line))));
        };
        let field = field.trim().to_ascii_lowercase();
        let value = value.trim();
        let numbers = |v: &str| -> std::result::Result<Vec<Option<f64>>, String> {
            v.split_whitespace()
                .map(|t| {
                    if t.eq_ignore_ascii_case("nan") {
                        Ok(None)
                    } else {
                        t.parse::<f64>().map(|x| Some(x.abs()).filter(|x| x.is_finite() && *x > 0.0)).map_err(|_| format!("{t:?} is not a number"))
                    }
                })
                .collect()
        };
        match field.as_str() {
            "type" => {
                ty = Some(match value {
                    "uchar" | "unsigned char" | "uint8" | "uint8_t" => 8,
                    "ushort" | "unsigned short" | "unsigned short int" | "uint16" | "uint16_t" => 16,
                    other => return Err(FormatError::UnsupportedPixelType { path: path.to_owned(), found: other.to_owned() }),
                })
            }
            "dimension" => {
                dimension = Some(value.parse().map_err(|_| bad(path, lineno, format!("dimension {value:?} is not a number")))?)
            }
            "sizes" => {
                let v: std::result::Result<Vec<u64>, _> = value.split_whitespace().map(str::parse).collect();
                sizes = Some(v.map_err(|_| bad(path, lineno, format!("sizes {:?} are not whole numbers", crate::error::excerpt(value))))?);
            }
            "encoding" => encoding = Some(value.to_ascii_lowercase()),
            "endian" => {
                endian = Some(match value {
                    "little" => false,
                    "big" => true,
                    other => return Err(bad(path, lineno, format!("endian {other:?} is neither 'little' nor 'big'"))),
                })
            }
            "spacings" => spacings = Some(numbers(value).map_err(|m| bad(path, lineno, format!("spacings: {m}")))?),
            "space directions" => directions = Some(direction_lengths(value).map_err(|m| bad(path, lineno, m))?),
            "units" => units = Some(quoted(value)),
            "space units" => space_units = Some(quoted(value)),
            "kinds" => {
                const NOT_GRAY: [&str; 10] =
                    ["rgb-color", "rgba-color", "3-color", "4-color", "hsv-color", "xyz-color", "vector", "covariant-vector", "3-vector", "list"];
                if let Some(k) = value.split_whitespace().find(|k| NOT_GRAY.contains(&k.to_ascii_lowercase().as_str())) {
                    return Err(FormatError::UnsupportedPixelType { path: path.to_owned(), found: format!("axis kind {k}") });
                }
            }
            "data file" | "datafile" => data_file = Some(value.to_owned()),
            "byte skip" | "byteskip" => {
                byte_skip = value.parse().ok().filter(|&b: &i64| b >= -1).ok_or_else(|| bad(path, lineno, format!("byte skip {value:?} is not a number ≥ -1")))?
            }
            "line skip" | "lineskip" => {
                line_skip = value.parse().map_err(|_| bad(path, lineno, format!("line skip {value:?} is not a whole number")))?
            }
            _ => {}
        }
    }
    if consumed >= MAX_HEADER && !ended_by_blank {
        return Err(bad(path, lineno, "no end of header (blank line) in the first MiB"));
    }
    let missing = |f: &str| bad(path, lineno, format!("required field '{f}' missing"));
    let bit_depth = ty.ok_or_else(|| missing("type"))?;
    let dimension = dimension.ok_or_else(|| missing("dimension"))?;
    if dimension != 3 {
        return Err(bad(path, lineno, format!("dimension {dimension}: a section stack needs dimension 3")));
    }
    let sizes = sizes.ok_or_else(|| missing("sizes"))?;
    if sizes.len() != 3 {
        return Err(bad(path, lineno, format!("sizes has {} values, dimension is 3", sizes.len())));
    }
    match encoding.as_deref() {
        Some("raw") => {}
        Some(other) => {
            return Err(FormatError::UnknownFormat { path: path.to_owned(), detail: format!("NRRD encoding '{other}' is not supported (raw only)") })
        }
        None => return Err(missing("encoding")),
    }
    let big_endian = match (bit_depth, endian) {
        (8, e) => e.unwrap_or(false),
        (_, Some(e)) => e,
        (_, None) => return Err(missing("endian")),
    };
    if sizes[0] == 0 || sizes[1] == 0 {
        return Err(bad(path, lineno, format!("section size {}×{} is empty", sizes[0], sizes[1])));
    }
    if sizes[2] == 0 {
        return Err(FormatError::NoSections { path: path.to_owned(), detail: "sizes declare 0 sections".into() });
    }

    // Spacings per axis in µm: space directions (with space units) or spacings (with units).
    let (lens, unit_names) = match (directions, spacings) {
        (Some(d), _) => (d, space_units),
        (None, Some(s)) => (s, units),
        (None, None) => (vec![None; 3], None),
    };
    let mut axis_um = [None; 3];
    for (a, slot) in axis_um.iter_mut().enumerate() {
        let Some(len) = lens.get(a).copied().flatten() else { continue };
        let scale = match unit_names.as_ref().and_then(|u| u.get(a)) {
            None => 1.0,
            Some(u) if u.is_empty() => 1.0,
            Some(u) => unit_to_um(u).ok_or_else(|| bad(path, lineno, format!("unknown length unit {u:?}")))?,
        };
        *slot = Some(len * scale);
    }
    let pixel_um = match (axis_um[0], axis_um[1]) {
        (Some(x), Some(y)) if (x - y).abs() > 1e-9 * x.max(y) => {
            return Err(bad(path, lineno, format!("in-plane spacings differ ({x} µm × {y} µm): non-square pixels are not supported")))
        }
        (Some(x), _) | (None, Some(x)) => Some(x),
        (None, None) => None,
    };

    let (data_path, attached) = match data_file {
        Some(f) => {
            if f == "LIST" || f.contains('%') || f.split_whitespace().count() > 1 {
                return Err(FormatError::UnknownFormat {
                    path: path.to_owned(),
                    detail: format!("data file {f:?}: multi-file NRRD data is not supported (one raw file)"),
                });
            }
            let p = Path::new(&f);
            let full = if p.is_absolute() { p.to_owned() } else { path.parent().unwrap_or(Path::new("")).join(p) };
            (full, false)
        }
        None if ended_by_blank => (path.to_owned(), true),
        None => return Err(bad(path, lineno, "no 'data file' field and no blank line before attached data")),
    };

    let bytes_per = u128::from(bit_depth / 8);
    // Three u64 sizes can overflow even u128: saturate, the comparison below still fails.
    let needed = [sizes[1], sizes[2]]
        .iter()
        .try_fold(u128::from(sizes[0]) * bytes_per, |acc, &s| acc.checked_mul(u128::from(s)))
        .unwrap_or(u128::MAX);
    let (data_len, mut offset) = if attached {
        (file_len, consumed)
    } else {
        let len = std::fs::metadata(&data_path).map_err(|e| FormatError::io(&data_path, e))?.len();
        (len, 0)
    };
    if line_skip > 0 {
        let f = std::fs::File::open(&data_path).map_err(|e| FormatError::io(&data_path, e))?;
        let mut dr = BufReader::new(f);
        dr.seek_relative(offset as i64).map_err(|e| FormatError::io(&data_path, e))?;
        for _ in 0..line_skip {
            line_buf.clear();
            let n = dr.read_until(b'\n', &mut line_buf).map_err(|e| FormatError::io(&data_path, e))?;
            if n == 0 {
                return Err(FormatError::Truncated {
                    path: data_path,
                    at: Position::Byte(offset),
                    detail: format!("file ends within the {line_skip} lines the header says to skip"),
                });
            }
            offset += n as u64;
        }
    }
    if byte_skip == -1 {
        // −1: the samples are the last bytes of the file.
        offset = match u64::try_from(needed).ok().and_then(|n| data_len.checked_sub(n)) {
            Some(o) if o >= offset => o,
            _ => offset,
        };
    } else {
        offset = offset.saturating_add(byte_skip as u64);
    }
    let available = data_len.saturating_sub(offset);
    if needed > u128::from(available) {
        let ty = if bit_depth == 8 { "uchar" } else { "ushort" };
        return Err(FormatError::HeaderClaimExceedsFile {
            path: data_path,
            at: Position::Byte(offset),
            element: format!("{}×{} {ty} section", sizes[0], sizes[1]),
            declared: sizes[2],
            needed_bytes: needed,
            available_bytes: available,
        });
    }
    // The data fits in the file, so every size (and nx·ny·bytes) fits in memory terms.
    let to_usize = |v: u64| usize::try_from(v).map_err(|_| bad(path, lineno, format!("size {v} too large for this machine")));
    Ok(NrrdHeader {
        sizes: [to_usize(sizes[0])?, to_usize(sizes[1])?, to_usize(sizes[2])?],
        bit_depth,
        big_endian,
        pixel_um,
        slice_um: axis_um[2],
        data_path,
        data_offset: offset,
    })
}

/// Width of the reserved, space-padded section count in a written header: the count is
/// known only at `finish`, when it is written into place (NRRD readers split `sizes` on
/// whitespace, so the padding is harmless).
pub(crate) const SECTIONS_FIELD: usize = 20;

/// A NRRD header for a stack being written. Returns the text and the byte offset of the
/// reserved section-count field.
pub(crate) fn header_text(dims: [usize; 2], bit_depth: u8, pixel_um: f64, slice_um: f64, data_file: Option<&str>) -> (String, usize) {
    let ty = if bit_depth == 8 { "uchar" } else { "ushort" };
    let mut s = format!(
        "NRRD0004\n# written by mesometry: voxel spacings in micrometres\ntype: {ty}\ndimension: 3\nsizes: {} {} ",
        dims[0], dims[1]
    );
    let at = s.len();
    s.push_str(&" ".repeat(SECTIONS_FIELD));
    s.push_str(&format!(
        "\nspacings: {pixel_um:?} {pixel_um:?} {slice_um:?}\nunits: \"um\" \"um\" \"um\"\nkinds: domain domain domain\nencoding: raw\nendian: little\n"
    ));
    match data_file {
        Some(f) => s.push_str(&format!("data file: {f}\n")),
        None => s.push('\n'),
    }
    (s, at)
}

/// The reserved section-count field's text for `n` sections.
pub(crate) fn sections_field(n: usize) -> String {
    format!("{n:>width$}", width = SECTIONS_FIELD)
}
