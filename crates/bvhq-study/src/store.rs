//! The result store: every finished cell is written at once, atomically (temporary file, then
//! rename), under a key made of everything that determines it — scene hash, rotation, builder,
//! parameters, ray set, kernel, layout and program version — so an interrupted study loses no
//! finished work, a re-run skips finished cells, and a study can be extended with more scenes
//! or builders.

use crate::record::ResultRow;
use serde::{de::DeserializeOwned, Serialize};
use std::path::{Path, PathBuf};

pub struct Store {
    pub root: PathBuf,
}

/// A short stable key for any serialisable description (blake3 of its JSON, 16 hex digits).
pub fn key_of<T: Serialize>(what: &T) -> String {
    let json = serde_json::to_vec(what).expect("key serialises");
    bvhq_core::hash::content_hash(&[&json])[..16].to_string()
}

impl Store {
    pub fn open(root: &Path) -> std::io::Result<Store> {
        std::fs::create_dir_all(root.join("cells"))?;
        std::fs::create_dir_all(root.join("trees"))?;
        std::fs::create_dir_all(root.join("rays"))?;
        Ok(Store { root: root.to_path_buf() })
    }

    pub fn cell_path(&self, kind: &str, key: &str) -> PathBuf {
        self.root.join("cells").join(format!("{kind}-{key}.json"))
    }

    pub fn tree_path(&self, key: &str) -> PathBuf {
        self.root.join("trees").join(format!("{key}.bvhq"))
    }

    pub fn rays_path(&self, key: &str) -> PathBuf {
        self.root.join("rays").join(format!("{key}.rays"))
    }

    /// Reads a stored cell; `None` if absent or unreadable (then it is recomputed).
    pub fn get<T: DeserializeOwned>(&self, kind: &str, key: &str) -> Option<T> {
        let bytes = std::fs::read(self.cell_path(kind, key)).ok()?;
        serde_json::from_slice(&bytes).ok()
    }

    pub fn put<T: Serialize>(&self, kind: &str, key: &str, value: &T) -> std::io::Result<()> {
        let bytes = serde_json::to_vec_pretty(value).map_err(std::io::Error::other)?;
        bvhq_core::treefile::write_atomic(&self.cell_path(kind, key), &bytes)
    }

    /// Every stored result row (cells of kind `row`), sorted for a stable report.
    pub fn rows(&self) -> std::io::Result<Vec<ResultRow>> {
        let mut rows = Vec::new();
        for e in std::fs::read_dir(self.root.join("cells"))? {
            let p = e?.path();
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if name.starts_with("row-") && name.ends_with(".json") {
                if let Ok(bytes) = std::fs::read(&p) {
                    if let Ok(r) = serde_json::from_slice::<ResultRow>(&bytes) {
                        rows.push(r);
                    }
                }
            }
        }
        sort_rows(&mut rows);
        Ok(rows)
    }
}

/// Position of a builder in the paper's order (others after, by name).
pub fn builder_order(b: &str) -> usize {
    bvhq_build::PAPER_BUILDERS.iter().position(|&p| p == b).unwrap_or(bvhq_build::PAPER_BUILDERS.len())
}

/// Sorts and dedups builder names in the paper's order.
pub fn sort_builders(names: &mut Vec<String>) {
    names.sort_by(|a, b| (builder_order(a), a).cmp(&(builder_order(b), b)));
    names.dedup();
}

/// Sorts rows by scene, rotation, builder (paper order first), layout, kernel.
pub fn sort_rows(rows: &mut [ResultRow]) {
    let order = builder_order;
    rows.sort_by(|a, b| {
        (a.scene.as_str(), a.rotation_deg.to_bits(), order(&a.builder), a.builder.as_str(), &a.layout, &a.kernel).cmp(
            &(b.scene.as_str(), b.rotation_deg.to_bits(), order(&b.builder), b.builder.as_str(), &b.layout, &b.kernel),
        )
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn put_get_rows_and_keys() {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(dir.path()).unwrap();
        let mut r = ResultRow::example();
        s.put("row", "k1", &r).unwrap();
        r.builder = "lbvh".into();
        s.put("row", "k2", &r).unwrap();
        assert_eq!(s.get::<ResultRow>("row", "k2").unwrap().builder, "lbvh");
        assert!(s.get::<ResultRow>("row", "nope").is_none());
        let rows = s.rows().unwrap();
        assert_eq!(rows.len(), 2);
        assert_eq!(rows[0].builder, "lbvh"); // paper order first
        assert_eq!(key_of(&("a", 1)), key_of(&("a", 1)));
        assert_ne!(key_of(&("a", 1)), key_of(&("a", 2)));
        // no temporary files left behind
        assert!(std::fs::read_dir(dir.path().join("cells")).unwrap().all(|e| !e
            .unwrap()
            .file_name()
            .to_string_lossy()
            .contains(".tmp")));
    }

    #[test]
    fn csv_has_one_field_per_column() {
        let h = ResultRow::csv_header();
        let l = ResultRow::example().csv_line();
        assert_eq!(h.split(',').count(), l.split(',').count());
    }
}
