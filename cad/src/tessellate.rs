//! Tessellation helpers: discretisation of arcs and spline curves by chordal tolerance,
//! triangulation of polygons with holes (ear clipping, `earcutr`), and the planar
//! polygon predicates (area, point in polygon, segment crossings) that profile
//! validation uses.
use crate::curve2d::{cross, dist, dot, sub, SplineCurve2d, P2};
use crate::error::CadError;
use std::collections::{HashMap, HashSet};
use std::f64::consts::FRAC_PI_4;

/// Largest angular step (rad) whose chord on a circle of `radius` deviates from the arc
/// by at most `tolerance` (sagitta `r(1 − cos(Δ/2)) ≤ tol`), capped at π/4 so that every
/// circle gets at least eight chords.
///
/// # Example
/// ```
/// use mesometry_cad::tessellate::arc_max_step;
/// let d = arc_max_step(100.0, 0.05);
/// assert!((100.0 * (1.0 - (d / 2.0).cos()) - 0.05).abs() < 1e-12);
/// ```
pub fn arc_max_step(radius: f64, tolerance: f64) -> f64 {
    if radius.is_nan() || radius <= 0.0 || tolerance >= radius {
        return FRAC_PI_4;
    }
    (2.0 * (1.0 - tolerance / radius).acos()).min(FRAC_PI_4)
}

/// Number of chords (≥ 1) that keeps an arc of angular `span` (rad) on a circle of
/// `radius` within `tolerance`.
pub fn arc_segment_count(radius: f64, span: f64, tolerance: f64) -> usize {
    let n = (span.abs() / arc_max_step(radius, tolerance)).ceil();
    if n.is_finite() {
        (n as usize).max(1)
    } else {
        1
    }
}

/// Distance from `p` to the segment `a–b`.
pub fn point_segment_distance(p: P2, a: P2, b: P2) -> f64 {
    let e = sub(b, a);
    let l2 = dot(e, e);
    let t = if l2 > 0.0 { (dot(sub(p, a), e) / l2).clamp(0.0, 1.0) } else { 0.0 };
    dist(p, [a[0] + t * e[0], a[1] + t * e[1]])
}

/// Parameters (ascending, both ends included) of a polyline through the spline curve
/// whose chords stay within `tolerance` of it: every knot span is bisected until the
/// curve's distance from each chord, sampled at 15 interior points, is ≤ `tolerance`
/// and the tangent turns by less than π/8 across the chord (which keeps the sampled
/// maximum representative).
pub fn spline_parameters(curve: &SplineCurve2d, tolerance: f64) -> Vec<f64> {
    let [a, b] = curve.domain();
    let mut breaks = vec![a];
    breaks.extend(curve.interior_knots());
    breaks.push(b);
    let mut out = vec![a];
    for w in breaks.windows(2) {
        subdivide(curve, w[0], w[1], tolerance, 0, &mut out);
    }
    out
}

fn subdivide(c: &SplineCurve2d, t0: f64, t1: f64, tol: f64, depth: u32, out: &mut Vec<f64>) {
    let (p0, p1) = (c.point(t0), c.point(t1));
    let mut ok = depth >= 40;
    if !ok {
        const SAMPLES: usize = 15;
        let dev = (1..=SAMPLES)
            .map(|k| {
                let t = t0 + (t1 - t0) * k as f64 / (SAMPLES + 1) as f64;
                point_segment_distance(c.point(t), p0, p1)
            })
            .fold(0.0f64, f64::max);
        let d0 = c.derivatives(t0, 1)[1];
        let d1 = c.derivatives(t1, 1)[1];
        let turn = cross(d0, d1).atan2(dot(d0, d1)).abs();
        ok = dev <= tol && turn < std::f64::consts::FRAC_PI_8;
    }
    if ok {
        out.push(t1);
    } else {
        let m = 0.5 * (t0 + t1);
        subdivide(c, t0, m, tol, depth + 1, out);
        subdivide(c, m, t1, tol, depth + 1, out);
    }
}

/// Twice the signed area of a closed polygon (positive counter-clockwise).
pub fn polygon_signed_area(points: &[P2]) -> f64 {
    let n = points.len();
    if n < 3 {
        return 0.0;
    }
    // About the first vertex, to limit cancellation far from the origin.
    let o = points[0];
    (1..n - 1).map(|i| cross(sub(points[i], o), sub(points[i + 1], o))).sum::<f64>() * 0.5
}

/// Whether `q` is inside the closed polygon (crossing number, half-open in y).
pub fn point_in_polygon(q: P2, poly: &[P2]) -> bool {
    let n = poly.len();
    let mut inside = false;
    for i in 0..n {
        let (a, b) = (poly[i], poly[(i + 1) % n]);
        if (a[1] > q[1]) != (b[1] > q[1]) {
            let x = a[0] + (q[1] - a[1]) / (b[1] - a[1]) * (b[0] - a[0]);
            if x > q[0] {
                inside = !inside;
            }
        }
    }
    inside
}

/// Orientation of `c` relative to the directed line `a → b`, with values within
/// `eps` treated as collinear: +1 left, −1 right, 0 collinear.
fn orient(a: P2, b: P2, c: P2, eps: f64) -> i8 {
    let o = cross(sub(b, a), sub(c, a));
    if o > eps {
        1
    } else if o < -eps {
        -1
    } else {
        0
    }
}

/// Whether closed segments `a–b` and `c–d` intersect or touch; `eps` is the
/// collinearity tolerance on the cross products (µm²).
pub fn segments_intersect(a: P2, b: P2, c: P2, d: P2, eps: f64) -> bool {
    let (o1, o2, o3, o4) = (orient(a, b, c, eps), orient(a, b, d, eps), orient(c, d, a, eps), orient(c, d, b, eps));
    if o1 * o2 < 0 && o3 * o4 < 0 {
        return true;
    }
    let on = |p: P2, q: P2, r: P2| {
        // r collinear with p–q: inside its bounding box?
        r[0] >= p[0].min(q[0]) - 1e-300
            && r[0] <= p[0].max(q[0]) + 1e-300
            && r[1] >= p[1].min(q[1]) - 1e-300
            && r[1] <= p[1].max(q[1]) + 1e-300
    };
    (o1 == 0 && on(a, b, c)) || (o2 == 0 && on(a, b, d)) || (o3 == 0 && on(c, d, a)) || (o4 == 0 && on(c, d, b))
}

/// A crossing found by [`find_crossing`]: `(ring_a, segment_a, ring_b, segment_b)`.
pub type Crossing = (usize, usize, usize, usize);

/// The first pair of segments of the closed polylines `rings` that intersect, other than
/// consecutive segments of one ring (which share their common vertex). Sort-and-sweep on
/// x, so about `O(n log n)` for well-separated outlines. `eps` as in
/// [`segments_intersect`].
pub fn find_crossing(rings: &[Vec<P2>], eps: f64) -> Option<Crossing> {
    struct Seg {
        ring: usize,
        idx: usize,
        a: P2,
        b: P2,
        xmin: f64,
        xmax: f64,
    }
    let mut segs: Vec<Seg> = Vec::new();
    for (r, ring) in rings.iter().enumerate() {
        let n = ring.len();
        for i in 0..n {
            let (a, b) = (ring[i], ring[(i + 1) % n]);
            segs.push(Seg { ring: r, idx: i, a, b, xmin: a[0].min(b[0]), xmax: a[0].max(b[0]) });
        }
    }
    segs.sort_by(|s, t| s.xmin.total_cmp(&t.xmin));
    let slack = eps.sqrt();
    let mut active: Vec<usize> = Vec::new();
    for i in 0..segs.len() {
        let s = &segs[i];
        active.retain(|&j| segs[j].xmax >= s.xmin - slack);
        for &j in &active {
            let t = &segs[j];
            if s.ring == t.ring {
                let n = rings[s.ring].len();
                if (s.idx + 1) % n == t.idx || (t.idx + 1) % n == s.idx {
                    continue;
                }
            }
            if s.a[1].min(s.b[1]) > t.a[1].max(t.b[1]) + slack || t.a[1].min(t.b[1]) > s.a[1].max(s.b[1]) + slack {
                continue;
            }
            if segments_intersect(s.a, s.b, t.a, t.b, eps) {
                return Some((t.ring, t.idx, s.ring, s.idx));
            }
        }
        active.push(i);
    }
    None
}

/// Triangulates a polygon with holes. `points` holds every vertex; `rings[0]` is the
/// outer boundary and `rings[1..]` the holes, each a closed cycle of indices into
/// `points` (orientation free). Returns counter-clockwise triangles (indices into
/// `points`) that use *every* ring vertex, so the triangulation shares its boundary
/// edges exactly with the rings: ear clipping (`earcutr`) drops collinear vertices,
/// and each dropped chain is restored by fanning the triangle on the shortcut edge.
/// Errors when the triangulation fails or its area differs from the polygon's.
///
/// # Example
/// ```
/// use mesometry_cad::tessellate::triangulate_with_holes;
/// // Square with a collinear midpoint on its bottom side.
/// let pts = [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
/// let tris = triangulate_with_holes(&pts, &[vec![0, 1, 2, 3, 4]]).unwrap();
/// assert_eq!(tris.len(), 3);
/// ```
pub fn triangulate_with_holes(points: &[P2], rings: &[Vec<u32>]) -> Result<Vec<[u32; 3]>, CadError> {
    let fail = |m: &str| CadError::InvalidProfile(format!("cannot triangulate a planar face: {m}"));
    if rings.is_empty() || rings.iter().any(|r| r.len() < 3) {
        return Err(fail("a ring has fewer than three vertices"));
    }
    if rings.iter().flatten().any(|&i| i as usize >= points.len()) {
        return Err(fail("ring index out of range"));
    }
    // Work relative to the outer ring's first vertex to keep coordinates small.
    let o = points[rings[0][0] as usize];
    let mut flat = Vec::new();
    let mut global = Vec::new();
    let mut hole_starts = Vec::new();
    for (k, ring) in rings.iter().enumerate() {
        if k > 0 {
            hole_starts.push(global.len());
        }
        for &i in ring {
            let p = points[i as usize];
            flat.push(p[0] - o[0]);
            flat.push(p[1] - o[1]);
            global.push(i);
        }
    }
    let idx = earcutr::earcut(&flat, &hole_starts, 2).map_err(|e| fail(&e.to_string()))?;
    // Drop repeated-index and collinear (zero-area) triangles, which ear clipping emits
    // where bridges to holes run along collinear vertices; orient the rest CCW.
    let mut tris: Vec<[u32; 3]> = idx
        .chunks_exact(3)
        .map(|c| [global[c[0]], global[c[1]], global[c[2]]])
        .filter(|&t| {
            let (a, b, c) = (points[t[0] as usize], points[t[1] as usize], points[t[2] as usize]);
            let l2 = dot(sub(b, a), sub(b, a)).max(dot(sub(c, b), sub(c, b))).max(dot(sub(a, c), sub(a, c)));
            t[0] != t[1] && t[1] != t[2] && t[0] != t[2] && tri_area2(points, t).abs() > 1e-12 * l2
        })
        .map(|t| if tri_area2(points, t) < 0.0 { [t[0], t[2], t[1]] } else { t })
        .collect();

    // next[v] along each ring in the direction a CCW triangulation traverses it: outer
    // counter-clockwise, holes clockwise.
    let mut next: HashMap<u32, u32> = HashMap::new();
    for (k, ring) in rings.iter().enumerate() {
        let pts: Vec<P2> = ring.iter().map(|&i| points[i as usize]).collect();
        let ccw = polygon_signed_area(&pts) > 0.0;
        let forward = if k == 0 { ccw } else { !ccw };
        let n = ring.len();
        for i in 0..n {
            let (a, b) = (ring[i], ring[(i + 1) % n]);
            if forward {
                next.insert(a, b);
            } else {
                next.insert(b, a);
            }
        }
    }
    let all: Vec<u32> = rings.iter().flatten().copied().collect();
    // Repair T-junctions: a triangulation edge used once that is not a ring edge has
    // vertices lying on it (skipped collinear ring vertices, or the far side of a
    // dropped zero-area triangle); fan the triangle on it through them.
    for round in 0..=8 {
        if round == 8 {
            return Err(fail("T-junction repair does not converge"));
        }
        let directed: HashSet<(u32, u32)> =
            tris.iter().flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])]).collect();
        let mut shortcut: HashMap<(u32, u32), Vec<u32>> = HashMap::new();
        let mut unmatched = 0usize;
        for &(a, b) in &directed {
            if directed.contains(&(b, a)) || next.get(&a) == Some(&b) {
                continue;
            }
            let (pa, pb) = (points[a as usize], points[b as usize]);
            let e = sub(pb, pa);
            let l2 = dot(e, e);
            let mut on: Vec<(f64, u32)> = all
                .iter()
                .filter(|&&v| v != a && v != b)
                .filter_map(|&v| {
                    let q = sub(points[v as usize], pa);
                    let s = dot(q, e) / l2;
                    (s > 1e-12 && s < 1.0 - 1e-12 && cross(e, q).abs() <= 1e-9 * l2).then_some((s, v))
                })
                .collect();
            if on.is_empty() {
                // Its partner may appear once another edge has been split.
                unmatched += 1;
                continue;
            }
            on.sort_by(|x, y| x.0.total_cmp(&y.0));
            on.dedup_by_key(|x| x.1);
            shortcut.insert((a, b), on.into_iter().map(|x| x.1).collect());
        }
        if shortcut.is_empty() {
            if unmatched > 0 {
                return Err(fail("the triangulation leaves a gap along its boundary"));
            }
            break;
        }
        let mut out = Vec::with_capacity(tris.len() + shortcut.len());
        for t in tris {
            let hit = (0..3).find_map(|r| shortcut.get(&(t[r], t[(r + 1) % 3])).map(|c| (r, c)));
            match hit {
                Some((r, c)) => {
                    let (a, b, k) = (t[r], t[(r + 1) % 3], t[(r + 2) % 3]);
                    let mut prev = a;
                    for &x in c.iter().chain(std::iter::once(&b)) {
                        out.push([prev, x, k]);
                        prev = x;
                    }
                }
                None => out.push(t),
            }
        }
        tris = out;
    }
    // Area check against the shoelace area of the rings.
    let ring_area = |r: &Vec<u32>| polygon_signed_area(&r.iter().map(|&i| points[i as usize]).collect::<Vec<_>>()).abs();
    let expect = ring_area(&rings[0]) - rings[1..].iter().map(ring_area).sum::<f64>();
    let got: f64 = tris.iter().map(|&t| 0.5 * tri_area2(points, t)).sum();
    if (got - expect).abs() > 1e-9 * ring_area(&rings[0]).max(f64::MIN_POSITIVE) {
        return Err(fail(&format!("triangle area {got} differs from polygon area {expect}")));
    }
    if tris.iter().any(|&t| tri_area2(points, t) < 0.0) {
        return Err(fail("a triangle is inverted"));
    }
    Ok(tris)
}

fn tri_area2(points: &[P2], t: [u32; 3]) -> f64 {
    let (a, b, c) = (points[t[0] as usize], points[t[1] as usize], points[t[2] as usize]);
    cross(sub(b, a), sub(c, a))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_with_hole_and_collinear_points_is_fully_used() {
        // Outer square with collinear midpoints on every side, square hole.
        let mut pts = Vec::new();
        for k in 0..8 {
            let a = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [2.0, 1.0], [2.0, 2.0], [1.0, 2.0], [0.0, 2.0], [0.0, 1.0]];
            pts.push(a[k]);
        }
        pts.extend([[0.5, 0.5], [0.5, 1.5], [1.5, 1.5], [1.5, 0.5]]);
        let rings = vec![(0..8).collect::<Vec<u32>>(), vec![8, 9, 10, 11]];
        let tris = triangulate_with_holes(&pts, &rings).unwrap();
        let used: HashSet<u32> = tris.iter().flatten().copied().collect();
        assert_eq!(used.len(), 12);
        let area: f64 = tris.iter().map(|&t| 0.5 * tri_area2(&pts, t)).sum();
        assert!((area - 3.0).abs() < 1e-12);
    }

    #[test]
    fn crossing_detection() {
        let a = vec![[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]];
        let b = vec![[1.0, 1.0], [3.0, 1.0], [3.0, 3.0], [1.0, 3.0]];
        let c = vec![[0.5, 0.5], [1.5, 0.5], [1.5, 1.5], [0.5, 1.5]];
        assert!(find_crossing(&[a.clone(), b], 1e-18).is_some());
        assert!(find_crossing(&[a.clone(), c], 1e-18).is_none());
        let bow = vec![[0.0, 0.0], [2.0, 2.0], [2.0, 0.0], [0.0, 2.0]];
        assert!(find_crossing(&[bow], 1e-18).is_some());
    }
}
