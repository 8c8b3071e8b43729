//! PNG sections through the `png` crate: 8- or 16-bit grayscale only (16-bit samples are
//! big-endian in PNG). PNG has no field for a section spacing, so calibration comes from
//! the folder's `stack.json` or the command line.
use super::tiff_stack::{widen, Order, PageShape};
use crate::error::{FormatError, Position, Result};
use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::Path;

fn png_error(path: &Path, e: png::DecodingError) -> FormatError {
    match e {
        png::DecodingError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => FormatError::Truncated {
            path: path.to_owned(),
            at: Position::Unknown,
            detail: "PNG data ends before the image is complete".into(),
        },
        png::DecodingError::IoError(io) => FormatError::io(path, io),
        other => FormatError::Malformed { path: path.to_owned(), at: Position::Unknown, detail: format!("corrupt PNG: {other}") },
    }
}

fn open_png(path: &Path) -> Result<png::Reader<BufReader<File>>> {
    let f = File::open(path).map_err(|e| FormatError::io(path, e))?;
    png::Decoder::new(BufReader::new(f)).read_info().map_err(|e| png_error(path, e))
}

fn shape_of(reader: &png::Reader<BufReader<File>>, path: &Path) -> Result<PageShape> {
    let info = reader.info();
    let bits = info.bit_depth as u8;
    let bit_depth = match (info.color_type, bits) {
        (png::ColorType::Grayscale, 8) => 8,
        (png::ColorType::Grayscale, 16) => 16,
        (c, b) => {
            let name = match c {
                png::ColorType::Grayscale => "Gray",
                png::ColorType::Rgb => "RGB",
                png::ColorType::Indexed => "Palette",
                png::ColorType::GrayscaleAlpha => "GrayA",
                png::ColorType::Rgba => "RGBA",
            };
            return Err(FormatError::UnsupportedPixelType { path: path.to_owned(), found: format!("{name}{b}") });
        }
    };
    Ok(PageShape { nx: info.width as usize, ny: info.height as usize, bit_depth })
}

/// The image's shape from its header (nothing decoded).
pub(crate) fn png_shape(path: &Path) -> Result<PageShape> {
    shape_of(&open_png(path)?, path)
}

/// Decodes the image, checked to be of `expect`, into `out`.
pub(crate) fn read_png(path: &Path, expect: PageShape, buf: &mut Vec<u8>, out: &mut [u16]) -> Result<PageShape> {
    let mut reader = open_png(path)?;
    let shape = shape_of(&reader, path)?;
    if shape != expect {
        return Ok(shape);
    }
    // zlib expands at most ≈1032:1, so a header claiming more than that is corrupt —
    // checked before the buffer is sized from the header.
    let file_len = std::fs::metadata(path).map_err(|e| FormatError::io(path, e))?.len();
    let need = reader.output_buffer_size().unwrap_or(usize::MAX);
    if need as u128 > u128::from(file_len) * 1100 {
        return Err(FormatError::Malformed {
            path: path.to_owned(),
            at: Position::Unknown,
            detail: format!("corrupt PNG: header claims {need} bytes of pixels from a {file_len}-byte file"),
        });
    }
    buf.resize(need, 0);
    reader.next_frame(buf).map_err(|e| png_error(path, e))?;
    widen(&buf[..shape.bytes()], shape.bit_depth, Order::Big, out);
    Ok(shape)
}

/// Writes one gray PNG (fast deflate: section images are large and written in bulk).
pub(crate) fn write_png(path: &Path, dims: [usize; 2], bit_depth: u8, section: &[u16], scratch: &mut Vec<u8>) -> Result<File> {
    let io = |e| FormatError::io(path, e);
    let enc_err = |e: png::EncodingError| match e {
        png::EncodingError::IoError(e) => FormatError::io(path, e),
        other => FormatError::Unwritable { path: path.to_owned(), detail: other.to_string() },
    };
    let file = File::options().write(true).create_new(true).open(path).map_err(io)?;
    let mut w = BufWriter::with_capacity(1 << 16, file);
    {
        let mut enc = png::Encoder::new(&mut w, dims[0] as u32, dims[1] as u32);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_compression(png::Compression::Fast);
        scratch.clear();
        if bit_depth == 8 {
            enc.set_depth(png::BitDepth::Eight);
            scratch.extend(section.iter().map(|&v| v as u8));
        } else {
            enc.set_depth(png::BitDepth::Sixteen);
            scratch.extend(section.iter().flat_map(|v| v.to_be_bytes()));
        }
        let mut writer = enc.write_header().map_err(enc_err)?;
        writer.write_image_data(scratch).map_err(enc_err)?;
        writer.finish().map_err(enc_err)?;
    }
    w.into_inner().map_err(|e| FormatError::io(path, e.into_error()))
}
