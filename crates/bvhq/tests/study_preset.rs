//! `bvhq study --preset NAME [DIR]`: parsing (unknown names, `real` without a folder or with an
//! empty one exit 2 before anything is written) and a tiny `real` run over a folder of two PLY
//! files written by `bvhq scenes gen`, which records the preset and the separate metric ray
//! sample in config.json and fills the ray-distribution columns of every row.

use std::path::Path;
use std::process::Command;

fn bvhq() -> Command {
    Command::new(env!("CARGO_BIN_EXE_bvhq"))
}

fn study(args: &[&str], out: &Path) -> std::process::Output {
    bvhq().arg("study").args(args).arg("--out").arg(out).output().unwrap()
}

#[test]
fn bad_presets_exit_2_before_writing() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let out = dir.path().join("out");
    let e = empty.to_str().unwrap();
    for args in [
        vec!["--preset", "real"],
        vec!["--preset", "real", e],
        vec!["--preset", "real", "/no/such/folder"],
        vec!["--preset", "nosuch"],
        vec!["--preset", "quick", e],
        vec!["--preset", "real", e, "--scenes", "zoo:scanned:1000:1"],
        vec!["--preset", "default", "--quick"],
    ] {
        let st = study(&args, &out);
        let err = String::from_utf8_lossy(&st.stderr);
        assert_eq!(st.status.code(), Some(2), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
    let st = study(&["--preset", "real"], &out);
    assert!(String::from_utf8_lossy(&st.stderr).contains("give the folder"));
    let st = study(&["--preset", "real", e], &out);
    assert!(String::from_utf8_lossy(&st.stderr).contains("no .ply"), "{}", String::from_utf8_lossy(&st.stderr));
}

#[test]
fn tiny_real_preset_runs_every_file_of_the_folder() {
    let dir = tempfile::tempdir().unwrap();
    let scenes = dir.path().join("scenes");
    std::fs::create_dir(&scenes).unwrap();
    for (kind, budget) in [("scanned", "1000"), ("conference", "1200")] {
        let file = scenes.join(format!("{kind}.ply"));
        let st = bvhq().args(["scenes", "gen", kind, "--budget", budget, "--out"]).arg(&file).output().unwrap();
        assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    }
    // a file that is not a scene is left out by its extension
    std::fs::write(scenes.join("notes.txt"), "not a scene").unwrap();
    let out = dir.path().join("out");
    let st = study(
        &[
            "--preset",
            "real",
            scenes.to_str().unwrap(),
            "--builders",
            "lbvh,binned_sah",
            "--kernels",
            "scalar",
            "--res",
            "16x12",
            "--rays-per-pixel",
            "2",
            "--reps",
            "1",
            "--no-rotated",
            "--no-layout-test",
        ],
        &out,
    );
    assert!(st.status.success(), "{}", String::from_utf8_lossy(&st.stderr));
    let cfg: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["preset"], "real");
    let files: Vec<&str> = cfg["scenes"].as_array().unwrap().iter().map(|s| s.as_str().unwrap()).collect();
    assert_eq!(files.len(), 2, "{files:?}");
    assert!(files.iter().all(|f| f.ends_with(".ply") && !f.starts_with("zoo:")), "{files:?}");
    // the metric sample: another seed, a quarter of the pixels
    assert_eq!(cfg["metric_rays"]["seed"], cfg["rays"]["seed"].as_u64().unwrap() + 1000);
    assert_eq!(cfg["metric_rays"]["width"], 8);
    assert_eq!(cfg["metric_rays"]["height"], 6);
    assert_eq!(cfg["metric_ray_seed_offset"], 1000);
    let json: serde_json::Value = serde_json::from_slice(&std::fs::read(out.join("results.json")).unwrap()).unwrap();
    let rows = json["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 2 * 2);
    for r in rows {
        for k in ["rsah", "rsah_open", "repo", "metric_root_miss", "metric_no_leaf"] {
            assert!(r[k].as_f64().is_some_and(|x| x.is_finite() && x >= 0.0), "{k}: {r}");
        }
        assert!(r["rsah"].as_f64().unwrap() <= r["rsah_open"].as_f64().unwrap() + 1e-12, "{r}");
        assert!(r["metric_rays"].as_u64().unwrap() > 0);
        assert_ne!(r["metric_ray_params"], r["ray_params"]);
    }
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("Preset: real."), "{md}");
    assert!(md.contains("## Where the SAH's ray model fails (beyond the paper)"), "{md}");
    assert!(md.contains("RSAH+REPO"), "{md}");
}
