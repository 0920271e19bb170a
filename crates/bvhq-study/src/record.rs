//! Result records: one row per (scene, builder, rotation, layout, kernel), with every
//! parameter and the machine description, so that the whole analysis can be redone from them
//! (by `bvhq report`, or by pandas from the CSV/JSON).

use serde::{Deserialize, Serialize};

/// The measurements and metrics of one tree traced with one kernel.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResultRow {
    /// bvhq crate version that produced the row (the same for every commit of a release).
    pub program_version: String,
    /// Build identity of the code that produced the row (see [`crate::identity`]): git
    /// commit, executable hash and SIMD instruction set. Empty in rows written before it existed.
    #[serde(default)]
    pub build_id: String,
    pub scene: String,
    pub scene_source: String,
    pub scene_hash: String,
    pub triangles: u64,
    /// 0 for the scene as given, 45 for the rotated study (§4.4).
    pub rotation_deg: f64,
    pub builder: String,
    /// The builder's full parameter set (JSON text).
    pub builder_params: String,
    pub build_seconds: f64,
    /// The optimiser's own tree came out worse (by SAH) than its collapsed start tree, and the
    /// start tree was kept (`BuildInfo::kept_start_tree`); false for every other builder.
    #[serde(default)]
    pub kept_start_tree: bool,
    pub sah: f64,
    /// SAH's inner-node part (C_inn · Σ inner-node area ÷ root area); empty in rows written
    /// before it was recorded. `sah = sah_inner + sah_leaf`.
    #[serde(default)]
    pub sah_inner: Option<f64>,
    /// SAH's leaf part (C_tri · Σ leaf area × triangles ÷ root area).
    #[serde(default)]
    pub sah_leaf: Option<f64>,
    pub epo: f64,
    pub epo_inner: f64,
    pub epo_leaf: f64,
    /// Eq. 2 of the paper: EPO without removing the node's own geometry.
    pub eq2: f64,
    /// Beyond the paper ([`bvhq_metrics::ray_weighted`]): the SAH weighted by a separate
    /// sample of this study's rays ([`crate::ray_distribution`]), segments clipped at the
    /// closest hit. Empty in rows written before it was recorded.
    #[serde(default)]
    pub rsah: Option<f64>,
    /// The same with unclipped segments (to t_max).
    #[serde(default)]
    pub rsah_open: Option<f64>,
    /// Beyond the paper: the EPO over the sample's hit points instead of uniform surface area.
    #[serde(default)]
    pub repo: Option<f64>,
    /// The generation parameters of that sample (JSON text): the timed rays' with another
    /// seed and a quarter of the rays.
    #[serde(default)]
    pub metric_ray_params: Option<String>,
    /// Rays in that sample.
    #[serde(default)]
    pub metric_rays: Option<u64>,
    /// The SAH's ray model measured on that sample: correlation over the children of inner
    /// nodes of SA(child)/SA(parent) with the fraction of the rays meeting the parent's box that
    /// also meet the child's (unclipped segments).
    #[serde(default)]
    pub sah_ratio_r: Option<f64>,
    /// Fraction of the sample's rays that miss the root box.
    #[serde(default)]
    pub metric_root_miss: Option<f64>,
    /// Fraction of the sample's rays whose segment up to the closest hit meets no leaf box.
    #[serde(default)]
    pub metric_no_leaf: Option<f64>,
    pub nodes: u64,
    pub leaves: u64,
    pub references: u64,
    pub duplicate_fraction: f64,
    /// `depth_first` (the builder's layout, renumbered depth-first) or `permuted` (§6).
    pub layout: String,
    /// `scalar`, `simd` or `throughput`.
    pub kernel: String,
    /// Lanes per packet (1 for scalar and throughput).
    pub simd_width: u32,
    /// Rays traced interleaved by one thread (the throughput kernel's `rays_in_flight`; 1 for
    /// scalar and SIMD).
    #[serde(default = "one")]
    pub rays_in_flight: u32,
    /// `primary`, `diffuse`, ...
    pub ray_kind: String,
    /// The ray generation parameters (JSON text).
    pub ray_params: String,
    /// Every `ray_stride`-th ray of the generated set was traced (1: all of them).
    #[serde(default = "one")]
    pub ray_stride: u32,
    pub rays: u64,
    /// Median over the timed repetitions.
    pub ns_per_ray: f64,
    /// Lower and upper quartile of the repetitions.
    pub ns_per_ray_q1: f64,
    pub ns_per_ray_q3: f64,
    pub repetitions: u32,
    /// Bootstrap 95% interval of the median ns/ray (empty in rows written before it existed).
    #[serde(default)]
    pub ci_low_ns_per_ray: Option<f64>,
    #[serde(default)]
    pub ci_high_ns_per_ray: Option<f64>,
    /// The interval met the study's `target_ci` (always true when the repetitions do not
    /// adapt; false when `max_reps` was reached first).
    #[serde(default = "yes")]
    pub timing_converged: bool,
    pub mean_inner_visited: f64,
    pub mean_leaves_visited: f64,
    pub mean_triangles_tested: f64,
    /// Standard deviation of leaves visited per ray (the paper's LCV).
    pub lcv: f64,
    /// SIMD: fraction of active lanes in inner-node and leaf steps (empty for scalar).
    pub simd_util_inner: Option<f64>,
    pub simd_util_leaf: Option<f64>,
    /// SIMD: lockstep steps per packet (inner, leaf); empty for scalar.
    pub simd_inner_steps: Option<f64>,
    pub simd_leaf_steps: Option<f64>,
    /// The wide tree's record (width 2 and nothing else for the binary kernels' rows).
    #[serde(flatten)]
    pub wide: WideRecord,
    /// The GPU's record (empty for the CPU kernels' rows).
    #[serde(flatten)]
    pub gpu: GpuRecord,
    /// CPU model and features, threads, OS.
    pub machine: String,
}

/// What a row of a GPU kernel (`gpu_scalar`, `gpu_simd`) adds: the device and its clocks, the
/// GPU library, the traversal variant and launch shape, the warps' lane use, and how many hits
/// differ from the CPU scalar kernel's (columns of their own in the CSV, after the wide record).
/// Every field is empty in CPU rows.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GpuRecord {
    /// The device's name (`host emulation (no GPU)` for the host build of the kernels).
    #[serde(default)]
    pub gpu_name: Option<String>,
    /// True when the rows came from the host build (correctness only: its times are a CPU's).
    #[serde(default)]
    pub gpu_emulation: Option<bool>,
    /// Compute capability (`9.0`), SM clock and memory clock in MHz, driver and runtime
    /// versions (as CUDA reports them, e.g. 13000).
    #[serde(default)]
    pub gpu_compute_capability: Option<String>,
    #[serde(default)]
    pub gpu_clock_mhz: Option<f64>,
    #[serde(default)]
    pub gpu_memory_clock_mhz: Option<f64>,
    #[serde(default)]
    pub gpu_driver: Option<i32>,
    #[serde(default)]
    pub gpu_runtime: Option<i32>,
    /// blake3 of the GPU library file (32 hex digits): the exact build of the kernels.
    #[serde(default)]
    pub gpu_library_hash: Option<String>,
    /// `while_while` or `speculative` (Aila & Laine 2009).
    #[serde(default)]
    pub gpu_variant: Option<String>,
    /// Threads per block and persistent blocks launched.
    #[serde(default)]
    pub gpu_block_size: Option<u32>,
    #[serde(default)]
    pub gpu_grid_size: Option<u32>,
    /// Mean share of a warp's 32 lanes doing work per traversal step (the paper's SIMD
    /// efficiency; 1/32 at most for `gpu_scalar`).
    #[serde(default)]
    pub gpu_active_lanes: Option<f64>,
    /// Rays whose GPU hit differs from the CPU scalar kernel's (closest hit: triangle or
    /// distance; any hit: occlusion). 0 is expected.
    #[serde(default)]
    pub gpu_hit_differences: Option<u64>,
}

/// What a row of a wide tree adds: its width and collapse, the wide tree's metrics and the
/// wide kernel's box tests (columns of their own in the CSV, between the SIMD columns and
/// `machine`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct WideRecord {
    /// Children per inner node of the traced tree: 2 for the builder's binary tree, 4 or 8 for
    /// its collapse (kernel `wide4`, `wide8`; `sah`, `epo` and the ray-distribution metrics
    /// stay the binary tree's, `wide_sah` and `wide_epo` are the wide tree's, and the visit
    /// counters count wide nodes).
    #[serde(default = "two")]
    pub tree_width: u32,
    /// The collapse that made the wide tree, with every parameter (JSON text); empty for width 2.
    #[serde(default)]
    pub wide_collapse: Option<String>,
    /// Seconds the collapse took (on top of `build_seconds`).
    #[serde(default)]
    pub collapse_seconds: Option<f64>,
    /// SAH and EPO of the wide tree, one C_inn per wide-node visit (`bvhq_metrics::wide`).
    #[serde(default)]
    pub wide_sah: Option<f64>,
    #[serde(default)]
    pub wide_epo: Option<f64>,
    /// Mean children per wide inner node.
    #[serde(default)]
    pub wide_mean_children: Option<f64>,
    /// Wide kernel: child boxes tested per ray.
    #[serde(default)]
    pub mean_boxes_tested: Option<f64>,
}

impl Default for WideRecord {
    /// A binary tree's: width 2, no collapse.
    fn default() -> WideRecord {
        WideRecord {
            tree_width: 2,
            wide_collapse: None,
            collapse_seconds: None,
            wide_sah: None,
            wide_epo: None,
            wide_mean_children: None,
            mean_boxes_tested: None,
        }
    }
}

fn two() -> u32 {
    2
}

fn one() -> u32 {
    1
}

fn yes() -> bool {
    true
}

/// A JSON object's fields in the order they appear in the text.
struct OrderedFields(Vec<(String, serde_json::Value)>);

impl<'de> Deserialize<'de> for OrderedFields {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> serde::de::Visitor<'de> for V {
            type Value = OrderedFields;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a JSON object")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<OrderedFields, A::Error> {
                let mut v = Vec::new();
                while let Some((k, x)) = map.next_entry::<String, serde_json::Value>()? {
                    v.push((k, x));
                }
                Ok(OrderedFields(v))
            }
        }
        d.deserialize_map(V)
    }
}

impl ResultRow {
    /// The fields of the row in declaration order, which is the documented CSV column order
    /// (`serde_json::Value` maps are sorted by key, so the row is read back from its JSON text
    /// field by field instead).
    pub fn fields(&self) -> Vec<(String, serde_json::Value)> {
        let text = serde_json::to_string(self).expect("a row serialises");
        serde_json::from_str::<OrderedFields>(&text).expect("a row's JSON reads back").0
    }

    /// The CSV header (the field names in declaration order).
    pub fn csv_header() -> String {
        ResultRow::example().fields().into_iter().map(|(k, _)| k).collect::<Vec<_>>().join(",")
    }

    /// One CSV line (RFC 4180 quoting for text fields).
    pub fn csv_line(&self) -> String {
        self.fields()
            .into_iter()
            .map(|(_, x)| match x {
                serde_json::Value::String(s) => format!("\"{}\"", s.replace('"', "\"\"")),
                serde_json::Value::Null => String::new(),
                other => other.to_string(),
            })
            .collect::<Vec<_>>()
            .join(",")
    }

    /// A filled-in row for tests and the CSV header.
    pub fn example() -> ResultRow {
        ResultRow {
            program_version: env!("CARGO_PKG_VERSION").into(),
            build_id: "git:0 exe:0 isa:portable".into(),
            scene: "s".into(),
            scene_source: "zoo:s".into(),
            scene_hash: "0".into(),
            triangles: 1,
            rotation_deg: 0.0,
            builder: "b".into(),
            builder_params: "{}".into(),
            build_seconds: 0.0,
            kept_start_tree: false,
            sah: 1.0,
            sah_inner: Some(0.5),
            sah_leaf: Some(0.5),
            epo: 1.0,
            epo_inner: 0.5,
            epo_leaf: 0.5,
            eq2: 1.0,
            rsah: None,
            rsah_open: None,
            repo: None,
            metric_ray_params: None,
            metric_rays: None,
            sah_ratio_r: None,
            metric_root_miss: None,
            metric_no_leaf: None,
            nodes: 1,
            leaves: 1,
            references: 1,
            duplicate_fraction: 0.0,
            layout: "depth_first".into(),
            kernel: "scalar".into(),
            simd_width: 1,
            rays_in_flight: 1,
            ray_kind: "diffuse".into(),
            ray_params: "{}".into(),
            ray_stride: 1,
            rays: 1,
            ns_per_ray: 1.0,
            ns_per_ray_q1: 1.0,
            ns_per_ray_q3: 1.0,
            repetitions: 1,
            ci_low_ns_per_ray: Some(1.0),
            ci_high_ns_per_ray: Some(1.0),
            timing_converged: true,
            mean_inner_visited: 1.0,
            mean_leaves_visited: 1.0,
            mean_triangles_tested: 1.0,
            lcv: 0.0,
            simd_util_inner: None,
            simd_util_leaf: None,
            simd_inner_steps: None,
            simd_leaf_steps: None,
            wide: WideRecord::default(),
            gpu: GpuRecord::default(),
            machine: "test".into(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The columns listed in docs/formats.md (the table of the result-rows section).
    fn documented_columns() -> Vec<String> {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/formats.md");
        let doc = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let section = doc.split("### Result rows").nth(1).expect("docs/formats.md has a result-rows section");
        let section = section.split("\n#").next().unwrap();
        section
            .lines()
            .filter_map(|l| l.strip_prefix("| `"))
            .map(|l| l.split('`').next().unwrap().to_string())
            .collect()
    }

    #[test]
    fn csv_header_is_the_documented_column_order() {
        let documented = documented_columns();
        assert!(documented.len() >= 30, "too few documented columns: {documented:?}");
        let header: Vec<String> = ResultRow::csv_header().split(',').map(String::from).collect();
        assert_eq!(header, documented);
    }

    #[test]
    fn csv_line_follows_the_header_order() {
        let mut r = ResultRow::example();
        r.scene = "a,\"b\"".into();
        r.simd_util_inner = Some(0.5);
        let line = r.csv_line();
        assert!(
            line.starts_with(&format!(
                "\"{}\",\"git:0 exe:0 isa:portable\",\"a,\"\"b\"\"\",",
                env!("CARGO_PKG_VERSION")
            )),
            "{line}"
        );
        // the SIMD columns, then the wide record of a binary row: width 2, the rest empty; then
        // the GPU record of a CPU row: all 13 columns empty
        assert!(line.ends_with(&format!(",0.5,,,,2,,,,,,{}\"test\"", ",".repeat(14))), "{line}");
    }

    /// Rows written before the SAH parts, rays in flight and the timing interval were recorded
    /// read back with them empty (the interval, the parts), 1 ray in flight and converged.
    #[test]
    fn rows_without_the_newer_columns_read_back() {
        let mut v = serde_json::to_value(ResultRow::example()).unwrap();
        let m = v.as_object_mut().unwrap();
        for k in [
            "sah_inner",
            "sah_leaf",
            "rays_in_flight",
            "ci_low_ns_per_ray",
            "ci_high_ns_per_ray",
            "timing_converged",
            "rsah",
            "rsah_open",
            "repo",
            "metric_ray_params",
            "metric_rays",
            "sah_ratio_r",
            "metric_root_miss",
            "metric_no_leaf",
        ] {
            assert!(m.remove(k).is_some(), "{k}");
        }
        let r: ResultRow = serde_json::from_value(v).unwrap();
        assert_eq!((r.sah_inner, r.sah_leaf, r.ci_low_ns_per_ray, r.ci_high_ns_per_ray), (None, None, None, None));
        assert_eq!((r.rays_in_flight, r.timing_converged), (1, true));
        assert_eq!((r.rsah, r.rsah_open, r.repo, r.metric_rays), (None, None, None, None));
    }
}
