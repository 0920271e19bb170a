//! Ray generation and the `.rays` file: determinism, independence of the tree, round trips,
//! rejection of corrupt files.

mod common;

use bvhq_core::{testing, Scene, Vec3};
use bvhq_trace::{rays::RAY_BYTES, OriginOffset, Query, RayKind, RayParams, RaySet, TraceLayout};
use common::*;

fn params(kind: RayKind) -> RayParams {
    RayParams { kind, width: 24, height: 16, spp: 4, ..RayParams::default() }
}

fn scene() -> Scene {
    testing::icosphere(2)
}

#[test]
fn rays_do_not_depend_on_the_tree_and_are_deterministic() {
    // awkward soup: duplicates and coincident triangles make exact ties among primary hits
    for scene in [scene(), testing::awkward_soup(40, 3)] {
        for kind in [RayKind::Primary, RayKind::Diffuse, RayKind::Shadow, RayKind::Ao] {
            let p = params(kind);
            let a = RaySet::generate(&scene, &median_tree(&scene, 4), &p).unwrap().to_bytes();
            let b = RaySet::generate(&scene, &random_tree(&scene, 2, 9), &p).unwrap().to_bytes();
            assert_eq!(a, b, "{} {kind:?}: rays depend on the tree", scene.name);
            let c = RaySet::generate(&scene, &single_leaf(&scene), &RayParams { seed: 2, ..p.clone() }).unwrap();
            if matches!(kind, RayKind::Diffuse | RayKind::Ao) {
                assert_ne!(a, c.to_bytes(), "{kind:?}: the seed changes nothing");
            }
        }
    }
}

#[test]
fn ray_sets_have_the_documented_shape() {
    let s = scene();
    let bvh = median_tree(&s, 4);
    let prim = RaySet::generate(&s, &bvh, &params(RayKind::Primary)).unwrap();
    assert_eq!(prim.len(), 3 * 24 * 16);
    assert_eq!(prim.query(), Query::Closest);
    let diffuse = RaySet::generate(&s, &bvh, &params(RayKind::Diffuse)).unwrap();
    assert_eq!(diffuse.len() as u64, 4 * diffuse.header.primary_hits);
    assert!(diffuse.header.primary_hits > 0 && diffuse.header.primary_hits < 3 * 24 * 16);
    let layout = TraceLayout::from_bvh(&bvh, &s).unwrap();
    let hits = bvhq_trace::trace_scalar(&layout, &diffuse, false).hits;
    // From the outside of a closed sphere, every diffuse ray leaves into the open: it must
    // point away from the sphere (cosine-weighted about the outward normal) and hit nothing.
    let mut cos_sum = 0.0;
    for (r, h) in diffuse.rays.iter().zip(&hits) {
        let o = Vec3::from_array(r.org);
        let d = Vec3::from_array(r.dir);
        assert!((d.length() - 1.0).abs() < 1e-5);
        assert!(o.length() >= 0.9, "origin inside the sphere: {o}");
        assert!(!h.is_hit(), "a diffuse ray from the outside re-hit the sphere: {r:?} {h:?}");
        cos_sum += d.dot(o.normalize()) as f64;
    }
    // E[cos θ] = 2/3 under cosine weighting (the facet normal differs a little from o/|o|).
    let mean = cos_sum / diffuse.len() as f64;
    assert!((mean - 2.0 / 3.0).abs() < 0.03, "mean cosine {mean}");
    let ao = RaySet::generate(&s, &bvh, &params(RayKind::Ao)).unwrap();
    assert_eq!(ao.query(), Query::Any);
    let diag = s.bounds().extent().length();
    assert!(ao.rays.iter().all(|r| (r.t_max - 0.1 * diag).abs() < 1e-5));
    let shadow = RaySet::generate(&s, &bvh, &params(RayKind::Shadow)).unwrap();
    assert!(!shadow.is_empty() && shadow.len() as u64 <= shadow.header.primary_hits);
    let light = Vec3::from_array(shadow.header.light);
    for r in &shadow.rays {
        let end = Vec3::from_array(r.org) + Vec3::from_array(r.dir) * r.t_max;
        assert!((end - light).length() < 1e-4);
    }
    // Pull-back origins: hit point minus a fixed distance along the primary ray.
    let pb = RayParams { offset: OriginOffset::PullBack { fraction: 1e-3 }, ..params(RayKind::Diffuse) };
    let pbs = RaySet::generate(&s, &bvh, &pb).unwrap();
    assert_eq!(pbs.len(), diffuse.len());
}

#[test]
fn bad_parameters_and_viewpoints_are_rejected() {
    let s = scene();
    let bvh = median_tree(&s, 4);
    for bad in [
        RayParams { width: 0, ..params(RayKind::Primary) },
        RayParams { spp: 0, ..params(RayKind::Diffuse) },
        RayParams { ao_fraction: -1.0, ..params(RayKind::Ao) },
        RayParams { viewpoints: vec!["nope".into()], ..params(RayKind::Primary) },
        RayParams { light: Some([f32::NAN, 0.0, 0.0]), ..params(RayKind::Shadow) },
    ] {
        assert!(RaySet::generate(&s, &bvh, &bad).is_err(), "{bad:?}");
    }
    let one = RayParams { viewpoints: vec!["front".into()], ..params(RayKind::Primary) };
    let r = RaySet::generate(&s, &bvh, &one).unwrap();
    assert_eq!(r.header.viewpoints.len(), 1);
    assert_eq!(r.len(), 24 * 16);
}

fn reseal(mut bytes: Vec<u8>) -> Vec<u8> {
    let n = bytes.len() - 16;
    let h = blake3::hash(&bytes[..n]);
    bytes[n..].copy_from_slice(&h.as_bytes()[..16]);
    bytes
}

#[test]
fn ray_files_round_trip_and_corruption_is_rejected() {
    let s = scene();
    let rays = RaySet::generate(&s, &median_tree(&s, 4), &params(RayKind::Diffuse)).unwrap();
    let bytes = rays.to_bytes();
    let back = RaySet::from_bytes(&bytes, "x.rays").unwrap();
    assert_eq!(back, rays);
    assert_eq!(back.to_bytes(), bytes);
    let dir = std::env::temp_dir().join(format!("bvhq-trace-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("r.rays");
    rays.write(&path).unwrap();
    assert_eq!(RaySet::read(&path).unwrap(), rays);
    std::fs::remove_dir_all(&dir).ok();

    let err = |b: &[u8]| RaySet::from_bytes(b, "x.rays").unwrap_err().to_string();
    assert!(err(&bytes[..bytes.len() - 5]).contains("truncated"));
    assert!(err(&bytes[..10]).contains("truncated"));
    let mut flipped = bytes.clone();
    let k = bytes.len() - 100;
    flipped[k] ^= 1;
    assert!(err(&flipped).contains("checksum"));
    let mut v2 = bytes.clone();
    v2[8] = 2;
    assert!(err(&v2).contains("version 2"));
    let mut magic = bytes.clone();
    magic[0] = b'X';
    assert!(err(&magic).contains("magic"));
    // A NaN and a zero direction, correctly checksummed, are still rejected.
    let body = bytes.len() - 16 - rays.len() * RAY_BYTES;
    let mut nan = bytes.clone();
    nan[body + 12..body + 16].copy_from_slice(&f32::NAN.to_le_bytes());
    assert!(err(&reseal(nan)).contains("ray 0"));
    let mut zero = bytes.clone();
    let r1 = body + RAY_BYTES;
    for k in 0..3 {
        zero[r1 + 12 + 4 * k..r1 + 16 + 4 * k].copy_from_slice(&0f32.to_le_bytes());
    }
    let e = err(&reseal(zero));
    assert!(e.contains("ray 1") && e.contains("zero length"), "{e}");
    // Rays for another scene.
    let other = testing::icosphere(1);
    assert!(rays.check_scene(&other, "x.rays").is_err());
    assert!(rays.check_scene(&s, "x.rays").is_ok());
}
