//! `bvhq import` through the real binary: `export` then `import` gives back the `.bvhq` file
//! byte for byte (plain, splitting and collapsed builders); a minimal hand-written tree JSON
//! imports and measures; malformed JSON (truncated, wrong types, out-of-range child index,
//! cycle, NaN box, wrong scene hash, references not consecutive) exits 2 naming the file and
//! the JSON place, and never writes or replaces the output. Scenes are tiny zoo scenes.

use serde_json::{json, Value};
use std::path::Path;
use std::process::{Command, Output};

const ZOO: &str = "zoo:scanned:2000:1";

fn bvhq(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bvhq")).args(args).current_dir(dir).output().expect("run bvhq")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(dir: &Path, args: &[&str]) -> String {
    let o = bvhq(dir, args);
    assert!(o.status.success(), "bvhq {} failed: {}", args.join(" "), stderr(&o));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn read_json(path: &Path) -> Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

/// Builds `builder` on the zoo scene (extra `bvhq build` options in `more`) and exports it:
/// returns the tree file's name and the export JSON's.
fn built_and_exported(dir: &Path, builder: &str, more: &[&str]) -> (String, String) {
    let tree = format!("{builder}.bvhq");
    let mut args = vec!["build", ZOO, "--builder", builder, "--out", &tree];
    args.extend_from_slice(more);
    ok(dir, &args);
    let js = format!("{builder}.json");
    ok(dir, &["export", &tree, "--json", &js]);
    (tree, js)
}

#[test]
fn export_then_import_gives_the_same_tree_file() {
    let d = tempfile::tempdir().unwrap();
    for (builder, more) in
        [("sweep_sah", &[][..]), ("sbvh", &[][..]), ("lbvh", &["--collapse", "uncapped"][..]), ("ploc", &[][..])]
    {
        let (tree, js) = built_and_exported(d.path(), builder, more);
        let back = format!("{builder}-back.bvhq");
        // with --scene and with the scene recorded in the JSON
        ok(d.path(), &["import", &js, "--scene", ZOO, "--out", &back]);
        let (a, b) = (std::fs::read(d.path().join(&tree)).unwrap(), std::fs::read(d.path().join(&back)).unwrap());
        assert!(
            a == b,
            "{builder}: imported tree file differs from the exported one ({} vs {} bytes)",
            a.len(),
            b.len()
        );
        let again = format!("{builder}-again.bvhq");
        ok(d.path(), &["import", &js, "--out", &again]);
        assert!(std::fs::read(d.path().join(&again)).unwrap() == a, "{builder}: import without --scene differs");
    }
    let j = read_json(&d.path().join("sbvh.json"));
    assert_eq!(j["info"]["splits_references"], true);
    assert_eq!(j["extra"]["scene_source"], ZOO);
}

/// Numbers of the tree file's extra record keep their last digit through export and import:
/// 2000 values of 17 significant digits (a parser that is one unit in the last place off on
/// any of them changes the file).
#[test]
fn extra_numbers_keep_every_digit_through_export_and_import() {
    let d = tempfile::tempdir().unwrap();
    let (_, js) = built_and_exported(d.path(), "binned_sah", &[]);
    let mut j = read_json(&d.path().join(&js));
    let probe: Vec<f64> =
        (1..=2000).map(|i| (i as f64 * 0.618_033_988_749_894_9).sin() * 10f64.powi(i % 9 - 4)).collect();
    j["extra"]["probe"] = json!(probe);
    std::fs::write(d.path().join("probe.json"), serde_json::to_vec(&j).unwrap()).unwrap();
    ok(d.path(), &["import", "probe.json", "--out", "b.bvhq"]);
    ok(d.path(), &["export", "b.bvhq", "--json", "b.json"]);
    let back: Vec<f64> = read_json(&d.path().join("b.json"))["extra"]["probe"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let differ = probe.iter().zip(&back).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
    assert_eq!(differ, 0, "{differ} of {} numbers changed", probe.len());
    ok(d.path(), &["import", "b.json", "--out", "c.bvhq"]);
    assert!(std::fs::read(d.path().join("b.bvhq")).unwrap() == std::fs::read(d.path().join("c.bvhq")).unwrap());
}

/// A tree JSON with only the documented required keys: two leaves of one triangle each.
fn minimal_tree(hash: &str) -> Value {
    let t0 = json!({"min": [0.0, 0.0, 0.0], "max": [1.0, 1.0, 0.0]});
    let t1 = json!({"min": [2.0, 0.0, 0.0], "max": [3.0, 1.0, 0.0]});
    json!({
        "format": "bvhq-tree-json", "version": 1,
        "scene": {"hash": hash, "triangles": 2},
        "nodes": [
            {"bounds": {"min": [0.0, 0.0, 0.0], "max": [3.0, 1.0, 0.0]}, "children": [1, 2]},
            {"bounds": t0, "refs": [0]},
            {"bounds": t1, "refs": [1]}
        ],
        "references": [
            {"tri": 0, "min": t0["min"], "max": t0["max"]},
            {"tri": 1, "min": t1["min"], "max": t1["max"]}
        ]
    })
}

fn two_triangles(dir: &Path) -> (String, String) {
    let ply = "ply\nformat ascii 1.0\nelement vertex 6\nproperty float x\nproperty float y\nproperty float z\n\
               element face 2\nproperty list uchar int vertex_indices\nend_header\n\
               0 0 0\n1 0 0\n0 1 0\n2 0 0\n3 0 0\n3 1 0\n3 0 1 2\n3 3 4 5\n";
    std::fs::write(dir.join("two.ply"), ply).unwrap();
    let info: Value = serde_json::from_str(&ok(dir, &["scenes", "info", "two.ply", "--json"])).unwrap();
    ("two.ply".into(), info["hash"].as_str().unwrap().to_string())
}

#[test]
fn a_hand_written_tree_imports_and_measures() {
    let d = tempfile::tempdir().unwrap();
    let (scene, hash) = two_triangles(d.path());
    std::fs::write(d.path().join("mine.json"), minimal_tree(&hash).to_string()).unwrap();
    ok(d.path(), &["import", "mine.json", "--scene", &scene, "--out", "mine.bvhq"]);
    assert!(ok(d.path(), &["validate", "mine.bvhq"]).contains("valid"));
    let m: Value = serde_json::from_str(&ok(d.path(), &["metrics", "mine.bvhq", "--json"])).unwrap();
    assert_eq!(m["info"]["builder"], "import");
    assert_eq!(m["info"]["scene_name"], "two");
    assert_eq!(m["metrics"]["stats"]["leaves"], 2);
    // SAH of the two unit leaves under a 3 × 1 flat root: areas 2·1, 2·1, 2·3 → 1.2 + 2/6 + 2/6
    let sah = m["metrics"]["sah"].as_f64().unwrap();
    assert!((sah - (1.2 + 4.0 / 6.0)).abs() < 1e-6, "sah {sah}");
    // without --scene and without extra there is no scene to check against
    let o = bvhq(d.path(), &["import", "mine.json", "--out", "x.bvhq"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("mine.json: extra.scene_source: no scene recorded; pass --scene"), "{}", stderr(&o));
}

/// `bvhq import NAME --scene SCENE --out out.bvhq` must fail with exit 2, name the file and
/// `place`, and leave the existing out.bvhq untouched.
fn refused(dir: &Path, name: &str, bytes: &[u8], scene: &str, place: &str) -> String {
    std::fs::write(dir.join(name), bytes).unwrap();
    std::fs::write(dir.join("out.bvhq"), b"keep me").unwrap();
    let o = bvhq(dir, &["import", name, "--scene", scene, "--out", "out.bvhq"]);
    let e = stderr(&o);
    assert!(!e.contains("panicked"), "{name}: panicked: {e}");
    assert_eq!(o.status.code(), Some(2), "{name}: expected exit 2: {e}");
    let want = format!("{name}: {place}");
    assert!(e.contains(&want), "{name}: stderr does not name '{want}': {e}");
    assert_eq!(std::fs::read(dir.join("out.bvhq")).unwrap(), b"keep me", "{name}: output replaced");
    e
}

#[test]
fn malformed_tree_json_is_refused_naming_file_and_place() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    let (_, js) = built_and_exported(dir, "sweep_sah", &[]);
    let bytes = std::fs::read(dir.join(&js)).unwrap();
    let good = read_json(&dir.join(&js));
    let nodes = good["nodes"].as_array().unwrap().len();
    // an inner node below the root, and a leaf
    let inner = (1..nodes).find(|&i| good["nodes"][i].get("children").is_some()).unwrap();
    let leaf = (0..nodes).find(|&i| good["nodes"][i].get("refs").is_some()).unwrap();
    let edit = |f: &dyn Fn(&mut Value)| {
        let mut v = good.clone();
        f(&mut v);
        serde_json::to_vec(&v).unwrap()
    };
    let cases: Vec<(&str, Vec<u8>, String)> = vec![
        ("truncated.json", bytes[..bytes.len() / 2].to_vec(), "line ".into()),
        ("empty.json", Vec::new(), "line 1 column 0".into()),
        ("array.json", b"[1, 2]".to_vec(), "top level: expected an object".into()),
        ("format.json", edit(&|v| v["format"] = json!("bvh")), "format: 'bvh'".into()),
        ("version.json", edit(&|v| v["version"] = json!(2)), "version: tree JSON version 2".into()),
        (
            "child-type.json",
            edit(&|v| v["nodes"][0]["children"][1] = json!("2")),
            "nodes[0].children[1]: expected an integer".into(),
        ),
        ("child-negative.json", edit(&|v| v["nodes"][0]["children"][0] = json!(-1)), "nodes[0].children[0]".into()),
        (
            "bounds-type.json",
            edit(&|v| v["nodes"][inner]["bounds"]["max"] = json!({"x": 1})),
            format!("nodes[{inner}].bounds.max: expected an array"),
        ),
        (
            "tri-type.json",
            edit(&|v| v["references"][3]["tri"] = json!(1.5)),
            "references[3].tri: expected an integer".into(),
        ),
        (
            "out-of-range.json",
            edit(&|v| v["nodes"][0]["children"][0] = json!(nodes + 5)),
            format!("nodes[0]: not a valid tree: node 0: child index {} out of range", nodes + 5),
        ),
        (
            "cycle.json",
            edit(&|v| v["nodes"][inner]["children"][0] = json!(0)),
            "nodes[0]: not a valid tree: node 0 is reached more than once".into(),
        ),
        (
            "self.json",
            edit(&|v| v["nodes"][inner]["children"][1] = json!(inner)),
            format!("nodes[{inner}]: not a valid tree: node {inner} is reached more than once"),
        ),
        (
            "nan-box.json",
            edit(&|v| v["nodes"][inner]["bounds"]["min"][1] = Value::Null),
            format!("nodes[{inner}].bounds.min[1]: expected a number, got null"),
        ),
        (
            "huge-box.json",
            edit(&|v| v["references"][0]["max"][2] = json!(1e300)),
            "references[0].max[2]: 1e+300 is not a finite f32".into(),
        ),
        (
            "scene-hash.json",
            edit(&|v| {
                v["scene"]["hash"] = json!("00000000000000000000000000000000");
                v["info"]["scene_hash"] = json!("00000000000000000000000000000000");
            }),
            "scene.hash: the tree is for scene hash 00000000000000000000000000000000".into(),
        ),
        (
            "hash-disagrees.json",
            edit(&|v| v["scene"]["hash"] = json!("ffff")),
            "scene.hash: ffff differs from the build record's".into(),
        ),
        (
            "refs-gap.json",
            edit(&|v| {
                let r = v["nodes"][leaf]["refs"].as_array_mut().unwrap();
                r.push(json!(r[0].as_u64().unwrap() + 10_000));
            }),
            format!("nodes[{leaf}].refs["),
        ),
        (
            "no-refs.json",
            edit(&|v| {
                v["nodes"][leaf].as_object_mut().unwrap().remove("refs");
            }),
            format!("nodes[{leaf}]: has neither 'children'"),
        ),
        (
            "missing-nodes.json",
            edit(&|v| {
                v.as_object_mut().unwrap().remove("nodes");
            }),
            "top level: missing key 'nodes'".into(),
        ),
    ];
    for (name, b, place) in &cases {
        refused(dir, name, b, ZOO, place);
    }
    // a box not inside its parent's: named at the node whose child it is
    let shrunk = edit(&|v| v["nodes"][inner]["bounds"]["max"] = v["nodes"][inner]["bounds"]["min"].clone());
    let e = refused(dir, "outside.json", &shrunk, ZOO, "nodes[");
    assert!(e.contains("invalid tree for zoo:scanned:2000:1: node ") && e.contains("is not inside it"), "{e}");
    // the right tree for another scene
    let e = refused(dir, "other.json", &bytes, "zoo:scanned:2000:2", "scene.hash");
    assert!(e.contains("zoo:scanned:2000:2 has hash"), "{e}");
    // the output is never one of the inputs
    let o = bvhq(dir, &["import", &js, "--scene", ZOO, "--out", &js]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert_eq!(std::fs::read(dir.join(&js)).unwrap(), bytes);
    let o = bvhq(dir, &["import", "nosuch.json", "--scene", ZOO, "--out", "n.bvhq"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("nosuch.json: cannot read"), "{}", stderr(&o));
}

/// `bvhq study` at `--quick` settings on one small scene with `binned_sah` and the trees of
/// `trees` (exit status and stderr).
fn study_with_trees(dir: &Path, trees: &str, out: &str) -> Output {
    let scene = "zoo:scanned:1500:3";
    bvhq(
        dir,
        &[
            "study",
            "--quick",
            "--scenes",
            scene,
            "--builders",
            "binned_sah",
            "--kernels",
            "scalar",
            "--res",
            "24x16",
            "--rays-per-pixel",
            "2",
            "--reps",
            "1",
            "--trees",
            trees,
            "--out",
            out,
        ],
    )
}

fn rows_of(dir: &Path, out: &str) -> Vec<Value> {
    read_json(&dir.join(out).join("results.json"))["rows"].as_array().unwrap().clone()
}

#[test]
fn study_measures_trees_made_elsewhere_beside_the_builders() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    let scene = "zoo:scanned:1500:3";
    std::fs::create_dir(dir.join("trees")).unwrap();
    // a tree exported and imported through the CLI, under the name my_tree
    ok(dir, &["build", scene, "--builder", "lbvh", "--out", "lbvh.bvhq"]);
    ok(dir, &["export", "lbvh.bvhq", "--json", "lbvh.json"]);
    ok(dir, &["import", "lbvh.json", "--out", "trees/my_tree.bvhq"]);
    let o = study_with_trees(dir, "trees", "s");
    assert!(o.status.success(), "study failed: {}", stderr(&o));
    let rows = rows_of(dir, "s");
    let named = |b: &str, rot: f64| rows.iter().filter(|r| r["builder"] == b && r["rotation_deg"] == rot).count();
    // scalar kernel × (depth-first, permuted) layouts, unrotated; the rotated study has no user tree
    assert_eq!(named("binned_sah", 0.0), 2, "{rows:?}");
    assert_eq!(named("file:my_tree", 0.0), 2, "{rows:?}");
    assert!(named("binned_sah", 45.0) > 0);
    assert_eq!(named("file:my_tree", 45.0), 0);
    let mine = rows.iter().find(|r| r["builder"] == "file:my_tree").unwrap();
    let params: Value = serde_json::from_str(mine["builder_params"].as_str().unwrap()).unwrap();
    assert_eq!(params["builder"], "lbvh");
    assert!(params["params"].is_object());
    let file_hash = params["file_hash"].as_str().unwrap().to_string();
    assert_eq!(file_hash.len(), 32);
    let sah: Value = serde_json::from_str(&ok(dir, &["metrics", "trees/my_tree.bvhq", "--json"])).unwrap();
    assert_eq!(mine["sah"], sah["metrics"]["sah"]);
    let csv = std::fs::read_to_string(dir.join("s/results.csv")).unwrap();
    assert!(csv.contains("\"file:my_tree\""));
    let config = read_json(&dir.join("s/config.json"));
    assert_eq!(config["trees"][0]["name"], "file:my_tree");
    assert_eq!(config["trees"][0]["file_hash"], file_hash.as_str());
    let report = std::fs::read_to_string(dir.join("s/report.md")).unwrap();
    assert!(report.contains("unrotated study only"), "report notes do not say so");

    // a re-run measures nothing; a changed file under the same name is measured again, and
    // its old rows leave the report
    let o = study_with_trees(dir, "trees", "s");
    assert!(stderr(&o).contains("rot 0: 0 cells measured"), "{}", stderr(&o));
    ok(dir, &["build", scene, "--builder", "sweep_sah", "--out", "trees/my_tree.bvhq"]);
    let o = study_with_trees(dir, "trees", "s");
    assert!(o.status.success(), "study failed: {}", stderr(&o));
    assert!(stderr(&o).contains("rot 0: 2 cells measured"), "{}", stderr(&o));
    let rows = rows_of(dir, "s");
    let mine: Vec<&Value> = rows.iter().filter(|r| r["builder"] == "file:my_tree").collect();
    assert_eq!(mine.len(), 2);
    for r in mine {
        let p: Value = serde_json::from_str(r["builder_params"].as_str().unwrap()).unwrap();
        assert_eq!(p["builder"], "sweep_sah");
        assert_ne!(p["file_hash"], file_hash.as_str());
    }

    // a tree of a scene the study does not have: exit 2 naming the file, nothing written
    std::fs::create_dir(dir.join("other")).unwrap();
    ok(dir, &["build", "zoo:scanned:1500:4", "--builder", "lbvh", "--out", "other/stranger.bvhq"]);
    let o = study_with_trees(dir, "other", "s2");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("stranger.bvhq: built for scene"), "{}", stderr(&o));
    assert!(stderr(&o).contains("not among the study's scenes"), "{}", stderr(&o));
    assert!(!dir.join("s2").exists(), "the study folder was made");
    // a folder without tree files, a missing folder, a corrupt tree file
    std::fs::create_dir(dir.join("none")).unwrap();
    let o = study_with_trees(dir, "none", "s3");
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("none: --trees: the folder holds no .bvhq tree file"), "{}", stderr(&o));
    let o = study_with_trees(dir, "missing", "s3");
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("missing: --trees: cannot list"), "{}", stderr(&o));
    std::fs::create_dir(dir.join("bad")).unwrap();
    std::fs::write(dir.join("bad/cut.bvhq"), &std::fs::read(dir.join("lbvh.bvhq")).unwrap()[..100]).unwrap();
    let o = study_with_trees(dir, "bad", "s3");
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("cut.bvhq: byte"), "{}", stderr(&o));
    assert!(!dir.join("s3").exists());
}
