//! Surface extraction from gray-level volumes against analytic truth.
//!
//! Test volumes are rendered here the way the paper's reflection mode images a part: the
//! exact partial-volume coverage of each voxel by an analytic solid (16 × 16 lines per
//! voxel in-plane, each intersected *exactly* with the solid over the section's thickness),
//! gray = background + (part − background)·coverage, a Gaussian optical blur in-plane,
//! Gaussian camera noise, clipping to 0 … 255 and rounding to 8 bits. Distances to the true
//! surface are exact signed-distance functions.
use mesometry_core::volume::edge::{binary_edge, EdgeOptions};
use mesometry_core::volume::subvoxel::{subvoxel_surface, SubvoxelMethod, SubvoxelOptions, SubvoxelReport};
use mesometry_core::volume::{Mask, Volume, Voxel};
use mesometry_core::{Point3, PointCloud, Vector3};
use nalgebra::{Matrix3, Matrix4, Rotation3, Vector4};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use std::sync::OnceLock;

const PART: f64 = 255.0;
const BACKGROUND: f64 = 40.0;
/// The half-way gray level, as a segmentation threshold.
const HALF: f64 = 0.5 * (PART + BACKGROUND);
const PIXEL: f64 = 1.77;

/// A convex solid with an exact signed distance.
trait Solid: Sync {
    /// The z-interval of the line {(x, y, z)} inside the solid.
    fn chord(&self, x: f64, y: f64) -> Option<(f64, f64)>;
    /// Signed distance to the surface (µm, negative inside).
    fn sdf(&self, p: &Point3) -> f64;
    /// Whether the true surface near `p` is a smooth face (away from edges and rims by
    /// `margin` µm), where an image of blurred, partial-volume voxels can follow it.
    fn on_smooth_face(&self, _p: &Point3, _margin: f64) -> bool {
        true
    }
    /// Outward unit normal of the surface nearest to `p` (gradient of the distance).
    fn normal(&self, p: &Point3) -> Vector3 {
        let h = 1e-4;
        let mut g = Vector3::zeros();
        for a in 0..3 {
            let mut e = Vector3::zeros();
            e[a] = h;
            g[a] = (self.sdf(&(p + e)) - self.sdf(&(p - e))) / (2.0 * h);
        }
        g.normalize()
    }
}

struct Ball {
    c: Point3,
    r: f64,
}

impl Solid for Ball {
    fn chord(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let d2 = self.r * self.r - (x - self.c.x).powi(2) - (y - self.c.y).powi(2);
        (d2 > 0.0).then(|| (self.c.z - d2.sqrt(), self.c.z + d2.sqrt()))
    }
    fn sdf(&self, p: &Point3) -> f64 {
        (p - self.c).norm() - self.r
    }
}

/// Intersects the line q0 + t·d with the slab |q| ≤ h into [lo, hi].
fn slab(q0: f64, d: f64, h: f64, lo: &mut f64, hi: &mut f64) {
    if d.abs() < 1e-15 {
        if q0.abs() > h {
            *lo = f64::INFINITY;
        }
        return;
    }
    let (a, b) = ((-h - q0) / d, (h - q0) / d);
    *lo = lo.max(a.min(b));
    *hi = hi.min(a.max(b));
}

/// A box with half extents `h` along the columns of `rot`.
struct RotatedBox {
    c: Point3,
    rot: Matrix3<f64>,
    h: Vector3,
}

impl Solid for RotatedBox {
    fn chord(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let q0 = self.rot.transpose() * (Point3::new(x, y, 0.0) - self.c);
        let d = self.rot.transpose() * Vector3::z();
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for a in 0..3 {
            slab(q0[a], d[a], self.h[a], &mut lo, &mut hi);
        }
        (lo < hi).then_some((lo, hi))
    }
    fn sdf(&self, p: &Point3) -> f64 {
        let q = self.rot.transpose() * (p - self.c);
        let d = q.abs() - self.h;
        d.map(|v| v.max(0.0)).norm() + d.max().min(0.0)
    }
    fn on_smooth_face(&self, p: &Point3, margin: f64) -> bool {
        let q = self.rot.transpose() * (p - self.c);
        (0..3).filter(|&a| q[a].abs() > self.h[a] - margin).count() <= 1
    }
}

/// A finite solid cylinder: axis `a` through `c`, radius `r`, half length `l`.
struct Cylinder {
    c: Point3,
    a: Vector3,
    r: f64,
    l: f64,
}

impl Solid for Cylinder {
    fn chord(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        let w0 = Point3::new(x, y, 0.0) - self.c;
        let ez = Vector3::z();
        let (s0, ds) = (w0.dot(&self.a), ez.dot(&self.a));
        let r0 = w0 - s0 * self.a;
        let v = ez - ds * self.a;
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        slab(s0, ds, self.l, &mut lo, &mut hi);
        // |r0 + t v|² ≤ r²
        let (qa, qb, qc) = (v.dot(&v), 2.0 * r0.dot(&v), r0.dot(&r0) - self.r * self.r);
        if qa < 1e-15 {
            if qc > 0.0 {
                return None;
            }
        } else {
            let disc = qb * qb - 4.0 * qa * qc;
            if disc <= 0.0 {
                return None;
            }
            let sq = disc.sqrt();
            lo = lo.max((-qb - sq) / (2.0 * qa));
            hi = hi.min((-qb + sq) / (2.0 * qa));
        }
        (lo < hi).then_some((lo, hi))
    }
    fn sdf(&self, p: &Point3) -> f64 {
        let w = p - self.c;
        let s = w.dot(&self.a);
        let dr = (w - s * self.a).norm() - self.r;
        let da = s.abs() - self.l;
        (dr.max(0.0).powi(2) + da.max(0.0).powi(2)).sqrt() + dr.max(da).min(0.0)
    }
    fn on_smooth_face(&self, p: &Point3, margin: f64) -> bool {
        let w = p - self.c;
        let s = w.dot(&self.a);
        let rad = (w - s * self.a).norm();
        !(s.abs() > self.l - margin && rad > self.r - margin)
    }
}

/// Exact partial-volume coverage of every voxel (f32, index i + nx·(j + ny·k)).
fn coverage(solid: &dyn Solid, dims: [usize; 3], s: [f64; 3]) -> Vec<f32> {
    const SS: usize = 16;
    let half_diag = 0.5 * (s[0] * s[0] + s[1] * s[1] + s[2] * s[2]).sqrt();
    let mut out = vec![0f32; dims[0] * dims[1] * dims[2]];
    out.par_chunks_mut(dims[0] * dims[1]).enumerate().for_each(|(k, sec)| {
        let (z0, z1) = (k as f64 * s[2], (k + 1) as f64 * s[2]);
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let c = Point3::new((i as f64 + 0.5) * s[0], (j as f64 + 0.5) * s[1], (k as f64 + 0.5) * s[2]);
                let d = solid.sdf(&c);
                let v = if d > half_diag {
                    0.0
                } else if d < -half_diag {
                    1.0
                } else {
                    let mut acc = 0.0;
                    for b in 0..SS {
                        let y = (j as f64 + (b as f64 + 0.5) / SS as f64) * s[1];
                        for a in 0..SS {
                            let x = (i as f64 + (a as f64 + 0.5) / SS as f64) * s[0];
                            if let Some((lo, hi)) = solid.chord(x, y) {
                                acc += (hi.min(z1) - lo.max(z0)).max(0.0);
                            }
                        }
                    }
                    acc / (SS * SS) as f64 / s[2]
                };
                sec[i + dims[0] * j] = v as f32;
            }
        }
    });
    out
}

/// Gray levels from coverage: the two levels, an in-plane Gaussian blur of `blur_px`
/// pixels, Gaussian noise of `noise` gray levels, clipped and rounded to 8 bits.
fn image(cov: &[f32], dims: [usize; 3], s: [f64; 3], blur_px: f64, noise: f64, seed: u64) -> Volume<u8> {
    let (nx, ny) = (dims[0], dims[1]);
    let r = (4.0 * blur_px).ceil() as isize;
    let w: Vec<f64> = (-r..=r).map(|d| (-((d * d) as f64) / (2.0 * blur_px * blur_px)).exp()).collect();
    let ws: f64 = w.iter().sum();
    let w: Vec<f64> = w.iter().map(|x| x / ws).collect();
    let mut data = vec![0u8; cov.len()];
    data.par_chunks_mut(nx * ny).enumerate().for_each(|(k, sec)| {
        let src = &cov[k * nx * ny..(k + 1) * nx * ny];
        let mut tmp = vec![0f64; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                tmp[i + nx * j] = (-r..=r)
                    .map(|d| {
                        w[(d + r) as usize] * src[(i as isize + d).clamp(0, nx as isize - 1) as usize + nx * j] as f64
                    })
                    .sum();
            }
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed.wrapping_mul(1_000_003).wrapping_add(k as u64));
        for j in 0..ny {
            for i in 0..nx {
                let c: f64 = (-r..=r)
                    .map(|d| w[(d + r) as usize] * tmp[i + nx * (j as isize + d).clamp(0, ny as isize - 1) as usize])
                    .sum();
                // Box–Muller.
                let (u1, u2): (f64, f64) = (rng.random::<f64>().max(1e-300), rng.random());
                let g = (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos();
                let v = BACKGROUND + (PART - BACKGROUND) * c + noise * g;
                sec[i + nx * j] = v.clamp(0.0, 255.0).round() as u8;
            }
        }
    });
    Volume::try_new(dims, s, data).unwrap()
}

fn threshold<T: Voxel>(v: &Volume<T>, level: f64) -> Mask {
    let mut m = Mask::empty(v.dims, v.voxel_size);
    for (n, g) in v.data.iter().enumerate() {
        if g.to_f32() as f64 >= level {
            m.set_index(n, true);
        }
    }
    m
}

/// Least-squares sphere: algebraic fit (|p|² + D·p + E = 0, linear), then Gauss–Newton on
/// the geometric residuals |p − c| − r. Returns (centre, radius).
fn fit_sphere(pts: &[Point3]) -> (Point3, f64) {
    let mut ata = Matrix4::<f64>::zeros();
    let mut atb = Vector4::<f64>::zeros();
    for p in pts {
        let row = Vector4::new(p.x, p.y, p.z, 1.0);
        ata += row * row.transpose();
        atb += row * -(p.coords.norm_squared());
    }
    let sol = ata.lu().solve(&atb).expect("algebraic sphere fit");
    let mut c = Point3::new(-sol[0] / 2.0, -sol[1] / 2.0, -sol[2] / 2.0);
    let mut r = (c.coords.norm_squared() - sol[3]).sqrt();
    for _ in 0..20 {
        let mut jtj = Matrix4::<f64>::zeros();
        let mut jtr = Vector4::<f64>::zeros();
        for p in pts {
            let d = p - c;
            let dn = d.norm();
            let res = dn - r;
            let jac = Vector4::new(-d.x / dn, -d.y / dn, -d.z / dn, -1.0);
            jtj += jac * jac.transpose();
            jtr += jac * res;
        }
        let step = jtj.lu().solve(&(-jtr)).expect("Gauss–Newton step");
        c += Vector3::new(step[0], step[1], step[2]);
        r += step[3];
        if step.norm() < 1e-12 {
            break;
        }
    }
    (c, r)
}

/// RMS of the signed distance, each divided by the voxel's extent along the true normal
/// (1 / |n ⊘ s|: the voxel size for cubic voxels, between sz and sx for thin sections),
/// over points on smooth faces; (rms, max, points used).
fn distance_stats(cloud: &PointCloud, solid: &dyn Solid, s: [f64; 3], margin: f64) -> (f64, f64, usize) {
    let mut sum = 0.0;
    let mut max: f64 = 0.0;
    let mut n = 0;
    for p in &cloud.points {
        if !solid.on_smooth_face(p, margin) {
            continue;
        }
        let nt = solid.normal(p);
        let extent = 1.0 / Vector3::new(nt.x / s[0], nt.y / s[1], nt.z / s[2]).norm();
        let d = solid.sdf(p) / extent;
        sum += d * d;
        max = max.max(d.abs());
        n += 1;
    }
    ((sum / n as f64).sqrt(), max, n)
}

/// Fraction of normals that are unit (to 1e-9) and within acos(0.9) ≈ 26° of the true
/// outward normal.
fn good_normal_fraction(cloud: &PointCloud, solid: &dyn Solid, margin: f64) -> f64 {
    let normals = cloud.normals.as_ref().expect("normals");
    let mut good = 0;
    let mut n = 0;
    for (p, nr) in cloud.points.iter().zip(normals) {
        assert!((nr.norm() - 1.0).abs() < 1e-9, "normal not unit: {nr}");
        if !solid.on_smooth_face(p, margin) {
            continue;
        }
        n += 1;
        if nr.dot(&solid.normal(p)) > 0.9 {
            good += 1;
        }
    }
    good as f64 / n as f64
}

/// Checks the binary edge of `mask` against the true surface and returns the worst
/// distance (in voxels of the face axis). An edge voxel's centre is part and a background
/// face-neighbour's centre is not, so the surface crosses the segment between them: the
/// centre lies within s_a of it, for every axis a of a background face (the axes on which
/// the face-sum normal has a component; the smallest bounds it). The half-level mask can
/// differ from "centre inside" by the blur's curvature shift σ²/(2ρ) ≈ 0.01 voxel and, with
/// noise σₙ, by voxels within ±4σₙ of the threshold flipping: 4σₙ / slope, the slope of the
/// blurred edge being ≥ 215 / (√(2π)·0.8) ≈ 107 gray per voxel. Both come from the
/// in-plane blur, so the slack is in in-plane voxels (the coarsest).
///
/// Normals: a background face along e_a means the surface's normal has n_a·s_a above the
/// centre's depth, so the largest voxel-scaled component is always among the faces and the
/// face-sum normal is within 54.7° of the true one (dot ≥ 1/√3) for cubic voxels; for
/// thin sections only "outward" (dot > 0) holds in µm.
fn check_binary_edge(mask: &Mask, solid: &dyn Solid, noise: f64, margin: f64) -> (f64, usize) {
    let s = mask.voxel_size;
    let cloud = binary_edge(mask, &EdgeOptions::default());
    let normals = cloud.normals.as_ref().unwrap();
    let slack = 0.02 + 4.0 * noise / 107.0;
    let (mut worst, mut beyond_one, mut used) = (0f64, 0usize, 0usize);
    for (p, n) in cloud.points.iter().zip(normals) {
        assert!((n.norm() - 1.0).abs() < 1e-12);
        if !solid.on_smooth_face(p, margin) {
            continue;
        }
        let min_dot = if s[0] == s[2] { 0.55 } else { 0.0 };
        assert!(n.dot(&solid.normal(p)) > min_dot, "{n} at {p}");
        let axis = (0..3).filter(|&a| n[a] != 0.0).min_by(|&a, &b| s[a].total_cmp(&s[b])).unwrap();
        let d = solid.sdf(p).abs() / s[axis];
        let bound = 1.0 + slack * s[0].max(s[1]).max(s[2]) / s[axis];
        assert!(d <= bound, "binary-edge point {p} is {d} voxel from the surface (bound {bound})");
        worst = worst.max(d);
        beyond_one += (d > 1.0) as usize;
        used += 1;
    }
    // Flips are rare: almost every point is within the 1-voxel bound itself.
    assert!(beyond_one * 200 <= used, "{beyond_one} of {used} beyond 1 voxel");
    (worst, used)
}

/// The test ball: radius 30 voxels at a sub-voxel offset, in a 70³ volume of 1.77 µm voxels.
struct BallScene {
    ball: Ball,
    dims: [usize; 3],
    s: [f64; 3],
    cov: Vec<f32>,
}

fn ball_scene(s: [f64; 3]) -> BallScene {
    let r = 30.0 * PIXEL;
    let c = Point3::new(35.23 * PIXEL, 34.71 * PIXEL, 0.0);
    let margin = 5.0 * PIXEL;
    let nz = ((2.0 * (r + margin)) / s[2]).ceil() as usize;
    let c = Point3::new(c.x, c.y, 0.5 * nz as f64 * s[2] + 0.37 * s[2]);
    let dims = [70, 70, nz];
    let ball = Ball { c, r };
    let cov = coverage(&ball, dims, s);
    BallScene { ball, dims, s, cov }
}

fn cubic_ball() -> &'static BallScene {
    static S: OnceLock<BallScene> = OnceLock::new();
    S.get_or_init(|| ball_scene([PIXEL; 3]))
}

/// Blur of the test images (pixels): mid-range of the paper-like 0.5 … 1.
const BLUR: f64 = 0.75;
const NOISE: f64 = 4.0;

fn surface(v: &Volume<u8>, mask: &Mask, opts: &SubvoxelOptions) -> (PointCloud, SubvoxelReport) {
    let (cloud, rep) = subvoxel_surface(v, mask, opts);
    cloud.validate().unwrap();
    assert_eq!(rep.points, cloud.len());
    assert_eq!(rep.edge_voxels, rep.points + rep.rejected);
    (cloud, rep)
}

#[test]
fn binary_edge_points_lie_within_one_voxel_of_the_true_surface() {
    let sc = cubic_ball();
    for noise in [0.0, NOISE] {
        let v = image(&sc.cov, sc.dims, sc.s, BLUR, noise, 1);
        let mask = threshold(&v, HALF);
        let (worst, used) = check_binary_edge(&mask, &sc.ball, noise, 0.0);
        assert!(used > 5000);
        eprintln!("binary edge, ball, noise {noise}: {used} points, max |d| {worst:.3} voxel");
    }
}

#[test]
fn subvoxel_ball_rms_and_diameter() {
    let sc = cubic_ball();
    let d_true = 2.0 * sc.ball.r / PIXEL;
    for (noise, rms_limit) in [(0.0, 0.1), (NOISE, 0.2)] {
        let v = image(&sc.cov, sc.dims, sc.s, BLUR, noise, 2);
        let mask = threshold(&v, HALF);
        let (cloud, rep) = surface(&v, &mask, &SubvoxelOptions::default());
        // Every edge voxel of a ball well inside the volume has a clean profile.
        assert!(rep.rejected * 1000 <= rep.edge_voxels, "{rep:?}");
        let (rms, max, _) = distance_stats(&cloud, &sc.ball, sc.s, 0.0);
        let (_, r) = fit_sphere(&cloud.points);
        let d_err = 2.0 * r / PIXEL - d_true;
        eprintln!(
            "subvoxel ball noise {noise}: {} pts, rms {rms:.4} max {max:.3} voxel, diameter error {d_err:+.4} voxel, {rep:?}",
            cloud.len()
        );
        assert!(rms <= rms_limit, "rms {rms}");
        // The diameter: the paper's calibration measure, within a tenth of a voxel.
        assert!(d_err.abs() <= 0.1, "diameter error {d_err} voxel");
        assert!(good_normal_fraction(&cloud, &sc.ball, 0.0) >= 0.99);
        // Level-crossing placement gives the same within the same limits.
        let lc = SubvoxelOptions { method: SubvoxelMethod::LevelCrossing, ..Default::default() };
        let (cloud, _) = surface(&v, &mask, &lc);
        let (rms, _, _) = distance_stats(&cloud, &sc.ball, sc.s, 0.0);
        let (_, r) = fit_sphere(&cloud.points);
        let d_err = 2.0 * r / PIXEL - d_true;
        eprintln!("  level crossing: rms {rms:.4} voxel, diameter error {d_err:+.4} voxel");
        assert!(rms <= rms_limit && d_err.abs() <= 0.1);
    }
}

#[test]
fn threshold_check_edge_level_moves_the_diameter_by_less_than_a_tenth_voxel() {
    let sc = cubic_ball();
    let v = image(&sc.cov, sc.dims, sc.s, BLUR, NOISE, 3);
    let mut local = Vec::new();
    let mut fixed = Vec::new();
    for level in [100.0, 130.0, 160.0, 190.0, 220.0] {
        // The user's edge level segments the part; the sub-voxel points use local levels.
        let mask = threshold(&v, level);
        let (cloud, rep) = surface(&v, &mask, &SubvoxelOptions::default());
        assert!(rep.rejected * 100 <= rep.edge_voxels, "{level}: {rep:?}");
        local.push(2.0 * fit_sphere(&cloud.points).1 / PIXEL);
        let opts = SubvoxelOptions { edge_level: Some(level), ..Default::default() };
        let (cloud, _) = surface(&v, &mask, &opts);
        fixed.push(2.0 * fit_sphere(&cloud.points).1 / PIXEL);
    }
    let spread = |d: &[f64]| d.iter().cloned().fold(f64::MIN, f64::max) - d.iter().cloned().fold(f64::MAX, f64::min);
    eprintln!("diameters (voxel), local half-way: {local:.4?}; fixed level: {fixed:.4?}");
    assert!(spread(&local) <= 0.1, "spread {}", spread(&local));
    // A fixed iso-level instead follows the blurred ramp: from coverage 0.28 to 0.84 of a
    // blur of σ ≈ 0.8 voxel the diameter shrinks by ~2·(0.58 + 1.0)·0.8 ≈ 2.5 voxels.
    assert!(spread(&fixed) > 1.0, "fixed-level spread {}", spread(&fixed));
}

#[test]
fn subvoxel_box_and_cylinder_faces() {
    let s = [PIXEL; 3];
    let rot = *Rotation3::from_euler_angles(0.31, -0.23, 0.47).matrix();
    let bx = RotatedBox { c: Point3::new(30.3, 29.6, 30.9) * PIXEL, rot, h: Vector3::new(16.2, 11.7, 9.4) * PIXEL };
    let axis = Vector3::new(0.2, -0.3, 1.0).normalize();
    let cyl = Cylinder { c: Point3::new(29.8, 30.4, 30.15) * PIXEL, a: axis, r: 12.35 * PIXEL, l: 17.0 * PIXEL };
    let dims = [60, 60, 61];
    // Blurs at both ends of the expected range.
    for (solid, blur, name) in [(&bx as &dyn Solid, 1.0, "box"), (&cyl as &dyn Solid, 0.5, "cylinder")] {
        let cov = coverage(solid, dims, s);
        // Edges and rims are rounded by the blur and the voxels: judged only beyond 3 voxels.
        let margin = 3.0 * PIXEL;
        for (noise, rms_limit) in [(0.0, 0.1), (NOISE, 0.2)] {
            let v = image(&cov, dims, s, blur, noise, 4);
            let mask = threshold(&v, HALF);
            let (cloud, rep) = surface(&v, &mask, &SubvoxelOptions::default());
            let (rms, max, used) = distance_stats(&cloud, solid, s, margin);
            let good = good_normal_fraction(&cloud, solid, margin);
            eprintln!(
                "{name} noise {noise}: {used} of {} pts, rms {rms:.4} max {max:.3} voxel, normals {good:.4}, {rep:?}",
                cloud.len()
            );
            assert!(rms <= rms_limit, "{name} rms {rms}");
            assert!(good >= 0.99, "{name} normals {good}");
            // Binary edge of the same mask, on the same faces.
            let (worst, _) = check_binary_edge(&mask, solid, noise, margin);
            eprintln!("  binary edge max |d| {worst:.3} voxel");
        }
    }
}

#[test]
fn anisotropic_thin_sections_work_in_micrometres() {
    // Sections of 0.55 µm before averaging: sz = 0.31 sx.
    let sc = ball_scene([PIXEL, PIXEL, 0.55]);
    let d_true = 2.0 * sc.ball.r / PIXEL;
    for (noise, rms_limit) in [(0.0, 0.1), (NOISE, 0.2)] {
        let v = image(&sc.cov, sc.dims, sc.s, BLUR, noise, 5);
        let mask = threshold(&v, HALF);
        let (worst, _) = check_binary_edge(&mask, &sc.ball, noise, 0.0);
        let (cloud, rep) = surface(&v, &mask, &SubvoxelOptions::default());
        let (rms, max, _) = distance_stats(&cloud, &sc.ball, sc.s, 0.0);
        let (_, r) = fit_sphere(&cloud.points);
        let d_err = 2.0 * r / PIXEL - d_true;
        let good = good_normal_fraction(&cloud, &sc.ball, 0.0);
        eprintln!(
            "thin sections noise {noise}: binary edge max {worst:.3} voxel; {} pts, rms {rms:.4} max {max:.3} (voxels along n), diameter error {d_err:+.4} px, normals {good:.4}, {rep:?}",
            cloud.len()
        );
        assert!(rep.rejected * 1000 <= rep.edge_voxels);
        assert!(rms <= rms_limit, "rms {rms}");
        assert!(d_err.abs() <= 0.1, "diameter error {d_err}");
        assert!(good >= 0.99);
    }
}

#[test]
fn removed_particles_give_no_points_and_16_bit_volumes_work() {
    // A ball and a suspended particle; the mask holds the ball only.
    let s = [PIXEL; 3];
    let ball = Ball { c: Point3::new(20.4, 20.1, 20.6) * PIXEL, r: 12.0 * PIXEL };
    let particle = Ball { c: Point3::new(40.0, 40.0, 20.0) * PIXEL, r: 3.0 * PIXEL };
    let dims = [48, 48, 42];
    let cb = coverage(&ball, dims, s);
    let cp = coverage(&particle, dims, s);
    let cov: Vec<f32> = cb.iter().zip(&cp).map(|(a, b)| a + b).collect();
    let v = image(&cov, dims, s, BLUR, NOISE, 6);
    let mut mask = threshold(&v, HALF);
    let removed_before = mask.count();
    // Object isolation's result, done by hand: the particle's voxels leave the mask.
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                if (mask.voxel_center(i, j, k) - particle.c).norm() < particle.r + 2.0 * PIXEL {
                    mask.set(i, j, k, false);
                }
            }
        }
    }
    assert!(mask.count() < removed_before);
    let (cloud, _) = surface(&v, &mask, &SubvoxelOptions::default());
    assert!(!cloud.is_empty());
    assert!(cloud.points.iter().all(|p| (p - particle.c).norm() > particle.r + 3.0 * PIXEL));
    // The same image as 16 bits (×256): scaling by a power of two commutes exactly with
    // the floating-point arithmetic, so the points are the same to rounding.
    let v16 = Volume::<u16>::try_new(dims, s, v.data.iter().map(|&g| g as u16 * 256).collect()).unwrap();
    let (c16, _) = subvoxel_surface(&v16, &mask, &SubvoxelOptions { min_contrast: 8.0 * 256.0, ..Default::default() });
    assert_eq!(c16.len(), cloud.len());
    for (a, b) in c16.points.iter().zip(&cloud.points) {
        assert!((a - b).norm() < 1e-9, "{a} vs {b}");
    }
}

/// Timing at the design size (not run by default: `cargo test --release -p mesometry-core
/// --test volume_surface -- --ignored --nocapture`): a 2029 × 2044 × 160 volume holding a
/// washer (the gear's blank: outer radius 900, bore 300, 120 sections thick), ≈ 5·10⁶
/// surface voxels. `MESOMETRY_TIMING_SCALE` scales the frame, `MESOMETRY_TIMING_SIGMA`
/// picks one smoothing σ (default: 0 and 0.5).
#[test]
#[ignore]
fn design_size_timing() {
    use std::time::Instant;
    let scale: f64 = std::env::var("MESOMETRY_TIMING_SCALE").ok().and_then(|v| v.parse().ok()).unwrap_or(1.0);
    let dims = [(2029.0 * scale) as usize, (2044.0 * scale) as usize, 160];
    let s = [PIXEL; 3];
    let t = Instant::now();
    let (cx, cy, z0, z1) = (1014.3 * scale, 1022.6 * scale, 20.4, 140.4);
    let mut data = vec![0u8; dims[0] * dims[1] * dims[2]];
    data.par_chunks_mut(dims[0] * dims[1]).enumerate().for_each(|(k, sec)| {
        let z = k as f64 + 0.5;
        let dz = (z0 - z).max(z - z1);
        let mut h: u64 = k as u64 * 0x9E37_79B9_7F4A_7C15;
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let r = ((i as f64 + 0.5 - cx).powi(2) + (j as f64 + 0.5 - cy).powi(2)).sqrt();
                let d = (r - 900.0 * scale).max(300.0 * scale - r).max(dz);
                let cov = (0.5 - d).clamp(0.0, 1.0);
                h ^= h << 13;
                h ^= h >> 7;
                h ^= h << 17;
                let noise = ((h >> 40) as f64 / (1u64 << 24) as f64 - 0.5) * 8.0;
                sec[i + dims[0] * j] = (BACKGROUND + (PART - BACKGROUND) * cov + noise).clamp(0.0, 255.0).round() as u8;
            }
        }
    });
    let v = Volume::try_new(dims, s, data).unwrap();
    eprintln!("render {:.2} s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    let mask = threshold(&v, HALF);
    eprintln!("threshold {:.2} s", t.elapsed().as_secs_f64());
    let t = Instant::now();
    let edge = binary_edge(&mask, &EdgeOptions::default());
    eprintln!("binary edge: {} points in {:.2} s", edge.len(), t.elapsed().as_secs_f64());
    drop(edge);
    let sigmas: Vec<f64> = match std::env::var("MESOMETRY_TIMING_SIGMA").ok().and_then(|v| v.parse().ok()) {
        Some(v) => vec![v],
        None => vec![0.0, 0.5],
    };
    for sigma in sigmas {
        let t = Instant::now();
        let opts = SubvoxelOptions { smoothing_sigma: sigma, ..Default::default() };
        let (cloud, rep) = subvoxel_surface(&v, &mask, &opts);
        eprintln!("subvoxel σ {sigma}: {} points in {:.2} s, {rep:?}", cloud.len(), t.elapsed().as_secs_f64());
    }
}
