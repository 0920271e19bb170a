//! End-to-end tests of `bvhq study` and `bvhq report` through the real binary: a tiny study
//! writes every report section with numbers equal to the CSV; an interrupted study resumes to
//! the same cells, trees and rays and re-measures only what was missing; report.html loads in
//! a real headless browser without console errors.

use std::path::{Path, PathBuf};
use std::process::Command;

fn bvhq() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bvhq"))
}

/// A tiny study: two small zoo scenes, three builders, both kernels, 1 repetition.
fn tiny_args(out: &Path) -> Vec<String> {
    [
        "study",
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
        "--out",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([out.display().to_string()])
    .collect()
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
