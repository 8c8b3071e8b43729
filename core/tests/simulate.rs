//! The virtual DVI instrument against independent truth: closed-form areas and volumes of
//! simple closed meshes built here, exact pose arithmetic, and statistics of the noise.
use mesometry_core::mesh_query::MeshQuery;
use mesometry_core::simulate::slice::{loop_signed_area, loops_from_segments, slice_mesh};
use mesometry_core::simulate::{
    place_particles, place_voids, random_pose, BadPixelSpec, ShiftSpec, SimulateOptions, SimulationTruth, Simulator,
    StriationSpec, VoidSpec,
};
use mesometry_core::{Model, Point3, TriMesh, Units, Vector3};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

// ---------------------------------------------------------------- test meshes

fn model(mesh: TriMesh, name: &str) -> Model {
    Model { name: name.into(), units: Units::Micrometre, faces: vec![], features: vec![], mesh, chordal_tolerance: 0.0, analyses: Vec::new() }
}

/// Closed outward box [lo, hi].
fn box_mesh(lo: [f64; 3], hi: [f64; 3]) -> TriMesh {
    let vertices = (0..8)
        .map(|i| {
            Point3::new(
                if i & 1 == 0 { lo[0] } else { hi[0] },
                if i & 2 == 0 { lo[1] } else { hi[1] },
                if i & 4 == 0 { lo[2] } else { hi[2] },
            )
        })
        .collect();
    let q = [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]];
    let triangles = q.iter().flat_map(|f| [[f[0], f[1], f[2]], [f[0], f[2], f[3]]]).collect();
    TriMesh { vertices, triangles, face_ids: vec![0; 12] }
}

/// Flips every triangle when the divergence-theorem volume is negative (a test helper's
/// way to get outward orientation without deriving it by hand).
fn orient_outward(mut m: TriMesh) -> TriMesh {
    if m.volume() < 0.0 {
        m.triangles.iter_mut().for_each(|t| t.swap(1, 2));
    }
    assert!(m.check_closed().is_closed_and_oriented());
    m
}

/// UV sphere, all vertices on the sphere of radius `r` about `c`.
fn uv_sphere(c: [f64; 3], r: f64, n_lon: usize, n_lat: usize) -> TriMesh {
    let mut v = vec![Point3::new(c[0], c[1], c[2] + r)];
    for i in 1..n_lat {
        let th = std::f64::consts::PI * i as f64 / n_lat as f64;
        for j in 0..n_lon {
            let ph = std::f64::consts::TAU * j as f64 / n_lon as f64;
            v.push(Point3::new(c[0] + r * th.sin() * ph.cos(), c[1] + r * th.sin() * ph.sin(), c[2] + r * th.cos()));
        }
    }
    v.push(Point3::new(c[0], c[1], c[2] - r));
    let south = (v.len() - 1) as u32;
    let ring = |i: usize, j: usize| (1 + (i - 1) * n_lon + j % n_lon) as u32;
    let mut t = Vec::new();
    for j in 0..n_lon {
        t.push([0, ring(1, j), ring(1, j + 1)]);
        t.push([south, ring(n_lat - 1, j + 1), ring(n_lat - 1, j)]);
    }
    for i in 1..n_lat - 1 {
        for j in 0..n_lon {
            t.push([ring(i, j), ring(i + 1, j), ring(i + 1, j + 1)]);
            t.push([ring(i, j), ring(i + 1, j + 1), ring(i, j + 1)]);
        }
    }
    let n = t.len();
    orient_outward(TriMesh { vertices: v, triangles: t, face_ids: vec![0; n] })
}

/// Largest distance between the sphere and the inscribed mesh: a triangle with all
/// vertices on the sphere lies in a plane at distance √(R² − ρ²) from the centre, ρ its
/// circumradius, so no point of it is deeper than R − √(R² − ρ²).
fn sphere_sagitta(m: &TriMesh, r: f64) -> f64 {
    (0..m.triangles.len())
        .map(|t| {
            let [a, b, c] = m.triangle(t);
            let (la, lb, lc) = ((b - c).norm(), (c - a).norm(), (a - b).norm());
            let area2 = (b - a).cross(&(c - a)).norm(); // twice the area
            let rho = la * lb * lc / (2.0 * area2);
            r - (r * r - rho * rho).max(0.0).sqrt()
        })
        .fold(0.0, f64::max)
}

/// Regular n-gon prism about the z axis, circumradius r, z in [z0, z1].
fn prism(c: [f64; 2], r: f64, n: usize, z0: f64, z1: f64) -> TriMesh {
    let mut v = Vec::new();
    for z in [z0, z1] {
        for j in 0..n {
            let a = std::f64::consts::TAU * j as f64 / n as f64;
            v.push(Point3::new(c[0] + r * a.cos(), c[1] + r * a.sin(), z));
        }
    }
    v.push(Point3::new(c[0], c[1], z0));
    v.push(Point3::new(c[0], c[1], z1));
    let (cb, ct) = ((2 * n) as u32, (2 * n + 1) as u32);
    let mut t = Vec::new();
    for j in 0..n {
        let (a, b) = (j as u32, ((j + 1) % n) as u32);
        let (at, bt) = (a + n as u32, b + n as u32);
        t.push([a, b, bt]);
        t.push([a, bt, at]);
        t.push([cb, b, a]);
        t.push([ct, at, bt]);
    }
    let k = t.len();
    orient_outward(TriMesh { vertices: v, triangles: t, face_ids: vec![0; k] })
}

fn clean_opts() -> SimulateOptions {
    SimulateOptions { noise_sigma: 0.0, blur_sigma_px: 0.0, ..SimulateOptions::default() }
}

/// Mid-plane heights of section k (the instrument's documented z sampling).
fn planes(k: usize, o: &SimulateOptions) -> Vec<f64> {
    let m = o.subsamples_z;
    (0..m).map(|s| (k as f64 + (s as f64 + 0.5) / m as f64) * o.slice_um).collect()
}

/// (Σ (g − bg)/(part − bg), quantisation bound) of a u8 section: each pixel strictly
/// between the two levels carries a rounding error ≤ ½ gray level; pixels at exactly
/// bg or at 255 ≥ part are exact when blur and noise are off.
fn u8_mass(img: &[u8], o: &SimulateOptions) -> (f64, f64) {
    let span = o.part_level - o.background_level;
    let mut s = 0.0;
    let mut partial = 0usize;
    for &g in img {
        let g = g as f64;
        s += (g - o.background_level) / span;
        if g != o.background_level && g != o.part_level {
            partial += 1;
        }
    }
    (s, partial as f64 * 0.5 / span)
}

// ---------------------------------------------------------------- coverage

#[test]
fn box_sections_have_the_exact_cross_section_area() {
    let (lo, hi) = ([3.3, -7.1, 2.05], [33.4, 13.2, 17.75]);
    let m = model(box_mesh(lo, hi), "box");
    let o = clean_opts();
    let sim = Simulator::try_new(&m, &o).unwrap();
    let [nx, ny, nz] = sim.dims();
    let t = sim.truth();
    // The placement puts the box's minimum corner at the margin.
    for (off, l) in t.placement_offset_um.iter().zip(lo) {
        assert!((off - (o.margin_um - l)).abs() < 1e-12);
    }
    let (z_lo, z_hi) = (o.margin_um, o.margin_um + hi[2] - lo[2]);
    let area_px = (hi[0] - lo[0]) * (hi[1] - lo[1]) / (o.pixel_um * o.pixel_um);
    let mut img = vec![0u8; nx * ny];
    let mut total = 0.0;
    for k in 0..nz {
        // A plane cuts the box when z_lo < z ≤ z_hi (the slicer's half-open rule).
        let inside = planes(k, &o).iter().filter(|&&z| z > z_lo && z <= z_hi).count();
        let expected = area_px * inside as f64 / o.subsamples_z as f64;
        let (cov, _) = sim.section_coverage(k).unwrap();
        let s: f64 = cov.iter().sum();
        // f64 accumulation of ~10³ terms of size ≤ 1: rounding ≪ 1e-9 px².
        assert!((s - expected).abs() < 1e-9 * area_px.max(1.0), "section {k}: {s} vs {expected}");
        sim.render_section(k, &mut img);
        let (mass, q) = u8_mass(&img, &o);
        assert!((mass - expected).abs() <= q + 1e-9, "u8 section {k}: {mass} vs {expected} (bound {q})");
        total += s;
    }
    // Volume: Σ area·sz equals the z midpoint rule of a step function, exact here up to
    // the z-quantisation of the two faces (≤ sz/M each).
    let vol = total * o.pixel_um * o.pixel_um * o.slice_um;
    let v_true = (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]);
    let face_q = 2.0 * (hi[0] - lo[0]) * (hi[1] - lo[1]) * o.slice_um / o.subsamples_z as f64;
    assert!((vol - v_true).abs() <= face_q, "{vol} vs {v_true}");
}

#[test]
fn rotated_prism_sections_have_the_polygon_area() {
    // An n-gon prism turned about z: every cutting plane shows the n-gon, area
    // (n/2)·r²·sin(2π/n), whatever the in-plane rotation.
    let (r, n) = (23.0, 37);
    let m = model(prism([5.0, -3.0], r, n, 0.0, 9.0), "prism");
    let o = SimulateOptions {
        model_to_scan: Isometry3::from_parts(Translation3::identity(), UnitQuaternion::from_euler_angles(0.0, 0.0, 0.37)),
        ..clean_opts()
    };
    let sim = Simulator::try_new(&m, &o).unwrap();
    let exact = 0.5 * n as f64 * r * r * (std::f64::consts::TAU / n as f64).sin() / (o.pixel_um * o.pixel_um);
    let nz = sim.dims()[2];
    let (z_lo, z_hi) = (o.margin_um, o.margin_um + 9.0);
    let mut checked = 0;
    for k in 0..nz {
        let p = planes(k, &o);
        if p.iter().all(|&z| z > z_lo && z <= z_hi) {
            let s: f64 = sim.section_coverage(k).unwrap().0.iter().sum();
            assert!((s - exact).abs() < 1e-9 * exact, "section {k}: {s} vs {exact}");
            checked += 1;
        }
    }
    assert!(checked >= 14);
}

#[test]
fn sphere_sections_are_the_slab_averaged_circles_within_the_tessellation() {
    let r = 21.0;
    let mesh = uv_sphere([0.0; 3], r, 96, 48);
    let s = sphere_sagitta(&mesh, r);
    assert!(s < 0.05 && s > 0.0, "sagitta {s}");
    let m = model(mesh, "ball");
    let o = clean_opts();
    let sim = Simulator::try_new(&m, &o).unwrap();
    let c = sim.model_to_scan() * Point3::origin();
    let px2 = o.pixel_um * o.pixel_um;
    let mut img = vec![0u8; sim.dims()[0] * sim.dims()[1]];
    for k in 0..sim.dims()[2] {
        // The mesh solid lies inside the ball of radius r and contains the ball of radius
        // r − s, so each plane's section area is between the two circles' areas.
        let (mut lo, mut hi) = (0.0, 0.0);
        for z in planes(k, &o) {
            let dz = z - c.z;
            lo += std::f64::consts::PI * ((r - s).powi(2) - dz * dz).max(0.0);
            hi += std::f64::consts::PI * (r * r - dz * dz).max(0.0);
        }
        let (lo, hi) = (lo / o.subsamples_z as f64 / px2, hi / o.subsamples_z as f64 / px2);
        let a: f64 = sim.section_coverage(k).unwrap().0.iter().sum();
        assert!(a >= lo - 1e-9 && a <= hi + 1e-9, "section {k}: {a} not in [{lo}, {hi}]");
        sim.render_section(k, &mut img);
        let (mass, q) = u8_mass(&img, &o);
        assert!(mass >= lo - q - 1e-9 && mass <= hi + q + 1e-9, "u8 section {k}");
    }
}

#[test]
fn blur_conserves_the_section_sum_and_striations_stay_on_the_part() {
    let m = model(box_mesh([0.0; 3], [25.0, 18.0, 6.0]), "box");
    for sigma in [0.6, 1.5] {
        // A 20 µm (11 px) margin keeps the kernel (radius ⌈3.5σ⌉ ≤ 6 px) inside the image.
        let o = SimulateOptions { blur_sigma_px: sigma, noise_sigma: 0.0, margin_um: 20.0, ..SimulateOptions::default() };
        let sim = Simulator::try_new(&m, &o).unwrap();
        for k in [0, sim.dims()[2] / 2, sim.dims()[2] - 1] {
            let cov: f64 = sim.section_coverage(k).unwrap().0.iter().sum();
            let g = sim.section_signal(k).unwrap();
            let mass: f64 = g.iter().map(|v| (v - o.background_level) / (o.part_level - o.background_level)).sum();
            // The kernel sums to one and stays inside the image: only rounding differs.
            assert!((mass - cov).abs() <= 1e-9 * cov.max(1.0), "σ {sigma}, section {k}: {mass} vs {cov}");
        }
    }
    // Striations: the embedding is untouched, the part modulated by ±amplitude.
    let st = StriationSpec { amplitude: 20.0, period_px: 6.0, direction_deg: 30.0 };
    let o = SimulateOptions { striations: Some(st), part_level: 200.0, ..clean_opts() };
    let sim = Simulator::try_new(&m, &o).unwrap();
    let g = sim.section_signal(sim.dims()[2] / 2).unwrap();
    let nx = sim.dims()[0];
    assert_eq!(g[0], o.background_level);
    let (i, j) = (nx / 2, sim.dims()[1] / 2);
    let phase = std::f64::consts::TAU * ((i as f64 + 0.5) * 30f64.to_radians().cos() + (j as f64 + 0.5) * 30f64.to_radians().sin()) / 6.0;
    assert!((g[i + nx * j] - (200.0 + 20.0 * phase.sin())).abs() < 1e-9);
}

// ---------------------------------------------------------------- pose

#[test]
fn random_pose_box_mass_centroid_is_the_posed_centroid() {
    let (lo, hi) = ([-20.0, -15.0, -10.0], [22.0, 15.0, 12.0]);
    let m = model(box_mesh(lo, hi), "box");
    let centroid = Point3::new(0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2]));
    for seed in [3u64, 11] {
        let pose = random_pose(&m, seed);
        let o = SimulateOptions { model_to_scan: pose, noise_sigma: 0.0, ..SimulateOptions::default() };
        let sim = Simulator::try_new(&m, &o).unwrap();
        let expected = sim.model_to_scan() * centroid;
        // The truth's 4×4 matrix maps the same way.
        let t = sim.truth().model_to_scan;
        for r in 0..3 {
            let v = t[r][0] * centroid.x + t[r][1] * centroid.y + t[r][2] * centroid.z + t[r][3];
            assert!((v - expected[r]).abs() < 1e-9);
        }
        let [nx, ny, nz] = sim.dims();
        let s = sim.voxel_size();
        let vol = sim.render_all().unwrap();
        let span = o.part_level - o.background_level;
        let (mut mass, mut mom) = (0.0, Vector3::zeros());
        let (mut mass_f, mut mom_f) = (0.0, Vector3::zeros());
        for k in 0..nz {
            let g = sim.section_signal(k).unwrap();
            for j in 0..ny {
                for i in 0..nx {
                    let c = vol.voxel_center(i, j, k).coords;
                    let w = (vol.get(i, j, k) as f64 - o.background_level) / span;
                    mass += w;
                    mom += w * c;
                    let wf = (g[i + nx * j] - o.background_level) / span;
                    mass_f += wf;
                    mom_f += wf * c;
                }
            }
        }
        // Assigning a pixel's area to its centre displaces the first moment of each row by
        // at most 1/8 pixel per edge (f(1−f)/2 for the edge's fill fraction f), i.e. the
        // centroid by ≤ 1/(8·width) voxel, width ≥ 10 voxels here: ≤ 0.0125 voxel; the
        // symmetric blur moves nothing. Rounding to u8 adds independent ±½-level errors
        // on the edge voxels, orders of magnitude smaller. 0.05 voxel is the requirement.
        for (name, mm, mo) in [("f64", mass_f, mom_f), ("u8", mass, mom)] {
            let got = mo / mm;
            let err = (got - expected.coords).component_div(&Vector3::from(s));
            eprintln!("seed {seed} {name}: centroid error {:.4} {:.4} {:.4} voxel", err.x, err.y, err.z);
            for a in 0..3 {
                assert!(
                    (got[a] - expected[a]).abs() < 0.05 * s[a],
                    "seed {seed} {name} axis {a}: {} vs {} (voxel {})",
                    got[a],
                    expected[a],
                    s[a]
                );
            }
        }
        // The rendered volume is the posed box's volume (z midpoint rule; the faces are
        // oblique so the quantisation error is spread: ≤ 1 % here).
        let v = mass_f * s[0] * s[1] * s[2];
        let v_true = (hi[0] - lo[0]) * (hi[1] - lo[1]) * (hi[2] - lo[2]);
        assert!((v - v_true).abs() < 1e-2 * v_true, "{v} vs {v_true}");
    }
}

#[test]
fn literal_pose_puts_a_model_corner_in_the_expected_voxel() {
    // Box corner at the origin, translated to (30.2, 41.1, 50.3) µm without placement.
    let m = model(box_mesh([0.0; 3], [20.0, 20.0, 20.0]), "box");
    let t = Vector3::new(30.2, 41.1, 50.3);
    let o = SimulateOptions { model_to_scan: Isometry3::translation(t.x, t.y, t.z), place_in_stack: false, ..clean_opts() };
    let sim = Simulator::try_new(&m, &o).unwrap();
    let (sx, sz) = (o.pixel_um, o.slice_um);
    assert_eq!(sim.dims()[0], ((t.x + 20.0 + o.margin_um) / sx).ceil() as usize);
    // Voxel (i, j, k) spans [i·sx, (i+1)·sx] …: the corner falls in voxel ⌊t/s⌋.
    let (i, j, k) = ((t.x / sx).floor() as usize, (t.y / sx).floor() as usize, (t.z / sz).floor() as usize);
    let (cov, _) = sim.section_coverage(k).unwrap();
    let nx = sim.dims()[0];
    let fx = ((i + 1) as f64 * sx - t.x) / sx;
    let fy = ((j + 1) as f64 * sx - t.y) / sx;
    let fz = planes(k, &o).iter().filter(|&&z| z > t.z).count() as f64 / o.subsamples_z as f64;
    assert!((cov[i + nx * j] - fx * fy * fz).abs() < 1e-12, "{} vs {}", cov[i + nx * j], fx * fy * fz);
    assert_eq!(cov[(i - 1) + nx * j], 0.0);
    let (cov2, _) = sim.section_coverage(k + 3).unwrap();
    assert!((cov2[(i + 2) + nx * (j + 2)] - 1.0).abs() < 1e-12);
    // A pose that puts the part below the origin is refused without placement.
    let bad = SimulateOptions { model_to_scan: Isometry3::translation(-1.0, 0.0, 0.0), ..o.clone() };
    assert!(Simulator::try_new(&m, &bad).is_err());
    // With placement and the identity pose, the model point p lands at p − lo + margin.
    let o2 = clean_opts();
    let sim2 = Simulator::try_new(&m, &o2).unwrap();
    let p = Point3::new(3.0, 4.0, 5.0);
    let q = sim2.model_to_scan() * p;
    assert!((q - (p + Vector3::repeat(o2.margin_um))).norm() < 1e-12);
}

// ---------------------------------------------------------------- determinism

#[test]
fn sections_are_deterministic_and_order_independent() {
    let m = model(uv_sphere([0.0; 3], 12.0, 32, 16), "ball");
    let o = SimulateOptions { seed: 42, ..SimulateOptions::default() };
    let sim = Simulator::try_new(&m, &o).unwrap();
    let [nx, ny, nz] = sim.dims();
    let all = sim.render_all().unwrap();
    let mut img = vec![0u8; nx * ny];
    for k in (0..nz).rev() {
        sim.render_section(k, &mut img);
        assert_eq!(&img[..], all.section(k), "section {k} differs when rendered alone");
    }
    let again = Simulator::try_new(&m, &o).unwrap().render_all().unwrap();
    assert_eq!(all, again);
    let other = Simulator::try_new(&m, &SimulateOptions { seed: 43, ..o.clone() }).unwrap().render_all().unwrap();
    let differing = all.data.iter().zip(&other.data).filter(|(a, b)| a != b).count();
    assert!(differing > all.data.len() / 2, "only {differing} voxels differ between seeds");
}

// ---------------------------------------------------------------- artefacts

#[test]
fn voids_are_inside_and_particles_outside_the_posed_part() {
    let m = model(box_mesh([0.0; 3], [60.0, 50.0, 40.0]), "box");
    let pose = random_pose(&m, 5);
    let voids = place_voids(&m, &pose, 4, (3.0, 6.0), 9).unwrap();
    let particles = place_particles(&m, &pose, 3, (2.0, 4.0), 9).unwrap();
    assert_eq!(voids.len(), 4);
    assert_eq!(particles.len(), 3);
    assert_eq!(voids, place_voids(&m, &pose, 4, (3.0, 6.0), 9).unwrap());
    // Independent check: the posed box in closed form (inverse pose → box coordinates).
    let inv = pose.inverse();
    let box_sd = |p: &Point3| {
        let l = inv * p;
        let d = Vector3::new((l.x - 30.0).abs() - 30.0, (l.y - 25.0).abs() - 25.0, (l.z - 20.0).abs() - 20.0);
        let out = Vector3::new(d.x.max(0.0), d.y.max(0.0), d.z.max(0.0)).norm();
        out + d.max().min(0.0)
    };
    for (n, v) in voids.iter().enumerate() {
        let sd = box_sd(&Point3::from(v.center_um));
        assert!(sd <= -(v.radius_um + 5.0) + 1e-9, "void {n}: signed distance {sd}");
        for w in &voids[n + 1..] {
            assert!((Point3::from(v.center_um) - Point3::from(w.center_um)).norm() >= v.radius_um + w.radius_um);
        }
    }
    for p in &particles {
        assert!(box_sd(&Point3::from(p.center_um)) >= p.radius_um + 5.0 - 1e-9);
    }
    // Rendered: the voxel at a void's centre is embedding, at a particle's centre bright.
    let o = SimulateOptions { model_to_scan: pose, voids: voids.clone(), particles: particles.clone(), ..clean_opts() };
    let sim = Simulator::try_new(&m, &o).unwrap();
    let t = sim.truth();
    let nx = sim.dims()[0];
    let s = sim.voxel_size();
    let voxel = |c: [f64; 3]| [0, 1, 2].map(|a| (c[a] / s[a]).floor() as usize);
    for v in &t.voids {
        let [i, j, k] = voxel(v.center_um);
        // Part (1) minus void (1): zero up to the rounding of the two accumulations.
        assert!(sim.section_coverage(k).unwrap().0[i + nx * j].abs() < 1e-12);
    }
    for p in &t.particles {
        let [i, j, k] = voxel(p.center_um);
        assert!((sim.section_coverage(k).unwrap().0[i + nx * j] - 1.0).abs() < 1e-12);
    }
    // The scan-frame centres are the posed ones plus the placement offset.
    let off = Vector3::from(t.placement_offset_um);
    assert!((Point3::from(t.voids[0].center_um) - (Point3::from(voids[0].center_um) + off)).norm() < 1e-12);
}

#[test]
fn void_deficit_is_exact_without_particles() {
    // The same check without particles, where the stack geometry is identical.
    let m = model(box_mesh([0.0; 3], [40.0, 40.0, 30.0]), "box");
    let voids = vec![VoidSpec { center_um: [20.0, 19.0, 14.3], radius_um: 6.1 }, VoidSpec { center_um: [9.5, 30.0, 12.0], radius_um: 3.2 }];
    let base = clean_opts();
    let with = SimulateOptions { voids, ..clean_opts() };
    let (s0, s1) = (Simulator::try_new(&m, &base).unwrap(), Simulator::try_new(&m, &with).unwrap());
    assert_eq!(s0.dims(), s1.dims());
    let t = s1.truth();
    let px2 = base.pixel_um * base.pixel_um;
    let mut total = 0.0;
    for k in 0..s1.dims()[2] {
        let d = s0.section_coverage(k).unwrap().0.iter().sum::<f64>() - s1.section_coverage(k).unwrap().0.iter().sum::<f64>();
        let mut e = 0.0;
        for z in planes(k, &with) {
            for v in &t.voids {
                e += std::f64::consts::PI * (v.radius_um.powi(2) - (z - v.center_um[2]).powi(2)).max(0.0);
            }
        }
        let e = e / with.subsamples_z as f64 / px2;
        assert!((d - e).abs() < 1e-9 * 1e3, "section {k}: deficit {d} vs {e}");
        total += d;
    }
    // Σ deficit·voxel ≈ Σ (4/3)πr³ by the z midpoint rule (error ≤ sz²/(24 M²)·∫|A''| ≪ 1 %).
    let v: f64 = t.voids.iter().map(|v| 4.0 / 3.0 * std::f64::consts::PI * v.radius_um.powi(3)).sum();
    let got = total * px2 * base.slice_um;
    assert!((got - v).abs() < 1e-2 * v, "{got} vs {v}");
}

#[test]
fn stuck_pixel_and_section_shift() {
    let m = model(box_mesh([0.0; 3], [30.0, 25.0, 8.0]), "box");
    let base = SimulateOptions { seed: 7, ..SimulateOptions::default() };
    let bad = BadPixelSpec { i: 3, j: 5, level: 255 };
    let shift = ShiftSpec { from_section: 10, dx: 3, dy: -2 };
    let o = SimulateOptions { bad_pixel: Some(bad), shift: Some(shift), ..base.clone() };
    let plain = Simulator::try_new(&m, &base).unwrap().render_all().unwrap();
    let sim = Simulator::try_new(&m, &o).unwrap();
    let art = sim.render_all().unwrap();
    let [nx, ny, nz] = sim.dims();
    assert_eq!(sim.truth().shift, Some(shift));
    let mut fill = Vec::new();
    for k in 0..nz {
        assert_eq!(art.get(bad.i, bad.j, k), 255, "stuck pixel missing in section {k}");
        for j in 0..ny {
            for i in 0..nx {
                if (i, j) == (bad.i, bad.j) {
                    continue;
                }
                let got = art.get(i, j, k);
                if k < shift.from_section {
                    assert_eq!(got, plain.get(i, j, k));
                } else {
                    let (si, sj) = (i as i64 - shift.dx, j as i64 - shift.dy);
                    if si >= 0 && sj >= 0 && (si as usize) < nx && (sj as usize) < ny {
                        assert_eq!(got, plain.get(si as usize, sj as usize, k), "({i},{j},{k})");
                    } else {
                        fill.push(got as f64);
                    }
                }
            }
        }
    }
    // The uncovered border is embedding plus noise: mean 40 within 5 standard errors.
    let mean = fill.iter().sum::<f64>() / fill.len() as f64;
    assert!((mean - 40.0).abs() < 5.0 * 3.0 / (fill.len() as f64).sqrt(), "fill mean {mean}");
    assert!(Simulator::try_new(&m, &SimulateOptions { bad_pixel: Some(BadPixelSpec { i: nx, j: 0, level: 0 }), ..base }).is_err());
}

/// Standard normal distribution function by composite Simpson integration of the
/// density from −10 (independent of the simulator's inverse).
fn phi(x: f64) -> f64 {
    let (a, n) = (-10.0, 20_000);
    let h = (x - a) / n as f64;
    let f = |t: f64| (-0.5 * t * t).exp() / (std::f64::consts::TAU).sqrt();
    let mut s = f(a) + f(x);
    for i in 1..n {
        s += f(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
    }
    s * h / 3.0
}

#[test]
fn noise_statistics_and_saturation() {
    let m = model(box_mesh([0.0; 3], [60.0, 60.0, 12.0]), "box");
    let o = SimulateOptions { margin_um: 30.0, seed: 1, ..SimulateOptions::default() };
    let sim = Simulator::try_new(&m, &o).unwrap();
    let vol = sim.render_all().unwrap();
    let [nx, ny, nz] = sim.dims();
    let edge_px = |um: f64| (um / o.pixel_um) as usize;
    // Background: the first rows of the margin, ≥ 10 px from the part (blur radius 3 px).
    let bg_rows = edge_px(o.margin_um) - 10;
    let mut bg = Vec::new();
    // Interior: ≥ 5 px inside the part's edges, sections ≥ 2 µm inside its faces.
    let (i0, i1) = (edge_px(o.margin_um) + 5, edge_px(o.margin_um + 60.0) - 5);
    let (k0, k1) = (((o.margin_um + 2.0) / o.slice_um) as usize, ((o.margin_um + 10.0) / o.slice_um) as usize);
    let mut interior = 0usize;
    let mut bright = 0usize;
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let g = vol.get(i, j, k);
                if j < bg_rows {
                    bg.push(g as f64);
                }
                if (k0..k1).contains(&k) && (i0..i1).contains(&i) && (i0..i1).contains(&j) {
                    interior += 1;
                    bright += (g >= 250) as usize;
                }
            }
        }
    }
    let n = bg.len() as f64;
    let mean = bg.iter().sum::<f64>() / n;
    let sd = (bg.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    // Rounding to integers adds variance 1/12 (Sheppard's correction); the standard error
    // of a sample standard deviation is σ/√(2n): allow 5 of them.
    let sd_expected = (o.noise_sigma.powi(2) + 1.0 / 12.0).sqrt();
    assert!((sd - sd_expected).abs() < 5.0 * sd_expected / (2.0 * n).sqrt(), "noise sd {sd} vs {sd_expected} ({n} px)");
    assert!((mean - o.background_level).abs() < 5.0 * sd_expected / n.sqrt(), "background mean {mean}");
    // Saturation: part = 255 and clipping; a pixel rounds below 250 when the noise is
    // below −5.5 gray levels: P = Φ(−5.5/σ).
    let p = phi(5.5 / o.noise_sigma);
    let frac = bright as f64 / interior as f64;
    eprintln!("noise sd {sd:.4} (expected {sd_expected:.4}, {n} px); ≥ 250: {frac:.4} (Φ = {p:.4}, {interior} px)");
    assert!(frac >= 0.95, "only {frac} of interior pixels ≥ 250");
    let se = (p * (1.0 - p) / interior as f64).sqrt();
    assert!((frac - p).abs() < 5.0 * se, "fraction ≥ 250: {frac} vs Φ = {p} ({interior} px)");
}

// ---------------------------------------------------------------- truth and errors

#[test]
fn truth_round_trips_through_json() {
    let m = model(box_mesh([0.0; 3], [10.0, 10.0, 10.0]), "box");
    let o = SimulateOptions {
        voids: vec![VoidSpec { center_um: [5.0, 5.0, 5.0], radius_um: 1.0 }],
        striations: Some(StriationSpec { amplitude: 5.0, period_px: 8.0, direction_deg: 0.0 }),
        ..SimulateOptions::default()
    };
    let t = Simulator::try_new(&m, &o).unwrap().truth();
    assert_eq!(t.voids[0].center_um, [15.0, 15.0, 15.0]); // + margin − lo
    let s = serde_json::to_string(&t).unwrap();
    let back: SimulationTruth = serde_json::from_str(&s).unwrap();
    assert_eq!(back, t);
    assert!(s.contains("\"model_to_scan\":[[1.0,0.0,0.0,10.0]"));
}

#[test]
fn bad_inputs_are_errors() {
    let good = box_mesh([0.0; 3], [10.0, 10.0, 10.0]);
    let mut open = good.clone();
    open.triangles.pop();
    open.face_ids.pop();
    assert!(Simulator::try_new(&model(open, "open"), &SimulateOptions::default()).is_err());
    let m = model(good, "box");
    for o in [
        SimulateOptions { pixel_um: 0.0, ..SimulateOptions::default() },
        SimulateOptions { slice_um: f64::NAN, ..SimulateOptions::default() },
        SimulateOptions { noise_sigma: -1.0, ..SimulateOptions::default() },
        SimulateOptions { subsamples_z: 0, ..SimulateOptions::default() },
        SimulateOptions { pixel_um: 1e-6, ..SimulateOptions::default() }, // a unit mix-up
        SimulateOptions { voids: vec![VoidSpec { center_um: [0.0; 3], radius_um: 0.0 }], ..SimulateOptions::default() },
    ] {
        assert!(Simulator::try_new(&m, &o).is_err(), "{o:?}");
    }
    let sim = Simulator::try_new(&m, &SimulateOptions::default()).unwrap();
    let mut short = vec![0u8; 3];
    assert!(sim.try_render_section(0, &mut short).is_err());
    let mut img = vec![0u8; sim.dims()[0] * sim.dims()[1]];
    assert!(sim.try_render_section(sim.dims()[2], &mut img).is_err());
    assert!(place_voids(&m, &Isometry3::identity(), 2, (3.0, 1.0), 0).is_err());
}

// ---------------------------------------------------------------- slicing

#[test]
fn slices_through_vertices_close_and_have_the_exact_area() {
    // Octahedron |x| + |y| + |z| ≤ r cut through its four equatorial vertices (z = 0):
    // the square of diagonal 2r, area 2r²; and at z = h, the square of area 2(r − |h|)².
    let r = 5.0;
    let v = vec![
        Point3::new(r, 0.0, 0.0),
        Point3::new(0.0, r, 0.0),
        Point3::new(-r, 0.0, 0.0),
        Point3::new(0.0, -r, 0.0),
        Point3::new(0.0, 0.0, r),
        Point3::new(0.0, 0.0, -r),
    ];
    let mut t = Vec::new();
    for k in 0..4u32 {
        t.push([k, (k + 1) % 4, 4]);
        t.push([(k + 1) % 4, k, 5]);
    }
    let oct = orient_outward(TriMesh { vertices: v, triangles: t, face_ids: vec![0; 8] });
    for h in [0.0, 1.25, -2.5, r - 1e-9] {
        let loops = loops_from_segments(&slice_mesh(&oct, h)).unwrap();
        assert_eq!(loops.len(), 1, "z = {h}");
        let a = loop_signed_area(&loops[0]);
        let e = 2.0 * (r - h.abs()).powi(2);
        assert!((a - e).abs() < 1e-12 * r * r, "z = {h}: {a} vs {e}");
    }
    // A plane through the apex (z = r, a vertex "above" by the half-open rule) cuts the
    // four upper triangles in zero-length segments that still close; the box's faces
    // cut everything (top) or nothing (bottom), never an open chain.
    let apex = loops_from_segments(&slice_mesh(&oct, r)).unwrap();
    assert_eq!(apex.len(), 1);
    assert_eq!(loop_signed_area(&apex[0]), 0.0);
    let b = box_mesh([0.0; 3], [2.0, 3.0, 4.0]);
    let top = loops_from_segments(&slice_mesh(&b, 4.0)).unwrap();
    assert!((top.iter().map(|l| loop_signed_area(l)).sum::<f64>() - 6.0).abs() < 1e-12);
    let bottom = loops_from_segments(&slice_mesh(&b, 0.0)).unwrap();
    assert!(bottom.is_empty());
    // A ring's section has an outer loop (counter-clockwise) and the bore (clockwise).
    let ring = toothed_ring();
    let loops = loops_from_segments(&slice_mesh(&ring, 75.0)).unwrap();
    assert_eq!(loops.len(), 2);
    let mut areas: Vec<f64> = loops.iter().map(|l| loop_signed_area(l)).collect();
    areas.sort_by(f64::total_cmp);
    assert!(areas[0] < 0.0 && areas[1] > 0.0);
    let n = 62 * 24;
    let bore = 0.5 * n as f64 * 100.0f64.powi(2) * (std::f64::consts::TAU / n as f64).sin();
    assert!((areas[0] + bore).abs() < 1e-9 * bore);
}

// ---------------------------------------------------------------- mesh queries

#[test]
fn mesh_query_matches_closed_forms_for_box_and_sphere() {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let (lo, hi) = ([-3.0, 1.0, 2.0], [7.0, 4.0, 12.0]);
    let q = MeshQuery::new(&box_mesh(lo, hi)).unwrap();
    let c = Vector3::new(2.0, 2.5, 7.0);
    let half = Vector3::new(5.0, 1.5, 5.0);
    for _ in 0..2000 {
        let p = Point3::new(rng.random_range(-8.0..12.0), rng.random_range(-4.0..9.0), rng.random_range(-3.0..17.0));
        let d = (p.coords - c).abs() - half;
        let outside = Vector3::new(d.x.max(0.0), d.y.max(0.0), d.z.max(0.0)).norm();
        let sd = outside + d.max().min(0.0);
        // Distance: closed form, rounding only.
        assert!((q.distance(&p) - sd.abs()).abs() < 1e-12, "{p:?}");
        if sd.abs() > 1e-12 {
            assert_eq!(q.contains(&p), sd < 0.0, "{p:?}");
        }
    }
    // Points exactly on the box's planes (rays along edges and through vertices): the
    // answer must still be 0 or 1 and right for points strictly inside.
    assert!(q.contains(&Point3::new(2.0, 2.5, 7.0)));
    assert!(q.contains(&Point3::new(-2.0, 1.0 + 1e-9, 2.0 + 1e-9)));
    let r = 10.0;
    let mesh = uv_sphere([1.0, 2.0, 3.0], r, 64, 32);
    let s = sphere_sagitta(&mesh, r);
    let q = MeshQuery::new(&mesh).unwrap();
    let centre = Point3::new(1.0, 2.0, 3.0);
    for _ in 0..2000 {
        let p = centre + Vector3::new(rng.random_range(-15.0..15.0), rng.random_range(-15.0..15.0), rng.random_range(-15.0..15.0));
        let rho = (p - centre).norm();
        // The mesh lies in the shell r − s ≤ |x − c| ≤ r.
        let d = q.distance(&p);
        let (dmin, dmax) = if rho >= r { (rho - r, rho - r + s) } else if rho <= r - s { (r - s - rho, r - rho) } else { (0.0, s) };
        assert!(d >= dmin - 1e-9 && d <= dmax + 1e-9, "ρ {rho}: d {d} not in [{dmin}, {dmax}]");
        if rho < r - s {
            assert!(q.contains(&p));
            assert!(q.signed_distance(&p) < 0.0);
        } else if rho > r {
            assert!(!q.contains(&p));
        }
        // The grid search equals a brute-force minimum over every triangle.
        let brute = (0..mesh.triangles.len())
            .map(|t| {
                let [a, b, c] = mesh.triangle(t);
                (mesometry_core::mesh_query::closest_point_on_triangle(&p, &a, &b, &c) - p).norm()
            })
            .fold(f64::INFINITY, f64::min);
        assert_eq!(d, brute);
    }
}

// ---------------------------------------------------------------- speed

/// A 62-tooth gear-like ring: star-shaped toothed rim, a bore, 150 µm thick, ≈ 12 000
/// triangles — the brief's benchmark part (run with `--ignored`).
fn toothed_ring() -> TriMesh {
    let (teeth, per_tooth) = (62usize, 24usize);
    let n = teeth * per_tooth;
    let (r_root, r_tip, r_bore, h) = (308.0, 332.0, 100.0, 150.0);
    let mut v = Vec::new();
    for z in [0.0, h] {
        for m in 0..n {
            let a = std::f64::consts::TAU * m as f64 / n as f64;
            let phase = (m % per_tooth) as f64 / per_tooth as f64;
            let r = if (0.25..0.75).contains(&phase) { r_tip } else { r_root };
            v.push(Point3::new(r * a.cos(), r * a.sin(), z));
        }
        for m in 0..n {
            let a = std::f64::consts::TAU * m as f64 / n as f64;
            v.push(Point3::new(r_bore * a.cos(), r_bore * a.sin(), z));
        }
    }
    let o = |z: usize, m: usize| (z * 2 * n + m % n) as u32;
    let i = |z: usize, m: usize| (z * 2 * n + n + m % n) as u32;
    let mut t = Vec::new();
    for m in 0..n {
        t.push([o(0, m), o(0, m + 1), o(1, m + 1)]);
        t.push([o(0, m), o(1, m + 1), o(1, m)]);
        t.push([i(0, m + 1), i(0, m), i(1, m)]);
        t.push([i(0, m + 1), i(1, m), i(1, m + 1)]);
        t.push([o(1, m), o(1, m + 1), i(1, m + 1)]);
        t.push([o(1, m), i(1, m + 1), i(1, m)]);
        t.push([o(0, m + 1), o(0, m), i(0, m)]);
        t.push([o(0, m + 1), i(0, m), i(0, m + 1)]);
    }
    let k = t.len();
    orient_outward(TriMesh { vertices: v, triangles: t, face_ids: vec![0; k] })
}

#[test]
#[ignore = "benchmark: cargo test --release -p mesometry-core --test simulate -- --ignored --nocapture"]
fn gear_sized_stack_renders_in_seconds() {
    let m = model(toothed_ring(), "ring");
    let pose = random_pose(&m, 1);
    let t0 = std::time::Instant::now();
    let voids = place_voids(&m, &pose, 5, (3.0, 8.0), 1).unwrap();
    let particles = place_particles(&m, &pose, 5, (2.0, 5.0), 1).unwrap();
    println!("placed {} voids and {} particles in {:.2} s", voids.len(), particles.len(), t0.elapsed().as_secs_f64());
    assert_eq!((voids.len(), particles.len()), (5, 5));
    let o = SimulateOptions { model_to_scan: pose, voids, particles, ..SimulateOptions::default() };
    let t0 = std::time::Instant::now();
    let sim = Simulator::try_new(&m, &o).unwrap();
    let vol = sim.render_all().unwrap();
    let dt = t0.elapsed().as_secs_f64();
    println!(
        "{} triangles, {:?} voxels ({:.0} M) rendered in {dt:.2} s on {} threads",
        m.mesh.triangles.len(),
        vol.dims,
        vol.data.len() as f64 / 1e6,
        rayon::current_num_threads()
    );
}
