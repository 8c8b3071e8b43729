//! The check of `compare.py` (a copy of `../shared/data/step-real` is in `cad/tests/data/step-real`), in the test suite: `mesometry info
//! --json` on 30 STEP files written by 20 CAD systems, against OpenCascade 7.9's reading of
//! each (`occ.json`). A file *agrees* when its face count, area (1e-4 relative), bounding
//! box (1e-3 of the diagonal) and — for a closed solid — volume (1e-4 relative) match; it is
//! *refused* when mesometry exits 2 with a message naming the file and an entity (`#id`);
//! anything else is *silently different*, which a measuring tool must never be.
//!
//! The tolerances are compare.py's: OpenCascade's figures are exact B-rep integrals while
//! mesometry's are those of its tessellation at 0.05 µm chordal tolerance (0.1–0.12 µm where
//! the part's extent or a large circle raises it, see `StepImportReport::tolerance_raised_for`),
//! whose relative area and volume error is of the order tolerance / radius ≤ 1e-5 on these
//! parts of radii ≥ 1 mm; the bounding boxes differ by OpenCascade's 1e-7 mm enlargement.
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

/// Files agreeing at the last measurement (2026-12-24, branch `step`): the count may only
/// grow. The issue's target is 28.
const AGREE_AT_LEAST: usize = 21;

enum Outcome {
    Agree,
    Refused(String),
    Different(String),
}

fn judge(file: &Path, occ: &Value) -> Outcome {
    let out = Command::new(env!("CARGO_BIN_EXE_mesometry"))
        .args(["info", "--json", "--quiet"])
        .arg(file)
        .output()
        .expect("run mesometry");
    let stderr = String::from_utf8_lossy(&out.stderr);
    if !out.status.success() {
        let last = stderr.trim().lines().last().unwrap_or("").to_string();
        let name = file.file_name().unwrap().to_string_lossy();
        let names_entity = last.split('#').skip(1).any(|s| s.starts_with(|c: char| c.is_ascii_digit()));
        if out.status.code() == Some(2) && last.contains(&*name) && names_entity {
            return Outcome::Refused(last);
        }
        return Outcome::Different(format!("exit {:?} without a message naming the file and an entity: {last}", out.status.code()));
    }
    let m: Value = serde_json::from_slice(&out.stdout).expect("info --json prints JSON");
    let s = 1000.0; // OpenCascade reports mm, mesometry µm
    let bb: Vec<f64> = occ["bbox"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap() * s).collect();
    let diag = ((bb[3] - bb[0]).powi(2) + (bb[4] - bb[1]).powi(2) + (bb[5] - bb[2]).powi(2)).sqrt();
    let ours = &m["bounds_um"];
    let mut ebb: f64 = 0.0;
    for i in 0..3 {
        ebb = ebb.max((ours[0][i].as_f64().unwrap() - bb[i]).abs()).max((ours[1][i].as_f64().unwrap() - bb[3 + i]).abs());
    }
    let area = occ["area"].as_f64().unwrap() * s * s;
    let ea = (m["area_um2"].as_f64().unwrap_or(0.0) - area).abs() / area;
    let mut issues = Vec::new();
    if m["faces"] != occ["faces"] {
        issues.push(format!("faces {} vs {}", m["faces"], occ["faces"]));
    }
    if ea > 1e-4 {
        issues.push(format!("area rel err {ea:.1e}"));
    }
    if ebb > 1e-3 * diag {
        issues.push(format!("bbox off {:.1e} of diag", ebb / diag));
    }
    let closed = m["closed"] == Value::Bool(true);
    if occ["solids"].as_u64().unwrap_or(0) >= 1 && closed {
        let v = occ["volume"].as_f64().unwrap() * s * s * s;
        let ev = (m["volume_um3"].as_f64().unwrap_or(f64::NAN) - v).abs() / v.abs();
        if !(ev <= 1e-4) {
            issues.push(format!("volume rel err {ev:.1e}"));
        }
    }
    // An open model reports no volume (absent, not a number).
    if !closed && !m["volume_um3"].is_null() {
        issues.push("an open model reports a volume".into());
    }
    if issues.is_empty() {
        Outcome::Agree
    } else {
        Outcome::Different(issues.join("; "))
    }
}

#[test]
fn real_step_files_agree_with_opencascade_or_are_refused() {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("cad/tests/data/step-real");
    let occ: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("occ.json"))
            .unwrap_or_else(|e| panic!("{}: {e} (the real-CAD STEP corpus, a copy of ../shared/data/step-real)", dir.display())),
    )
    .unwrap();
    let files: Vec<(String, Value)> = occ.as_object().unwrap().iter().filter(|(_, r)| r.get("error").is_none()).map(|(k, v)| (k.clone(), v.clone())).collect();
    assert_eq!(files.len(), 30);
    let queue = Mutex::new(files.clone());
    let results = Mutex::new(Vec::new());
    // Two workers: CI's two cores.
    std::thread::scope(|sc| {
        for _ in 0..2 {
            sc.spawn(|| loop {
                let Some((f, r)) = queue.lock().unwrap().pop() else { break };
                let o = judge(&dir.join(&f), &r);
                results.lock().unwrap().push((f, o));
            });
        }
    });
    let mut results = results.into_inner().unwrap();
    results.sort_by(|a, b| a.0.cmp(&b.0));
    let (mut agree, mut refused, mut different) = (0, 0, Vec::new());
    for (f, o) in &results {
        match o {
            Outcome::Agree => {
                agree += 1;
                println!("ok {f}");
            }
            Outcome::Refused(m) => {
                refused += 1;
                println!("REFUSED {f}: {m}");
            }
            Outcome::Different(m) => {
                println!("WRONG {f}: {m}");
                different.push(f.clone());
            }
        }
    }
    println!("real STEP: {agree} agree with OpenCascade, {} silently different, {refused} refused, of {}", different.len(), results.len());
    assert!(different.is_empty(), "silently different: {different:?}");
    assert!(agree >= AGREE_AT_LEAST, "{agree} agree, fewer than the {AGREE_AT_LEAST} reached");
}
