//! End-to-end tests of the `bvhq` command line through the real binary, centred on the
//! project's bad-input standard: malformed or truncated files, unknown formats, non-finite
//! coordinates, out-of-range indices, empty meshes and absurd parameters get a clear error that
//! names the file and the place, exit code 2, no panic, and no half-written output file.
//! Also the happy paths: zoo scenes written as PLY hash like the zoo spec, every registered
//! builder gives a tree `bvhq validate` accepts, builds are deterministic, export JSON follows
//! docs/formats.md. Scenes are tiny (≤ 3000 triangles) so the file runs in well under a minute.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

const ZOO: &str = "zoo:scanned:2000:1";

fn bvhq(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bvhq")).args(args).current_dir(dir).output().expect("run bvhq")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn never_panics(o: &Output, what: &str) {
    let e = stderr(o);
    assert!(!e.contains("panicked"), "{what}: panicked: {e}");
    assert_ne!(o.status.code(), Some(101), "{what}: exit 101: {e}");
}

fn ok(dir: &Path, args: &[&str]) -> String {
    let o = bvhq(dir, args);
    never_panics(&o, &args.join(" "));
    assert!(o.status.success(), "bvhq {} failed: {}", args.join(" "), stderr(&o));
    stdout(&o)
}

/// Runs a command that must fail as bad input: exit 2, no panic, stderr names every `needles`
/// entry (the file and the place), and none of `outputs` exists afterwards.
fn bad_input(dir: &Path, args: &[&str], needles: &[&str], outputs: &[&str]) -> String {
    let o = bvhq(dir, args);
    let what = format!("bvhq {}", args.join(" "));
    never_panics(&o, &what);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{what}: expected exit 2, stderr: {e}");
    for n in needles {
        assert!(e.contains(n), "{what}: stderr does not name '{n}': {e}");
    }
    for out in outputs {
        assert!(!dir.join(out).exists(), "{what}: left an output file {out} behind");
    }
    e
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

fn json(s: &str) -> serde_json::Value {
    serde_json::from_str(s).unwrap_or_else(|e| panic!("not JSON ({e}): {s}"))
}

/// `bvhq builders --json`, parsed.
fn builders(dir: &Path) -> Vec<serde_json::Value> {
    json(&ok(dir, &["builders", "--json"])).as_array().expect("array").clone()
}

fn builder_names(dir: &Path) -> Vec<String> {
    builders(dir).iter().map(|b| b["name"].as_str().expect("name").to_string()).collect()
}

fn scene_hash(dir: &Path, scene: &str) -> String {
    json(&ok(dir, &["scenes", "info", scene, "--json"]))["hash"].as_str().expect("hash").to_string()
}

/// An ASCII PLY with the given vertices and triangles.
fn ascii_ply(vertices: &[[f32; 3]], faces: &[[u32; 3]]) -> String {
    let mut s = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        vertices.len(),
        faces.len()
    );
    for v in vertices {
        s += &format!("{} {} {}\n", v[0], v[1], v[2]);
    }
    for f in faces {
        s += &format!("3 {} {} {}\n", f[0], f[1], f[2]);
    }
    s
}

/// A mesh of degenerate triangles (points, collinear, repeated corners) mixed with exactly
/// duplicated proper triangles. Returns the PLY text and the number of zero-area triangles.
fn degenerate_ply(groups: u32, proper: bool) -> (String, usize) {
    let mut v = Vec::new();
    let mut f = Vec::new();
    let mut degenerate = 0;
    for g in 0..groups {
        let (x, y, z) = ((g % 7) as f32 * 0.3, (g / 7 % 5) as f32 * 0.4, (g / 35) as f32 * 0.5);
        let k = v.len() as u32;
        v.extend([[x, y, z], [x + 0.1, y, z], [x + 0.2, y, z], [x, y + 0.1, z]]);
        f.push([k, k, k]); // a point
        f.push([k, k + 1, k + 2]); // collinear
        f.push([k + 1, k + 2, k + 1]); // a repeated corner
        degenerate += 3;
        if proper {
            f.push([k, k + 1, k + 3]); // a proper triangle, twice
            f.push([k, k + 1, k + 3]);
        }
    }
    (ascii_ply(&v, &f), degenerate)
}

// ---------------------------------------------------------------------------------------------
// scenes list | gen | info

#[test]
fn scenes_list_names_kinds_that_gen_accepts() {
    let d = tmp();
    let list = ok(d.path(), &["scenes", "list"]);
    let kinds: Vec<&str> = list.lines().skip(1).filter_map(|l| l.split_whitespace().next()).collect();
    assert!(kinds.len() >= 12, "expected the zoo's kinds, got {kinds:?}");
    assert!(kinds.contains(&"scanned"));
    // a written zoo scene reads back with the same hash as the zoo spec (two kinds: time)
    for kind in ["scanned", "conference"] {
        let out = format!("{kind}.ply");
        ok(d.path(), &["scenes", "gen", kind, "--budget", "2000", "--out", &out]);
        assert!(d.path().join(format!("{kind}.views.json")).exists(), "gen writes the views beside the PLY");
        let from_file = scene_hash(d.path(), &out);
        let from_zoo = scene_hash(d.path(), &format!("zoo:{kind}:2000:1"));
        assert_eq!(from_file, from_zoo, "{kind}: PLY round trip changes the scene");
        let info = json(&ok(d.path(), &["scenes", "info", &out, "--json"]));
        let tris = info["triangles"].as_u64().unwrap();
        assert!((1000..=3000).contains(&tris), "{kind}: budget 2000 gave {tris} triangles");
    }
    // another seed is another scene
    assert_ne!(scene_hash(d.path(), "zoo:scanned:2000:1"), scene_hash(d.path(), "zoo:scanned:2000:2"));
}

#[test]
fn scenes_info_prints_shape_statistics_of_a_hand_made_mesh() {
    let d = tmp();
    // two triangles of a unit square in z = 0 (axis-facing, right isosceles) and one tilted
    // triangle of the same area, four times as large an aspect
    let v = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [1.0, 1.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
        [4.0, 0.0, 1.25],
        [2.0, 0.25, 1.25],
    ];
    std::fs::write(d.path().join("m.ply"), ascii_ply(&v, &[[0, 1, 2], [0, 2, 3], [4, 5, 6]])).unwrap();
    let info = json(&ok(d.path(), &["scenes", "info", "m.ply", "--json"]));
    let shape = &info["shape"];
    assert_eq!(shape["triangles"].as_u64(), Some(3), "{info}");
    let axis = shape["axis_facing_area"].as_f64().unwrap();
    let a_tilted = 0.5 * {
        let (e1, e2) = ([4.0f64, 0.0, 0.25], [2.0f64, 0.25, 0.25]);
        let c = [e1[1] * e2[2] - e1[2] * e2[1], e1[2] * e2[0] - e1[0] * e2[2], e1[0] * e2[1] - e1[1] * e2[0]];
        (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt()
    };
    assert!((axis - 1.0 / (1.0 + a_tilted)).abs() < 1e-6, "axis-facing fraction {axis}, tilted area {a_tilted}");
    let text = ok(d.path(), &["scenes", "info", "m.ply"]);
    assert!(text.contains("axis-facing area"), "{text}");
}

#[test]
fn scenes_gen_rejects_bad_kind_budget_and_unwritable_out() {
    let d = tmp();
    bad_input(d.path(), &["scenes", "gen", "nosuch", "--budget", "2000", "--out", "a.ply"], &["nosuch"], &["a.ply"]);
    for budget in ["0", "10", "1000000000000", "-5", "many"] {
        let o = bvhq(d.path(), &["scenes", "gen", "scanned", "--budget", budget, "--out", "b.ply"]);
        never_panics(&o, budget);
        assert_eq!(o.status.code(), Some(2), "budget {budget}: {}", stderr(&o));
        assert!(!d.path().join("b.ply").exists() && !d.path().join("b.views.json").exists());
    }
    // a folder that does not exist: a failure naming the path, nothing written
    let o = bvhq(d.path(), &["scenes", "gen", "scanned", "--budget", "2000", "--out", "nodir/c.ply"]);
    never_panics(&o, "gen into a missing folder");
    assert!(!o.status.success());
    assert!(stderr(&o).contains("nodir/c.ply"), "error does not name the file: {}", stderr(&o));
    // zoo specs given as scenes
    for spec in ["zoo:", "zoo:nosuch", "zoo:scanned:abc", "zoo:scanned:0", "zoo:scanned:2000:x"] {
        bad_input(d.path(), &["scenes", "info", spec], &[spec], &[]);
    }
}

#[test]
fn scenes_info_rejects_malformed_files_naming_file_and_place() {
    let d = tmp();
    ok(d.path(), &["scenes", "gen", "scanned", "--budget", "2000", "--out", "good.ply"]);
    let good = std::fs::read(d.path().join("good.ply")).unwrap();
    let tri = [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let header_end = good.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let cases: Vec<(&str, Vec<u8>, Vec<&str>)> = vec![
        // binary PLY cut inside the vertex data, and cut inside the header
        ("cut.ply", good[..header_end + 100].to_vec(), vec!["cut.ply", "byte"]),
        ("cuthead.ply", good[..40].to_vec(), vec!["cuthead.ply"]),
        // binary PLY with trailing garbage: the counts are wrong
        ("tail.ply", [good.clone(), vec![0u8; 7]].concat(), vec!["tail.ply", "byte"]),
        ("idx.ply", ascii_ply(&tri, &[[0, 1, 7]]).into_bytes(), vec!["idx.ply", "line 13", "7"]),
        ("nan.ply", ascii_ply(&[tri[0], [f32::NAN, 0.0, 0.0], tri[2]], &[[0, 1, 2]]).into_bytes(), vec!["nan.ply"]),
        (
            "inf.ply",
            ascii_ply(&[tri[0], tri[1], [0.0, f32::INFINITY, 0.0]], &[[0, 1, 2]]).into_bytes(),
            vec!["inf.ply"],
        ),
        ("empty.ply", ascii_ply(&tri, &[]).into_bytes(), vec!["empty.ply"]),
        ("notply.ply", b"hello world\n".to_vec(), vec!["notply.ply"]),
        ("nan.obj", b"v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n".to_vec(), vec!["nan.obj", "line 2"]),
        ("inf.obj", b"v 0 0 0\nv 1 0 0\nv 0 -inf 0\nf 1 2 3\n".to_vec(), vec!["inf.obj", "line 3"]),
        ("idx.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n".to_vec(), vec!["idx.obj", "line 4"]),
        ("neg.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf -1 -2 -4\n".to_vec(), vec!["neg.obj", "line 4"]),
        ("zero.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n".to_vec(), vec!["zero.obj", "line 4"]),
        ("stmt.obj", b"v 0 0 0\nv 1 0 0\nbogus 1 2\n".to_vec(), vec!["stmt.obj", "line 3"]),
        ("coord.obj", b"v 0 0 0\nv 1 zero 0\nv 0 1 0\nf 1 2 3\n".to_vec(), vec!["coord.obj", "line 2"]),
        ("noface.obj", b"v 0 0 0\nv 1 0 0\n".to_vec(), vec!["noface.obj"]),
        ("empty.obj", Vec::new(), vec!["empty.obj"]),
        ("cut.gltf", br#"{"asset":{"version":"2.0""#.to_vec(), vec!["cut.gltf", "line 1"]),
        ("nomesh.gltf", br#"{"asset":{"version":"2.0"}}"#.to_vec(), vec!["nomesh.gltf"]),
        ("cut.glb", b"glTF\x02\x00\x00\x00".to_vec(), vec!["cut.glb", "byte"]),
        (
            "magic.glb",
            b"glXF\x02\x00\x00\x00\x14\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00".to_vec(),
            vec!["magic.glb"],
        ),
        ("scene.xyz", b"1 2 3\n".to_vec(), vec!["scene.xyz", ".xyz"]),
    ];
    for (name, bytes, needles) in &cases {
        std::fs::write(d.path().join(name), bytes).unwrap();
        bad_input(d.path(), &["scenes", "info", name], needles, &[]);
        // every command that loads a scene reports it the same way, and writes nothing
        bad_input(d.path(), &["build", name, "--builder", "lbvh", "--out", "t.bvhq"], &[name], &["t.bvhq"]);
    }
    bad_input(d.path(), &["scenes", "info", "missing.ply"], &["missing.ply"], &[]);
}

#[test]
fn malformed_views_json_is_bad_input() {
    let d = tmp();
    ok(d.path(), &["scenes", "gen", "scanned", "--budget", "2000", "--out", "v.ply"]);
    let view = |fov: &str, eye: &str| {
        format!(
            r#"{{"scene": "v", "up": [0.0, 1.0, 0.0], "views": [{{"name": "a", "eye": {eye}, "target": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": {fov}}}]}}"#
        )
    };
    let cases = [
        r#"{"scene": "v", "up": [0, 1, 0], "views": [{"name": "a""#.to_string(), // truncated
        view("200.0", "[0.0, 0.0, 5.0]"),                                        // fov out of (0, 180)
        view("45.0", "[0.0, 0.0, 0.0]"),                                         // eye == target
        view("45.0", "[0.0, 0.0]"),                                              // a 2-vector
        "[]".to_string(),
    ];
    for c in &cases {
        std::fs::write(d.path().join("v.views.json"), c).unwrap();
        bad_input(d.path(), &["scenes", "info", "v.ply"], &["v.views.json"], &[]);
    }
    // a well-formed file replaces the generated views
    std::fs::write(d.path().join("v.views.json"), view("45.0", "[0.0, 0.0, 5.0]")).unwrap();
    let info = json(&ok(d.path(), &["scenes", "info", "v.ply", "--json"]));
    assert_eq!(info["viewpoints"], serde_json::json!(["a"]));
}

#[test]
fn degenerate_triangles_are_counted_kept_and_every_builder_handles_them() {
    let d = tmp();
    for (file, proper) in [("mixed.ply", true), ("alldegen.ply", false)] {
        let (ply, degenerate) = degenerate_ply(70, proper);
        std::fs::write(d.path().join(file), ply).unwrap();
        let info = json(&ok(d.path(), &["scenes", "info", file, "--json"]));
        assert_eq!(info["degenerate_triangles"].as_u64(), Some(degenerate as u64), "{file}");
        let total = if proper { 5 * 70 } else { 3 * 70 };
        assert_eq!(info["triangles"].as_u64(), Some(total), "{file}: degenerate triangles must be kept");
        for b in builder_names(d.path()) {
            let out = format!("{file}-{b}.bvhq");
            ok(d.path(), &["build", file, "--builder", &b, "--out", &out]);
            let v = ok(d.path(), &["validate", &out]);
            assert!(v.contains("valid"), "{b} on {file}: {v}");
            let m = json(&ok(d.path(), &["metrics", &out, "--json"]));
            let sah = m["metrics"]["sah"].as_f64().unwrap_or(f64::NAN);
            assert!(sah.is_finite() && sah > 0.0, "{b} on {file}: SAH {sah}");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// builders, build

#[test]
fn builders_json_lists_every_builder_with_parameters() {
    let d = tmp();
    let list = builders(d.path());
    assert!(list.len() >= 2);
    for b in &list {
        for key in ["name", "summary", "paper"] {
            assert!(b[key].as_str().is_some_and(|s| !s.is_empty()), "builder {b}: no {key}");
        }
        assert!(b["params"].is_object(), "builder {}: params is not an object", b["name"]);
    }
    let text = ok(d.path(), &["builders"]);
    for b in &list {
        assert!(text.contains(b["name"].as_str().unwrap()));
    }
}

/// Values that are out of range or of the wrong type for a parameter with this default.
fn absurd_values(default: &serde_json::Value) -> Vec<&'static str> {
    match default {
        serde_json::Value::Number(n) if n.is_u64() => vec!["-1", "99999999999999", "abc", "1.5", "nan"],
        serde_json::Value::Number(_) => vec!["-1", "nan", "inf", "1e300", "abc"],
        serde_json::Value::Bool(_) => vec!["maybe", "2"],
        serde_json::Value::String(_) => vec!["nosuch", ""],
        serde_json::Value::Null => vec!["-1", "nan", "abc"],
        serde_json::Value::Object(_) => vec!["abc", "{\"nosuch\": 1}"],
        serde_json::Value::Array(_) => vec!["abc"],
    }
}

#[test]
fn build_rejects_unknown_parameter_names_for_every_builder() {
    let d = tmp();
    for name in builder_names(d.path()) {
        let args = ["build", ZOO, "--builder", &name, "--out", "p.bvhq", "--param", "no_such_parameter=1"];
        bad_input(d.path(), &args, &[&name, "no_such_parameter"], &["p.bvhq"]);
    }
}

/// Every parameter of every builder in `bvhq builders --json` is tried with values out of any
/// sensible range or of the wrong type; each must be refused with exit 2 naming the parameter.
#[test]
fn build_rejects_absurd_parameter_values_for_every_builder() {
    let d = tmp();
    let mut accepted = Vec::new();
    for b in builders(d.path()) {
        let name = b["name"].as_str().unwrap();
        let base = ["build", ZOO, "--builder", name, "--out", "p.bvhq", "--param"];
        for (key, default) in b["params"].as_object().unwrap() {
            if key == "seed" {
                continue; // every u64 is a valid seed
            }
            if key == "alpha" {
                continue; // sbvh: alpha = inf is the documented way to turn spatial splits off
            }
            for v in absurd_values(default) {
                let kv = format!("{key}={v}");
                let mut args: Vec<&str> = base.to_vec();
                args.push(&kv);
                let o = bvhq(d.path(), &args);
                never_panics(&o, &kv);
                if o.status.code() != Some(2) {
                    accepted.push(format!("{name} {kv} -> exit {:?}", o.status.code()));
                    let _ = std::fs::remove_file(d.path().join("p.bvhq"));
                } else {
                    assert!(stderr(&o).contains(key), "{name} {kv}: error does not name the parameter");
                    assert!(!d.path().join("p.bvhq").exists());
                }
            }
        }
    }
    assert!(accepted.is_empty(), "absurd parameters accepted:\n{}", accepted.join("\n"));
}

#[test]
fn build_rejects_bad_syntax_collapse_threads_builder_and_scene() {
    let d = tmp();
    let out = ["x.bvhq"];
    let build = |extra: &[&str]| {
        let mut a = vec!["build", ZOO, "--builder", "sweep_sah", "--out", "x.bvhq"];
        a.extend_from_slice(extra);
        a.iter().map(|s| s.to_string()).collect::<Vec<String>>()
    };
    let run_bad = |args: Vec<String>, needles: &[&str]| {
        let refs: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        bad_input(d.path(), &refs, needles, &out);
    };
    run_bad(build(&["--param", "max_leaf_size"]), &["max_leaf_size"]);
    run_bad(build(&["--param", "=4"]), &[]);
    for c in ["0", "1025", "abc", "-3", "", "4.5"] {
        run_bad(build(&[&format!("--collapse={c}")]), &["collapse"]);
    }
    let mut threads = vec!["--threads".to_string(), "0".to_string()];
    threads.extend(build(&[]));
    run_bad(threads, &["threads"]);
    bad_input(d.path(), &["build", ZOO, "--builder", "nosuch", "--out", "x.bvhq"], &["nosuch"], &out);
    bad_input(d.path(), &["build", "nofile.obj", "--builder", "lbvh", "--out", "x.bvhq"], &["nofile.obj"], &out);
    // an unwritable output: a failure naming the path, never a panic
    let o = bvhq(d.path(), &["build", ZOO, "--builder", "lbvh", "--out", "nodir/x.bvhq"]);
    never_panics(&o, "build into a missing folder");
    assert!(!o.status.success() && stderr(&o).contains("nodir/x.bvhq"), "{}", stderr(&o));
    // the collapse post-pass, capped and uncapped, gives valid trees and is recorded
    for c in ["4", "uncapped"] {
        ok(d.path(), &["build", ZOO, "--builder", "lbvh", "--collapse", c, "--out", "c.bvhq"]);
        ok(d.path(), &["validate", "c.bvhq"]);
        let m = json(&ok(d.path(), &["metrics", "c.bvhq", "--json"]));
        assert!(m["info"]["params"]["post_collapse"].is_object(), "collapse {c} not recorded");
    }
}

/// The node and reference sections and the BuildInfo of a tree file (everything but the
/// wall-clock `build_seconds` in the header's `extra`).
fn tree_content(bytes: &[u8]) -> (serde_json::Value, Vec<u8>) {
    let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[16..16 + hlen]).unwrap();
    (header["info"].clone(), bytes[16 + hlen..bytes.len() - 16].to_vec())
}

#[test]
fn every_builder_validates_and_is_deterministic() {
    let d = tmp();
    let scene = "zoo:conference:2000:3";
    for b in builder_names(d.path()) {
        let (f1, f2) = (format!("{b}-1.bvhq"), format!("{b}-2.bvhq"));
        ok(d.path(), &["build", scene, "--builder", &b, "--out", &f1]);
        ok(d.path(), &["build", scene, "--builder", &b, "--out", &f2]);
        assert!(ok(d.path(), &["validate", &f1]).contains("valid"), "{b}");
        let (a, c) = (std::fs::read(d.path().join(&f1)).unwrap(), std::fs::read(d.path().join(&f2)).unwrap());
        assert_eq!(tree_content(&a), tree_content(&c), "{b}: two builds of the same scene differ");
        // builds with several threads and with one give the same tree
        let f3 = format!("{b}-3.bvhq");
        ok(d.path(), &["--threads", "1", "build", scene, "--builder", &b, "--out", &f3]);
        let t = std::fs::read(d.path().join(&f3)).unwrap();
        assert_eq!(tree_content(&a), tree_content(&t), "{b}: --threads 1 gives another tree");
        // the recorded parameters are the builder's full parameter set
        let info = tree_content(&a).0;
        let listed = builders(d.path()).into_iter().find(|x| x["name"] == b.as_str()).unwrap();
        assert_eq!(info["params"], listed["params"], "{b}: recorded params differ from `bvhq builders`");
        assert_eq!(info["builder"], b.as_str());
    }
}

// ---------------------------------------------------------------------------------------------
// metrics, validate, export

fn built_tree(dir: &Path, builder: &str, out: &str) -> PathBuf {
    ok(dir, &["build", ZOO, "--builder", builder, "--out", out]);
    dir.join(out)
}

#[test]
fn metrics_rejects_bad_cost_constants_and_reports_json() {
    let d = tmp();
    built_tree(d.path(), "sweep_sah", "t.bvhq");
    for c in ["--c-inn=0", "--c-inn=nan", "--c-inn=-1", "--c-tri=inf", "--c-tri=-0.5", "--c-tri=abc"] {
        let o = bvhq(d.path(), &["metrics", "t.bvhq", c]);
        never_panics(&o, c);
        assert_eq!(o.status.code(), Some(2), "{c}: {}", stderr(&o));
    }
    let m = json(&ok(d.path(), &["metrics", "t.bvhq", "--json"]));
    assert_eq!(m["info"]["builder"], "sweep_sah");
    assert!(m["metrics"]["sah"].as_f64().unwrap() > 0.0);
    // doubling both costs doubles the SAH
    let m2 = json(&ok(d.path(), &["metrics", "t.bvhq", "--json", "--c-inn=2.4", "--c-tri=2"]));
    let (s1, s2) = (m["metrics"]["sah"].as_f64().unwrap(), m2["metrics"]["sah"].as_f64().unwrap());
    assert!((s2 - 2.0 * s1).abs() <= 1e-9 * s1, "SAH {s1} at default costs, {s2} at doubled costs");
    assert!(ok(d.path(), &["metrics", "t.bvhq"]).contains("SAH"));
}

#[test]
fn validate_names_the_broken_invariant_of_an_edited_tree() {
    let d = tmp();
    let path = built_tree(d.path(), "sweep_sah", "t.bvhq");
    let bytes = std::fs::read(&path).unwrap();
    let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let nodes_at = 16 + hlen;
    // the root (node 0) is inner: its left child is `a`
    let root = &bytes[nodes_at..nodes_at + 32];
    let b = u32::from_le_bytes(root[28..32].try_into().unwrap());
    assert_eq!(b & 0x8000_0000, 0, "root is a leaf; the scene is too small");
    let left = u32::from_le_bytes(root[24..28].try_into().unwrap()) as usize;
    let root_max_x = f32::from_le_bytes(root[12..16].try_into().unwrap());
    // move the left child's max x beyond the root's box
    let at = nodes_at + 32 * left + 12;
    let mut edited = bytes.clone();
    edited[at..at + 4].copy_from_slice(&(root_max_x + 10.0).to_le_bytes());
    // recompute the trailing checksum with the library's writer (no blake3 here). The header is
    // rewritten with only `scene_source` in `extra`, because a JSON round trip of the recorded
    // metrics need not give the same float digits; the node and reference bytes must match the
    // byte edit exactly.
    let (mut bvh, _) = bvhq_core::treefile::from_bytes(&bytes, "t.bvhq").unwrap();
    bvh.nodes[left].bounds.max.x = root_max_x + 10.0;
    let rewritten = bvhq_core::treefile::to_bytes(&bvh, serde_json::json!({ "scene_source": ZOO }));
    let body = |b: &[u8]| -> Vec<u8> {
        let hlen = u32::from_le_bytes(b[12..16].try_into().unwrap()) as usize;
        b[16 + hlen..b.len() - 16].to_vec()
    };
    assert!(body(&edited) == body(&rewritten), "byte edit does not match the documented node layout");
    let edited = rewritten;
    std::fs::write(d.path().join("edited.bvhq"), &edited).unwrap();

    let o = bvhq(d.path(), &["validate", "edited.bvhq"]);
    never_panics(&o, "validate edited tree");
    assert_eq!(o.status.code(), Some(2), "an edited tree is not bad input: {}{}", stdout(&o), stderr(&o));
    let e = stderr(&o);
    // the message names the file, the parent, the child and the invariant (containment)
    assert!(e.contains("edited.bvhq") && e.contains("node 0") && e.contains(&format!("child {left}")), "{e}");
    assert!(e.contains("inside") || e.contains("outside") || e.contains("contain"), "{e}");

    // the unedited bytes with a stale checksum are refused as corrupt
    let mut stale = bytes.clone();
    stale[at..at + 4].copy_from_slice(&(root_max_x + 10.0).to_le_bytes());
    std::fs::write(d.path().join("stale.bvhq"), &stale).unwrap();
    bad_input(d.path(), &["validate", "stale.bvhq"], &["stale.bvhq", "checksum", "byte"], &[]);
}

#[test]
fn corrupt_tree_files_are_bad_input_for_every_command() {
    let d = tmp();
    let path = built_tree(d.path(), "binned_sah", "t.bvhq");
    let bytes = std::fs::read(&path).unwrap();
    let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let mut bad_magic = bytes.clone();
    bad_magic[0] = b'X';
    let mut bad_version = bytes.clone();
    bad_version[8] = 9;
    let mut huge_hlen = bytes.clone();
    huge_hlen[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
    let mut flipped = bytes.clone();
    flipped[16 + hlen + 5] ^= 0x40;
    let cases: Vec<(&str, Vec<u8>)> = vec![
        ("empty.bvhq", Vec::new()),
        ("magic.bvhq", bad_magic),
        ("version.bvhq", bad_version),
        ("hlen.bvhq", huge_hlen),
        ("cut-header.bvhq", bytes[..16 + hlen / 2].to_vec()),
        ("cut-nodes.bvhq", bytes[..16 + hlen + 40].to_vec()),
        ("cut-check.bvhq", bytes[..bytes.len() - 3].to_vec()),
        ("flipped.bvhq", flipped),
        ("long.bvhq", [bytes.clone(), vec![0; 32]].concat()),
    ];
    for (name, b) in &cases {
        std::fs::write(d.path().join(name), b).unwrap();
        let needles: Vec<&str> = if b.is_empty() { vec![name] } else { vec![name, "byte"] };
        bad_input(d.path(), &["validate", name], &needles, &[]);
        bad_input(d.path(), &["metrics", name], &[name], &[]);
        bad_input(d.path(), &["export", name, "--json", "e.json"], &[name], &["e.json"]);
    }
    bad_input(d.path(), &["validate", "nosuch.bvhq"], &["nosuch.bvhq"], &[]);
    // a tree checked against another scene
    let e = bad_input(d.path(), &["validate", "t.bvhq", "--scene", "zoo:scanned:3000:1"], &["t.bvhq"], &[]);
    assert!(e.contains("hash"), "{e}");
    bad_input(
        d.path(),
        &["export", "t.bvhq", "--scene", "zoo:city:2000:1", "--json", "e.json"],
        &["t.bvhq"],
        &["e.json"],
    );
}

#[test]
fn export_writes_the_documented_json() {
    let d = tmp();
    for builder in ["sweep_sah", "sbvh"] {
        let tree = format!("{builder}.bvhq");
        built_tree(d.path(), builder, &tree);
        let out = format!("{builder}.json");
        ok(d.path(), &["export", &tree, "--json", &out]);
        let j = json(&std::fs::read_to_string(d.path().join(&out)).unwrap());
        assert_eq!(j["format"], "bvhq-tree-json");
        assert_eq!(j["version"], 1);
        assert_eq!(j["builder"], builder);
        assert!(j["params"].is_object());
        assert_eq!(j["root"], 0);
        assert_eq!(j["scene"]["hash"].as_str().unwrap(), scene_hash(d.path(), ZOO));
        let tris = j["scene"]["triangles"].as_u64().unwrap();
        let nodes = j["nodes"].as_array().unwrap();
        let refs = j["references"].as_array().unwrap();
        let metrics = json(&ok(d.path(), &["metrics", &tree, "--json"]))["metrics"].clone();
        assert_eq!(j["metrics"], metrics, "{builder}: export metrics differ from `bvhq metrics`");
        assert_eq!(j["metrics"]["stats"]["nodes"].as_u64(), Some(nodes.len() as u64));
        assert_eq!(j["metrics"]["stats"]["references"].as_u64(), Some(refs.len() as u64));
        // every node has bounds and exactly one of children / refs; every index is in range;
        // every reference is named by exactly one leaf; every node but the root has one parent
        let mut parents = vec![0u32; nodes.len()];
        let mut ref_use = vec![0u32; refs.len()];
        let bounds = |v: &serde_json::Value| -> [f64; 6] {
            let (a, b) = (v["min"].as_array().unwrap(), v["max"].as_array().unwrap());
            assert_eq!((a.len(), b.len()), (3, 3));
            let f = |x: &serde_json::Value| x.as_f64().unwrap();
            [f(&a[0]), f(&a[1]), f(&a[2]), f(&b[0]), f(&b[1]), f(&b[2])]
        };
        let inside =
            |inner: [f64; 6], outer: [f64; 6]| (0..3).all(|k| inner[k] >= outer[k] && inner[k + 3] <= outer[k + 3]);
        for (i, n) in nodes.iter().enumerate() {
            let nb = bounds(&n["bounds"]);
            match (n.get("children"), n.get("refs")) {
                (Some(c), None) => {
                    let c = c.as_array().unwrap();
                    assert_eq!(c.len(), 2, "node {i}");
                    for child in c {
                        let k = child.as_u64().unwrap() as usize;
                        assert!(k < nodes.len() && k != 0, "node {i}: child {k}");
                        parents[k] += 1;
                        assert!(inside(bounds(&nodes[k]["bounds"]), nb), "node {i}: child {k} outside");
                    }
                }
                (None, Some(r)) => {
                    for x in r.as_array().unwrap() {
                        let k = x.as_u64().unwrap() as usize;
                        assert!(k < refs.len(), "node {i}: ref {k}");
                        ref_use[k] += 1;
                        assert!(inside(bounds(&refs[k]), nb), "node {i}: reference {k} outside");
                    }
                }
                _ => panic!("node {i} must have exactly one of children and refs: {n}"),
            }
        }
        assert_eq!(parents[0], 0);
        assert!(parents[1..].iter().all(|&p| p == 1), "{builder}: a node without exactly one parent");
        assert!(ref_use.iter().all(|&u| u == 1), "{builder}: a reference not in exactly one leaf");
        let mut seen = vec![false; tris as usize];
        for r in refs {
            let t = r["tri"].as_u64().unwrap() as usize;
            assert!(t < seen.len());
            seen[t] = true;
        }
        assert!(seen.iter().all(|&s| s), "{builder}: a triangle without a reference");
    }
    // an unwritable --json target fails naming it
    let o = bvhq(d.path(), &["export", "sbvh.bvhq", "--json", "nodir/e.json"]);
    never_panics(&o, "export into a missing folder");
    assert!(!o.status.success() && stderr(&o).contains("nodir/e.json"), "{}", stderr(&o));
}

// ---------------------------------------------------------------------------------------------
// compare, bench

#[test]
fn compare_lists_every_builder_and_rejects_unknown_ones() {
    let d = tmp();
    let out = ok(d.path(), &["compare", ZOO]);
    for b in builder_names(d.path()) {
        assert!(out.lines().any(|l| l.split_whitespace().next() == Some(b.as_str())), "compare misses {b}:\n{out}");
    }
    let two = ok(d.path(), &["compare", ZOO, "--builders", "lbvh,sweep_sah"]);
    assert_eq!(two.lines().count(), 4, "{two}");
    bad_input(d.path(), &["compare", ZOO, "--builders", "lbvh,nosuch"], &["nosuch"], &[]);
    bad_input(d.path(), &["compare", ZOO, "--builders", ","], &["--builders"], &[]);
    bad_input(d.path(), &["compare", "zoo:nosuch:2000"], &["nosuch"], &[]);
}

#[test]
fn bench_runs_one_rep_and_rejects_bad_reps() {
    let d = tmp();
    let out = ok(d.path(), &["bench", ZOO, "--reps", "1", "--builders", "lbvh,binned_sah"]);
    assert!(out.contains("lbvh") && out.contains("binned_sah"), "{out}");
    for reps in ["0", "1001", "-1", "x"] {
        let o = bvhq(d.path(), &["bench", ZOO, &format!("--reps={reps}")]);
        never_panics(&o, reps);
        assert_eq!(o.status.code(), Some(2), "--reps {reps}: {}", stderr(&o));
    }
    bad_input(d.path(), &["bench", ZOO, "--reps", "1", "--builders", "nosuch"], &["nosuch"], &[]);
    bad_input(d.path(), &["bench", ZOO, "--reps", "1", "--builders", ","], &["--builders"], &[]);
    bad_input(d.path(), &["--threads", "0", "bench", ZOO, "--reps", "1"], &["threads"], &[]);
}

// ---------------------------------------------------------------------------------------------
// rays, trace, bench-trace (bad input only)

#[test]
fn rays_and_trace_reject_bad_input() {
    let d = tmp();
    ok(d.path(), &["rays", ZOO, "--kind", "primary", "--res", "16x12", "--out", "r.rays"]);
    built_tree(d.path(), "lbvh", "mine.bvhq");
    ok(d.path(), &["build", "zoo:scanned:3000:1", "--builder", "lbvh", "--out", "other.bvhq"]);
    let rays = std::fs::read(d.path().join("r.rays")).unwrap();
    std::fs::write(d.path().join("cut.rays"), &rays[..rays.len() / 2]).unwrap();
    std::fs::write(d.path().join("head.rays"), &rays[..20]).unwrap();
    std::fs::write(d.path().join("junk.rays"), b"not a ray file at all").unwrap();
    let trace = |tree: &str, rays: &str| {
        vec!["trace", tree, "--rays", rays, "--reps", "1", "--warmup", "0", "--kernel", "scalar", "--json", "t.json"]
            .into_iter()
            .map(String::from)
            .collect::<Vec<_>>()
    };
    let check = |args: Vec<String>, needles: &[&str]| {
        let refs: Vec<&str> = args.iter().map(|s| s.as_str()).collect();
        bad_input(d.path(), &refs, needles, &["t.json", "b.json"]);
    };
    check(trace("other.bvhq", "r.rays"), &["r.rays", "hash"]);
    for f in ["cut.rays", "head.rays", "junk.rays"] {
        check(trace("mine.bvhq", f), &[f]);
    }
    check(trace("mine.bvhq", "nosuch.rays"), &["nosuch.rays"]);
    let bench = |trees: &[&str], rays: &str| {
        let mut a: Vec<String> = vec!["bench-trace".into()];
        a.extend(trees.iter().map(|t| t.to_string()));
        a.extend(["--rays", rays, "--reps", "1", "--warmup", "0", "--json", "b.json"].map(String::from));
        a
    };
    check(bench(&["mine.bvhq", "other.bvhq"], "r.rays"), &["other.bvhq"]);
    check(bench(&["mine.bvhq"], "cut.rays"), &["cut.rays"]);
    check(bench(&["other.bvhq"], "r.rays"), &["r.rays"]);
    // absurd ray parameters write no ray file
    for extra in
        [["--res", "0x12"], ["--kind", "bogus"], ["--spp", "0"], ["--offset", "pullback:nan"], ["--ao-length", "-1"]]
    {
        let mut a = vec!["rays", ZOO, "--out", "bad.rays"];
        a.extend_from_slice(&extra);
        let o = bvhq(d.path(), &a);
        never_panics(&o, &a.join(" "));
        assert_eq!(o.status.code(), Some(2), "{}: {}", a.join(" "), stderr(&o));
        assert!(!d.path().join("bad.rays").exists());
    }
    // a scene file that is bad input for rays too
    std::fs::write(d.path().join("bad.obj"), b"v 0 0 0\nf 1 2 3\n").unwrap();
    bad_input(d.path(), &["rays", "bad.obj", "--out", "bad.rays"], &["bad.obj", "line 2"], &["bad.rays"]);
    // a sane run still works after all of that
    let o = bvhq(d.path(), &trace("mine.bvhq", "r.rays").iter().map(|s| s.as_str()).collect::<Vec<_>>());
    never_panics(&o, "trace");
    assert!(o.status.success(), "{}", stderr(&o));
}
