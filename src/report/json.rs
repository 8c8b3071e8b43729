//! report.json: the [`CompareReport`] plus what the writer decided (colour range, file
//! names). NaN statistics (a feature no point reached) are written as `null`.
use super::{CompareReport, ColourScale, ReportError, WrittenFiles};
use serde::Serialize;

/// The colour mapping of the figures, so a script can reproduce them.
#[derive(Serialize)]
struct ErrorMapInfo {
    range_um: f64,
    colour_map: &'static str,
    unassigned_rgb: [u8; 3],
    width: usize,
    height: usize,
}

/// File names relative to the report directory.
#[derive(Serialize)]
struct FileNames {
    html: String,
    errormaps: Vec<String>,
    ply: String,
    features_csv: String,
    faces_csv: String,
}

#[derive(Serialize)]
struct Document<'a> {
    generator: String,
    #[serde(flatten)]
    report: &'a CompareReport,
    error_map: ErrorMapInfo,
    files: FileNames,
}

fn name(p: &std::path::Path) -> String {
    p.file_name().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

/// The bytes of report.json (pretty-printed).
pub fn document(report: &CompareReport, scale: &ColourScale, files: &WrittenFiles) -> Result<Vec<u8>, ReportError> {
    let doc = Document {
        generator: format!("mesometry {}", env!("CARGO_PKG_VERSION")),
        report,
        error_map: ErrorMapInfo {
            range_um: scale.range_um,
            colour_map: "ColorBrewer RdYlBu reversed: blue = negative (material missing), \
                         red = positive (material outside nominal), saturated beyond ±range_um",
            unassigned_rgb: super::errormap::UNASSIGNED,
            width: super::errormap::WIDTH,
            height: super::errormap::HEIGHT,
        },
        files: FileNames {
            html: name(&files.html),
            errormaps: files.errormaps.iter().map(|p| name(p)).collect(),
            ply: name(&files.ply),
            features_csv: name(&files.features_csv),
            faces_csv: name(&files.faces_csv),
        },
    };
    let mut v = serde_json::to_vec_pretty(&doc)?;
    v.push(b'\n');
    Ok(v)
}

/// report.json's content without the per-face table (which can run to thousands of
/// rows) and without the figures' drawings (their captions stay): what `compare --json`
/// prints.
pub fn summary(report: &CompareReport) -> serde_json::Value {
    let mut v = serde_json::to_value(report).unwrap_or(serde_json::Value::Null);
    if let Some(dev) = v.get_mut("deviation").and_then(|d| d.as_object_mut()) {
        dev.remove("per_face");
    }
    if let Some(sections) = v.get_mut("sections").and_then(|s| s.as_array_mut()) {
        for f in sections.iter_mut().filter_map(|s| s.get_mut("figures")).filter_map(|f| f.as_array_mut()).flatten() {
            if let Some(f) = f.as_object_mut() {
                f.remove("svg");
            }
        }
    }
    v
}
