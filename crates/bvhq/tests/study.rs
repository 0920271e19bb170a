//! End-to-end tests of `bvhq study` and `bvhq report` through the real binary: a tiny study
//! writes every report section with numbers equal to the CSV; an interrupted study resumes to
//! the same cells, trees and rays and re-measures only what was missing; a re-run after a
//! change of code (build identity) measures everything again; `report` never drops unreadable
//! cells or mixes builds silently; bad input exits 2 before anything is written; report.html
//! loads in a real headless browser without console errors.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bvhq() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bvhq"))
}

/// `bvhq study OPTIONS --out OUT`.
fn study_args(options: &[&str], out: &Path) -> Vec<String> {
    std::iter::once("study")
        .chain(options.iter().copied())
        .map(String::from)
        .chain(["--out".to_string(), out.display().to_string()])
        .collect()
}

/// A tiny study: two small zoo scenes, three builders, both kernels, 1 repetition.
fn tiny_args(out: &Path) -> Vec<String> {
    let options = [
        "--scenes",
        "zoo:scanned:1500:3,zoo:conference:2000:3",
        "--builders",
        "lbvh,sweep_sah,binned_sah",
        "--res",
        "24x16",
        "--rays-per-pixel",
        "2",
        "--reps",
        "1",
    ];
    study_args(&options, out)
}

fn files_in(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.is_file())
        .map(|p| (p.file_name().unwrap().to_string_lossy().into_owned(), std::fs::read(&p).unwrap()))
        .collect();
    v.sort();
    v
}

#[test]
fn tiny_study_writes_every_section_and_csv_matches() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s");
    let st = bvhq().args(tiny_args(&out)).output().unwrap();
    assert!(st.status.success(), "study failed: {}", String::from_utf8_lossy(&st.stderr));
    for f in ["report.md", "report.html", "results.csv", "results.json", "config.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for section in ["Table 2", "Fixed weights", "Table 1", "Rotated scenes", "Top-down", "Node layout", "Machine"] {
        assert!(md.contains(section), "report.md lacks {section}");
    }
    // One row per (scene, builder, rotation, layout, kernel): 2 scenes × 3 builders × (2 kernels
    // × (original + permuted layout) + the rotated scene, measured with the SIMD kernel only as
    // in the paper's §4.4).
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len() - 1, 2 * 3 * (2 * 2 + 1), "{csv}");
    // Every ns/ray of the scalar, unrotated, depth-first rows appears in report.md as printed.
    let header: Vec<&str> = lines[0].split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), lines.len() - 1);
    for r in rows {
        if r["rotation_deg"] != 0.0 {
            assert_eq!(r["kernel"], "simd", "rotated rows are SIMD only by default");
        }
        if r["rotation_deg"] == 0.0 && r["layout"] == "depth_first" {
            let ns = format!("{:.1}", r["ns_per_ray"].as_f64().unwrap());
            assert!(md.contains(&ns), "ns/ray {ns} of {} not in report.md", r["builder"]);
            let sah = format!("{:.2}", r["sah"].as_f64().unwrap());
            assert!(md.contains(&sah), "SAH {sah} not in report.md");
        }
    }
    let _ = col("ns_per_ray");
    // `bvhq report` re-renders the same tables from the stored cells alone.
    let again = dir.path().join("r");
    let st = bvhq().args(["report", out.to_str().unwrap(), "--out", again.to_str().unwrap()]).output().unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let csv2 = std::fs::read_to_string(again.join("results.csv")).unwrap();
    assert_eq!(csv, csv2);
    browser_check(&out.join("report.html"));
}

#[test]
fn interrupted_study_resumes_to_the_same_cells() {
    let dir = tempfile::tempdir().unwrap();
    let full = dir.path().join("full");
    let st = bvhq().args(tiny_args(&full)).output().unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));

    let cut = dir.path().join("cut");
    // The test hook aborts the process (no clean-up, like a kill) after 5 result cells.
    let st = bvhq().args(tiny_args(&cut)).env("BVHQ_STUDY_ABORT_AFTER_CELLS", "5").output().unwrap();
    assert!(!st.status.success(), "the abort hook must end the process abnormally");
    let rows_after_cut = std::fs::read_dir(cut.join("cells"))
        .unwrap()
        .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().starts_with("row-"));
    assert_eq!(rows_after_cut.count(), 5);
    let before: Vec<(String, Vec<u8>)> = files_in(&cut.join("cells"));
    let st = bvhq().args(tiny_args(&cut)).output().unwrap();
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    // Same set of cells as the uninterrupted run; trees and rays byte-identical.
    let names = |d: &Path| files_in(d).into_iter().map(|(n, _)| n).collect::<Vec<_>>();
    assert_eq!(names(&full.join("cells")), names(&cut.join("cells")));
    assert_eq!(files_in(&full.join("trees")), files_in(&cut.join("trees")));
    assert_eq!(files_in(&full.join("rays")), files_in(&cut.join("rays")));
    // Finished cells were not re-measured: their bytes are unchanged.
    let after: std::collections::BTreeMap<String, Vec<u8>> = files_in(&cut.join("cells")).into_iter().collect();
    for (name, bytes) in before.iter().filter(|(n, _)| n.starts_with("row-")) {
        assert_eq!(after.get(name), Some(bytes), "{name} was re-measured");
    }
    // Tree cells (metrics) equal the uninterrupted run's.
    let full_cells: std::collections::BTreeMap<String, Vec<u8>> = files_in(&full.join("cells")).into_iter().collect();
    for (name, bytes) in &after {
        if name.starts_with("tree-") {
            let a: serde_json::Value = serde_json::from_slice(bytes).unwrap();
            let b: serde_json::Value = serde_json::from_slice(&full_cells[name]).unwrap();
            assert_eq!(a["metrics"], b["metrics"], "{name}");
        }
    }
}

#[test]
fn bad_study_arguments_exit_2() {
    for args in [
        vec!["study", "--scenes", "zoo:nosuchkind"],
        vec!["study", "--scenes", "/no/such/file.ply"],
        vec!["study", "--builders", "nosuch"],
        vec!["study", "--res", "0x5"],
        vec!["study", "--kernels", "gpu"],
        vec!["study", "--shard", "3/2"],
        vec!["report", "/no/such/folder"],
    ] {
        let st = bvhq().args(&args).output().unwrap();
        assert_eq!(st.status.code(), Some(2), "{args:?}: {}", String::from_utf8_lossy(&st.stderr));
        assert!(!String::from_utf8_lossy(&st.stderr).contains("panicked"), "{args:?}");
    }
}

/// A very small study: one scene, two builders, the scalar kernel, no rotated scene and no
/// layout test.
fn small_args(out: &Path) -> Vec<String> {
    let options = [
        "--scenes",
        "zoo:scanned:1000:2",
        "--builders",
        "lbvh,binned_sah",
        "--kernels",
        "scalar",
        "--no-rotated",
        "--no-layout-test",
        "--res",
        "16x12",
        "--rays-per-pixel",
        "1",
        "--reps",
        "1",
    ];
    study_args(&options, out)
}

fn run_ok(cmd: &mut Command) -> std::process::Output {
    let out = cmd.output().unwrap();
    assert!(out.status.success(), "failed: {}", String::from_utf8_lossy(&out.stderr));
    out
}

fn names_starting(dir: &Path, prefix: &str) -> Vec<String> {
    files_in(dir).into_iter().map(|(n, _)| n).filter(|n| n.starts_with(prefix)).collect()
}

#[test]
fn rerun_after_a_change_of_code_measures_every_cell_again() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s");
    let study = |id: &str| {
        let mut c = bvhq();
        c.args(small_args(&out)).env("BVHQ_STUDY_BUILD_ID", id);
        c
    };
    run_ok(&mut study("code-a"));
    let cells_a = files_in(&out.join("cells"));
    let trees_a = files_in(&out.join("trees"));
    let rays_a = files_in(&out.join("rays"));
    assert_eq!(cells_a.iter().filter(|(n, _)| n.starts_with("row-")).count(), 2);
    let config: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("config.json")).unwrap()).unwrap();
    assert!(config["build"]["id"].as_str().unwrap().starts_with("code-a isa:"), "{}", config["build"]);

    // The same build: nothing is measured, built or generated again.
    let again = run_ok(&mut study("code-a"));
    assert!(String::from_utf8_lossy(&again.stderr).contains("rot 0: 0 cells measured"));
    assert_eq!(files_in(&out.join("cells")), cells_a);
    assert_eq!(files_in(&out.join("trees")), trees_a);
    assert_eq!(files_in(&out.join("rays")), rays_a);

    // Another build: every row, tree and ray set is made again, under new keys.
    let other = run_ok(&mut study("code-b"));
    assert!(String::from_utf8_lossy(&other.stderr).contains("rot 0: 2 cells measured"));
    let rows_b: Vec<String> = names_starting(&out.join("cells"), "row-");
    assert_eq!(rows_b.len(), 4, "{rows_b:?}");
    assert_eq!(names_starting(&out.join("cells"), "tree-").len(), 4);
    assert_eq!(files_in(&out.join("trees")).len(), 2 * trees_a.len());
    assert_eq!(files_in(&out.join("rays")).len(), 2 * rays_a.len());
    // The study's own report holds the rows of its build only, and says the others exist.
    let csv = std::fs::read_to_string(out.join("results.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2, "{csv}");
    assert!(csv.lines().skip(1).all(|l| l.contains("\"code-b isa:")), "{csv}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("2 rows in") && md.contains("other builds"), "{md}");

    // `bvhq report` over the folder merges both builds, and says so first.
    let rep = run_ok(bvhq().args(["report", out.to_str().unwrap()]));
    let err = String::from_utf8_lossy(&rep.stderr);
    assert!(err.contains("2 different builds"), "{err}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let warn = md.find("**Warning:** The rows come from 2 different builds").expect("mixed builds warning");
    assert!(warn < md.find("## Table 2").unwrap(), "the warning comes before the tables");
    assert!(md.contains("code-a isa:") && md.contains("code-b isa:"));
    assert_eq!(std::fs::read_to_string(out.join("results.csv")).unwrap().lines().count(), 1 + 4);
}

#[test]
fn report_over_mixed_cpus_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s");
    run_ok(bvhq().args(small_args(&out)));
    // Pretend one row was measured on another machine.
    let row = dir.path().join("s/cells").join(&names_starting(&out.join("cells"), "row-")[0]);
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&row).unwrap()).unwrap();
    v["machine"] = serde_json::Value::String(r#"{"cpu":"Other CPU 9000"}"#.into());
    std::fs::write(&row, serde_json::to_vec(&v).unwrap()).unwrap();
    let rep = run_ok(bvhq().args(["report", out.to_str().unwrap()]));
    assert!(String::from_utf8_lossy(&rep.stderr).contains("2 different CPUs"));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("**Warning:** The rows were measured on 2 different CPUs") && md.contains("Other CPU 9000"));
}

#[test]
fn report_never_drops_unreadable_cells_silently() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s");
    run_ok(bvhq().args(small_args(&out)));
    let cells = out.join("cells");
    let rows = names_starting(&cells, "row-");
    assert_eq!(rows.len(), 2);
    let before = files_in(&out);
    // One truncated row file: refused, nothing rewritten, the file named.
    let first = std::fs::read(cells.join(&rows[0])).unwrap();
    std::fs::write(cells.join(&rows[0]), &first[..first.len() / 3]).unwrap();
    let st = bvhq().args(["report", out.to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&st.stderr);
    assert_eq!(st.status.code(), Some(2), "{err}");
    assert!(err.contains(&rows[0]) && err.contains("--allow-fewer-rows"), "{err}");
    assert_eq!(files_in(&out), before, "a refused report must leave the old one in place");
    // Every row file corrupt (`{}` and empty): still refused, results.csv keeps its 2 rows.
    std::fs::write(cells.join(&rows[1]), b"{}").unwrap();
    std::fs::write(cells.join("row-empty.json"), b"").unwrap();
    let st = bvhq().args(["report", out.to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&st.stderr);
    assert_eq!(st.status.code(), Some(2), "{err}");
    for name in [rows[0].as_str(), rows[1].as_str(), "row-empty.json"] {
        assert!(err.contains(name), "{name} not named: {err}");
    }
    assert!(err.contains("0 rows readable, 2 in the existing results.csv"), "{err}");
    assert_eq!(files_in(&out), before);
    // With --allow-fewer-rows the report is written and lists every unreadable cell.
    let st = run_ok(bvhq().args(["report", out.to_str().unwrap(), "--allow-fewer-rows"]));
    assert!(String::from_utf8_lossy(&st.stderr).contains("row-empty.json"));
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for name in [rows[0].as_str(), rows[1].as_str(), "row-empty.json"] {
        assert!(md.contains(name), "{name} not in report.md");
    }
    assert!(md.contains("had 2 rows; this one has 0"), "{md}");
    assert_eq!(std::fs::read_to_string(out.join("results.csv")).unwrap().lines().count(), 1);
    // A study run into the folder measures the unreadable cells again.
    let st = run_ok(bvhq().args(small_args(&out)));
    assert!(String::from_utf8_lossy(&st.stderr).contains("unreadable"), "{}", String::from_utf8_lossy(&st.stderr));
    assert_eq!(std::fs::read_to_string(out.join("results.csv")).unwrap().lines().count(), 1 + 2);
}

#[test]
fn bad_study_input_exits_2_before_writing_anything() {
    let dir = tempfile::tempdir().unwrap();
    let bad_ply = dir.path().join("broken.ply");
    std::fs::write(&bad_ply, b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n").unwrap();
    let out = dir.path().join("never");
    let out_s = out.display().to_string();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["--scenes".into(), bad_ply.display().to_string()], "broken.ply"),
        (vec!["--scenes".into(), format!("zoo:scanned:1000:2,{}", bad_ply.display())], "broken.ply"),
        (
            vec!["--scenes".into(), "zoo:scanned:1000:2".into(), "--viewpoints".into(), "nosuchview".into()],
            "nosuchview",
        ),
        (vec!["--scenes".into(), "".into()], "--scenes"),
        (vec!["--scenes".into(), " , ".into()], "--scenes"),
        (vec!["--scenes".into(), "zoo:scanned:1000:2".into(), "--builders".into(), "".into()], "--builders"),
        (vec!["--scenes".into(), "zoo:scanned:1000:2".into(), "--shard".into(), "2/2".into()], "shard"),
    ];
    for (args, names) in cases {
        let st = bvhq().arg("study").args(&args).args(["--out", &out_s]).output().unwrap();
        let err = String::from_utf8_lossy(&st.stderr);
        assert_eq!(st.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(names), "{args:?}: the error should name {names}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?}: the output folder was made");
    }
    // `report`: a missing folder, an output folder that cannot be made.
    let st = bvhq().args(["report", &dir.path().join("nope").display().to_string()]).output().unwrap();
    assert_eq!(st.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&st.stderr).contains("nope"));
    let study = dir.path().join("s");
    run_ok(bvhq().args(small_args(&study)));
    let blocked = bad_ply.join("sub");
    let st = bvhq().args(["report", study.to_str().unwrap(), "--out", blocked.to_str().unwrap()]).output().unwrap();
    let err = String::from_utf8_lossy(&st.stderr);
    assert_eq!(st.status.code(), Some(2), "{err}");
    assert!(err.contains(&blocked.display().to_string()), "{err}");
}

fn chromium() -> Option<PathBuf> {
    ["chromium", "chromium-browser", "google-chrome"].iter().find_map(|c| {
        let out = Command::new("which").arg(c).output().ok()?;
        out.status.success().then(|| PathBuf::from(String::from_utf8_lossy(&out.stdout).trim()))
    })
}

/// Loads report.html in headless Chromium: it must load, its self-check script must find
/// every table and figure, and the console must show no error.
fn browser_check(html: &Path) {
    let Some(chrome) = chromium() else {
        if std::env::var("CI").is_ok() {
            panic!("CI: chromium is required for the report browser test (.ci/run installs it)");
        }
        eprintln!("skipping the headless-browser check: no chromium on this machine");
        return;
    };
    let out = Command::new(chrome)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--enable-logging=stderr",
            "--v=0",
            "--virtual-time-budget=3000",
            "--dump-dom",
        ])
        .arg(format!("file://{}", html.display()))
        .output()
        .expect("run chromium");
    let dom = String::from_utf8_lossy(&out.stdout);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "chromium failed ({}): {}", out.status, &log[..log.len().min(2000)]);
    assert!(
        dom.contains("data-selfcheck=\"ok\""),
        "report self-check failed; DOM head: {}",
        &dom[..dom.len().min(600)]
    );
    for line in log.lines() {
        let l = line.to_lowercase();
        assert!(!(l.contains("console") && (l.contains("error") || l.contains("uncaught"))), "console error: {line}");
    }
}

/// The throughput kernel and adaptive repetitions: rows say how many rays were in flight and
/// carry the median's interval; config.json records the requested width; the out-of-sample and
/// work sections and validation.csv cover every measured kernel; `report --compare` of a
/// folder with itself prints zero differences.
#[test]
fn throughput_kernel_adaptive_timing_validation_and_compare() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s");
    let mut args = small_args(&out);
    let k = args.iter().position(|a| a == "--kernels").unwrap();
    args[k + 1] = "scalar,throughput".into();
    let b = args.iter().position(|a| a == "--builders").unwrap();
    args[b + 1] = "lbvh,binned_sah,sweep_sah".into();
    args.extend(["--target-ci", "0.5", "--max-reps", "3"].map(String::from));
    run_ok(bvhq().args(&args));
    let cfg: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["timing"]["target_ci"], 0.5);
    assert_eq!(cfg["timing"]["max_reps"], 3);
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 6);
    for r in rows {
        let want = if r["kernel"] == "throughput" { 4 } else { 1 };
        assert_eq!(r["rays_in_flight"], want, "{r}");
        let (lo, ns, hi) = (
            r["ci_low_ns_per_ray"].as_f64().unwrap(),
            r["ns_per_ray"].as_f64().unwrap(),
            r["ci_high_ns_per_ray"].as_f64().unwrap(),
        );
        assert!(lo <= ns && ns <= hi, "{r}");
        let reps = r["repetitions"].as_u64().unwrap();
        assert!((1..=3).contains(&reps), "{r}");
        assert!(r["timing_converged"].is_boolean());
        assert!(r["sah_inner"].as_f64().unwrap() + r["sah_leaf"].as_f64().unwrap() - r["sah"].as_f64().unwrap() < 1e-6);
    }
    // the throughput kernel's counters are the scalar kernel's
    let by = |kernel: &str, b: &str| rows.iter().find(|r| r["kernel"] == kernel && r["builder"] == b).unwrap().clone();
    assert_eq!(by("scalar", "lbvh")["mean_inner_visited"], by("throughput", "lbvh")["mean_inner_visited"]);
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## Out of sample") && md.contains("## Time explained by work"));
    assert!(md.contains("| throughput | SAH+EPO | 1 |"), "{md}");
    let csv = std::fs::read_to_string(out.join("validation.csv")).unwrap();
    // 2 kernels × 6 models (SAH, SAH+EPO, SAH+EPO+LCV and their ray-weighted forms)
    assert_eq!(csv.lines().count(), 1 + 2 * 6, "{csv}");
    assert!(
        csv.lines().any(|l| l.starts_with("\"scanned") && l.contains(",\"throughput\",\"SAH+EPO+LCV\",3,")),
        "{csv}"
    );
    let s = out.display().to_string();
    let cmp = run_ok(bvhq().args(["report", "--compare", &s, &s]));
    let text = String::from_utf8_lossy(&cmp.stdout);
    assert!(text.contains("largest |Δr| in-sample: 0.000"), "{text}");
    assert_eq!(text.lines().filter(|l| l.starts_with("scanned") && l.contains(" throughput ")).count(), 6, "{text}");
    // bad timing options and a bad compare folder exit 2
    for bad in [
        vec!["--target-ci", "2"],
        vec!["--target-ci", "NaN"],
        vec!["--max-reps", "5"],
        vec!["--target-ci", "0.1", "--reps", "4", "--max-reps", "2"],
        vec!["--kernels", "scalar,gpu"],
    ] {
        let st = bvhq().args(&args[..args.len() - 4]).args(&bad).output().unwrap();
        assert_eq!(st.status.code(), Some(2), "{bad:?}: {}", String::from_utf8_lossy(&st.stderr));
    }
    let st = bvhq().args(["report", "--compare", &s, "/no/such/dir"]).output().unwrap();
    assert_eq!(st.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&st.stderr).contains("/no/such/dir"));
}

/// `--widths 2,4,8`: every builder's tree is also collapsed to 4 and 8 children and traced by
/// the wide kernel; its rows carry the collapse and the wide metrics, the report compares the
/// widths, a re-run reuses every cell, and bad widths are exit 2.
#[test]
fn wide_trees_in_the_study() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("w");
    let mut args = small_args(&out);
    let b = args.iter().position(|a| a == "--builders").unwrap();
    args[b + 1] = "lbvh,binned_sah,sweep_sah".into();
    args.extend(["--widths", "2,4,8"].map(String::from));
    run_ok(bvhq().args(&args));
    let cfg: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["widths"], serde_json::json!([2, 4, 8]));
    assert_eq!(cfg["wide_collapse"], "dp");
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 9, "3 builders × (scalar, wide4, wide8)");
    for r in rows {
        let w = r["tree_width"].as_u64().unwrap();
        if r["kernel"] == "scalar" {
            assert_eq!(w, 2);
            assert!(r["wide_sah"].is_null() && r["wide_collapse"].is_null(), "{r}");
            continue;
        }
        assert_eq!(r["kernel"], format!("wide{w}"), "{r}");
        let collapse: serde_json::Value = serde_json::from_str(r["wide_collapse"].as_str().unwrap()).unwrap();
        assert_eq!((collapse["collapse"].as_str(), collapse["width"].as_u64()), (Some("dp"), Some(w)), "{collapse}");
        let children = r["wide_mean_children"].as_f64().unwrap();
        assert!((2.0..=w as f64).contains(&children), "{r}");
        // every visited wide node tests between 2 and W child boxes
        let (nodes, boxes) = (r["mean_inner_visited"].as_f64().unwrap(), r["mean_boxes_tested"].as_f64().unwrap());
        assert!(nodes > 0.0 && 2.0 * nodes <= boxes + 1e-9 && boxes <= w as f64 * nodes + 1e-9, "{r}");
        assert!(r["wide_sah"].as_f64().unwrap() > 0.0 && r["wide_epo"].as_f64().unwrap() >= 0.0, "{r}");
        assert!(r["collapse_seconds"].as_f64().unwrap() >= 0.0);
        // the binary tree's metrics travel with the wide rows
        let scalar = rows.iter().find(|s| s["kernel"] == "scalar" && s["builder"] == r["builder"]).unwrap();
        assert_eq!((&r["sah"], &r["epo"], &r["rsah"]), (&scalar["sah"], &scalar["epo"], &scalar["rsah"]));
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("## Wide trees (beyond the paper)"), "{md}");
    for w in [4, 8] {
        assert!(md.contains(&format!("| scanned-1000-s2 | {w} | 3 |")), "{md}");
        assert!(md.contains(&format!("Means at W = {w} over 1 scenes")), "{md}");
    }
    // the wide kernels enter the out-of-sample tables as kernels of their own
    assert!(md.contains("| wide4 | SAH+EPO |") && md.contains("| wide8 | SAH+EPO |"), "{md}");
    // a re-run finds every cell
    let again = run_ok(bvhq().args(&args));
    assert!(
        String::from_utf8_lossy(&again.stderr).contains("rot 0: 0 cells measured"),
        "{}",
        String::from_utf8_lossy(&again.stderr)
    );
    for bad in [["--widths", "4,8"], ["--widths", "2,3"], ["--widths", ""], ["--wide-collapse", "best"]] {
        let mut a = small_args(&dir.path().join("bad"));
        a.extend(bad.map(String::from));
        let st = bvhq().args(&a).output().unwrap();
        assert_eq!(st.status.code(), Some(2), "{bad:?}: {}", String::from_utf8_lossy(&st.stderr));
        assert!(String::from_utf8_lossy(&st.stderr).contains(bad[0]), "{bad:?}");
        assert!(!dir.path().join("bad").exists(), "{bad:?}");
    }
}
