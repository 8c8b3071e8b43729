//! The reader-independent result: closed loops of exact lines and arcs in µm, each with
//! its layer and the record or entity it came from.
use crate::geom::{dist, ends, reversed};
use mesometry_cad::ProfileSegment;

/// One closed loop of a mask layer, in µm.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MaskLoop {
    /// The layer: a DXF layer name, or a GDSII `layer/datatype`.
    pub layer: String,
    /// Where it came from: `LWPOLYLINE 2F`, `LINE 30 … ARC 34`, `BOUNDARY at byte 512` …
    pub source: String,
    /// The DXF block it was inserted from (innermost), if any.
    pub block: Option<String>,
    /// The edges in order; each starts where the previous one ends.
    pub edges: Vec<ProfileSegment>,
}

/// What a reader found, for reports.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ReadReport {
    /// µm per file unit (DXF drawing unit or GDSII database unit) that was applied.
    pub unit_um: f64,
    /// Where the unit came from: `$INSUNITS = 13 (µm)`, `UNITS record`, `override`.
    pub unit_source: String,
    /// Polygons or entities read, after flattening the hierarchy.
    pub elements: usize,
    /// Cell or block placements flattened (an AREF of 3 × 2 counts 6).
    pub placements: usize,
    /// GDSII: arcs recovered from vertex runs (see [`crate::gds::ArcRecovery`]).
    pub arcs_recovered: usize,
    /// GDSII: polygons of the selected layers before uniting them.
    pub polygons_before_union: usize,
}

/// A mask layout read from a file: its loops in µm.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct MaskLayout {
    /// The file.
    pub path: String,
    /// The loops, all layers.
    pub loops: Vec<MaskLoop>,
    /// What was read.
    pub report: ReadReport,
}

impl MaskLayout {
    /// The distinct layer names, in order of first appearance.
    pub fn layers(&self) -> Vec<String> {
        let mut v: Vec<String> = Vec::new();
        for l in &self.loops {
            if !v.contains(&l.layer) {
                v.push(l.layer.clone());
            }
        }
        v
    }
}

/// An open piece to be chained: its segments, and the entity it came from.
#[derive(Debug, Clone)]
pub(crate) struct Piece {
    pub segments: Vec<ProfileSegment>,
    pub source: String,
}

/// Why chaining failed: the loop cannot be closed.
#[derive(Debug, Clone)]
pub(crate) struct OpenChain {
    /// The entity at the dangling end.
    pub source: String,
    /// The dangling end (µm).
    pub at: [f64; 2],
    /// The nearest free end of another piece and its distance, if any.
    pub nearest: Option<(String, [f64; 2], f64)>,
    /// The start of the chain.
    pub chain_start: [f64; 2],
}

/// Appends `seg` to `out`, closing a gap of up to the chain tolerance: a line end is
/// moved onto the neighbouring arc's end (a line stays a line); between two arcs a short
/// line bridges the gap unless it is below `snap` (rounding only), so that the loop is
/// exactly closed as the extruder requires without bending an arc.
pub(crate) fn join(out: &mut Vec<ProfileSegment>, mut seg: ProfileSegment, snap: f64) {
    if let Some(prev) = out.last_mut() {
        let e = ends(prev).1;
        let s = ends(&seg).0;
        let gap = dist(e, s);
        if gap > 0.0 {
            if let ProfileSegment::Line { to, .. } = prev {
                *to = s;
            } else if let ProfileSegment::Line { from, .. } = &mut seg {
                *from = e;
            } else if gap > snap {
                out.push(ProfileSegment::Line { from: e, to: s });
            }
        }
    }
    out.push(seg);
}

/// Closes a loop: the gap between the last end and the first start, as in [`join`].
pub(crate) fn close(out: &mut Vec<ProfileSegment>, snap: f64) {
    if out.is_empty() {
        return;
    }
    let first = out[0].clone();
    let e = ends(out.last().expect("non-empty")).1;
    let s = ends(&first).0;
    let gap = dist(e, s);
    if gap == 0.0 {
        return;
    }
    let n = out.len();
    if let ProfileSegment::Line { to, .. } = &mut out[n - 1] {
        *to = s;
    } else if let ProfileSegment::Line { from, .. } = &mut out[0] {
        *from = e;
    } else if gap > snap {
        out.push(ProfileSegment::Line { from: e, to: s });
    }
}

/// Chains open pieces into closed loops: from the first unused piece, repeatedly the
/// piece with an end nearest the chain's end (within `tol` µm, reversed if needed), until
/// the chain's end is within `tol` of its start. Returns the loops with the sources of
/// their pieces.
pub(crate) fn chain(mut pieces: Vec<Piece>, tol: f64, snap: f64) -> Result<Vec<(Vec<ProfileSegment>, String)>, OpenChain> {
    let mut used = vec![false; pieces.len()];
    let mut loops = Vec::new();
    for first in 0..pieces.len() {
        if used[first] {
            continue;
        }
        used[first] = true;
        let mut segs: Vec<ProfileSegment> = Vec::new();
        for s in std::mem::take(&mut pieces[first].segments) {
            join(&mut segs, s, snap);
        }
        let mut sources = vec![pieces[first].source.clone()];
        let start = ends(&segs[0]).0;
        let mut last_source = pieces[first].source.clone();
        loop {
            let end = ends(segs.last().expect("non-empty")).1;
            // The nearest free end among the unused pieces.
            let mut best: Option<(usize, bool, f64)> = None;
            for (i, p) in pieces.iter().enumerate() {
                if used[i] {
                    continue;
                }
                let (a, _) = ends(&p.segments[0]);
                let (_, b) = ends(&p.segments[p.segments.len() - 1]);
                for (rev, q) in [(false, a), (true, b)] {
                    let d = dist(end, q);
                    if best.is_none_or(|(_, _, bd)| d < bd) {
                        best = Some((i, rev, d));
                    }
                }
            }
            let closes = dist(end, start) <= tol;
            match best {
                // A closing gap no longer than the best continuation closes the loop.
                _ if closes && best.is_none_or(|(_, _, d)| dist(end, start) <= d) => break,
                Some((i, rev, d)) if d <= tol => {
                    used[i] = true;
                    let mut add = std::mem::take(&mut pieces[i].segments);
                    if rev {
                        add = add.iter().rev().map(reversed).collect();
                    }
                    for s in add {
                        join(&mut segs, s, snap);
                    }
                    last_source = pieces[i].source.clone();
                    sources.push(last_source.clone());
                }
                _ => {
                    let nearest = best.map(|(i, rev, d)| {
                        let p = &pieces[i];
                        let q = if rev { ends(&p.segments[p.segments.len() - 1]).1 } else { ends(&p.segments[0]).0 };
                        (p.source.clone(), q, d)
                    });
                    return Err(OpenChain { source: last_source, at: end, nearest, chain_start: start });
                }
            }
        }
        close(&mut segs, snap);
        let label = if sources.len() <= 4 {
            sources.join(" + ")
        } else {
            format!("{} + … + {} ({} entities)", sources[0], sources[sources.len() - 1], sources.len())
        };
        loops.push((segs, label));
    }
    Ok(loops)
}
