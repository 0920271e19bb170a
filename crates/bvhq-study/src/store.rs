//! The result store: every finished cell is written at once, atomically (temporary file, then
//! rename), under a key made of everything that determines it — scene hash, rotation, builder,
//! parameters, ray set, kernel, layout and the build identity of the code
//! ([`crate::identity`]) — so an interrupted study loses no finished work, a re-run skips
//! finished cells (and re-measures every cell after a change of code), and a study can be
//! extended with more scenes or builders. Reading the rows back reports every row file that
//! cannot be read instead of leaving it out unseen.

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

    /// Reads a stored cell; `None` if absent or unreadable (then it is recomputed; see
    /// [`Store::check`] to tell the two apart).
    pub fn get<T: DeserializeOwned>(&self, kind: &str, key: &str) -> Option<T> {
        self.check::<T>(kind, key).ok().flatten()
    }

    /// Reads a stored cell: `Ok(None)` if absent, `Err(reason)` if present but unreadable.
    pub fn check<T: DeserializeOwned>(&self, kind: &str, key: &str) -> Result<Option<T>, String> {
        let path = self.cell_path(kind, key);
        match std::fs::read(&path) {
            Ok(bytes) => serde_json::from_slice(&bytes).map(Some).map_err(|e| e.to_string()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e.to_string()),
        }
    }

    pub fn put<T: Serialize>(&self, kind: &str, key: &str, value: &T) -> std::io::Result<()> {
        let bytes = serde_json::to_vec_pretty(value).map_err(std::io::Error::other)?;
        bvhq_core::output::write_file(&self.cell_path(kind, key), &bytes)
    }

    /// Every stored result row (cells of kind `row`), sorted for a stable report, and every
    /// row file that could not be read (truncated, empty, not a row), by path with the reason.
    pub fn rows(&self) -> std::io::Result<StoredRows> {
        let dir = self.root.join("cells");
        let mut out = StoredRows::default();
        let entries = std::fs::read_dir(&dir)
            .map_err(|e| std::io::Error::new(e.kind(), format!("{}: cannot list: {e}", dir.display())))?;
        let mut paths = Vec::new();
        for e in entries {
            paths.push(e.map_err(|e| std::io::Error::new(e.kind(), format!("{}: {e}", dir.display())))?.path());
        }
        paths.sort();
        for p in paths {
            let name = p.file_name().and_then(|n| n.to_str()).unwrap_or("");
            if !(name.starts_with("row-") && name.ends_with(".json")) {
                continue;
            }
            match std::fs::read(&p) {
                Err(e) => out.unreadable.push(Unreadable { path: p, reason: format!("cannot read: {e}") }),
                Ok(bytes) => match serde_json::from_slice::<ResultRow>(&bytes) {
                    Ok(r) => out.rows.push(r),
                    Err(e) => {
                        let reason =
                            if bytes.is_empty() { "empty file".to_string() } else { format!("not a result row: {e}") };
                        out.unreadable.push(Unreadable { path: p, reason })
                    }
                },
            }
        }
        sort_rows(&mut out.rows);
        Ok(out)
    }
}

/// The rows of a store and the row files that could not be read.
#[derive(Debug, Default)]
pub struct StoredRows {
    pub rows: Vec<ResultRow>,
    pub unreadable: Vec<Unreadable>,
}

/// A row file that could not be read, and why.
#[derive(Clone, Debug)]
pub struct Unreadable {
    pub path: PathBuf,
    pub reason: String,
}

impl std::fmt::Display for Unreadable {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.reason)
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
        let rows = s.rows().unwrap().rows;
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
    fn unreadable_row_files_are_reported_not_hidden() {
        let dir = tempfile::tempdir().unwrap();
        let s = Store::open(dir.path()).unwrap();
        s.put("row", "good", &ResultRow::example()).unwrap();
        let cells = dir.path().join("cells");
        std::fs::write(cells.join("row-empty.json"), b"").unwrap();
        std::fs::write(cells.join("row-object.json"), b"{}").unwrap();
        let full = std::fs::read(cells.join("row-good.json")).unwrap();
        std::fs::write(cells.join("row-cut.json"), &full[..full.len() / 2]).unwrap();
        let got = s.rows().unwrap();
        assert_eq!(got.rows.len(), 1);
        let names: Vec<String> =
            got.unreadable.iter().map(|u| u.path.file_name().unwrap().to_string_lossy().into_owned()).collect();
        assert_eq!(names, ["row-cut.json", "row-empty.json", "row-object.json"]);
        assert_eq!(got.unreadable[1].reason, "empty file");
        assert!(got.unreadable[0].to_string().contains("row-cut.json: not a result row"), "{}", got.unreadable[0]);
        assert!(s.check::<ResultRow>("row", "cut").is_err());
        assert!(s.check::<ResultRow>("row", "absent").unwrap().is_none());
    }

    #[test]
    fn csv_header_and_line_are_the_written_columns() {
        let header = "program_version,build_id,scene,scene_source,scene_hash,triangles,rotation_deg,builder,\
                      builder_params,build_seconds,kept_start_tree,sah,sah_inner,sah_leaf,epo,epo_inner,epo_leaf,eq2,rsah,rsah_open,repo,metric_ray_params,metric_rays,sah_ratio_r,metric_root_miss,metric_no_leaf,nodes,leaves,references,\
                      duplicate_fraction,layout,kernel,simd_width,rays_in_flight,ray_kind,ray_params,ray_stride,rays,\
                      ns_per_ray,ns_per_ray_q1,ns_per_ray_q3,repetitions,ci_low_ns_per_ray,ci_high_ns_per_ray,\
                      timing_converged,mean_inner_visited,\
                      mean_leaves_visited,mean_triangles_tested,lcv,simd_util_inner,simd_util_leaf,\
                      simd_inner_steps,simd_leaf_steps,tree_width,wide_collapse,collapse_seconds,wide_sah,wide_epo,\
                      wide_mean_children,mean_boxes_tested,gpu_name,gpu_emulation,gpu_compute_capability,\
                      gpu_clock_mhz,gpu_memory_clock_mhz,gpu_driver,gpu_runtime,gpu_library_hash,gpu_variant,\
                      gpu_block_size,gpu_grid_size,gpu_active_lanes,gpu_hit_differences,machine";
        assert_eq!(ResultRow::csv_header(), header);
        let line = format!(
            "\"{}\",\"git:0 exe:0 isa:portable\",\"s\",\"zoo:s\",\"0\",1,0.0,\"b\",\"{{}}\",0.0,false,1.0,0.5,0.5,1.0,0.5,0.5,1.0,,,,,,,,,1,1,1,\
             0.0,\"depth_first\",\"scalar\",1,1,\"diffuse\",\"{{}}\",1,1,1.0,1.0,1.0,1,1.0,1.0,true,1.0,1.0,1.0,0.0,,,,,2,,,,,,,,,,,,,,,,,,,,\"test\"",
            env!("CARGO_PKG_VERSION")
        );
        assert_eq!(ResultRow::example().csv_line(), line);
    }
}
