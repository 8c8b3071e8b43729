//! Models: labelled faces on exact surfaces, named features with nominal values, and a
//! closed tessellation with per-triangle face ids.
use crate::error::CoreError;
use crate::face::Face;
use crate::mesh::TriMesh;
use serde::{Deserialize, Serialize};

/// Index of a [`Feature`] in [`Model::features`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(transparent)]
pub struct FeatureId(pub u32);

/// Length unit a model or cloud was authored in. Coordinates inside mesometry are always
/// micrometres; the unit records where they came from and is used on export.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Units {
    /// Micrometre (µm), the internal unit.
    #[default]
    Micrometre,
    /// Millimetre.
    Millimetre,
    /// Metre.
    Metre,
    /// Inch (25 400 µm exactly).
    Inch,
}

impl Units {
    /// Micrometres per one of this unit.
    pub fn to_micrometres(self) -> f64 {
        match self {
            Units::Micrometre => 1.0,
            Units::Millimetre => 1e3,
            Units::Metre => 1e6,
            Units::Inch => 25_400.0,
        }
    }

    /// Parse a unit name as given on the command line: `um`, `µm`, `mm`, `m`, `in`.
    pub fn parse(s: &str) -> Option<Units> {
        match s.trim().to_ascii_lowercase().as_str() {
            "um" | "µm" | "micron" | "microns" | "micrometre" | "micrometer" => Some(Units::Micrometre),
            "mm" | "millimetre" | "millimeter" => Some(Units::Millimetre),
            "m" | "metre" | "meter" => Some(Units::Metre),
            "in" | "inch" | "inches" => Some(Units::Inch),
            _ => None,
        }
    }

    /// Short symbol (`um`, `mm`, `m`, `in`).
    pub fn symbol(self) -> &'static str {
        match self {
            Units::Micrometre => "um",
            Units::Millimetre => "mm",
            Units::Metre => "m",
            Units::Inch => "in",
        }
    }
}

/// A nominal (as-drawn) value attached to a feature, e.g. `radius = 100 µm`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Nominal {
    /// What the value is (`radius`, `thickness`, `sidewall_angle`, …).
    pub name: String,
    /// The value.
    pub value: f64,
    /// Its unit (`um`, `deg`, `count`).
    pub unit: String,
}

/// A named group of faces with nominal values — "inner hub", "keyway flat".
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Feature {
    /// Name, unique in the model (`inner hub`).
    pub name: String,
    /// Short label, e.g. the paper's Table 2 letter (`A`).
    #[serde(default)]
    pub label: Option<String>,
    /// Nominal values of the feature.
    #[serde(default)]
    pub nominals: Vec<Nominal>,
}

impl Feature {
    /// A feature without nominal values.
    pub fn new(name: impl Into<String>, label: Option<&str>) -> Self {
        Feature { name: name.into(), label: label.map(str::to_owned), nominals: Vec::new() }
    }

    /// Adds a nominal value (builder style).
    pub fn with_nominal(mut self, name: &str, value: f64, unit: &str) -> Self {
        self.nominals.push(Nominal { name: name.into(), value, unit: unit.into() });
        self
    }

    /// The nominal value called `name`, if any.
    pub fn nominal(&self, name: &str) -> Option<f64> {
        self.nominals.iter().find(|n| n.name == name).map(|n| n.value)
    }
}

/// A CAD model: faces on exact surfaces, feature labels, and a closed tessellation whose
/// triangles carry the index of the face they approximate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Model {
    /// Name of the part (`liga-gear`).
    pub name: String,
    /// Unit the model was authored in; coordinates are micrometres regardless.
    #[serde(default)]
    pub units: Units,
    /// The faces.
    pub faces: Vec<Face>,
    /// The features faces refer to.
    #[serde(default)]
    pub features: Vec<Feature>,
    /// Tessellation of all faces, `mesh.face_ids[t]` indexing [`Model::faces`].
    pub mesh: TriMesh,
    /// Chordal tolerance the tessellation was made with (µm).
    #[serde(default)]
    pub chordal_tolerance: f64,
    /// Analyses (plugin names) the model asks for: `compare` runs them by default
    /// (`gear`, `sidewall`, `defects` for the LIGA gear; `calibration` for the ball).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub analyses: Vec<String>,
}

impl Model {
    /// Checks that every index is in range: face feature ids, triangle vertex indices,
    /// triangle face ids; that feature names are unique; and that coordinates are finite.
    pub fn validate(&self) -> Result<(), CoreError> {
        for (i, f) in self.faces.iter().enumerate() {
            if let Some(id) = f.feature {
                if id.0 as usize >= self.features.len() {
                    return Err(CoreError::InconsistentModel(format!(
                        "face {i} refers to feature {} but the model has {} features",
                        id.0,
                        self.features.len()
                    )));
                }
            }
        }
        let mut names = std::collections::HashSet::new();
        for f in &self.features {
            if !names.insert(f.name.as_str()) {
                return Err(CoreError::InconsistentModel(format!("feature name '{}' is used twice", f.name)));
            }
        }
        self.mesh.validate(self.faces.len())
    }

    /// The id of the feature called `name`.
    pub fn feature_id(&self, name: &str) -> Option<FeatureId> {
        self.features.iter().position(|f| f.name == name).map(|i| FeatureId(i as u32))
    }

    /// The feature with id `id`.
    pub fn feature(&self, id: FeatureId) -> Option<&Feature> {
        self.features.get(id.0 as usize)
    }

    /// Indices of the faces labelled with feature `id`.
    pub fn faces_of_feature(&self, id: FeatureId) -> impl Iterator<Item = usize> + '_ {
        self.faces.iter().enumerate().filter(move |(_, f)| f.feature == Some(id)).map(|(i, _)| i)
    }

    /// The feature name of face `face`, if labelled.
    pub fn feature_name_of_face(&self, face: usize) -> Option<&str> {
        self.faces.get(face)?.feature.and_then(|id| self.feature(id)).map(|f| f.name.as_str())
    }

    /// Number of faces per surface kind.
    pub fn face_kind_counts(&self) -> std::collections::BTreeMap<String, usize> {
        use crate::surface::Surface;
        let mut m = std::collections::BTreeMap::new();
        for f in &self.faces {
            *m.entry(format!("{:?}", f.surface.kind()).to_lowercase()).or_insert(0) += 1;
        }
        m
    }
}
