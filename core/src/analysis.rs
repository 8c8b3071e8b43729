//! Analyses of a registered scan — the plugin traits, what an analysis is given, what it
//! returns, and the registry the host looks plugins up in.
//!
//! An analysis ([`FeatureAnalysis`]) receives an [`AnalysisContext`]: the scan in the
//! model frame, each point's correspondence (face, foot point, signed deviation), the
//! registration's inlier flags, the model with its feature labels and nominal values, and
//! — when the scan was a volume — the interior voids. It returns a [`ReportSection`]: plain
//! data (rows of name / nominal / measured / deviation / uncertainty / unit, notes,
//! figures). Rendering is the report's job; an analysis never writes files.
//!
//! A [`ModelImporter`] is a CAD source: it turns a file into a [`Model`].
//!
//! Built-in analyses live in their own crates (`plugins/gear`, …) and depend on this crate
//! only; third-party analyses arrive through the C ABI of `mesometry-plugin-api` and are
//! wrapped by the host into the same traits.
//!
//! # Example
//! ```
//! use mesometry_core::analysis::{AnalysisContext, AnalysisError, FeatureAnalysis, PluginRegistry, ReportRow, ReportSection};
//! use std::sync::Arc;
//!
//! struct PointCount;
//! impl FeatureAnalysis for PointCount {
//!     fn name(&self) -> &str { "count" }
//!     fn analyze(&self, ctx: &AnalysisContext) -> Result<ReportSection, AnalysisError> {
//!         let mut s = ReportSection::new("Points", self.name());
//!         s.rows.push(ReportRow::measured("points", ctx.points.len() as f64, "count"));
//!         Ok(s)
//!     }
//! }
//! let mut reg = PluginRegistry::new();
//! reg.register_analysis(Arc::new(PointCount)).unwrap();
//! assert!(reg.analysis("count").is_some());
//! assert!(reg.register_analysis(Arc::new(PointCount)).is_err()); // names are unique
//! ```
use crate::error::CoreError;
use crate::model::{FeatureId, Model};
use crate::register::Correspondence;
use crate::volume::voids::VoidReport;
use crate::{Point3, Vector3};
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use thiserror::Error;

/// One row of a report section: a measured quantity beside its nominal value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReportRow {
    /// What is measured (`outer hub radius`).
    pub name: String,
    /// Nominal (as-drawn) value.
    #[serde(default)]
    pub nominal: Option<f64>,
    /// Measured (as-built) value.
    #[serde(default)]
    pub measured: Option<f64>,
    /// Measured − nominal.
    #[serde(default)]
    pub deviation: Option<f64>,
    /// Standard uncertainty of the measured value (1σ).
    #[serde(default)]
    pub uncertainty: Option<f64>,
    /// Unit of the values (`um`, `deg`, `count`, `um3`, `%`, `1`).
    pub unit: String,
    /// A reference (true) value when one is known — the injected truth of a simulation,
    /// a calibrated artefact's certificate value.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference: Option<f64>,
}

impl ReportRow {
    /// A measured value with its nominal: the deviation is `measured − nominal`.
    ///
    /// # Example
    /// ```
    /// use mesometry_core::analysis::ReportRow;
    /// let r = ReportRow::against_nominal("inner hub radius", 100.0, 101.2, Some(0.05), "um");
    /// assert!((r.deviation.unwrap() - 1.2).abs() < 1e-12);
    /// ```
    pub fn against_nominal(name: impl Into<String>, nominal: f64, measured: f64, uncertainty: Option<f64>, unit: &str) -> Self {
        ReportRow {
            name: name.into(),
            nominal: Some(nominal),
            measured: Some(measured),
            deviation: Some(measured - nominal),
            uncertainty,
            unit: unit.into(),
            reference: None,
        }
    }

    /// A measured value without a nominal (a count, a form error, a position).
    pub fn measured(name: impl Into<String>, measured: f64, unit: &str) -> Self {
        ReportRow {
            name: name.into(),
            nominal: None,
            measured: Some(measured),
            deviation: None,
            uncertainty: None,
            unit: unit.into(),
            reference: None,
        }
    }

    /// Sets the standard uncertainty (builder style).
    pub fn with_uncertainty(mut self, u: f64) -> Self {
        self.uncertainty = Some(u);
        self
    }
}

/// A figure of a report section: an SVG drawing (self-contained, no scripts, no external
/// references) and its caption. The HTML report inlines it; report.json carries it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Figure {
    /// Caption (`Surface defects beyond ±3 µm, top view`).
    pub caption: String,
    /// The drawing: one `<svg …>…</svg>` element.
    pub svg: String,
}

/// A titled table of results from one analysis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReportSection {
    /// Title (`Gear dimensions (Table 3)`).
    pub title: String,
    /// The analysis (plugin) that made it, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// The rows.
    #[serde(default)]
    pub rows: Vec<ReportRow>,
    /// Remarks: method, warnings, conventions.
    #[serde(default)]
    pub notes: Vec<String>,
    /// Figures.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub figures: Vec<Figure>,
}

impl ReportSection {
    /// An empty section with a title, made by analysis `source`.
    pub fn new(title: impl Into<String>, source: &str) -> Self {
        ReportSection { title: title.into(), source: Some(source.into()), rows: Vec::new(), notes: Vec::new(), figures: Vec::new() }
    }

    /// The row called `name`, if any.
    pub fn row(&self, name: &str) -> Option<&ReportRow> {
        self.rows.iter().find(|r| r.name == name)
    }
}

/// The interior voids of a volume scan, with the voxel size they were measured at.
#[derive(Debug, Clone, Copy)]
pub struct VolumeFindings<'a> {
    /// The voids (positions in the scan frame, µm).
    pub voids: &'a VoidReport,
    /// Voxel size (x, y, z) of the volume the voids were found in (µm).
    pub voxel_um: [f64; 3],
}

/// Everything an analysis is given. All lengths are µm; points are in the model frame.
#[derive(Debug, Clone, Copy)]
pub struct AnalysisContext<'a> {
    /// The nominal model: faces, feature labels, nominal values.
    pub model: &'a Model,
    /// The registered scan points, model frame.
    pub points: &'a [Point3],
    /// Scan normals (model frame), when the cloud has them.
    pub normals: Option<&'a [Vector3]>,
    /// One correspondence per point: the face, foot point, outward normal and signed
    /// deviation (+ = material outside nominal); `None` when no face is within reach.
    pub correspondences: &'a [Option<Correspondence>],
    /// The registration's robust inlier flags, one per point (particles, missing data
    /// and burrs are `false`).
    pub inliers: &'a [bool],
    /// The registration: scan frame → model frame.
    pub scan_to_model: Isometry3<f64>,
    /// Voids found in the volume, when the scan was one.
    pub volume: Option<VolumeFindings<'a>>,
    /// Options given to the analysis on the command line (`--plugin-option gear.key=value`).
    pub options: &'a BTreeMap<String, String>,
    /// Standard uncertainty (1σ, µm) of the instrument's surface position along the normal
    /// (type B: the edge-threshold bias of a volume scan, a scanner's probing error) —
    /// systematic, so not reduced by averaging many points of a face. The edge bias of a
    /// volume scan depends on a surface's orientation to the voxel grid, so analyses take
    /// it as independent between faces (a radius gets `u_s`, a thickness between two
    /// faces `√2·u_s`, a pitch between two flanks `√2·u_s/cos α`) and, for a tilt,
    /// conservatively between the two ends of a face (`√2·u_s/h`). 0 when unknown.
    pub surface_uncertainty_um: f64,
}

impl<'a> AnalysisContext<'a> {
    /// Checks that the per-point slices agree in length and the points are finite.
    pub fn validate(&self) -> Result<(), AnalysisError> {
        let n = self.points.len();
        if self.correspondences.len() != n || self.inliers.len() != n || self.normals.is_some_and(|v| v.len() != n) {
            return Err(AnalysisError::InvalidContext(format!(
                "{n} points but {} correspondences, {} inlier flags and {} normals",
                self.correspondences.len(),
                self.inliers.len(),
                self.normals.map_or(n, <[Vector3]>::len)
            )));
        }
        if let Some(i) = self.points.iter().position(|p| !p.iter().all(|c| c.is_finite())) {
            return Err(AnalysisError::InvalidContext(format!("point {i} is not finite")));
        }
        Ok(())
    }

    /// Indices of the points that measure face `face`: inliers assigned to it whose foot
    /// point lies inside the face (not moved to its edge).
    pub fn points_of_face(&self, face: usize) -> Vec<usize> {
        (0..self.points.len())
            .filter(|&i| {
                self.inliers[i]
                    && self.correspondences[i].is_some_and(|c| c.face as usize == face && !c.on_boundary)
            })
            .collect()
    }

    /// Indices of the points that measure feature `name`, grouped by face (faces in model
    /// order, faces without points left out); [`AnalysisError::MissingFeature`] when the
    /// model has no such feature.
    pub fn points_of_feature(&self, name: &str) -> Result<Vec<(usize, Vec<usize>)>, AnalysisError> {
        let id = self.model.feature_id(name).ok_or_else(|| AnalysisError::MissingFeature(name.into()))?;
        let mut by_face: BTreeMap<usize, Vec<usize>> = BTreeMap::new();
        let wanted: Vec<bool> = self.model.faces.iter().map(|f| f.feature == Some(id)).collect();
        for (i, c) in self.correspondences.iter().enumerate() {
            if let Some(c) = c {
                if self.inliers[i] && !c.on_boundary && wanted.get(c.face as usize).copied().unwrap_or(false) {
                    by_face.entry(c.face as usize).or_default().push(i);
                }
            }
        }
        Ok(by_face.into_iter().collect())
    }

    /// The points of feature `name`, all faces together.
    pub fn points_of_feature_flat(&self, name: &str) -> Result<Vec<Point3>, AnalysisError> {
        Ok(self.points_of_feature(name)?.into_iter().flat_map(|(_, ix)| ix).map(|i| self.points[i]).collect())
    }

    /// The nominal value `nominal` of feature `feature`.
    pub fn nominal(&self, feature: &str, nominal: &str) -> Result<f64, AnalysisError> {
        let id: FeatureId = self.model.feature_id(feature).ok_or_else(|| AnalysisError::MissingFeature(feature.into()))?;
        self.model.feature(id).and_then(|f| f.nominal(nominal)).ok_or_else(|| AnalysisError::MissingNominal {
            feature: feature.into(),
            nominal: nominal.into(),
        })
    }

    /// The option `key` given to the analysis, parsed.
    pub fn option<T: std::str::FromStr>(&self, key: &str) -> Result<Option<T>, AnalysisError> {
        match self.options.get(key) {
            None => Ok(None),
            Some(v) => v
                .parse()
                .map(Some)
                .map_err(|_| AnalysisError::InvalidOption { key: key.into(), value: v.clone() }),
        }
    }
}

/// Why an analysis produced no section.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum AnalysisError {
    /// The model has no feature of this name (the analysis does not apply to it).
    #[error("the model has no feature '{0}'")]
    MissingFeature(String),
    /// A feature lacks a nominal value the analysis needs.
    #[error("feature '{feature}' has no nominal '{nominal}'")]
    MissingNominal {
        /// The feature.
        feature: String,
        /// The nominal value's name.
        nominal: String,
    },
    /// Too few scan points measure a feature for the fit it needs.
    #[error("{what}: {got} points measure it, {need} are needed")]
    TooFewPoints {
        /// What was to be measured.
        what: String,
        /// Points available.
        got: usize,
        /// Points needed.
        need: usize,
    },
    /// An option given to the analysis cannot be used.
    #[error("option {key}={value} cannot be used")]
    InvalidOption {
        /// The option.
        key: String,
        /// Its value.
        value: String,
    },
    /// The context is inconsistent (slice lengths, non-finite points).
    #[error("inconsistent analysis input: {0}")]
    InvalidContext(String),
    /// A fit or other core computation failed.
    #[error(transparent)]
    Core(#[from] CoreError),
    /// The analysis failed for another reason (a dynamic plugin's message, a panic).
    #[error("{0}")]
    Failed(String),
}

/// An analysis of a registered scan: the gear dimensions, sidewall angles, calibration,
/// defects. Object safe; run in parallel with other analyses on the same context.
pub trait FeatureAnalysis: Send + Sync {
    /// Registered name, unique (`gear`); what `--plugin NAME` and a model's
    /// [`Model::analyses`] refer to.
    fn name(&self) -> &str;
    /// One line for `mesometry plugins`.
    fn description(&self) -> &str {
        ""
    }
    /// Runs the analysis.
    fn analyze(&self, ctx: &AnalysisContext) -> Result<ReportSection, AnalysisError>;
}

/// A model file to import: its path and contents.
#[derive(Debug, Clone, Copy)]
pub struct ModelSource<'a> {
    /// The file's path (for messages and relative references).
    pub path: &'a Path,
    /// The file's bytes.
    pub bytes: &'a [u8],
}

/// Why an importer could not make a model. The host adds the file name.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ImportError {
    /// The file is malformed; `position` is a line or byte offset when known.
    #[error("{message}")]
    Malformed {
        /// What is wrong.
        message: String,
        /// Where (`line 3`, `byte 120`), when known.
        position: Option<String>,
    },
    /// The model built from the file is invalid.
    #[error(transparent)]
    Core(#[from] CoreError),
}

/// A CAD source: turns a file into a [`Model`] (µm).
pub trait ModelImporter: Send + Sync {
    /// Registered name, unique.
    fn name(&self) -> &str;
    /// File extensions handled, lower case, without the dot (`washer`).
    fn extensions(&self) -> Vec<String>;
    /// One line for `mesometry plugins`.
    fn description(&self) -> &str {
        ""
    }
    /// Imports a model.
    fn import(&self, src: &ModelSource) -> Result<Model, ImportError>;
}

/// Where a registered plugin came from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PluginOrigin {
    /// Compiled into mesometry.
    BuiltIn,
    /// Loaded from a dynamic library.
    Dynamic(std::path::PathBuf),
}

/// The analyses and importers the host knows, by name.
#[derive(Default, Clone)]
pub struct PluginRegistry {
    analyses: Vec<(Arc<dyn FeatureAnalysis>, PluginOrigin)>,
    importers: Vec<(Arc<dyn ModelImporter>, PluginOrigin)>,
}

impl std::fmt::Debug for PluginRegistry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PluginRegistry")
            .field("analyses", &self.analyses.iter().map(|(a, _)| a.name().to_owned()).collect::<Vec<_>>())
            .field("importers", &self.importers.iter().map(|(a, _)| a.name().to_owned()).collect::<Vec<_>>())
            .finish()
    }
}

impl PluginRegistry {
    /// An empty registry.
    pub fn new() -> Self {
        Self::default()
    }

    /// Registers a built-in analysis; an error if the name is taken or empty.
    pub fn register_analysis(&mut self, a: Arc<dyn FeatureAnalysis>) -> Result<(), CoreError> {
        self.register_analysis_from(a, PluginOrigin::BuiltIn)
    }

    /// Registers an analysis with its origin; an error if the name is taken or empty.
    pub fn register_analysis_from(&mut self, a: Arc<dyn FeatureAnalysis>, origin: PluginOrigin) -> Result<(), CoreError> {
        let name = a.name().to_owned();
        if name.trim().is_empty() {
            return Err(CoreError::InvalidInput("an analysis has an empty name".into()));
        }
        if self.analysis(&name).is_some() {
            return Err(CoreError::InvalidInput(format!("an analysis called '{name}' is already registered")));
        }
        self.analyses.push((a, origin));
        Ok(())
    }

    /// Registers a model importer with its origin; an error if the name is taken or empty.
    pub fn register_importer_from(&mut self, m: Arc<dyn ModelImporter>, origin: PluginOrigin) -> Result<(), CoreError> {
        let name = m.name().to_owned();
        if name.trim().is_empty() {
            return Err(CoreError::InvalidInput("a model importer has an empty name".into()));
        }
        if self.importers.iter().any(|(i, _)| i.name() == name) {
            return Err(CoreError::InvalidInput(format!("a model importer called '{name}' is already registered")));
        }
        self.importers.push((m, origin));
        Ok(())
    }

    /// The analysis called `name`.
    pub fn analysis(&self, name: &str) -> Option<&Arc<dyn FeatureAnalysis>> {
        self.analyses.iter().find(|(a, _)| a.name() == name).map(|(a, _)| a)
    }

    /// Every analysis, in registration order, with its origin.
    pub fn analyses(&self) -> impl Iterator<Item = (&Arc<dyn FeatureAnalysis>, &PluginOrigin)> {
        self.analyses.iter().map(|(a, o)| (a, o))
    }

    /// Every importer, in registration order, with its origin.
    pub fn importers(&self) -> impl Iterator<Item = (&Arc<dyn ModelImporter>, &PluginOrigin)> {
        self.importers.iter().map(|(a, o)| (a, o))
    }

    /// The importer for a file, chosen by its extension (case-insensitive).
    pub fn importer_for(&self, path: &Path) -> Option<&Arc<dyn ModelImporter>> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        self.importers.iter().find(|(i, _)| i.extensions().iter().any(|e| e.eq_ignore_ascii_case(&ext))).map(|(i, _)| i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::TriMesh;
    use crate::model::Feature;
    use crate::shape::Plane;
    use crate::{Face, Trim};

    fn one_face_model() -> Model {
        let plane = Plane::try_new(Point3::origin(), Vector3::z()).unwrap();
        Model {
            name: "plate".into(),
            units: Default::default(),
            faces: vec![Face::new(plane, false, Trim::Rect { u: [-1.0, 1.0], v: [-1.0, 1.0] }, Some(FeatureId(0)))],
            features: vec![Feature::new("top", None).with_nominal("z", 0.0, "um")],
            mesh: TriMesh::default(),
            chordal_tolerance: 0.0,
            analyses: Vec::new(),
        }
    }

    fn corr(face: u32, on_boundary: bool) -> Option<Correspondence> {
        Some(Correspondence {
            face,
            foot_point: Point3::origin(),
            normal: Vector3::z(),
            signed_distance: 0.0,
            uv: [0.0, 0.0],
            on_boundary,
        })
    }

    #[test]
    fn feature_points_skip_outliers_edges_and_unassigned() {
        let m = one_face_model();
        let pts = vec![Point3::origin(); 4];
        let cs = vec![corr(0, false), corr(0, true), None, corr(0, false)];
        let inl = vec![true, true, true, false];
        let opts = BTreeMap::new();
        let ctx = AnalysisContext {
            model: &m,
            points: &pts,
            normals: None,
            correspondences: &cs,
            inliers: &inl,
            scan_to_model: Isometry3::identity(),
            volume: None,
            options: &opts,
            surface_uncertainty_um: 0.0,
        };
        ctx.validate().unwrap();
        assert_eq!(ctx.points_of_feature("top").unwrap(), vec![(0, vec![0])]);
        assert_eq!(ctx.points_of_face(0), vec![0]);
        assert!(matches!(ctx.points_of_feature("bore"), Err(AnalysisError::MissingFeature(_))));
        assert_eq!(ctx.nominal("top", "z").unwrap(), 0.0);
        assert!(ctx.nominal("top", "radius").is_err());
    }

    #[test]
    fn inconsistent_context_is_refused() {
        let m = one_face_model();
        let pts = vec![Point3::origin(); 2];
        let cs = vec![None];
        let inl = vec![true, true];
        let opts = BTreeMap::new();
        let ctx = AnalysisContext {
            model: &m,
            points: &pts,
            normals: None,
            correspondences: &cs,
            inliers: &inl,
            scan_to_model: Isometry3::identity(),
            volume: None,
            options: &opts,
            surface_uncertainty_um: 0.0,
        };
        assert!(matches!(ctx.validate(), Err(AnalysisError::InvalidContext(_))));
    }

    #[test]
    fn options_parse_or_say_which() {
        let m = one_face_model();
        let mut opts = BTreeMap::new();
        opts.insert("tolerance".to_owned(), "3.5".to_owned());
        opts.insert("bad".to_owned(), "x".to_owned());
        let ctx = AnalysisContext {
            model: &m,
            points: &[],
            normals: None,
            correspondences: &[],
            inliers: &[],
            scan_to_model: Isometry3::identity(),
            volume: None,
            options: &opts,
            surface_uncertainty_um: 0.0,
        };
        assert_eq!(ctx.option::<f64>("tolerance").unwrap(), Some(3.5));
        assert_eq!(ctx.option::<f64>("missing").unwrap(), None);
        assert!(ctx.option::<f64>("bad").is_err());
    }
}
