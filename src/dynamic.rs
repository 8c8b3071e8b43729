//! Loading third-party plugins from dynamic libraries (`--plugin path/to/libfoo.so`).
//!
//! A plugin library speaks the C ABI of `mesometry-plugin-api` (see that crate and
//! `docs/plugins.md`): one exported entry function returns a static `PluginEntry` with the
//! ABI version, names, capabilities and function pointers. [`load`] opens the library,
//! checks the version *before* touching anything else (the first three fields of the
//! entry are frozen across all ABI versions), and registers wrappers implementing the
//! host's own traits — [`FeatureAnalysis`] for an analysis, [`ModelImporter`] for a CAD
//! source — with origin [`PluginOrigin::Dynamic`]. From then on the rest of mesometry
//! cannot tell a loaded plugin from a built-in one.
//!
//! The analysis wrapper turns the host's [`AnalysisContext`] into the C `AnalysisInput`
//! (flat, host-owned arrays plus a JSON model description, valid during the call) and the
//! plugin's section JSON back into a [`ReportSection`]; the importer wrapper hands over the
//! file's bytes and parses the model JSON it gets back with the same reader and checks as
//! a model file (`parse_model_json`). A plugin's error or panic (caught inside the plugin
//! by the code `export_plugin!` generates) becomes that analysis's failure, named after
//! the plugin and its library; the host carries on.
//!
//! **Libraries are never unloaded.** The registered wrappers hold the plugin's function
//! pointers and the entry's static strings; unloading would leave them dangling, and
//! unmapping a Rust library that may have registered thread-local destructors is unsound.
//! So the `libloading::Library` is leaked — also for a library that is refused, whose
//! initialisers have already run.
use crate::error::CliError;
use mesometry_core::analysis::{
    AnalysisContext, AnalysisError, FeatureAnalysis, ImportError, ModelImporter, ModelSource, PluginOrigin,
    PluginRegistry, ReportSection,
};
use mesometry_core::Model;
use mesometry_plugin_api as api;
use std::ffi::CStr;
use std::os::raw::c_char;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// What [`load`] found in a plugin library.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedPlugin {
    /// The library file, as given.
    pub path: PathBuf,
    /// The plugin's name.
    pub name: String,
    /// The plugin's version string.
    pub version: String,
    /// ABI version the plugin was built for (`major`, `minor`).
    pub abi: (u32, u32),
    /// Name of the analysis it registered, if any.
    pub analysis: Option<String>,
    /// Name of the model importer it registered, if any.
    pub importer: Option<String>,
    /// File extensions of the importer (lower case, no dot).
    pub extensions: Vec<String>,
}

/// The frozen head of every ABI version's entry struct.
#[repr(C)]
struct EntryHead {
    abi_major: u32,
    abi_minor: u32,
    struct_size: usize,
}

/// A string of the entry: `Ok(None)` for null, an error for non-UTF-8.
///
/// # Safety
/// A non-null `p` must point to a NUL-terminated string that lives for `'static`.
unsafe fn entry_str(p: *const c_char, what: &str, lib: &Path) -> Result<Option<String>, CliError> {
    if p.is_null() {
        return Ok(None);
    }
    // SAFETY: the ABI contract: a static NUL-terminated string.
    let s = unsafe { CStr::from_ptr(p) };
    s.to_str()
        .map(|s| Some(s.to_owned()))
        .map_err(|_| CliError::Usage(format!("plugin library {}: its {what} is not UTF-8", lib.display())))
}

/// Loads the plugin library at `path` and registers its analysis and/or model importer
/// in `registry` (origin [`PluginOrigin::Dynamic`]). Refused, as a usage error (exit 2)
/// naming the library: a file that cannot be loaded, a library without the entry symbol,
/// an ABI major version other than this host's, an entry smaller than the ABI's, missing
/// function pointers, names already registered. The library is never unloaded.
pub fn load(path: &Path, registry: &mut PluginRegistry) -> Result<LoadedPlugin, CliError> {
    let shown = path.display();
    if !path.is_file() {
        return Err(CliError::Usage(format!("plugin library {shown}: no such file")));
    }
    // SAFETY: loading runs the library's initialisers; loading a library is inherently
    // trusting it — the user asked for this one.
    // A bare file name would make the dynamic loader search the system's library path:
    // load exactly the file that was checked above.
    let absolute = if path.is_absolute() {
        path.to_path_buf()
    } else {
        std::env::current_dir().map_err(|e| CliError::Usage(format!("plugin library {shown}: {e}")))?.join(path)
    };
    let lib = unsafe { libloading::Library::new(&absolute) }
        .map_err(|e| CliError::Usage(format!("cannot load plugin library {shown}: {e}")))?;
    // Never unloaded (see the module docs).
    let lib: &'static libloading::Library = Box::leak(Box::new(lib));
    // SAFETY: the symbol's type is the ABI's `EntryFn`.
    let entry_fn: api::EntryFn =
        unsafe { lib.get::<api::EntryFn>(api::ENTRY_SYMBOL_NUL) }.map(|s| *s).map_err(|_| {
            CliError::Usage(format!(
                "plugin library {shown} is not a mesometry plugin: it does not export `{}`",
                api::ENTRY_SYMBOL
            ))
        })?;
    // SAFETY: an `EntryFn` takes no arguments; the plugin's code catches its panics.
    let entry_ptr = unsafe { entry_fn() };
    if entry_ptr.is_null() {
        return Err(CliError::Usage(format!("plugin library {shown}: its entry function returned null")));
    }
    // SAFETY: every ABI version starts its entry with these three fields.
    let head = unsafe { &*entry_ptr.cast::<EntryHead>() };
    if !api::abi_compatible(head.abi_major, head.abi_minor) {
        return Err(CliError::Usage(format!(
            "plugin library {shown} was built for plugin ABI {}.{}, but this mesometry supports ABI {}.{} \
             (major version {} only); rebuild the plugin against mesometry-plugin-api {}.x",
            head.abi_major,
            head.abi_minor,
            api::ABI_MAJOR,
            api::ABI_MINOR,
            api::ABI_MAJOR,
            api::ABI_MAJOR
        )));
    }
    if head.struct_size < api::MIN_ENTRY_SIZE {
        return Err(CliError::Usage(format!(
            "plugin library {shown}: its entry struct has {} bytes, ABI {}.{} needs at least {}",
            head.struct_size,
            head.abi_major,
            head.abi_minor,
            api::MIN_ENTRY_SIZE
        )));
    }
    // SAFETY: same major version and at least the fields this host reads.
    let e: &'static api::PluginEntry = unsafe { &*entry_ptr };
    let bad = |what: &str| CliError::Usage(format!("plugin library {shown}: {what}"));
    // SAFETY (strings): static NUL-terminated strings per the ABI.
    let name = unsafe { entry_str(e.name, "name", path)? }.ok_or_else(|| bad("the plugin has no name"))?;
    let version = unsafe { entry_str(e.version, "version", path)? }.unwrap_or_default();
    let free = e.free_buffer.ok_or_else(|| bad("the plugin has no free_buffer function"))?;

    let mut analysis: Option<DynamicAnalysis> = None;
    if e.capabilities & api::capabilities::ANALYSIS != 0 {
        let analyze = e.analyze.ok_or_else(|| bad("announces an analysis but has no analyze function"))?;
        let a_name = unsafe { entry_str(e.analysis_name, "analysis name", path)? }
            .filter(|n| !n.trim().is_empty())
            .ok_or_else(|| bad("its analysis has no name"))?;
        let description =
            unsafe { entry_str(e.analysis_description, "analysis description", path)? }.unwrap_or_default();
        analysis = Some(DynamicAnalysis { name: a_name, description, path: path.to_path_buf(), analyze, free });
    }
    let mut importer: Option<DynamicImporter> = None;
    if e.capabilities & api::capabilities::MODEL_IMPORTER != 0 {
        let import = e.import.ok_or_else(|| bad("announces a model importer but has no import function"))?;
        let i_name = unsafe { entry_str(e.importer_name, "importer name", path)? }
            .filter(|n| !n.trim().is_empty())
            .ok_or_else(|| bad("its model importer has no name"))?;
        let description =
            unsafe { entry_str(e.importer_description, "importer description", path)? }.unwrap_or_default();
        let extensions: Vec<String> = unsafe { entry_str(e.extensions, "extension list", path)? }
            .unwrap_or_default()
            .split(',')
            .map(|x| x.trim().trim_start_matches('.').to_ascii_lowercase())
            .filter(|x| !x.is_empty())
            .collect();
        if extensions.is_empty() {
            return Err(bad("its model importer handles no file extension"));
        }
        importer =
            Some(DynamicImporter { name: i_name, description, extensions, path: path.to_path_buf(), import, free });
    }
    if analysis.is_none() && importer.is_none() {
        return Err(bad("the plugin provides neither an analysis nor a model importer"));
    }
    // Check both names before registering either, so a refusal leaves the registry as it was.
    if let Some(a) = &analysis {
        if registry.analysis(&a.name).is_some() {
            return Err(bad(&format!("an analysis called '{}' is already registered", a.name)));
        }
    }
    if let Some(i) = &importer {
        if registry.importers().any(|(r, _)| r.name() == i.name) {
            return Err(bad(&format!("a model importer called '{}' is already registered", i.name)));
        }
    }
    let loaded = LoadedPlugin {
        path: path.to_path_buf(),
        name,
        version,
        abi: (head.abi_major, head.abi_minor),
        analysis: analysis.as_ref().map(|a| a.name.clone()),
        importer: importer.as_ref().map(|i| i.name.clone()),
        extensions: importer.as_ref().map(|i| i.extensions.clone()).unwrap_or_default(),
    };
    let origin = PluginOrigin::Dynamic(path.to_path_buf());
    if let Some(a) = analysis {
        registry.register_analysis_from(Arc::new(a), origin.clone()).map_err(|e| bad(&e.to_string()))?;
    }
    if let Some(i) = importer {
        registry.register_importer_from(Arc::new(i), origin).map_err(|e| bad(&e.to_string()))?;
    }
    Ok(loaded)
}

/// Copies a plugin's output buffer and hands it back to the plugin to free.
///
/// # Safety
/// `out` must have been filled by the plugin whose `free` is given (or be empty).
unsafe fn take_buffer(mut out: api::PluginBuffer, free: api::FreeBufferFn) -> Vec<u8> {
    // SAFETY: the plugin filled it with `len` bytes that live until freed.
    let bytes = unsafe { out.as_bytes() }.to_vec();
    if !out.ptr.is_null() {
        // SAFETY: returned to the allocator that made it.
        unsafe { free(&mut out) };
    }
    bytes
}

/// The C input of one analysis call: arrays owned here, borrowed by [`api::AnalysisInput`].
struct HostInput {
    points: Vec<f64>,
    deviations: Vec<f64>,
    faces: Vec<u32>,
    on_boundary: Vec<u8>,
    inliers: Vec<u8>,
    face_feature: Vec<u32>,
    model_json: Vec<u8>,
}

impl HostInput {
    fn new(ctx: &AnalysisContext) -> HostInput {
        let n = ctx.points.len();
        let mut points = Vec::with_capacity(3 * n);
        for p in ctx.points {
            points.extend_from_slice(&[p.x, p.y, p.z]);
        }
        let deviations = ctx.correspondences.iter().map(|c| c.map_or(f64::NAN, |c| c.signed_distance)).collect();
        let faces = ctx.correspondences.iter().map(|c| c.map_or(api::NO_INDEX, |c| c.face)).collect();
        let on_boundary = ctx.correspondences.iter().map(|c| u8::from(c.is_some_and(|c| c.on_boundary))).collect();
        let inliers = ctx.inliers.iter().map(|&b| u8::from(b)).collect();
        let face_feature = ctx.model.faces.iter().map(|f| f.feature.map_or(api::NO_INDEX, |id| id.0)).collect();
        let model_json = model_info(ctx).to_json().to_string().into_bytes();
        HostInput { points, deviations, faces, on_boundary, inliers, face_feature, model_json }
    }

    /// The C view; valid while `self` is alive and unmodified.
    fn raw(&self) -> api::AnalysisInput {
        api::AnalysisInput {
            struct_size: std::mem::size_of::<api::AnalysisInput>(),
            point_count: self.deviations.len(),
            points: self.points.as_ptr(),
            deviations: self.deviations.as_ptr(),
            faces: self.faces.as_ptr(),
            on_boundary: self.on_boundary.as_ptr(),
            inliers: self.inliers.as_ptr(),
            face_count: self.face_feature.len(),
            face_feature: self.face_feature.as_ptr(),
            model_json: self.model_json.as_ptr(),
            model_json_len: self.model_json.len(),
        }
    }
}

/// The model description a plugin's analysis receives.
fn model_info(ctx: &AnalysisContext) -> api::ModelInfo {
    let m = ctx.scan_to_model.to_homogeneous();
    api::ModelInfo {
        name: ctx.model.name.clone(),
        features: ctx
            .model
            .features
            .iter()
            .map(|f| api::FeatureInfo {
                name: f.name.clone(),
                label: f.label.clone(),
                nominals: f
                    .nominals
                    .iter()
                    .map(|n| api::NominalInfo { name: n.name.clone(), value: n.value, unit: n.unit.clone() })
                    .collect(),
            })
            .collect(),
        options: ctx.options.clone(),
        surface_uncertainty_um: ctx.surface_uncertainty_um,
        scan_to_model: std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)])),
    }
}

/// A plugin's analysis as a host [`FeatureAnalysis`].
struct DynamicAnalysis {
    name: String,
    description: String,
    path: PathBuf,
    analyze: api::AnalyzeFn,
    free: api::FreeBufferFn,
}

impl DynamicAnalysis {
    fn failed(&self, message: impl std::fmt::Display) -> AnalysisError {
        AnalysisError::Failed(format!("plugin {} ({}): {message}", self.name, self.path.display()))
    }
}

impl FeatureAnalysis for DynamicAnalysis {
    fn name(&self) -> &str {
        &self.name
    }

    fn description(&self) -> &str {
        &self.description
    }

    fn analyze(&self, ctx: &AnalysisContext) -> Result<ReportSection, AnalysisError> {
        ctx.validate()?;
        let input = HostInput::new(ctx);
        let raw = input.raw();
        let mut out = api::PluginBuffer::EMPTY;
        // SAFETY: `raw` points into `input`, alive and unmodified during the call; the
        // plugin catches its own panics.
        let code = unsafe { (self.analyze)(&raw, &mut out) };
        // SAFETY: filled by this plugin.
        let bytes = unsafe { take_buffer(out, self.free) };
        match code {
            api::status::OK => {
                let mut s: ReportSection = serde_json::from_slice(&bytes)
                    .map_err(|e| self.failed(format!("its result is not a report section: {e}")))?;
                if s.source.is_none() {
                    s.source = Some(self.name.clone());
                }
                Ok(s)
            }
            code => {
                let msg = String::from_utf8_lossy(&bytes);
                let msg = if msg.trim().is_empty() {
                    format!("failed with status {code} and no message")
                } else {
                    msg.into_owned()
                };
                Err(self.failed(msg))
            }
        }
    }
}

/// A plugin's importer as a host [`ModelImporter`].
struct DynamicImporter {
    name: String,
    description: String,
    extensions: Vec<String>,
    path: PathBuf,
    import: api::ImportFn,
    free: api::FreeBufferFn,
}

/// `line N` from a message starting `line N:`.
fn line_position(msg: &str) -> Option<String> {
    let rest = msg.strip_prefix("line ")?;
    let digits: String = rest.chars().take_while(char::is_ascii_digit).collect();
    (!digits.is_empty() && rest[digits.len()..].starts_with(':')).then(|| format!("line {digits}"))
}

impl ModelImporter for DynamicImporter {
    fn name(&self) -> &str {
        &self.name
    }

    fn extensions(&self) -> Vec<String> {
        self.extensions.clone()
    }

    fn description(&self) -> &str {
        &self.description
    }

    fn import(&self, src: &ModelSource) -> Result<Model, ImportError> {
        let path = src.path.to_string_lossy();
        let mut out = api::PluginBuffer::EMPTY;
        // SAFETY: the path and bytes are alive during the call; the plugin catches panics.
        let code = unsafe { (self.import)(path.as_ptr(), path.len(), src.bytes.as_ptr(), src.bytes.len(), &mut out) };
        // SAFETY: filled by this plugin.
        let bytes = unsafe { take_buffer(out, self.free) };
        let who = format!("model importer {} ({})", self.name, self.path.display());
        if code != api::status::OK {
            let msg = String::from_utf8_lossy(&bytes).into_owned();
            return Err(ImportError::Malformed { position: line_position(&msg), message: format!("{who}: {msg}") });
        }
        mesometry_formats::model_json::parse_model_json(&bytes, src.path).map_err(|e| ImportError::Malformed {
            message: format!("{who} produced an unusable model JSON: {e}"),
            position: None,
        })
    }
}

#[cfg(test)]
mod tests {
    //! These tests build the example plugin (`plugins/example-dynamic`) and its broken
    //! variants with cargo, then load them like a user would.
    use super::*;
    use mesometry_core::deviation::point_deviations;
    use mesometry_core::index::ModelIndex;
    use mesometry_core::sample::{sample_surface, SampleOptions};
    use mesometry_core::Point3;
    use nalgebra::Isometry3;
    use rand::SeedableRng;
    use rand_distr_free::gaussian;
    use std::collections::BTreeMap;
    use std::sync::{Mutex, OnceLock};

    /// A tiny Box–Muller normal generator (rand_distr is not a dependency).
    mod rand_distr_free {
        use rand::Rng;
        pub fn gaussian(rng: &mut impl Rng) -> f64 {
            let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
            let u2: f64 = rng.random();
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        }
    }

    /// Builds the example plugin (`feature` None: the normal build under target/release;
    /// else the variant, built in target/plugin-variants/build and copied to
    /// target/plugin-variants/<feature>) and returns the library.
    pub(crate) fn example_plugin(feature: Option<&str>) -> PathBuf {
        static BUILT: OnceLock<Mutex<BTreeMap<String, PathBuf>>> = OnceLock::new();
        let mut built = BUILT.get_or_init(Default::default).lock().unwrap_or_else(|p| p.into_inner());
        let key = feature.unwrap_or("").to_owned();
        if let Some(p) = built.get(&key) {
            return p.clone();
        }
        let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
        let target = std::env::var_os("CARGO_TARGET_DIR").map_or_else(|| root.join("target"), PathBuf::from);
        let name = format!("{}mesometry_example_dynamic{}", std::env::consts::DLL_PREFIX, std::env::consts::DLL_SUFFIX);
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        let mut cmd = std::process::Command::new(cargo);
        cmd.current_dir(&root).args(["build", "--release", "--quiet", "-p", "mesometry-example-dynamic"]);
        // The variants share one target dir (their dependencies are built once; a switch
        // of features rebuilds only the example crate), each copied to its own folder.
        let variants = target.join("plugin-variants");
        if let Some(f) = feature {
            cmd.args(["--features", f]).arg("--target-dir").arg(variants.join("build"));
        }
        assert!(cmd.status().expect("run cargo").success(), "building the example plugin ({feature:?}) failed");
        let lib = match feature {
            None => target.join("release").join(&name),
            Some(f) => {
                let built = variants.join("build").join("release").join(&name);
                let dir = variants.join(f);
                std::fs::create_dir_all(&dir).unwrap();
                // Copy, then rename over the old copy: a new file, never rewritten in place
                // (another process may have the old one mapped).
                let tmp = dir.join(format!("{name}.{}.tmp", std::process::id()));
                std::fs::copy(&built, &tmp).unwrap();
                std::fs::rename(&tmp, dir.join(&name)).unwrap();
                dir.join(&name)
            }
        };
        assert!(lib.is_file(), "{} was not built", lib.display());
        built.insert(key, lib.clone());
        lib
    }

    fn washer_model(registry: &PluginRegistry, text: &str) -> Result<Model, ImportError> {
        let path = Path::new("part.washer");
        let imp = registry.importer_for(path).expect("the washer importer is registered");
        imp.import(&ModelSource { path, bytes: text.as_bytes() })
    }

    const WASHER: &str = "# LIGA washer\nouter_diameter = 800\ninner_diameter = 300\nthickness = 150 # µm\n";
    const WASHER_WITH_FLAT: &str = "outer_diameter = 800\ninner_diameter = 300\nthickness = 150\nflat_distance = 360\n";

    #[test]
    fn loads_the_example_and_imports_a_watertight_washer() {
        let lib = example_plugin(None);
        let mut reg = PluginRegistry::new();
        let loaded = load(&lib, &mut reg).unwrap();
        assert_eq!(loaded.name, "mesometry-example-dynamic");
        assert_eq!(loaded.abi, (api::ABI_MAJOR, api::ABI_MINOR));
        assert_eq!(loaded.analysis.as_deref(), Some("example-flatness"));
        assert_eq!(loaded.importer.as_deref(), Some("washer"));
        let (_, origin) = reg.analyses().next().unwrap();
        assert_eq!(origin, &PluginOrigin::Dynamic(lib.clone()));
        // Loading it again is refused (names are unique) and leaves the registry whole.
        let e = load(&lib, &mut reg).unwrap_err().to_string();
        assert!(e.contains("already registered"), "{e}");
        assert_eq!(reg.analyses().count(), 1);

        // The round washer: the tessellation is the prism over the inscribed n-gons.
        let m = washer_model(&reg, WASHER).unwrap();
        m.validate().unwrap();
        assert!(m.mesh.check_closed().is_closed_and_oriented(), "{:?}", m.mesh.check_closed());
        assert_eq!(m.faces.len(), 4);
        for (f, name) in ["top", "bottom", "outer rim", "bore"].iter().enumerate() {
            assert_eq!(m.features[f].name, *name);
        }
        let (big_r, r, t): (f64, f64, f64) = (400.0, 150.0, 150.0);
        let exact = std::f64::consts::PI / 4.0 * (800.0f64.powi(2) - 300.0f64.powi(2)) * t;
        let v = m.mesh.volume();
        // The vertices lie on the circles: the mesh misses the outer circular segments and
        // adds the inner ones. A circle's segments cover at most circumference × sagitta,
        // and the sagitta is at most the model's chordal tolerance ε, so
        // 0 < V_exact − V_mesh ≤ 2πR·ε·t (the inner segments only reduce the deficit).
        let eps = m.chordal_tolerance;
        assert!(eps > 0.0 && eps <= 0.5, "chordal tolerance {eps}");
        let bound = std::f64::consts::TAU * big_r * eps * t;
        eprintln!(
            "round washer: V_exact − V_mesh = {:.1} µm³ (bound {bound:.1}, {:.2e} relative)",
            exact - v,
            (exact - v) / exact
        );
        assert!(exact - v > 0.0 && exact - v <= bound, "V_mesh {v}, exact {exact}, bound {bound}");
        // And exactly the n-gon prism (n/2)·sin(2π/n)·(R² − r²)·t, to summation rounding.
        let n = m.mesh.vertices.len() / 4;
        let prism = n as f64 / 2.0 * (std::f64::consts::TAU / n as f64).sin() * (big_r * big_r - r * r) * t;
        assert!((v - prism).abs() <= 1e-9 * prism, "V_mesh {v}, n-gon prism {prism}");
        assert_eq!(m.mesh.face_ids.iter().filter(|&&f| f == 1).count(), 2 * n);

        // With the anti-rotation flat at x = f: the circle minus the segment beyond the
        // chord, V = t·(πR² − (R²·acos(f/R) − f·√(R² − f²)) − πr²). The flat is meshed
        // exactly; the arcs' chords bound the difference as above, now on both circles.
        let m = washer_model(&reg, WASHER_WITH_FLAT).unwrap();
        m.validate().unwrap();
        assert!(m.mesh.check_closed().is_closed_and_oriented(), "{:?}", m.mesh.check_closed());
        assert_eq!(m.features[4].name, "flat");
        assert_eq!(m.features[4].nominal("distance"), Some(360.0));
        let f = 360.0f64;
        let segment = big_r * big_r * (f / big_r).acos() - f * (big_r * big_r - f * f).sqrt();
        let exact = t * (std::f64::consts::PI * (big_r * big_r - r * r) - segment);
        let v = m.mesh.volume();
        let eps = m.chordal_tolerance;
        let bound = std::f64::consts::TAU * (big_r + r) * eps * t;
        eprintln!("flatted washer: V_exact − V_mesh = {:.1} µm³ (bound {bound:.1})", exact - v);
        assert!((exact - v).abs() <= bound, "V_mesh {v}, exact {exact}, bound {bound}");
        // Every mesh vertex on the outer side lies on the rim's circle or on the flat.
        for p in &m.mesh.vertices {
            let rho = (p.x * p.x + p.y * p.y).sqrt();
            let on_rim = (rho - big_r).abs() < 1e-9 && p.x <= f + 1e-9;
            let on_flat = (p.x - f).abs() < 1e-9 && rho <= big_r + 1e-9;
            let on_bore = (rho - r).abs() < 1e-9;
            assert!(on_rim || on_flat || on_bore, "vertex {p} off the outline");
        }
    }

    #[test]
    fn malformed_washer_reports_the_line() {
        let mut reg = PluginRegistry::new();
        load(&example_plugin(None), &mut reg).unwrap();
        let e =
            washer_model(&reg, "outer_diameter = 800\n# bore\ninner_diameter = 3OO\nthickness = 150\n").unwrap_err();
        match &e {
            ImportError::Malformed { message, position } => {
                assert_eq!(position.as_deref(), Some("line 3"));
                assert!(message.contains("line 3: inner_diameter = '3OO' is not a positive length"), "{message}");
                assert!(message.contains("model importer washer ("), "{message}");
            }
            other => panic!("unexpected {other:?}"),
        }
        assert_eq!(line_position("line 12: x").as_deref(), Some("line 12"));
        assert_eq!(line_position("lines 1: x"), None);
        assert_eq!(line_position("line 4x"), None);
    }

    /// The as-built washer scanned: points sampled on the nominal washer, the top surface
    /// tilted by 1 mrad about y and all points given Gaussian noise (σ 0.2 µm); the
    /// correspondences against the nominal model are what the host hands to analyses.
    /// Truth: the flatness and mean deviation of the top's and bottom's points computed
    /// here, independently, from the core's own feature selection and correspondences.
    #[test]
    fn analysis_matches_an_independent_computation() {
        let mut reg = PluginRegistry::new();
        load(&example_plugin(None), &mut reg).unwrap();
        let model = washer_model(&reg, WASHER).unwrap();
        let cloud = sample_surface(&model, &SampleOptions { spacing: 12.0, face_ids: true }).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let points: Vec<Point3> = cloud
            .points
            .iter()
            .map(|p| {
                let tilt = if (p.z - 150.0).abs() < 1e-6 { 1e-3 * p.x } else { 0.0 };
                Point3::new(p.x, p.y, p.z + tilt + 0.2 * gaussian(&mut rng))
            })
            .collect();
        let index = ModelIndex::new(&model).unwrap();
        let corr = point_deviations(&points, &index, 20.0);
        let mut inliers = vec![true; points.len()];
        inliers[0] = false;
        let mut options = BTreeMap::new();
        options.insert("min_points".to_owned(), "10".to_owned());
        let ctx = AnalysisContext {
            model: &model,
            points: &points,
            normals: None,
            correspondences: &corr,
            inliers: &inliers,
            scan_to_model: Isometry3::identity(),
            volume: None,
            options: &options,
            surface_uncertainty_um: 0.3,
        };
        let s = reg.analysis("example-flatness").unwrap().analyze(&ctx).unwrap();
        assert_eq!(s.source.as_deref(), Some("example-flatness"));
        for feature in ["top", "bottom"] {
            let d: Vec<f64> = ctx
                .points_of_feature(feature)
                .unwrap()
                .into_iter()
                .flat_map(|(_, ix)| ix)
                .map(|i| corr[i].unwrap().signed_distance)
                .collect();
            assert!(d.len() > 1000, "{feature}: {} points", d.len());
            let max = d.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            let min = d.iter().cloned().fold(f64::INFINITY, f64::min);
            let mean = d.iter().sum::<f64>() / d.len() as f64;
            let row = |n: &str| s.row(&format!("{feature} {n}")).unwrap_or_else(|| panic!("{feature} {n}: {s:?}"));
            // max − min is exact arithmetic on the same f64s; the mean differs only by
            // summation order (≈ n·ulp of the sum).
            assert_eq!(row("flatness").measured, Some(max - min), "{feature}");
            assert!((row("mean deviation").measured.unwrap() - mean).abs() < 1e-12 * d.len() as f64);
            assert_eq!(row("points").measured, Some(d.len() as f64));
            let u = row("mean deviation").uncertainty.unwrap();
            assert!((0.3..0.31).contains(&u), "{feature}: u {u}"); // dominated by the 0.3 µm surface term
        }
        // The physics behind the numbers: the top tilts by 1 mrad over its 800 µm
        // diameter (0.8 µm) plus noise; the bottom shows noise only (σ 0.2 µm, a few σ
        // each way among ~4000 points).
        let top = s.row("top flatness").unwrap().measured.unwrap();
        let bottom = s.row("bottom flatness").unwrap().measured.unwrap();
        assert!(top > 0.8 && top < 0.8 + 2.0, "top flatness {top}");
        assert!(bottom > 0.8 && bottom < 2.0, "bottom flatness {bottom}");
    }

    #[test]
    fn panicking_plugin_fails_its_analysis_and_the_host_survives() {
        let mut reg = PluginRegistry::new();
        let lib = example_plugin(Some("panic-in-analysis"));
        load(&lib, &mut reg).unwrap();
        let model = washer_model(&reg, WASHER).unwrap();
        let options = BTreeMap::new();
        let ctx = AnalysisContext {
            model: &model,
            points: &[],
            normals: None,
            correspondences: &[],
            inliers: &[],
            scan_to_model: Isometry3::identity(),
            volume: None,
            options: &options,
            surface_uncertainty_um: 0.0,
        };
        let a = reg.analysis("example-flatness").unwrap();
        for _ in 0..2 {
            match a.analyze(&ctx) {
                Err(AnalysisError::Failed(m)) => {
                    assert!(m.starts_with(&format!("plugin example-flatness ({}): panicked: ", lib.display())), "{m}");
                    assert!(m.contains("deliberate panic"), "{m}");
                }
                other => panic!("expected a failure, got {other:?}"),
            }
        }
    }

    #[test]
    fn wrong_abi_is_refused_with_both_versions() {
        let lib = example_plugin(Some("wrong-abi"));
        let mut reg = PluginRegistry::new();
        let e = load(&lib, &mut reg).unwrap_err();
        assert_eq!(e.exit_code(), 2);
        let m = e.to_string();
        assert!(m.contains(&lib.display().to_string()), "{m}");
        assert!(m.contains(&format!("built for plugin ABI {}.{}", api::ABI_MAJOR + 1, api::ABI_MINOR)), "{m}");
        assert!(m.contains(&format!("supports ABI {}.{}", api::ABI_MAJOR, api::ABI_MINOR)), "{m}");
        assert_eq!(reg.analyses().count(), 0);
    }

    #[test]
    fn short_entry_is_refused() {
        let lib = example_plugin(Some("short-entry"));
        let mut reg = PluginRegistry::new();
        let e = load(&lib, &mut reg).unwrap_err();
        assert_eq!(e.exit_code(), 2);
        let m = e.to_string();
        assert!(
            m.contains(&format!(
                "entry struct has 16 bytes, ABI {}.{} needs at least {}",
                api::ABI_MAJOR,
                api::ABI_MINOR,
                api::MIN_ENTRY_SIZE
            )),
            "{m}"
        );
    }

    #[test]
    fn non_plugins_are_refused() {
        let mut reg = PluginRegistry::new();
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nothing.so");
        assert!(load(&missing, &mut reg).unwrap_err().to_string().contains("no such file"));
        let junk = dir.path().join("junk.so");
        std::fs::write(&junk, b"not a library").unwrap();
        let e = load(&junk, &mut reg).unwrap_err();
        assert_eq!(e.exit_code(), 2);
        assert!(e.to_string().starts_with("cannot load plugin library"), "{e}");
    }

    /// The section schema of the ABI and core's `ReportSection` are the same JSON: a
    /// section with every field set survives api → JSON → core → JSON → api.
    #[test]
    fn section_json_round_trips_through_core() {
        let s = api::Section {
            title: "Flatness".into(),
            source: Some("x".into()),
            rows: vec![
                api::Row {
                    name: "a".into(),
                    nominal: Some(1.0),
                    measured: Some(1.5),
                    deviation: Some(0.5),
                    uncertainty: Some(0.1),
                    unit: "um".into(),
                    reference: Some(1.4),
                },
                api::Row::measured("b", -2.0, "count"),
            ],
            notes: vec!["n1".into(), "n2".into()],
            figures: vec![api::Figure {
                caption: "c".into(),
                svg: "<svg xmlns=\"http://www.w3.org/2000/svg\"/>".into(),
            }],
        };
        let core: ReportSection = serde_json::from_value(s.to_json()).unwrap();
        assert_eq!(core.rows[0].reference, Some(1.4));
        assert_eq!(core.rows[1].nominal, None);
        assert_eq!(core.figures[0].caption, "c");
        let back = api::Section::from_json(&serde_json::to_value(&core).unwrap()).unwrap();
        assert_eq!(back, s);
        // Optional fields left out on both sides.
        let bare = api::Section { source: None, figures: vec![], ..s.clone() };
        let core: ReportSection = serde_json::from_value(bare.to_json()).unwrap();
        assert_eq!(serde_json::to_value(&core).unwrap(), bare.to_json());
    }
}
