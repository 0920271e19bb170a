//! SAH, duplicate fraction and build time of sbvh and streelet against sweep_sah.
//!
//! `cargo run --release -p bvhq-build --example split_report -- [N] [KIND] [REPEATS]`:
//! KIND `slivers` (N short thin random triangles), `soup` (bvhq_core::testing::random_soup,
//! edge 0.02), `diag` (N parallel diagonal slivers), `identical` (N copies of one triangle)
//! or a path to a binary PLY as in shared/scenes (N is then ignored).
use bvhq_build::make_builder;
use bvhq_core::{rng::Rng, Scene, Vec3};
use std::time::Instant;

fn slivers(n: usize, seed: u64) -> Scene {
    let mut r = Rng::new(seed);
    let mut p = Vec::new();
    for _ in 0..n {
        let a = Vec3::new(r.f32(), r.f32(), r.f32());
        let b = a + (Vec3::new(r.f32(), r.f32(), r.f32()) - 0.5) * 0.3;
        let off = Vec3::new(r.f32(), r.f32(), r.f32()) * 0.003;
        p.extend([a, b, a + off]);
    }
    let idx = (0..n as u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
    Scene::new(format!("slivers{n}"), "example:slivers", p, idx).unwrap()
}

/// A binary little-endian PLY with float x, y, z vertices and uchar/int triangle lists (the
/// format of shared/scenes).
fn read_ply(path: &str) -> Scene {
    let bytes = std::fs::read(path).expect("read the PLY");
    let end = bytes.windows(11).position(|w| w == b"end_header\n").expect("PLY header") + 11;
    let header = std::str::from_utf8(&bytes[..end]).unwrap();
    let count = |el: &str| -> usize {
        let line = header.lines().find(|l| l.starts_with(&format!("element {el} "))).unwrap();
        line.split_whitespace().nth(2).unwrap().parse().unwrap()
    };
    let (nv, nf) = (count("vertex"), count("face"));
    let f32_at = |o: usize| f32::from_le_bytes(bytes[o..o + 4].try_into().unwrap());
    let u32_at = |o: usize| u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap());
    let positions =
        (0..nv).map(|i| Vec3::new(f32_at(end + 12 * i), f32_at(end + 12 * i + 4), f32_at(end + 12 * i + 8)));
    let base = end + 12 * nv;
    let indices = (0..nf).map(|i| {
        let o = base + 13 * i;
        assert_eq!(bytes[o], 3, "triangles only");
        [u32_at(o + 1), u32_at(o + 5), u32_at(o + 9)]
    });
    let name = std::path::Path::new(path).file_stem().unwrap().to_string_lossy().to_string();
    Scene::new(name, path, positions.collect(), indices.collect()).unwrap()
}

#[path = "../benches/common/mod.rs"]
mod common;
use common::sah;

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let n: usize = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(100_000);
    let kind = args.get(2).map(String::as_str).unwrap_or("slivers");
    let repeats: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(3);
    let scene = match kind {
        "soup" => bvhq_core::testing::random_soup(n, 0.02, 1),
        "diag" => {
            // n parallel slivers along the main diagonal, offset on a line
            let mut p = Vec::new();
            for k in 0..n {
                let o = Vec3::new(k as f32 / n as f32, 0.0, 0.0);
                p.extend([o, o + Vec3::ONE, o + Vec3::new(1.0, 1.0, 0.99)]);
            }
            let idx = (0..n as u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
            Scene::new("diag", "example:diag", p, idx).unwrap()
        }
        "identical" => {
            let p = vec![Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 1.0)];
            Scene::new("identical", "example:identical", p, vec![[0, 1, 2]; n]).unwrap()
        }
        "slivers" => slivers(n, 1),
        path => read_ply(path),
    };
    let n = scene.triangle_count();
    println!("scene {} ({} triangles), {} threads", scene.name, n, rayon::current_num_threads());
    let runs: Vec<(&str, Vec<(String, String)>)> = vec![
        ("sweep_sah", vec![]),
        ("sbvh", vec![]),
        ("sbvh", vec![("alpha".into(), "0".into())]),
        ("sbvh", vec![("max_duplicates_fraction".into(), "0.1".into())]),
        ("lbvh", vec![]),
        ("streelet", vec![("split_quota".into(), "0".into())]),
        ("streelet", vec![]),
    ];
    println!("{:<44} {:>9} {:>9} {:>10}", "builder", "SAH", "dup frac", "build ms");
    for (name, kv) in runs {
        let Ok(builder) = make_builder(name, &kv) else {
            println!("{name}: not registered");
            continue;
        };
        let mut times = Vec::new();
        let mut bvh = None;
        for _ in 0..repeats {
            let t = Instant::now();
            let b = builder.build(&scene).unwrap();
            times.push(t.elapsed().as_secs_f64() * 1e3);
            bvh = Some(b);
        }
        times.sort_by(f64::total_cmp);
        let bvh = bvh.unwrap();
        bvh.validate(&scene).unwrap();
        let label = format!("{name} {}", kv.iter().map(|(k, v)| format!("{k}={v}")).collect::<Vec<_>>().join(" "));
        let dup = bvh.refs.len() as f64 / n as f64 - 1.0;
        println!("{:<44} {:>9.3} {:>9.4} {:>10.1}", label, sah(&bvh), dup, times[times.len() / 2]);
    }
}
