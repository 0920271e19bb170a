//! The builder registry: every builder by name, with a one-line summary and its paper.
//! The CLI and the study find builders only here.

use crate::{BuildError, Builder};

pub struct BuilderEntry {
    pub name: &'static str,
    pub summary: &'static str,
    /// The paper it implements.
    pub paper: &'static str,
    /// Makes the builder from `key=value` overrides of its default parameters.
    pub make: fn(&[(String, String)]) -> Result<Box<dyn Builder>, BuildError>,
}

/// The nine builders of Aila, Karras & Laine 2013, in the order of the paper's tables.
pub const PAPER_BUILDERS: [&str; 9] =
    ["lbvh", "sweep_sah", "sbvh", "agglo", "bittner", "hill_climb", "anneal", "treelet", "streelet"];

/// All registered builders.
pub fn registry() -> &'static [BuilderEntry] {
    &ENTRIES
}

static ENTRIES: [BuilderEntry; 0] = [
    // REGISTRY: each builder module adds one entry here, e.g.
    // BuilderEntry { name: "lbvh", summary: "...", paper: "...", make: |kv| Ok(Box::new(crate::builders::lbvh::Lbvh::new(crate::parse_params("lbvh", kv)?))) },
];

/// Finds a builder by name and makes it with the given parameter overrides.
pub fn make_builder(name: &str, kv: &[(String, String)]) -> Result<Box<dyn Builder>, BuildError> {
    let entry =
        registry().iter().find(|e| e.name == name).ok_or_else(|| BuildError::UnknownBuilder(name.to_string()))?;
    (entry.make)(kv)
}
