//! The build identity of a study: what code, compiled how, on which SIMD instruction set
//! produced a result. Every stored cell (trees, rays, result rows) is keyed by it, so a study
//! re-run into an existing folder after any change to a builder, a kernel or the metrics
//! measures everything again instead of reusing trees and timings of other code; every row
//! records it, and `bvhq report` says so when the rows it merges come from several builds.
//!
//! The identity is `git:COMMIT[+dirty] exe:HASH isa:ISA`:
//! - `COMMIT` (12 hex digits) and `+dirty` (the code under `crates/` differed from the commit)
//!   come from the build script; informative, since a dirty tree can hold any code,
//! - `HASH` is blake3 of the running executable (16 hex digits, computed once per process):
//!   it changes whenever the compiled code does, dirty tree or not,
//! - `ISA` is the SIMD instruction set the kernels dispatch to on this CPU
//!   ([`bvhq_trace::Isa::best`]).
//!
//! Test hook: a non-empty `BVHQ_STUDY_BUILD_ID` replaces the `git:… exe:…` part (the ISA is
//! still appended), so tests can stand in for a change of code without rebuilding.

use serde::{Deserialize, Serialize};
use std::sync::OnceLock;

/// The environment variable that replaces the code part of the identity (test hook).
pub const OVERRIDE_VAR: &str = "BVHQ_STUDY_BUILD_ID";

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BuildIdentity {
    /// The key every cell is stored under and every row records.
    pub id: String,
    /// The crate version (the same for every commit of a release).
    pub version: String,
    /// Full git commit of the source tree at build time, or "unknown".
    pub git_commit: String,
    /// The code under `crates/` differed from `git_commit` ("unknown" without git).
    pub git_dirty: String,
    /// blake3 of the running executable, 16 hex digits.
    pub exe_blake3: String,
    /// SIMD instruction set the kernels use here.
    pub isa: String,
    /// Set when `BVHQ_STUDY_BUILD_ID` replaced the code part of `id`.
    pub overridden_by_env: bool,
}

fn exe_hash() -> String {
    let hash = || -> std::io::Result<String> {
        let exe = std::env::current_exe()?;
        let mut h = blake3::Hasher::new();
        h.update_reader(std::fs::File::open(exe)?)?;
        Ok(h.finalize().to_hex()[..16].to_string())
    };
    match hash() {
        Ok(h) => h,
        // Without the executable's hash nothing ties a cell to the code: a per-process value
        // makes every run measure everything again rather than reuse stale results.
        Err(_) => {
            let t =
                std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
            format!("unreadable-{}-{t}", std::process::id())
        }
    }
}

fn compute() -> BuildIdentity {
    let git_commit = env!("BVHQ_GIT_COMMIT").to_string();
    let git_dirty = env!("BVHQ_GIT_DIRTY").to_string();
    let exe_blake3 = exe_hash();
    let isa = bvhq_trace::Isa::best().name().to_string();
    let over = std::env::var(OVERRIDE_VAR).ok().filter(|v| !v.trim().is_empty());
    let code = match &over {
        Some(v) => v.trim().to_string(),
        None => {
            let short: String = git_commit.chars().take(12).collect();
            let dirty = match git_dirty.as_str() {
                "0" => "",
                "1" => "+dirty",
                _ => "+unknown",
            };
            format!("git:{short}{dirty} exe:{exe_blake3}")
        }
    };
    BuildIdentity {
        id: format!("{code} isa:{isa}"),
        version: env!("CARGO_PKG_VERSION").to_string(),
        git_commit,
        git_dirty,
        exe_blake3,
        isa,
        overridden_by_env: over.is_some(),
    }
}

/// The identity of this process (computed on first use).
pub fn current() -> &'static BuildIdentity {
    static ID: OnceLock<BuildIdentity> = OnceLock::new();
    ID.get_or_init(compute)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identity_names_code_and_isa() {
        let id = current();
        assert!(id.id.ends_with(&format!(" isa:{}", bvhq_trace::Isa::best().name())), "{}", id.id);
        if !id.overridden_by_env {
            assert!(id.id.starts_with("git:"), "{}", id.id);
            assert!(id.id.contains(&format!("exe:{}", id.exe_blake3)), "{}", id.id);
            assert_eq!(id.exe_blake3.len(), 16, "{}", id.exe_blake3);
            assert!(id.exe_blake3.chars().all(|c| c.is_ascii_hexdigit()), "{}", id.exe_blake3);
        }
        // computed once: the same object every time
        assert!(std::ptr::eq(current(), id));
    }
}
