//! `mesometry extract`: the paper's RESView half — a stack of block-face sections to a
//! surface point cloud in µm: preprocessing, seeded threshold segmentation, object
//! isolation, binary-edge or sub-voxel surface, interior voids.
use crate::error::CliError;
use crate::output::{print_json, Context};
use clap::Args;
use mesometry_core::volume::assemble::{AssembleOptions, AssembleReport, Averaging, SectionAssembler};
use mesometry_core::volume::bad_pixels::{repair_section, BadPixel, BadPixelDetector, BadPixelOptions};
use mesometry_core::volume::edge::{binary_edge, EdgeOptions};
use mesometry_core::volume::segment::{segment, threshold_mask, Seed, SegmentOptions};
use mesometry_core::volume::subvoxel::{subvoxel_surface, SubvoxelOptions};
use mesometry_core::volume::voids::find_voids;
use mesometry_core::volume::{Mask, Voxel};
use mesometry_core::{CoreError, PointCloud};
use mesometry_formats::volume::StackReader;
use mesometry_formats::{write_cloud, CloudFormat, CloudWriteOptions, FormatError};
use std::path::PathBuf;
use std::sync::mpsc;
use std::time::Instant;

/// Arguments of `mesometry extract`.
#[derive(Debug, Args)]
#[command(after_help = "Examples (the paper's gear: threshold 150, edge 203, 1.77 µm pixels, 0.55 µm sections):\n  \
    mesometry extract --stack gear-stack --pixel 1.77 --slice 0.55 --threshold 150 --edge 203 --out gear.ply\n  \
    mesometry extract --stack gear-stack --pixel 1.77 --slice 0.55 --threshold 150 --subvoxel --out gear.ply --voids voids.json --json")]
pub struct ExtractArgs {
    /// The section stack: a folder of TIFF/PNG sections, a multi-page TIFF, or NRRD.
    #[arg(long)]
    pub stack: PathBuf,
    /// In-plane pixel size (µm); taken from the stack's header when omitted.
    #[arg(long)]
    pub pixel: Option<f64>,
    /// Section thickness (µm); from the header when omitted, else equal to the pixel size.
    #[arg(long)]
    pub slice: Option<f64>,
    /// Segmentation threshold (gray level, the sections' scale): voxels ≥ it and connected
    /// (6-connectivity) to the seed are the part.
    #[arg(long)]
    pub threshold: u16,
    /// Edge threshold (the paper's 203): the surface voxels are part voxels ≥ EDGE with a
    /// face on a voxel below it. In sub-voxel mode it only chooses those voxels; each point
    /// is placed where the local gray profile between part and background puts the edge.
    #[arg(long)]
    pub edge: Option<u16>,
    /// Sub-voxel mode: place points on this fixed iso-level instead of the local
    /// partial-volume edge.
    #[arg(long, value_name = "LEVEL", requires = "subvoxel")]
    pub iso: Option<f64>,
    /// Seed voxel i,j,k (column, row, raw section number); default: the largest bright component.
    #[arg(long, value_name = "I,J,K")]
    pub seed: Option<String>,
    /// Sub-voxel surface points from the gray levels, with normals (default: the paper's
    /// binary edge at voxel centres).
    #[arg(long)]
    pub subvoxel: bool,
    /// Output point cloud (.ply or .xyz).
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the interior voids (volume, diameter, centroid, depth) as JSON.
    #[arg(long)]
    pub voids: Option<PathBuf>,
    /// Sections averaged into one voxel layer: `cubic` (round(pixel/slice), cubic voxels),
    /// `none`, or a number.
    #[arg(long, default_value = "cubic")]
    pub average: String,
    /// Do not look for and undo section shifts.
    #[arg(long)]
    pub no_shift_correction: bool,
    /// Do not look for and repair stuck pixels.
    #[arg(long)]
    pub no_bad_pixels: bool,
    /// Keep components not connected to the seed (suspended particles).
    #[arg(long)]
    pub keep_particles: bool,
    /// Correct the instrument's scale: multiply the extracted coordinates by SX,SY,SZ
    /// about the scan origin (voxel corner (0, 0, 0)) — the factors `mesometry calibrate`
    /// reports for a ball. Normals transform by the inverse transpose and are
    /// renormalised; voids' positions, boxes and volumes are scaled exactly, their
    /// equivalent diameters, depths and walls by the geometric mean (sx·sy·sz)^⅓.
    /// Each factor within 0.5–2.
    #[arg(long, value_name = "SX,SY,SZ")]
    pub scale: Option<String>,
    /// Print the summary as one JSON object on stdout.
    #[arg(long)]
    pub json: bool,
}

impl ExtractArgs {
    /// The extraction `compare` and `demo` run on a stack: the command-line defaults, the
    /// cloud written to `dir/scan.ply` and the voids to `dir/voids.json`.
    pub fn into_dir(stack: PathBuf, threshold: u16, subvoxel: bool, dir: &std::path::Path) -> Self {
        ExtractArgs {
            stack,
            pixel: None,
            slice: None,
            threshold,
            edge: None,
            iso: None,
            seed: None,
            subvoxel,
            out: dir.join("scan.ply"),
            voids: Some(dir.join("voids.json")),
            average: "cubic".into(),
            no_shift_correction: false,
            no_bad_pixels: false,
            keep_particles: false,
            scale: None,
            json: false,
        }
    }
}

/// Parses a per-axis scale `SX,SY,SZ` (the `--scale` of `extract` and `compare`): three
/// finite factors within 0.5–2 — a correction outside that range is a unit mistake, not
/// a calibration.
pub fn parse_scale(s: &str) -> Result<[f64; 3], CliError> {
    let bad = |why: &str| CliError::Usage(format!("--scale {s}: {why}; expected three factors SX,SY,SZ within 0.5–2"));
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    if parts.len() != 3 {
        return Err(bad(&format!("{} values", parts.len())));
    }
    let mut out = [0.0; 3];
    for (o, t) in out.iter_mut().zip(&parts) {
        let v: f64 = t.parse().map_err(|_| bad(&format!("'{t}' is not a number")))?;
        if !(v.is_finite() && v > 0.0) {
            return Err(bad(&format!("{t} is not a positive finite factor")));
        }
        if !(0.5..=2.0).contains(&v) {
            return Err(bad(&format!("{t} is outside 0.5–2")));
        }
        *o = v;
    }
    Ok(out)
}

/// Multiplies a cloud's coordinates by `s` per axis about the origin. Normals of the
/// surface transform by the inverse transpose of diag(s), n' ∝ (nx/sx, ny/sy, nz/sz), and
/// are renormalised. Scalars are left as they are.
pub fn apply_scale(cloud: &mut PointCloud, s: [f64; 3]) {
    for p in &mut cloud.points {
        p.x *= s[0];
        p.y *= s[1];
        p.z *= s[2];
    }
    if let Some(normals) = &mut cloud.normals {
        for n in normals.iter_mut() {
            let m = mesometry_core::Vector3::new(n.x / s[0], n.y / s[1], n.z / s[2]);
            let len = m.norm();
            if len > 0.0 && len.is_finite() {
                *n = m / len;
            }
        }
    }
}

/// Scales the voids found in a volume by `s` per axis about the origin: centroids and
/// boxes exactly, volumes by sx·sy·sz (so porosity is unchanged); the equivalent
/// diameter, depth and wall — lengths without a direction recorded — by the geometric
/// mean (sx·sy·sz)^⅓, exact for the equivalent diameter and within |sᵢ − 1| of the
/// truth for the others.
pub fn apply_scale_to_voids(v: &mut mesometry_core::volume::voids::VoidReport, s: [f64; 3]) {
    let vol = s[0] * s[1] * s[2];
    let g = vol.cbrt();
    for void in &mut v.voids {
        for a in 0..3 {
            void.centroid_um[a] *= s[a];
            void.bbox_um[0][a] *= s[a];
            void.bbox_um[1][a] *= s[a];
        }
        void.volume_um3 *= vol;
        void.equivalent_diameter_um *= g;
        void.depth_um *= g;
        void.wall_um *= g;
    }
    v.part_volume_um3 *= vol;
}

/// Runs `mesometry extract`.
pub fn run(args: &ExtractArgs, ctx: &Context) -> Result<(), CliError> {
    let start = Instant::now();
    let summary = extract(args, ctx)?;
    if args.json {
        print_json(&summary);
    } else {
        eprintln!(
            "{}: {} points ({} surface), {} part voxels, {} particles removed, {} voids → {} ({:.2} s)",
            args.stack.display(),
            summary["points"],
            if args.subvoxel { "sub-voxel" } else { "binary edge" },
            summary["segmented_voxels"],
            summary["removed_components"].as_array().map_or(0, |a| a.len()),
            summary["voids"].as_array().map_or(0, |a| a.len()),
            args.out.display(),
            start.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

/// Runs the extraction and writes its files; returns the summary `--json` prints.
pub fn extract(args: &ExtractArgs, ctx: &Context) -> Result<serde_json::Value, CliError> {
    let start = Instant::now();
    CloudFormat::from_path(&args.out)?;
    let averaging = match args.average.as_str() {
        "cubic" => Averaging::Cubic,
        "none" | "1" => Averaging::None,
        n => match n.parse::<usize>() {
            Ok(n) if n >= 1 => Averaging::Fixed(n),
            _ => return Err(CliError::Usage(format!("--average {n}: expected cubic, none or a positive number"))),
        },
    };
    let seed = args.seed.as_deref().map(parse_seed).transpose()?;
    let scale = args.scale.as_deref().map(parse_scale).transpose()?;
    let mut reader = StackReader::open(&args.stack)?;
    let info = reader.info().clone();
    let pixel = args.pixel.or(info.pixel_um).ok_or_else(|| {
        CliError::Usage(format!("{}: the stack has no pixel size; give --pixel UM", args.stack.display()))
    })?;
    let slice = args.slice.or(info.slice_um).unwrap_or(pixel);
    for (name, v) in [("--pixel", pixel), ("--slice", slice)] {
        if !(v.is_finite() && v > 0.0) {
            return Err(CliError::Usage(format!("{name} {v}: must be a positive number of µm")));
        }
    }
    let opts = AssembleOptions {
        pixel_um: pixel,
        slice_um: slice,
        averaging,
        correct_shifts: !args.no_shift_correction,
        ..Default::default()
    };
    let summary = if info.bit_depth <= 8 {
        pipeline::<u8>(args, ctx, &mut reader, &opts, seed, scale)?
    } else {
        pipeline::<u16>(args, ctx, &mut reader, &opts, seed, scale)?
    };
    let mut summary = summary;
    summary["seconds"] = start.elapsed().as_secs_f64().into();
    summary["stack"] = args.stack.display().to_string().into();
    Ok(summary)
}

fn parse_seed(s: &str) -> Result<[usize; 3], CliError> {
    let v: Vec<Option<usize>> = s.split(',').map(|t| t.trim().parse().ok()).collect();
    match v.as_slice() {
        [Some(i), Some(j), Some(k)] => Ok([*i, *j, *k]),
        _ => Err(CliError::Usage(format!("--seed {s}: expected three voxel indices I,J,K"))),
    }
}

fn pipeline<T: Voxel>(
    args: &ExtractArgs,
    ctx: &Context,
    reader: &mut StackReader,
    opts: &AssembleOptions,
    seed: Option<[usize; 3]>,
    scale: Option<[f64; 3]>,
) -> Result<serde_json::Value, CliError> {
    let info = reader.info().clone();
    let [nx, ny] = info.dims;
    let mut times = StepTimes::default();
    let new_assembler = || {
        SectionAssembler::<T>::try_new(nx, ny, info.sections, opts)
            .map_err(|e| CliError::Usage(format!("{}: {e}", args.stack.display())))
    };
    let mut asm = new_assembler()?;
    // One pass over the stack: stuck pixels are screened on the raw sections (before shift
    // correction would move them and averaging would blend them) while the same sections
    // are assembled. Repair can only start once every section has been screened, so the
    // assembly is speculative: it stands when no stuck pixel is found (the usual case),
    // and is redone from repaired sections in a second pass when one is — identical to
    // screening first and assembling second, at the cost of one read in the usual case.
    let mut det = (!args.no_bad_pixels).then(|| BadPixelDetector::new(nx, ny, T::FULL_SCALE, &BadPixelOptions::default()));
    let bar = ctx.progress(info.sections as u64, "reading sections");
    stream_sections(reader, &mut times, |buf, times| {
        if let Some(d) = &mut det {
            let t = Instant::now();
            d.push(buf);
            times.screen += t.elapsed().as_secs_f64();
        }
        let t = Instant::now();
        asm.push(buf)?;
        times.assemble += t.elapsed().as_secs_f64();
        bar.inc(1);
        Ok(())
    })?;
    bar.finish_and_clear();
    let t = Instant::now();
    let bad: Vec<BadPixel> = det.map(|d| d.finish()).unwrap_or_default();
    times.screen += t.elapsed().as_secs_f64();
    if !bad.is_empty() {
        drop(asm);
        asm = new_assembler()?;
        let bar = ctx.progress(info.sections as u64, "repairing stuck pixels");
        stream_sections(reader, &mut times, |buf, times| {
            let t = Instant::now();
            repair_section(buf, nx, ny, &bad);
            asm.push(buf)?;
            times.assemble += t.elapsed().as_secs_f64();
            bar.inc(1);
            Ok(())
        })?;
        bar.finish_and_clear();
    }
    let t = Instant::now();
    let (volume, report): (_, AssembleReport) =
        asm.finish().map_err(|e| CliError::Usage(format!("{}: {e}", args.stack.display())))?;
    times.assemble += t.elapsed().as_secs_f64();
    let full_scale = T::FULL_SCALE;
    for (name, v) in [("--threshold", Some(args.threshold)), ("--edge", args.edge)] {
        if let Some(v) = v {
            if v == 0 || v > full_scale {
                return Err(CliError::Usage(format!(
                    "{name} {v}: must be within 1..={full_scale} for {}-bit sections",
                    info.bit_depth
                )));
            }
        }
    }
    let spinner = ctx.spinner("segmenting");
    let t = Instant::now();
    let seed = match seed {
        // The seed's k counts raw sections; the volume's layers average several.
        Some([i, j, k]) => Seed::Voxel([i, j, k / report.sections_per_voxel.max(1)]),
        None => Seed::Auto,
    };
    let seg = segment(&volume, &SegmentOptions { threshold: args.threshold, seed, isolate: !args.keep_particles })
        .map_err(|e| CliError::Usage(format!("{}: {e}", args.stack.display())))?;
    times.segment = t.elapsed().as_secs_f64();
    spinner.set_message("extracting the surface");
    let t = Instant::now();
    // The surface is that of the part above the edge threshold (the paper's edge rule);
    // in sub-voxel mode each point is then placed from the local gray levels, so the
    // edge threshold chooses voxels, not positions.
    let surface_mask = match args.edge {
        Some(e) if e > args.threshold => and_mask(&seg.mask, &threshold_mask(&volume, e)),
        _ => seg.mask.clone(),
    };
    let mut cloud: PointCloud = if args.subvoxel {
        let sv = SubvoxelOptions { edge_level: args.iso, ..Default::default() };
        subvoxel_surface(&volume, &surface_mask, &sv).0
    } else {
        binary_edge(&surface_mask, &EdgeOptions::default())
    };
    times.surface = t.elapsed().as_secs_f64();
    spinner.set_message("finding interior voids");
    let t = Instant::now();
    let mut voids = find_voids(&seg.mask);
    if let Some(s) = scale {
        apply_scale(&mut cloud, s);
        apply_scale_to_voids(&mut voids, s);
    }
    times.voids = t.elapsed().as_secs_f64();
    spinner.finish_and_clear();
    if cloud.is_empty() {
        return Err(CliError::Usage(format!(
            "{}: no surface points at threshold {} — is the threshold within the part's gray range?",
            args.stack.display(),
            args.threshold
        )));
    }
    let t = Instant::now();
    write_cloud(&args.out, &cloud, &CloudWriteOptions::default())?;
    let voids_json = serde_json::to_value(&voids).map_err(|e| CliError::Internal(e.to_string()))?;
    if let Some(p) = &args.voids {
        let text = serde_json::to_string_pretty(&voids_json).map_err(|e| CliError::Internal(e.to_string()))?;
        mesometry_formats::atomic::write_atomically(p, |w| {
            std::io::Write::write_all(w, text.as_bytes()).map_err(|e| mesometry_formats::FormatError::io(p, e))
        })?;
    }
    times.write = t.elapsed().as_secs_f64();
    Ok(serde_json::json!({
        "points": cloud.len(),
        "voxel_size": volume.voxel_size,
        "dims": volume.dims,
        "segmented_voxels": seg.segmented_voxels,
        "seed": seg.seed,
        "threshold": seg.threshold,
        "removed_components": seg.removed,
        "voids": voids_json["voids"],
        "porosity": voids_json["porosity"],
        "part_volume_um3": voids_json["part_volume_um3"],
        "preprocess": {
            "sections_in": report.sections_in,
            "sections_per_voxel": report.sections_per_voxel,
            "sections_dropped": report.sections_dropped,
            "shifts": report.shifts,
            "bad_pixels": bad,
        },
        "surface": if args.subvoxel { "subvoxel" } else { "binary_edge" },
        "scale": scale.unwrap_or([1.0; 3]),
        "timings_s": times,
        "out": args.out.display().to_string(),
    }))
}

/// Streams every section of the stack, in order, through `f`, decoding on a second
/// thread one section ahead: reading overlaps the processing of the previous section.
/// Adds the decoding time to `times.read` and the time `f` had to wait for a section to
/// `times.read_wait`. An error of `f` names the section's file.
fn stream_sections<F>(reader: &mut StackReader, times: &mut StepTimes, mut f: F) -> Result<(), CliError>
where
    F: FnMut(&mut [u16], &mut StepTimes) -> Result<(), CoreError>,
{
    let n = reader.info().sections;
    let len = reader.info().section_len();
    // Two buffers circulate: one being decoded, one being processed.
    let (full_tx, full_rx) = mpsc::sync_channel::<(usize, Result<Vec<u16>, FormatError>)>(1);
    let (empty_tx, empty_rx) = mpsc::channel::<Vec<u16>>();
    for _ in 0..2 {
        empty_tx.send(vec![0u16; len]).map_err(|e| CliError::Internal(e.to_string()))?;
    }
    let (read_s, outcome) = std::thread::scope(|s| {
        let rd = &mut *reader;
        let tm = &mut *times;
        let decoder = s.spawn(move || {
            let mut busy = 0.0;
            for k in 0..n {
                let Ok(mut buf) = empty_rx.recv() else { break };
                let t = Instant::now();
                let r = rd.read_section(k, &mut buf).map(|()| buf);
                busy += t.elapsed().as_secs_f64();
                let stop = r.is_err();
                if full_tx.send((k, r)).is_err() || stop {
                    break;
                }
            }
            busy
        });
        // The channel ends are moved in, so they close when this closure returns — early
        // on an error too — and the decoder thread then stops instead of waiting.
        let outcome = (move || -> Result<(), (Option<usize>, CliError)> {
            for _ in 0..n {
                let t = Instant::now();
                let (k, r) = full_rx.recv().map_err(|e| (None, CliError::Internal(format!("section reader stopped: {e}"))))?;
                tm.read_wait += t.elapsed().as_secs_f64();
                let mut buf = r.map_err(|e| (None, e.into()))?;
                f(&mut buf, tm).map_err(|e| (Some(k), CliError::Internal(e.to_string())))?;
                // The decoder may have finished and dropped its end: nothing more to read then.
                let _ = empty_tx.send(buf);
            }
            Ok(())
        })();
        (decoder.join().unwrap_or(0.0), outcome)
    });
    times.read += read_s;
    outcome.map_err(|(k, e)| match (k, e) {
        (Some(k), CliError::Internal(msg)) => CliError::Usage(format!("{}: {msg}", reader.section_path(k).display())),
        (_, e) => e,
    })
}

/// Wall time of each step (s), reported as `timings_s`: `read` (section decoding, on its
/// own thread, overlapping the rest), `read_wait` (time the pipeline waited for it),
/// `screen` (stuck-pixel statistics), `assemble` (repair, shift correction, averaging),
/// `segment`, `surface` (edge-threshold mask and surface points), `voids`, `write`.
#[derive(Debug, Default, serde::Serialize)]
struct StepTimes {
    read: f64,
    read_wait: f64,
    screen: f64,
    assemble: f64,
    segment: f64,
    surface: f64,
    voids: f64,
    write: f64,
}

/// Voxel-wise AND of two masks on the same grid.
fn and_mask(a: &Mask, b: &Mask) -> Mask {
    let mut m = a.clone();
    for (w, o) in m.bits.iter_mut().zip(&b.bits) {
        *w &= *o;
    }
    m
}

#[cfg(test)]
mod scale_tests {
    use super::*;
    use mesometry_core::{Point3, Vector3};

    #[test]
    fn scale_parses_three_factors_or_says_why_not() {
        assert_eq!(parse_scale("0.997, 1.0002,1").unwrap(), [0.997, 1.0002, 1.0]);
        for bad in ["", "1,1", "1,1,1,1", "a,1,1", "0,1,1", "-1,1,1", "inf,1,1", "NaN,1,1", "2.5,1,1", "0.4,1,1"] {
            let e = parse_scale(bad).unwrap_err().to_string();
            assert!(e.starts_with("--scale"), "{bad}: {e}");
        }
    }

    #[test]
    fn scaled_normals_stay_perpendicular_to_the_scaled_surface() {
        // The plane x + 2y + 3z = 6 through three points; after scaling, the normal must be
        // perpendicular to the scaled in-plane vectors (inverse-transpose rule).
        let n = Vector3::new(1.0, 2.0, 3.0).normalize();
        let pts = vec![Point3::new(6.0, 0.0, 0.0), Point3::new(0.0, 3.0, 0.0), Point3::new(0.0, 0.0, 2.0)];
        let mut c = PointCloud::try_new(pts, Some(vec![n; 3]), Vec::new()).unwrap();
        let s = [1.5, 0.8, 1.2];
        apply_scale(&mut c, s);
        assert_eq!(c.points[0], Point3::new(9.0, 0.0, 0.0));
        assert_eq!(c.points[2], Point3::new(0.0, 0.0, 2.4));
        let m = c.normals.as_ref().unwrap()[1];
        assert!((m.norm() - 1.0).abs() < 1e-15);
        for (a, b) in [(0, 1), (1, 2), (0, 2)] {
            let t = c.points[b] - c.points[a];
            assert!(m.dot(&t).abs() < 1e-12, "{a}-{b}: {}", m.dot(&t));
        }
        assert!(m.dot(&n) > 0.0, "orientation kept");
    }

    #[test]
    fn void_volumes_scale_by_the_determinant() {
        use mesometry_core::volume::voids::{Void, VoidReport};
        let v = Void {
            voxels: 8,
            volume_um3: 8.0,
            equivalent_diameter_um: (48.0 / std::f64::consts::PI).cbrt(),
            centroid_um: [10.0, 20.0, 30.0],
            bbox_um: [[9.0, 19.0, 29.0], [11.0, 21.0, 31.0]],
            depth_um: 5.0,
            wall_um: 4.0,
        };
        let mut r = VoidReport { voids: vec![v], part_volume_um3: 800.0, porosity: 0.01 };
        let s = [1.1, 0.9, 1.0];
        apply_scale_to_voids(&mut r, s);
        let w = &r.voids[0];
        assert!((w.volume_um3 - 8.0 * 0.99).abs() < 1e-12);
        // The equivalent diameter stays that of the sphere of the new volume.
        assert!((w.equivalent_diameter_um - (6.0 * w.volume_um3 / std::f64::consts::PI).cbrt()).abs() < 1e-12);
        assert!((w.centroid_um[0] - 11.0).abs() < 1e-12 && (w.centroid_um[1] - 18.0).abs() < 1e-12);
        assert!((w.bbox_um[1][0] - 12.1).abs() < 1e-12);
        assert!((r.porosity - 0.01).abs() < 1e-15 && (r.part_volume_um3 - 792.0).abs() < 1e-9);
    }
}
