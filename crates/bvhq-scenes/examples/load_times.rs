//! Load times of the shared scenes (`cargo run --release -p bvhq-scenes --example load_times
//! [NAME.ply ...]`): the median of 5 loads of each: reading the file alone, `ply::load` (read and
//! parse), and `load_scene` (also the checks and hash of `Scene::try_new`, views.json).

use std::path::PathBuf;
use std::time::Instant;

fn median_seconds(mut f: impl FnMut()) -> f64 {
    let mut times: Vec<f64> = (0..5)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .collect();
    times.sort_by(f64::total_cmp);
    times[2]
}

fn main() {
    let dir = std::env::var_os("BVHQ_SHARED")
        .map(|s| PathBuf::from(s).join("scenes"))
        .unwrap_or_else(|| PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/scenes")));
    let mut names: Vec<String> = std::env::args().skip(1).collect();
    if names.is_empty() {
        names = vec!["stanford-dragon.ply".into(), "bitterli-country-kitchen.ply".into()];
    }
    for name in names {
        let path = dir.join(&name);
        if !path.exists() {
            println!("skipped: {} is absent", path.display());
            continue;
        }
        let read = median_seconds(|| {
            std::fs::read(&path).unwrap();
        });
        let mut triangles = 0;
        let parse = median_seconds(|| triangles = bvhq_scenes::ply::load(&path).unwrap().indices.len());
        let scene = median_seconds(|| {
            bvhq_scenes::load_scene(&path).unwrap();
        });
        println!(
            "{name}: {triangles} triangles, fs::read {:.1} ms, ply::load {:.1} ms, load_scene {:.1} ms (medians of 5)",
            read * 1e3,
            parse * 1e3,
            scene * 1e3
        );
    }
}
