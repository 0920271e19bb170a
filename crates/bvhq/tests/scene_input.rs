//! Scene input at the command line and at the coordinate bound: `bvhq scenes gen` writes the
//! format its `--out` extension names (PLY or OBJ) and refuses others with exit 2; scenes whose
//! coordinates go beyond `bvhq_core::scene::MAX_COORDINATE` are refused at load (exit 2, the
//! file and the line named), while a scene spanning the whole allowed range builds with every
//! registered builder to trees whose metrics are finite, rotated or not.

use bvhq_core::rng::Rng;
use bvhq_core::scene::MAX_COORDINATE;
use bvhq_core::Vec3;
use std::path::Path;
use std::process::{Command, Output};

fn bvhq(dir: &Path, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_bvhq")).args(args).current_dir(dir).output().expect("run bvhq")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The `hash H` printed by `bvhq scenes gen` / `info`.
fn printed_hash(o: &Output) -> String {
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    let k = out.find("hash").unwrap_or_else(|| panic!("no hash in: {out}"));
    out[k + 4..].trim_start().chars().take_while(|c| c.is_ascii_hexdigit()).collect()
}

#[test]
fn scenes_gen_writes_the_format_of_the_extension() {
    let dir = tempfile::tempdir().unwrap();
    let mut hashes = Vec::new();
    for out in ["s.ply", "s.obj", "S.OBJ"] {
        let o = bvhq(dir.path(), &["scenes", "gen", "scanned", "--budget", "1000", "--out", out]);
        assert!(o.status.success(), "{out}: {}", stderr(&o));
        hashes.push(printed_hash(&o));
        let bytes = std::fs::read(dir.path().join(out)).unwrap();
        let is_ply = bytes.starts_with(b"ply\n");
        assert_eq!(is_ply, out.ends_with(".ply"), "{out} holds the wrong format");
        // Reading the file back gives the same mesh (same content hash).
        let info = bvhq(dir.path(), &["scenes", "info", out]);
        assert!(info.status.success(), "{out}: {}", stderr(&info));
        assert_eq!(printed_hash(&info), hashes[0], "{out} reads back as another mesh");
    }
    assert!(hashes.iter().all(|h| h.len() == 32 && *h == hashes[0]), "{hashes:?}");
    for out in ["r.stl", "r.gltf", "r.glb", "r"] {
        let o = bvhq(dir.path(), &["scenes", "gen", "scanned", "--budget", "1000", "--out", out]);
        assert_eq!(o.status.code(), Some(2), "{out}: {}", stderr(&o));
        assert!(stderr(&o).contains(out) && stderr(&o).contains(".ply or .obj"), "{}", stderr(&o));
        assert!(!dir.path().join(out).exists(), "{out} was written");
        assert!(!dir.path().join(Path::new(out).with_extension("views.json")).exists());
    }
}

#[test]
fn coordinates_beyond_the_bound_exit_2_naming_the_line() {
    let dir = tempfile::tempdir().unwrap();
    for (i, x) in ["3e38", "-3e38", "1e30", "1.1e12"].iter().enumerate() {
        let name = format!("big{i}.obj");
        std::fs::write(dir.path().join(&name), format!("v 0 0 0\nv 1 0 0\nv 0 {x} 1\nf 1 2 3\n")).unwrap();
        for args in [vec!["scenes", "info", &name], vec!["build", &name, "--builder", "agglo", "--out", "t.bvh"]] {
            let o = bvhq(dir.path(), &args);
            let e = stderr(&o);
            assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
            assert!(!e.contains("panicked"), "{args:?}: {e}");
            assert!(e.contains(&format!("{name}: line 3:")) && e.contains("beyond"), "{args:?}: {e}");
            assert!(!dir.path().join("t.bvh").exists());
        }
    }
}

/// An OBJ soup of `n` triangles spanning ±MAX_COORDINATE: corners on the bound, large and
/// tiny triangles mixed.
fn soup_at_the_bound(n: usize, seed: u64) -> String {
    let mut r = Rng::new(seed);
    let m = MAX_COORDINATE;
    let mut text = String::new();
    let coordinate = |r: &mut Rng| match r.below(4) {
        0 => m,
        1 => -m,
        _ => r.range_f32(-m, m),
    };
    for t in 0..n {
        let c = Vec3::new(coordinate(&mut r), coordinate(&mut r), coordinate(&mut r));
        let size = if t % 3 == 0 { 2.0 * m } else { m * 1e-6 };
        for _ in 0..3 {
            let d = Vec3::new(r.range_f32(-1.0, 1.0), r.range_f32(-1.0, 1.0), r.range_f32(-1.0, 1.0)) * size;
            let p = (c + d).clamp(Vec3::splat(-m), Vec3::splat(m));
            text += &format!("v {:?} {:?} {:?}\n", p.x, p.y, p.z);
        }
        text += &format!("f {} {} {}\n", 3 * t + 1, 3 * t + 2, 3 * t + 3);
    }
    text
}

#[test]
fn every_builder_gives_finite_metrics_at_the_bound() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("edge.obj");
    std::fs::write(&path, soup_at_the_bound(120, 7)).unwrap();
    let scene = bvhq_scenes::load_scene(&path).unwrap();
    let bounds = scene.bounds();
    assert!(bounds.max.max_element() == MAX_COORDINATE && bounds.min.min_element() == -MAX_COORDINATE);
    // The paper's rotation test rotates 45° about (1,1,1): the bound leaves room for it.
    for scene in [scene.clone(), scene.rotated(Vec3::ONE, 45.0)] {
        for entry in bvhq_build::registry() {
            let builder = (entry.make)(&[]).unwrap();
            let what = format!("{} on {}", entry.name, scene.name);
            let bvh = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| builder.build(&scene)))
                .unwrap_or_else(|_| panic!("{what}: panicked"))
                .unwrap_or_else(|e| panic!("{what}: {e}"));
            let m = bvhq_metrics::tree_metrics(&bvh, &scene, bvhq_metrics::CostModel::default());
            for (name, value) in [("sah", m.sah), ("epo", m.epo), ("eq2", m.eq2)] {
                assert!(value.is_finite() && value > 0.0, "{what}: {name} = {value}");
            }
            assert!(bvh.nodes.iter().all(|n| n.bounds.surface_area().is_finite()), "{what}: a node's area");
        }
    }
}
