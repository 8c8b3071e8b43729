//! The report writer on a small synthetic case: a box whose top face has a known
//! deviation gradient, a few far points without a face, and a section with a truth column.
//! Every file is read back by an independent route (serde_json, the png decoder, our PLY
//! reader and a minimal PLY parser written here).
use super::errormap::{ColourScale, STOPS, UNASSIGNED};
use super::*;
use mesometry_core::deviation::{summarize, PointAccounting};
use mesometry_core::{Face, Feature, FeatureId, Model, Placement, Plane, Point3, Trim, TriMesh, Vector3};
use std::collections::HashMap;

const A: f64 = 400.0;
const B: f64 = 300.0;
const C: f64 = 100.0;

/// The box [0, A] × [0, B] × [0, C]; faces +x −x +y −y +z −z; features `sides`, `top`,
/// `bottom`, and `logo` (no faces: its statistics are NaN → null).
fn box_model() -> Model {
    let spec = [
        (Point3::new(A, B / 2.0, C / 2.0), Vector3::x(), Vector3::y(), B / 2.0, C / 2.0, 0),
        (Point3::new(0.0, B / 2.0, C / 2.0), -Vector3::x(), Vector3::y(), B / 2.0, C / 2.0, 0),
        (Point3::new(A / 2.0, B, C / 2.0), Vector3::y(), Vector3::z(), C / 2.0, A / 2.0, 0),
        (Point3::new(A / 2.0, 0.0, C / 2.0), -Vector3::y(), Vector3::z(), C / 2.0, A / 2.0, 0),
        (Point3::new(A / 2.0, B / 2.0, C), Vector3::z(), Vector3::x(), A / 2.0, B / 2.0, 1),
        (Point3::new(A / 2.0, B / 2.0, 0.0), -Vector3::z(), Vector3::x(), A / 2.0, B / 2.0, 2),
    ];
    let faces = spec
        .iter()
        .map(|&(o, n, r, hu, hv, f)| {
            let plane = Plane::from_placement(Placement::try_new(o, n, r).unwrap());
            Face::new(plane, false, Trim::Rect { u: [-hu, hu], v: [-hv, hv] }, Some(FeatureId(f)))
        })
        .collect();
    Model {
        name: "box".into(),
        units: Default::default(),
        faces,
        features: vec![
            Feature::new("sides", Some("S")),
            Feature::new("top, upper", Some("T")),
            Feature::new("bottom", None),
            Feature::new("logo <engraved>", None),
        ],
        mesh: TriMesh::default(),
        chordal_tolerance: 0.0,
        analyses: Vec::new(),
    }
}

/// Points on a grid over every face; the top face's deviation grows linearly in x from −3
/// to +3 µm (so both ends of the colour map are reached), the others are 0.5 µm proud;
/// four points far above the part have no face.
fn synthetic() -> (Model, PointCloud, Vec<Option<Correspondence>>) {
    let model = box_model();
    let mut pts = Vec::new();
    let mut corr = Vec::new();
    for (f, face) in model.faces.iter().enumerate() {
        let Trim::Rect { u, v } = face.trim else { unreachable!() };
        let m = 24;
        for i in 0..m {
            for j in 0..m {
                let fu = u[0] + (u[1] - u[0]) * (i as f64 + 0.5) / m as f64;
                let fv = v[0] + (v[1] - v[0]) * (j as f64 + 0.5) / m as f64;
                let s = mesometry_core::Surface::eval(&face.surface, fu, fv);
                let n = s.normal().unwrap();
                let d = if f == 4 { -3.0 + 6.0 * s.point.x / A } else { 0.5 };
                pts.push(s.point + n * d);
                corr.push(Some(Correspondence {
                    face: f as u32,
                    foot_point: s.point,
                    normal: n,
                    signed_distance: d,
                    uv: [fu, fv],
                    on_boundary: false,
                }));
            }
        }
    }
    // Loose material 20 µm above the part (inside the 8 % frame margin, so drawn), and
    // one stray point 5 mm away (clipped: it must not shrink the part in the frame).
    for k in 0..3 {
        pts.push(Point3::new(50.0 + 10.0 * k as f64, 50.0, C + 20.0));
        corr.push(None);
    }
    pts.push(Point3::new(A / 2.0, B / 2.0, C + 5000.0));
    corr.push(None);
    (model, PointCloud::from_points(pts), corr)
}

fn report_for(model: &Model, points: &[Point3], corr: &[Option<Correspondence>]) -> CompareReport {
    let mut t = [[0.0; 4]; 4];
    for (i, row) in t.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    t[0][3] = 12.5;
    CompareReport {
        inputs: ReportInputs { scan: "synthetic box cloud".into(), model: "box".into(), units: "scan um, model um".into() },
        extraction: Some(serde_json::json!({"voxels": 123, "threshold": 97})),
        registration: RegistrationSummary {
            transform: t,
            rms_um: 0.42,
            iterations: 7,
            converged: true,
            points: corr.len(),
            inliers: corr.len() - 4,
            uncertainty: TransformUncertainty { rotation_urad: [1.0, 2.0, 3.0], translation_um: [0.01, 0.02, 0.03] },
            held_dofs: Vec::new(),
            seconds: 0.125,
            alignment: AlignmentSummary { method: "best-fit".into(), features: Vec::new() },
        },
        deviation: summarize(model, corr, None),
        point_accounting: PointAccounting::of_deviations(points, corr, None),
        sections: vec![ReportSection {
            title: "Demo truth <check>".into(),
            source: Some("demo".into()),
            rows: vec![ReportRow {
                name: "thickness".into(),
                nominal: Some(100.0),
                measured: Some(111.02),
                deviation: Some(11.02),
                uncertainty: Some(0.05),
                unit: "um".into(),
                reference: Some(111.0),
            }],
            notes: vec!["injected: thickness +11 µm".into()],
            figures: Vec::new(),
        }],
        analysis_errors: vec![],
        timings: vec![Timing { stage: "register".into(), seconds: 0.125 }],
        verification: serde_json::Value::Null,
        warnings: vec![],
    }
}

/// A deliberately small PLY reader, independent of mesometry_formats and ply-rs: header
/// lines, then fixed-size little-endian records of scalar properties.
fn minimal_ply(bytes: &[u8]) -> (Vec<String>, Vec<Vec<f64>>) {
    let end = b"end_header\n";
    let hpos = bytes.windows(end.len()).position(|w| w == end).expect("end_header") + end.len();
    let header = std::str::from_utf8(&bytes[..hpos]).unwrap();
    let mut lines = header.lines();
    assert_eq!(lines.next(), Some("ply"));
    let (mut n, mut props) = (0usize, Vec::<(String, String)>::new());
    for l in lines {
        let w: Vec<&str> = l.split_whitespace().collect();
        match w.as_slice() {
            ["format", f, "1.0"] => assert_eq!(*f, "binary_little_endian"),
            ["element", "vertex", c] => n = c.parse().unwrap(),
            ["property", t, name] => props.push((t.to_string(), name.to_string())),
            ["comment", ..] | ["end_header"] => {}
            other => panic!("unexpected header line {other:?}"),
        }
    }
    let mut cur = &bytes[hpos..];
    let mut rows = Vec::with_capacity(n);
    for _ in 0..n {
        let mut row = Vec::new();
        for (t, _) in &props {
            let (v, len) = match t.as_str() {
                "double" => (f64::from_le_bytes(cur[..8].try_into().unwrap()), 8),
                "float" => (f64::from(f32::from_le_bytes(cur[..4].try_into().unwrap())), 4),
                "uchar" => (f64::from(cur[0]), 1),
                other => panic!("type {other}"),
            };
            row.push(v);
            cur = &cur[len..];
        }
        rows.push(row);
    }
    assert!(cur.is_empty(), "{} trailing bytes", cur.len());
    (props.into_iter().map(|p| p.1).collect(), rows)
}

fn same(a: f64, b: f64) -> bool {
    a.to_bits() == b.to_bits()
}

#[test]
fn writes_every_file_and_each_reads_back() {
    let (model, cloud, corr) = synthetic();
    let report = report_for(&model, &cloud.points, &corr);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("nested").join("report");
    let t0 = std::time::Instant::now();
    let files = write_report(&out, &report, &cloud, &corr).unwrap();
    println!("report for {} points written in {:.3} s", cloud.len(), t0.elapsed().as_secs_f64());
    for p in files.all() {
        assert!(p.is_file(), "{} missing", p.display());
    }
    // No temporary files left behind.
    let names: Vec<String> =
        std::fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(names.len(), 8, "{names:?}");

    let devs: Vec<f64> = corr.iter().map(|c| c.map_or(f64::NAN, |c| c.signed_distance)).collect();
    let scale = ColourScale::robust(&devs);
    // The top face spans −3 … +3 µm (576 of 3460 points), the rest sit at 0.5 µm: P2 is
    // on the top face's negative half and P98 is 0.5 or the positive tail, so the range is
    // below 3 and both ends of the map are reached.
    assert!(scale.range_um > 0.5 && scale.range_um < 3.0, "range {}", scale.range_um);

    // report.json.
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&files.json).unwrap()).unwrap();
    assert_eq!(j["inputs"]["scan"], "synthetic box cloud");
    assert_eq!(j["registration"]["transform"][0][3], 12.5);
    assert_eq!(j["registration"]["transform"].as_array().unwrap().len(), 4);
    assert_eq!(j["registration"]["uncertainty"]["rotation_urad"][2], 3.0);
    assert_eq!(j["registration"]["converged"], true);
    assert_eq!(j["deviation"]["overall"]["count"], (corr.len() - 4) as u64);
    assert_eq!(j["deviation"]["unassigned"], 4);
    assert_eq!(j["deviation"]["per_feature"].as_array().unwrap().len(), 4);
    assert_eq!(j["deviation"]["per_feature"][3]["stats"]["mean"], serde_json::Value::Null);
    assert_eq!(j["deviation"]["per_face"].as_array().unwrap().len(), 6);
    assert_eq!(j["deviation"]["per_feature"][0]["stats"]["mean"], 0.5);
    assert_eq!(j["sections"][0]["rows"][0]["reference"], 111.0);
    assert_eq!(j["extraction"]["voxels"], 123);
    assert_eq!(j["timings"][0]["stage"], "register");
    assert_eq!(j["error_map"]["range_um"], scale.range_um);
    assert_eq!(j["files"]["errormaps"][1], "errormap-side.png");
    assert!(j["generator"].as_str().unwrap().starts_with("mesometry"));
    let s = report.summary_json();
    assert!(s["deviation"].get("per_face").is_none() && s["deviation"]["overall"]["count"].is_u64());

    // deviations.ply through our reader: identical points and deviation values (bitwise,
    // NaN for no face), the colours of the scale.
    let colours: Vec<[u8; 3]> = devs.iter().map(|&d| scale.colour(Some(d))).collect();
    let back = mesometry_formats::ply::read_ply(&files.ply).unwrap();
    assert_eq!(back.points, cloud.points);
    let d_back = back.scalar("deviation").unwrap();
    assert!(d_back.iter().zip(&devs).all(|(a, b)| same(*a, *b)));
    let normals = back.normals.as_ref().unwrap();
    for (i, c) in corr.iter().enumerate() {
        let want = c.map_or(Vector3::zeros(), |c| c.normal);
        assert_eq!(normals[i], want);
        let rgb = ["red", "green", "blue"].map(|n| back.scalar(n).unwrap()[i] as u8);
        assert_eq!(rgb, colours[i]);
        if c.is_none() {
            assert_eq!(rgb, UNASSIGNED);
        }
    }
    // … and through the minimal parser.
    let (names, rows) = minimal_ply(&std::fs::read(&files.ply).unwrap());
    assert_eq!(names, ["x", "y", "z", "nx", "ny", "nz", "deviation", "red", "green", "blue"]);
    assert_eq!(rows.len(), cloud.len());
    for (i, r) in rows.iter().enumerate() {
        let p = cloud.points[i];
        assert!(same(r[0], p.x) && same(r[1], p.y) && same(r[2], p.z));
        assert!(same(r[6], devs[i]));
        assert_eq!([r[7] as u8, r[8] as u8, r[9] as u8], colours[i]);
    }

    // The PNGs: size, the colour bar's end and centre colours, and both map ends among
    // the splatted points of the plot area (x < 730).
    for p in &files.errormaps {
        let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(p).unwrap()));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0; r.output_buffer_size().unwrap()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!((info.width, info.height), (900, 700));
        assert_eq!(info.color_type, png::ColorType::Rgb);
        let px = |x: usize, y: usize| -> [u8; 3] {
            let i = 3 * (y * 900 + x);
            [buf[i], buf[i + 1], buf[i + 2]]
        };
        let mut found: HashMap<[u8; 3], (usize, usize)> = HashMap::new();
        for y in 0..700 {
            for x in 0..900 {
                let e = found.entry(px(x, y)).or_default();
                if x < 730 {
                    e.0 += 1;
                } else {
                    e.1 += 1;
                }
            }
        }
        let count = |c: [u8; 3]| found.get(&c).copied().unwrap_or_default();
        for c in [STOPS[0], STOPS[5], STOPS[10]] {
            assert!(count(c).1 > 0, "{}: colour bar lacks {c:?}", p.display());
        }
        assert!(count(UNASSIGNED).1 > 0, "unassigned swatch");
        let name = p.file_name().unwrap().to_string_lossy();
        if name != "errormap-side.png" {
            // The side view looks at the −y face edge-on to the top: the top face's
            // extreme columns are at its left and right ends, visible in every view.
            assert!(count(STOPS[0]).0 > 0 && count(STOPS[10]).0 > 0, "{name}: saturated ends missing in the plot");
        }
        // The loose points above the part are nearest the viewer or beside the part.
        assert!(count(UNASSIGNED).0 > 0, "{name}: unassigned points not drawn");
        // The part fills the frame despite the stray point: in every view the box spans
        // most of the 710 × 624 px plot (the 8 % margins leave ≈ 0.84 of the limiting side).
        let ink: usize = found.iter().filter(|(c, _)| **c != [255, 255, 255]).map(|(_, n)| n.0).sum();
        assert!(ink > 710 * 624 / 10, "{name}: only {ink} plot pixels drawn");
    }

    // report.html: the three images inline (byte-identical to the files), no script, no
    // URL anywhere, the sections and features escaped.
    let html = std::fs::read_to_string(&files.html).unwrap();
    assert_eq!(html.matches("src=\"data:image/png;base64,").count(), 3);
    for p in &files.errormaps {
        assert!(html.contains(&base64::encode(&std::fs::read(p).unwrap())));
    }
    let lower = html.to_lowercase();
    for bad in ["http:", "https:", "<script", "<link", "@import", "url(", "src=\"/", "href="] {
        assert!(!lower.contains(bad), "report.html contains {bad:?}");
    }
    assert!(html.contains("<svg") && html.contains("</svg>"));
    assert!(html.contains("Demo truth &lt;check&gt;"));
    assert!(html.contains("logo &lt;engraved&gt;"));
    assert!(html.contains("top, upper"));
    assert!(html.contains("measured − reference"));

    // features.csv / faces.csv.
    let fcsv = std::fs::read_to_string(&files.features_csv).unwrap();
    let lines: Vec<&str> = fcsv.lines().collect();
    assert_eq!(lines[0], "name,label,faces,count,mean,std,min,max,rms,p05,p95");
    assert_eq!(lines.len(), 5);
    assert!(lines[1].starts_with("sides,S,4,2304,0.5,0,0.5,0.5,0.5,0.5,0.5"), "{}", lines[1]);
    assert!(lines[2].starts_with("\"top, upper\",T,1,576,"), "{}", lines[2]);
    assert_eq!(lines[4], "logo <engraved>,,0,0,,,,,,,");
    let face_csv = std::fs::read_to_string(&files.faces_csv).unwrap();
    assert_eq!(face_csv.lines().count(), 7);
    assert!(face_csv.lines().nth(5).unwrap().starts_with("4,\"top, upper\",576,"));
}

#[test]
fn inconsistent_input_is_refused_before_anything_is_written() {
    let (model, cloud, corr) = synthetic();
    let report = report_for(&model, &cloud.points, &corr);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    let e = write_report(&out, &report, &cloud, &corr[1..]).unwrap_err();
    assert!(matches!(e, ReportError::Inconsistent(_)), "{e}");
    assert!(!out.exists());
    let mut bad = cloud.clone();
    bad.points[0].x = f64::NAN;
    assert!(matches!(write_report(&out, &report, &bad, &corr), Err(ReportError::Inconsistent(_))));
    // A plain file where the directory should be.
    let file = dir.path().join("f");
    std::fs::write(&file, b"x").unwrap();
    assert!(matches!(write_report(&file, &report, &cloud, &corr), Err(ReportError::CreateDir { .. })));
}

#[test]
fn empty_cloud_still_gives_a_readable_report() {
    let model = box_model();
    let report = report_for(&model, &[], &[]);
    let dir = tempfile::tempdir().unwrap();
    let files = write_report(dir.path(), &report, &PointCloud::default(), &[]).unwrap();
    let back = mesometry_formats::ply::read_ply(&files.ply).unwrap();
    assert!(back.is_empty() && back.scalar("deviation").is_some());
    let (_, rows) = minimal_ply(&std::fs::read(&files.ply).unwrap());
    assert!(rows.is_empty());
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&files.json).unwrap()).unwrap();
    assert_eq!(j["deviation"]["overall"]["count"], 0);
    assert_eq!(j["error_map"]["range_um"], 1.0);
}


/// An analysis's SVG figure is inlined in report.html only when it is inert (no script,
/// no event handler, nothing fetched); the summary JSON keeps captions, not drawings;
/// failed analyses are listed.
#[test]
fn figures_are_inlined_only_when_inert_and_failures_are_listed() {
    let (model, cloud, corr) = synthetic();
    let mut report = report_for(&model, &cloud.points, &corr);
    let good = r#"<svg xmlns="http://www.w3.org/2000/svg" width="10" height="10"><rect width="10" height="10" fill="red"/></svg>"#;
    let bad = [
        r#"<svg><script>alert(1)</script></svg>"#,
        r#"<svg><rect onload = "alert(1)"/></svg>"#,
        r#"<svg><image href="http://example.com/x.png"/></svg>"#,
        r#"<div>not svg</div>"#,
    ];
    report.sections[0].figures.push(super::Figure { caption: "good one".into(), svg: good.into() });
    for (i, b) in bad.iter().enumerate() {
        report.sections[0].figures.push(super::Figure { caption: format!("bad {i}"), svg: (*b).into() });
    }
    report.analysis_errors.push(super::AnalysisFailure {
        plugin: "gear".into(),
        message: "the model has no feature 'gear profile'".into(),
        not_applicable: true,
        requested: false,
        load_error: false,
        invalid_option: false,
    });
    let dir = tempfile::tempdir().unwrap();
    let files = write_report(dir.path(), &report, &cloud, &corr).unwrap();
    let html = std::fs::read_to_string(&files.html).unwrap();
    assert!(html.contains(good), "the inert figure is inlined");
    assert!(html.contains("good one"));
    for (i, b) in bad.iter().enumerate() {
        assert!(!html.contains(b), "bad figure {i} must not be inlined");
        assert!(html.contains(&format!("figure “bad {i}” left out")), "bad {i} is mentioned");
    }
    assert!(!html.contains("<script"), "no script anywhere");
    assert!(html.contains("Analyses without a result") && html.contains("not applicable"));
    let summary = report.summary_json();
    let figs = summary["sections"][0]["figures"].as_array().unwrap();
    assert_eq!(figs.len(), 5);
    assert!(figs.iter().all(|f| f.get("svg").is_none() && f["caption"].is_string()));
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(&files.json).unwrap()).unwrap();
    assert_eq!(j["sections"][0]["figures"][0]["svg"], good, "report.json keeps the drawing");
    assert_eq!(j["analysis_errors"][0]["plugin"], "gear");
}
