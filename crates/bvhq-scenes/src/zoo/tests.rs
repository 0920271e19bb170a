//! Tests of the zoo: every kind deterministic, near its budget, well-formed, with viewpoints that
//! stand in free space and look at geometry (checked by brute-force ray casting).

use super::*;
use glam::DVec3;

/// Möller–Trumbore in f64: the ray parameter of the hit, if any, with t > `t_min`.
fn ray_triangle(o: DVec3, d: DVec3, [a, b, c]: [DVec3; 3], t_min: f64) -> Option<f64> {
    let (e1, e2) = (b - a, c - a);
    let p = d.cross(e2);
    let det = e1.dot(p);
    if det.abs() < 1e-14 {
        return None;
    }
    let inv = 1.0 / det;
    let s = o - a;
    let u = s.dot(p) * inv;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let q = s.cross(e1);
    let v = d.dot(q) * inv;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = e2.dot(q) * inv;
    (t > t_min).then_some(t)
}

fn first_hit(scene: &Scene, o: Vec3, d: Vec3) -> Option<f64> {
    let (o, d) = (o.as_dvec3(), d.as_dvec3().normalize());
    (0..scene.triangle_count())
        .filter_map(|t| ray_triangle(o, d, scene.triangle(t).map(|v| v.as_dvec3()), 1e-9))
        .min_by(f64::total_cmp)
}

/// Distance from `p` to triangle `abc` (closest point by Voronoi regions, Ericson §5.1.5).
fn point_triangle_distance(p: DVec3, [a, b, c]: [DVec3; 3]) -> f64 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return (p - a).length();
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return (p - b).length();
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return (p - (a + ab * (d1 / (d1 - d3)))).length();
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return (p - c).length();
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return (p - (a + ac * (d2 / (d2 - d6)))).length();
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        return (p - (b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6))))).length();
    }
    let denom = 1.0 / (va + vb + vc);
    (p - (a + ab * (vb * denom) + ac * (vc * denom))).length()
}

fn clearance(scene: &Scene, p: Vec3) -> f64 {
    (0..scene.triangle_count())
        .map(|t| point_triangle_distance(p.as_dvec3(), scene.triangle(t).map(|v| v.as_dvec3())))
        .fold(f64::INFINITY, f64::min)
}

/// Every property the zoo promises, for one kind at one budget.
fn check_kind(kind: &str, budget: usize) {
    let scene = generate(kind, budget, 1).unwrap();
    let again = generate(kind, budget, 1).unwrap();
    assert_eq!(scene.hash(), again.hash(), "{kind}: not deterministic");
    assert_eq!(scene.viewpoints, again.viewpoints, "{kind}: viewpoints not deterministic");
    let other = generate(kind, budget, 2).unwrap();
    assert_ne!(scene.hash(), other.hash(), "{kind}: the seed changes nothing");
    assert_eq!(scene.source, format!("zoo:{kind}:{budget}:1"));

    for s in [&scene, &other] {
        let n = s.triangle_count() as f64;
        let off = (n - budget as f64).abs() / budget as f64;
        assert!(off <= 0.03, "{kind}: {n} triangles for budget {budget} ({:.1}% off)", off * 100.0);
        assert!(s.positions.iter().all(|p| p.is_finite()), "{kind}: non-finite vertex");
        let area = s.total_area();
        assert!(area.is_finite() && area > 0.0, "{kind}: total area {area}");
        let degenerate = s.degenerate_count();
        assert!(degenerate * 1000 <= s.triangle_count(), "{kind}: {degenerate} degenerate triangles");
    }

    let (_, setting) = builder(kind).unwrap();
    let bounds = scene.bounds();
    let size = bounds.extent().length() as f64;
    let views = &scene.viewpoints;
    assert!((2..=8).contains(&views.len()), "{kind}: {} viewpoints", views.len());
    let mut names: Vec<&str> = views.iter().map(|v| v.name.as_str()).collect();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), views.len(), "{kind}: viewpoint names not distinct");
    let mut outside = 0;
    for v in views {
        let dir = v.target - v.eye;
        assert!(dir.length() > 0.0 && v.eye.is_finite() && v.target.is_finite(), "{kind}/{}", v.name);
        assert!(dir.normalize().dot(v.up).abs() < 1e-4 && (v.up.length() - 1.0).abs() < 1e-4, "{kind}/{}", v.name);
        assert!(v.fov_y_deg > 10.0 && v.fov_y_deg < 120.0, "{kind}/{}", v.name);
        let inside = bounds.contains_point(v.eye);
        outside += usize::from(!inside);
        if setting == Setting::Inside && !v.name.starts_with("aerial") {
            assert!(inside, "{kind}/{}: eye {} outside the scene bounds {:?}", v.name, v.eye, bounds);
        }
        if inside {
            let c = clearance(&scene, v.eye);
            assert!(c >= 0.2, "{kind}/{}: eye {} only {c:.3} m from geometry", v.name, v.eye);
        }
        let hit = first_hit(&scene, v.eye, dir);
        let Some(t) = hit else { panic!("{kind}/{}: the view ray from {} hits nothing", v.name, v.eye) };
        assert!(t > 0.2 && t < 2.0 * size, "{kind}/{}: first hit at {t}", v.name);
    }
    if setting == Setting::Outside {
        assert!(outside >= 2, "{kind}: object views should stand outside the bounds");
    }
}

macro_rules! kind_tests {
    ($($name:ident),*) => {$(
        #[test]
        fn $name() {
            check_kind(stringify!($name), 10_000);
            let n = generate(stringify!($name), 37_000, 5).unwrap().triangle_count() as f64;
            assert!((n / 37_000.0 - 1.0).abs() <= 0.03, "{}: {n} for 37000", stringify!($name));
        }
    )*};
}

kind_tests!(scanned, atrium, city, hair, vegetation, sizes, plant, car, mixed, conference, bar, soda);

#[test]
fn counts_land_near_the_budget_across_budgets() {
    for k in kinds() {
        for budget in [12_000, 19_000, 28_000, 61_000] {
            let n = generate(k.name, budget, 3).unwrap().triangle_count() as f64;
            let off = n / budget as f64 - 1.0;
            assert!(off.abs() <= 0.03, "{}: {n} triangles for budget {budget}", k.name);
        }
    }
}

#[test]
fn the_thread_count_does_not_change_the_scene() {
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let three = rayon::ThreadPoolBuilder::new().num_threads(3).build().unwrap();
    for kind in ["scanned", "car", "sizes"] {
        let a = one.install(|| generate(kind, 20_000, 4).unwrap());
        let b = three.install(|| generate(kind, 20_000, 4).unwrap());
        assert_eq!(a.hash(), b.hash(), "{kind}");
    }
}

#[test]
fn every_kind_has_a_test_builder_and_a_moderate_default() {
    assert!(kinds().len() >= 10);
    let mut names: Vec<&str> = kinds().iter().map(|k| k.name).collect();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), kinds().len());
    for k in kinds() {
        assert!(builder(k.name).is_some(), "{}", k.name);
        assert!((100_000..=300_000).contains(&k.default_budget), "{}", k.name);
        assert!(!k.family.is_empty() && !k.summary.is_empty());
    }
}

#[test]
fn parse_spec_cases() {
    let s = parse_spec("zoo:city").unwrap().unwrap();
    assert_eq!(s, ZooSpec { kind: "city".into(), budget: 250_000, seed: 1 });
    let s = parse_spec("zoo:hair:20000").unwrap().unwrap();
    assert_eq!((s.budget, s.seed), (20_000, 1));
    let s = parse_spec("zoo:hair:2M:7").unwrap().unwrap();
    assert_eq!((s.kind.as_str(), s.budget, s.seed), ("hair", 2_000_000, 7));
    assert_eq!(parse_spec("zoo:car:150k").unwrap().unwrap().budget, 150_000);
    assert_eq!(parse_spec("zoo:car:1_000_000").unwrap().unwrap().budget, 1_000_000);
    let s = parse_spec("atrium").unwrap().unwrap();
    assert_eq!((s.kind.as_str(), s.budget, s.seed), ("atrium", 200_000, 1));

    for not_zoo in ["scenes/city.ply", "city.obj", "./atrium", "/tmp/x.glb", "cityscape", ""] {
        assert!(parse_spec(not_zoo).unwrap().is_none(), "{not_zoo}");
    }
    let e = parse_spec("zoo:castle").unwrap_err();
    assert!(e.message.contains("castle") && e.message.contains("scanned") && e.message.contains("soda"), "{e}");
    for (bad, place) in [
        ("zoo:city:lots", "budget"),
        ("zoo:city:", "budget"),
        ("zoo:city:-5", "budget"),
        ("zoo:city:10K:x", "seed"),
        ("zoo:city:99999999999999999999999", "budget"),
    ] {
        let e = parse_spec(bad).unwrap_err();
        assert_eq!(e.place.as_deref(), Some(place), "{bad}: {e}");
        assert!(e.message.contains("city"), "{bad}: the error should list the kinds: {e}");
    }
    assert!(parse_spec("zoo:city:1:2:3").is_err());
    assert_eq!(parse_spec("zoo:city:10").unwrap_err().place.as_deref(), Some("budget"));
}

#[test]
fn absurd_budgets_and_unknown_kinds_are_rejected() {
    for b in [0, 99, MIN_BUDGET - 1, MAX_BUDGET + 1, usize::MAX] {
        let e = generate("scanned", b, 1).unwrap_err();
        assert_eq!(e.place.as_deref(), Some("budget"), "{b}: {e}");
        assert!(e.message.contains("budget"));
    }
    let e = generate("nope", 10_000, 1).unwrap_err();
    assert!(e.message.contains("kinds: scanned"), "{e}");
    let s = generate("scanned", MIN_BUDGET, 1).unwrap();
    assert!(s.triangle_count() <= 2 * MIN_BUDGET);
}

#[test]
fn names_are_short_and_distinct_per_spec() {
    assert_eq!(generate("scanned", 200_000, 1).unwrap().name, "scanned");
    assert_eq!(generate("scanned", 5_000, 1).unwrap().name, "scanned-5000");
    assert_eq!(generate("scanned", 5_000, 3).unwrap().name, "scanned-5000-s3");
}

/// The median wall time of three generations, and the scene.
fn timed(kind: &str, budget: usize) -> (f64, Scene) {
    let mut times = Vec::new();
    let mut scene = None;
    for _ in 0..3 {
        let t0 = std::time::Instant::now();
        scene = Some(generate(kind, budget, 1).unwrap());
        times.push(t0.elapsed().as_secs_f64());
    }
    times.sort_by(f64::total_cmp);
    (times[1], scene.unwrap())
}

/// `cargo test --release -p bvhq-scenes -- --ignored --nocapture zoo_timings`: every kind at its
/// default budget and at 1M triangles, and a few at 5M, with the median generation time of three.
#[test]
#[ignore]
fn zoo_timings() {
    println!("{:<12} {:>10} {:>10} {:>10} {:>6}", "kind", "default", "1M tris", "1M secs", "views");
    for k in kinds() {
        let d = generate(k.name, k.default_budget, 1).unwrap();
        let (secs, m) = timed(k.name, 1_000_000);
        let (n, views) = (m.triangle_count(), d.viewpoints.len());
        println!("{:<12} {:>10} {:>10} {:>10.3} {:>6}", k.name, d.triangle_count(), n, secs, views);
    }
    for kind in ["scanned", "city", "hair", "vegetation"] {
        let (secs, s) = timed(kind, 5_000_000);
        let n = s.triangle_count() as f64;
        println!("5M {kind}: {n} triangles in {secs:.3} s (median of 3)");
        assert!((n / 5e6 - 1.0).abs() <= 0.03);
    }
}
