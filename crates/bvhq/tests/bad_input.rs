//! Hostile input to the `bvhq` binary: crafted tree files (cycles, shared nodes, bad triangle
//! ids, with a correct checksum), outputs that name an input, symbolic links and special files
//! as outputs, outputs that cannot be written, trees used from another folder, and ray
//! generation that would produce unusable files. Every case must end with exit 2 and a message
//! naming the file (and the place), within a time limit, without changing any input.

use bvhq_core::{treefile, Bvh, Node};
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

const ZOO: &str = "zoo:scanned:2000:1";

/// Runs bvhq in `dir`; kills it and fails after `limit` (a runaway walk must not hang the tests).
fn bvhq_limited(dir: &Path, args: &[&str], limit: Duration) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_bvhq"))
        .args(args)
        .current_dir(dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run bvhq");
    // read both pipes while waiting, so that a large output cannot block the child
    let drain = |mut r: Box<dyn std::io::Read + Send>| {
        std::thread::spawn(move || {
            let mut v = Vec::new();
            r.read_to_end(&mut v).ok();
            v
        })
    };
    let out = drain(Box::new(child.stdout.take().expect("stdout")));
    let err = drain(Box::new(child.stderr.take().expect("stderr")));
    let t0 = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().expect("wait") {
            break status;
        }
        if t0.elapsed() > limit {
            child.kill().ok();
            child.wait().ok();
            let e = err.join().unwrap_or_default();
            panic!("bvhq {} ran past {limit:?}; stderr: {}", args.join(" "), String::from_utf8_lossy(&e));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    Output { status, stdout: out.join().expect("stdout reader"), stderr: err.join().expect("stderr reader") }
}

fn bvhq(dir: &Path, args: &[&str]) -> Output {
    bvhq_limited(dir, args, Duration::from_secs(120))
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn ok(dir: &Path, args: &[&str]) -> String {
    let o = bvhq(dir, args);
    assert!(o.status.success(), "bvhq {} failed: {}", args.join(" "), stderr(&o));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Exit 2, no panic, stderr names every needle; returns stderr.
fn bad(dir: &Path, args: &[&str], needles: &[&str]) -> String {
    let o = bvhq(dir, args);
    let e = stderr(&o);
    let what = format!("bvhq {}", args.join(" "));
    assert!(!e.contains("panicked"), "{what}: panicked: {e}");
    assert_eq!(o.status.code(), Some(2), "{what}: expected exit 2, stderr: {e}");
    for n in needles {
        assert!(e.contains(n), "{what}: stderr does not name '{n}': {e}");
    }
    e
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

/// A tree built by `bvhq build`, read back with its header's extra JSON.
fn built(dir: &Path, name: &str) -> (Bvh, serde_json::Value) {
    ok(dir, &["build", ZOO, "--builder", "binned_sah", "--out", name]);
    treefile::read(&dir.join(name)).expect("a built tree reads back")
}

/// Writes `bvh` as a tree file with a correct checksum (so that readers reach the structure).
fn write_crafted(dir: &Path, name: &str, bvh: &Bvh, extra: &serde_json::Value) {
    std::fs::write(dir.join(name), treefile::to_bytes(bvh, extra.clone())).unwrap();
}

#[test]
fn crafted_tree_files_are_refused_by_every_command_naming_the_node() {
    let d = tmp();
    let (good, extra) = built(d.path(), "t.bvhq");
    ok(d.path(), &["rays", ZOO, "--kind", "primary", "--res", "8x6", "--out", "r.rays"]);
    let [l, _] = good.nodes[0].children().expect("the root is inner");
    let inner = (1..good.nodes.len()).find(|&i| !good.nodes[i].is_leaf()).expect("an inner node below the root");
    let mut self_loop = good.clone();
    let [_, r] = self_loop.nodes[inner].children().unwrap();
    self_loop.nodes[inner] = Node::inner(self_loop.nodes[inner].bounds, inner as u32, r);
    let mut dag = good.clone();
    dag.nodes[0] = Node::inner(dag.nodes[0].bounds, l, l);
    let mut bad_tri = good.clone();
    bad_tri.refs[3].tri = 1_000_000;
    let mut counted = good.clone();
    counted.info.scene_triangles += 1;
    let cases: Vec<(&str, &Bvh, String)> = vec![
        ("loop.bvhq", &self_loop, format!("node {inner}")),
        ("dag.bvhq", &dag, format!("node {l}")),
        ("tri.bvhq", &bad_tri, "reference 3".to_string()),
        ("count.bvhq", &counted, "triangles".to_string()),
    ];
    for (name, bvh, place) in &cases {
        write_crafted(d.path(), name, bvh, &extra);
        for args in [
            vec!["metrics", name],
            vec!["validate", name],
            vec!["export", name, "--json", "e.json"],
            vec!["trace", name, "--rays", "r.rays", "--reps", "1", "--warmup", "0", "--kernel", "scalar"],
            vec!["bench-trace", "t.bvhq", name, "--rays", "r.rays", "--reps", "1", "--warmup", "0"],
        ] {
            bad(d.path(), &args, &[name, place]);
        }
        assert!(!d.path().join("e.json").exists());
    }
}

#[test]
fn validate_exits_2_for_an_invalid_tree() {
    let d = tmp();
    let (mut bvh, extra) = built(d.path(), "t.bvhq");
    // a child box outside its parent: structurally fine, invalid against the scene
    let [l, _] = bvh.nodes[0].children().unwrap();
    bvh.nodes[l as usize].bounds.max.x = bvh.nodes[0].bounds.max.x + 10.0;
    write_crafted(d.path(), "e.bvhq", &bvh, &extra);
    bad(d.path(), &["validate", "e.bvhq"], &["e.bvhq", "node 0", "inside"]);
    bad(d.path(), &["metrics", "e.bvhq"], &["e.bvhq", "node 0"]);
}

#[test]
fn outputs_that_name_an_input_are_refused_and_the_input_is_kept() {
    let d = tmp();
    let p = d.path();
    ok(p, &["scenes", "gen", "scanned", "--budget", "2000", "--out", "in.ply"]);
    ok(p, &["build", "in.ply", "--builder", "lbvh", "--out", "t.bvhq"]);
    ok(p, &["rays", "in.ply", "--kind", "primary", "--res", "8x6", "--out", "r.rays"]);
    #[cfg(unix)]
    std::os::unix::fs::symlink("in.ply", p.join("link.ply")).unwrap();
    let names = ["in.ply", "in.views.json", "t.bvhq", "r.rays"];
    let before: Vec<Vec<u8>> = names.iter().map(|n| std::fs::read(p.join(n)).unwrap()).collect();
    let trace = ["trace", "t.bvhq", "--rays", "r.rays", "--reps", "1", "--warmup", "0", "--kernel", "scalar"];
    let with =
        |extra: &[&'static str]| -> Vec<&'static str> { trace.iter().copied().chain(extra.iter().copied()).collect() };
    let mut cases: Vec<(Vec<&str>, &str, &str)> = vec![
        (vec!["rays", "in.ply", "--out", "in.ply"], "in.ply", "in.ply"),
        (vec!["rays", "in.ply", "--out", "in.views.json"], "in.views.json", "in.views.json"),
        (vec!["build", "in.ply", "--builder", "lbvh", "--out", "in.ply"], "in.ply", "in.ply"),
        (vec!["build", "in.ply", "--builder", "lbvh", "--out", "./in.ply"], "./in.ply", "in.ply"),
        (vec!["export", "t.bvhq", "--json", "t.bvhq"], "t.bvhq", "t.bvhq"),
        (vec!["export", "t.bvhq", "--json", "in.ply"], "in.ply", "in.ply"),
        (with(&["--hits", "t.bvhq"]), "t.bvhq", "t.bvhq"),
        (with(&["--hits", "r.rays"]), "r.rays", "r.rays"),
        (with(&["--json", "t.bvhq"]), "t.bvhq", "t.bvhq"),
        (with(&["--json", "in.ply"]), "in.ply", "in.ply"),
        (with(&["--hits", "h.out", "--json", "h.out"]), "h.out", "h.out"),
        (
            vec!["bench-trace", "t.bvhq", "--rays", "r.rays", "--reps", "1", "--warmup", "0", "--json", "r.rays"],
            "r.rays",
            "r.rays",
        ),
    ];
    #[cfg(unix)]
    cases.push((vec!["build", "in.ply", "--builder", "lbvh", "--out", "link.ply"], "link.ply", "in.ply"));
    for (args, out, input) in &cases {
        bad(p, args, &[out, input]);
        let after: Vec<Vec<u8>> = names.iter().map(|n| std::fs::read(p.join(n)).unwrap()).collect();
        assert!(before == after, "bvhq {} changed an input", args.join(" "));
    }
    assert!(!p.join("h.out").exists());
    #[cfg(unix)]
    assert!(std::fs::symlink_metadata(p.join("link.ply")).unwrap().file_type().is_symlink());
}

#[cfg(unix)]
#[test]
fn outputs_go_through_symlinks_and_into_special_files() {
    use std::os::unix::fs::FileTypeExt;
    let d = tmp();
    let p = d.path();
    std::fs::create_dir(p.join("store")).unwrap();
    std::fs::write(p.join("store/real.bvhq"), b"old").unwrap();
    std::os::unix::fs::symlink("store/real.bvhq", p.join("t.bvhq")).unwrap();
    ok(p, &["build", ZOO, "--builder", "lbvh", "--out", "t.bvhq"]);
    assert!(std::fs::symlink_metadata(p.join("t.bvhq")).unwrap().file_type().is_symlink(), "the link was replaced");
    treefile::read(&p.join("store/real.bvhq")).expect("the tree went to the link's target");
    // a JSON report to the standard output (a pipe here) goes there, and the device stays
    let out = ok(p, &["export", "t.bvhq", "--json", "/dev/stdout"]);
    assert!(out.contains("\"bvhq-tree-json\""), "{out}");
    assert!(std::fs::symlink_metadata("/dev/null").unwrap().file_type().is_char_device());
    ok(p, &["export", "t.bvhq", "--json", "/dev/null"]);
    assert!(std::fs::symlink_metadata("/dev/null").unwrap().file_type().is_char_device());
    // a FIFO is written into, not replaced
    let fifo = p.join("pipe");
    assert!(Command::new("mkfifo").arg(&fifo).status().expect("mkfifo").success());
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::read(fifo).unwrap())
    };
    ok(p, &["export", "t.bvhq", "--json", "pipe"]);
    let got = reader.join().unwrap();
    assert!(String::from_utf8_lossy(&got).contains("bvhq-tree-json"));
    assert!(std::fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo(), "the FIFO was replaced");
}

#[test]
fn unwritable_outputs_exit_2_naming_the_path() {
    let d = tmp();
    let p = d.path();
    ok(p, &["build", ZOO, "--builder", "lbvh", "--out", "t.bvhq"]);
    ok(p, &["rays", ZOO, "--kind", "primary", "--res", "8x6", "--out", "r.rays"]);
    std::fs::create_dir(p.join("adir")).unwrap();
    let mut targets = vec!["nodir/x.out".to_string(), "adir".to_string()];
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::create_dir(p.join("ro")).unwrap();
        std::fs::set_permissions(p.join("ro"), std::fs::Permissions::from_mode(0o555)).unwrap();
        if std::fs::write(p.join("ro/probe"), b"x").is_ok() {
            println!("skipping the read-only folder case: this user can write into read-only folders");
        } else {
            targets.push("ro/x.out".to_string());
        }
    }
    let trace = ["trace", "t.bvhq", "--rays", "r.rays", "--reps", "1", "--warmup", "0", "--kernel", "scalar"];
    for t in &targets {
        let t = t.as_str();
        for args in [
            vec!["build", ZOO, "--builder", "lbvh", "--out", t],
            vec!["export", "t.bvhq", "--json", t],
            vec!["rays", ZOO, "--kind", "primary", "--res", "8x6", "--out", t],
            trace.iter().copied().chain(["--hits", t]).collect(),
            trace.iter().copied().chain(["--json", t]).collect(),
            vec!["bench-trace", "t.bvhq", "--rays", "r.rays", "--reps", "1", "--warmup", "0", "--json", t],
        ] {
            bad(p, &args, &[t]);
        }
    }
    assert!(p.join("adir").is_dir());
    assert_eq!(std::fs::read_dir(p.join("adir")).unwrap().count(), 0, "a temporary file was left behind");
}

#[test]
fn trees_work_from_another_folder_and_name_a_missing_scene() {
    let d = tmp();
    let p = d.path();
    std::fs::create_dir_all(p.join("a/scenes")).unwrap();
    std::fs::create_dir_all(p.join("b")).unwrap();
    let a = p.join("a");
    ok(&a, &["scenes", "gen", "scanned", "--budget", "2000", "--out", "scenes/m.ply"]);
    ok(&a, &["build", "scenes/m.ply", "--builder", "lbvh", "--out", "t.bvhq"]);
    // from another folder, by a path relative to it
    ok(&p.join("b"), &["metrics", "../a/t.bvhq"]);
    ok(p, &["validate", "a/t.bvhq"]);
    // the scene moved away: the error names the scene file and the tree
    std::fs::rename(p.join("a/scenes/m.ply"), p.join("a/scenes/moved.ply")).unwrap();
    bad(&p.join("b"), &["metrics", "../a/t.bvhq"], &["m.ply", "../a/t.bvhq", "does not exist"]);
    // --scene still works
    ok(&p.join("b"), &["metrics", "../a/t.bvhq", "--scene", "../a/scenes/moved.ply"]);
}

#[test]
fn rays_refuses_unknown_builders_and_unusable_cameras() {
    let d = tmp();
    let p = d.path();
    bad(p, &["rays", ZOO, "--builder", "nosuch", "--out", "x.rays"], &["nosuch"]);
    assert!(!p.join("x.rays").exists());
    ok(p, &["scenes", "gen", "scanned", "--budget", "2000", "--out", "v.ply"]);
    let info: serde_json::Value =
        serde_json::from_str(&ok(p, &["scenes", "info", "v.ply", "--json"])).expect("scene info JSON");
    let b = &info["bounds"];
    let c: Vec<f64> = (0..3).map(|k| 0.5 * (b["min"][k].as_f64().unwrap() + b["max"][k].as_f64().unwrap())).collect();
    let views = |eye: [f64; 3], target: [f64; 3], up: [f64; 3]| {
        serde_json::json!({"scene": "v", "up": [0.0, 1.0, 0.0], "views": [
            {"name": "cam", "eye": eye, "target": target, "up": up, "fov_y_deg": 45.0}]})
        .to_string()
    };
    // `up` parallel to the view direction (refused when the views are read or by the ray
    // generator), and a camera looking away from the scene (no primary hit: no diffuse rays)
    let parallel = views([c[0], c[1] + 10.0, c[2]], [c[0], c[1], c[2]], [0.0, 1.0, 0.0]);
    let away = views([c[0], c[1], c[2] + 50.0], [c[0], c[1], c[2] + 100.0], [0.0, 1.0, 0.0]);
    for (case, text) in [("parallel", parallel), ("away", away)] {
        std::fs::write(p.join("v.views.json"), text).unwrap();
        let e = bad(p, &["rays", "v.ply", "--kind", "diffuse", "--res", "8x6", "--out", "x.rays"], &[]);
        assert!(e.contains("v.ply") || e.contains("v.views.json"), "{case}: {e}");
        assert!(!p.join("x.rays").exists(), "{case}: a ray file was written");
    }
}
