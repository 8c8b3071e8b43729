//! Length units on the command line: `--cloud-units` and `--model-units` (um, mm, m, in),
//! the defaults DESIGN.md gives, and the warning when a cloud and a model differ in size by
//! about 10³ (a unit mistake).
//!
//! Defaults: a cloud file without a stated unit (XYZ, PLY, PCD, NIST `.ds`) is in µm; an
//! E57 file is in metres by its specification. A mesh model file (STL, OBJ) is in mm, glTF
//! in metres (its specification); a STEP file states its unit, and the model JSON and the
//! built-in parts are in µm by definition — `--model-units` cannot change those.
use crate::error::CliError;
use mesometry_core::Units;
use mesometry_formats::{CloudFormat, CloudReadOptions};
use std::path::Path;

/// Parses a unit flag's value (`um`, `mm`, `m`, `in`); `flag` names the option in the error.
pub fn parse_units(flag: &str, value: &str) -> Result<Units, CliError> {
    Units::parse(value)
        .ok_or_else(|| CliError::Usage(format!("{flag} {value}: expected um, mm, m or in")))
}

/// The read options `--cloud-units` asks for: `None` reads every format in its own default
/// unit (µm, E57 metres); a unit applies to every format, E57 included.
pub fn cloud_read_options(flag: Option<&str>) -> Result<CloudReadOptions, CliError> {
    match flag {
        None => Ok(CloudReadOptions::default()),
        Some(u) => Ok(CloudReadOptions::in_units(
            parse_units("--cloud-units", u)?.to_micrometres(),
        )),
    }
}

/// The unit a cloud file is read in: the flag's, else the format's default (E57: m; every
/// other format: µm). For labelling results that are not converted (`mesometry fit`).
pub fn cloud_units(path: &Path, flag: Option<&str>) -> Result<Units, CliError> {
    if let Some(u) = flag {
        return parse_units("--cloud-units", u);
    }
    Ok(
        match CloudFormat::from_path(path)
            .ok()
            .and_then(CloudFormat::stated_unit_scale)
        {
            Some(s) if s == 1e6 => Units::Metre,
            _ => Units::Micrometre,
        },
    )
}

/// Micrometres per model-file unit for `--model-units`, by the model's file type:
///
/// - a built-in part or a model JSON: µm by definition — `Ok(None)` (nothing to scale);
///   the flag may say `um`, any other unit is refused (exit 2);
/// - STL / OBJ / mesh PLY: the flag's unit, default mm — `Ok(Some(µm per unit))`;
/// - glTF / GLB: metres by the glTF specification unless the flag says otherwise;
/// - STEP: the file states its unit — `Ok(None)`; the flag is refused;
/// - anything else (a plugin importer's format): `Ok(None)` without the flag; with it,
///   refused, since the importer decides the unit.
pub fn model_unit_scale(
    spec: impl AsRef<Path>,
    flag: Option<&str>,
) -> Result<Option<f64>, CliError> {
    let path = spec.as_ref();
    let units = flag.map(|u| parse_units("--model-units", u)).transpose()?;
    let refused = |u: Units, why: &str| {
        CliError::Usage(format!(
            "--model-units {}: {}: {why}",
            u.symbol(),
            path.display()
        ))
    };
    // µm by definition: `um` is accepted (it is true), any other unit refused.
    let in_um = |why: &str| match units {
        None | Some(Units::Micrometre) => Ok(None),
        Some(u) => Err(refused(u, why)),
    };
    // The file (or its importer) decides: no flag applies.
    let own = |why: &str| match units {
        None => Ok(None),
        Some(u) => Err(refused(u, why)),
    };
    if path
        .to_str()
        .and_then(super::part::Part::from_name)
        .is_some()
    {
        return in_um("the built-in parts are in µm by definition; --model-units applies to mesh files (STL, OBJ, glTF)");
    }
    match path.extension().and_then(|e| e.to_str()).map(|e| e.to_ascii_lowercase()).as_deref() {
        Some("json") => in_um(
            "a model JSON's coordinates are µm by the format's definition (its `units` only records the \
             authoring unit); --model-units applies to mesh files (STL, OBJ, glTF)",
        ),
        Some("stl" | "obj" | "ply" | "off") => Ok(Some(units.unwrap_or(Units::Millimetre).to_micrometres())),
        Some("gltf" | "glb") => Ok(Some(units.unwrap_or(Units::Metre).to_micrometres())),
        Some("step" | "stp") => own("a STEP file states its own length unit; --model-units does not apply"),
        _ => own("this model file's unit is its importer's; --model-units applies to STL, OBJ and glTF"),
    }
}

/// The warning for a cloud `cloud_um` across and a reference `reference_um` across
/// (the model's bounding-box diagonal, or a nominal diameter), when they differ by more
/// than a factor 30 — a unit mistake, since a scan covers a good part of its part and
/// never 30 times more. Names the `--cloud-units` value that would reconcile them when one
/// does (within a factor 3), else points at both flags.
pub fn unit_mismatch_warning(cloud_um: f64, reference_um: f64, reference: &str) -> Option<String> {
    if !(cloud_um > 0.0 && reference_um > 0.0 && cloud_um.is_finite() && reference_um.is_finite()) {
        return None;
    }
    let r = cloud_um / reference_um;
    if (0.03..=30.0).contains(&r) {
        return None;
    }
    // A cloud read as µm that is really in mm is 10³ times too small: the unit u with
    // r·u ≈ 1 is the one it was written in.
    let fix = [Units::Millimetre, Units::Metre, Units::Inch]
        .into_iter()
        .map(|u| (u, (r * u.to_micrometres()).log10().abs()))
        .filter(|&(_, d)| d < 3f64.log10())
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(u, _)| u);
    let advice = match fix {
        Some(u) => format!(
            "if the cloud's coordinates are in {}, say so with --cloud-units {}",
            u.symbol(),
            u.symbol()
        ),
        None if r > 1.0 => {
            "check the units: --cloud-units (the cloud's, default um; E57 m) and --model-units \
                            (a mesh model's, default mm)"
                .into()
        }
        None => {
            "check the units: --cloud-units mm|m|in says what the cloud's coordinates are in".into()
        }
    };
    Some(format!(
        "mesometry: warning: the cloud is {r:.3e} times the size of {reference} ({cloud_um:.4} vs {reference_um:.4} µm \
         across) — a unit mistake? {advice}"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_units_by_file_type() {
        assert_eq!(model_unit_scale("gear.stl", None).unwrap(), Some(1000.0));
        assert_eq!(
            model_unit_scale("gear.STL", Some("in")).unwrap(),
            Some(25400.0)
        );
        assert_eq!(model_unit_scale("gear.glb", None).unwrap(), Some(1e6));
        assert_eq!(model_unit_scale("liga-gear", Some("um")).unwrap(), None);
        assert_eq!(model_unit_scale("gear.json", None).unwrap(), None);
        assert!(model_unit_scale("gear.json", Some("mm")).is_err());
        assert!(model_unit_scale("ball", Some("m")).is_err());
        assert!(model_unit_scale("part.step", Some("um")).is_err());
        assert!(model_unit_scale("gear.stl", Some("furlong")).is_err());
    }

    #[test]
    fn mismatch_warning_names_the_unit_that_fits() {
        // A gear 950 µm across read from a mm file: 0.95 "µm" across.
        let w = unit_mismatch_warning(0.95, 950.0, "the model").unwrap();
        assert!(w.contains("--cloud-units mm"), "{w}");
        let w = unit_mismatch_warning(950e-6, 950.0, "the model").unwrap();
        assert!(w.ends_with("--cloud-units m"), "{w}");
        let w = unit_mismatch_warning(950.0 / 25400.0, 950.0, "the model").unwrap();
        assert!(w.contains("--cloud-units in"), "{w}");
        assert!(unit_mismatch_warning(900.0, 950.0, "the model").is_none());
        assert!(unit_mismatch_warning(40.0, 950.0, "the model").is_none()); // a partial scan
        assert!(unit_mismatch_warning(950e3, 950.0, "the model")
            .unwrap()
            .contains("--model-units"));
    }
}
