//! `bvhq import TREE.json --scene S --out T.bvhq`: the inverse of `bvhq export`.
//!
//! Reads the documented JSON form of a tree (docs/formats.md, *Tree JSON*), made by `bvhq
//! export` or by any other tool, checks it against its scene and writes the binary `.bvhq`
//! file, so that trees built elsewhere can be measured beside the built-in builders (`bvhq
//! metrics`, `trace`, `study --trees`). A tree exported by `bvhq export` imports to the same
//! `.bvhq` file, byte for byte: the export carries the full build record (`info`) and the
//! tree file's `extra` record.
//!
//! Every problem is bad input (exit 2) naming the JSON file and the place in it as a JSON path
//! (`nodes[5].children[1]`, `references[3].min[0]`, `scene.hash`): JSON syntax (line and
//! column), wrong types, indices beyond 32 bits, numbers that are not finite in f32, a scene
//! hash that is not the scene's, and every invariant of `Bvh::validate_structure` and
//! `Bvh::validate` (cycles, shared or unreachable nodes, child indices out of range, boxes
//! not inside their parent's, references missing or in two leaves). Nothing is written
//! unless the whole tree is valid, and the output is written atomically.

use crate::cmd_build::{recorded_source, refuse_overwrite, scene_files, tree_metrics, write_output};
use crate::error::CliError;
use bvhq_core::{treefile, Aabb, BuildInfo, Bvh, InputError, Node, Reference, Scene, ValidationError, Vec3};
use bvhq_metrics::CostModel;
use clap::Args;
use serde_json::Value;
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct ImportArgs {
    /// The tree as JSON (`bvhq export` writes it; docs/formats.md describes it).
    pub json: PathBuf,
    /// The scene the tree was built for (default: `extra.scene_source` of the JSON).
    #[arg(long)]
    pub scene: Option<String>,
    /// The `.bvhq` file to write.
    #[arg(long)]
    pub out: PathBuf,
}

/// The largest leaf the binary format holds (the count shares its word with the leaf bit).
const MAX_LEAF_REFS: u64 = 0x7FFF_FFFF;

/// The place of a key missing from the top-level object.
const TOP: &str = "top level";

/// Reads values out of the parsed JSON, each error naming the file and the JSON path.
struct Doc<'a> {
    file: &'a str,
}

impl Doc<'_> {
    fn err(&self, place: impl Into<String>, message: impl Into<String>) -> CliError {
        InputError::at(self.file, place, message).into()
    }

    fn object<'v>(&self, v: &'v Value, place: &str) -> Result<&'v serde_json::Map<String, Value>, CliError> {
        v.as_object().ok_or_else(|| self.err(place, format!("expected an object, got {}", kind(v))))
    }

    fn field<'v>(&self, obj: &'v Value, key: &str, place: &str) -> Result<&'v Value, CliError> {
        let o = self.object(obj, place)?;
        o.get(key).ok_or_else(|| self.err(place, format!("missing key '{key}'")))
    }

    fn array<'v>(&self, v: &'v Value, place: &str) -> Result<&'v Vec<Value>, CliError> {
        v.as_array().ok_or_else(|| self.err(place, format!("expected an array, got {}", kind(v))))
    }

    fn string<'v>(&self, v: &'v Value, place: &str) -> Result<&'v str, CliError> {
        v.as_str().ok_or_else(|| self.err(place, format!("expected a string, got {}", kind(v))))
    }

    /// An index or count: an integer in 0..2³².
    fn u32(&self, v: &Value, place: &str) -> Result<u32, CliError> {
        match v.as_u64() {
            Some(x) if x <= u32::MAX as u64 => Ok(x as u32),
            _ => Err(self.err(place, format!("expected an integer in 0..=4294967295, got {}", short(v)))),
        }
    }

    /// A coordinate: a number that is finite as f32 (the tree file stores f32).
    fn f32(&self, v: &Value, place: &str) -> Result<f32, CliError> {
        let x = v.as_f64().ok_or_else(|| self.err(place, format!("expected a number, got {}", short(v))))?;
        let f = x as f32;
        if !f.is_finite() {
            return Err(self.err(place, format!("{} is not a finite f32", short(v))));
        }
        Ok(f)
    }

    fn vec3(&self, v: &Value, place: &str) -> Result<Vec3, CliError> {
        let a = self.array(v, place)?;
        if a.len() != 3 {
            return Err(self.err(place, format!("expected [x, y, z], got {} numbers", a.len())));
        }
        let c = |i: usize| self.f32(&a[i], &format!("{place}[{i}]"));
        Ok(Vec3::new(c(0)?, c(1)?, c(2)?))
    }

    /// `{"min": [x,y,z], "max": [x,y,z]}` (a node's `bounds`, or a reference itself).
    fn aabb(&self, v: &Value, place: &str) -> Result<Aabb, CliError> {
        let min = self.vec3(self.field(v, "min", place)?, &format!("{place}.min"))?;
        let max = self.vec3(self.field(v, "max", place)?, &format!("{place}.max"))?;
        Ok(Aabb { min, max })
    }

    fn node(&self, v: &Value, i: usize) -> Result<Node, CliError> {
        let place = format!("nodes[{i}]");
        let o = self.object(v, &place)?;
        let bounds = self.aabb(self.field(v, "bounds", &place)?, &format!("{place}.bounds"))?;
        match (o.get("children"), o.get("refs")) {
            (Some(c), None) => {
                let cp = format!("{place}.children");
                let c = self.array(c, &cp)?;
                if c.len() != 2 {
                    return Err(self.err(&cp, format!("an inner node has 2 children, this one {}", c.len())));
                }
                let left = self.u32(&c[0], &format!("{cp}[0]"))?;
                let right = self.u32(&c[1], &format!("{cp}[1]"))?;
                Ok(Node::inner(bounds, left, right))
            }
            (None, Some(r)) => {
                let rp = format!("{place}.refs");
                let r = self.array(r, &rp)?;
                let mut first = 0;
                for (k, x) in r.iter().enumerate() {
                    let idx = self.u32(x, &format!("{rp}[{k}]"))?;
                    if k == 0 {
                        first = idx;
                    } else if idx as u64 != first as u64 + k as u64 {
                        return Err(self.err(
                            format!("{rp}[{k}]"),
                            format!(
                                "reference {idx} after {}: a leaf's references must be consecutive indices \
                                 (first, first+1, ...), as the tree file stores each leaf as one range",
                                first as u64 + k as u64 - 1
                            ),
                        ));
                    }
                }
                if r.len() as u64 > MAX_LEAF_REFS {
                    return Err(self.err(&rp, format!("{} references: a leaf holds at most {MAX_LEAF_REFS}", r.len())));
                }
                Ok(Node::leaf(bounds, first, r.len() as u32))
            }
            (Some(_), Some(_)) => Err(self.err(&place, "has both 'children' and 'refs' (inner node or leaf?)")),
            (None, None) => Err(self.err(&place, "has neither 'children' (inner node) nor 'refs' (leaf)")),
        }
    }

    fn reference(&self, v: &Value, i: usize) -> Result<Reference, CliError> {
        let place = format!("references[{i}]");
        let tri = self.u32(self.field(v, "tri", &place)?, &format!("{place}.tri"))?;
        Ok(Reference { tri, bounds: self.aabb(v, &place)? })
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

/// A value for a message: numbers and short strings as written, anything else by its kind.
fn short(v: &Value) -> String {
    match v {
        Value::Number(n) => n.to_string(),
        Value::String(s) if s.len() <= 40 => format!("\"{s}\""),
        v => kind(v).to_string(),
    }
}

/// The JSON place of the node or reference a validation error names.
fn place_of(e: &ValidationError) -> String {
    use ValidationError::*;
    match e {
        Empty | NodeCount { .. } | BadWidth { .. } => "nodes".into(),
        SceneMismatch { .. } | SceneTriangles { .. } => "scene".into(),
        ChildOutOfRange { node, .. }
        | ReachedTwice { node }
        | Unreachable { node }
        | ChildOutsideParent { node, .. }
        | EmptyLeaf { node }
        | LeafRangeOutOfBounds { node }
        | LeafTooLarge { node, .. }
        | RefOutsideLeaf { node, .. }
        | NonFiniteBounds { node }
        | FanOut { node, .. } => format!("nodes[{node}]"),
        RefCoverage { reference, .. }
        | BadTriangleId { reference, .. }
        | RefBoundsBad { reference }
        | RefOutsideTriangle { reference, .. } => format!("references[{reference}]"),
        TriangleMissing { .. } | TriangleDuplicated { .. } => "references".into(),
    }
}

/// The build record: `info` when the JSON has it (as `bvhq export` writes it), which must then
/// agree with the top-level `builder`, `params` and `scene`; otherwise made from those (a
/// hand-written tree: no leaf size limit, splitting when there are more references than
/// triangles).
fn build_info(d: &Doc, j: &Value, refs: usize) -> Result<BuildInfo, CliError> {
    let scene = d.field(j, "scene", TOP)?;
    let hash = d.string(d.field(scene, "hash", "scene")?, "scene.hash")?.to_string();
    let triangles = d.u32(d.field(scene, "triangles", "scene")?, "scene.triangles")?;
    let builder = match j.get("builder") {
        Some(b) => Some(d.string(b, "builder")?.to_string()),
        None => None,
    };
    let params = match j.get("params") {
        Some(p) => {
            d.object(p, "params")?;
            Some(p.clone())
        }
        None => None,
    };
    let name = match scene.get("name") {
        Some(n) => Some(d.string(n, "scene.name")?.to_string()),
        None => None,
    };
    let Some(info) = j.get("info") else {
        return Ok(BuildInfo {
            builder: builder.unwrap_or_else(|| "import".into()),
            params: params.unwrap_or_else(|| serde_json::json!({})),
            scene_name: name.unwrap_or_default(),
            scene_hash: hash,
            scene_triangles: triangles,
            max_leaf_size: None,
            splits_references: refs > triangles as usize,
            kept_start_tree: false,
        });
    };
    let info: BuildInfo =
        serde_json::from_value(info.clone()).map_err(|e| d.err("info", format!("not a build record: {e}")))?;
    let disagree = |place: &str, top: String, rec: String| {
        d.err(place, format!("{top} differs from the build record's {rec} (info); edit both or remove info"))
    };
    if let Some(b) = builder.filter(|b| *b != info.builder) {
        return Err(disagree("builder", format!("'{b}'"), format!("'{}'", info.builder)));
    }
    if let Some(p) = params.filter(|p| *p != info.params) {
        return Err(disagree("params", p.to_string(), info.params.to_string()));
    }
    if hash != info.scene_hash {
        return Err(disagree("scene.hash", hash, info.scene_hash));
    }
    if triangles != info.scene_triangles {
        return Err(disagree("scene.triangles", triangles.to_string(), info.scene_triangles.to_string()));
    }
    if let Some(n) = name.filter(|n| *n != info.scene_name) {
        return Err(disagree("scene.name", n, info.scene_name));
    }
    Ok(info)
}

/// Parses and checks the tree of `bytes` (the JSON file `file`), without the scene.
fn parse_tree(file: &str, bytes: &[u8]) -> Result<(Bvh, Option<Value>), CliError> {
    let d = Doc { file };
    let j: Value = serde_json::from_slice(bytes).map_err(|e| {
        d.err(format!("line {} column {}", e.line(), e.column()), format!("not JSON (truncated or malformed): {e}"))
    })?;
    d.object(&j, TOP)?;
    let format = d.string(d.field(&j, "format", TOP)?, "format")?;
    if format != "bvhq-tree-json" {
        return Err(d.err("format", format!("'{format}', expected 'bvhq-tree-json'")));
    }
    let version = d.field(&j, "version", TOP)?;
    if version.as_u64() != Some(1) {
        return Err(d.err("version", format!("tree JSON version {}, this bvhq reads version 1", short(version))));
    }
    if let Some(root) = j.get("root") {
        if root.as_u64() != Some(0) {
            return Err(d.err("root", format!("{}: the root must be node 0", short(root))));
        }
    }
    let nodes = d.array(d.field(&j, "nodes", TOP)?, "nodes")?;
    let nodes: Vec<Node> = nodes.iter().enumerate().map(|(i, n)| d.node(n, i)).collect::<Result<_, _>>()?;
    let refs = d.array(d.field(&j, "references", TOP)?, "references")?;
    let refs: Vec<Reference> = refs.iter().enumerate().map(|(i, r)| d.reference(r, i)).collect::<Result<_, _>>()?;
    let info = build_info(&d, &j, refs.len())?;
    let extra = match j.get("extra") {
        None | Some(Value::Null) => None,
        Some(e) => {
            d.object(e, "extra")?;
            Some(e.clone())
        }
    };
    let bvh = Bvh { nodes, refs, info };
    bvh.validate_structure().map_err(|e| d.err(place_of(&e), format!("not a valid tree: {e}")))?;
    Ok((bvh, extra))
}

/// Checks a parsed tree against its scene: the hash and triangle count first, then every
/// invariant of [`Bvh::validate`].
fn check_against_scene(file: &str, bvh: &mut Bvh, scene: &Scene, spec: &str) -> Result<(), CliError> {
    let d = Doc { file };
    if bvh.info.scene_hash != scene.hash() {
        return Err(d.err(
            "scene.hash",
            format!("the tree is for scene hash {}, but {spec} has hash {}", bvh.info.scene_hash, scene.hash()),
        ));
    }
    if bvh.info.scene_name.is_empty() {
        bvh.info.scene_name = scene.name.clone();
    }
    bvh.validate(scene).map_err(|e| d.err(place_of(&e), format!("invalid tree for {spec}: {e}")))
}

pub fn import(a: ImportArgs) -> Result<(), CliError> {
    let file = a.json.display().to_string();
    let bytes = std::fs::read(&a.json).map_err(|e| CliError::usage(format!("{file}: cannot read: {e}")))?;
    let (mut bvh, extra) = parse_tree(&file, &bytes)?;
    let spec = match (&a.scene, extra.as_ref().and_then(|e| e.get("scene_source"))) {
        (Some(s), _) => s.clone(),
        (None, Some(Value::String(s))) => s.clone(),
        _ => return Err(CliError::usage(format!("{file}: extra.scene_source: no scene recorded; pass --scene"))),
    };
    let mut inputs = vec![a.json.clone()];
    inputs.extend(scene_files(&spec));
    refuse_overwrite(&a.out, &inputs)?;
    if a.scene.is_none() && !scene_files(&spec).is_empty() && !Path::new(&spec).exists() {
        return Err(CliError::usage(format!(
            "{file}: extra.scene_source: the scene file {spec} does not exist; pass --scene"
        )));
    }
    let scene = bvhq_scenes::open_scene(&spec)?;
    check_against_scene(&file, &mut bvh, &scene, &spec)?;
    // `extra` is carried as it is, with its metrics (when it has them) recomputed for the tree
    // as imported: an edited tree never carries the metrics of the tree it was edited from.
    let extra = match extra {
        Some(mut e) => {
            if e.get("metrics").is_some() {
                e["metrics"] = serde_json::to_value(tree_metrics(&bvh, &scene, CostModel::default()))
                    .map_err(|e| CliError::other(e.to_string()))?;
            }
            e
        }
        None => serde_json::json!({
            "scene_source": recorded_source(&spec),
            "metrics": tree_metrics(&bvh, &scene, CostModel::default()),
        }),
    };
    write_output(&a.out, &treefile::to_bytes(&bvh, extra))?;
    println!(
        "{}: {} nodes, {} references ({} on {}) -> {}",
        file,
        bvh.nodes.len(),
        bvh.refs.len(),
        bvh.info.builder,
        bvh.info.scene_name,
        a.out.display()
    );
    Ok(())
}

/// The `.bvhq` files of `bvhq study --trees DIR`, sorted by name; a missing folder or one
/// without tree files is bad input naming it.
pub fn tree_files(dir: &Path) -> Result<Vec<PathBuf>, CliError> {
    let entries = std::fs::read_dir(dir)
        .map_err(|e| CliError::usage(format!("{}: --trees: cannot list the folder: {e}", dir.display())))?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().and_then(|e| e.to_str()) == Some("bvhq"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(CliError::usage(format!("{}: --trees: the folder holds no .bvhq tree file", dir.display())));
    }
    Ok(files)
}

/// The report's note on the trees of `--trees`.
pub fn trees_note(files: &[PathBuf], rotated: bool) -> String {
    if files.is_empty() {
        return String::new();
    }
    let names: Vec<String> =
        files.iter().filter_map(|f| f.file_stem().map(|s| format!("file:{}", s.to_string_lossy()))).collect();
    format!(
        " Trees made elsewhere ({}), each measured on the scene it was built for{}.",
        names.join(", "),
        if rotated {
            "; they cannot be rebuilt for the rotated scenes, so they are in the unrotated study only"
        } else {
            ""
        }
    )
}
