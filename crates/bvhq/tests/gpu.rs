//! `bvhq gpu info`, `bvhq gpu trace` and the study's GPU kernels through the real binary, with
//! the host build of the GPU kernels (`scripts/gpu_build.sh host`: the kernels' own traversal
//! code with 32-lane warps emulated on the CPU) standing in for a GPU: hits checked ray by ray
//! against a CPU hit file (and a changed hit caught), GPU rows in the study with the device's
//! record and no differing hits, and without a library a message and no GPU rows (exit 1 for
//! `bvhq gpu`). A failed build of the host library fails the tests.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

const ZOO: &str = "zoo:scanned:2000:1";

/// The 32-lane host library, built once per test run.
fn host_lib() -> &'static PathBuf {
    static LIB: OnceLock<PathBuf> = OnceLock::new();
    LIB.get_or_init(|| {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("gpu-host-cli");
        let o = Command::new("bash")
            .arg(root.join("scripts/gpu_build.sh"))
            .arg("host")
            .arg(&out)
            .output()
            .expect("cannot run scripts/gpu_build.sh");
        assert!(o.status.success(), "scripts/gpu_build.sh host failed: {}", String::from_utf8_lossy(&o.stderr));
        out.join("libbvhq_gpu_host_warp32.so")
    })
}

fn bvhq(dir: &Path, lib: Option<&Path>, args: &[&str]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_bvhq"));
    c.args(args).current_dir(dir).env_remove("BVHQ_GPU_LIB");
    if let Some(l) = lib {
        c.env("BVHQ_GPU_LIB", l);
    }
    c.output().expect("run bvhq")
}

fn ok(dir: &Path, lib: Option<&Path>, args: &[&str]) -> String {
    let o = bvhq(dir, lib, args);
    assert!(o.status.success(), "bvhq {} failed: {}", args.join(" "), String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// A tree, diffuse rays and the CPU scalar kernel's hits in `dir`.
fn inputs(dir: &Path) {
    ok(dir, None, &["build", ZOO, "--builder", "sweep_sah", "--out", "t.bvhq"]);
    ok(dir, None, &["rays", ZOO, "--kind", "diffuse", "--res", "48x36", "--spp", "2", "--out", "d.rays"]);
    ok(dir, None, &["trace", "t.bvhq", "--rays", "d.rays", "--kernel", "scalar", "--reps", "1", "--hits", "cpu.hits"]);
}

#[test]
fn gpu_trace_checks_every_hit_against_the_cpu() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    inputs(p);
    let lib = host_lib();
    let out = ok(
        p,
        Some(lib),
        &["gpu", "trace", "t.bvhq", "--rays", "d.rays", "--reps", "2", "--check-hits", "cpu.hits", "--json", "g.json"],
    );
    assert!(out.contains("host emulation"), "{out}");
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(p.join("g.json")).unwrap()).unwrap();
    let runs = j["runs"].as_array().unwrap();
    assert_eq!(runs.iter().map(|r| r["kernel"].as_str().unwrap()).collect::<Vec<_>>(), ["gpu_simd", "gpu_scalar"]);
    let rays = j["rays"].as_u64().unwrap();
    assert!(rays > 500, "{rays}");
    for r in runs {
        assert_eq!(r["hit_differences"], 0, "{r}");
        assert_eq!(r["timing"]["samples_ns_per_ray"].as_array().unwrap().len(), 2);
        assert!(r["counters"]["inner"]["mean"].as_f64().unwrap() > 1.0, "{r}");
    }
    // every lane of a warp traces in simd mode, one lane in 32 in scalar mode
    let lanes = |k: usize| {
        runs[k]["stats"]["active_lane_steps"].as_f64().unwrap()
            / (32.0 * runs[k]["stats"]["warp_steps"].as_f64().unwrap())
    };
    assert!(lanes(0) > 1.0 / 32.0 + 0.05 && (lanes(1) - 1.0 / 32.0).abs() < 1e-9, "{} {}", lanes(0), lanes(1));

    // a CPU hit file with one ray changed is caught: exit 1, naming the count
    let rays_set = bvhq_trace::RaySet::read(&p.join("d.rays")).unwrap();
    let bytes = std::fs::read(p.join("cpu.hits")).unwrap();
    let (_, mut hits) = bvhq_trace::hitfile::from_bytes(&bytes, "cpu.hits").unwrap();
    let i = hits.iter().position(|h| h.is_hit()).expect("some ray hits");
    hits[i].tri ^= 1;
    std::fs::write(p.join("bad.hits"), bvhq_trace::hitfile::to_bytes(&rays_set, &hits, serde_json::json!({}))).unwrap();
    let o = bvhq(
        p,
        Some(lib),
        &["gpu", "trace", "t.bvhq", "--rays", "d.rays", "--mode", "simd", "--reps", "1", "--check-hits", "bad.hits"],
    );
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("1 rays' GPU hits differ"), "{e}");
    assert!(String::from_utf8_lossy(&o.stdout).contains("1 of"), "stdout names the count");
}

#[test]
fn gpu_commands_without_a_library_say_why() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let missing = p.join("no-such-lib.so");
    let o = bvhq(p, Some(&missing), &["gpu", "info"]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("no GPU") && e.contains("no-such-lib.so"), "{e}");
    // bad parameters are exit 2 before anything is loaded
    let o = bvhq(p, None, &["gpu", "trace", "t.bvhq", "--rays", "d.rays", "--mode", "warp"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--mode warp"));
}

/// The rows of a study folder's results.json.
fn rows(dir: &Path) -> Vec<serde_json::Value> {
    let j: serde_json::Value = serde_json::from_slice(&std::fs::read(dir.join("results.json")).unwrap()).unwrap();
    j["rows"].as_array().unwrap().clone()
}

#[test]
fn study_measures_the_gpu_kernels_when_a_library_is_present_and_says_so_when_not() {
    let d = tempfile::tempdir().unwrap();
    let p = d.path();
    let args = |out: &'static str| -> Vec<&'static str> {
        vec![
            "study",
            "--scenes",
            "zoo:scanned:1500:1,zoo:conference:2000:1",
            "--builders",
            "sweep_sah,lbvh,binned_sah",
            "--kernels",
            "scalar,gpu_scalar,gpu_simd",
            "--res",
            "24x18",
            "--gpu-res",
            "40x30",
            "--rays-per-pixel",
            "1",
            "--reps",
            "2",
            "--no-rotated",
            "--no-layout-test",
            "--out",
            out,
        ]
    };
    // no library: CPU rows only, and a message
    let o = bvhq(p, Some(&p.join("missing.so")), &args("none"));
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{e}");
    assert!(e.contains("no GPU rows:") && e.contains("missing.so"), "{e}");
    let r = rows(&p.join("none"));
    assert_eq!(r.len(), 2 * 3);
    assert!(r.iter().all(|r| r["kernel"] == "scalar" && r["gpu_name"].is_null()));

    // the host build: GPU rows with the device's record, their own ray set, every hit equal
    let lib = host_lib();
    let o = bvhq(p, Some(lib), &args("emu"));
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let r = rows(&p.join("emu"));
    assert_eq!(r.len(), 2 * 3 * 3);
    let cpu_rays = |scene: &serde_json::Value| {
        r.iter().find(|r| r["kernel"] == "scalar" && r["scene"] == *scene).unwrap()["rays"].as_u64().unwrap()
    };
    for g in r.iter().filter(|r| r["kernel"] != "scalar") {
        assert!(g["gpu_name"].as_str().unwrap().contains("host emulation"), "{g}");
        assert_eq!(g["gpu_emulation"], true);
        assert_eq!(g["gpu_hit_differences"], 0, "{g}");
        assert_eq!(g["gpu_library_hash"].as_str().unwrap().len(), 32);
        assert_eq!(g["gpu_variant"], "speculative");
        assert!(g["ray_params"].as_str().unwrap().contains("\"width\":40"), "{g}");
        // 40x30 per viewpoint against the CPU cells' 24x18: more rays
        assert!(g["rays"].as_u64().unwrap() > cpu_rays(&g["scene"]), "{g}");
        let lanes = g["gpu_active_lanes"].as_f64().unwrap();
        if g["kernel"] == "gpu_scalar" {
            assert!((lanes - 1.0 / 32.0).abs() < 1e-9, "{lanes}");
            assert_eq!(g["simd_width"], 1);
        } else {
            assert!(lanes > 0.1 && lanes <= 1.0, "{lanes}");
            assert_eq!(g["simd_width"], 32);
        }
    }
    let report = std::fs::read_to_string(p.join("emu/report.md")).unwrap();
    assert!(report.contains("| gpu_simd |") && report.contains("| gpu_scalar |"), "Table 2 has the GPU kernels");
    assert!(report.contains("host emulation of the GPU kernels"), "the report flags emulated rows");
    // `bvhq report` merges the CPU-only folder and the GPU folder
    ok(p, None, &["report", "none", "emu", "--out", "merged"]);
    assert_eq!(rows(&p.join("merged")).len(), 2 * 3 + 2 * 3 * 3);
}
