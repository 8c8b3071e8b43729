//! Section-stack I/O: writer → reader round trips for every format, natural order,
//! calibration from independently made files, every malformed case with its error kind
//! and the file it names, a seeded mutation fuzz (no panics), streaming (no allocation of
//! more than a section or two) and the decode speed of a full-size section.
//!
//! Malformed stacks are generated into temporary folders by the tests themselves (the
//! `tiff` and `png` encoders make the odd ones: RGB, mixed page sizes, LZW).
use mesometry_formats::volume::{format_from_path, StackFormat, StackInfo, StackReader, StackWriter, SIDECAR};
use mesometry_formats::{FormatError, FormatErrorKind};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;
use tiff::encoder::colortype::{Gray16, Gray8, RGB8};
use tiff::encoder::{Compression, TiffEncoder};

// ---------------------------------------------------------------- allocation watch
// Counts allocations made on a thread that armed the watch (tests run in parallel
// threads; only the arming thread's allocations are its own).
struct Watching;
thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}
static TOTAL_WATCHED: AtomicUsize = AtomicUsize::new(0);

fn note(size: usize) {
    let _ = ARMED.try_with(|a| {
        if a.get() {
            let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
            TOTAL_WATCHED.fetch_add(1, Ordering::Relaxed);
        }
    });
}

unsafe impl GlobalAlloc for Watching {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Watching = Watching;

/// Runs `f` and returns its result with the largest single allocation it made.
fn largest_allocation<T>(f: impl FnOnce() -> T) -> (T, usize) {
    LARGEST.with(|l| l.set(0));
    ARMED.with(|a| a.set(true));
    let r = f();
    ARMED.with(|a| a.set(false));
    (r, LARGEST.with(|l| l.get()))
}

// ---------------------------------------------------------------- helpers
fn random_sections(dims: [usize; 2], n: usize, bit_depth: u8, seed: u64) -> Vec<Vec<u16>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let max: u16 = if bit_depth == 8 { 255 } else { u16::MAX };
    (0..n)
        .map(|k| {
            let mut s: Vec<u16> = (0..dims[0] * dims[1]).map(|_| rng.random_range(0..=max)).collect();
            // Extremes present in every section, so full range round-trips.
            s[0] = 0;
            s[1] = max;
            s[2] = k as u16;
            s
        })
        .collect()
}

fn write_stack(path: &Path, format: StackFormat, dims: [usize; 2], bit_depth: u8, sections: &[Vec<u16>]) {
    let mut w = StackWriter::create(path, format, dims, bit_depth, 1.77, 0.55).unwrap();
    for s in sections {
        w.write_section(s).unwrap();
    }
    w.finish(sections.len()).unwrap();
}

fn read_all(path: &Path) -> (StackInfo, Vec<Vec<u16>>) {
    let mut r = StackReader::open(path).unwrap();
    let info = r.info().clone();
    let mut out = Vec::new();
    for k in 0..info.sections {
        let mut s = vec![0u16; info.dims[0] * info.dims[1]];
        r.read_section(k, &mut s).unwrap();
        out.push(s);
    }
    (info, out)
}

fn open_err(path: &Path) -> FormatError {
    match StackReader::open(path) {
        Ok(mut r) => {
            // Some damage shows only when the pixels are decoded.
            let n = r.info().dims[0] * r.info().dims[1];
            let mut s = vec![0u16; n];
            for k in 0..r.info().sections {
                if let Err(e) = r.read_section(k, &mut s) {
                    return e;
                }
            }
            panic!("{} opened and read without error", path.display())
        }
        Err(e) => e,
    }
}

/// The error is about `file` and its message names it.
fn assert_names(e: &FormatError, file: &Path) {
    let msg = e.to_string();
    let name = file.file_name().unwrap().to_string_lossy();
    assert!(msg.contains(&*name), "message {msg:?} does not name {name}");
    assert_eq!(e.path(), file, "error path for {msg:?}");
}

fn tiff_file(path: &Path, pages: &[(u32, u32)], value: u8) {
    let mut enc = TiffEncoder::new(File::create(path).unwrap()).unwrap();
    for &(w, h) in pages {
        enc.write_image::<Gray8>(w, h, &vec![value; (w * h) as usize]).unwrap();
    }
}

/// A stack folder of `n` 8×6 8-bit sections named `slice_001.tif` …, section k all k + 1.
fn numbered_folder(dir: &Path, n: usize) -> Vec<PathBuf> {
    std::fs::create_dir_all(dir).unwrap();
    (1..=n)
        .map(|k| {
            let p = dir.join(format!("slice_{k:03}.tif"));
            tiff_file(&p, &[(8, 6)], k as u8);
            p
        })
        .collect()
}

// ---------------------------------------------------------------- round trips
#[test]
fn every_format_round_trips_bit_exact_in_8_and_16_bit() {
    let tmp = tempfile::tempdir().unwrap();
    // Odd, non-square sections catch row/column mix-ups and strip padding.
    let dims = [37, 23];
    let cases = [
        ("tiff_folder", StackFormat::TiffFolder),
        ("png_folder", StackFormat::PngFolder),
        ("multi.tif", StackFormat::MultiPageTiff),
        ("detached.nhdr", StackFormat::Nrrd),
        ("attached.nrrd", StackFormat::Nrrd),
    ];
    for bit_depth in [8u8, 16] {
        for (i, (name, format)) in cases.iter().enumerate() {
            let path = tmp.path().join(format!("{bit_depth}_{name}"));
            let sections = random_sections(dims, 5, bit_depth, 100 + i as u64);
            write_stack(&path, *format, dims, bit_depth, &sections);
            assert_eq!(format_from_path(&path).unwrap(), *format, "{name}");
            let (info, back) = read_all(&path);
            assert_eq!(info.dims, dims, "{name}");
            assert_eq!(info.sections, 5, "{name}");
            assert_eq!(info.bit_depth, bit_depth, "{name}");
            assert_eq!(info.format, *format, "{name}");
            // Calibration is stored exactly (shortest round-trip decimal, or an exact
            // rational 100/177 for the TIFF resolution), so equality is exact.
            assert_eq!(info.pixel_um, Some(1.77), "{name}");
            assert_eq!(info.slice_um, Some(0.55), "{name}");
            assert!(back == sections, "{name} {bit_depth}-bit: samples differ after the round trip");
        }
    }
    // Only the finished outputs are in the folder: no temporaries left.
    let leftovers: Vec<_> = std::fs::read_dir(tmp.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "temporaries left: {leftovers:?}");
    // The detached NRRD wrote its raw data beside the header, of exactly the sample bytes.
    assert_eq!(std::fs::metadata(tmp.path().join("16_detached.raw")).unwrap().len(), 37 * 23 * 5 * 2);
}

#[test]
fn sections_are_read_in_natural_order_and_strays_are_ignored() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("stack");
    std::fs::create_dir(&dir).unwrap();
    // slice1 … slice12 unpadded: byte order would read slice10 second.
    for k in 1..=12u8 {
        tiff_file(&dir.join(format!("slice{k}.tif")), &[(5, 4)], k * 10);
    }
    std::fs::write(dir.join("notes.txt"), "not an image").unwrap();
    std::fs::write(dir.join("._slice3.tif"), "macOS resource fork").unwrap();
    let (info, back) = read_all(&dir);
    assert_eq!(info.sections, 12);
    assert_eq!(info.format, StackFormat::TiffFolder);
    // No stack.json and no ImageJ description: no calibration claimed.
    assert_eq!((info.pixel_um, info.slice_um), (None, None));
    let firsts: Vec<u16> = back.iter().map(|s| s[0]).collect();
    assert_eq!(firsts, (1..=12).map(|k| k * 10).collect::<Vec<u16>>());
    let r = StackReader::open(&dir).unwrap();
    assert_eq!(r.section_path(9), dir.join("slice10.tif"));
}

#[test]
fn calibration_is_read_from_files_made_by_other_tools() {
    let tmp = tempfile::tempdir().unwrap();
    // An ImageJ-style TIFF: 2 pixels per µm → 0.5 µm pixels, 0.25 µm spacing.
    let tif = tmp.path().join("imagej.tif");
    {
        let mut enc = TiffEncoder::new(File::create(&tif).unwrap()).unwrap();
        for _ in 0..2 {
            let mut img = enc.new_image::<Gray16>(3, 2).unwrap();
            img.encoder().write_tag(tiff::tags::Tag::ImageDescription, "ImageJ=1.53t\nimages=2\nunit=micron\nspacing=0.25\n").unwrap();
            img.encoder().write_tag(tiff::tags::Tag::XResolution, tiff::encoder::Rational { n: 2, d: 1 }).unwrap();
            img.write_data(&[1, 2, 3, 4, 5, 60000]).unwrap();
        }
    }
    let (info, back) = read_all(&tif);
    assert_eq!((info.pixel_um, info.slice_um, info.bit_depth, info.sections), (Some(0.5), Some(0.25), 16, 2));
    assert_eq!(back[1], [1, 2, 3, 4, 5, 60000]);

    // A hand-written NRRD: space directions in mm, big-endian 16-bit, data at the end of
    // the file (byte skip -1) after some padding.
    let nrrd = tmp.path().join("mm.nhdr");
    let raw = tmp.path().join("mm.data");
    std::fs::write(
        &nrrd,
        "NRRD0005\n# comment\nkey:=value\ntype: unsigned short\ndimension: 3\nsizes: 2 2 2\n\
         space: right-anterior-superior\nspace directions: (0.00177,0,0) (0,0.00177,0) (0,0,0.00055)\n\
         space units: \"mm\" \"mm\" \"mm\"\nencoding: raw\nendian: big\nbyte skip: -1\ndata file: mm.data\n",
    )
    .unwrap();
    let mut bytes = b"PADDING".to_vec();
    for v in [1u16, 2, 3, 4, 500, 600, 700, 65535] {
        bytes.extend(v.to_be_bytes());
    }
    std::fs::write(&raw, &bytes).unwrap();
    let (info, back) = read_all(&nrrd);
    // 0.00177 mm × 1000 in binary floating point: within a few ulps of 1.77.
    assert!((info.pixel_um.unwrap() - 1.77).abs() < 1e-12, "{:?}", info.pixel_um);
    assert!((info.slice_um.unwrap() - 0.55).abs() < 1e-12, "{:?}", info.slice_um);
    assert_eq!(back, vec![vec![1, 2, 3, 4], vec![500, 600, 700, 65535]]);
    let r = StackReader::open(&nrrd).unwrap();
    assert_eq!(r.section_path(0), raw);

    // Attached NRRD without spacings: no calibration, 8-bit, data after the blank line.
    let att = tmp.path().join("plain.nrrd");
    let mut f = b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 3 1 2\nencoding: raw\n\n".to_vec();
    f.extend([9u8, 8, 7, 6, 5, 4]);
    std::fs::write(&att, f).unwrap();
    let (info, back) = read_all(&att);
    assert_eq!((info.pixel_um, info.slice_um), (None, None));
    assert_eq!(back, vec![vec![9, 8, 7], vec![6, 5, 4]]);
}

#[test]
fn compressed_tiff_and_png_folders_are_read() {
    let tmp = tempfile::tempdir().unwrap();
    let sections = random_sections([19, 11], 3, 16, 7);
    for (name, compression) in [("lzw.tif", Compression::Lzw), ("packbits.tif", Compression::Packbits)] {
        let p = tmp.path().join(name);
        let mut enc = TiffEncoder::new(File::create(&p).unwrap()).unwrap().with_compression(compression);
        for s in &sections {
            enc.write_image::<Gray16>(19, 11, s).unwrap();
        }
        drop(enc);
        let (_, back) = read_all(&p);
        assert!(back == sections, "{name}");
    }
    let dir = tmp.path().join("pngs");
    write_stack(&dir, StackFormat::PngFolder, [19, 11], 16, &sections);
    assert!(dir.join("section_0002.png").is_file());
    assert_eq!(format_from_path(&dir).unwrap(), StackFormat::PngFolder);
}

// ---------------------------------------------------------------- malformed stacks
#[test]
fn a_section_of_another_size_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let files = numbered_folder(&tmp.path().join("s"), 4);
    tiff_file(&files[2], &[(8, 7)], 3);
    let e = open_err(&tmp.path().join("s"));
    assert_eq!(e.kind(), FormatErrorKind::SectionMismatch, "{e}");
    assert_names(&e, &files[2]);
    assert!(e.to_string().contains("8×7") && e.to_string().contains("slice_001.tif"), "{e}");

    // Same size, other sample width.
    let files = numbered_folder(&tmp.path().join("w"), 3);
    let mut enc = TiffEncoder::new(File::create(&files[1]).unwrap()).unwrap();
    enc.write_image::<Gray16>(8, 6, &[0u16; 48]).unwrap();
    drop(enc);
    let e = open_err(&tmp.path().join("w"));
    assert_eq!(e.kind(), FormatErrorKind::SectionMismatch, "{e}");
    assert_names(&e, &files[1]);

    // A PNG among TIFFs.
    let files = numbered_folder(&tmp.path().join("m"), 3);
    let png_dir = tmp.path().join("png_src");
    write_stack(&png_dir, StackFormat::PngFolder, [8, 6], 8, &random_sections([8, 6], 1, 8, 1));
    let stray = tmp.path().join("m").join("slice_004.png");
    std::fs::copy(png_dir.join("section_0000.png"), &stray).unwrap();
    let e = open_err(&tmp.path().join("m"));
    assert_eq!(e.kind(), FormatErrorKind::SectionMismatch, "{e}");
    assert_names(&e, &stray);
    let _ = files;

    // Pages of a multi-page TIFF.
    let multi = tmp.path().join("pages.tif");
    tiff_file(&multi, &[(4, 4), (4, 4), (5, 4)], 1);
    let e = open_err(&multi);
    assert_eq!(e.kind(), FormatErrorKind::SectionMismatch, "{e}");
    assert_names(&e, &multi);
    assert!(e.to_string().contains("page 2"), "{e}");
}

#[test]
fn a_gap_in_the_numbering_names_the_number_and_the_neighbours() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("gap");
    let files = numbered_folder(&dir, 4);
    std::fs::remove_file(&files[2]).unwrap();
    let e = open_err(&dir);
    assert_eq!(e.kind(), FormatErrorKind::MissingSection, "{e}");
    let msg = e.to_string();
    assert!(msg.contains("number 3") && msg.contains("slice_002.tif") && msg.contains("slice_004.tif"), "{msg}");
    assert_eq!(e.path(), dir);

    // A duplicate number is as ambiguous as a gap.
    let dir = tmp.path().join("dup");
    numbered_folder(&dir, 2);
    tiff_file(&dir.join("slice_0002.tif"), &[(8, 6)], 2);
    let e = open_err(&dir);
    assert_eq!(e.kind(), FormatErrorKind::MissingSection, "{e}");
    assert!(e.to_string().contains("used twice"), "{e}");

    // The last section missing: only the sidecar can tell.
    let dir = tmp.path().join("last");
    write_stack(&dir, StackFormat::TiffFolder, [4, 3], 8, &random_sections([4, 3], 3, 8, 2));
    std::fs::remove_file(dir.join("section_0002.tif")).unwrap();
    let e = open_err(&dir);
    assert_eq!(e.kind(), FormatErrorKind::MissingSection, "{e}");
    assert!(e.to_string().contains(SIDECAR) && e.to_string().contains("section_0001.tif"), "{e}");
}

#[test]
fn corrupt_tiffs_are_errors_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("c");
    write_stack(&dir, StackFormat::TiffFolder, [30, 20], 8, &random_sections([30, 20], 3, 8, 3));
    let victim = dir.join("section_0001.tif");
    let bytes = std::fs::read(&victim).unwrap();
    // Cut in half: the directory (written after the pixels) is gone.
    std::fs::write(&victim, &bytes[..bytes.len() / 2]).unwrap();
    let e = open_err(&dir);
    assert!(matches!(e.kind(), FormatErrorKind::Malformed | FormatErrorKind::Truncated), "{e}");
    assert_names(&e, &victim);
    // Garbage with a .tif name.
    std::fs::write(&victim, b"this is not a TIFF file at all").unwrap();
    let e = open_err(&dir);
    assert_eq!(e.kind(), FormatErrorKind::Malformed, "{e}");
    assert_names(&e, &victim);
    // An empty file.
    std::fs::write(&victim, b"").unwrap();
    let e = open_err(&dir);
    assert_eq!(e.kind(), FormatErrorKind::Empty, "{e}");
    assert_names(&e, &victim);

    // A multi-page file cut inside its last page: the encoder writes each page's pixels
    // and then its directory, so page 1's directory and half its pixels are gone while
    // page 0's directory still points at them.
    let multi = tmp.path().join("cut.tif");
    write_stack(&multi, StackFormat::MultiPageTiff, [64, 64], 8, &random_sections([64, 64], 2, 8, 4));
    let mut bytes = std::fs::read(&multi).unwrap();
    let len = bytes.len();
    bytes.truncate(len - 64 * 64 / 2);
    std::fs::write(&multi, &bytes).unwrap();
    let e = open_err(&multi);
    assert!(matches!(e.kind(), FormatErrorKind::Malformed | FormatErrorKind::Truncated), "{e}");
    assert_names(&e, &multi);
}

#[test]
fn zero_sections_is_an_error() {
    let tmp = tempfile::tempdir().unwrap();
    let empty = tmp.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let e = open_err(&empty);
    assert_eq!(e.kind(), FormatErrorKind::NoSections, "{e}");
    assert_eq!(e.path(), empty);
    std::fs::write(empty.join("readme.txt"), "no images here").unwrap();
    assert_eq!(open_err(&empty).kind(), FormatErrorKind::NoSections);
    let nrrd = tmp.path().join("zero.nrrd");
    std::fs::write(&nrrd, "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 4 0\nencoding: raw\n\n").unwrap();
    let e = open_err(&nrrd);
    assert_eq!(e.kind(), FormatErrorKind::NoSections, "{e}");
    assert_names(&e, &nrrd);
}

#[test]
fn rgb_and_other_pixel_types_are_refused_naming_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("rgb");
    let files = numbered_folder(&dir, 3);
    let mut enc = TiffEncoder::new(File::create(&files[1]).unwrap()).unwrap();
    enc.write_image::<RGB8>(8, 6, &[0u8; 8 * 6 * 3]).unwrap();
    drop(enc);
    let e = open_err(&dir);
    assert_eq!(e.kind(), FormatErrorKind::UnsupportedPixelType, "{e}");
    assert_names(&e, &files[1]);
    assert!(e.to_string().contains("unsupported pixel type: RGB8"), "{e}");

    // 32-bit float gray TIFF.
    let f32_tif = tmp.path().join("float.tif");
    let mut enc = TiffEncoder::new(File::create(&f32_tif).unwrap()).unwrap();
    enc.write_image::<tiff::encoder::colortype::Gray32Float>(2, 2, &[0.0f32; 4]).unwrap();
    drop(enc);
    let e = open_err(&f32_tif);
    assert_eq!(e.kind(), FormatErrorKind::UnsupportedPixelType, "{e}");
    assert!(e.to_string().contains("GrayF32"), "{e}");

    // An RGB PNG.
    let pdir = tmp.path().join("rgbpng");
    std::fs::create_dir(&pdir).unwrap();
    let p = pdir.join("a1.png");
    {
        let mut enc = png::Encoder::new(File::create(&p).unwrap(), 2, 2);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header().unwrap().write_image_data(&[0u8; 12]).unwrap();
    }
    let e = open_err(&pdir);
    assert_eq!(e.kind(), FormatErrorKind::UnsupportedPixelType, "{e}");
    assert_names(&e, &p);
    assert!(e.to_string().contains("RGB8"), "{e}");

    // NRRD types other than uchar/ushort.
    for ty in ["float", "short", "int", "double", "signed char"] {
        let h = tmp.path().join("t.nrrd");
        std::fs::write(&h, format!("NRRD0004\ntype: {ty}\ndimension: 3\nsizes: 1 1 1\nencoding: raw\nendian: little\n\n\0\0\0\0\0\0\0\0")).unwrap();
        let e = open_err(&h);
        assert_eq!(e.kind(), FormatErrorKind::UnsupportedPixelType, "{ty}: {e}");
        assert_names(&e, &h);
        assert!(e.to_string().contains(ty), "{e}");
    }
    // A colour axis.
    let h = tmp.path().join("rgb.nrrd");
    std::fs::write(&h, "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 3 4 4\nkinds: RGB-color domain domain\nencoding: raw\n\n").unwrap();
    assert_eq!(open_err(&h).kind(), FormatErrorKind::UnsupportedPixelType);
}

#[test]
fn nrrd_data_shorter_than_the_header_claims_is_refused_before_allocating() {
    let tmp = tempfile::tempdir().unwrap();
    let h = tmp.path().join("cut.nhdr");
    write_stack(&h, StackFormat::Nrrd, [10, 10], 16, &random_sections([10, 10], 4, 16, 5));
    let raw = tmp.path().join("cut.raw");
    let f = File::options().write(true).open(&raw).unwrap();
    f.set_len(799).unwrap();
    drop(f);
    let e = open_err(&h);
    assert_eq!(e.kind(), FormatErrorKind::HeaderClaimExceedsFile, "{e}");
    assert_names(&e, &raw);
    assert!(e.to_string().contains("800 bytes") && e.to_string().contains("only 799 bytes"), "{e}");

    // Sizes far beyond any file (and beyond u64 when multiplied): refused from the header
    // alone, allocating nothing of the claimed size.
    for sizes in ["100000 100000 100000", "18446744073709551615 18446744073709551615 18446744073709551615"] {
        let huge = tmp.path().join("huge.nrrd");
        std::fs::write(&huge, format!("NRRD0004\ntype: ushort\ndimension: 3\nsizes: {sizes}\nencoding: raw\nendian: big\n\n0123456789")).unwrap();
        let (r, largest) = largest_allocation(|| StackReader::open(&huge));
        let e = r.unwrap_err();
        assert_eq!(e.kind(), FormatErrorKind::HeaderClaimExceedsFile, "{e}");
        assert_names(&e, &huge);
        assert!(largest < 1 << 20, "largest allocation {largest} bytes");
    }

    // Other header faults.
    for (text, kind) in [
        ("NRRD0004\ntype: uchar\ndimension: 3\nsizes: 1 1 1\nencoding: gzip\n\nx", FormatErrorKind::UnknownFormat),
        ("NRRD0004\ntype: uchar\ndimension: 2\nsizes: 1 1\nencoding: raw\n\nx", FormatErrorKind::BadHeader),
        ("NRRD0004\ntype: ushort\ndimension: 3\nsizes: 1 1 1\nencoding: raw\n\nxx", FormatErrorKind::BadHeader),
        ("NRRD0004\ntype: uchar\ndimension: 3\nsizes: 1 x 1\nencoding: raw\n\nx", FormatErrorKind::BadHeader),
        ("NRRD0004\ntype: uchar\ndimension: 3\nsizes: 1 1 1\nspacings: 1 2 1\nencoding: raw\n\nx", FormatErrorKind::BadHeader),
        ("PNRRD\ntype: uchar\n\nx", FormatErrorKind::BadHeader),
        ("NRRD0004\ntype: uchar\ndimension: 3\nsizes: 1 1 1\nencoding: raw\ndata file: missing.raw\n", FormatErrorKind::Io),
    ] {
        let p = tmp.path().join("bad.nrrd");
        std::fs::write(&p, text).unwrap();
        let e = open_err(&p);
        assert_eq!(e.kind(), kind, "{text:?}: {e}");
    }
}

#[test]
fn writers_are_atomic_and_check_their_input() {
    let tmp = tempfile::tempdir().unwrap();
    let only_dots = |d: &Path| std::fs::read_dir(d).unwrap().map(|e| e.unwrap().file_name()).collect::<Vec<_>>();
    for (name, format) in [("f", StackFormat::TiffFolder), ("p", StackFormat::PngFolder), ("m.tif", StackFormat::MultiPageTiff), ("n.nhdr", StackFormat::Nrrd), ("n.nrrd", StackFormat::Nrrd)] {
        let path = tmp.path().join(name);
        // Dropped unfinished: nothing stays.
        let mut w = StackWriter::create(&path, format, [4, 4], 8, 1.0, 1.0).unwrap();
        w.write_section(&[1; 16]).unwrap();
        drop(w);
        assert!(only_dots(tmp.path()).is_empty(), "{name}: {:?}", only_dots(tmp.path()));
        // Fewer sections than expected: an error, and nothing stays.
        let mut w = StackWriter::create(&path, format, [4, 4], 8, 1.0, 1.0).unwrap();
        w.write_section(&[1; 16]).unwrap();
        let e = w.finish(2).unwrap_err();
        assert_eq!(e.kind(), FormatErrorKind::Unwritable, "{e}");
        assert!(only_dots(tmp.path()).is_empty(), "{name}: {:?}", only_dots(tmp.path()));
        // Wrong length and out-of-range 8-bit samples.
        let mut w = StackWriter::create(&path, format, [4, 4], 8, 1.0, 1.0).unwrap();
        assert_eq!(w.write_section(&[1; 15]).unwrap_err().kind(), FormatErrorKind::Unwritable);
        let mut s = vec![0u16; 16];
        s[5] = 256;
        let e = w.write_section(&s).unwrap_err();
        assert!(e.to_string().contains("(1, 1)"), "{e}");
        assert_eq!(w.sections_written(), 0);
        assert_eq!(w.finish(0).unwrap_err().kind(), FormatErrorKind::NoSections);
        assert!(only_dots(tmp.path()).is_empty());
    }
    // A folder target that holds something is not overwritten.
    let full = tmp.path().join("full");
    std::fs::create_dir(&full).unwrap();
    std::fs::write(full.join("keep.txt"), "precious").unwrap();
    let e = StackWriter::create(&full, StackFormat::TiffFolder, [2, 2], 8, 1.0, 1.0).unwrap_err();
    assert_eq!(e.kind(), FormatErrorKind::Unwritable);
    assert_eq!(std::fs::read_to_string(full.join("keep.txt")).unwrap(), "precious");
    // An empty folder target is replaced.
    let empty = tmp.path().join("was_empty");
    std::fs::create_dir(&empty).unwrap();
    write_stack(&empty, StackFormat::TiffFolder, [2, 2], 8, &[vec![1, 2, 3, 4]]);
    assert_eq!(read_all(&empty).1, vec![vec![1, 2, 3, 4]]);
    // Bad options.
    for (bd, px) in [(12u8, 1.0), (8, 0.0), (8, f64::NAN)] {
        let e = StackWriter::create(tmp.path().join("o.nrrd"), StackFormat::Nrrd, [2, 2], bd, px, 1.0).unwrap_err();
        assert_eq!(e.kind(), FormatErrorKind::InvalidOption, "{e}");
    }
    // Reading out of range.
    let mut r = StackReader::open(&empty).unwrap();
    assert_eq!(r.read_section(1, &mut [0; 4]).unwrap_err().kind(), FormatErrorKind::InvalidOption);
    assert_eq!(r.read_section(0, &mut [0; 3]).unwrap_err().kind(), FormatErrorKind::InvalidOption);
}

// ---------------------------------------------------------------- hostile bytes
/// Truncates or mutates valid files in a seeded loop: every outcome must be `Ok` or a
/// `FormatError`, never a panic (a panic fails the test and names the iteration).
#[test]
fn mutated_stacks_never_panic() {
    let tmp = tempfile::tempdir().unwrap();
    let mut bases: Vec<(&str, Vec<u8>)> = Vec::new();
    let m8 = tmp.path().join("m8.tif");
    write_stack(&m8, StackFormat::MultiPageTiff, [13, 9], 8, &random_sections([13, 9], 3, 8, 11));
    bases.push(("tif", std::fs::read(&m8).unwrap()));
    let m16 = tmp.path().join("m16.tif");
    write_stack(&m16, StackFormat::MultiPageTiff, [7, 5], 16, &random_sections([7, 5], 2, 16, 12));
    bases.push(("tif", std::fs::read(&m16).unwrap()));
    let lzw = tmp.path().join("lzw.tif");
    {
        let mut enc = TiffEncoder::new(File::create(&lzw).unwrap()).unwrap().with_compression(Compression::Lzw);
        for s in random_sections([16, 16], 2, 8, 13) {
            enc.write_image::<Gray8>(16, 16, &s.iter().map(|&v| (v / 32) as u8).collect::<Vec<_>>()).unwrap();
        }
    }
    bases.push(("tif", std::fs::read(&lzw).unwrap()));
    let nrrd = tmp.path().join("a.nrrd");
    write_stack(&nrrd, StackFormat::Nrrd, [6, 4], 16, &random_sections([6, 4], 2, 16, 14));
    bases.push(("nrrd", std::fs::read(&nrrd).unwrap()));
    let pdir = tmp.path().join("pngsrc");
    write_stack(&pdir, StackFormat::PngFolder, [9, 7], 8, &random_sections([9, 7], 1, 8, 15));
    bases.push(("png", std::fs::read(pdir.join("section_0000.png")).unwrap()));

    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let (mut ok, mut err) = (0, 0);
    for it in 0..600 {
        let (kind, base) = &bases[it % bases.len()];
        let mut b = base.clone();
        match rng.random_range(0..4) {
            0 => b.truncate(rng.random_range(0..b.len())),
            1 => {
                for _ in 0..rng.random_range(1..=4) {
                    let i = rng.random_range(0..b.len());
                    b[i] ^= 1 << rng.random_range(0..8);
                }
            }
            2 => {
                // A random 32-bit word: offsets, counts and sizes become arbitrary.
                let i = rng.random_range(0..b.len().saturating_sub(4).max(1));
                let w: u32 = rng.random();
                for (d, byte) in b[i..].iter_mut().zip(w.to_le_bytes()) {
                    *d = byte;
                }
            }
            _ => {
                // Mutate near the end, where the TIFF encoder puts the last directory.
                let lo = b.len().saturating_sub(200);
                for _ in 0..rng.random_range(1..=6) {
                    let i = rng.random_range(lo..b.len());
                    b[i] = rng.random();
                }
            }
        }
        let path = match *kind {
            "png" => {
                let d = tmp.path().join(format!("fuzz_png_{it}"));
                std::fs::create_dir(&d).unwrap();
                std::fs::write(d.join("s1.png"), &b).unwrap();
                d
            }
            ext => {
                let p = tmp.path().join(format!("fuzz_{it}.{ext}"));
                std::fs::write(&p, &b).unwrap();
                p
            }
        };
        let outcome = std::panic::catch_unwind(|| -> Result<(), FormatError> {
            let mut r = StackReader::open(&path)?;
            let mut s = vec![0u16; r.info().section_len()];
            for k in 0..r.info().sections {
                r.read_section(k, &mut s)?;
            }
            Ok(())
        });
        match outcome {
            Ok(Ok(())) => ok += 1,
            Ok(Err(e)) => {
                // Every error names the file it is about.
                assert!(e.to_string().contains(&*path.file_name().unwrap().to_string_lossy()) || e.path().starts_with(&path), "{e}");
                err += 1
            }
            Err(_) => panic!("iteration {it} ({kind}) panicked"),
        }
        if path.is_dir() {
            std::fs::remove_dir_all(&path).unwrap();
        } else {
            std::fs::remove_file(&path).unwrap();
        }
    }
    eprintln!("mutated stacks: {ok} read, {err} refused");
    // Both outcomes occur: mutations inside pixel data decode fine, others are caught.
    assert!(ok > 20 && err > 100, "ok {ok}, err {err}");
}

// ---------------------------------------------------------------- streaming and speed
#[test]
fn readers_and_writers_can_move_between_threads() {
    fn send<T: Send>() {}
    send::<StackReader>();
    send::<StackWriter>();
}

#[test]
fn reading_keeps_at_most_one_section() {
    let tmp = tempfile::tempdir().unwrap();
    let dims = [512, 512];
    let n = 12;
    let section_bytes = 512 * 512;
    let sections = random_sections(dims, n, 8, 21);
    for (name, format) in [("f", StackFormat::TiffFolder), ("m.tif", StackFormat::MultiPageTiff), ("r.nhdr", StackFormat::Nrrd), ("p", StackFormat::PngFolder)] {
        let path = tmp.path().join(name);
        write_stack(&path, format, dims, 8, &sections);
        let mut out = vec![0u16; dims[0] * dims[1]];
        let (sum, largest) = largest_allocation(|| {
            let mut r = StackReader::open(&path).unwrap();
            let mut sum = 0u64;
            for k in 0..n {
                r.read_section(k, &mut out).unwrap();
                sum += out.iter().map(|&v| u64::from(v)).sum::<u64>();
            }
            sum
        });
        let want: u64 = sections.iter().flatten().map(|&v| u64::from(v)).sum();
        assert_eq!(sum, want, "{name}");
        // One decoded section of bytes; the PNG inflater's fixed ≈129 KiB window is the
        // next largest. The whole stack would be 12 sections.
        assert!(largest <= 2 * section_bytes, "{name}: largest allocation {largest} bytes, a section is {section_bytes}");
    }
}

#[test]
fn a_full_frame_uncompressed_section_decodes_in_milliseconds() {
    let tmp = tempfile::tempdir().unwrap();
    // 2048 × 2048 8-bit = 4 MiB, a DVI full frame.
    let dims = [2048, 2048];
    let sections = random_sections(dims, 2, 8, 31);
    let mut report = Vec::new();
    for (name, format) in [("f", StackFormat::TiffFolder), ("m.tif", StackFormat::MultiPageTiff), ("r.nhdr", StackFormat::Nrrd)] {
        let path = tmp.path().join(name);
        write_stack(&path, format, dims, 8, &sections);
        let mut r = StackReader::open(&path).unwrap();
        let mut out = vec![0u16; dims[0] * dims[1]];
        let mut best = f64::INFINITY;
        for rep in 0..6 {
            let t = Instant::now();
            r.read_section(rep % 2, &mut out).unwrap();
            best = best.min(t.elapsed().as_secs_f64());
            assert!(out == sections[rep % 2]);
        }
        report.push(format!("{name}: {:.2} ms", best * 1e3));
        // Measured ≈ 1–3 ms (page cache); the bound only catches a pathological decoder
        // (byte-wise reads, per-pixel allocation), with headroom for a busy 2-core machine.
        assert!(best < 0.1, "{name}: best of 6 reads {:.1} ms", best * 1e3);
    }
    eprintln!("4 MiB 8-bit section read (best of 6): {}", report.join(", "));
}
