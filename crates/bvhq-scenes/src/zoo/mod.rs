//! The built-in procedural scene zoo (not written yet).

use bvhq_core::{InputError, Scene};

/// One kind of procedural scene.
pub struct ZooKind {
    pub name: &'static str,
    /// The paper's scene family it stands in for.
    pub family: &'static str,
    pub summary: &'static str,
    /// Triangle budget used by the default study.
    pub default_budget: usize,
}

/// Every zoo kind, in a fixed order.
pub fn kinds() -> &'static [ZooKind] {
    &[]
}

pub struct ZooSpec {
    pub kind: String,
    pub budget: usize,
    pub seed: u64,
}

/// Parses `zoo:KIND[:BUDGET[:SEED]]` or a bare kind name; `Ok(None)` when `spec` is not a zoo spec.
pub fn parse_spec(spec: &str) -> Result<Option<ZooSpec>, InputError> {
    let _ = spec;
    Ok(None)
}

pub fn generate(kind: &str, budget: usize, seed: u64) -> Result<Scene, InputError> {
    let _ = (budget, seed);
    Err(InputError::new(format!("zoo:{kind}"), "the zoo is not written yet"))
}
