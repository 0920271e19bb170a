//! Ray generation and the `.rays` file: determinism, independence of the tree, round trips,
//! rejection of corrupt files; the generator refuses to emit rays or headers other commands
//! would reject; mutation tests of the ray and hit readers.

mod common;

use bvhq_core::testing::mutate::{
    extreme_json, header_len, mutations, reseal, with_header, Mutation, Target, WordAt, EXTREME_JSON,
};
use bvhq_core::{testing, Scene, Vec3, Viewpoint};
use bvhq_trace::{hitfile, rays::RAY_BYTES, OriginOffset, Query, RayKind, RayParams, RaySet, TraceLayout};
use common::*;
use proptest::prelude::*;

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
                assert_ne!(a, c.to_bytes(), "{kind:?}: another seed gives the same rays");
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

/// The error of generating `kind` rays on `scene`, as text.
fn generate_err(scene: &Scene, kind: RayKind) -> String {
    match RaySet::generate(scene, &median_tree(scene, 4), &params(kind)) {
        Ok(r) => panic!("{kind:?}: generated {} rays with header {:?}", r.len(), r.header),
        Err(e) => e.to_string(),
    }
}

fn view(name: &str, eye: Vec3, target: Vec3, up: Vec3) -> Viewpoint {
    Viewpoint { name: name.into(), eye, target, up, fov_y_deg: 45.0 }
}

#[test]
fn generator_refuses_cameras_that_make_nan_rays() {
    let s = scene();
    // `up` parallel to the view direction: the camera basis is NaN
    let parallel =
        s.clone().with_viewpoints(Vec3::Y, vec![view("down", Vec3::new(0.0, 5.0, 0.0), Vec3::ZERO, Vec3::Y)]);
    for kind in [RayKind::Primary, RayKind::Diffuse] {
        let e = generate_err(&parallel, kind);
        assert!(e.contains(&s.source) && e.contains("viewpoint 'down'") && e.contains("parallel"), "{e}");
    }
    // an eye so far away that |target - eye| overflows f32
    let far = s.clone().with_viewpoints(Vec3::Y, vec![view("far", Vec3::new(1e30, 1e30, 1e30), Vec3::ZERO, Vec3::Y)]);
    let e = generate_err(&far, RayKind::Primary);
    assert!(e.contains("viewpoint 'far'"), "{e}");
    // eye at the look-at point, a NaN up
    let same = s.clone().with_viewpoints(Vec3::Y, vec![view("same", Vec3::ONE, Vec3::ONE, Vec3::Y)]);
    assert!(generate_err(&same, RayKind::Primary).contains("viewpoint 'same'"));
    let nan = s.clone().with_viewpoints(Vec3::Y, vec![view("nan", Vec3::ONE, Vec3::ZERO, Vec3::NAN)]);
    assert!(generate_err(&nan, RayKind::Primary).contains("viewpoint 'nan'"));
}

#[test]
fn generator_refuses_non_finite_headers_on_huge_scenes() {
    // a scene near 1e30: the diagonal, and so the default light and AO length, overflow f32
    let p = vec![Vec3::new(-1e30, -1e30, -1e30), Vec3::new(1e30, -1e30, -1e30), Vec3::new(0.0, 1e30, 1e30)];
    let huge = Scene::new("huge", "huge.ply", p, vec![[0, 1, 2]]).unwrap();
    for kind in [RayKind::Primary, RayKind::Shadow, RayKind::Ao] {
        let e = generate_err(&huge, kind);
        assert!(e.starts_with("huge.ply"), "{kind:?}: {e}");
    }
}

#[test]
fn generator_refuses_an_empty_ray_set() {
    // every camera looks away from the sphere: no primary hit, so no secondary rays
    let s = scene();
    let away = s
        .clone()
        .with_viewpoints(Vec3::Y, vec![view("away", Vec3::new(0.0, 0.0, 5.0), Vec3::new(0.0, 0.0, 10.0), Vec3::Y)]);
    for kind in [RayKind::Diffuse, RayKind::Shadow, RayKind::Ao] {
        let e = generate_err(&away, kind);
        assert!(e.contains(&s.source) && e.contains("no ") && e.contains("away"), "{kind:?}: {e}");
    }
    // primary rays exist even when they all miss
    assert_eq!(RaySet::generate(&away, &median_tree(&away, 4), &params(RayKind::Primary)).unwrap().len(), 24 * 16);
}

#[test]
fn generated_sets_always_read_back() {
    let s = testing::awkward_soup(60, 5);
    for kind in [RayKind::Primary, RayKind::Diffuse, RayKind::Shadow, RayKind::Ao] {
        let r = RaySet::generate(&s, &median_tree(&s, 4), &params(kind)).unwrap();
        assert_eq!(RaySet::from_bytes(&r.to_bytes(), "g.rays").unwrap(), r, "{kind:?}");
    }
}

// ---------------------------------------------------------------------------------------------
// Mutation tests of the ray and hit readers: every mutated file is either read back as a valid
// set or refused with an error naming the file; never a panic and never a huge allocation
// (the counts in the header are checked against the file length first).

fn hit_bytes() -> (RaySet, Vec<u8>) {
    let s = scene();
    let bvh = median_tree(&s, 4);
    let rays = RaySet::generate(&s, &bvh, &RayParams { width: 6, height: 4, ..params(RayKind::Primary) }).unwrap();
    let layout = TraceLayout::from_bvh(&bvh, &s).unwrap();
    let hits = bvhq_trace::trace_scalar(&layout, &rays, false).hits;
    let bytes = hitfile::to_bytes(&rays, &hits, serde_json::json!({"tree": "t.bvhq"}));
    (rays, bytes)
}

fn small_rays() -> Vec<u8> {
    let s = scene();
    RaySet::generate(&s, &median_tree(&s, 4), &RayParams { width: 4, height: 3, ..params(RayKind::Diffuse) })
        .unwrap()
        .to_bytes()
}

const EXTREME_U32: [u32; 6] = [0, 1, u32::MAX, 0x8000_0000, 0x7fc0_0000, 0x7f80_0000];
/// The shared extreme header values, a number beyond f32 and an array where a number belongs.
fn extreme_value(v: usize) -> serde_json::Value {
    match v.checked_sub(EXTREME_JSON) {
        None => extreme_json(v),
        Some(0) => serde_json::json!(1e300),
        Some(_) => serde_json::json!([1, 2]),
    }
}

const RAY_FIELDS: [&str; 8] = ["rays", "light", "ao_length", "kind", "query", "format", "viewpoints", "scene_hash"];
const HIT_FIELDS: [&str; 8] = ["rays", "format", "kind", "query", "scene_hash", "extra", "rays", "rays"];

/// Sealed and word edits land anywhere before the checksum, words at any byte.
fn apply(bytes: &[u8], m: &Mutation, fields: &[&str; 8]) -> Vec<u8> {
    let header = |h: &mut serde_json::Value, field: usize, value: usize| h[fields[field]] = extreme_value(value);
    m.apply(bytes, &Target { body: 0, words: WordAt::Anywhere, fill: 0xa5, header: &header })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn mutated_ray_files_are_read_or_refused_naming_the_file(m in mutations(&EXTREME_U32, 8, EXTREME_JSON + 2)) {
        let bytes = small_rays();
        let b = apply(&bytes, &m, &RAY_FIELDS);
        match RaySet::from_bytes(&b, "m.rays") {
            Ok(r) => {
                prop_assert!(r.rays.iter().all(|x| x.problem().is_none()));
                prop_assert_eq!(r.len() as u64, r.header.rays);
                prop_assert!(r.header.light.iter().all(|c| c.is_finite()) && r.header.ao_length.is_finite());
            }
            Err(e) => prop_assert!(e.to_string().starts_with("m.rays: "), "{}", e),
        }
    }

    #[test]
    fn mutated_hit_files_are_read_or_refused_naming_the_file(m in mutations(&EXTREME_U32, 8, EXTREME_JSON + 2)) {
        let (rays, bytes) = hit_bytes();
        let b = apply(&bytes, &m, &HIT_FIELDS);
        match hitfile::from_bytes(&b, "m.hits") {
            Ok((header, hits)) => {
                prop_assert_eq!(header["rays"].as_u64(), Some(hits.len() as u64));
                prop_assert!(hits.iter().all(|h| !h.t.is_nan() && h.t >= 0.0));
                prop_assert!(hits.len() <= rays.len());
            }
            Err(e) => prop_assert!(e.to_string().starts_with("m.hits: "), "{}", e),
        }
    }
}

#[test]
fn hit_files_round_trip_and_refuse_crafted_headers() {
    let (rays, bytes) = hit_bytes();
    let (header, hits) = hitfile::from_bytes(&bytes, "h.hits").unwrap();
    assert_eq!(hits.len(), rays.len());
    assert_eq!(header["format"], "bvhq-hits");
    let err = |b: &[u8]| hitfile::from_bytes(b, "h.hits").unwrap_err().to_string();
    let e = err(&with_header(&bytes, |h| h["rays"] = serde_json::json!(u64::MAX)));
    assert!(e.starts_with("h.hits: byte") && e.contains("rays"), "{e}");
    let e = err(&with_header(&bytes, |h| h["rays"] = serde_json::Value::Null));
    assert!(e.starts_with("h.hits: byte 16") && e.contains("rays"), "{e}");
    let e = err(&with_header(&bytes, |h| h["format"] = serde_json::json!("bvhq-rays")));
    assert!(e.contains("format"), "{e}");
    // a NaN distance, correctly checksummed
    let hlen = header_len(&bytes);
    let mut nan = bytes.clone();
    nan[16 + hlen..16 + hlen + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let e = err(&reseal(nan));
    assert!(e.contains("hit 0"), "{e}");
}
