//! `--width` / `--wide-collapse` on `bvhq build`, `metrics`, `compare` and `--tree-width` on
//! `bvhq trace`, through the real binary: the wide tree's metrics and collapse record are
//! printed, the tree file stays binary (the same bytes whatever the width), and bad widths or
//! collapse names are exit 2 before any output is written.

use std::path::Path;
use std::process::{Command, Output};

const ZOO: &str = "zoo:scanned:2000:1";

fn bvhq(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bvhq")).args(args).current_dir(dir).output().expect("run bvhq")
}

fn ok(dir: &Path, args: &[&str]) -> String {
    let o = bvhq(dir, args);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "bvhq {} failed: {e}", args.join(" "));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn field(out: &str, label: &str) -> f64 {
    let line = out.lines().find(|l| l.starts_with(label)).unwrap_or_else(|| panic!("no '{label}' in {out}"));
    line[label.len()..].split_whitespace().next().unwrap().parse().unwrap()
}

#[test]
fn build_and_metrics_print_the_wide_tree_and_keep_the_file_binary() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let out2 = ok(p, &["build", ZOO, "--builder", "sweep_sah", "--out", "a.bvhq"]);
    assert!(!out2.contains("SAH_W"), "width 2 is the binary tree: {out2}");
    let out8 = ok(p, &["build", ZOO, "--builder", "sweep_sah", "--width", "8", "--out", "b.bvhq"]);
    assert!(out8.contains("8-wide, collapse {\"c_inn\":1.2,\"c_tri\":1.0,\"collapse\":\"dp\""), "{out8}");
    // the tree file holds the binary tree either way
    let line = |out: &str, start: &str| out.lines().find(|l| l.starts_with(start)).unwrap().to_string();
    let (ma, mb) = (ok(p, &["metrics", "a.bvhq"]), ok(p, &["metrics", "b.bvhq"]));
    assert_eq!(line(&ma, "nodes"), line(&mb, "nodes"));
    assert_eq!(line(&ma, "SAH "), line(&mb, "SAH "));
    assert!(!mb.contains("SAH_W"));

    let m = ok(p, &["metrics", "a.bvhq"]);
    let sah = field(&m, "SAH");
    let dp8 = field(&ok(p, &["metrics", "a.bvhq", "--width", "8"]), "SAH_W");
    let greedy8 = field(&ok(p, &["metrics", "a.bvhq", "--width", "8", "--wide-collapse", "greedy"]), "SAH_W");
    let dp4 = field(&ok(p, &["metrics", "a.bvhq", "--width", "4"]), "SAH_W");
    assert!(dp8 <= greedy8 && greedy8 < sah && dp8 < dp4 && dp4 < sah, "{dp8} {greedy8} {dp4} {sah}");

    let j: serde_json::Value = serde_json::from_str(&ok(p, &["metrics", "a.bvhq", "--width", "4", "--json"])).unwrap();
    assert_eq!(j["wide"]["stats"]["width"], 4);
    assert_eq!(j["wide"]["collapse"]["collapse"], "dp");
    assert_eq!(j["wide"]["collapse"]["max_leaf"], 3);
    assert!(j["wide"]["epo"].as_f64().unwrap() > 0.0);

    // the DP's leaf limit and node cost are parameters, recorded with the wide tree
    let j: serde_json::Value = serde_json::from_str(&ok(
        p,
        &["metrics", "a.bvhq", "--width", "8", "--wide-max-leaf", "16", "--wide-c-inn", "8", "--json"],
    ))
    .unwrap();
    assert_eq!(j["wide"]["collapse"]["max_leaf"], 16);
    assert_eq!(j["wide"]["collapse"]["c_inn"], 8.0);
    let dp8_big = j["wide"]["sah"].as_f64().unwrap_or_else(|| panic!("no wide SAH in {j}"));
    let dp8_big_default_costs = field(&ok(p, &["metrics", "a.bvhq", "--width", "8", "--wide-max-leaf", "16"]), "SAH_W");
    assert!(
        dp8_big_default_costs <= dp8,
        "a larger leaf limit cannot raise the optimum: {dp8_big_default_costs} {dp8}"
    );
    assert!(dp8_big > 0.0);

    let c = ok(p, &["compare", ZOO, "--builders", "lbvh,sweep_sah", "--width", "4", "--wide-collapse", "greedy"]);
    assert!(c.contains("SAH_W") && c.contains("4-wide, greedy collapse"), "{c}");
}

#[test]
fn trace_times_the_wide_kernel_on_the_collapsed_tree() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    ok(p, &["build", ZOO, "--builder", "sweep_sah", "--out", "t.bvhq"]);
    ok(p, &["rays", ZOO, "--kind", "primary", "--res", "16x12", "--spp", "1", "--out", "r.rays"]);
    let args = ["trace", "t.bvhq", "--rays", "r.rays", "--kernel", "scalar", "--tree-width", "8", "--json", "t.json"];
    let out = ok(p, &[&args[..], &["--reps", "2", "--warmup", "0"]].concat());
    assert!(out.contains("8-wide dp collapse"), "{out}");
    assert!(out.contains("0 rays differ from the binary tree"), "{out}");
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(p.join("t.json")).unwrap()).unwrap();
    assert_eq!(j["wide"]["width"], 8);
    assert!(j["timings"].as_array().unwrap().iter().any(|t| t["kernel"].as_str().unwrap().starts_with("wide8_")));
}

#[test]
fn bad_widths_and_collapses_are_exit_2_without_output() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    for (flag, value, needle) in [
        ("--width", "3", "must be 2, 4 or 8"),
        ("--width", "16", "must be 2, 4 or 8"),
        ("--wide-collapse", "fast", "'dp' or 'greedy'"),
        ("--wide-max-leaf", "0", "max_leaf"),
        ("--wide-c-inn", "0", "c_inn"),
    ] {
        let o = bvhq(p, &["build", ZOO, "--builder", "lbvh", flag, value, "--out", "x.bvhq"]);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{flag} {value}: {e}");
        assert!(e.contains(&format!("{flag} {value}")) && e.contains(needle), "{e}");
        assert!(!p.join("x.bvhq").exists());
    }
}
