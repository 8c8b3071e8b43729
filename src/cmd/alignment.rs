//! `--align`: what sets the final pose of `register` and `compare` — the best fit of the
//! whole cloud (the default), a 3-2-1 datum alignment, or a best fit restricted to named
//! features, as CMM users align on datum features. The last two refine the best fit: it
//! selects the points on the named features (see `mesometry_core::register::feature_fit`).
use crate::error::CliError;
use mesometry_core::index::ModelIndex;
use mesometry_core::register::datum::DatumSpec;
use mesometry_core::register::fine::Registration;
use mesometry_core::register::{datum_align_on_features, register_on_features, ClosestFace, FeatureAlignOptions};
use mesometry_core::{CoreError, Model, PointCloud};
use nalgebra::Matrix6;

/// The `--align` method.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum Alignment {
    /// Least-squares best fit of the whole cloud (`best-fit`).
    #[default]
    BestFit,
    /// 3-2-1 onto the named primary plane, secondary line or plane pair, tertiary point
    /// (`datums:A,B,C`).
    Datums(DatumSpec),
    /// Best fit restricted to the points on the named features (`features:N[,N…]`).
    Features(Vec<String>),
}

/// The usage text of `--align`, shared by the parser's messages.
const USAGE: &str = "expected best-fit, datums:PRIMARY,SECONDARY,TERTIARY or features:NAME[,NAME…] (model feature names)";

/// Parses an `--align` value (clap value parser): `best-fit`, `datums:A,B,C` (exactly
/// three feature names) or `features:NAME[,NAME…]`. Names may contain spaces; blanks
/// around them are dropped.
///
pub fn parse_alignment(s: &str) -> Result<Alignment, String> {
    let names = |list: &str| -> Result<Vec<String>, String> {
        let v: Vec<String> = list.split(',').map(|n| n.trim().to_string()).collect();
        if v.iter().any(String::is_empty) {
            return Err(format!("'{s}': an empty feature name; {USAGE}"));
        }
        Ok(v)
    };
    if s.trim() == "best-fit" {
        return Ok(Alignment::BestFit);
    }
    if let Some(list) = s.strip_prefix("datums:") {
        let v = names(list)?;
        if v.len() != 3 {
            return Err(format!("'{s}': datums need exactly three features (primary, secondary, tertiary), got {}; {USAGE}", v.len()));
        }
        return Ok(Alignment::Datums(DatumSpec::new(&v[0], &v[1], &v[2])));
    }
    if let Some(list) = s.strip_prefix("features:") {
        return Ok(Alignment::Features(names(list)?));
    }
    Err(format!("'{s}': unknown alignment; {USAGE}"))
}

impl Alignment {
    /// The method's name as in the JSON output: `best-fit`, `datums`, `features`.
    pub fn method(&self) -> &'static str {
        match self {
            Alignment::BestFit => "best-fit",
            Alignment::Datums(_) => "datums",
            Alignment::Features(_) => "features",
        }
    }

    /// The named features, in order (none for the best fit).
    pub fn features(&self) -> Vec<String> {
        match self {
            Alignment::BestFit => Vec::new(),
            Alignment::Datums(d) => vec![d.primary.clone(), d.secondary.clone(), d.tertiary.clone()],
            Alignment::Features(v) => v.clone(),
        }
    }

    /// The `"alignment"` object of the JSON output.
    pub fn json(&self) -> serde_json::Value {
        serde_json::json!({ "method": self.method(), "features": self.features() })
    }

    /// The value as typed, for messages.
    fn spec(&self) -> String {
        match self {
            Alignment::BestFit => "best-fit".into(),
            _ => format!("{}:{}", self.method(), self.features().join(",")),
        }
    }
}

/// Refines the best fit `best` of `cloud` onto `model` to the pose `alignment` asks for.
///
/// The returned registration has the new transform; `rms_um`, `sigma0`, the covariance
/// and `iterations` describe the fit that set it — for `features:` the restricted least
/// squares on the feature points; for `datums:` the RMS distance of the datum points, the
/// uncertainty not estimated (NaN, `null` in JSON) and no iterations. `points`,
/// `inliers`, the inlier mask and the face assignment stay the best fit's, so the
/// deviation statistics count the same points whatever the alignment.
///
/// Errors (exit 2, naming the value and the problem): a feature the model lacks (the
/// message lists the model's), too few points on a feature, datums that are no 3-2-1 (a
/// primary that is not a plane, a secondary parallel to it), features that leave the pose
/// free.
pub fn refine_alignment(
    cloud: &PointCloud,
    model: &Model,
    index: &ModelIndex,
    best: &Registration,
    alignment: &Alignment,
) -> Result<Registration, CliError> {
    let opts = FeatureAlignOptions::default();
    let refuse = |e: CoreError| -> CliError {
        let hint = match &e {
            CoreError::Unconstrained { .. } => {
                " — these features do not fix the pose; name features that constrain all six degrees of freedom"
            }
            _ => "",
        };
        match e {
            CoreError::NoConvergence(_) => CliError::Core(e),
            _ => CliError::Usage(format!("--align '{}': {e}{hint}", alignment.spec())),
        }
    };
    let unestimated = [f64::NAN; 3];
    match alignment {
        Alignment::BestFit => Ok(best.clone()),
        Alignment::Datums(spec) => {
            let found = datum_align_on_features(&cloud.points, model, index, &best.transform, spec, &opts).map_err(refuse)?;
            let used: Vec<usize> = found.selection.points.iter().flatten().copied().collect();
            let ss: f64 = used
                .iter()
                .filter_map(|&i| index.closest(&(found.transform * cloud.points[i]), f64::INFINITY))
                .map(|c| c.signed_distance * c.signed_distance)
                .sum();
            let rms = (ss / used.len().max(1) as f64).sqrt();
            Ok(Registration {
                transform: found.transform,
                rms,
                iterations: 0,
                converged: found.settled,
                covariance: Matrix6::from_element(f64::NAN),
                rotation_sigma_urad: unestimated,
                translation_sigma_um: unestimated,
                sigma0: f64::NAN,
                ..best.clone()
            })
        }
        Alignment::Features(names) => {
            let found = register_on_features(&cloud.points, model, index, &best.transform, names, &opts).map_err(refuse)?;
            let reg = found.registration.expect("register_on_features gives its registration");
            if !reg.held_dofs.is_empty() {
                eprintln!(
                    "note: {} not determined by '{}' (its shape is symmetric): held at the best fit",
                    reg.held_dofs.join(", "),
                    model.name
                );
            }
            Ok(Registration {
                transform: reg.transform,
                rms: reg.rms,
                iterations: reg.iterations,
                converged: reg.converged && found.settled,
                covariance: reg.covariance,
                rotation_sigma_urad: reg.rotation_sigma_urad,
                translation_sigma_um: reg.translation_sigma_um,
                sigma0: reg.sigma0,
                held_dofs: reg.held_dofs,
                ..best.clone()
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_three_methods_and_refuses_the_rest() {
        assert_eq!(parse_alignment("best-fit"), Ok(Alignment::BestFit));
        let a = parse_alignment("datums:bottom, keyway flat ,inner hub").unwrap();
        assert_eq!(a, Alignment::Datums(DatumSpec::new("bottom", "keyway flat", "inner hub")));
        assert_eq!(a.json()["features"][1], "keyway flat");
        assert_eq!(parse_alignment("features:top"), Ok(Alignment::Features(vec!["top".into()])));
        for bad in ["datums:bottom,top", "datums:a,b,c,d", "features:", "features:a,,b", "bestfit", "datum:a,b,c"] {
            let e = parse_alignment(bad).unwrap_err();
            assert!(e.contains(bad) && e.contains("expected best-fit"), "{bad}: {e}");
        }
    }
}
