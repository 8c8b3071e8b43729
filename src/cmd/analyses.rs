//! The analyses `compare` and `demo` run on a registered scan: the built-in plugins
//! (gear, sidewall, calibration, defects), plugins loaded from dynamic libraries, which of
//! them to run (the model's own list plus `--plugin`), their options, and running them —
//! each isolated, so one failing (or panicking) analysis leaves the rest of the report whole.
use crate::error::CliError;
pub use crate::report::AnalysisFailure;
use mesometry_core::analysis::{AnalysisContext, AnalysisError, PluginRegistry, ReportSection};
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::Path;
use std::sync::Arc;

/// The analyses compiled into mesometry.
pub fn builtin_registry() -> PluginRegistry {
    let mut r = PluginRegistry::new();
    let builtins: Vec<Arc<dyn mesometry_core::analysis::FeatureAnalysis>> = vec![
        Arc::new(mesometry_plugin_gear::GearAnalysis),
        Arc::new(mesometry_plugin_calibration::CalibrationAnalysis),
        Arc::new(mesometry_plugin_sidewall::SidewallAnalysis),
        Arc::new(mesometry_plugin_defects::DefectsAnalysis),
    ];
    for a in builtins {
        r.register_analysis(a).expect("built-in analysis names are unique");
    }
    r
}

/// Whether a `--plugin` argument names a library file rather than a registered analysis.
pub fn is_library_path(spec: &str) -> bool {
    let p = Path::new(spec);
    spec.contains(std::path::MAIN_SEPARATOR)
        || spec.contains('/')
        || p.extension().and_then(|e| e.to_str()).is_some_and(|e| ["so", "dylib", "dll"].contains(&e))
}

/// The plugins of a run: the registry (built-ins plus every library among the `--plugin`
/// arguments that loaded), the analyses asked for, and the libraries that were refused.
pub struct LoadedPlugins {
    /// Built-in and loaded analyses and importers.
    pub registry: PluginRegistry,
    /// Names of the analyses `--plugin` asked for (a library contributes its analysis).
    pub requested: Vec<String>,
    /// Libraries that could not be loaded (a bad file, another ABI version).
    pub refused: Vec<AnalysisFailure>,
}

/// Loads the `--plugin` arguments. An unknown analysis name is a usage error, before any
/// work is done; a library that cannot be loaded is an error too unless `keep_going`, when
/// it is recorded in [`LoadedPlugins::refused`] so the rest of the report can still be
/// made (the command then fails after writing it).
pub fn load_plugins(specs: &[String], keep_going: bool) -> Result<LoadedPlugins, CliError> {
    let mut registry = builtin_registry();
    let mut requested = Vec::new();
    let mut refused = Vec::new();
    for spec in specs {
        if is_library_path(spec) {
            // A library that is not there is a typing mistake: refused before any work,
            // keep_going or not (keep_going is for libraries that exist but cannot serve).
            if !Path::new(spec).is_file() {
                return Err(CliError::Usage(format!("--plugin {spec}: no such plugin library")));
            }
            match crate::dynamic::load(Path::new(spec), &mut registry) {
                Ok(loaded) => requested.extend(loaded.analysis),
                Err(e) if keep_going => refused.push(AnalysisFailure {
                    plugin: spec.clone(),
                    message: e.to_string(),
                    not_applicable: false,
                    requested: true,
                    load_error: true,
                    invalid_option: false,
                }),
                Err(e) => return Err(e),
            }
        } else if registry.analysis(spec).is_some() {
            requested.push(spec.clone());
        } else {
            let known: Vec<&str> = registry.analyses().map(|(a, _)| a.name()).collect();
            return Err(CliError::Usage(format!(
                "--plugin {spec}: no analysis of that name (built in: {}; a dynamic plugin is given by its path)",
                known.join(", ")
            )));
        }
    }
    Ok(LoadedPlugins { registry, requested, refused })
}

/// `--plugin-option NAME.KEY=VALUE` arguments, grouped by analysis.
pub fn parse_plugin_options(args: &[String]) -> Result<BTreeMap<String, BTreeMap<String, String>>, CliError> {
    let mut m: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
    for a in args {
        let bad = || CliError::Usage(format!("--plugin-option {a}: expected NAME.KEY=VALUE, e.g. defects.tolerance=2.5"));
        let (lhs, value) = a.split_once('=').ok_or_else(bad)?;
        let (name, key) = lhs.split_once('.').ok_or_else(bad)?;
        if name.is_empty() || key.is_empty() {
            return Err(bad());
        }
        m.entry(name.into()).or_default().insert(key.into(), value.into());
    }
    Ok(m)
}

/// The analyses to run, in order: the model's own list (unless `defaults` is false),
/// then the requested ones, each once.
pub fn selection(model_analyses: &[String], defaults: bool, requested: &[String]) -> Vec<(String, bool)> {
    let mut v: Vec<(String, bool)> = Vec::new();
    if defaults {
        for a in model_analyses {
            if !v.iter().any(|(n, _)| n == a) {
                v.push((a.clone(), true));
            }
        }
    }
    for a in requested {
        match v.iter_mut().find(|(n, _)| n == a) {
            Some(e) => e.1 = false, // asked for explicitly: a failure is a failure
            None => v.push((a.clone(), false)),
        }
    }
    v
}

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    p.downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| p.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic payload".into())
}

/// What [`run_analyses`] gives back: sections in selection order, failures, and the wall
/// time of each analysis that ran.
pub struct AnalysisOutcome {
    /// The sections made.
    pub sections: Vec<ReportSection>,
    /// The analyses that made none.
    pub failures: Vec<AnalysisFailure>,
    /// (analysis, seconds), in selection order.
    pub seconds: Vec<(String, f64)>,
}

/// Runs the selected analyses on `base` (whose `options` is replaced per analysis), in
/// parallel, each isolated by `catch_unwind`.
pub fn run_analyses(
    registry: &PluginRegistry,
    selected: &[(String, bool)],
    options: &BTreeMap<String, BTreeMap<String, String>>,
    base: &AnalysisContext,
) -> AnalysisOutcome {
    let empty = BTreeMap::new();
    let results: Vec<(Result<ReportSection, AnalysisFailure>, f64)> = selected
        .par_iter()
        .map(|(name, by_default)| {
            let t = std::time::Instant::now();
            let r = run_one(registry, name, *by_default, options.get(name).unwrap_or(&empty), base);
            (r, t.elapsed().as_secs_f64())
        })
        .collect();
    let mut out = AnalysisOutcome { sections: Vec::new(), failures: Vec::new(), seconds: Vec::new() };
    for ((name, _), (r, secs)) in selected.iter().zip(results) {
        out.seconds.push((name.clone(), secs));
        match r {
            Ok(s) => out.sections.push(s),
            Err(f) => out.failures.push(f),
        }
    }
    out
}

fn run_one(
    registry: &PluginRegistry,
    name: &str,
    by_default: bool,
    options: &BTreeMap<String, String>,
    base: &AnalysisContext,
) -> Result<ReportSection, AnalysisFailure> {
    let fail = |message: String, not_applicable: bool| AnalysisFailure {
        plugin: name.to_owned(),
        message,
        not_applicable,
        requested: !by_default,
        load_error: false,
        invalid_option: false,
    };
    let Some(a) = registry.analysis(name) else {
        return Err(fail(format!("the model asks for analysis '{name}', which is not available"), false));
    };
    let ctx = AnalysisContext { options, ..*base };
    match catch_unwind(AssertUnwindSafe(|| a.analyze(&ctx))) {
        Ok(Ok(mut s)) => {
            if s.source.is_none() {
                s.source = Some(name.to_owned());
            }
            Ok(s)
        }
        Ok(Err(e)) => {
            let na = by_default && matches!(e, AnalysisError::MissingFeature(_) | AnalysisError::MissingNominal { .. });
            let invalid_option = matches!(e, AnalysisError::InvalidOption { .. });
            Err(AnalysisFailure { invalid_option, ..fail(e.to_string(), na) })
        }
        Err(p) => Err(fail(format!("the analysis panicked: {}", panic_message(p.as_ref())), false)),
    }
}

/// One section as a table on the terminal.
pub fn print_section(s: &ReportSection) {
    println!();
    println!("{}", s.title);
    let with_ref = s.rows.iter().any(|r| r.reference.is_some());
    let w = s.rows.iter().map(|r| r.name.chars().count()).max().unwrap_or(8).clamp(8, 48);
    let f = |v: Option<f64>| v.map_or("—".to_owned(), |v| format!("{v:.4}"));
    print!("  {:<w$} {:>11} {:>11} {:>10} {:>9}", "quantity", "nominal", "measured", "deviation", "u (1σ)");
    if with_ref {
        print!(" {:>11} {:>9}", "truth", "error");
    }
    println!("  unit");
    for r in &s.rows {
        let name: String = r.name.chars().take(w).collect();
        print!("  {:<w$} {:>11} {:>11} {:>10} {:>9}", name, f(r.nominal), f(r.measured), f(r.deviation), f(r.uncertainty));
        if with_ref {
            let err = r.measured.zip(r.reference).map(|(m, t)| m - t);
            print!(" {:>11} {:>9}", f(r.reference), f(err));
        }
        println!("  {}", r.unit);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn selection_keeps_order_and_marks_explicit_requests() {
        let model = vec!["gear".to_owned(), "sidewall".to_owned()];
        let s = selection(&model, true, &["sidewall".to_owned(), "x".to_owned()]);
        assert_eq!(s, vec![("gear".into(), true), ("sidewall".into(), false), ("x".into(), false)]);
        assert_eq!(selection(&model, false, &[]), vec![]);
    }

    #[test]
    fn plugin_options_parse_and_refuse_malformed() {
        let m = parse_plugin_options(&["defects.tolerance=2.5".into(), "gear.band=3".into()]).unwrap();
        assert_eq!(m["defects"]["tolerance"], "2.5");
        assert_eq!(m["gear"]["band"], "3");
        for bad in ["defects", "defects.tolerance", ".x=1", "d.=1"] {
            assert!(parse_plugin_options(&[bad.into()]).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_missing_library_is_refused_before_any_work_even_when_keeping_going() {
        let e = load_plugins(&["./no-such-plugin-library.so".into()], true).err().expect("refused");
        assert_eq!(e.exit_code(), 2);
        assert!(e.to_string().contains("no-such-plugin-library.so"), "{e}");
    }

    #[test]
    fn library_paths_are_told_from_names() {
        assert!(is_library_path("./libfoo.so"));
        assert!(is_library_path("target/release/libx.dylib"));
        assert!(is_library_path("x.dll"));
        assert!(!is_library_path("gear"));
    }
}
