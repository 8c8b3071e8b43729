//! The volume pipeline between reading sections and extracting surfaces, on synthetic
//! volumes built here (independent of the simulator): section-shift correction and
//! averaging, bad-pixel repair, segmentation with the continuity requirement, object
//! isolation and interior voids. Truth comes from the construction (known shifts, stuck
//! pixels, particles, void spheres) and from brute force (BFS labelling, exhaustive
//! nearest-exterior search, explicit 3×3 medians).
use mesometry_core::volume::assemble::{AssembleOptions, Averaging, SectionAssembler, SectionShift};
use mesometry_core::volume::bad_pixels::{repair_bad_pixels, BadPixelOptions};
use mesometry_core::volume::segment::{segment, threshold_mask, Seed, SegmentOptions};
use mesometry_core::volume::voids::find_voids;
use mesometry_core::volume::{Mask, Volume};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::VecDeque;

const PIXEL: f64 = 1.77;
const SLICE: f64 = 0.55;
const DARK: f64 = 30.0;
const BRIGHT: f64 = 250.0;

/// Standard normal sample (Box–Muller).
fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u: f64 = rng.random::<f64>().max(1e-300);
    let v: f64 = rng.random();
    (-2.0 * u.ln()).sqrt() * (2.0 * std::f64::consts::PI * v).cos()
}

/// Raw sections (u16, 8-bit range) of a solid given by `inside(x, y, z)` (µm), with
/// partial-volume gray from 4×4 in-plane × 2 through-thickness supersampling and Gaussian
/// camera noise `sigma`.
fn render_sections(nx: usize, ny: usize, nz: usize, sigma: f64, seed: u64, inside: impl Fn(f64, f64, f64) -> bool) -> Vec<Vec<u16>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..nz)
        .map(|k| {
            let mut sec = vec![0u16; nx * ny];
            for j in 0..ny {
                for i in 0..nx {
                    let mut hit = 0;
                    for a in 0..4 {
                        for b in 0..4 {
                            for c in 0..2 {
                                let x = (i as f64 + (a as f64 + 0.5) / 4.0) * PIXEL;
                                let y = (j as f64 + (b as f64 + 0.5) / 4.0) * PIXEL;
                                let z = (k as f64 + (c as f64 + 0.5) / 2.0) * SLICE;
                                hit += inside(x, y, z) as u32;
                            }
                        }
                    }
                    let g = DARK + (BRIGHT - DARK) * hit as f64 / 32.0 + sigma * gauss(&mut rng);
                    sec[i + nx * j] = g.round().clamp(0.0, 255.0) as u16;
                }
            }
            sec
        })
        .collect()
}

/// `sec` with its content displaced by (dx, dy): out(i, j) = sec(i − dx, j − dy), the
/// uncovered border filled with the embedding level.
fn displace(sec: &[u16], nx: usize, ny: usize, dx: i64, dy: i64) -> Vec<u16> {
    let mut out = vec![DARK as u16; nx * ny];
    for j in 0..ny as i64 {
        for i in 0..nx as i64 {
            let (si, sj) = (i - dx, j - dy);
            if (0..nx as i64).contains(&si) && (0..ny as i64).contains(&sj) {
                out[(i + nx as i64 * j) as usize] = sec[(si + nx as i64 * sj) as usize];
            }
        }
    }
    out
}

fn assemble(sections: &[Vec<u16>], nx: usize, ny: usize, opts: &AssembleOptions) -> (Volume<u8>, mesometry_core::volume::assemble::AssembleReport) {
    let mut a = SectionAssembler::<u8>::try_new(nx, ny, sections.len(), opts).unwrap();
    for s in sections {
        a.push(s).unwrap();
    }
    a.finish().unwrap()
}

const NX: usize = 64;
const NY: usize = 60;
const NZ_RAW: usize = 150;

/// Sphere of radius 30 µm, slightly off the frame centre, in 150 sections of 0.55 µm.
fn sphere_stack(sigma: f64, seed: u64) -> Vec<Vec<u16>> {
    let (cx, cy, cz, r) = (30.3 * PIXEL, 28.6 * PIXEL, 41.0, 30.0);
    render_sections(NX, NY, NZ_RAW, sigma, seed, |x, y, z| (x - cx).powi(2) + (y - cy).powi(2) + (z - cz).powi(2) < r * r)
}

/// Injects a shift `base` from section 60 on and displaces section 100 alone by a further
/// `single`; checks detection and bit-exact undoing, without and with averaging.
fn check_shift_case(sigma: f64, seed: u64, base: (i64, i64), single: (i64, i64)) {
    let clean = sphere_stack(sigma, seed);
    let (k0, k1) = (60usize, 100usize);
    let shifted: Vec<Vec<u16>> = clean
        .iter()
        .enumerate()
        .map(|(k, s)| {
            let (mut dx, mut dy) = if k >= k0 { base } else { (0, 0) };
            if k == k1 {
                dx += single.0;
                dy += single.1;
            }
            displace(s, NX, NY, dx, dy)
        })
        .collect();
    let opts = AssembleOptions { averaging: Averaging::None, ..Default::default() };
    let (v, rep) = assemble(&shifted, NX, NY, &opts);
    eprintln!("σ = {sigma}: shifts {:?}", rep.shifts);
    let found: Vec<(usize, i32, i32)> = rep.shifts.iter().map(|s| (s.section, s.dx, s.dy)).collect();
    let (b, o) = ((base.0 as i32, base.1 as i32), (single.0 as i32, single.1 as i32));
    assert_eq!(found, vec![(k0, b.0, b.1), (k1, o.0, o.1), (k1 + 1, -o.0, -o.1)], "σ = {sigma}");
    assert!(rep.shifts.iter().all(|s: &SectionShift| s.score >= 0.9));
    // Undone: equal to the unshifted stack wherever the shifted-in border (the largest
    // cumulative displacement of any section) does not reach.
    let m = [base.0, base.1, base.0 + single.0, base.1 + single.1].iter().map(|d| d.unsigned_abs() as usize).max().unwrap();
    for (k, s) in clean.iter().enumerate() {
        for j in m..NY - m {
            for i in m..NX - m {
                assert_eq!(v.get(i, j, k) as u16, s[i + NX * j], "voxel ({i}, {j}, {k})");
            }
        }
    }
    // Averaging after correction: cubic (n = 3) matches averaging the unshifted stack.
    let cubic = AssembleOptions::default();
    let (va, ra) = assemble(&shifted, NX, NY, &cubic);
    let (vc, rc) = assemble(&clean, NX, NY, &AssembleOptions { correct_shifts: false, ..cubic });
    assert_eq!((ra.sections_per_voxel, ra.sections_dropped, va.dims[2]), (3, 0, 50));
    assert_eq!(ra.voxel_size, [PIXEL, PIXEL, 3.0 * SLICE]);
    assert_eq!(ra.shifts, rep.shifts);
    assert_eq!(rc.shifts, vec![]);
    for k in 0..50 {
        for j in m..NY - m {
            for i in m..NX - m {
                assert_eq!(va.get(i, j, k), vc.get(i, j, k), "averaged voxel ({i}, {j}, {k})");
            }
        }
    }
}

#[test]
fn section_shifts_are_found_exactly_and_undone_bit_exactly() {
    // Several pixels, low noise; and 1-px (diagonal) jumps in strong noise (σ = 10 gray
    // levels, 4.5% of the contrast).
    check_shift_case(3.0, 1, (3, -2), (-4, 1));
    check_shift_case(10.0, 2, (1, 1), (-1, 0));
}

#[test]
fn slowly_changing_cross_sections_are_never_corrected() {
    // The sphere itself (cross-section radius changes fastest near its poles), a cone
    // with a 45° half-angle (radius +0.31 px per section) off the frame centre, and an
    // inclined cylinder whose section translates 0.45 px per section — all with noise.
    let sphere = sphere_stack(3.0, 2);
    let cone = render_sections(NX, NY, NZ_RAW, 3.0, 3, |x, y, z| {
        ((x - 25.0 * PIXEL).powi(2) + (y - 33.0 * PIXEL).powi(2)).sqrt() < 4.0 + z
    });
    let drift = 0.45 * PIXEL / SLICE; // x shift per µm of z
    let tilted = render_sections(NX, NY, NZ_RAW, 3.0, 4, |x, y, z| {
        (x - 12.0 * PIXEL - drift * z).powi(2) + (y - 30.0 * PIXEL).powi(2) < 15.0f64.powi(2)
    });
    for (name, stack) in [("sphere", sphere), ("cone", cone), ("tilted cylinder", tilted)] {
        let (_, rep) = assemble(&stack, NX, NY, &AssembleOptions { averaging: Averaging::None, ..Default::default() });
        assert!(rep.shifts.is_empty(), "{name}: {:?}", rep.shifts);
    }
}

#[test]
fn cubic_averaging_rule_and_remainder() {
    // 0.55 µm sections, 1.77 µm pixels → n = round(3.22) = 3; 10 sections → 3 voxel
    // sections, 1 dropped.
    let secs: Vec<Vec<u16>> = (0..10).map(|k| vec![k as u16 * 3; 4]).collect();
    let (v, r) = assemble(&secs, 2, 2, &AssembleOptions { correct_shifts: false, ..Default::default() });
    assert_eq!((r.sections_in, r.sections_per_voxel, r.sections_dropped), (10, 3, 1));
    assert_eq!(v.data.iter().step_by(4).copied().collect::<Vec<u8>>(), vec![3, 12, 21]);
}

#[test]
fn stuck_pixels_are_found_and_repaired_to_the_local_median() {
    // Assembled noisy sphere, 48 × 48 × 40 voxels, radius 15 voxels.
    let (nx, ny, nz) = (48usize, 48usize, 40usize);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut data = Vec::with_capacity(nx * ny * nz);
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let mut hit = 0;
                for a in 0..3 {
                    for b in 0..3 {
                        for c in 0..3 {
                            let p = [i, j, k].map(|q| q as f64);
                            let o = [a, b, c].map(|q| (q as f64 + 0.5) / 3.0);
                            let d2 = (p[0] + o[0] - 24.0).powi(2) + (p[1] + o[1] - 24.0).powi(2) + (p[2] + o[2] - 20.0).powi(2);
                            hit += (d2 < 225.0) as u32;
                        }
                    }
                }
                let g = DARK + (BRIGHT - DARK) * hit as f64 / 27.0 + 4.0 * gauss(&mut rng);
                data.push(g.round().clamp(0.0, 255.0) as u8);
            }
        }
    }
    let mut v = Volume::try_new([nx, ny, nz], [PIXEL; 3], data).unwrap();
    // Stuck at 0 (crossed by the sphere), 255 (inside the sphere's footprint for about
    // half the sections), mid-gray, and a border pixel.
    let stuck = [(20usize, 22usize, 0u8), (30, 15, 255), (10, 35, 128), (0, 40, 200)];
    for &(i, j, g) in &stuck {
        for k in 0..nz {
            let n = v.index(i, j, k);
            v.data[n] = g;
        }
    }
    let before = v.clone();
    let bad = repair_bad_pixels(&mut v, &BadPixelOptions::default());
    let mut got: Vec<(usize, usize)> = bad.iter().map(|b| (b.i, b.j)).collect();
    got.sort();
    let mut want: Vec<(usize, usize)> = stuck.iter().map(|&(i, j, _)| (i, j)).collect();
    want.sort();
    assert_eq!(got, want, "{bad:?}");
    for b in &bad {
        let g = stuck.iter().find(|s| (s.0, s.1) == (b.i, b.j)).unwrap().2;
        assert_eq!(b.level, g as f64);
    }
    // Every stuck pixel now holds the median of its 3×3 neighbours (explicit sort,
    // even count → mean of the middle two, halves rounded up); nothing else changed.
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let is_bad = stuck.iter().any(|s| (s.0, s.1) == (i, j));
                if !is_bad {
                    assert_eq!(v.get(i, j, k), before.get(i, j, k));
                    continue;
                }
                let mut nb = Vec::new();
                for jj in j.saturating_sub(1)..=(j + 1).min(ny - 1) {
                    for ii in i.saturating_sub(1)..=(i + 1).min(nx - 1) {
                        if (ii, jj) != (i, j) {
                            nb.push(before.get(ii, jj, k) as u32);
                        }
                    }
                }
                nb.sort();
                let n = nb.len();
                let med = if n % 2 == 1 { nb[n / 2] } else { (nb[n / 2 - 1] + nb[n / 2]).div_ceil(2) };
                assert_eq!(v.get(i, j, k) as u32, med, "repair of ({i}, {j}, {k})");
            }
        }
    }
    // A saturated block (everything ≈ 255, legitimately constant) flags nothing.
    let mut sat = Volume::<u8>::try_new([16, 16, 10], [1.0; 3], vec![255; 2560]).unwrap();
    assert!(repair_bad_pixels(&mut sat, &BadPixelOptions::default()).is_empty());
}

/// 6-connected components of `on` by breadth-first search: sizes, sorted descending.
fn bfs_component_sizes(dims: [usize; 3], on: &dyn Fn(usize, usize, usize) -> bool) -> Vec<usize> {
    let [nx, ny, nz] = dims;
    let mut seen = vec![false; nx * ny * nz];
    let mut sizes = Vec::new();
    for start in 0..nx * ny * nz {
        let (i, j, k) = (start % nx, (start / nx) % ny, start / (nx * ny));
        if seen[start] || !on(i, j, k) {
            continue;
        }
        let comp = bfs(dims, [i, j, k], on, &mut seen);
        sizes.push(comp.len());
    }
    sizes.sort_by(|a, b| b.cmp(a));
    sizes
}

fn bfs(dims: [usize; 3], seed: [usize; 3], on: &dyn Fn(usize, usize, usize) -> bool, seen: &mut [bool]) -> Vec<[usize; 3]> {
    let [nx, ny, _] = dims;
    let idx = |p: [usize; 3]| p[0] + nx * (p[1] + ny * p[2]);
    let mut out = Vec::new();
    let mut q = VecDeque::from([seed]);
    seen[idx(seed)] = true;
    while let Some(p) = q.pop_front() {
        out.push(p);
        for a in 0..3 {
            for d in [-1i64, 1] {
                let mut n = p;
                let c = p[a] as i64 + d;
                if c < 0 || c >= dims[a] as i64 {
                    continue;
                }
                n[a] = c as usize;
                if !seen[idx(n)] && on(n[0], n[1], n[2]) {
                    seen[idx(n)] = true;
                    q.push_back(n);
                }
            }
        }
    }
    out
}

#[test]
fn run_length_components_match_breadth_first_search() {
    let dims = [37, 23, 11];
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let data: Vec<u8> = (0..dims[0] * dims[1] * dims[2]).map(|_| if rng.random::<f64>() < 0.4 { 200 } else { 10 }).collect();
    let v = Volume::try_new(dims, [1.0, 2.0, 3.0], data).unwrap();
    let s = segment(&v, &SegmentOptions { threshold: 100, seed: Seed::Auto, isolate: true }).unwrap();
    let mut got: Vec<usize> = std::iter::once(s.segmented_voxels).chain(s.removed.iter().map(|c| c.voxels)).collect();
    got.sort_by(|a, b| b.cmp(a));
    let want = bfs_component_sizes(dims, &|i, j, k| v.get(i, j, k) >= 100);
    assert_eq!(got, want);
    assert!(want.len() > 50, "a meaningful test has many components, got {}", want.len());
}

/// Part box with a partial-volume rim, a particle joined by a dim bridge, and a dim haze.
fn part_with_particle(with_extras: bool) -> Volume<u8> {
    let dims = [40usize, 30, 20];
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let inb = |p: [usize; 3], lo: [usize; 3], hi: [usize; 3]| (0..3).all(|a| p[a] >= lo[a] && p[a] < hi[a]);
    let mut data = Vec::new();
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let p = [i, j, k];
                let level = if inb(p, [5, 5, 4], [25, 25, 16]) {
                    250.0
                } else if inb(p, [4, 4, 3], [26, 26, 17]) {
                    120.0 // partial-volume rim
                } else if with_extras && inb(p, [30, 10, 8], [34, 14, 12]) {
                    250.0 // suspended particle
                } else if with_extras && inb(p, [26, 11, 9], [30, 12, 10]) {
                    50.0 // dim bridge from the rim to the particle
                } else if with_extras && inb(p, [30, 20, 2], [36, 26, 6]) {
                    80.0 // dim haze
                } else {
                    20.0
                };
                data.push((level + rng.random_range(-3.0..=3.0f64)).round() as u8);
            }
        }
    }
    Volume::try_new(dims, [PIXEL; 3], data).unwrap()
}

#[test]
fn continuity_requirement_isolates_the_part_and_reports_the_particle() {
    let v = part_with_particle(true);
    let clean = part_with_particle(false);
    // Threshold 150: the particle is bright but joined only by the dim bridge (≈ 50).
    let s = segment(&v, &SegmentOptions { threshold: 150, seed: Seed::Auto, isolate: true }).unwrap();
    assert_eq!(s.mask, threshold_mask(&clean, 150), "isolation leaves the part bit-identical");
    assert_eq!(s.segmented_voxels, 20 * 20 * 12);
    assert_eq!(s.removed.len(), 1);
    let p = &s.removed[0];
    assert_eq!(p.voxels, 64);
    // Voxel centres 30.5..33.5, 10.5..13.5, 8.5..11.5 → mean 32, 12, 10 voxels.
    for (a, c) in [32.0, 12.0, 10.0].iter().enumerate() {
        assert!((p.centroid_um[a] - c * PIXEL).abs() < 1e-9, "{:?}", p.centroid_um);
    }
    assert_eq!(p.bbox_um, [[30.0 * PIXEL, 10.0 * PIXEL, 8.0 * PIXEL], [34.0 * PIXEL, 14.0 * PIXEL, 12.0 * PIXEL]]);
    // Without isolation: the plain threshold mask.
    let plain = segment(&v, &SegmentOptions { threshold: 150, seed: Seed::Auto, isolate: false }).unwrap();
    assert_eq!(plain.mask, threshold_mask(&v, 150));
    assert!(plain.removed.is_empty());

    // A lower threshold (70) takes the rim in, and would take the haze too; with a seed in
    // the part only the part (box + rim) is kept — equal to a BFS flood fill from the seed.
    let seed = [10, 10, 10];
    let low = segment(&v, &SegmentOptions { threshold: 70, seed: Seed::Voxel(seed), isolate: true }).unwrap();
    assert_eq!(low.mask, threshold_mask(&clean, 70));
    assert_eq!(low.segmented_voxels, 22 * 22 * 14);
    let mut seen = vec![false; v.data.len()];
    let flood = bfs(v.dims, seed, &|i, j, k| v.get(i, j, k) >= 70, &mut seen);
    assert_eq!(flood.len(), low.segmented_voxels);
    assert!(flood.iter().all(|p| low.mask.get(p[0], p[1], p[2])));
    let mut removed: Vec<usize> = low.removed.iter().map(|c| c.voxels).collect();
    removed.sort();
    assert_eq!(removed, vec![64, 144]); // particle, haze
    assert!(threshold_mask(&v, 70).count() > low.segmented_voxels);

    // A seed below threshold is an error naming the problem.
    let e = segment(&v, &SegmentOptions { threshold: 150, seed: Seed::Voxel([4, 4, 3]), isolate: true }).unwrap_err();
    assert!(e.to_string().contains("below the threshold"), "{e}");
}

/// Box part with spherical voids, gray with partial-volume edges, segmented at half level.
#[test]
fn enclosed_voids_are_found_with_volume_and_depth() {
    let dims = [60usize, 40, 40];
    let (lo, hi) = ([4.0, 4.0, 4.0], [56.0, 36.0, 36.0]); // box faces, voxel units
    // (centre, radius, distance of the centre to the nearest box face) in voxel units.
    let voids = [([12.3, 20.1, 20.2], 2.0, 8.3), ([28.0, 12.4, 20.0], 3.0, 8.4), ([44.0, 24.0, 22.0], 5.0, 12.0)];
    let open = ([30.0, 30.0, 36.0], 4.0); // cut by the top face: open to the outside
    let solid = |p: [f64; 3]| {
        (0..3).all(|a| p[a] > lo[a] && p[a] < hi[a])
            && voids.iter().all(|(c, r, _)| (0..3).map(|a| (p[a] - c[a]).powi(2)).sum::<f64>() >= r * r)
            && (0..3).map(|a| (p[a] - open.0[a]).powi(2)).sum::<f64>() >= open.1 * open.1
    };
    let mut data = Vec::new();
    for k in 0..dims[2] {
        for j in 0..dims[1] {
            for i in 0..dims[0] {
                let mut hit = 0;
                for a in 0..4 {
                    for b in 0..4 {
                        for c in 0..4 {
                            let q = [(a, i), (b, j), (c, k)].map(|(s, n)| n as f64 + (s as f64 + 0.5) / 4.0);
                            hit += solid(q) as u32;
                        }
                    }
                }
                data.push((20.0 + 230.0 * hit as f64 / 64.0).round() as u8);
            }
        }
    }
    let v = Volume::try_new(dims, [PIXEL; 3], data).unwrap();
    let seg = segment(&v, &SegmentOptions { threshold: 135, ..Default::default() }).unwrap();
    let rep = find_voids(&seg.mask);
    assert_eq!(rep.voids.len(), 3, "{:?}", rep.voids);
    let voxel_um3 = PIXEL.powi(3);
    let (ext, void_sets) = brute_force_background(&seg.mask);
    for (c, r, d) in voids {
        let centre_um = c.map(|x| x * PIXEL);
        let found = rep
            .voids
            .iter()
            .find(|w| (0..3).map(|a| (w.centroid_um[a] - centre_um[a]).powi(2)).sum::<f64>().sqrt() < PIXEL)
            .unwrap_or_else(|| panic!("void at {c:?} not found: {:?}", rep.voids));
        let true_um3 = 4.0 / 3.0 * std::f64::consts::PI * (r * PIXEL).powi(3);
        eprintln!(
            "void r = {r} vx: volume {:.3} of true, wall error {:+.2} vx, depth − (wall + 1 vx) {:+.2} vx",
            found.volume_um3 / true_um3,
            found.wall_um / PIXEL - (d - r),
            found.depth_um / PIXEL - (d - r + 1.0)
        );
        // Discretisation of a sphere of radius ≥ 2 voxels at the half-level threshold.
        assert!((found.volume_um3 / true_um3 - 1.0).abs() <= 0.15, "r {r}: {} vs {true_um3}", found.volume_um3);
        assert!((found.equivalent_diameter_um - (6.0 * found.volume_um3 / std::f64::consts::PI).cbrt()).abs() < 1e-9);
        // Wall between void and outside: D − r; each voxel centre sits half a voxel inside
        // its region, so the centre-to-centre depth is ≈ one voxel more. ±1 voxel covers
        // the ≤ ½-voxel discretisation of each of the two surfaces.
        let wall = (d - r) * PIXEL;
        assert!((found.wall_um - wall).abs() <= PIXEL, "r {r}: wall {} vs {wall}", found.wall_um);
        assert!((found.depth_um - (wall + PIXEL)).abs() <= PIXEL, "r {r}: depth {} vs {}", found.depth_um, wall + PIXEL);
        // Exact against exhaustive search over void × exterior voxel centres.
        let set = void_sets.iter().find(|s| s.len() == found.voxels).expect("void of that size");
        let mut best = f64::INFINITY;
        for p in set {
            for e in &ext {
                let d2: f64 = (0..3).map(|a| (p[a] as f64 - e[a] as f64).powi(2)).sum();
                best = best.min(d2);
            }
        }
        assert!((found.depth_um - best.sqrt() * PIXEL).abs() < 1e-9, "depth {} vs brute {}", found.depth_um, best.sqrt() * PIXEL);
    }
    let void_voxels: usize = rep.voids.iter().map(|w| w.voxels).sum();
    assert_eq!(void_voxels, void_sets.iter().map(Vec::len).sum::<usize>());
    assert!((rep.part_volume_um3 - (seg.segmented_voxels + void_voxels) as f64 * voxel_um3).abs() < 1e-6);
    assert!((rep.porosity - void_voxels as f64 / (seg.segmented_voxels + void_voxels) as f64).abs() < 1e-15);
}

/// Exterior background voxels (BFS from the border) and the enclosed background
/// components, by brute force.
fn brute_force_background(m: &Mask) -> (Vec<[usize; 3]>, Vec<Vec<[usize; 3]>>) {
    let dims = m.dims;
    let bg = |i: usize, j: usize, k: usize| !m.get(i, j, k);
    let mut seen = vec![false; m.len()];
    let mut ext = Vec::new();
    let mut enclosed = Vec::new();
    for n in 0..m.len() {
        let p = [n % dims[0], (n / dims[0]) % dims[1], n / (dims[0] * dims[1])];
        if seen[n] || !bg(p[0], p[1], p[2]) {
            continue;
        }
        let comp = bfs(dims, p, &bg, &mut seen);
        let border = comp.iter().any(|q| (0..3).any(|a| q[a] == 0 || q[a] + 1 == dims[a]));
        if border {
            ext.extend(comp);
        } else {
            enclosed.push(comp);
        }
    }
    (ext, enclosed)
}

#[test]
fn voids_on_an_anisotropic_grid_match_brute_force() {
    // A random porous block: every enclosed background component and its depth agree
    // with brute force on voxels of 1.77 × 1.77 × 1.65 µm.
    let dims = [24usize, 20, 16];
    let s = [PIXEL, PIXEL, 3.0 * SLICE];
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let mut m = Mask::empty(dims, s);
    for k in 2..14 {
        for j in 2..18 {
            for i in 2..22 {
                m.set(i, j, k, rng.random::<f64>() < 0.8);
            }
        }
    }
    let rep = find_voids(&m);
    let (ext, sets) = brute_force_background(&m);
    assert!(sets.len() >= 10, "a meaningful test has many voids, got {}", sets.len());
    let mut got: Vec<(usize, u64)> = rep.voids.iter().map(|w| (w.voxels, (w.depth_um * 1e6).round() as u64)).collect();
    let mut want: Vec<(usize, u64)> = sets
        .iter()
        .map(|set| {
            let mut best = f64::INFINITY;
            for p in set {
                for e in &ext {
                    best = best.min((0..3).map(|a| ((p[a] as f64 - e[a] as f64) * s[a]).powi(2)).sum::<f64>());
                }
            }
            (set.len(), (best.sqrt() * 1e6).round() as u64)
        })
        .collect();
    got.sort();
    want.sort();
    assert_eq!(got, want);
}

/// Throughput on a 512 × 512 × 166 8-bit volume (the benchmark's 512² stack after cubic
/// averaging): not a test of correctness, run with `--ignored --nocapture`.
#[test]
#[ignore]
fn throughput_512() {
    use std::time::Instant;
    let (nx, ny, nz_raw) = (512usize, 512usize, 500usize);
    // A disc with a bore and teeth-like notches, voids and particles, through 500 sections.
    let section = |k: usize| -> Vec<u16> {
        let mut s = vec![25u16; nx * ny];
        for j in 0..ny {
            for i in 0..nx {
                let (x, y) = (i as f64 - 256.0, j as f64 - 256.0);
                let r = (x * x + y * y).sqrt();
                let notch = ((y.atan2(x) * 24.0).sin() > 0.6) && r > 200.0;
                let z = k as f64 * SLICE / PIXEL;
                let void = ((x - 120.0).powi(2) + y * y + (z - 80.0).powi(2)).sqrt() < 6.0;
                let particle = ((x - 40.0).powi(2) + (y - 10.0).powi(2) + (z - 60.0).powi(2)).sqrt() < 4.0;
                if (r < 230.0 && r > 60.0 && !notch && !void && k > 20 && k < 480) || particle {
                    s[i + nx * j] = 250 - ((i * 7 + j * 3 + k) % 5) as u16;
                }
            }
        }
        s
    };
    let sections: Vec<Vec<u16>> = (0..nz_raw).map(section).collect();
    let t = Instant::now();
    let mut a = SectionAssembler::<u8>::try_new(nx, ny, nz_raw, &AssembleOptions::default()).unwrap();
    for s in &sections {
        a.push(s).unwrap();
    }
    let (mut v, rep) = a.finish().unwrap();
    let t_asm = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let bad = repair_bad_pixels(&mut v, &BadPixelOptions::default());
    let t_bad = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let seg = segment(&v, &SegmentOptions { threshold: 150, ..Default::default() }).unwrap();
    let t_seg = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let voids = find_voids(&seg.mask);
    let t_void = t.elapsed().as_secs_f64();
    eprintln!(
        "{:?} voxels: assemble {t_asm:.2} s ({} shifts), bad pixels {t_bad:.2} s ({}), segment {t_seg:.2} s ({} removed), voids {t_void:.2} s ({})",
        v.dims,
        rep.shifts.len(),
        bad.len(),
        seg.removed.len(),
        voids.voids.len()
    );
}
