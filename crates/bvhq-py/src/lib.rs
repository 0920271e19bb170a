//! `bvhq._bvhq`: the compiled half of the `bvhq` Python package.
//!
//! It exposes the workspace crates (scenes, builders, the metrics of Aila, Karras & Laine,
//! "On Quality Metrics of Bounding Volume Hierarchies", HPG 2013, rays and the trace kernels)
//! through plain NumPy arrays: f32 / u32 / bool arrays of fixed shapes go in and come out, and
//! the pure-Python layer (`python/bvhq/__init__.py`) packs them into the documented structured
//! dtypes and checks dtypes and field names before anything reaches this module. Output
//! arrays take over their Rust vectors without a copy; input arrays are read in place.
//!
//! Every check of bad input is the workspace's own: `Scene::try_new` for meshes,
//! `Bvh::validate_structure` / `Bvh::validate` for trees, the tree and ray file readers for
//! files, `RayParams::check` and `make_builder` for parameters. Their errors become
//! `ValueError` (bad input) or `OSError` (a file that cannot be read or written), never a
//! panic. Building, metrics, ray generation, tracing and the study run with the GIL released.
//!
//! The study (`bvhq.study`) runs `bvhq_study::runner::run_study_with_trees`, the CLI's
//! `bvhq study`, in-process: its configuration is the CLI's `StudyConfig`, made here from a
//! few arguments and named options, so that a study from Python writes the same cells (and
//! the same `config.json`) as one from the CLI.

use bvhq_core::{treefile, Aabb, BuildInfo, Bvh, InputError, Node, NodeKind, Reference, Scene, Vec3};
use bvhq_metrics::CostModel;
use bvhq_trace::{
    simd::WIDTHS, Isa, Kernel, OriginOffset, RayKind, RayParams, RaySet, SimdVariant, TimingParams, TraceLayout,
};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArray3, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::exceptions::{PyOSError, PyValueError};
use pyo3::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

type Arr1<'py, T> = Bound<'py, PyArray1<T>>;
type Arr2<'py, T> = Bound<'py, PyArray2<T>>;
type Arr3<'py, T> = Bound<'py, PyArray3<T>>;

fn value_error(e: impl std::fmt::Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// Reads a whole file, an `OSError` naming the path when it cannot be read.
fn read_file(path: &Path) -> PyResult<Vec<u8>> {
    std::fs::read(path).map_err(|e| PyOSError::new_err(format!("{}: cannot read: {e}", path.display())))
}

fn json_string(v: &impl serde::Serialize) -> String {
    serde_json::to_string(v).expect("bvhq records serialise to JSON")
}

// ---------------------------------------------------------------------------------------------
// Scenes

/// A checked triangle mesh (see `bvhq.Scene`).
#[pyclass(frozen, name = "Scene", module = "bvhq._bvhq")]
struct PyScene {
    inner: Arc<Scene>,
}

#[pymethods]
impl PyScene {
    /// Makes a scene from float32 (N, 3) vertices and uint32 (M, 3) indices through
    /// `Scene::try_new` (finite coordinates within ±1e12, indices in range, at least one
    /// triangle); the error names the first bad vertex or triangle.
    #[new]
    #[pyo3(signature = (vertices, indices, name = "numpy".to_string(), source = "<numpy>".to_string()))]
    fn new(
        vertices: PyReadonlyArray2<'_, f32>,
        indices: PyReadonlyArray2<'_, u32>,
        name: String,
        source: String,
    ) -> PyResult<Self> {
        let v = vertices.as_array();
        let i = indices.as_array();
        if v.ncols() != 3 {
            return Err(value_error(format!("{source}: vertices: shape {:?}, expected (N, 3)", v.shape())));
        }
        if i.ncols() != 3 {
            return Err(value_error(format!("{source}: indices: shape {:?}, expected (M, 3)", i.shape())));
        }
        let positions: Vec<Vec3> = v.rows().into_iter().map(|r| Vec3::new(r[0], r[1], r[2])).collect();
        let tris: Vec<[u32; 3]> = i.rows().into_iter().map(|r| [r[0], r[1], r[2]]).collect();
        let scene = Scene::try_new(name, source, positions, tris).map_err(value_error)?;
        Ok(PyScene { inner: Arc::new(scene) })
    }

    #[getter]
    fn name(&self) -> String {
        self.inner.name.clone()
    }
    #[getter]
    fn source(&self) -> String {
        self.inner.source.clone()
    }
    #[getter]
    fn hash(&self) -> String {
        self.inner.hash().to_string()
    }
    #[getter]
    fn triangle_count(&self) -> usize {
        self.inner.triangle_count()
    }
    #[getter]
    fn vertex_count(&self) -> usize {
        self.inner.positions.len()
    }

    /// The vertices as a new float32 (N, 3) array.
    fn vertices<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f32>> {
        let flat: Vec<f32> = self.inner.positions.iter().flat_map(|p| p.to_array()).collect();
        Array2::from_shape_vec((self.inner.positions.len(), 3), flat).expect("shape").into_pyarray(py)
    }

    /// The indices as a new uint32 (M, 3) array.
    fn indices<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<u32>> {
        let flat: Vec<u32> = self.inner.indices.iter().flatten().copied().collect();
        Array2::from_shape_vec((self.inner.indices.len(), 3), flat).expect("shape").into_pyarray(py)
    }

    /// `SceneInfo` with the `shape` statistics as JSON, the object `bvhq scenes info --json`
    /// prints (made the same way, through a JSON value, so every number has the same digits).
    fn info_json(&self) -> PyResult<String> {
        let mut v = serde_json::to_value(self.inner.info()).map_err(value_error)?;
        v["shape"] = serde_json::to_value(bvhq_scenes::shape::shape(&self.inner)).map_err(value_error)?;
        Ok(json_string(&v))
    }

    /// The viewpoints as JSON.
    fn viewpoints_json(&self) -> String {
        json_string(&self.inner.viewpoints)
    }
}

/// Loads a scene file (PLY, OBJ, glTF/GLB with its `.views.json`).
#[pyfunction]
fn load_scene(py: Python<'_>, path: PathBuf) -> PyResult<PyScene> {
    if let Err(e) = std::fs::metadata(&path) {
        return Err(PyOSError::new_err(format!("{}: cannot read: {e}", path.display())));
    }
    let scene = py.detach(|| bvhq_scenes::load_scene(&path)).map_err(value_error)?;
    Ok(PyScene { inner: Arc::new(scene) })
}

/// A scene from a file path or a `zoo:KIND[:BUDGET[:SEED]]` spec, as the CLI opens it.
#[pyfunction]
fn open_scene(py: Python<'_>, spec: String) -> PyResult<PyScene> {
    let is_zoo = bvhq_scenes::zoo::parse_spec(&spec).map_err(value_error)?.is_some();
    if !is_zoo {
        return load_scene(py, PathBuf::from(spec));
    }
    let scene = py.detach(|| bvhq_scenes::open_scene(&spec)).map_err(value_error)?;
    Ok(PyScene { inner: Arc::new(scene) })
}

/// The zoo kinds as JSON (name, family, summary, default budget).
#[pyfunction]
fn zoo_kinds_json() -> String {
    let rows: Vec<serde_json::Value> = bvhq_scenes::zoo::kinds()
        .iter()
        .map(|k| {
            serde_json::json!({"name": k.name, "family": k.family, "summary": k.summary,
                "default_budget": k.default_budget})
        })
        .collect();
    json_string(&rows)
}

// ---------------------------------------------------------------------------------------------
// Builders and trees

/// Every registered builder as JSON: name, summary, paper, default parameters.
#[pyfunction]
fn builders_json() -> PyResult<String> {
    let mut rows = Vec::new();
    for e in bvhq_build::registry() {
        let b = (e.make)(&[]).map_err(value_error)?;
        rows.push(serde_json::json!({"name": e.name, "summary": e.summary, "paper": e.paper, "params": b.params()}));
    }
    Ok(json_string(&rows))
}

/// A tree over a scene (see `bvhq.Tree`).
#[pyclass(frozen, name = "Tree", module = "bvhq._bvhq")]
struct PyTree {
    bvh: Bvh,
    scene: Arc<Scene>,
    layout: OnceLock<TraceLayout>,
}

impl PyTree {
    fn new(bvh: Bvh, scene: Arc<Scene>) -> Self {
        PyTree { bvh, scene, layout: OnceLock::new() }
    }

    fn layout(&self) -> PyResult<&TraceLayout> {
        if let Some(l) = self.layout.get() {
            return Ok(l);
        }
        let l = TraceLayout::from_bvh(&self.bvh, &self.scene).map_err(value_error)?;
        Ok(self.layout.get_or_init(|| l))
    }
}

/// Parses the leaf collapse post-pass: `None`/"none", "uncapped" or a leaf size 1..=1024.
fn parse_collapse(s: Option<&str>) -> PyResult<Option<Option<u32>>> {
    match s {
        None | Some("none") => Ok(None),
        Some("uncapped") => Ok(Some(None)),
        Some(n) => match n.parse::<u32>() {
            Ok(v) if (1..=1024).contains(&v) => Ok(Some(Some(v))),
            _ => Err(value_error(format!("collapse {n}: expected None, 'uncapped' or a leaf size in 1..=1024"))),
        },
    }
}

/// Builds a tree with a registered builder (parameters as `key=value` strings over its
/// defaults), optionally followed by the SAH leaf collapse, and validates it.
#[pyfunction]
#[pyo3(signature = (scene, builder, params, collapse = None))]
fn build(
    py: Python<'_>,
    scene: &PyScene,
    builder: String,
    params: Vec<(String, String)>,
    collapse: Option<String>,
) -> PyResult<PyTree> {
    let b = bvhq_build::make_builder(&builder, &params).map_err(value_error)?;
    let collapse = parse_collapse(collapse.as_deref())?;
    let s = scene.inner.clone();
    let bvh = py.detach(|| -> Result<Bvh, String> {
        let mut bvh = b.build(&s).map_err(|e| e.to_string())?;
        if let Some(cap) = collapse {
            let (c_inn, c_tri) = (bvhq_core::C_INN, bvhq_core::C_TRI);
            let mut c = bvhq_build::optimize::leaf_collapse::collapse_leaves(&bvh, c_inn, c_tri, cap);
            c.info.params["post_collapse"] = serde_json::json!({"c_inn": c_inn, "c_tri": c_tri, "max_leaf_size": cap});
            bvh = c;
        }
        bvh.validate(&s).map_err(|e| format!("builder {builder} produced an invalid tree on {}: {e}", s.name))?;
        Ok(bvh)
    });
    Ok(PyTree::new(bvh.map_err(PyValueError::new_err)?, scene.inner.clone()))
}

/// Boxes as a (N, 2, 3) float32 array: [min xyz, max xyz].
fn boxes_array<'py>(py: Python<'py>, boxes: impl ExactSizeIterator<Item = Aabb>) -> Bound<'py, PyArray3<f32>> {
    let n = boxes.len();
    let flat: Vec<f32> = boxes.flat_map(|b| [b.min.to_array(), b.max.to_array()]).flatten().collect();
    Array3::from_shape_vec((n, 2, 3), flat).expect("shape").into_pyarray(py)
}

/// Reads a (N, 2, 3) box array.
fn read_boxes(what: &str, a: &PyReadonlyArray3<'_, f32>) -> PyResult<Vec<Aabb>> {
    let v = a.as_array();
    if v.shape()[1..] != [2, 3] {
        return Err(value_error(format!("{what}: shape {:?}, expected (N, 2, 3)", v.shape())));
    }
    Ok(v.outer_iter()
        .map(|b| Aabb {
            min: Vec3::new(b[[0, 0]], b[[0, 1]], b[[0, 2]]),
            max: Vec3::new(b[[1, 0]], b[[1, 1]], b[[1, 2]]),
        })
        .collect())
}

#[pymethods]
impl PyTree {
    /// A tree from plain arrays (the Python layer unpacks the structured ones), checked with
    /// `Bvh::validate_structure` and then `Bvh::validate` against the scene.
    #[staticmethod]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (scene, node_bounds, is_leaf, a, b, ref_tri, ref_bounds, builder, params_json,
        max_leaf_size = None, splits_references = false))]
    fn from_arrays(
        py: Python<'_>,
        scene: &PyScene,
        node_bounds: PyReadonlyArray3<'_, f32>,
        is_leaf: PyReadonlyArray1<'_, bool>,
        a: PyReadonlyArray1<'_, u32>,
        b: PyReadonlyArray1<'_, u32>,
        ref_tri: PyReadonlyArray1<'_, u32>,
        ref_bounds: PyReadonlyArray3<'_, f32>,
        builder: String,
        params_json: &str,
        max_leaf_size: Option<u32>,
        splits_references: bool,
    ) -> PyResult<PyTree> {
        let params: serde_json::Value =
            serde_json::from_str(params_json).map_err(|e| value_error(format!("params: not JSON: {e}")))?;
        if !params.is_object() {
            return Err(value_error("params: must be a dict"));
        }
        let boxes = read_boxes("nodes", &node_bounds)?;
        let (leaf, a, b) = (is_leaf.as_array(), a.as_array(), b.as_array());
        let n = boxes.len();
        if leaf.len() != n || a.len() != n || b.len() != n {
            return Err(value_error("nodes: the node fields have different lengths"));
        }
        let nodes: Vec<Node> = (0..n)
            .map(|i| if leaf[i] { Node::leaf(boxes[i], a[i], b[i]) } else { Node::inner(boxes[i], a[i], b[i]) })
            .collect();
        let rboxes = read_boxes("refs", &ref_bounds)?;
        let tri = ref_tri.as_array();
        if tri.len() != rboxes.len() {
            return Err(value_error("refs: the reference fields have different lengths"));
        }
        let refs: Vec<Reference> = tri.iter().zip(rboxes).map(|(&tri, bounds)| Reference { tri, bounds }).collect();
        if max_leaf_size == Some(0) {
            return Err(value_error("max_leaf_size: must be at least 1"));
        }
        let s = scene.inner.clone();
        let mut info = BuildInfo::manual(&s);
        info.builder = builder;
        info.params = params;
        info.max_leaf_size = max_leaf_size;
        info.splits_references = splits_references;
        let bvh = Bvh { nodes, refs, info };
        py.detach(|| bvh.validate_structure().and_then(|_| bvh.validate(&s)))
            .map_err(|e| value_error(format!("invalid tree: {e}")))?;
        Ok(PyTree::new(bvh, s))
    }

    /// The nodes as (bounds (N, 2, 3) f32, is_leaf (N,) bool, a (N,) u32, b (N,) u32) with
    /// a, b = left, right for inner nodes and first, count for leaves.
    fn node_arrays<'py>(&self, py: Python<'py>) -> (Arr3<'py, f32>, Arr1<'py, bool>, Arr1<'py, u32>, Arr1<'py, u32>) {
        let nodes = &self.bvh.nodes;
        let (mut leaf, mut a, mut b) =
            (Vec::with_capacity(nodes.len()), Vec::with_capacity(nodes.len()), Vec::with_capacity(nodes.len()));
        for n in nodes {
            let (l, x, y) = match n.kind {
                NodeKind::Inner { left, right } => (false, left, right),
                NodeKind::Leaf { first, count } => (true, first, count),
            };
            leaf.push(l);
            a.push(x);
            b.push(y);
        }
        (
            boxes_array(py, nodes.iter().map(|n| n.bounds)),
            Array1::from(leaf).into_pyarray(py),
            Array1::from(a).into_pyarray(py),
            Array1::from(b).into_pyarray(py),
        )
    }

    /// The references as (tri (R,) u32, bounds (R, 2, 3) f32).
    fn ref_arrays<'py>(&self, py: Python<'py>) -> (Bound<'py, PyArray1<u32>>, Bound<'py, PyArray3<f32>>) {
        let tri: Vec<u32> = self.bvh.refs.iter().map(|r| r.tri).collect();
        (PyArray1::from_vec(py, tri), boxes_array(py, self.bvh.refs.iter().map(|r| r.bounds)))
    }

    /// `BuildInfo` as JSON.
    fn info_json(&self) -> String {
        json_string(&self.bvh.info)
    }

    /// The scene this tree is over.
    fn scene(&self) -> PyScene {
        PyScene { inner: self.scene.clone() }
    }

    /// `bvhq_metrics::tree_metrics` as JSON (the object `bvhq metrics --json` prints as
    /// "metrics").
    fn metrics_json(&self, py: Python<'_>, c_inn: f64, c_tri: f64) -> PyResult<String> {
        if !(c_inn.is_finite() && c_inn > 0.0 && c_tri.is_finite() && c_tri > 0.0) {
            return Err(value_error(format!("c_inn {c_inn}, c_tri {c_tri}: costs must be finite and > 0")));
        }
        let cost = CostModel { c_inn, c_tri };
        let m = py.detach(|| bvhq_metrics::tree_metrics(&self.bvh, &self.scene, cost));
        Ok(json_string(&m))
    }

    /// `Bvh::validate` against the scene; a `ValueError` names the invariant and the node.
    fn validate(&self, py: Python<'_>) -> PyResult<()> {
        py.detach(|| self.bvh.validate(&self.scene)).map_err(|e| value_error(format!("invalid tree: {e}")))
    }

    /// Writes the `.bvhq` file (`bvhq_core::treefile`), atomically. The scene source is
    /// recorded when the CLI can reopen it (a zoo spec or an existing file).
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let src = &self.scene.source;
        let reopenable = matches!(bvhq_scenes::zoo::parse_spec(src), Ok(Some(_))) || Path::new(src).is_file();
        let extra = if reopenable {
            let recorded = match std::fs::canonicalize(src) {
                Ok(p) if !matches!(bvhq_scenes::zoo::parse_spec(src), Ok(Some(_))) => p.display().to_string(),
                _ => src.clone(),
            };
            serde_json::json!({ "scene_source": recorded })
        } else {
            serde_json::json!({})
        };
        let bytes = treefile::to_bytes(&self.bvh, extra);
        py.detach(|| treefile::write_atomic(&path, &bytes))
            .map_err(|e| PyOSError::new_err(format!("{}: cannot write: {e}", path.display())))
    }

    /// Traces `rays`; returns (tri (N,) u32 with 0xFFFFFFFF for a miss, t (N,) f32,
    /// counters (inner, leaves, tris) or None, LCV or None, timing JSON or None, SIMD
    /// statistics JSON or None, kernel name).
    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    #[pyo3(signature = (rays, kernel, counters, width, variant, isa, reps, warmup, pin))]
    fn trace<'py>(
        &self,
        py: Python<'py>,
        rays: &PyRays,
        kernel: &str,
        counters: bool,
        width: usize,
        variant: &str,
        isa: Option<String>,
        reps: usize,
        warmup: usize,
        pin: bool,
    ) -> PyResult<(
        Bound<'py, PyArray1<u32>>,
        Bound<'py, PyArray1<f32>>,
        Option<(Bound<'py, PyArray1<u32>>, Bound<'py, PyArray1<u32>>, Bound<'py, PyArray1<u32>>)>,
        Option<f64>,
        Option<String>,
        Option<String>,
        String,
    )> {
        let set = &rays.set;
        set.check_scene(&self.scene, "rays").map_err(value_error)?;
        if set.is_empty() {
            return Err(value_error("rays: the ray set is empty"));
        }
        if reps > 10_000 || warmup > 10_000 {
            return Err(value_error(format!("reps {reps}, warmup {warmup}: each must be at most 10000")));
        }
        let k = match kernel {
            "scalar" => Kernel::Scalar,
            "simd" => {
                if !WIDTHS.contains(&width) {
                    return Err(value_error(format!("width {width}: must be 8, 16 or 32")));
                }
                let variant = SimdVariant::parse(variant)
                    .ok_or_else(|| value_error(format!("variant {variant}: expected while_while or speculative")))?;
                let avail = Isa::available();
                let isa = match isa {
                    None => Isa::best(),
                    Some(name) => avail.iter().copied().find(|i| i.name() == name).ok_or_else(|| {
                        let names: Vec<&str> = avail.iter().map(|i| i.name()).collect();
                        value_error(format!("isa {name}: this CPU runs {}", names.join(", ")))
                    })?,
                };
                Kernel::Simd { width, variant, isa }
            }
            k => return Err(value_error(format!("kernel {k}: expected 'scalar' or 'simd'"))),
        };
        let layout = self.layout()?;
        let (result, stats, timing) = py.detach(|| {
            let (result, stats) = match k {
                Kernel::Simd { width, variant, isa } => {
                    let (r, s) =
                        bvhq_trace::trace_simd_with(layout, &set.rays, set.query(), width, variant, isa, counters);
                    (r, Some(s))
                }
                _ => (bvhq_trace::scalar::trace_rays(layout, &set.rays, set.query(), counters), None),
            };
            let timing = (reps > 0).then(|| {
                let tp = TimingParams { warmup, reps, pin, max_reps: reps, ..TimingParams::default() };
                bvhq_trace::measure_interleaved(&[layout], set, k, &tp).remove(0)
            });
            (result, stats, timing)
        });
        let tri: Vec<u32> = result.hits.iter().map(|h| h.tri).collect();
        let t: Vec<f32> = result.hits.iter().map(|h| h.t).collect();
        let (ctr, lcv) = match result.counters {
            Some(c) => {
                let leaves: Vec<u32> = c.iter().map(|x| x.leaves).collect();
                let lcv = bvhq_metrics::lcv::leaf_count_variability(&leaves);
                let inner: Vec<u32> = c.iter().map(|x| x.inner).collect();
                let tris: Vec<u32> = c.iter().map(|x| x.tris).collect();
                (
                    Some((PyArray1::from_vec(py, inner), PyArray1::from_vec(py, leaves), PyArray1::from_vec(py, tris))),
                    Some(lcv),
                )
            }
            None => (None, None),
        };
        Ok((
            PyArray1::from_vec(py, tri),
            PyArray1::from_vec(py, t),
            ctr,
            lcv,
            timing.map(|t| json_string(&t)),
            stats.map(|s| json_string(&s)),
            k.name(),
        ))
    }
}

/// Reads a `.bvhq` file and checks it against `scene` (the scene it was built for, and every
/// invariant). An unreadable file is an `OSError`; a malformed one a `ValueError`.
#[pyfunction]
fn load_tree(py: Python<'_>, path: PathBuf, scene: &PyScene) -> PyResult<PyTree> {
    let bytes = read_file(&path)?;
    let name = path.display().to_string();
    let s = scene.inner.clone();
    let bvh = py.detach(|| -> Result<Bvh, String> {
        let (bvh, _) = treefile::from_bytes(&bytes, &name).map_err(|e: InputError| e.to_string())?;
        if bvh.info.scene_hash != s.hash() {
            return Err(format!(
                "{name}: built for scene {} (hash {}), but the scene given is {} (hash {})",
                bvh.info.scene_name,
                bvh.info.scene_hash,
                s.name,
                s.hash()
            ));
        }
        bvh.validate(&s).map_err(|e| format!("{name}: invalid tree: {e}"))?;
        Ok(bvh)
    });
    Ok(PyTree::new(bvh.map_err(PyValueError::new_err)?, s))
}

// ---------------------------------------------------------------------------------------------
// Rays

/// A ray set (see `bvhq.Rays`).
#[pyclass(frozen, name = "Rays", module = "bvhq._bvhq")]
struct PyRays {
    set: RaySet,
}

#[pymethods]
impl PyRays {
    /// `RaySet::generate` with the given `RayParams`; `tree` (or, when None, a tree built
    /// with `builder` at its defaults) finds the primary hits. Every valid tree gives the same
    /// rays.
    #[staticmethod]
    #[allow(clippy::too_many_arguments)]
    #[pyo3(signature = (scene, kind, width, height, spp, seed, viewpoints, ao_fraction, light, pull_back, tree, builder))]
    fn generate(
        py: Python<'_>,
        scene: &PyScene,
        kind: &str,
        width: u32,
        height: u32,
        spp: u32,
        seed: u64,
        viewpoints: Vec<String>,
        ao_fraction: f32,
        light: Option<[f32; 3]>,
        pull_back: Option<f32>,
        tree: Option<&PyTree>,
        builder: String,
    ) -> PyResult<PyRays> {
        let kind = RayKind::parse(kind)
            .ok_or_else(|| value_error(format!("kind {kind}: expected primary, diffuse, shadow or ao")))?;
        let offset = match pull_back {
            None => OriginOffset::Normal,
            Some(fraction) => OriginOffset::PullBack { fraction },
        };
        let params = RayParams { kind, viewpoints, width, height, spp, seed, offset, light, ao_fraction };
        params.check().map_err(value_error)?;
        if let Some(t) = tree {
            if t.scene.hash() != scene.inner.hash() {
                return Err(value_error("tree: built for another scene"));
            }
        }
        let b = if tree.is_none() { Some(bvhq_build::make_builder(&builder, &[]).map_err(value_error)?) } else { None };
        let s = scene.inner.clone();
        let set = py.detach(|| -> Result<RaySet, String> {
            let built;
            let bvh = match (tree, b) {
                (Some(t), _) => &t.bvh,
                (None, Some(b)) => {
                    built = b.build(&s).map_err(|e| e.to_string())?;
                    &built
                }
                (None, None) => unreachable!("a builder is made when no tree is given"),
            };
            RaySet::generate(&s, bvh, &params).map_err(|e| e.to_string())
        });
        Ok(PyRays { set: set.map_err(PyValueError::new_err)? })
    }

    /// Reads a `.rays` file.
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<PyRays> {
        let bytes = read_file(&path)?;
        let name = path.display().to_string();
        let set = py.detach(|| RaySet::from_bytes(&bytes, &name)).map_err(value_error)?;
        Ok(PyRays { set })
    }

    /// Writes the `.rays` file atomically.
    fn save(&self, py: Python<'_>, path: PathBuf) -> PyResult<()> {
        let bytes = self.set.to_bytes();
        py.detach(|| treefile::write_atomic(&path, &bytes))
            .map_err(|e| PyOSError::new_err(format!("{}: cannot write: {e}", path.display())))
    }

    /// (org (N, 3) f32, dir (N, 3) f32, t_min (N,) f32, t_max (N,) f32).
    fn arrays<'py>(&self, py: Python<'py>) -> (Arr2<'py, f32>, Arr2<'py, f32>, Arr1<'py, f32>, Arr1<'py, f32>) {
        let r = &self.set.rays;
        let n = r.len();
        let org: Vec<f32> = r.iter().flat_map(|x| x.org).collect();
        let dir: Vec<f32> = r.iter().flat_map(|x| x.dir).collect();
        (
            Array2::from_shape_vec((n, 3), org).expect("shape").into_pyarray(py),
            Array2::from_shape_vec((n, 3), dir).expect("shape").into_pyarray(py),
            PyArray1::from_vec(py, r.iter().map(|x| x.t_min).collect()),
            PyArray1::from_vec(py, r.iter().map(|x| x.t_max).collect()),
        )
    }

    /// The file header (scene, kind, query, every parameter, cameras) as JSON.
    fn header_json(&self) -> String {
        json_string(&self.set.header)
    }

    fn __len__(&self) -> usize {
        self.set.len()
    }
}

// ---------------------------------------------------------------------------------------------
// The study

/// Options of `bvhq.study` that set a field of `StudyConfig.timing`, `.cost` or `.rays`; any
/// other option names a top-level field of `StudyConfig`.
const TIMING_OPTIONS: [&str; 4] = ["warmup", "pin", "target_ci", "max_reps"];
const COST_OPTIONS: [&str; 2] = ["c_inn", "c_tri"];
const RAY_OPTIONS: [(&str, &str); 4] =
    [("ray_kind", "kind"), ("light", "light"), ("ao_fraction", "ao_fraction"), ("offset", "offset")];
/// Fields set by the arguments of `bvhq.study` themselves (not options).
const ARGUMENT_FIELDS: [&str; 6] = ["scenes", "builders", "kernels", "rays", "timing", "out"];

/// The `StudyConfig` of `bvhq.study`: diffuse rays of `width` × `height` × `spp`, `reps` timed
/// repetitions after one warm-up round, unrotated, no layout test and no images unless the
/// options ask for them; every other field as the CLI sets it. `options` (a JSON object)
/// override fields by name.
#[allow(clippy::too_many_arguments)]
fn study_config(
    scenes: Vec<String>,
    builders: Vec<String>,
    kernels: Vec<String>,
    (width, height, spp): (u32, u32, u32),
    reps: usize,
    seed: u64,
    out: PathBuf,
    options: &serde_json::Value,
) -> PyResult<bvhq_study::runner::StudyConfig> {
    let rays = RayParams { kind: RayKind::Diffuse, width, height, spp, seed, ..RayParams::default() };
    let timing = TimingParams { reps, warmup: 1, max_reps: reps, ..TimingParams::default() };
    let mut cfg = serde_json::json!({
        "scenes": scenes, "builders": builders, "kernels": kernels, "viewpoints": [],
        "rays": rays, "simd_width": 32, "timing": timing,
        "rotated": false, "rotated_kernels": [], "rotated_ray_stride": 1,
        "layout_test": false, "layout_seed": 1, "image_width": 0, "image_height": 0,
        "cost": CostModel::default(), "ray_builder": "binned_sah", "shard": null, "out": out,
        "widths": [2], "wide_collapse": "dp",
        "gpu_variant": "speculative", "gpu_resolution": [1024, 768], "gpu_block_size": 0, "gpu_library": null,
    });
    let opts = options.as_object().ok_or_else(|| value_error("options: must be a dict"))?;
    let mut adapt = false;
    for (k, v) in opts {
        if k == "wide_collapse" {
            // named in the error (serde's own message would not say which option it was)
            let name = v.as_str().unwrap_or("");
            name.parse::<bvhq_build::wide::CollapseKind>()
                .map_err(|_| value_error(format!("wide_collapse {v}: must be \"dp\" or \"greedy\"")))?;
        }
        if TIMING_OPTIONS.contains(&k.as_str()) {
            adapt |= k == "target_ci" && v.as_f64().is_some_and(|x| x > 0.0);
            cfg["timing"][k] = v.clone();
        } else if COST_OPTIONS.contains(&k.as_str()) {
            cfg["cost"][k] = v.clone();
        } else if let Some((_, field)) = RAY_OPTIONS.iter().find(|(o, _)| o == k) {
            cfg["rays"][*field] = v.clone();
        } else if cfg.get(k).is_some() && !ARGUMENT_FIELDS.contains(&k.as_str()) {
            cfg[k] = v.clone();
        } else {
            let mut known: Vec<&str> = cfg
                .as_object()
                .map(|o| o.keys().map(|k| k.as_str()).filter(|k| !ARGUMENT_FIELDS.contains(k)).collect())
                .unwrap_or_default();
            known.extend(TIMING_OPTIONS.iter().chain(&COST_OPTIONS).chain(RAY_OPTIONS.iter().map(|(o, _)| o)));
            known.sort_unstable();
            return Err(value_error(format!("unknown option '{k}' (options: {})", known.join(", "))));
        }
    }
    if adapt && !opts.contains_key("max_reps") {
        cfg["timing"]["max_reps"] = (4 * reps).into();
    }
    serde_json::from_value(cfg).map_err(|e| value_error(format!("options: {e}")))
}

/// Runs the study (`bvhq study`) with the tree files `trees` measured beside the builders;
/// returns the rows of this build in the `out` folder as a JSON list of objects (the
/// columns of results.csv, in order). Bad input, a tree whose scene is not in the study
/// included, is a `ValueError`.
#[pyfunction]
#[allow(clippy::too_many_arguments)]
#[pyo3(signature = (scenes, builders, kernels, width, height, spp, reps, seed, out, options_json, trees))]
fn study(
    py: Python<'_>,
    scenes: Vec<String>,
    builders: Vec<String>,
    kernels: Vec<String>,
    width: u32,
    height: u32,
    spp: u32,
    reps: usize,
    seed: u64,
    out: PathBuf,
    options_json: &str,
    trees: Vec<PathBuf>,
) -> PyResult<String> {
    let options: serde_json::Value =
        serde_json::from_str(options_json).map_err(|e| value_error(format!("options: not JSON: {e}")))?;
    let cfg = study_config(scenes, builders, kernels, (width, height, spp), reps, seed, out, &options)?;
    let run = py.detach(|| bvhq_study::runner::run_study_with_trees(&cfg, &trees)).map_err(|e| match e {
        bvhq_study::runner::StudyError::Input(m) => value_error(m),
        bvhq_study::runner::StudyError::Run(m) => pyo3::exceptions::PyRuntimeError::new_err(m),
    })?;
    Ok(json_string(&run.rows))
}

#[pymodule]
fn _bvhq(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyScene>()?;
    m.add_class::<PyTree>()?;
    m.add_class::<PyRays>()?;
    m.add_function(wrap_pyfunction!(load_scene, m)?)?;
    m.add_function(wrap_pyfunction!(open_scene, m)?)?;
    m.add_function(wrap_pyfunction!(zoo_kinds_json, m)?)?;
    m.add_function(wrap_pyfunction!(builders_json, m)?)?;
    m.add_function(wrap_pyfunction!(build, m)?)?;
    m.add_function(wrap_pyfunction!(load_tree, m)?)?;
    m.add_function(wrap_pyfunction!(study, m)?)?;
    m.add("C_INN", bvhq_core::C_INN)?;
    m.add("C_TRI", bvhq_core::C_TRI)?;
    Ok(())
}
