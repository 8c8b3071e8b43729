//! Structural checks of a STEP file before truck-stepio resolves it: its entity
//! resolution recurses into references without a bound, so a reference cycle or a deep
//! chain overflows the stack — an abort that no
//! `catch_unwind` sees. The fuzz harness found a `SURFACE_CURVE` whose `PCURVE` refers
//! back through its surface (`fuzz/tests/data/fuzz-step-reference-cycle.step`).
use truck_stepio::r#in::ruststep;
use ruststep::ast::{Name, Parameter, Record};
use std::collections::HashMap;

/// Deepest nesting of parentheses a record may have (enforced by the reader,
/// `step_p21`). A B-spline surface's control net
/// is a list of lists of points (depth 3 inside its record, 4 with the record itself);
/// complex entities add one more.
pub(crate) const MAX_NESTING: usize = 32;
/// Longest chain of references from a shell down to a point that is accepted. A real
/// B-rep is ~12 deep (shell → face → bound → loop → oriented edge → edge curve →
/// surface curve → pcurve → surface → placement → point).
pub(crate) const MAX_REFERENCE_DEPTH: usize = 256;

/// The entity references of a record's parameters.
fn references(p: &Parameter, out: &mut Vec<u64>) {
    // Iterative: a parameter tree is bounded by MAX_NESTING already, but keep the walk
    // independent of that bound.
    let mut stack = vec![p];
    while let Some(p) = stack.pop() {
        match p {
            Parameter::Ref(Name::Entity(i)) => out.push(*i),
            Parameter::List(l) => stack.extend(l.iter()),
            Parameter::Typed { parameter, .. } => stack.push(parameter),
            _ => {}
        }
    }
}

/// Checks the reference graph reachable from `roots`: no cycle, no chain longer than
/// [`MAX_REFERENCE_DEPTH`]. An iterative depth-first search (white/grey/black) with the
/// longest depth below each entity memoised; missing entities are left to the importer's
/// own message. Errors name the entities of the cycle or the chain.
pub(crate) fn check_reference_graph(records: &HashMap<u64, Vec<&Record>>, roots: &[u64]) -> Result<(), String> {
    #[derive(Clone, Copy, PartialEq)]
    enum State {
        Open,
        Done(usize),
    }
    let mut state: HashMap<u64, State> = HashMap::new();
    let children = |id: u64| {
        let mut out = Vec::new();
        if let Some(rs) = records.get(&id) {
            for r in rs {
                references(&r.parameter, &mut out);
            }
        }
        out.retain(|c| records.contains_key(c));
        out.sort_unstable();
        out.dedup();
        out
    };
    for &root in roots {
        if state.contains_key(&root) || !records.contains_key(&root) {
            continue;
        }
        // Frames: (entity, its children, next child to visit, deepest child so far).
        let mut frames: Vec<(u64, Vec<u64>, usize, usize)> = vec![(root, children(root), 0, 0)];
        state.insert(root, State::Open);
        while let Some(top) = frames.last_mut() {
            if top.2 < top.1.len() {
                let c = top.1[top.2];
                top.2 += 1;
                match state.get(&c) {
                    Some(State::Done(d)) => top.3 = top.3.max(d + 1),
                    Some(State::Open) => {
                        let start = frames.iter().position(|f| f.0 == c).unwrap_or(0);
                        let chain: Vec<String> =
                            frames[start..].iter().map(|f| format!("#{}", f.0)).chain([format!("#{c}")]).collect();
                        return Err(format!(
                            "entity #{c} refers back to itself through {} (a reference cycle; a STEP B-rep is acyclic)",
                            chain.join(" → ")
                        ));
                    }
                    None => {
                        if frames.len() >= MAX_REFERENCE_DEPTH {
                            return Err(format!(
                                "references nest deeper than {MAX_REFERENCE_DEPTH} entities below #{root} (at #{c}); a B-rep needs ~12"
                            ));
                        }
                        state.insert(c, State::Open);
                        frames.push((c, children(c), 0, 0));
                    }
                }
            } else {
                let (id, _, _, depth) = frames.pop().expect("non-empty");
                state.insert(id, State::Done(depth));
                if let Some(parent) = frames.last_mut() {
                    parent.3 = parent.3.max(depth + 1);
                }
            }
        }
    }
    Ok(())
}

/// Checks that every placement is built from points and directions of its own
/// dimension, and that an AXIS2_PLACEMENT_3D's axis and reference direction are not
/// parallel: the fuzz harness found a plane placed with a 2-D direction as its axis, on
/// which truck's curve division recursed for ever (`sub_parameter_division` never meets
/// its tolerance on a degenerate frame). Errors name the placement and the entity.
pub(crate) fn check_placements(records: &HashMap<u64, Vec<&Record>>) -> Result<(), String> {
    let components = |id: u64, want: &str| -> Result<Option<Vec<f64>>, String> {
        let Some(rs) = records.get(&id) else { return Ok(None) }; // named by the importer
        let Some(r) = rs.iter().find(|r| r.name == want) else {
            let names: Vec<&str> = rs.iter().map(|r| r.name.as_str()).collect();
            return Err(format!("#{id} is {} where a {want} is required", names.join(" ")));
        };
        let ps = crate::step::params(r);
        let Some(Parameter::List(xs)) = ps.get(1) else { return Ok(None) };
        Ok(Some(
            xs.iter()
                .map(|x| match x {
                    Parameter::Real(v) => *v,
                    Parameter::Integer(i) => *i as f64,
                    _ => f64::NAN,
                })
                .collect(),
        ))
    };
    let mut ids: Vec<u64> = records.keys().copied().collect();
    ids.sort_unstable();
    for id in ids {
        for r in &records[&id] {
            let dim = match r.name.as_str() {
                "AXIS2_PLACEMENT_3D" | "AXIS1_PLACEMENT" => 3,
                "AXIS2_PLACEMENT_2D" => 2,
                _ => continue,
            };
            let ps = crate::step::params(r);
            let mut dirs: Vec<Vec<f64>> = Vec::new();
            for (k, p) in ps.iter().enumerate().skip(1) {
                let Parameter::Ref(Name::Entity(e)) = p else { continue }; // `$`: the default
                let want = if k == 1 { "CARTESIAN_POINT" } else { "DIRECTION" };
                let c = components(*e, want).map_err(|why| format!("{} #{id}: {why}", r.name))?;
                if let Some(c) = c {
                    if c.len() != dim {
                        return Err(format!(
                            "{} #{id}: {want} #{e} has {} coordinates, the placement needs {dim}",
                            r.name,
                            c.len()
                        ));
                    }
                    if k > 1 {
                        dirs.push(c);
                    }
                }
            }
            if dim == 3 && r.name == "AXIS2_PLACEMENT_3D" && dirs.len() == 2 {
                let (a, b) = (&dirs[0], &dirs[1]);
                let cross = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
                let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
                let sin = norm(&cross) / (norm(a) * norm(b));
                if !(sin > 1e-9) {
                    return Err(format!(
                        "AXIS2_PLACEMENT_3D #{id}: its axis and reference direction are parallel (no frame)"
                    ));
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn records_of(text: &str) -> ruststep::ast::Exchange {
        ruststep::parser::parse(text).unwrap()
    }

    fn check(text: &str, roots: &[u64]) -> Result<(), String> {
        let ex = records_of(text);
        let mut records: HashMap<u64, Vec<&Record>> = HashMap::new();
        for e in &ex.data[0].entities {
            if let ruststep::ast::EntityInstance::Simple { id, record } = e {
                records.insert(*id, vec![record]);
            }
        }
        check_reference_graph(&records, roots)
    }

    const HEAD: &str = "ISO-10303-21;\nHEADER;\nFILE_DESCRIPTION((''),'2;1');\nFILE_NAME('','',(''),(''),'','','');\nFILE_SCHEMA(('X'));\nENDSEC;\nDATA;\n";

    #[test]
    fn cycles_are_found_and_named_and_dags_pass() {
        let dag = format!("{HEAD}#1=A((#2,#3));\n#2=B(#4);\n#3=C(#4);\n#4=P((0.,0.,0.));\nENDSEC;\nEND-ISO-10303-21;\n");
        assert_eq!(check(&dag, &[1]), Ok(()));
        let cyc = format!("{HEAD}#1=A((#2,#3));\n#2=B(#4);\n#3=C(#4);\n#4=P(#2);\nENDSEC;\nEND-ISO-10303-21;\n");
        let e = check(&cyc, &[1]).unwrap_err();
        assert!(e.contains("#2 → #4 → #2"), "{e}");
        let selfref = format!("{HEAD}#1=A(#1);\nENDSEC;\nEND-ISO-10303-21;\n");
        assert!(check(&selfref, &[1]).unwrap_err().contains("#1 → #1"));
        // A cycle not reachable from the shells does not matter to the import.
        let aside = format!("{HEAD}#1=A(#2);\n#2=P(3.);\n#5=B(#6);\n#6=B(#5);\nENDSEC;\nEND-ISO-10303-21;\n");
        assert_eq!(check(&aside, &[1]), Ok(()));
    }

    #[test]
    fn long_chains_are_refused() {
        let mut t = HEAD.to_string();
        let n = MAX_REFERENCE_DEPTH as u64 + 10;
        for i in 1..n {
            t += &format!("#{i}=A(#{});\n", i + 1);
        }
        t += &format!("#{n}=P(1.);\nENDSEC;\nEND-ISO-10303-21;\n");
        assert!(check(&t, &[1]).unwrap_err().contains("deeper than"));
        // Just within the limit passes.
        let mut t = HEAD.to_string();
        let n = MAX_REFERENCE_DEPTH as u64 - 1;
        for i in 1..n {
            t += &format!("#{i}=A(#{});\n", i + 1);
        }
        t += &format!("#{n}=P(1.);\nENDSEC;\nEND-ISO-10303-21;\n");
        assert_eq!(check(&t, &[1]), Ok(()));
    }
}
