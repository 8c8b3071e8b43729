//! The fuzz targets: one per parser, each with its seed corpus and the call it fuzzes.
//!
//! In-memory parsers (`parse_ply`, `parse_xyz`, `parse_ds`, `parse_model_json`) are
//! called on the bytes directly. The stack readers open paths (a NRRD header names its
//! data file, a folder holds a `stack.json` beside its images), so their targets write
//! the input to a file in a private scratch folder on tmpfs (`/dev/shm` when present)
//! per execution and open that.
use mesometry_formats::volume::{StackFormat, StackReader, StackWriter};
use mesometry_formats::{ds, model_json, ply, xyz};
use std::path::{Path, PathBuf};

/// What one execution returned: `Ok` with a short summary, or the error message.
pub type Outcome = Result<String, String>;

/// A fuzz target.
pub struct Target {
    /// Its name on the command line.
    pub name: &'static str,
    /// Valid and malformed files to start from.
    pub seeds: Vec<Vec<u8>>,
    /// Format keywords added to the corpus-derived dictionary.
    pub dict_extra: &'static [&'static str],
    /// Repairs a mutated input's checksums (E57 pages) so that mutations reach the
    /// parser behind the check; applied to three in four generated inputs.
    pub fixup: Option<fn(&mut Vec<u8>)>,
    /// The constant term of the allocation limit (bytes; the limit is 64 × the input's
    /// size plus this): 16 MiB, but 64 MiB for STEP, whose exact surfaces are tessellated
    /// at a fixed chordal tolerance so that a valid 2 KB sphere needs a 30 MiB mesh.
    pub alloc_floor: usize,
    run: Box<dyn FnMut(&[u8]) -> Outcome>,
    _scratch: Option<Scratch>,
}

impl Target {
    /// A target around any parser: `run` is called on each input.
    pub fn custom(
        name: &'static str,
        seeds: Vec<Vec<u8>>,
        run: impl FnMut(&[u8]) -> Outcome + 'static,
    ) -> Target {
        Target {
            name,
            seeds,
            dict_extra: &[],
            fixup: None,
            alloc_floor: 16 << 20,
            run: Box::new(run),
            _scratch: None,
        }
    }

    /// Runs the parser on `data`.
    pub fn run(&mut self, data: &[u8]) -> Outcome {
        (self.run)(data)
    }
}

/// Chordal tolerance (µm) at which the `step` target tessellates what it imports.
#[cfg(feature = "step")]
pub const STEP_FUZZ_TOLERANCE_UM: f64 = 1.0;
/// Triangle budget of the `step` target's tessellation: 10⁵, a tenth of the import's
/// default, so that a valid mutant describing a large part (a 2 KB sphere of radius
/// 256 mm) meshes in a fraction of a second instead of the 5–7 s and 120 MiB that 10⁶
/// triangles take; the budget search itself runs as in the import.
#[cfg(feature = "step")]
pub const STEP_FUZZ_TRIANGLE_BUDGET: f64 = 1.0e5;

/// Every target name.
pub const NAMES: &[&str] = &[
    "ply",
    "xyz",
    "ds",
    "model_json",
    "nrrd",
    "tiff",
    "stack_json",
    "png",
    "stl",
    "obj",
    "gltf",
    "e57",
    "pcd",
    "step",
];

/// The workspace root (this crate's parent folder).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("fuzz/ has a parent")
        .to_owned()
}

/// Files under `dirs` (recursively) whose extension is one of `exts` (lower case),
/// largest first cut at `max_len` bytes skipped, sorted by path for reproducibility.
pub fn collect_files(dirs: &[PathBuf], exts: &[&str], max_len: u64) -> Vec<(PathBuf, Vec<u8>)> {
    fn walk(d: &Path, out: &mut Vec<PathBuf>) {
        let Ok(rd) = std::fs::read_dir(d) else { return };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, out);
            } else {
                out.push(p);
            }
        }
    }
    let mut paths = Vec::new();
    for d in dirs {
        walk(d, &mut paths);
    }
    paths.sort();
    paths
        .into_iter()
        .filter(|p| {
            let ext = p
                .extension()
                .map(|e| e.to_string_lossy().to_ascii_lowercase())
                .unwrap_or_default();
            exts.contains(&ext.as_str()) && p.metadata().is_ok_and(|m| m.len() <= max_len)
        })
        .filter_map(|p| std::fs::read(&p).ok().map(|d| (p, d)))
        .collect()
}

/// The seed folders: the formats test data (good and bad), the CAD test data, the NIST
/// point sets and the shared data sets.
pub fn seed_dirs() -> Vec<PathBuf> {
    let r = workspace_root();
    vec![
        r.join("formats/tests/data"),
        r.join("cad/tests/data"),
        r.join("core/tests/data/nist-l2"),
        r.join("tests/data"),
        r.join("../shared/data"),
    ]
}

fn seeds(exts: &[&str]) -> Vec<Vec<u8>> {
    collect_files(&seed_dirs(), exts, 256 * 1024)
        .into_iter()
        .map(|(_, d)| d)
        .collect()
}

/// A scratch folder removed on drop.
struct Scratch(PathBuf);

impl Scratch {
    fn new(name: &str) -> Scratch {
        let base = if Path::new("/dev/shm").is_dir() {
            PathBuf::from("/dev/shm")
        } else {
            std::env::temp_dir()
        };
        static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let k = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let p = base.join(format!("mesometry-fuzz-{}-{name}-{k}", std::process::id()));
        let _ = std::fs::remove_dir_all(&p);
        std::fs::create_dir_all(&p).expect("scratch folder");
        Scratch(p)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

fn err(e: impl std::fmt::Display) -> String {
    e.to_string()
}

/// Valid clouds written by our own writers in every encoding, to seed the cloud parsers.
fn written_clouds(ext: &str) -> Vec<Vec<u8>> {
    use mesometry_formats::ply::{PlyEncoding, PlyPrecision, PlyWriteOptions};
    use mesometry_formats::{write_cloud, CloudWriteOptions};
    let dir = Scratch::new("seed");
    let n = 9;
    let pts = (0..n)
        .map(|i| [i as f64 * 0.37, -1.5 * i as f64, 1.0 / (i as f64 + 3.0)])
        .collect::<Vec<_>>();
    let normals = (0..n)
        .map(|i| [0.0, (i as f64).sin(), (i as f64).cos()])
        .collect::<Vec<_>>();
    let mut out = Vec::new();
    for with_normals in [false, true] {
        let cloud = cloud_from(&pts, with_normals.then_some(&normals[..]));
        let opts: Vec<CloudWriteOptions> = if ext == "ply" {
            [
                (PlyEncoding::Ascii, PlyPrecision::Double),
                (PlyEncoding::BinaryLittleEndian, PlyPrecision::Double),
                (PlyEncoding::BinaryBigEndian, PlyPrecision::Float),
            ]
            .into_iter()
            .map(|(encoding, precision)| CloudWriteOptions {
                ply: PlyWriteOptions {
                    encoding,
                    precision,
                },
                ..Default::default()
            })
            .collect()
        } else {
            vec![CloudWriteOptions::default()]
        };
        for (k, o) in opts.into_iter().enumerate() {
            let p = dir.0.join(format!("c{k}.{ext}"));
            if write_cloud(&p, &cloud, &o).is_ok() {
                if let Ok(d) = std::fs::read(&p) {
                    out.push(d);
                }
            }
        }
    }
    out
}

fn cloud_from(pts: &[[f64; 3]], normals: Option<&[[f64; 3]]>) -> mesometry_core::PointCloud {
    use mesometry_core::{Point3, PointCloud, Vector3};
    let p = pts.iter().map(|q| Point3::new(q[0], q[1], q[2])).collect();
    let n = normals.map(|ns| ns.iter().map(|q| Vector3::new(q[0], q[1], q[2])).collect());
    PointCloud::try_new(p, n, Vec::new()).expect("valid cloud")
}

/// A unit tetrahedron (in mm) written by our mesh writer in each of `exts`.
fn written_meshes(exts: &[&str]) -> Vec<Vec<u8>> {
    use mesometry_core::{Point3, TriMesh};
    let dir = Scratch::new("meshseed");
    let mesh = TriMesh {
        vertices: vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1e3, 0.0, 0.0),
            Point3::new(0.0, 1e3, 0.0),
            Point3::new(0.0, 0.0, 1e3),
        ],
        triangles: vec![[0, 2, 1], [0, 1, 3], [1, 2, 3], [0, 3, 2]],
        face_ids: vec![0, 0, 1, 1],
    };
    let names = vec!["base".to_owned(), "top".to_owned()];
    let mut out = Vec::new();
    for e in exts {
        let p = dir.0.join(format!("t.{e}"));
        let scale = if *e == "gltf" || *e == "glb" {
            1e6
        } else {
            1e3
        };
        if mesometry_formats::mesh::write_mesh(&p, &mesh, &names, scale).is_ok() {
            out.extend(std::fs::read(&p).ok());
        }
    }
    out
}

/// CRC-32C (Castagnoli), bitwise.
pub fn crc32c(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in data {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0x82F6_3B78
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

/// Rewrites the checksum of every whole 1024-byte E57 page: CRC-32C of the page's first
/// 1020 bytes, stored big-endian in its last four (as the E57 reference writer does).
fn e57_fix_checksums(data: &mut Vec<u8>) {
    for page in data.chunks_exact_mut(1024) {
        let c = crc32c(&page[..1020]);
        page[1020..].copy_from_slice(&c.to_be_bytes());
    }
}

/// A small stack written by our writer in `format`, returned as the bytes of its files
/// (file name, bytes).
fn written_stack(
    format: StackFormat,
    name: &str,
    dims: [usize; 2],
    bit_depth: u8,
    n: usize,
) -> Vec<(String, Vec<u8>)> {
    let dir = Scratch::new("stack");
    let target = dir.0.join(name);
    let mut out = Vec::new();
    let Ok(mut w) = StackWriter::create(&target, format, dims, bit_depth, 1.77, 0.55) else {
        return out;
    };
    for k in 0..n {
        let s: Vec<u16> = (0..dims[0] * dims[1])
            .map(|i| ((i * 7 + k * 13) % if bit_depth == 8 { 256 } else { 65536 }) as u16)
            .collect();
        if w.write_section(&s).is_err() {
            return out;
        }
    }
    if w.finish(n).is_err() {
        return out;
    }
    let mut files = Vec::new();
    if target.is_dir() {
        if let Ok(rd) = std::fs::read_dir(&target) {
            files.extend(rd.flatten().map(|e| e.path()));
        }
    } else if let Ok(rd) = std::fs::read_dir(&dir.0) {
        files.extend(rd.flatten().map(|e| e.path()));
    }
    files.sort();
    for f in files {
        if let Ok(d) = std::fs::read(&f) {
            out.push((f.file_name().unwrap().to_string_lossy().into_owned(), d));
        }
    }
    out
}

/// Opens the stack at `path` and reads up to four sections, each only when its size is
/// within what the input could hold (so the harness itself never allocates from a
/// header: 64 samples an input byte plus 1 Mi samples).
fn open_and_read(path: &Path, input_len: usize) -> Outcome {
    let mut r = StackReader::open(path).map_err(err)?;
    let info = r.info().clone();
    let n = info.dims[0]
        .checked_mul(info.dims[1])
        .ok_or("section size overflows")?;
    let cap = 64 * input_len + (1 << 20);
    if n > cap {
        return Ok(format!(
            "opened {}x{}x{}, section not read (larger than the input allows)",
            info.dims[0], info.dims[1], info.sections
        ));
    }
    let mut buf = vec![0u16; n];
    for k in 0..info.sections.min(4) {
        r.read_section(k, &mut buf).map_err(err)?;
    }
    Ok(format!(
        "read {}x{}x{} {}-bit",
        info.dims[0], info.dims[1], info.sections, info.bit_depth
    ))
}

/// Builds the target `name`, or `None` when there is no such target.
pub fn make(name: &str) -> Option<Target> {
    let t = match name {
        "ply" => {
            let mut s = seeds(&["ply"]);
            s.extend(written_clouds("ply"));
            Target {
                name: "ply",
                seeds: s,
                dict_extra: &[
                    "ply",
                    "format",
                    "ascii",
                    "binary_little_endian",
                    "binary_big_endian",
                    "1.0",
                    "element",
                    "vertex",
                    "face",
                    "property",
                    "list",
                    "uchar",
                    "char",
                    "short",
                    "ushort",
                    "int",
                    "uint",
                    "float",
                    "double",
                    "int8",
                    "uint8",
                    "int16",
                    "uint16",
                    "int32",
                    "uint32",
                    "float32",
                    "float64",
                    "x",
                    "y",
                    "z",
                    "nx",
                    "ny",
                    "nz",
                    "vertex_indices",
                    "comment",
                    "obj_info",
                    "end_header",
                ],
                fixup: None,
                alloc_floor: 16 << 20,
                run: Box::new(|d| {
                    ply::parse_ply(d, Path::new("fuzz.ply"))
                        .map(|c| format!("{} points", c.len()))
                        .map_err(err)
                }),
                _scratch: None,
            }
        }
        "xyz" => {
            let mut s = seeds(&["xyz", "csv", "txt", "asc"]);
            s.extend(written_clouds("xyz"));
            Target {
                name: "xyz",
                seeds: s,
                dict_extra: &[
                    "x", "y", "z", "nx", "ny", "nz", "X", "Y", "Z", "//", "NaN", "inf", "1e308",
                    ", ", ";",
                ],
                fixup: None,
                alloc_floor: 16 << 20,
                run: Box::new(|d| {
                    xyz::parse_xyz(d, Path::new("fuzz.xyz"))
                        .map(|c| format!("{} points", c.len()))
                        .map_err(err)
                }),
                _scratch: None,
            }
        }
        "ds" => {
            let mut s = seeds(&["ds"]);
            s.extend(written_clouds("ds"));
            Target {
                name: "ds",
                seeds: s,
                dict_extra: &["NaN", "inf", "1e308", "\r\n"],
                fixup: None,
                alloc_floor: 16 << 20,
                run: Box::new(|d| {
                    ds::parse_ds(d, Path::new("fuzz.ds"))
                        .map(|c| format!("{} points", c.len()))
                        .map_err(err)
                }),
                _scratch: None,
            }
        }
        "model_json" => Target {
            name: "model_json",
            seeds: seeds(&["json"]),
            dict_extra: &[
                "null", "true", "false", "plane", "cylinder", "cone", "sphere", "torus", "bspline",
                "loops", "none", "1e999", "-1e308", "\"\"",
            ],
            fixup: None,
            alloc_floor: 16 << 20,
            run: Box::new(|d| {
                model_json::parse_model_json(d, Path::new("fuzz.json"))
                    .map(|m| format!("{} faces", m.faces.len()))
                    .map_err(err)
            }),
            _scratch: None,
        },
        "nrrd" => {
            // Attached (.nrrd) and detached (.nhdr + data file) headers. The input is
            // written as `in.nhdr` when it names a data file, else as `in.nrrd`; the
            // detached seed's data file is kept in the scratch folder, so a mutated
            // header reads it.
            let scratch = Scratch::new("nrrd");
            let mut s: Vec<Vec<u8>> = seeds(&["nrrd", "nhdr"]);
            for (dims, bits, n) in [([5, 4], 8u8, 3usize), ([3, 2], 16, 2)] {
                for (f, d) in written_stack(StackFormat::Nrrd, "v.nrrd", dims, bits, n) {
                    s.push(d.clone());
                    let _ = f;
                }
                for (f, d) in written_stack(StackFormat::Nrrd, "v.nhdr", dims, bits, n) {
                    if f.ends_with(".nhdr") {
                        s.push(d);
                    } else {
                        let _ = std::fs::write(scratch.0.join(&f), &d);
                    }
                }
            }
            let dir = scratch.0.clone();
            Target {
                name: "nrrd",
                seeds: s,
                dict_extra: &[
                    "NRRD0004",
                    "NRRD0005",
                    "type",
                    "uchar",
                    "ushort",
                    "uint8",
                    "uint16",
                    "short",
                    "float",
                    "dimension",
                    "sizes",
                    "encoding",
                    "raw",
                    "gzip",
                    "endian",
                    "little",
                    "big",
                    "spacings",
                    "space directions",
                    "units",
                    "space units",
                    "kinds",
                    "domain",
                    "data file",
                    "line skip",
                    "byte skip",
                    "LIST",
                    "none",
                    "\"mm\"",
                    "\"um\"",
                    "\"nm\"",
                    ":=",
                ],
                fixup: None,
                alloc_floor: 16 << 20,
                run: Box::new(move |d| {
                    let name = if d.windows(9).any(|w| w.eq_ignore_ascii_case(b"data file")) {
                        "in.nhdr"
                    } else {
                        "in.nrrd"
                    };
                    let p = dir.join(name);
                    std::fs::write(&p, d).map_err(err)?;
                    open_and_read(&p, d.len())
                }),
                _scratch: Some(scratch),
            }
        }
        "tiff" => {
            let scratch = Scratch::new("tiff");
            let mut s: Vec<Vec<u8>> = seeds(&["tif", "tiff"]);
            for (dims, bits, n) in [([5, 4], 8u8, 3usize), ([3, 2], 16, 2), ([7, 1], 8, 1)] {
                s.extend(
                    written_stack(StackFormat::MultiPageTiff, "v.tif", dims, bits, n)
                        .into_iter()
                        .map(|(_, d)| d),
                );
            }
            let p = scratch.0.join("in.tif");
            Target {
                name: "tiff",
                seeds: s,
                dict_extra: &[
                    "II*\0",
                    "MM\0*",
                    "unit=micron",
                    "spacing=",
                    "ImageJ=",
                    "images=",
                    "slices=",
                ],
                fixup: None,
                alloc_floor: 16 << 20,
                run: Box::new(move |d| {
                    std::fs::write(&p, d).map_err(err)?;
                    open_and_read(&p, d.len())
                }),
                _scratch: Some(scratch),
            }
        }
        "stack_json" => {
            // A one-section PNG folder; the input is its stack.json sidecar.
            let scratch = Scratch::new("sidecar");
            let folder = scratch.0.join("stack");
            let _ = std::fs::create_dir_all(&folder);
            let mut s: Vec<Vec<u8>> = Vec::new();
            for (f, d) in written_stack(StackFormat::PngFolder, "s", [4, 3], 8, 2) {
                if f == mesometry_formats::volume::SIDECAR {
                    s.push(d);
                } else {
                    let _ = std::fs::write(folder.join(&f), &d);
                }
            }
            s.push(br#"{"format":"mesometry-stack","pixel_um":1.5,"slice_um":0.5,"sections":2,"dims":[4,3],"bit_depth":8}"#.to_vec());
            s.push(b"{}".to_vec());
            let side = folder.join(mesometry_formats::volume::SIDECAR);
            Target {
                name: "stack_json",
                seeds: s,
                dict_extra: &[
                    "format",
                    "pixel_um",
                    "slice_um",
                    "sections",
                    "dims",
                    "bit_depth",
                    "mesometry-stack",
                    "null",
                    "1e999",
                ],
                fixup: None,
                alloc_floor: 16 << 20,
                run: Box::new(move |d| {
                    std::fs::write(&side, d).map_err(err)?;
                    open_and_read(&folder, d.len() + 4096)
                }),
                _scratch: Some(scratch),
            }
        }
        "png" => {
            // A folder of one PNG section: the input is the image.
            let scratch = Scratch::new("png");
            let folder = scratch.0.join("stack");
            let _ = std::fs::create_dir_all(&folder);
            let mut s: Vec<Vec<u8>> = seeds(&["png"]);
            for (dims, bits) in [([4, 3], 8u8), ([3, 5], 16)] {
                s.extend(
                    written_stack(StackFormat::PngFolder, "s", dims, bits, 1)
                        .into_iter()
                        .filter(|(f, _)| f.ends_with(".png"))
                        .map(|(_, d)| d),
                );
            }
            let p = folder.join("s_000.png");
            Target {
                name: "png",
                seeds: s,
                dict_extra: &["IHDR", "IDAT", "IEND", "tEXt", "PLTE", "tRNS"],
                fixup: None,
                alloc_floor: 16 << 20,
                run: Box::new(move |d| {
                    std::fs::write(&p, d).map_err(err)?;
                    open_and_read(&folder, d.len())
                }),
                _scratch: Some(scratch),
            }
        }
        "stl" | "obj" | "gltf" => {
            // read_mesh takes a path (the extension picks the format): the input is
            // written to the scratch folder; glTF as `.glb` when it has the binary magic.
            let scratch = Scratch::new(name);
            let exts: &[&str] = match name {
                "stl" => &["stl"],
                "obj" => &["obj"],
                _ => &["gltf", "glb"],
            };
            let mut s = seeds(exts);
            s.extend(written_meshes(exts));
            let dir = scratch.0.clone();
            let (tname, ext): (&'static str, &'static str) = match name {
                "stl" => ("stl", "stl"),
                "obj" => ("obj", "obj"),
                _ => ("gltf", "gltf"),
            };
            Target {
                name: tname,
                seeds: s,
                dict_extra: match name {
                    "stl" => &[
                        "solid", "facet", "normal", "outer", "loop", "vertex", "endloop",
                        "endfacet", "endsolid",
                    ],
                    "obj" => &[
                        "v", "vn", "vt", "f", "g", "o", "s", "usemtl", "mtllib", "/", "//", "-1",
                    ],
                    _ => &[
                        "glTF",
                        "JSON",
                        "BIN",
                        "asset",
                        "version",
                        "scenes",
                        "nodes",
                        "meshes",
                        "accessors",
                        "bufferViews",
                        "buffers",
                        "byteLength",
                        "byteOffset",
                        "byteStride",
                        "count",
                        "componentType",
                        "5126",
                        "5125",
                        "5123",
                        "VEC3",
                        "SCALAR",
                        "MAT4",
                        "matrix",
                        "translation",
                        "rotation",
                        "scale",
                        "children",
                        "primitives",
                        "attributes",
                        "POSITION",
                        "indices",
                        "mode",
                        "uri",
                        "data:application/octet-stream;base64,",
                    ],
                },
                fixup: None,
                alloc_floor: 16 << 20,
                run: Box::new(move |d| {
                    let e = if ext == "gltf" && d.starts_with(b"glTF") {
                        "glb"
                    } else {
                        ext
                    };
                    let p = dir.join(format!("in.{e}"));
                    std::fs::write(&p, d).map_err(err)?;
                    mesometry_formats::mesh::read_mesh(&p, &Default::default())
                        .map(|m| format!("{} triangles", m.mesh.triangles.len()))
                        .map_err(err)
                }),
                _scratch: Some(scratch),
            }
        }
        "e57" => {
            let mut s = seeds(&["e57"]);
            let dir = Scratch::new("e57seed");
            for n in [1usize, 5] {
                let cloud = cloud_from(
                    &(0..n)
                        .map(|i| [i as f64, 2.0 * i as f64, -0.5])
                        .collect::<Vec<_>>(),
                    None,
                );
                let p = dir.0.join(format!("c{n}.e57"));
                if mesometry_formats::e57::write_e57(&p, &cloud).is_ok() {
                    s.extend(std::fs::read(&p).ok());
                }
            }
            Target {
                name: "e57",
                seeds: s,
                dict_extra: &[
                    "ASTM-E57",
                    "e57Root",
                    "data3D",
                    "points",
                    "prototype",
                    "cartesianX",
                    "cartesianY",
                    "cartesianZ",
                    "recordCount",
                    "fileOffset",
                    "Float",
                    "Integer",
                    "ScaledInteger",
                    "CompressedVector",
                    "Structure",
                    "Vector",
                    "precision",
                    "single",
                    "double",
                    "minimum",
                    "maximum",
                    "pose",
                    "codecs",
                    "type",
                ],
                fixup: Some(e57_fix_checksums),
                alloc_floor: 16 << 20,
                run: Box::new(|d| {
                    mesometry_formats::e57::parse_e57(d, Path::new("fuzz.e57"))
                        .map(|c| format!("{} points", c.len()))
                        .map_err(err)
                }),
                _scratch: None,
            }
        }
        "pcd" => {
            let mut s = seeds(&["pcd"]);
            s.push(b"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 6\n".to_vec());
            let mut bin = b"VERSION 0.7\nFIELDS x y z intensity\nSIZE 8 8 8 4\nTYPE F F F U\nCOUNT 1 1 1 1\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA binary\n".to_vec();
            for v in [1.0f64, 2.0, 3.0, 4.0, 5.0, 6.0] {
                bin.extend_from_slice(&v.to_le_bytes());
                if v == 3.0 || v == 6.0 {
                    bin.extend_from_slice(&7u32.to_le_bytes());
                }
            }
            s.push(bin);
            Target {
                name: "pcd",
                seeds: s,
                dict_extra: &[
                    "VERSION",
                    "FIELDS",
                    "SIZE",
                    "TYPE",
                    "COUNT",
                    "WIDTH",
                    "HEIGHT",
                    "VIEWPOINT",
                    "POINTS",
                    "DATA",
                    "ascii",
                    "binary",
                    "binary_compressed",
                    "normal_x",
                    "normal_y",
                    "normal_z",
                    "rgb",
                    "rgba",
                    "intensity",
                    "curvature",
                ],
                fixup: None,
                alloc_floor: 16 << 20,
                run: Box::new(|d| {
                    mesometry_formats::pcd::parse_pcd(d, Path::new("fuzz.pcd"))
                        .map(|c| format!("{} points", c.len()))
                        .map_err(err)
                }),
                _scratch: None,
            }
        }
        #[cfg(feature = "step")]
        "step" => {
            let s: Vec<Vec<u8>> = collect_files(&seed_dirs(), &["step", "stp"], 64 * 1024)
                .into_iter()
                .map(|(_, d)| d)
                .collect();
            Target {
                name: "step",
                seeds: s,
                dict_extra: &[
                    "ISO-10303-21",
                    "HEADER",
                    "ENDSEC",
                    "DATA",
                    "END-ISO-10303-21",
                    "CARTESIAN_POINT",
                    "DIRECTION",
                    "VECTOR",
                    "AXIS2_PLACEMENT_3D",
                    "PLANE",
                    "CYLINDRICAL_SURFACE",
                    "CONICAL_SURFACE",
                    "SPHERICAL_SURFACE",
                    "TOROIDAL_SURFACE",
                    "B_SPLINE_SURFACE_WITH_KNOTS",
                    "B_SPLINE_CURVE_WITH_KNOTS",
                    "LINE",
                    "CIRCLE",
                    "EDGE_CURVE",
                    "ORIENTED_EDGE",
                    "EDGE_LOOP",
                    "FACE_BOUND",
                    "FACE_OUTER_BOUND",
                    "ADVANCED_FACE",
                    "CLOSED_SHELL",
                    "MANIFOLD_SOLID_BREP",
                    "VERTEX_POINT",
                    "SI_UNIT",
                    "LENGTH_UNIT",
                    "CONVERSION_BASED_UNIT",
                    ".MILLI.",
                    ".METRE.",
                    ".T.",
                    ".F.",
                    ".UNSPECIFIED.",
                    "$",
                    "*",
                    "#1",
                    "#0",
                    "#99999999",
                ],
                fixup: None,
                alloc_floor: 64 << 20,
                run: Box::new(|d| {
                    let text = String::from_utf8_lossy(d);
                    // The parser, the entity checks, the conversion to exact surfaces and
                    // the tessellation all run; the tessellation at 1 µm instead of the
                    // import's 0.05 µm, which only sets how many triangles a valid
                    // surface gets (the valid 2 KB sphere: 156k triangles and 1 s at
                    // 0.05 µm), so that the campaign reaches 10⁶ executions.
                    let opts = mesometry_cad::step::StepReadOptions {
                        chordal_tolerance: STEP_FUZZ_TOLERANCE_UM,
                        triangle_budget: STEP_FUZZ_TRIANGLE_BUDGET,
                    };
                    mesometry_cad::step::parse_step_with(&text, Path::new("fuzz.step"), &opts)
                        .map(|(m, _)| format!("{} faces", m.faces.len()))
                        .map_err(err)
                }),
                _scratch: None,
            }
        }
        _ => return None,
    };
    Some(t)
}
