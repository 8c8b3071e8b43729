//! The compare report: a plain data description of one comparison ([`CompareReport`]) and
//! [`write_report`], which turns it — with the registered cloud and its deviations — into
//! the files an engineer reads and a script parses:
//!
//! | file | content |
//! | --- | --- |
//! | `report.json` | everything, machine-readable |
//! | `report.html` | one self-contained page (images inlined, no scripts, no links out) |
//! | `errormap-{top,side,iso}.png` | the cloud coloured by deviation, with a µm colour bar |
//! | `deviations.ply` | points, foot-point normals, `deviation`, RGB |
//! | `features.csv`, `faces.csv` | per-feature and per-face statistics |
//!
//! Every file is written atomically (temporary name, then rename), so a crash never
//! leaves a half-written file; report.json and report.html are written last, so their
//! presence means the rest is there.
//!
//! Analyses add [`ReportSection`]s: a title, rows of name / nominal / measured /
//! deviation / uncertainty / unit, and notes. The report renders every section the same
//! way; it never needs to know which analysis made it.
mod base64;
mod csv;
mod errormap;
mod font;
mod html;
mod json;
mod ply;

use mesometry_core::deviation::{DeviationReport, PointAccounting};
use mesometry_core::register::Correspondence;
use mesometry_core::PointCloud;
use mesometry_formats::atomic::write_atomically;
use mesometry_formats::FormatError;
use rayon::prelude::*;
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use thiserror::Error;

pub use errormap::ColourScale;
#[allow(unused_imports)]
pub use mesometry_core::analysis::{Figure, ReportRow, ReportSection};

/// What was compared.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReportInputs {
    /// The scan: a cloud or stack path as given, or a description (`simulated liga-gear`).
    pub scan: String,
    /// The model: a path or a built-in part name.
    pub model: String,
    /// The units the inputs were read in (e.g. `scan um, model mm`); every length in the
    /// report itself is in micrometres.
    pub units: String,
}

/// Standard uncertainties of the registration transform (1σ), from the covariance of the
/// final least-squares pass.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TransformUncertainty {
    /// Rotation about x, y, z (µrad).
    pub rotation_urad: [f64; 3],
    /// Translation along x, y, z (µm).
    pub translation_um: [f64; 3],
}

/// The registration result as reported (the `register --json` fields).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RegistrationSummary {
    /// 4×4 homogeneous transform, row-major, mapping cloud points into the model frame.
    pub transform: [[f64; 4]; 4],
    /// RMS point-to-surface residual of the inliers after registration (µm).
    pub rms_um: f64,
    /// Iterations of the fine registration.
    pub iterations: usize,
    /// Whether the fine registration met its convergence criteria.
    pub converged: bool,
    /// Points used.
    pub points: usize,
    /// Points kept as inliers by the robust weights.
    pub inliers: usize,
    /// Standard uncertainties of the transform (not a number — `null` — for a held
    /// degree of freedom).
    pub uncertainty: TransformUncertainty,
    /// Degrees of freedom the model's shape leaves undetermined (a sphere's rotations, a
    /// lone cylinder's turn about and slide along its axis), held at the initial pose;
    /// they move no point off the surfaces, so the deviations do not depend on them.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub held_dofs: Vec<String>,
    /// Wall time of the registration (s).
    pub seconds: f64,
    /// What set the final pose (`--align`).
    pub alignment: AlignmentSummary,
}

/// The `--align` method of a registration and the features it named.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Default)]
pub struct AlignmentSummary {
    /// `best-fit`, `datums` or `features`.
    pub method: String,
    /// The named features, in order (empty for the best fit).
    pub features: Vec<String>,
}

/// Wall time of one stage of the comparison.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Timing {
    /// Stage (`extract`, `register`, `deviation`, `report`).
    pub stage: String,
    /// Seconds.
    pub seconds: f64,
}

/// An analysis that produced no section, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct AnalysisFailure {
    /// The analysis (plugin) name.
    pub plugin: String,
    /// What went wrong.
    pub message: String,
    /// True when the analysis does not apply to this model (a feature it needs is not
    /// there) and was only run because the model asks for it by default.
    pub not_applicable: bool,
    /// True when the user asked for it (`--plugin`): its failure fails the command, after
    /// the rest of the report is written.
    pub requested: bool,
    /// True when the plugin library could not be loaded (bad file, another ABI version).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub load_error: bool,
    /// True when a `--plugin-option` given to it was refused (a bad key's value): bad
    /// input, which fails the command whether or not the analysis was asked for.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub invalid_option: bool,
}

/// Everything one comparison found, as plain data.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CompareReport {
    /// What was compared.
    pub inputs: ReportInputs,
    /// The extraction summary when the scan was a stack (any JSON the extractor gives).
    pub extraction: Option<serde_json::Value>,
    /// The registration.
    pub registration: RegistrationSummary,
    /// Deviation statistics overall, per feature and per face.
    pub deviation: DeviationReport,
    /// Where every scan point went: in the deviation statistics (`used`, equal to
    /// `deviation.overall.count`) or excluded under a named reason; the counts add up to
    /// the scan's size, which is also deviations.ply's vertex count.
    pub point_accounting: PointAccounting,
    /// Analyses' results and the demo's truth table.
    pub sections: Vec<ReportSection>,
    /// Analyses that produced no section, and why.
    pub analysis_errors: Vec<AnalysisFailure>,
    /// Stage timings.
    pub timings: Vec<Timing>,
    /// Whether the data single out the pose, with the evidence (the `register --json`
    /// `"verification"` object); `null` when none was made.
    pub verification: serde_json::Value,
    /// What is wrong with or unassessed about the result, in words.
    pub warnings: Vec<String>,
}

impl CompareReport {
    /// False only when a verification was made and did not trust the pose.
    pub fn pose_trusted(&self) -> bool {
        self.verification.get("trusted").and_then(|t| t.as_bool()).unwrap_or(true)
    }

    /// The summary `compare --json` prints: report.json without the per-face table.
    pub fn summary_json(&self) -> serde_json::Value {
        json::summary(self)
    }
}

/// Paths of the files [`write_report`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WrittenFiles {
    /// report.json.
    pub json: PathBuf,
    /// report.html.
    pub html: PathBuf,
    /// errormap-top.png, errormap-side.png, errormap-iso.png.
    pub errormaps: [PathBuf; 3],
    /// deviations.ply.
    pub ply: PathBuf,
    /// features.csv.
    pub features_csv: PathBuf,
    /// faces.csv.
    pub faces_csv: PathBuf,
}

impl WrittenFiles {
    /// Every path, in the order written.
    pub fn all(&self) -> Vec<&Path> {
        let mut v: Vec<&Path> = self.errormaps.iter().map(PathBuf::as_path).collect();
        v.extend([&self.ply, &self.features_csv, &self.faces_csv, &self.json, &self.html].map(PathBuf::as_path));
        v
    }
}

/// Why the report could not be written.
#[derive(Debug, Error)]
pub enum ReportError {
    /// Creating the directory or writing a file failed.
    #[error(transparent)]
    Format(#[from] FormatError),
    /// The output directory could not be created.
    #[error("{}: cannot create the report directory: {source}", .path.display())]
    CreateDir {
        /// The directory.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The deviations do not belong to the cloud, or the cloud is malformed.
    #[error("report data are inconsistent: {0}")]
    Inconsistent(String),
    /// Serialising report.json failed.
    #[error("cannot serialise report.json: {0}")]
    Json(#[from] serde_json::Error),
    /// PNG encoding failed.
    #[error("cannot encode an error-map image: {0}")]
    Png(String),
}

impl From<ReportError> for crate::error::CliError {
    fn from(e: ReportError) -> Self {
        match e {
            ReportError::Format(f) => crate::error::CliError::Format(f),
            ReportError::CreateDir { path, source } => crate::error::CliError::Format(FormatError::io(&path, source)),
            other => crate::error::CliError::Internal(other.to_string()),
        }
    }
}

fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), FormatError> {
    write_atomically(path, |w| w.write_all(bytes).map_err(|e| FormatError::io(path, e)))
}

/// Writes the report files into `dir` (created if missing): see the [module
/// documentation](self). `cloud_model_frame` is the registered cloud (model frame) and
/// `deviations` its correspondences, one per point (from
/// [`mesometry_core::deviation::point_deviations`]).
pub fn write_report(
    dir: &Path,
    report: &CompareReport,
    cloud_model_frame: &PointCloud,
    deviations: &[Option<Correspondence>],
) -> Result<WrittenFiles, ReportError> {
    let cloud = cloud_model_frame;
    cloud.validate().map_err(|e| ReportError::Inconsistent(e.to_string()))?;
    if deviations.len() != cloud.len() {
        return Err(ReportError::Inconsistent(format!(
            "{} deviations for {} points",
            deviations.len(),
            cloud.len()
        )));
    }
    std::fs::create_dir_all(dir).map_err(|source| ReportError::CreateDir { path: dir.to_owned(), source })?;

    let values: Vec<Option<f64>> = deviations.iter().map(|c| c.map(|c| c.signed_distance)).collect();
    let finite: Vec<f64> = values.iter().flatten().copied().filter(|d| d.is_finite()).collect();
    let scale = ColourScale::robust(&finite);
    let colours: Vec<[u8; 3]> = values.par_iter().map(|&d| scale.colour(d)).collect();

    let unassigned = values.iter().filter(|d| d.is_none_or(|d| !d.is_finite())).count();
    let subtitle = format!(
        "SIGNED NORMAL DEVIATION, + = MATERIAL OUTSIDE NOMINAL. {} POINTS, {} WITHOUT A FACE",
        cloud.len(),
        unassigned
    );
    let views = errormap::View::standard();
    let pngs: Vec<Vec<u8>> = views
        .par_iter()
        .map(|v| errormap::render(v, &cloud.points, &values, &scale, &subtitle).to_png())
        .collect::<Result<_, _>>()?;

    let errormaps = views.map(|v| dir.join(format!("errormap-{}.png", v.name)));
    for (path, bytes) in errormaps.iter().zip(&pngs) {
        write_bytes(path, bytes)?;
    }
    let files = WrittenFiles {
        json: dir.join("report.json"),
        html: dir.join("report.html"),
        errormaps,
        ply: dir.join("deviations.ply"),
        features_csv: dir.join("features.csv"),
        faces_csv: dir.join("faces.csv"),
    };
    ply::write(&files.ply, cloud, deviations, &colours, scale.range_um)?;
    write_bytes(&files.features_csv, csv::features(&report.deviation).as_bytes())?;
    write_bytes(&files.faces_csv, csv::faces(&report.deviation).as_bytes())?;

    let json = json::document(report, &scale, &files)?;
    write_bytes(&files.json, &json)?;
    let page = html::page(report, &scale, &finite, unassigned, &views, &pngs);
    write_bytes(&files.html, page.as_bytes())?;
    Ok(files)
}

#[cfg(test)]
mod tests;
