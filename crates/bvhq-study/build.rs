//! Records the git commit of the source tree and whether its code differed from that commit
//! (`BVHQ_GIT_COMMIT`, `BVHQ_GIT_DIRTY`), for the study's build identity
//! (`src/identity.rs`). Without git (a source archive) both say "unknown"; the identity then
//! rests on the hash of the running executable alone.

use std::path::{Path, PathBuf};
use std::process::Command;

fn git(root: &Path, args: &[&str]) -> Option<String> {
    // No optional locks: `git status` must not take the index lock of a tree others commit in.
    let out = Command::new("git").env("GIT_OPTIONAL_LOCKS", "0").arg("-C").arg(root).args(args).output().ok()?;
    out.status.success().then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    let root = manifest.join("..").join("..");
    // Re-run when any code of the workspace changes (a directory is scanned recursively) and
    // when HEAD moves.
    for p in ["crates", "Cargo.toml", "Cargo.lock"] {
        println!("cargo:rerun-if-changed={}", root.join(p).display());
    }
    let commit = git(&root, &["rev-parse", "HEAD"]);
    if let Some(git_dir) = git(&root, &["rev-parse", "--absolute-git-dir"]) {
        let git_dir = PathBuf::from(git_dir);
        let mut watch = vec![git_dir.join("HEAD"), git_dir.join("packed-refs")];
        if let Some(r) = git(&root, &["symbolic-ref", "-q", "HEAD"]) {
            watch.push(git_dir.join(r));
        }
        // Only files that exist: cargo re-runs the script on every build for a missing one.
        for p in watch.iter().filter(|p| p.exists()) {
            println!("cargo:rerun-if-changed={}", p.display());
        }
    }
    let dirty = match &commit {
        None => "unknown".to_string(),
        Some(_) => match git(&root, &["status", "--porcelain", "--", "crates", "Cargo.toml", "Cargo.lock"]) {
            Some(s) if s.is_empty() => "0".into(),
            Some(_) => "1".into(),
            None => "unknown".into(),
        },
    };
    println!("cargo:rustc-env=BVHQ_GIT_COMMIT={}", commit.unwrap_or_else(|| "unknown".into()));
    println!("cargo:rustc-env=BVHQ_GIT_DIRTY={dirty}");
}
