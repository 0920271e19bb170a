//! Figure 2 of the paper: the number of leaves each primary ray visits, per pixel, per
//! builder, from the scene's first viewpoint; one colour scale per scene so builders compare.
//! Written as PNG (the `png` crate) into `OUT/images/` and embedded in report.html as data URIs.

use crate::runner::StudyConfig;
use crate::store::Store;
use bvhq_core::Scene;
use bvhq_trace::rays::primary_ray;
use bvhq_trace::{scalar::trace_one, Query, TraceLayout};
use rayon::prelude::*;
use std::path::{Path, PathBuf};

fn image_path(store: &Store, scene: &Scene, builder: &str) -> PathBuf {
    store.root.join("images").join(format!("{}-{}.png", sanitize(&scene.name), sanitize(builder)))
}

fn sanitize(s: &str) -> String {
    s.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' || c == '_' { c } else { '_' }).collect()
}

/// Leaves visited per pixel for one tree (row-major, `w × h`).
pub fn leaf_counts(layout: &TraceLayout, scene: &Scene, w: u32, h: u32) -> Vec<u32> {
    let view = &scene.viewpoints[0];
    (0..w * h)
        .into_par_iter()
        .map(|i| {
            let ray = primary_ray(view, w, h, i % w, i / w);
            trace_one(layout, &ray, Query::Closest).1.leaves
        })
        .collect()
}

/// A perceptual-ish ramp (black → blue → orange → yellow → white) for t in [0, 1].
fn ramp(t: f64) -> [u8; 3] {
    let stops = [[0.0, 0.0, 0.0], [0.1, 0.2, 0.7], [0.9, 0.4, 0.1], [1.0, 0.9, 0.2], [1.0, 1.0, 1.0]];
    let x = t.clamp(0.0, 1.0) * (stops.len() - 1) as f64;
    let i = (x.floor() as usize).min(stops.len() - 2);
    let f = x - i as f64;
    let c = |k: usize| ((stops[i][k] * (1.0 - f) + stops[i + 1][k] * f) * 255.0).round() as u8;
    [c(0), c(1), c(2)]
}

/// Encodes counts as an RGB PNG with `max` as the top of the scale.
pub fn encode_png(counts: &[u32], w: u32, h: u32, max: u32) -> Vec<u8> {
    let mut rgb = Vec::with_capacity(counts.len() * 3);
    for &c in counts {
        rgb.extend_from_slice(&ramp(c as f64 / max.max(1) as f64));
    }
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut writer = enc.write_header().expect("png header");
        writer.write_image_data(&rgb).expect("png data");
    }
    out
}

/// Writes one image per builder for `scene`, on a shared scale (the 99th percentile of all).
pub fn leaf_images(
    cfg: &StudyConfig,
    store: &Store,
    scene: &Scene,
    trees: &[(&String, &TraceLayout)],
) -> Result<(), String> {
    let dir = store.root.join("images");
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    // The images of a scene are redone when the code (build identity), the resolution or the
    // set of builders changes; the stamp beside them records what made them.
    let mut builders: Vec<&str> = trees.iter().map(|(b, _)| b.as_str()).collect();
    builders.sort_unstable();
    let stamp = crate::store::key_of(&(
        &crate::identity::current().id,
        scene.hash(),
        cfg.image_width,
        cfg.image_height,
        &builders,
    ));
    let stamp_path = dir.join(format!(".{}.stamp", sanitize(&scene.name)));
    let current = std::fs::read_to_string(&stamp_path).map(|s| s.trim() == stamp).unwrap_or(false);
    if (current && trees.iter().all(|(b, _)| image_path(store, scene, b).exists())) || scene.viewpoints.is_empty() {
        return Ok(());
    }
    let (w, h) = (cfg.image_width, cfg.image_height);
    let counts: Vec<Vec<u32>> = trees.iter().map(|(_, l)| leaf_counts(l, scene, w, h)).collect();
    let mut all: Vec<u32> = counts.iter().flatten().copied().collect();
    all.sort_unstable();
    let max = all[(all.len() * 99 / 100).min(all.len() - 1)].max(1);
    for ((b, _), c) in trees.iter().zip(&counts) {
        let bytes = encode_png(c, w, h, max);
        bvhq_core::output::write_file(&image_path(store, scene, b), &bytes).map_err(|e| e.to_string())?;
    }
    bvhq_core::output::write_file(&stamp_path, stamp.as_bytes()).map_err(|e| e.to_string())?;
    Ok(())
}

/// (scene, builder, data URI) for every stored image, for the HTML report.
pub fn stored_images(folders: &[&Path]) -> Vec<(String, String, String)> {
    use base64::Engine;
    let mut out = Vec::new();
    for f in folders {
        let Ok(rd) = std::fs::read_dir(f.join("images")) else { continue };
        let mut paths: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
        paths.sort();
        for p in paths {
            if p.extension().and_then(|e| e.to_str()) != Some("png") {
                continue;
            }
            let Some(stem) = p.file_stem().and_then(|s| s.to_str()) else { continue };
            let Some((scene, builder)) = split_name(stem) else { continue };
            if let Ok(bytes) = std::fs::read(&p) {
                let uri = format!("data:image/png;base64,{}", base64::engine::general_purpose::STANDARD.encode(bytes));
                out.push((scene, builder, uri));
            }
        }
    }
    out.sort_by(|a, b| {
        (a.0.as_str(), crate::store::builder_order(&a.1)).cmp(&(b.0.as_str(), crate::store::builder_order(&b.1)))
    });
    out
}

/// Splits `scene-builder` at the last '-' that is followed by a registered builder name.
fn split_name(stem: &str) -> Option<(String, String)> {
    let names: Vec<&str> = bvhq_build::registry().iter().map(|e| e.name).collect();
    names
        .iter()
        .filter(|n| stem.ends_with(&format!("-{n}")))
        .max_by_key(|n| n.len())
        .map(|n| (stem[..stem.len() - n.len() - 1].to_string(), n.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_has_signature_and_size() {
        let png = encode_png(&[0, 1, 2, 3, 4, 5], 3, 2, 5);
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let dec = png::Decoder::new(std::io::Cursor::new(png));
        let reader = dec.read_info().unwrap();
        assert_eq!((reader.info().width, reader.info().height), (3, 2));
        assert_eq!(ramp(0.0), [0, 0, 0]);
        assert_eq!(ramp(1.0), [255, 255, 255]);
    }
}
