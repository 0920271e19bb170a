//! The GPU kernels' code on the host: `scripts/gpu_build.sh host` builds libbvhq_gpu_host.so
//! (the kernels' traversal and triangle code with a one-lane warp) and
//! libbvhq_gpu_host_warp32.so (the same code with 32-lane warps emulated in lockstep on the
//! CPU); both are loaded through [`GpuLibrary`] and must give the scalar kernel's hits ray by
//! ray (closest: the same triangle and the same t bits; any: the same occlusion decision), for
//! both modes, both variants and both queries, on generated scenes and several trees; their
//! counters equal the scalar kernel's for while-while and are checked against it otherwise.
//! A failed build fails the tests.

mod common;

use bvhq_core::{testing, Scene, Vec3};
use bvhq_trace::gpu::{GpuError, GpuLibrary, GpuMode, GpuParams, GpuVariant};
use bvhq_trace::{scalar::trace_rays, Hit, Query, Ray, RayCounters, TraceLayout};
use common::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// Builds the host libraries once per test run (into this test's temporary directory).
fn host_libs() -> &'static (PathBuf, PathBuf) {
    static LIBS: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    LIBS.get_or_init(|| {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
        let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("gpu-host");
        let o = std::process::Command::new("bash")
            .arg(root.join("scripts/gpu_build.sh"))
            .arg("host")
            .arg(&out)
            .output()
            .expect("cannot run scripts/gpu_build.sh");
        assert!(
            o.status.success(),
            "scripts/gpu_build.sh host failed:\n{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        );
        (out.join("libbvhq_gpu_host.so"), out.join("libbvhq_gpu_host_warp32.so"))
    })
}

fn one_lane() -> GpuLibrary {
    GpuLibrary::load(&host_libs().0).expect("load libbvhq_gpu_host.so")
}

fn warp32() -> GpuLibrary {
    GpuLibrary::load(&host_libs().1).expect("load libbvhq_gpu_host_warp32.so")
}

fn params(mode: GpuMode, variant: GpuVariant, query: Query) -> GpuParams {
    GpuParams { mode, variant, query, warmup: 0, repetitions: 1, block_size: 0, counters: true }
}

const MODES: [GpuMode; 2] = [GpuMode::Simd, GpuMode::Scalar];
const VARIANTS: [GpuVariant; 2] = [GpuVariant::WhileWhile, GpuVariant::Speculative];

#[test]
fn device_info_says_emulation() {
    for lib in [one_lane(), warp32()] {
        let d = lib.device().unwrap();
        assert!(d.is_emulation, "{d:?}");
        assert!(d.name.contains("host emulation"), "{d:?}");
        assert!(lib.path().file_name().unwrap().to_str().unwrap().starts_with("libbvhq_gpu_host"));
    }
}

fn tri_scene(p: Vec<Vec3>, idx: Vec<[u32; 3]>, name: &str) -> Scene {
    Scene::new(name, "<test>", p, idx).unwrap()
}

/// One triangle in z = 0; a ray straight down onto (0.25, 0.25) from z = 2 hits at t = 2
/// exactly; one onto (0.75, 0.75) misses (t stays t_max); a ray with t_max 1.5 misses, one with
/// t_min 2.5 misses, one with t_max exactly 2 hits.
#[test]
fn hand_worked_single_triangle() {
    let scene = tri_scene(
        vec![Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0)],
        vec![[0, 1, 2]],
        "one-triangle",
    );
    let down = [0.0, 0.0, -1.0];
    let rays = vec![
        Ray { org: [0.25, 0.25, 2.0], dir: down, t_min: 0.0, t_max: f32::INFINITY },
        Ray { org: [0.75, 0.75, 2.0], dir: down, t_min: 0.0, t_max: f32::INFINITY },
        Ray { org: [0.25, 0.25, 2.0], dir: down, t_min: 0.0, t_max: 1.5 },
        Ray { org: [0.25, 0.25, 2.0], dir: down, t_min: 2.5, t_max: 10.0 },
        Ray { org: [0.25, 0.25, 2.0], dir: down, t_min: 0.0, t_max: 2.0 },
        Ray { org: [0.25, 0.25, -3.0], dir: [0.0, 0.0, 1.0], t_min: 0.0, t_max: f32::INFINITY },
    ];
    let expect = [
        Hit { t: 2.0, tri: 0 },
        Hit { t: f32::INFINITY, tri: Hit::NONE },
        Hit { t: 1.5, tri: Hit::NONE },
        Hit { t: 10.0, tri: Hit::NONE },
        Hit { t: 2.0, tri: 0 },
        Hit { t: 3.0, tri: 0 },
    ];
    for bvh in [single_leaf(&scene), median_tree(&scene, 1)] {
        let layout = TraceLayout::from_bvh(&bvh, &scene).unwrap();
        for lib in [one_lane(), warp32()] {
            for mode in MODES {
                for variant in VARIANTS {
                    for query in [Query::Closest, Query::Any] {
                        let run = lib.trace(&layout, &rays, &params(mode, variant, query)).unwrap();
                        assert_eq!(run.hits, expect, "{mode:?} {variant:?} {query:?}");
                        assert_eq!(run.times_ms.len(), 1);
                        let c = run.counters.unwrap();
                        assert_eq!(c[0], RayCounters { inner: 0, leaves: 1, tris: 1 });
                        let stats = run.stats.unwrap();
                        assert_eq!(stats.rays_per_launch, rays.len() as u32);
                        assert!(stats.warp_steps >= 1 && stats.active_lane_steps >= 1);
                    }
                }
            }
        }
    }
}

/// The kernel tests' scenes and the face-plane scene.
fn gpu_scenes() -> Vec<Scene> {
    let mut s = scenes();
    s.push(edges_in_planes());
    s
}

/// Rays with a zero direction component lying exactly in box face planes (x = k, +0 and −0),
/// rays from points on triangles (they may hit their own triangle at t = 0), rays grazing
/// triangle corners, and the common random rays (duplicates and coincident triangles of the
/// awkward soup give exact ties).
fn rays_for(scene: &Scene, seed: u64) -> Vec<Ray> {
    let mut rays = random_rays(scene, 300, seed);
    for k in 0..8 {
        for zero in [0.0f32, -0.0] {
            for (y, dy) in [(0.5f32, 0.0f32), (0.25, 0.1), (0.75, -0.1)] {
                rays.push(Ray { org: [k as f32, y, 5.0], dir: [zero, dy, -1.0], t_min: 0.0, t_max: f32::INFINITY });
            }
        }
    }
    let mut rng = bvhq_core::rng::Rng::new(seed ^ 0x5a);
    let n = scene.triangle_count() as u64;
    let dir = |rng: &mut bvhq_core::rng::Rng| Vec3::new(rng.f32() - 0.5, rng.f32() - 0.5, rng.f32() - 0.5);
    // In a face plane of a triangle's box (a leaf box of the one-triangle trees) on each
    // axis: the direction's component on that axis is +0 or −0, so the slab distances on it
    // are NaN (0·∞) and must lose every max / min.
    for i in 0..60 {
        let b = scene.triangle_bounds(rng.below(n) as usize);
        let axis = i % 3;
        let mut org = b.center();
        org[axis] = if i % 2 == 0 { b.min[axis] } else { b.max[axis] };
        let mut d = dir(&mut rng);
        d[axis] = if (i / 3) % 2 == 0 { 0.0 } else { -0.0 };
        org -= d * (2.0 * b.extent().length());
        if d.length_squared() > 0.0 {
            rays.push(Ray::new(org, d, 0.0, f32::INFINITY));
        }
    }
    for i in 0..60 {
        let [a, b, c] = scene.triangle(rng.below(n) as usize);
        let d = dir(&mut rng);
        if d.length_squared() == 0.0 {
            continue;
        }
        if i % 2 == 0 {
            let (u, v) = (rng.f32() * 0.5, rng.f32() * 0.5);
            rays.push(Ray::new(a + (b - a) * u + (c - a) * v, d.normalize(), 0.0, f32::INFINITY));
        } else {
            let org = a + d * scene.bounds().extent().length();
            let to = a - org;
            if to.length_squared() > 0.0 {
                rays.push(Ray::new(org, to.normalize(), 0.0, if i % 4 == 1 { 1e30 } else { f32::INFINITY }));
            }
        }
    }
    rays
}

fn leaf_count(layout: &TraceLayout) -> u32 {
    let inner_leaves: u32 =
        layout.nodes.iter().map(|n| (0..2).filter(|&c| n.child_ref(c).is_leaf()).count() as u32).sum();
    inner_leaves + layout.root.is_leaf() as u32
}

/// Checks one run against the scalar kernel; returns the number of rays whose counters
/// differ from the scalar kernel's.
#[allow(clippy::too_many_arguments)]
fn check_run(
    what: &str,
    layout: &TraceLayout,
    rays: &[Ray],
    query: Query,
    variant: GpuVariant,
    reference: &[Hit],
    ref_counters: &[RayCounters],
    run: &bvhq_trace::GpuRun,
    lanes: u32,
    mode: GpuMode,
) -> usize {
    assert_eq!(run.hits.len(), rays.len(), "{what}");
    for (i, (g, r)) in run.hits.iter().zip(reference).enumerate() {
        match query {
            Query::Closest => {
                assert_eq!((g.tri, g.t.to_bits()), (r.tri, r.t.to_bits()), "{what}: ray {i} {:?}", rays[i]);
            }
            Query::Any => {
                assert_eq!(g.is_hit(), r.is_hit(), "{what}: any-hit ray {i} {:?}", rays[i]);
                if g.is_hit() {
                    assert!(g.t >= rays[i].t_min && g.t <= rays[i].t_max, "{what}: ray {i} t {}", g.t);
                } else {
                    assert_eq!(g.t.to_bits(), rays[i].t_max.to_bits(), "{what}: ray {i}");
                }
            }
        }
    }
    let counters = run.counters.as_ref().expect("counters were asked for");
    let (leaves, inner) = (leaf_count(layout), layout.nodes.len() as u32);
    let mut differ = 0;
    for (i, (c, r)) in counters.iter().zip(ref_counters).enumerate() {
        if variant == GpuVariant::WhileWhile {
            assert_eq!(c, r, "{what}: while-while counters of ray {i} differ from the scalar kernel's");
        }
        differ += (c != r) as usize;
        assert!(c.inner <= inner && c.leaves <= leaves && c.tris <= layout.tris.len() as u32, "{what}: ray {i} {c:?}");
        assert!(c.tris >= c.leaves, "{what}: ray {i} {c:?} (no leaf is empty)");
        if run.hits[i].is_hit() {
            assert!(c.leaves >= 1 && c.tris >= 1, "{what}: ray {i} hits with {c:?}");
            assert!(layout.root.is_leaf() || c.inner >= 1, "{what}: ray {i} hits with {c:?}");
        }
        if query == Query::Closest && variant == GpuVariant::Speculative {
            // Speculation tests a parked leaf only after traversing on with the old hit
            // distance: it never culls more than the scalar kernel.
            assert!(c.tris >= r.tris && c.leaves >= r.leaves, "{what}: ray {i} {c:?} vs scalar {r:?}");
        }
    }
    let stats = run.stats.expect("stats were asked for");
    assert_eq!(stats.rays_per_launch, rays.len() as u32, "{what}");
    let work: u64 = counters.iter().map(|c| c.inner as u64 + c.tris as u64).sum();
    assert!(stats.active_lane_steps <= work, "{what}: {stats:?}, {work} node and triangle tests");
    assert!(stats.active_lane_steps <= 32 * stats.warp_steps, "{what}: {stats:?}");
    if lanes == 1 || mode == GpuMode::Scalar {
        // One lane: every step is one node or one triangle of that lane.
        assert_eq!(stats.active_lane_steps, work, "{what}: {stats:?}");
        assert!(stats.active_lane_fraction() <= 1.0 / 32.0 + 1e-12, "{what}: {stats:?}");
    } else {
        assert!(stats.warp_steps * 32 >= work, "{what}: {stats:?}");
        assert!(stats.warp_steps < work, "{what}: 32 lanes took as many steps as one: {stats:?}");
        assert!(stats.active_lane_fraction() > 1.0 / 32.0, "{what}: {stats:?}");
    }
    differ
}

fn hits_equal_the_scalar_kernel(lib: &GpuLibrary, lanes: u32) {
    let mut spec_differ = 0;
    let mut checked = 0;
    for (si, scene) in gpu_scenes().into_iter().enumerate() {
        let rays = rays_for(&scene, 21 + si as u64);
        let mut trees = vec![median_tree(&scene, 1), median_tree(&scene, 4), random_tree(&scene, 3, 7)];
        trees.push(single_leaf(&scene));
        for name in ["sweep_sah", "binned_sah", "lbvh"] {
            if let Ok(b) = bvhq_build::make_builder(name, &[]) {
                trees.push(b.build(&scene).unwrap_or_else(|e| panic!("{name} on {}: {e}", scene.name)));
            }
        }
        assert!(trees.len() >= 6, "too few builders in the registry");
        for bvh in &trees {
            let layout = TraceLayout::from_bvh(bvh, &scene).unwrap();
            for query in [Query::Closest, Query::Any] {
                let reference = trace_rays(&layout, &rays, query, true);
                let ref_counters = reference.counters.unwrap();
                if query == Query::Closest {
                    let hit = reference.hits.iter().filter(|h| h.is_hit()).count();
                    assert!(hit > rays.len() / 4, "{}: too few hits ({hit}) to test", scene.name);
                }
                for mode in MODES {
                    for variant in VARIANTS {
                        let what = format!(
                            "{} / {} / {query:?} / {mode:?} / {variant:?} / {lanes} lanes",
                            scene.name, bvh.info.builder
                        );
                        let run = lib.trace(&layout, &rays, &params(mode, variant, query)).unwrap();
                        let d = check_run(
                            &what,
                            &layout,
                            &rays,
                            query,
                            variant,
                            &reference.hits,
                            &ref_counters,
                            &run,
                            lanes,
                            mode,
                        );
                        if variant == GpuVariant::Speculative {
                            spec_differ += d;
                        }
                        // Uncounted: the same hits.
                        let plain =
                            GpuParams { counters: false, repetitions: 2, warmup: 1, ..params(mode, variant, query) };
                        let run2 = lib.trace(&layout, &rays, &plain).unwrap();
                        assert_eq!(run2.times_ms.len(), 2);
                        assert!(run2.counters.is_none() && run2.stats.is_none());
                        if query == Query::Closest {
                            assert_eq!(run2.hits, run.hits, "{what}: uncounted");
                        }
                        checked += rays.len();
                    }
                }
            }
        }
    }
    println!("{checked} rays checked; speculative counters differ from the scalar kernel's on {spec_differ}");
    if lanes == 32 {
        assert!(spec_differ > 0, "32-lane speculation never changed a counter: is it running?");
    }
}

#[test]
fn one_lane_hits_equal_the_scalar_kernel() {
    hits_equal_the_scalar_kernel(&one_lane(), 1);
}

#[test]
fn warp32_hits_equal_the_scalar_kernel() {
    hits_equal_the_scalar_kernel(&warp32(), 32);
}

/// More rays than a 32-lane batch holds, not a multiple of 32, and no rays at all.
#[test]
fn ray_counts_that_do_not_fill_a_warp() {
    let scene = testing::random_soup(60, 0.2, 4);
    let bvh = median_tree(&scene, 2);
    let layout = TraceLayout::from_bvh(&bvh, &scene).unwrap();
    let rays = random_rays(&scene, 77, 3);
    let reference = trace_rays(&layout, &rays, Query::Closest, false);
    for lib in [one_lane(), warp32()] {
        for n in [0, 1, 31, 33, rays.len()] {
            let run = lib.trace(&layout, &rays[..n], &GpuParams::default()).unwrap();
            assert_eq!(run.hits, reference.hits[..n], "{n} rays");
            assert_eq!(run.times_ms.len(), 5);
        }
    }
}

#[test]
fn errors_name_their_cause() {
    let missing = Path::new("/nonexistent/dir/libbvhq_gpu.so");
    match GpuLibrary::load(missing) {
        Err(GpuError::NotFound(m)) => assert!(m.contains("/nonexistent/dir/libbvhq_gpu.so"), "{m}"),
        other => panic!("expected NotFound, got {other:?}"),
    }
    // A file that is not a shared library.
    let bogus = Path::new(env!("CARGO_TARGET_TMPDIR")).join("not-a-library.so");
    std::fs::write(&bogus, b"not an ELF file").unwrap();
    match GpuLibrary::load(&bogus) {
        Err(e @ GpuError::Load(_)) => assert!(e.to_string().contains("not-a-library.so"), "{e}"),
        other => panic!("expected Load, got {other:?}"),
    }
    let lib = one_lane();
    let scene = testing::random_soup(20, 0.2, 1);
    let layout = TraceLayout::from_bvh(&median_tree(&scene, 2), &scene).unwrap();
    let rays = random_rays(&scene, 10, 1);
    for (bad, word) in [
        (GpuParams { repetitions: 0, ..GpuParams::default() }, "repetitions"),
        (GpuParams { block_size: 100, ..GpuParams::default() }, "block size"),
        (GpuParams { block_size: 2048, ..GpuParams::default() }, "block size"),
    ] {
        match lib.trace(&layout, &rays, &bad) {
            Err(e @ GpuError::Trace(_)) => assert!(e.to_string().contains(word), "{e}"),
            other => panic!("expected a Trace error for {bad:?}, got {other:?}"),
        }
    }
    let mut empty = layout.clone();
    empty.nodes.clear();
    empty.tris.clear();
    assert!(matches!(lib.trace(&empty, &rays, &GpuParams::default()), Err(GpuError::Trace(_))));
    // A malformed tree is refused by the library (its message comes through).
    let mut broken = layout.clone();
    broken.nodes[0].child[0] = 1_000_000;
    broken.nodes[0].count[0] = 0;
    match lib.trace(&broken, &rays, &GpuParams::default()) {
        Err(GpuError::Trace(m)) => assert!(m.contains("outside the node array"), "{m}"),
        other => panic!("expected a Trace error, got {other:?}"),
    }
    let mut shallow = layout.clone();
    shallow.max_depth = 0;
    match lib.trace(&shallow, &rays, &GpuParams::default()) {
        Err(GpuError::Trace(m)) => assert!(m.contains("stack"), "{m}"),
        other => panic!("expected a stack overflow error, got {other:?}"),
    }
    assert!(GpuError::NotFound("x".into()).to_string().contains("not found"));
    // find() without $BVHQ_GPU_LIB (not set here; setting it would race with other tests)
    // and without a library beside the test executable lists both places.
    let exe_dir = std::env::current_exe().unwrap().parent().unwrap().to_path_buf();
    if std::env::var_os("BVHQ_GPU_LIB").is_none() && !exe_dir.join("libbvhq_gpu.so").exists() {
        match GpuLibrary::find() {
            Err(GpuError::NotFound(m)) => {
                assert!(m.contains("BVHQ_GPU_LIB") && m.contains(&exe_dir.display().to_string()), "{m}")
            }
            other => panic!("expected NotFound, got {other:?}"),
        }
    }
    assert_eq!(bvhq_trace::GpuStats::default().active_lane_fraction(), 0.0);
}
