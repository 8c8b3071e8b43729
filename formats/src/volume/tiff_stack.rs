//! TIFF sections through the `tiff` crate: checking a page's pixel type, decoding one
//! page into a reusable byte buffer, reading and writing the ImageJ calibration.
//!
//! Calibration: ImageJ (and Fiji, the usual tool for DVI stacks) stores the in-plane pixel
//! size as `XResolution` = pixels per unit and the unit and section spacing in the
//! `ImageDescription` (`unit=micron`, `spacing=0.55`). Only that convention is trusted:
//! a bare `XResolution` in dots per inch is nearly always a meaningless 72 dpi default.
use crate::error::{FormatError, Position, Result};
use std::io::{Read, Seek, Write};
use std::path::Path;
use tiff::decoder::Decoder;
use tiff::encoder::colortype::{Gray16, Gray8};
use tiff::encoder::{Rational, TiffEncoder, TiffKind};
use tiff::tags::Tag;
use tiff::{ColorType, TiffError};

/// Size and sample width of one TIFF page.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct PageShape {
    pub nx: usize,
    pub ny: usize,
    pub bit_depth: u8,
}

impl PageShape {
    pub fn bytes(&self) -> usize {
        self.nx * self.ny * usize::from(self.bit_depth / 8)
    }
}

/// Maps a `tiff` error to ours: an early end of data is truncation, missing decoder
/// support an unsupported format, anything else a corrupt file.
pub(crate) fn tiff_error(path: &Path, e: TiffError) -> FormatError {
    match e {
        TiffError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => FormatError::Truncated {
            path: path.to_owned(),
            at: Position::Unknown,
            detail: "TIFF data ends before the image is complete".into(),
        },
        TiffError::IoError(io) => FormatError::io(path, io),
        TiffError::UnsupportedError(u) => {
            FormatError::UnknownFormat { path: path.to_owned(), detail: format!("TIFF feature not supported: {u}") }
        }
        other => FormatError::Malformed { path: path.to_owned(), at: Position::Unknown, detail: format!("corrupt TIFF: {other}") },
    }
}

fn color_name(c: ColorType, sample_format: u16) -> String {
    let kind = match sample_format {
        2 => "I",
        3 => "F",
        _ => "",
    };
    match c {
        ColorType::Gray(b) => format!("Gray{kind}{b}"),
        ColorType::RGB(b) => format!("RGB{b}"),
        ColorType::Palette(b) => format!("Palette{b}"),
        ColorType::GrayA(b) => format!("GrayA{b}"),
        ColorType::RGBA(b) => format!("RGBA{b}"),
        ColorType::CMYK(b) => format!("CMYK{b}"),
        ColorType::CMYKA(b) => format!("CMYKA{b}"),
        ColorType::YCbCr(b) => format!("YCbCr{b}"),
        ColorType::Lab(b) => format!("Lab{b}"),
        ColorType::Multiband { bit_depth, num_samples } => format!("{num_samples}-sample {bit_depth}-bit"),
        _ => format!("{c:?}"),
    }
}

/// Bytes of one value of TIFF field type `t` (unknown types: 1).
fn tiff_type_size(t: u16) -> u64 {
    match t {
        3 | 8 => 2,
        4 | 9 | 11 | 13 => 4,
        5 | 10 | 12 | 16 | 17 | 18 => 8,
        _ => 1,
    }
}

/// Walks the chain of image directories before the `tiff` crate does and refuses an
/// entry whose value count needs more bytes than the file holds: the crate reserves
/// memory for a tag's values from the count alone (up to its 256 MiB limit), so a
/// corrupt count of a few bytes would otherwise cost that much memory. Anything this
/// walk cannot read (a directory beyond the end, a cut entry) is left to the crate,
/// which reports it.
pub(crate) fn check_directory_counts<R: Read + Seek>(r: &mut R, file_len: u64, path: &Path) -> Result<()> {
    use std::io::SeekFrom;
    let mut head = [0u8; 16];
    if r.seek(SeekFrom::Start(0)).is_err() || r.read_exact(&mut head[..8]).is_err() {
        return Ok(());
    }
    let le = match &head[..2] {
        b"II" => true,
        b"MM" => false,
        _ => return Ok(()),
    };
    let u16_at = |b: &[u8]| if le { u16::from_le_bytes([b[0], b[1]]) } else { u16::from_be_bytes([b[0], b[1]]) };
    let u32_at = |b: &[u8]| {
        let a = [b[0], b[1], b[2], b[3]];
        (if le { u32::from_le_bytes(a) } else { u32::from_be_bytes(a) }) as u64
    };
    let u64_at = |b: &[u8]| {
        let a = [b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]];
        if le { u64::from_le_bytes(a) } else { u64::from_be_bytes(a) }
    };
    let big = match u16_at(&head[2..4]) {
        42 => false,
        43 => true,
        _ => return Ok(()),
    };
    let mut next = if big {
        if r.read_exact(&mut head[8..16]).is_err() {
            return Ok(());
        }
        u64_at(&head[8..16])
    } else {
        u32_at(&head[4..8])
    };
    let (entry_len, count_len) = if big { (20u64, 8u64) } else { (12, 2) };
    let mut seen = std::collections::HashSet::new();
    let mut entry = [0u8; 20];
    while next != 0 && next < file_len && seen.insert(next) {
        let mut n = [0u8; 8];
        if r.seek(SeekFrom::Start(next)).is_err() || r.read_exact(&mut n[..count_len as usize]).is_err() {
            return Ok(());
        }
        let entries = if big { u64_at(&n) } else { u16_at(&n) as u64 };
        let first = next + count_len;
        for k in 0..entries {
            let at = first + k * entry_len;
            if at + entry_len > file_len || r.read_exact(&mut entry[..entry_len as usize]).is_err() {
                return Ok(());
            }
            let (tag, typ) = (u16_at(&entry[0..2]), u16_at(&entry[2..4]));
            let count = if big { u64_at(&entry[4..12]) } else { u32_at(&entry[4..8]) };
            let bytes = count.saturating_mul(tiff_type_size(typ));
            if bytes > file_len {
                return Err(FormatError::Malformed {
                    path: path.to_owned(),
                    at: Position::Byte(at),
                    detail: format!(
                        "corrupt TIFF: tag {tag} declares {count} values ({bytes} bytes), more than the {file_len}-byte file holds"
                    ),
                });
            }
        }
        let mut off = [0u8; 8];
        let olen = if big { 8 } else { 4 };
        if r.read_exact(&mut off[..olen]).is_err() {
            return Ok(());
        }
        next = if big { u64_at(&off) } else { u32_at(&off) };
    }
    Ok(())
}

/// The current page's shape, checked to be 8- or 16-bit unsigned single-sample gray.
pub(crate) fn page_shape<R: Read + Seek>(dec: &mut Decoder<R>, path: &Path) -> Result<PageShape> {
    let (w, h) = dec.dimensions().map_err(|e| tiff_error(path, e))?;
    let color = dec.colortype().map_err(|e| tiff_error(path, e))?;
    let sample_format = match dec.find_tag_unsigned_vec::<u16>(Tag::SampleFormat) {
        Ok(Some(v)) => v.first().copied().unwrap_or(1),
        Ok(None) => 1,
        Err(e) => return Err(tiff_error(path, e)),
    };
    let bit_depth = match (color, sample_format) {
        (ColorType::Gray(8), 1) => 8,
        (ColorType::Gray(16), 1) => 16,
        _ => return Err(FormatError::UnsupportedPixelType { path: path.to_owned(), found: color_name(color, sample_format) }),
    };
    if w == 0 || h == 0 {
        return Err(FormatError::Malformed {
            path: path.to_owned(),
            at: Position::Unknown,
            detail: format!("corrupt TIFF: image of {w}×{h} pixels"),
        });
    }
    Ok(PageShape { nx: w as usize, ny: h as usize, bit_depth })
}

/// How many decoded bytes one byte of the file can at most expand to, per compression:
/// uncompressed 1, PackBits 2 bytes → 128, Deflate ≈ 1032, LZW (12-bit codes for strings
/// of up to 4096 bytes) ≈ 2731. Bounds the buffer a header may make us allocate.
fn expansion_bound(compression: u16) -> u64 {
    match compression {
        1 => 1,
        32773 => 64,
        8 | 32946 => 1100,
        5 => 2800,
        _ => 4096,
    }
}

/// Decodes the current page (of `shape`, already checked) into `out`, widening 8-bit
/// samples. `buf` is a reusable byte buffer; `file_len` bounds what the header may claim.
pub(crate) fn read_page<R: Read + Seek>(
    dec: &mut Decoder<R>,
    path: &Path,
    shape: PageShape,
    file_len: u64,
    buf: &mut Vec<u8>,
    out: &mut [u16],
) -> Result<()> {
    let bytes = shape.bytes();
    let compression = dec.find_tag_unsigned::<u16>(Tag::Compression).map_err(|e| tiff_error(path, e))?.unwrap_or(1);
    let bound = file_len.saturating_mul(expansion_bound(compression));
    if bytes as u64 > bound {
        return Err(FormatError::Malformed {
            path: path.to_owned(),
            at: Position::Unknown,
            detail: format!(
                "corrupt TIFF: a {}×{} page needs {bytes} bytes, more than a {file_len}-byte file with compression {compression} can hold",
                shape.nx, shape.ny
            ),
        });
    }
    buf.resize(bytes, 0);
    dec.read_image_bytes(buf).map_err(|e| tiff_error(path, e))?;
    widen(buf, shape.bit_depth, Order::Native, out);
    Ok(())
}

/// Byte order of 16-bit samples in a decoded buffer.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Order {
    /// The machine's (what the `tiff` decoder produces).
    Native,
    /// Big-endian (PNG, NRRD `endian: big`).
    Big,
    /// Little-endian (NRRD `endian: little`).
    Little,
}

/// Copies decoded samples into `out`: 8-bit widened, 16-bit from the byte order given.
pub(crate) fn widen(bytes: &[u8], bit_depth: u8, order: Order, out: &mut [u16]) {
    if bit_depth == 8 {
        for (o, &b) in out.iter_mut().zip(bytes) {
            *o = u16::from(b);
        }
    } else {
        let f = match order {
            Order::Native => u16::from_ne_bytes,
            Order::Big => u16::from_be_bytes,
            Order::Little => u16::from_le_bytes,
        };
        for (o, b) in out.iter_mut().zip(bytes.chunks_exact(2)) {
            *o = f([b[0], b[1]]);
        }
    }
}

/// (pixel µm, section µm) from an ImageJ description and `XResolution`, when the
/// description names a length unit.
pub(crate) fn imagej_calibration<R: Read + Seek>(dec: &mut Decoder<R>) -> (Option<f64>, Option<f64>) {
    let Ok(Some(desc)) = dec.find_tag(Tag::ImageDescription) else { return (None, None) };
    let Ok(desc) = desc.into_string() else { return (None, None) };
    if !desc.starts_with("ImageJ=") {
        return (None, None);
    }
    let mut unit_um = None;
    let mut spacing = None;
    for line in desc.lines() {
        let Some((k, v)) = line.split_once('=') else { continue };
        match k.trim() {
            "unit" => unit_um = unit_to_um(v.trim()),
            "spacing" => spacing = v.trim().parse::<f64>().ok().filter(|s| s.is_finite() && *s > 0.0),
            _ => {}
        }
    }
    let Some(scale) = unit_um else { return (None, None) };
    let pixel = match dec.find_tag(Tag::XResolution) {
        // XResolution is pixels per unit, so one pixel is d/n units.
        Ok(Some(tiff::decoder::ifd::Value::Rational(n, d))) if n > 0 && d > 0 => Some(f64::from(d) / f64::from(n) * scale),
        _ => None,
    };
    (pixel, spacing.map(|s| s * scale))
}

/// Micrometres per unit for the length-unit spellings ImageJ and NRRD files use.
pub(crate) fn unit_to_um(unit: &str) -> Option<f64> {
    let u = unit.trim_matches('"').trim();
    match u {
        "micron" | "microns" | "um" | "µm" | "μm" | "\\u00B5m" | "micrometer" | "micrometre" => Some(1.0),
        "nm" | "nanometer" | "nanometre" => Some(1e-3),
        "mm" | "millimeter" | "millimetre" => Some(1e3),
        "cm" | "centimeter" | "centimetre" => Some(1e4),
        "m" | "meter" | "metre" => Some(1e6),
        _ => None,
    }
}

/// The best rational approximation n/d of `x` > 0 with n, d ≤ `u32::MAX` (continued
/// fractions). Exact for the decimal pixel sizes in use (1/1.77 = 100/177).
pub(crate) fn best_rational(x: f64) -> Rational {
    let max = f64::from(u32::MAX);
    let (mut p0, mut q0, mut p1, mut q1) = (0.0f64, 1.0f64, 1.0f64, 0.0f64);
    let mut v = x;
    for _ in 0..64 {
        let a = v.floor();
        let (p2, q2) = (a * p1 + p0, a * q1 + q0);
        if p2 > max || q2 > max {
            break;
        }
        (p0, q0, p1, q1) = (p1, q1, p2, q2);
        let frac = v - a;
        if frac < 1e-12 || (p1 / q1 - x).abs() <= f64::EPSILON * x {
            break;
        }
        v = 1.0 / frac;
    }
    if q1 == 0.0 {
        // x beyond u32: the largest representable value.
        return Rational { n: u32::MAX, d: 1 };
    }
    Rational { n: p1.max(1.0) as u32, d: q1 as u32 }
}

/// The ImageJ description recording µm units and the section spacing.
fn imagej_description(slice_um: f64) -> String {
    format!("ImageJ=1.11a\nunit=micron\nspacing={slice_um}\nloop=false\n")
}

/// What every written page carries: size, sample width and calibration.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PageMeta {
    pub dims: [usize; 2],
    pub bit_depth: u8,
    pub pixel_um: f64,
    pub slice_um: f64,
}

/// Writes one uncompressed gray page (8-bit when `bit_depth == 8`, else 16-bit) with the
/// ImageJ calibration. `section` has already been checked against the dimensions.
pub(crate) fn write_page<W: Write + Seek, K: TiffKind>(
    enc: &mut TiffEncoder<W, K>,
    path: &Path,
    meta: PageMeta,
    section: &[u16],
    scratch: &mut Vec<u8>,
) -> Result<()> {
    let PageMeta { dims, bit_depth, pixel_um, slice_um } = meta;
    let e = |e| tiff_error(path, e);
    let (w, h) = (dims[0] as u32, dims[1] as u32);
    let res = best_rational(1.0 / pixel_um);
    let desc = imagej_description(slice_um);
    if bit_depth == 8 {
        scratch.clear();
        scratch.extend(section.iter().map(|&v| v as u8));
        let mut img = enc.new_image::<Gray8>(w, h).map_err(e)?;
        img.encoder().write_tag(Tag::ImageDescription, desc.as_str()).map_err(e)?;
        img.encoder().write_tag(Tag::XResolution, res.clone()).map_err(e)?;
        img.encoder().write_tag(Tag::YResolution, res).map_err(e)?;
        img.write_data(scratch).map_err(e)
    } else {
        let mut img = enc.new_image::<Gray16>(w, h).map_err(e)?;
        img.encoder().write_tag(Tag::ImageDescription, desc.as_str()).map_err(e)?;
        img.encoder().write_tag(Tag::XResolution, res.clone()).map_err(e)?;
        img.encoder().write_tag(Tag::YResolution, res).map_err(e)?;
        img.write_data(section).map_err(e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rational_approximations_are_exact_for_decimal_sizes() {
        for &p in &[1.77, 0.55, 0.7, 2.0, 1.0 / 3.0, 123.456] {
            let r = best_rational(1.0 / p);
            assert_eq!(f64::from(r.d) / f64::from(r.n), p, "{p}: {}/{}", r.n, r.d);
        }
    }
}
