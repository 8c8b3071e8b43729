//! Product structure and B-rep forms of real STEP files (`tests/data/step-real`, a copy of `../shared/data/step-real`):
//! assembly instances at their placements, shared parts at each use, solids with voids,
//! open shells. The figures compared with are OpenCascade 7.9's (`occ.json`).
use mesometry_cad::step::read_step;
use std::collections::{BTreeMap, HashSet};
use std::path::PathBuf;

fn real(file: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/data/step-real").join(file)
}

/// The CAx-IF AS1 assembly (MicroStation): 18 solid instances of 5 parts, nested three
/// deep, each its own feature named after the product path and its occurrence.
#[test]
fn assembly_instances_are_placed_and_named() {
    let (m, rep) = read_step(&real("trj3_as1-md-214.stp")).unwrap();
    assert_eq!(rep.instances.len(), 18);
    assert_eq!(m.faces.len(), 125);
    let names: Vec<&str> = rep.instances.iter().map(|i| i.name.as_str()).collect();
    assert_eq!(names.iter().collect::<HashSet<_>>().len(), 18, "{names:?}");
    assert!(names.contains(&"AS1/LBA/NBA/BOLT#6") && names.contains(&"AS1/PLATE#1"), "{names:?}");
    // One feature per instance, holding exactly the instance's faces.
    assert_eq!(m.features.len(), 18);
    for i in &rep.instances {
        let id = m.feature_id(&i.name).unwrap();
        let faces: Vec<usize> = (0..m.faces.len()).filter(|&f| m.faces[f].feature == Some(id)).collect();
        assert_eq!(faces, i.faces.clone().collect::<Vec<_>>(), "{}", i.name);
    }
    // The six bolts are one solid placed six times: congruent boxes (a bolt's axis is
    // along a coordinate axis in every placement), six different places.
    let boxes: Vec<([f64; 3], [f64; 3])> = rep
        .instances
        .iter()
        .filter(|i| i.name.contains("/BOLT#"))
        .map(|i| {
            let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
            for t in 0..m.mesh.triangles.len() {
                if i.faces.contains(&(m.mesh.face_ids[t] as usize)) {
                    for p in m.mesh.triangle(t) {
                        for k in 0..3 {
                            lo[k] = lo[k].min(p[k]);
                            hi[k] = hi[k].max(p[k]);
                        }
                    }
                }
            }
            (lo, hi)
        })
        .collect();
    assert_eq!(boxes.len(), 6);
    assert_eq!(rep.instances.iter().filter(|i| i.name.contains("/BOLT#")).map(|i| &i.item).collect::<HashSet<_>>().len(), 1);
    let extent = |b: &([f64; 3], [f64; 3])| {
        let mut e: Vec<f64> = (0..3).map(|k| b.1[k] - b.0[k]).collect();
        e.sort_by(f64::total_cmp);
        e
    };
    for b in &boxes {
        for (x, y) in extent(b).iter().zip(extent(&boxes[0])) {
            // Same tessellation moved rigidly: equal to rounding.
            assert!((x - y).abs() < 1e-6 * y, "{b:?} vs {:?}", boxes[0]);
        }
    }
    let centres: HashSet<[i64; 3]> =
        boxes.iter().map(|b| [0, 1, 2].map(|k| ((b.0[k] + b.1[k]) / 2.0).round() as i64)).collect();
    assert_eq!(centres.len(), 6, "{boxes:?}");
    // The whole assembly: OpenCascade's box (mm → µm) within its 1e-7 mm enlargement.
    let (lo, hi) = m.mesh.bounds().unwrap();
    let occ = ([-100.0, -75.0, -7.0], [100.0, 75.0, 80.0]);
    for k in 0..3 {
        assert!((lo[k] - occ.0[k] * 1e3).abs() < 0.5 && (hi[k] - occ.1[k] * 1e3).abs() < 0.5, "{lo:?} {hi:?}");
    }
    assert!(rep.closed && rep.mesh_closed);
    assert_eq!(rep.products.len(), 9);
}

/// SolidWorks writes the assembly as rep_1 of the relationship (ISO 10303-43 makes it
/// rep_2): the occurrence decides, and the two spheres land where OpenCascade puts them.
#[test]
fn swapped_relationships_follow_the_occurrence() {
    let (m, rep) = read_step(&real("bug24283_spheres.stp")).unwrap();
    assert_eq!(rep.instances.len(), 2);
    let (lo, hi) = m.mesh.bounds().unwrap();
    let occ = ([-1.1184781025917456, -1.0, -2.243965529391944], [1.0, 2.686317213533463, 1.0]);
    // Radius 1 mm spheres at 0.05 µm chordal tolerance: the mesh box is inside the exact
    // one by at most the tolerance.
    for k in 0..3 {
        assert!((lo[k] - occ.0[k] * 1e3).abs() < 0.1 && (hi[k] - occ.1[k] * 1e3).abs() < 0.1, "{lo:?} {hi:?}");
    }
}

/// `BREP_WITH_VOIDS`: the voids' faces face into the voids whatever the writer's flags, so
/// the volume is the outer box's minus the voids' (all planar: exact to rounding).
#[test]
fn voids_are_subtracted() {
    // (file, OpenCascade's volume mm³)
    for (file, v_occ) in [("tr8_bv1_ct.stp", 960000.0), ("tr8_bv1_ec.stp", 7159999.999999999), ("tr8_bv1_ug.stp", 984000.0), ("brep_wv1.stp", 981000.0)] {
        let (m, rep) = read_step(&real(file)).unwrap();
        assert_eq!(rep.instances.len(), 1, "{file}");
        let shells = &rep.instances[0].shells;
        assert_eq!(shells.iter().filter(|s| s.ends_with("(void)")).count(), 2, "{file}: {shells:?}");
        let v = m.mesh.volume() / 1e9;
        assert!((v - v_occ).abs() < 1e-9 * v_occ, "{file}: {v} mm³ vs {v_occ}");
        assert!(rep.closed && rep.mesh_closed, "{file}");
    }
}

/// An `OPEN_SHELL` is a model that bounds no volume: `closed` is false, and the instance
/// says so.
#[test]
fn open_shells_are_open_models() {
    let (m, rep) = read_step(&real("bug25169_box-openshell.stp")).unwrap();
    assert_eq!(m.faces.len(), 6);
    assert!(!rep.closed);
    assert!(!rep.instances[0].closed && rep.instances[0].shells[0].contains("OPEN_SHELL"), "{:?}", rep.instances);
    // What was left out is said.
    let (_, rep) = read_step(&real("trj6_c1-sd-214.stp")).unwrap();
    let skipped: BTreeMap<String, usize> = rep.skipped.clone();
    assert!(skipped.contains_key("GEOMETRIC_CURVE_SET") && skipped.contains_key("TEXT_LITERAL"), "{skipped:?}");
    assert_eq!(rep.instances.len(), 2);
    assert!(!rep.closed);
}
