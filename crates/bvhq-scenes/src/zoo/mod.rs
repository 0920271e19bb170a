//! The built-in procedural scene zoo: stand-ins for the scene families of Aila, Karras and
//! Laine, *On Quality Metrics of Bounding Volume Hierarchies* (HPG 2013), §3 (scanned objects,
//! architecture, cars, cities, hairball, vegetation, powerplant, widely varying triangle sizes,
//! SANMIGUEL's mix), each deterministic from (kind, triangle budget, seed).
//!
//! - Spec: `zoo:KIND[:BUDGET[:SEED]]` or a bare kind name; defaults: the kind's default budget
//!   (100K–300K, so the default study is moderate) and seed 1. Budgets `1K`/`2M` suffixes work.
//! - Budget: [`MIN_BUDGET`] ..= [`MAX_BUDGET`] (1,000 ..= 50,000,000) triangles; a generator
//!   scales detail (tessellation, counts of objects) with a continuous `detail` parameter, and
//!   [`generate`] corrects that parameter from the first result (at most [`MAX_ATTEMPTS`]
//!   builds) until the count is within [`TOLERANCE`] of the budget. Most kinds also spend the
//!   last part of their budget on a fine-grained part (tiles, books, bottles, pipes, lots, a
//!   carpet), so one build usually lands within 1%. Tested: within 3% from 10K up (10K–61K
//!   in the unit tests, 1M and 5M in the ignored `zoo_timings`); below about 5K the fixed
//!   structure of the interiors (walls, columns, frames: atrium, plant and mixed need about
//!   4.6K) can exceed the budget.
//! - Randomness: `bvhq_core::rng::Rng` only (forked per object), noise from [`noise`]; f32
//!   arithmetic without FMA, parallel passes only over pure per-vertex functions, so the same
//!   arguments give a bit-identical scene (`Scene::hash`).
//! - Viewpoints: interiors at eye height inside (4–5 views), objects around (3 views), big
//!   scenes up to 8; world up is +Y, units are metres.

mod furniture;
pub mod mesh;
pub mod noise;

mod atrium;
mod bar;
mod car;
mod city;
mod conference;
mod hair;
mod mixed;
mod plant;
mod scanned;
mod sizes;
mod soda;
mod vegetation;

use bvhq_core::{InputError, Scene, Viewpoint};
use glam::Vec3;
use mesh::MeshBuilder;

/// One kind of procedural scene.
pub struct ZooKind {
    pub name: &'static str,
    /// The paper's scene family it stands in for.
    pub family: &'static str,
    pub summary: &'static str,
    /// Triangle budget used by the default study.
    pub default_budget: usize,
}

/// The smallest budget a scene accepts (below it the fixed structure of some kinds dominates).
pub const MIN_BUDGET: usize = 1_000;
/// The largest budget a scene accepts.
pub const MAX_BUDGET: usize = 50_000_000;
/// Relative distance from the budget that [`generate`] accepts without another attempt.
pub const TOLERANCE: f64 = 0.01;
/// Builds tried at most while correcting the detail parameter towards the budget.
pub const MAX_ATTEMPTS: usize = 4;

/// What a generator returns: the mesh, and viewpoints (world up is +Y).
pub(crate) struct Built {
    pub mesh: MeshBuilder,
    pub views: Vec<Viewpoint>,
}

/// Where a kind's viewpoints stand: `Outside` its bounds (objects), or `Inside` them (rooms,
/// streets, landscapes: at eye height, in free space).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Setting {
    Outside,
    Inside,
}

/// A generator: `detail` is about the triangle count it should produce.
type BuildFn = fn(detail: f64, seed: u64) -> Built;

static KINDS: [ZooKind; 12] = [
    ZooKind {
        name: "scanned",
        family: "DRAGON, BUDDHA, ARMADILLO",
        summary: "finely tessellated closed blob, fbm-displaced along the normal",
        default_budget: 200_000,
    },
    ZooKind {
        name: "atrium",
        family: "SPONZA, SIBENIK",
        summary: "two-storey arcaded atrium: columns, arches, tiles, stairs, curtains, furniture",
        default_budget: 200_000,
    },
    ZooKind {
        name: "city",
        family: "CITY, BABYLONIAN, ARABIC",
        summary: "large street grid of buildings of varied height with ledges and roof clutter",
        default_budget: 250_000,
    },
    ZooKind {
        name: "hair",
        family: "HAIRBALL",
        summary: "curly low-poly tubes all around a sphere: heavy overlap",
        default_budget: 250_000,
    },
    ZooKind {
        name: "vegetation",
        family: "VEGETATION",
        summary: "trees and shrubs with many small leaf quads over a large terrain",
        default_budget: 300_000,
    },
    ZooKind {
        name: "sizes",
        family: "FAIRY, BUBS",
        summary: "tiny detailed figures and flowers on a huge ground plane",
        default_budget: 150_000,
    },
    ZooKind {
        name: "plant",
        family: "POWERPLANT",
        summary: "industrial plant: steel frames, gratings, pipe runs, tanks, stairs, chimney",
        default_budget: 300_000,
    },
    ZooKind {
        name: "car",
        family: "VEYRON, MUSTANG",
        summary: "smooth car body with seats, dashboard, steering wheel and spoked wheels",
        default_budget: 150_000,
    },
    ZooKind {
        name: "mixed",
        family: "SANMIGUEL",
        summary: "courtyard house: arcades, tables with tableware, trees, potted plants",
        default_budget: 300_000,
    },
    ZooKind {
        name: "conference",
        family: "CONFERENCE",
        summary: "simple room with many repeated tables and chairs",
        default_budget: 150_000,
    },
    ZooKind {
        name: "bar",
        family: "BAR",
        summary: "bar room: counter, stools, shelves of bottles, tables",
        default_budget: 120_000,
    },
    ZooKind {
        name: "soda",
        family: "SODA",
        summary: "office floor: corridors, rooms with desks, chairs and shelves",
        default_budget: 200_000,
    },
];

fn builder(name: &str) -> Option<(BuildFn, Setting)> {
    Some(match name {
        "scanned" => (scanned::build as BuildFn, Setting::Outside),
        "atrium" => (atrium::build, Setting::Inside),
        "city" => (city::build, Setting::Inside),
        "hair" => (hair::build, Setting::Outside),
        "vegetation" => (vegetation::build, Setting::Inside),
        "sizes" => (sizes::build, Setting::Inside),
        "plant" => (plant::build, Setting::Inside),
        "car" => (car::build, Setting::Outside),
        "mixed" => (mixed::build, Setting::Inside),
        "conference" => (conference::build, Setting::Inside),
        "bar" => (bar::build, Setting::Inside),
        "soda" => (soda::build, Setting::Inside),
        _ => return None,
    })
}

/// Every zoo kind, in a fixed order.
pub fn kinds() -> &'static [ZooKind] {
    &KINDS
}

fn kind_list() -> String {
    KINDS.iter().map(|k| k.name).collect::<Vec<_>>().join(", ")
}

#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ZooSpec {
    pub kind: String,
    pub budget: usize,
    pub seed: u64,
}

/// A count with an optional `k`/`K` (×1000) or `m`/`M` (×1,000,000) suffix; `_` separators.
fn parse_count(s: &str) -> Option<u64> {
    let s = s.replace('_', "");
    let (digits, mult) = match s.as_bytes().last() {
        Some(b'k' | b'K') => (&s[..s.len() - 1], 1_000),
        Some(b'm' | b'M') => (&s[..s.len() - 1], 1_000_000),
        _ => (&s[..], 1),
    };
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse::<u64>().ok()?.checked_mul(mult)
}

/// Parses `zoo:KIND[:BUDGET[:SEED]]` or a bare kind name; `Ok(None)` when `spec` is not a zoo spec.
pub fn parse_spec(spec: &str) -> Result<Option<ZooSpec>, InputError> {
    let Some(rest) = spec.strip_prefix("zoo:") else {
        return Ok(KINDS.iter().find(|k| k.name == spec).map(|k| ZooSpec {
            kind: k.name.to_string(),
            budget: k.default_budget,
            seed: 1,
        }));
    };
    let parts: Vec<&str> = rest.split(':').collect();
    if parts.len() > 3 {
        return Err(InputError::new(spec, "a zoo spec is zoo:KIND[:BUDGET[:SEED]]"));
    }
    let Some(kind) = KINDS.iter().find(|k| k.name == parts[0]) else {
        return Err(InputError::at(spec, "kind", format!("unknown zoo kind '{}' (kinds: {})", parts[0], kind_list())));
    };
    let budget = match parts.get(1) {
        None => kind.default_budget,
        Some(b) => match parse_count(b) {
            Some(n) if n <= usize::MAX as u64 => n as usize,
            _ => {
                return Err(InputError::at(
                    spec,
                    "budget",
                    format!("'{b}' is not a triangle count (e.g. 100000 or 100K; kinds: {})", kind_list()),
                ))
            }
        },
    };
    let seed = match parts.get(2) {
        None => 1,
        Some(s) => s.parse::<u64>().map_err(|_| {
            InputError::at(spec, "seed", format!("'{s}' is not an unsigned integer seed (kinds: {})", kind_list()))
        })?,
    };
    check_budget(spec, budget)?;
    Ok(Some(ZooSpec { kind: kind.name.to_string(), budget, seed }))
}

fn check_budget(source: &str, budget: usize) -> Result<(), InputError> {
    if !(MIN_BUDGET..=MAX_BUDGET).contains(&budget) {
        return Err(InputError::at(
            source,
            "budget",
            format!("budget {budget} must be in {MIN_BUDGET}..={MAX_BUDGET} triangles"),
        ));
    }
    Ok(())
}

/// Generates the zoo scene `kind` with about `budget` triangles from `seed`.
pub fn generate(kind: &str, budget: usize, seed: u64) -> Result<Scene, InputError> {
    let source = format!("zoo:{kind}:{budget}:{seed}");
    let Some(info) = KINDS.iter().find(|k| k.name == kind) else {
        return Err(InputError::at(&source, "kind", format!("unknown zoo kind '{kind}' (kinds: {})", kind_list())));
    };
    let (build, _) = builder(kind).expect("every listed kind has a builder");
    check_budget(&source, budget)?;
    let target = budget as f64;
    let mut detail = target;
    let mut best: Option<Built> = None;
    for _ in 0..MAX_ATTEMPTS {
        let built = build(detail, seed);
        let n = built.mesh.triangle_count().max(1) as f64;
        let better = match &best {
            None => true,
            Some(b) => (n - target).abs() < (b.mesh.triangle_count() as f64 - target).abs(),
        };
        if better {
            best = Some(built);
        }
        if ((n - target) / target).abs() <= TOLERANCE {
            break;
        }
        detail *= target / n;
    }
    let built = best.expect("at least one attempt");
    let name = match (budget == info.default_budget, seed) {
        (true, 1) => kind.to_string(),
        (_, 1) => format!("{kind}-{budget}"),
        _ => format!("{kind}-{budget}-s{seed}"),
    };
    let (positions, indices) = built.mesh.into_parts();
    Ok(Scene::new(name, source, positions, indices)?.with_viewpoints(Vec3::Y, built.views))
}

#[cfg(test)]
mod tests;
