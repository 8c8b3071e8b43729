//! Product structure of a STEP file: which solids and shells the file places where.
//!
//! A STEP file is a graph of representations (`SHAPE_REPRESENTATION`,
//! `ADVANCED_BREP_SHAPE_REPRESENTATION`, …), each a list of items in its own coordinate
//! system. Items that carry faces are solids (`MANIFOLD_SOLID_BREP`, `BREP_WITH_VOIDS`,
//! `FACETED_BREP`) and surface models (`SHELL_BASED_SURFACE_MODEL`). Representations are
//! placed in one another by
//!
//! * `(REPRESENTATION_RELATIONSHIP(…, rep_1, rep_2) REPRESENTATION_RELATIONSHIP_WITH_TRANSFORMATION(t) …)`
//!   with `t` an `ITEM_DEFINED_TRANSFORMATION(…, item_1, item_2)` (item_i a placement in
//!   rep_i's space) — the product structure's link, tied to a `NEXT_ASSEMBLY_USAGE_OCCURRENCE`
//!   by a `CONTEXT_DEPENDENT_SHAPE_REPRESENTATION`. ISO 10303-43 makes rep_1 the placed
//!   (child) one, but writers differ (SolidWorks writes the assembly first), so the
//!   occurrence's relating product decides which is the parent when it is known;
//! * `MAPPED_ITEM(…, REPRESENTATION_MAP(origin, rep), target)`: rep placed with its
//!   `origin` on `target` in the representation that lists the mapped item;
//! * a relationship without transformation (`SHAPE_REPRESENTATION_RELATIONSHIP`), or two
//!   representations listing the same solid: the same coordinate space. Such
//!   representations are merged into one *group* first.
//!
//! Every group is placed at each placement of each of its parents (the identity for a
//! group no one places), so a part used many times is instanced at each of its uses,
//! nested to any depth. Placements must be rigid (`AXIS2_PLACEMENT_3D` pairs; a
//! `CARTESIAN_TRANSFORMATION_OPERATOR_3D` is accepted when its scale is 1 and its axes
//! are a proper rotation); a scaled or mirrored one is refused, naming the entity.
use crate::step::{as_list, as_real, as_ref, as_str, params, placement3d, Ast};
use mesometry_core::{Point3, Vector3};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion};
use std::collections::{BTreeMap, HashMap, HashSet};

/// Most solid instances a file may expand to: far beyond any assembly mesometry measures,
/// far below what would exhaust memory when a nested structure multiplies.
pub(crate) const MAX_INSTANCES: usize = 100_000;
/// Deepest nesting of placed representations accepted (a real assembly is < 10 deep).
const MAX_DEPTH: usize = 64;

/// One solid (or surface model, or loose shell) at one placement.
#[derive(Debug, Clone)]
pub(crate) struct SolidInstance {
    /// The item carrying the shells (`#id`), or the shell itself when no item refers to it.
    pub item: u64,
    /// Its entity type (`MANIFOLD_SOLID_BREP`, `BREP_WITH_VOIDS`, `CLOSED_SHELL` …).
    pub kind: String,
    /// Its shells (`CLOSED_SHELL` / `OPEN_SHELL` ids) and whether each is a void.
    pub shells: Vec<(u64, bool)>,
    /// From the item's coordinates to the model's (file length units).
    pub placement: Isometry3<f64>,
    /// Product names from the root down to the item's own product.
    pub path: Vec<String>,
}

/// What [`structure`] finds.
#[derive(Debug, Clone, Default)]
pub(crate) struct Structure {
    /// Every instance, in a stable order (groups by entity id, placements in file order).
    pub instances: Vec<SolidInstance>,
    /// Products of the file (names), in file order.
    pub products: Vec<String>,
    /// Items of representations that carry no faces and are left out (curves, points,
    /// annotations …): `#id TYPE`, per type with its count.
    pub skipped: BTreeMap<String, usize>,
}

/// Items that carry no faces but are no reason for concern: placements and styling.
fn is_auxiliary(kind: &str) -> bool {
    matches!(kind, "AXIS2_PLACEMENT_3D" | "AXIS2_PLACEMENT_2D" | "AXIS1_PLACEMENT")
}

/// The frame of an `AXIS2_PLACEMENT_3D` as an isometry (file units).
fn frame(ast: &Ast, id: u64) -> Result<Isometry3<f64>, String> {
    let (o, z, x) = placement3d(ast, id).ok_or_else(|| format!("#{id} {} is not an AXIS2_PLACEMENT_3D", ast.name(id)))?;
    iso_of(o, z, x).ok_or_else(|| format!("AXIS2_PLACEMENT_3D #{id}: its axis and reference direction make no frame"))
}

fn iso_of(o: Point3, z: Vector3, x: Vector3) -> Option<Isometry3<f64>> {
    let z = z.try_normalize(1e-300)?;
    let x = (x - z * x.dot(&z)).try_normalize(1e-12)?;
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Some(Isometry3::from_parts(Translation3::from(o.coords), UnitQuaternion::from_rotation_matrix(&r)))
}

/// A rigid `CARTESIAN_TRANSFORMATION_OPERATOR_3D` (name, axis1, axis2, local_origin,
/// scale, axis3); ISO 10303-42's defaults for missing axes.
fn operator(ast: &Ast, id: u64) -> Result<Isometry3<f64>, String> {
    let name = ast.name(id);
    let r = ast
        .record(id, Some("CARTESIAN_TRANSFORMATION_OPERATOR_3D"))
        .or_else(|| ast.record(id, Some("CARTESIAN_TRANSFORMATION_OPERATOR")))
        .ok_or_else(|| format!("#{id} {name} is not a supported transformation"))?;
    let p = params(r);
    // Complex instances spread the attributes over records; only the simple form is read.
    let off = if p.len() >= 6 { p.len() - 5 } else { return Err(format!("#{id} {name}: not the simple 3-D operator form")) };
    let dir = |k: usize| -> Result<Option<Vector3>, String> {
        match p.get(off + k).and_then(as_ref) {
            None => Ok(None),
            Some(d) => {
                let r = ast.record(d, Some("DIRECTION")).ok_or_else(|| format!("#{id} {name}: #{d} is not a DIRECTION"))?;
                let c: Option<Vec<f64>> = params(r).get(1).and_then(as_list).map(|l| l.iter().filter_map(as_real).collect());
                match c {
                    Some(c) if c.len() == 3 => Ok(Some(Vector3::new(c[0], c[1], c[2]))),
                    _ => Err(format!("#{id} {name}: DIRECTION #{d} is not 3-D")),
                }
            }
        }
    };
    let (a1, a2, a3) = (dir(0)?, dir(1)?, dir(4)?);
    let scale = p.get(off + 3).and_then(as_real).unwrap_or(1.0);
    if (scale - 1.0).abs() > 1e-9 {
        return Err(format!("#{id} {name} scales by {scale}; only rigid placements are supported"));
    }
    let origin = match p.get(off + 2).and_then(as_ref) {
        Some(o) => {
            let r = ast.record(o, Some("CARTESIAN_POINT")).ok_or_else(|| format!("#{id} {name}: #{o} is not a CARTESIAN_POINT"))?;
            let c: Vec<f64> = params(r).get(1).and_then(as_list).map(|l| l.iter().filter_map(as_real).collect()).unwrap_or_default();
            if c.len() != 3 {
                return Err(format!("#{id} {name}: its origin #{o} is not 3-D"));
            }
            Point3::new(c[0], c[1], c[2])
        }
        None => Point3::origin(),
    };
    // ISO 10303-42 base_axis: u3 = axis3 or z; u1 from axis1 orthogonalised; u2 likewise.
    let u3 = a3.unwrap_or(Vector3::z()).try_normalize(1e-300).ok_or_else(|| format!("#{id} {name}: zero axis3"))?;
    let d1 = a1.unwrap_or(if u3.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() });
    let u1 = (d1 - u3 * d1.dot(&u3)).try_normalize(1e-12).ok_or_else(|| format!("#{id} {name}: axis1 is parallel to axis3"))?;
    let y = u3.cross(&u1);
    if let Some(a2) = a2 {
        if a2.dot(&y) < 0.0 {
            return Err(format!("#{id} {name} mirrors (a left-handed frame); only rigid placements are supported"));
        }
    }
    iso_of(origin, u3, u1).ok_or_else(|| format!("#{id} {name}: no frame"))
}

/// Union-find of representations.
struct Groups {
    parent: HashMap<u64, u64>,
}

impl Groups {
    fn find(&mut self, a: u64) -> u64 {
        let mut r = a;
        while let Some(&p) = self.parent.get(&r) {
            if p == r {
                break;
            }
            r = p;
        }
        // Path compression, iteratively.
        let mut x = a;
        while let Some(&p) = self.parent.get(&x) {
            if p == r {
                break;
            }
            self.parent.insert(x, r);
            x = p;
        }
        r
    }
    fn union(&mut self, a: u64, b: u64) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            // The smaller id represents the group: a stable choice.
            let (lo, hi) = (ra.min(rb), ra.max(rb));
            self.parent.insert(hi, lo);
        }
    }
}

/// A representation: its items (`(name, items, context)`, the items a list of references).
fn representation(ast: &Ast, id: u64) -> Option<Vec<u64>> {
    for r in ast.records.get(&id)? {
        if !(r.name == "REPRESENTATION" || r.name.ends_with("_REPRESENTATION")) {
            continue;
        }
        let p = params(r);
        if p.len() != 3 || as_str(&p[0]).is_none() || as_ref(&p[2]).is_none() {
            continue;
        }
        if let Some(items) = as_list(&p[1]) {
            return Some(items.iter().filter_map(as_ref).collect());
        }
    }
    None
}

/// The shells of a face-carrying item, or `None` when it carries none.
fn shells_of(ast: &Ast, item: u64) -> Option<(String, Vec<(u64, bool)>)> {
    let shell = |s: u64, void: bool| -> (u64, bool) {
        // ORIENTED_CLOSED_SHELL(name, *, shell, orientation): the shell itself; its
        // orientation is settled from the shell's own volume (see the import).
        match ast.record(s, Some("ORIENTED_CLOSED_SHELL")).or_else(|| ast.record(s, Some("ORIENTED_OPEN_SHELL"))) {
            Some(r) => (params(r).get(2).and_then(as_ref).unwrap_or(s), void),
            None => (s, void),
        }
    };
    for kind in ["MANIFOLD_SOLID_BREP", "BREP_WITH_VOIDS", "FACETED_BREP"] {
        if let Some(r) = ast.record(item, Some(kind)) {
            let p = params(r);
            let mut out: Vec<(u64, bool)> = p.get(1).and_then(as_ref).map(|s| shell(s, false)).into_iter().collect();
            if kind == "BREP_WITH_VOIDS" {
                out.extend(p.get(2).and_then(as_list).unwrap_or(&[]).iter().filter_map(as_ref).map(|s| shell(s, true)));
            }
            return Some((kind.to_string(), out));
        }
    }
    if let Some(r) = ast.record(item, Some("SHELL_BASED_SURFACE_MODEL")) {
        let out = params(r).get(1).and_then(as_list).unwrap_or(&[]).iter().filter_map(as_ref).map(|s| shell(s, false)).collect();
        return Some(("SHELL_BASED_SURFACE_MODEL".into(), out));
    }
    if ast.has(item, "CLOSED_SHELL") || ast.has(item, "OPEN_SHELL") {
        return Some((ast.name(item), vec![(item, false)]));
    }
    None
}

/// The product name behind a `PRODUCT_DEFINITION` (its product's name, or id).
fn product_of_definition(ast: &Ast, pd: u64) -> Option<String> {
    let pdr = ast.record(pd, Some("PRODUCT_DEFINITION")).or_else(|| ast.record(pd, None))?;
    let formation = params(pdr).get(2).and_then(as_ref)?;
    let f = ast.record(formation, None).or_else(|| ast.records.get(&formation)?.first().copied())?;
    let product = params(f).get(2).and_then(as_ref)?;
    let pr = ast.record(product, Some("PRODUCT"))?;
    let p = params(pr);
    let name = p.get(1).and_then(as_str).map(str::trim).filter(|s| !s.is_empty());
    let id = p.get(0).and_then(as_str).map(str::trim).filter(|s| !s.is_empty());
    Some(name.or(id).unwrap_or("product").to_string())
}

/// Items that would be faces of the model but cannot be read are refused rather than
/// skipped: a missing face is a silently wrong model. AP242 tessellated geometry, a bare
/// surface in a `GEOMETRIC_SET`, a face listed on its own that no shell holds.
fn refuse_lost_faces(ast: &Ast, it: u64, kind: &str, shell_faces: &HashSet<u64>) -> Result<(), String> {
    const TESSELLATED: [&str; 7] = [
        "TESSELLATED_SHELL",
        "TESSELLATED_SOLID",
        "TRIANGULATED_FACE",
        "COMPLEX_TRIANGULATED_FACE",
        "TRIANGULATED_SURFACE_SET",
        "COMPLEX_TRIANGULATED_SURFACE_SET",
        "TESSELLATED_SURFACE_SET",
    ];
    if TESSELLATED.contains(&kind) {
        return Err(format!("#{it} {kind}: AP242 tessellated geometry (mesh faces) is not supported"));
    }
    if kind == "ADVANCED_FACE" || kind == "FACE_SURFACE" {
        if !shell_faces.contains(&it) {
            return Err(format!("#{it} {kind} is a face of its own, outside any shell; such faces are not supported"));
        }
        return Ok(());
    }
    if kind == "GEOMETRIC_SET" || kind == "GEOMETRIC_CURVE_SET" {
        let r = ast.record(it, None).ok_or_else(|| format!("#{it} {kind}: not a simple entity"))?;
        for e in params(r).get(1).and_then(as_list).unwrap_or(&[]).iter().filter_map(as_ref) {
            let name = ast.name(e);
            let surface = name.split(' ').any(|n| n.ends_with("SURFACE") || n == "PLANE");
            if surface {
                return Err(format!("#{it} {kind} holds the bare surface #{e} {name}, a face without boundary; not supported"));
            }
        }
    }
    Ok(())
}

/// Finds every solid instance of the file; see the module docs. Errors name the entity.
pub(crate) fn structure(ast: &Ast, shell_ids: &[u64]) -> Result<Structure, String> {
    let mut ids: Vec<u64> = ast.records.keys().copied().collect();
    ids.sort_unstable();
    let mut groups = Groups { parent: HashMap::new() };
    let mut reps: BTreeMap<u64, Vec<u64>> = BTreeMap::new();
    for &id in &ids {
        if let Some(items) = representation(ast, id) {
            groups.parent.insert(id, id);
            reps.insert(id, items);
        }
    }
    // Representations listing the same face-carrying item share its coordinate space.
    let mut owner: HashMap<u64, u64> = HashMap::new();
    for (&rep, items) in &reps {
        for &it in items {
            if shells_of(ast, it).is_some() {
                if let Some(&other) = owner.get(&it) {
                    groups.union(rep, other);
                } else {
                    owner.insert(it, rep);
                }
            }
        }
    }
    // Products: the representation of each product definition (SHAPE_DEFINITION_REPRESENTATION
    // → PRODUCT_DEFINITION_SHAPE → PRODUCT_DEFINITION).
    let mut rep_product: HashMap<u64, String> = HashMap::new();
    let mut pd_reps: HashMap<u64, Vec<u64>> = HashMap::new();
    let mut products = Vec::new();
    for &id in &ids {
        if let Some(r) = ast.record(id, Some("PRODUCT")) {
            let p = params(r);
            let name = p.get(1).and_then(as_str).map(str::trim).filter(|s| !s.is_empty());
            products.push(name.or(p.get(0).and_then(as_str)).unwrap_or("").to_string());
        }
        let Some(r) = ast.record(id, Some("SHAPE_DEFINITION_REPRESENTATION")) else { continue };
        let p = params(r);
        let (Some(pds), Some(rep)) = (p.first().and_then(as_ref), p.get(1).and_then(as_ref)) else { continue };
        let Some(def) = ast.record(pds, Some("PRODUCT_DEFINITION_SHAPE")).and_then(|r| params(r).get(2).and_then(as_ref)) else {
            continue;
        };
        if !ast.has(def, "PRODUCT_DEFINITION") || !reps.contains_key(&rep) {
            continue;
        }
        pd_reps.entry(def).or_default().push(rep);
        if let Some(name) = product_of_definition(ast, def) {
            rep_product.entry(rep).or_insert(name);
        }
    }
    // Placements: (child rep, parent rep, transform from child to parent).
    let mut links: Vec<(u64, u64, Isometry3<f64>)> = Vec::new();
    // The occurrence (NAUO) of each relationship, from CONTEXT_DEPENDENT_SHAPE_REPRESENTATION.
    let mut occurrence: HashMap<u64, u64> = HashMap::new();
    for &id in &ids {
        let Some(r) = ast.record(id, Some("CONTEXT_DEPENDENT_SHAPE_REPRESENTATION")) else { continue };
        let p = params(r);
        let (Some(rel), Some(pds)) = (p.first().and_then(as_ref), p.get(1).and_then(as_ref)) else { continue };
        if let Some(nauo) = ast.record(pds, Some("PRODUCT_DEFINITION_SHAPE")).and_then(|r| params(r).get(2).and_then(as_ref)) {
            occurrence.insert(rel, nauo);
        }
    }
    let relationship = |id: u64| -> Option<(u64, u64)> {
        let rel = ast.record(id, Some("REPRESENTATION_RELATIONSHIP")).or_else(|| ast.record(id, Some("SHAPE_REPRESENTATION_RELATIONSHIP")))?;
        let p = params(rel);
        let (r1, r2) = (p.get(2).and_then(as_ref)?, p.get(3).and_then(as_ref)?);
        (reps.contains_key(&r1) && reps.contains_key(&r2)).then_some((r1, r2))
    };
    // Relationships without a transformation first: the same space.
    for &id in &ids {
        if let Some((r1, r2)) = relationship(id) {
            if !ast.has(id, "REPRESENTATION_RELATIONSHIP_WITH_TRANSFORMATION") {
                groups.union(r1, r2);
            }
        }
    }
    for &id in &ids {
        let Some((r1, r2)) = relationship(id) else { continue };
        let Some(wt) = ast.record(id, Some("REPRESENTATION_RELATIONSHIP_WITH_TRANSFORMATION")) else { continue };
        let t = params(wt).first().and_then(as_ref).ok_or_else(|| format!("#{id}: a relationship without its transformation"))?;
        // Which side is the parent: the occurrence's relating product, if known; rep_1 the
        // child otherwise (ISO 10303-43).
        let mut r1_parent = false;
        if let Some(&nauo) = occurrence.get(&id) {
            if let Some(relating) = ast.record(nauo, None).and_then(|r| params(r).get(3).and_then(as_ref)) {
                let parents: HashSet<u64> = pd_reps.get(&relating).into_iter().flatten().map(|&r| groups.find(r)).collect();
                let (g1, g2) = (groups.find(r1), groups.find(r2));
                r1_parent = parents.contains(&g1) && !parents.contains(&g2);
            }
        }
        let tr = if let Some(idt) = ast.record(t, Some("ITEM_DEFINED_TRANSFORMATION")) {
            let q = params(idt);
            let (Some(i1), Some(i2)) = (q.get(2).and_then(as_ref), q.get(3).and_then(as_ref)) else {
                return Err(format!("ITEM_DEFINED_TRANSFORMATION #{t} without its two items"));
            };
            let (f1, f2) = (frame(ast, i1).map_err(|e| format!("ITEM_DEFINED_TRANSFORMATION #{t}: {e}"))?, frame(ast, i2).map_err(|e| format!("ITEM_DEFINED_TRANSFORMATION #{t}: {e}"))?);
            // item_i lies in rep_i: the child's frame is put onto the parent's.
            if r1_parent {
                f1 * f2.inverse()
            } else {
                f2 * f1.inverse()
            }
        } else {
            let op = operator(ast, t).map_err(|e| format!("relationship #{id}: {e}"))?;
            if r1_parent {
                op.inverse()
            } else {
                op
            }
        };
        if r1_parent {
            links.push((r2, r1, tr));
        } else {
            links.push((r1, r2, tr));
        }
    }
    // MAPPED_ITEMs: the mapped representation placed into each representation listing it.
    for (&rep, items) in &reps {
        for &it in items {
            let Some(mi) = ast.record(it, Some("MAPPED_ITEM")) else { continue };
            let p = params(mi);
            let (Some(map), Some(target)) = (p.get(1).and_then(as_ref), p.get(2).and_then(as_ref)) else {
                return Err(format!("MAPPED_ITEM #{it} without its source or target"));
            };
            let m = ast.record(map, Some("REPRESENTATION_MAP")).ok_or_else(|| format!("MAPPED_ITEM #{it}: #{map} is not a REPRESENTATION_MAP"))?;
            let q = params(m);
            let (Some(origin), Some(child)) = (q.first().and_then(as_ref), q.get(1).and_then(as_ref)) else {
                return Err(format!("REPRESENTATION_MAP #{map} without its origin or representation"));
            };
            if !reps.contains_key(&child) {
                return Err(format!("REPRESENTATION_MAP #{map}: #{child} {} is not a representation", ast.name(child)));
            }
            let fo = frame(ast, origin).map_err(|e| format!("REPRESENTATION_MAP #{map}: {e}"))?;
            let ft = if ast.has(target, "AXIS2_PLACEMENT_3D") {
                frame(ast, target).map_err(|e| format!("MAPPED_ITEM #{it}: {e}"))?
            } else {
                operator(ast, target).map_err(|e| format!("MAPPED_ITEM #{it}: {e}"))?
            };
            links.push((child, rep, ft * fo.inverse()));
        }
    }
    // Group-level links; a link inside one group is the same space mapped onto itself (the
    // CATIA files map a representation onto its own origin): the identity or a contradiction.
    let mut parents_of: BTreeMap<u64, Vec<(u64, Isometry3<f64>)>> = BTreeMap::new();
    for (c, p, t) in links {
        let (gc, gp) = (groups.find(c), groups.find(p));
        if gc == gp {
            let moved = (t.translation.vector.norm(), t.rotation.angle());
            if moved.0 > 1e-9 * (1.0 + t.translation.vector.norm()) || moved.1 > 1e-9 {
                return Err(format!("representation #{c} is placed inside its own coordinate space with a non-identity placement"));
            }
            continue;
        }
        parents_of.entry(gc).or_default().push((gp, t));
    }
    let mut group_name: HashMap<u64, String> = HashMap::new();
    for (&rep, name) in &rep_product {
        let g = groups.find(rep);
        let e = group_name.entry(g).or_insert_with(|| name.clone());
        if rep < g {
            *e = name.clone();
        }
    }
    // Placements of each group: memoised, iterative over the depth with a guard.
    type Placed = Vec<(Isometry3<f64>, Vec<String>)>;
    fn placements(
        g: u64,
        parents_of: &BTreeMap<u64, Vec<(u64, Isometry3<f64>)>>,
        names: &HashMap<u64, String>,
        memo: &mut HashMap<u64, Placed>,
        stack: &mut Vec<u64>,
    ) -> Result<Placed, String> {
        if let Some(p) = memo.get(&g) {
            return Ok(p.clone());
        }
        if stack.contains(&g) {
            return Err(format!("representation #{g} is placed inside itself (a cycle of placements)"));
        }
        if stack.len() >= MAX_DEPTH {
            return Err(format!("placements nest deeper than {MAX_DEPTH} levels at representation #{g}"));
        }
        let own = names.get(&g).cloned();
        let mut out: Placed = Vec::new();
        match parents_of.get(&g) {
            None => out.push((Isometry3::identity(), own.into_iter().collect())),
            Some(ps) => {
                stack.push(g);
                for (p, t) in ps {
                    for (pt, path) in placements(*p, parents_of, names, memo, stack)? {
                        let mut path = path.clone();
                        path.extend(own.clone());
                        out.push((pt * t, path));
                        if out.len() > MAX_INSTANCES {
                            return Err(format!("representation #{g} is placed more than {MAX_INSTANCES} times"));
                        }
                    }
                }
                stack.pop();
            }
        }
        memo.insert(g, out.clone());
        Ok(out)
    }
    let mut memo = HashMap::new();
    let mut st = Structure { products, ..Default::default() };
    let mut placed_items: HashSet<u64> = HashSet::new();
    // Items of each group, once each.
    let mut group_items: BTreeMap<u64, Vec<u64>> = BTreeMap::new();
    for (&rep, items) in &reps {
        let g = groups.find(rep);
        for &it in items {
            let e = group_items.entry(g).or_default();
            if !e.contains(&it) {
                e.push(it);
            }
        }
    }
    // Faces of the file's shells (through ORIENTED_FACEs): a face listed as an item of its
    // own is only skipped if a shell holds it too.
    let mut shell_faces: HashSet<u64> = HashSet::new();
    for &s in shell_ids {
        for r in ast.records.get(&s).into_iter().flatten() {
            for f in params(r).get(1).and_then(as_list).unwrap_or(&[]).iter().filter_map(as_ref) {
                shell_faces.insert(f);
                if let Some(o) = ast.record(f, Some("ORIENTED_FACE")) {
                    shell_faces.extend(params(o).get(2).and_then(as_ref));
                }
            }
        }
    }
    for (&g, items) in &group_items {
        for &it in items {
            let kind = ast.name(it);
            let Some((kind, shells)) = shells_of(ast, it) else {
                if !is_auxiliary(&kind) && !ast.has(it, "MAPPED_ITEM") {
                    refuse_lost_faces(ast, it, &kind, &shell_faces)?;
                    *st.skipped.entry(kind).or_insert(0) += 1;
                }
                continue;
            };
            placed_items.insert(it);
            for (pl, path) in placements(g, &parents_of, &group_name, &mut memo, &mut Vec::new())? {
                st.instances.push(SolidInstance { item: it, kind: kind.clone(), shells: shells.clone(), placement: pl, path });
                if st.instances.len() > MAX_INSTANCES {
                    return Err(format!("the file places more than {MAX_INSTANCES} solids"));
                }
            }
        }
    }
    // Solids and shells no representation lists (files from writers that stop at the
    // B-rep): at their own coordinates.
    let mut covered: HashSet<u64> = st.instances.iter().flat_map(|i| i.shells.iter().map(|s| s.0)).collect();
    for &id in &ids {
        if placed_items.contains(&id) || ast.has(id, "CLOSED_SHELL") || ast.has(id, "OPEN_SHELL") {
            continue;
        }
        if let Some((kind, shells)) = shells_of(ast, id) {
            if shells.iter().all(|s| covered.contains(&s.0)) {
                continue;
            }
            covered.extend(shells.iter().map(|s| s.0));
            st.instances.push(SolidInstance { item: id, kind, shells, placement: Isometry3::identity(), path: Vec::new() });
        }
    }
    for &s in shell_ids {
        if !covered.contains(&s) {
            st.instances.push(SolidInstance {
                item: s,
                kind: ast.name(s),
                shells: vec![(s, false)],
                placement: Isometry3::identity(),
                path: Vec::new(),
            });
        }
    }
    Ok(st)
}

/// `p` moved rigidly by `iso`.
fn moved_placement(p: &mesometry_core::Placement, iso: &Isometry3<f64>) -> Result<mesometry_core::Placement, String> {
    mesometry_core::Placement::try_new(iso * p.origin, iso.rotation * p.axis, iso.rotation * p.ref_direction).map_err(|e| e.to_string())
}

/// A face moved rigidly by `iso` (µm): the surface's placement or control points moved,
/// the trim — in the surface's own (u, v) — unchanged, as a rigid motion keeps the
/// parametrisation.
pub(crate) fn moved_face(f: &mesometry_core::Face, iso: &Isometry3<f64>) -> Result<mesometry_core::Face, String> {
    use mesometry_core::{Cone, Cylinder, NurbsSurface, Plane, Sphere, SurfaceGeometry as S, Torus};
    let surface = match &f.surface {
        S::Plane(p) => S::Plane(Plane { placement: moved_placement(&p.placement, iso)?, ..p.clone() }),
        S::Cylinder(c) => S::Cylinder(Cylinder { placement: moved_placement(&c.placement, iso)?, ..c.clone() }),
        S::Cone(c) => S::Cone(Cone { placement: moved_placement(&c.placement, iso)?, ..c.clone() }),
        S::Sphere(s) => S::Sphere(Sphere { placement: moved_placement(&s.placement, iso)?, ..s.clone() }),
        S::Torus(t) => S::Torus(Torus { placement: moved_placement(&t.placement, iso)?, ..t.clone() }),
        S::Nurbs(n) => S::Nurbs(
            NurbsSurface::try_new(
                n.degree_u,
                n.degree_v,
                n.knots_u.clone(),
                n.knots_v.clone(),
                n.count_u,
                n.count_v,
                n.control_points.iter().map(|p| iso * p).collect(),
                n.weights.clone(),
            )
            .map_err(|e| e.to_string())?,
        ),
    };
    Ok(mesometry_core::Face { surface, ..f.clone() })
}
