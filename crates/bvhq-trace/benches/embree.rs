//! bvhq's kernels side by side with Embree 3 (`rtcIntersect1`, `rtcOccluded1`) on the same
//! triangles and the same rays, single thread, in one run: Embree with its default build
//! (BVH8 on AVX2, medium build quality) against bvhq's binary scalar kernel on a `sweep_sah`
//! tree and the wide kernels on that tree collapsed by `bvhq_build::wide` to width 4 (greedy)
//! and width 8 (greedy; the SAH-optimal DP with its default parameters, and with leaves of up to
//! 16 triangles and C_inn = 8; the greedy one also with the prefetch of hit children off), and
//! the trees of the builders in `BVHQ_EMBREE_BUILDERS` (default `sbvh`; empty for none) with
//! that last collapse, and Embree's own BVH8 (its builder through `rtcBuildBVH`) traced by
//! bvhq's 8-wide kernel. The
//! wide kernels write into the caller's hit buffer as Embree does (`trace_wide_into`); the
//! binary kernel's time includes allocating and copying its hits. Counters per ray of the
//! wide trees go to stderr.
//!
//! Before timing, every contender's hits are checked against bvhq's scalar kernel: closest
//! hits must name the same triangle at a distance within 1e-4 (relative), any-hit queries must
//! agree on occlusion. Mismatches are counted and reported, not fatal: Embree's triangle test
//! is not the watertight one, so rays through shared edges or grazing triangles may differ.
//! Timing: 2 warm-up rounds, then interleaved rounds (one run of each contender per round,
//! the order rotated each round), median ns/ray of wall clock and of the thread's CPU time,
//! and each contender's ratio to Embree.
//!
//! Needs `--features embree` (links the system's libembree3; Debian: libembree-dev).
//! Scenes from /work/shared/scenes (or $BVHQ_SHARED/scenes), viewpoints from the `.views.json`
//! beside each; `BVHQ_EMBREE_SCENES=a,b` picks scenes, `BVHQ_EMBREE_ROUNDS=N` the measured
//! rounds (default 9), `BVHQ_EMBREE_RES=WxH` the image size (default 192x144, 1 sample per
//! pixel for every ray kind), `BVHQ_EMBREE_KINDS=primary,diffuse,shadow,ao` the ray kinds.
//!
//! Run: `cargo bench -p bvhq-trace --features embree --bench embree`.

use bvhq_build::wide::{collapse, CollapseKind, CollapseParams};
use bvhq_core::Scene;
use bvhq_trace::scalar::trace_rays;
use bvhq_trace::wide_kernel::{trace_wide_into, trace_wide_with, PREFETCH_DEFAULT};
use bvhq_trace::{machine_info, Hit, Isa, Query, Ray, RayKind, RayParams, RaySet, TraceLayout, WideLayout};
use std::path::PathBuf;
use std::time::Instant;

#[path = "embree_ffi/mod.rs"]
mod ffi;

/// An Embree device and scene holding one triangle mesh, released on drop.
struct Embree {
    device: ffi::RTCDevice,
    scene: ffi::RTCScene,
}

impl Embree {
    /// The scene's triangles in id order (Embree's primID = bvhq's triangle id), built with
    /// Embree's defaults (medium quality); one build thread, so that the build does not crowd
    /// the machine.
    fn new(scene: &Scene) -> Embree {
        // SAFETY: a NUL-terminated configuration string; the device is live for the build.
        unsafe {
            let device = ffi::rtcNewDevice(c"threads=1".as_ptr());
            assert!(!device.is_null(), "rtcNewDevice failed");
            let es = ffi::commit_triangle_scene(device, scene, ffi::RTC_BUILD_QUALITY_MEDIUM);
            Embree { device, scene: es }
        }
    }

    /// Closest hits of `rays` (t = tfar, triangle = primID).
    fn intersect(&self, rays: &[Ray], out: &mut [Hit]) {
        let mut ctx = ffi::init_context();
        for (r, o) in rays.iter().zip(out.iter_mut()) {
            let mut rh = ffi::RTCRayHit {
                ray: ffi::RTCRay {
                    org: r.org,
                    tnear: r.t_min,
                    dir: r.dir,
                    time: 0.0,
                    tfar: r.t_max,
                    mask: u32::MAX,
                    id: 0,
                    flags: 0,
                },
                hit: ffi::RTCHit {
                    Ng: [0.0; 3],
                    u: 0.0,
                    v: 0.0,
                    primID: ffi::RTC_INVALID_GEOMETRY_ID,
                    geomID: ffi::RTC_INVALID_GEOMETRY_ID,
                    instID: [ffi::RTC_INVALID_GEOMETRY_ID],
                },
            };
            // SAFETY: the scene is committed; `ctx` and `rh` are valid, aligned structures.
            unsafe { ffi::rtcIntersect1(self.scene, &mut ctx, &mut rh) };
            *o = if rh.hit.geomID == ffi::RTC_INVALID_GEOMETRY_ID {
                Hit { t: r.t_max, tri: Hit::NONE }
            } else {
                Hit { t: rh.ray.tfar, tri: rh.hit.primID }
            };
        }
    }

    /// Occlusion of `rays`: a hit (triangle 0, t = 0: Embree does not say which) or a miss.
    fn occluded(&self, rays: &[Ray], out: &mut [Hit]) {
        let mut ctx = ffi::init_context();
        for (r, o) in rays.iter().zip(out.iter_mut()) {
            let mut ray = ffi::RTCRay {
                org: r.org,
                tnear: r.t_min,
                dir: r.dir,
                time: 0.0,
                tfar: r.t_max,
                mask: u32::MAX,
                id: 0,
                flags: 0,
            };
            // SAFETY: the scene is committed; `ctx` and `ray` are valid, aligned structures.
            unsafe { ffi::rtcOccluded1(self.scene, &mut ctx, &mut ray) };
            *o =
                if ray.tfar == f32::NEG_INFINITY { Hit { t: 0.0, tri: 0 } } else { Hit { t: r.t_max, tri: Hit::NONE } };
        }
    }
}

impl Drop for Embree {
    fn drop(&mut self) {
        // SAFETY: both handles were made by `new` and are released once.
        unsafe {
            ffi::rtcReleaseScene(self.scene);
            ffi::rtcReleaseDevice(self.device);
        }
    }
}

fn scenes_dir() -> PathBuf {
    match std::env::var("BVHQ_SHARED") {
        Ok(s) => PathBuf::from(s).join("scenes"),
        Err(_) => PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../../../shared/scenes")),
    }
}

/// CPU time of the calling thread (Linux), which excludes time spent waiting for a core.
fn thread_cpu_ns() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes the timespec it is given.
    if unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) } == 0 {
        ts.tv_sec as f64 * 1e9 + ts.tv_nsec as f64
    } else {
        f64::NAN
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    if v.is_empty() {
        f64::NAN
    } else if v.len() % 2 == 1 {
        v[v.len() / 2]
    } else {
        0.5 * (v[v.len() / 2 - 1] + v[v.len() / 2])
    }
}

/// How a contender's hits differ from the reference's.
#[derive(Default, Debug)]
struct Mismatch {
    /// Closest: hit vs miss; any: occluded vs not.
    hit_or_miss: usize,
    /// Closest: another triangle.
    triangle: usize,
    /// Closest: the same triangle at a distance off by more than 1e-4 (relative).
    distance: usize,
}

fn compare(reference: &[Hit], got: &[Hit], query: Query) -> Mismatch {
    let mut m = Mismatch::default();
    for (r, g) in reference.iter().zip(got) {
        if r.is_hit() != g.is_hit() {
            m.hit_or_miss += 1;
        } else if query == Query::Closest && r.is_hit() {
            if r.tri != g.tri {
                m.triangle += 1;
            } else if (r.t - g.t).abs() > 1e-4 * r.t.abs().max(f32::MIN_POSITIVE) {
                m.distance += 1;
            }
        }
    }
    m
}

type Run<'a> = (String, Box<dyn Fn(&mut [Hit]) + 'a>);

fn main() {
    let dir = scenes_dir();
    if !dir.exists() {
        eprintln!("bench embree: {} is absent, skipping", dir.display());
        return;
    }
    let names = std::env::var("BVHQ_EMBREE_SCENES")
        .unwrap_or_else(|_| "tinybvh-bunny,stanford-dragon,bitterli-country-kitchen,obvhs-kitchen".into());
    let rounds: usize = std::env::var("BVHQ_EMBREE_ROUNDS").ok().and_then(|v| v.parse().ok()).unwrap_or(9);
    let (w, h) = std::env::var("BVHQ_EMBREE_RES")
        .ok()
        .and_then(|s| s.split_once('x').and_then(|(a, b)| Some((a.parse().ok()?, b.parse().ok()?))))
        .unwrap_or((192u32, 144u32));
    let kinds: Vec<RayKind> = std::env::var("BVHQ_EMBREE_KINDS")
        .unwrap_or_else(|_| "primary,diffuse,shadow,ao".into())
        .split(',')
        .map(|k| RayKind::parse(k).unwrap_or_else(|| panic!("BVHQ_EMBREE_KINDS: unknown ray kind {k}")))
        .collect();
    let m = machine_info();
    println!(
        "machine: {} ({} logical CPUs, features {:?}), wide ISA {:?}",
        m.cpu,
        m.logical_cpus,
        m.features,
        Isa::best()
    );
    println!("rays: {w}x{h} per viewpoint, 1 sample per pixel; {rounds} measured rounds after 2 warm-up rounds");
    println!();
    println!("| scene | rays | contender | wall ns/ray | cpu ns/ray | ratio to Embree (wall, cpu) | mismatches (hit/miss, triangle, distance) |");
    println!("|---|---|---|---:|---:|---|---|");
    for name in names.split(',') {
        let scene = match bvhq_scenes::load_scene(&dir.join(format!("{name}.ply"))) {
            Ok(s) => s,
            Err(e) => {
                eprintln!("bench embree: cannot load {name}: {e}; skipping");
                continue;
            }
        };
        let t0 = Instant::now();
        let tree = bvhq_build::make_builder("sweep_sah", &[]).and_then(|b| b.build(&scene)).expect("sweep_sah builds");
        let binary = TraceLayout::from_bvh(&tree, &scene).unwrap();
        let mut df = tree.clone();
        df.reorder_depth_first();
        let mut wides = Vec::new();
        // The DP with its defaults (Ylitie et al.'s GPU leaves of at most 3 triangles, the
        // paper's C_inn = 1.2), and with larger leaves and a dearer node visit: on this CPU an
        // 8-wide node visit costs several 4-triangle block tests.
        let dp_cpu = CollapseParams { max_leaf: 16, c_inn: 8.0, ..CollapseParams::new(CollapseKind::Dp, 8) };
        for (name, params) in [
            ("greedy".to_string(), CollapseParams::new(CollapseKind::Greedy, 4)),
            ("greedy".to_string(), CollapseParams::new(CollapseKind::Greedy, 8)),
            ("dp".to_string(), CollapseParams::new(CollapseKind::Dp, 8)),
            (format!("dp_leaf{}_cinn{}", dp_cpu.max_leaf, dp_cpu.c_inn), dp_cpu),
        ] {
            let wide = collapse(&df, &params).expect("collapse");
            wides.push((format!("bvhq_wide{}_{name}", params.width), WideLayout::from_wide(&wide, &scene).unwrap()));
        }
        // Other builders' trees with the CPU-sized DP collapse, beside sweep_sah's.
        let builders = std::env::var("BVHQ_EMBREE_BUILDERS").unwrap_or_else(|_| "sbvh".into());
        for b in builders.split(',').filter(|b| !b.is_empty()) {
            let mut t = bvhq_build::make_builder(b, &[])
                .and_then(|x| x.build(&scene))
                .unwrap_or_else(|e| panic!("BVHQ_EMBREE_BUILDERS: {b}: {e}"));
            t.reorder_depth_first();
            let wide = collapse(&t, &dp_cpu).expect("collapse");
            let label = format!("bvhq_wide8_{b}_dp_leaf{}_cinn{}", dp_cpu.max_leaf, dp_cpu.c_inn);
            wides.push((label, WideLayout::from_wide(&wide, &scene).unwrap()));
        }
        // Embree's own BVH8 (its builder through `rtcBuildBVH`) under bvhq's kernel: is a gap
        // to Embree in the tree or in the kernel?
        let embree_tree = embree_tree::build(&scene);
        embree_tree.validate(&scene).expect("Embree's tree is a valid wide tree");
        wides.push(("bvhq_wide8_on_embree_tree".into(), WideLayout::from_wide(&embree_tree, &scene).unwrap()));
        let t_bvhq = t0.elapsed().as_secs_f64();
        let t0 = Instant::now();
        let embree = Embree::new(&scene);
        let t_embree = t0.elapsed().as_secs_f64();
        eprintln!(
            "{name}: {} triangles; bvhq sweep_sah, {builders} and collapses {t_bvhq:.1} s, Embree build (1 thread) {t_embree:.1} s",
            scene.triangle_count()
        );
        for kind in kinds.iter().copied() {
            let p = RayParams { kind, width: w, height: h, spp: 1, ..RayParams::default() };
            let rays = RaySet::generate(&scene, &tree, &p).unwrap();
            let q = rays.query();
            let rs = &rays.rays;
            let mut runs: Vec<Run> = Vec::new();
            let embree_name = if q == Query::Closest { "embree_intersect1" } else { "embree_occluded1" };
            runs.push((
                embree_name.into(),
                Box::new(
                    |out: &mut [Hit]| {
                        if q == Query::Closest {
                            embree.intersect(rs, out)
                        } else {
                            embree.occluded(rs, out)
                        }
                    },
                ),
            ));
            runs.push((
                "bvhq_scalar_binary".into(),
                Box::new(|out: &mut [Hit]| out.copy_from_slice(&trace_rays(&binary, rs, q, false).hits)),
            ));
            for (wname, layout) in &wides {
                runs.push((
                    wname.clone(),
                    Box::new(move |out: &mut [Hit]| trace_wide_into(layout, rs, q, Isa::best(), PREFETCH_DEFAULT, out)),
                ));
            }
            // The prefetch of hit children off, on the width-8 greedy tree.
            let w8 = &wides[1].1;
            runs.push((
                format!("{}_no_prefetch", wides[1].0),
                Box::new(move |out: &mut [Hit]| trace_wide_into(w8, rs, q, Isa::best(), false, out)),
            ));
            // Checks against bvhq's scalar kernel.
            let reference = trace_rays(&binary, rs, q, false).hits;
            let mut out = vec![Hit { t: 0.0, tri: Hit::NONE }; rs.len()];
            let mut mismatches = Vec::new();
            for (_, f) in &runs {
                f(&mut out);
                mismatches.push(compare(&reference, &out, q));
            }
            // Interleaved timing, order rotated every round.
            let n = rs.len().max(1) as f64;
            let mut wall = vec![Vec::new(); runs.len()];
            let mut cpu = vec![Vec::new(); runs.len()];
            for round in 0..rounds + 2 {
                for k in 0..runs.len() {
                    let i = (k + round) % runs.len();
                    let c0 = thread_cpu_ns();
                    let t = Instant::now();
                    (runs[i].1)(&mut out);
                    let dt = t.elapsed().as_nanos() as f64;
                    let dc = thread_cpu_ns() - c0;
                    std::hint::black_box(&out);
                    if round >= 2 {
                        wall[i].push(dt / n);
                        cpu[i].push(dc / n);
                    }
                }
            }
            let wall: Vec<f64> = wall.iter_mut().map(|v| median(v)).collect();
            let cpu: Vec<f64> = cpu.iter_mut().map(|v| median(v)).collect();
            for i in 0..runs.len() {
                let mm = &mismatches[i];
                println!(
                    "| {name} | {} {} | {} | {:.1} | {:.1} | {:.2}, {:.2} | {}, {}, {} |",
                    rs.len(),
                    kind.name(),
                    runs[i].0,
                    wall[i],
                    cpu[i],
                    wall[i] / wall[0],
                    cpu[i] / cpu[0],
                    mm.hit_or_miss,
                    mm.triangle,
                    mm.distance
                );
            }
            for (wname, layout) in &wides {
                let c = trace_wide_with(layout, rs, q, Isa::best(), true).counters.unwrap();
                let k = c.len().max(1) as f64;
                let s = |f: fn(&bvhq_trace::WideCounters) -> u32| c.iter().map(|x| f(x) as f64).sum::<f64>() / k;
                eprintln!(
                    "   {name} {} {wname}: per ray {:.1} wide nodes, {:.1} boxes, {:.1} leaves, {:.1} triangles",
                    kind.name(),
                    s(|x| x.nodes),
                    s(|x| x.boxes),
                    s(|x| x.leaves),
                    s(|x| x.tris)
                );
            }
        }
    }
}

/// Embree's own 8-wide tree as a bvhq [`WideBvh`]: `rtcBuildBVH` at medium quality with the
/// settings of Embree's BVH8 triangle scene builder (binned SAH, costs counted in blocks of 4
/// triangles, traversal and intersection cost 1, minimum leaf size 4; leaves of at most 32, the
/// most `rtcBuildBVH` takes), its nodes and leaves made by the callbacks below and then copied
/// depth first.
mod embree_tree {
    use super::ffi;
    use bvhq_core::wide::{WideBvh, WideNode, MAX_WIDTH};
    use bvhq_core::{Aabb, BuildInfo, Reference, Scene, Vec3};
    use std::ffi::c_void;

    /// `rtcBuildBVH`'s largest leaf (RTC_BUILD_MAX_PRIMITIVES_PER_LEAF).
    const MAX_LEAF: usize = 32;
    const INNER: u32 = 0;
    const LEAF: u32 = 1;

    /// Both node kinds start with the tag, so a child pointer can be read as either.
    #[repr(C)]
    struct Inner {
        tag: u32,
        count: u32,
        children: [*const u32; MAX_WIDTH],
        bounds: [Aabb; MAX_WIDTH],
    }

    #[repr(C)]
    struct Leaf {
        tag: u32,
        count: u32,
        prims: [u32; MAX_LEAF],
    }

    unsafe extern "C" fn create_node(a: ffi::RTCThreadLocalAllocator, count: u32, _: *mut c_void) -> *mut c_void {
        assert!(count as usize <= MAX_WIDTH, "maxBranchingFactor is {MAX_WIDTH}");
        // SAFETY: Embree's allocator hands out `size_of::<Inner>()` bytes, 16-byte aligned.
        unsafe {
            let p = ffi::rtcThreadLocalAlloc(a, std::mem::size_of::<Inner>(), 16) as *mut Inner;
            p.write(Inner {
                tag: INNER,
                count,
                children: [std::ptr::null(); MAX_WIDTH],
                bounds: [Aabb::EMPTY; MAX_WIDTH],
            });
            p as *mut _
        }
    }

    unsafe extern "C" fn set_children(node: *mut c_void, children: *mut *mut c_void, count: u32, _: *mut c_void) {
        // SAFETY: `node` came from `create_node`; `children` holds `count` ≤ MAX_WIDTH pointers.
        unsafe {
            let n = &mut *(node as *mut Inner);
            n.count = count;
            for (i, c) in n.children[..count as usize].iter_mut().enumerate() {
                *c = *children.add(i) as *const u32;
            }
        }
    }

    unsafe extern "C" fn set_bounds(node: *mut c_void, bounds: *mut *const ffi::RTCBounds, count: u32, _: *mut c_void) {
        // SAFETY: `node` came from `create_node`; `bounds` holds `count` valid pointers.
        unsafe {
            let n = &mut *(node as *mut Inner);
            for (i, nb) in n.bounds[..count as usize].iter_mut().enumerate() {
                let b = &**bounds.add(i);
                *nb = Aabb::new(Vec3::new(b.lower_x, b.lower_y, b.lower_z), Vec3::new(b.upper_x, b.upper_y, b.upper_z));
            }
        }
    }

    unsafe extern "C" fn create_leaf(
        a: ffi::RTCThreadLocalAllocator,
        prims: *const ffi::RTCBuildPrimitive,
        count: usize,
        _: *mut c_void,
    ) -> *mut c_void {
        assert!(count <= MAX_LEAF, "maxLeafSize is {MAX_LEAF}");
        // SAFETY: `prims` holds `count` primitives; the allocation as in `create_node`.
        unsafe {
            let mut leaf = Leaf { tag: LEAF, count: count as u32, prims: [0; MAX_LEAF] };
            for (i, p) in leaf.prims[..count].iter_mut().enumerate() {
                *p = (*prims.add(i)).primID;
            }
            let p = ffi::rtcThreadLocalAlloc(a, std::mem::size_of::<Leaf>(), 16) as *mut Leaf;
            p.write(leaf);
            p as *mut _
        }
    }

    /// Copies the subtree at `p` (box `bounds`) depth first; returns its node index.
    ///
    /// # Safety
    /// `p` is a node made by the callbacks of a live build.
    unsafe fn copy(
        scene: &Scene,
        p: *const u32,
        bounds: Aabb,
        nodes: &mut Vec<WideNode>,
        refs: &mut Vec<Reference>,
    ) -> u32 {
        let at = nodes.len() as u32;
        // SAFETY: the caller's guarantee; the tag says which node it is.
        unsafe {
            if *p == LEAF {
                let leaf = &*(p as *const Leaf);
                let first = refs.len() as u32;
                refs.extend(
                    leaf.prims[..leaf.count as usize]
                        .iter()
                        .map(|&t| Reference { tri: t, bounds: scene.triangle_bounds(t as usize) }),
                );
                nodes.push(WideNode::leaf(bounds, first, leaf.count));
            } else {
                let n = &*(p as *const Inner);
                nodes.push(WideNode::leaf(bounds, 0, 0)); // its place; made inner below
                let kids: Vec<u32> =
                    (0..n.count as usize).map(|i| copy(scene, n.children[i], n.bounds[i], nodes, refs)).collect();
                nodes[at as usize] = WideNode::inner(bounds, &kids);
            }
        }
        at
    }

    /// Builds the tree (one thread).
    pub fn build(scene: &Scene) -> WideBvh {
        let n = scene.triangle_count();
        let mut prims: Vec<ffi::RTCBuildPrimitive> =
            (0..n).map(|i| ffi::RTCBuildPrimitive::new(&scene.triangle_bounds(i), i as u32)).collect();
        // SAFETY: the arguments follow rtcore_builder.h (callbacks of the declared signatures,
        // no splits, so the capacity is the count); the nodes live until `rtcReleaseBVH`, after
        // the copy.
        unsafe {
            let device = ffi::rtcNewDevice(c"threads=1".as_ptr());
            assert!(!device.is_null(), "rtcNewDevice failed");
            let bvh = ffi::rtcNewBVH(device);
            let args = ffi::RTCBuildArguments {
                byteSize: std::mem::size_of::<ffi::RTCBuildArguments>(),
                buildQuality: ffi::RTC_BUILD_QUALITY_MEDIUM,
                buildFlags: ffi::RTC_BUILD_FLAG_NONE,
                maxBranchingFactor: MAX_WIDTH as u32,
                maxDepth: 1024,
                sahBlockSize: 4,
                minLeafSize: 4,
                maxLeafSize: MAX_LEAF as u32,
                traversalCost: 1.0,
                intersectionCost: 1.0,
                bvh,
                primitives: prims.as_mut_ptr(),
                primitiveCount: n,
                primitiveArrayCapacity: n,
                createNode: Some(create_node),
                setNodeChildren: Some(set_children),
                setNodeBounds: Some(set_bounds),
                createLeaf: Some(create_leaf),
                splitPrimitive: None,
                buildProgress: None,
                userPtr: std::ptr::null_mut(),
            };
            let root = ffi::rtcBuildBVH(&args) as *const u32;
            assert!(!root.is_null(), "rtcBuildBVH failed (error {})", ffi::rtcGetDeviceError(device));
            let root_bounds = if *root == LEAF {
                scene.bounds()
            } else {
                let r = &*(root as *const Inner);
                r.bounds[..r.count as usize].iter().fold(Aabb::EMPTY, |a, b| a.union(b))
            };
            let (mut nodes, mut refs) = (Vec::new(), Vec::new());
            copy(scene, root, root_bounds, &mut nodes, &mut refs);
            ffi::rtcReleaseBVH(bvh);
            ffi::rtcReleaseDevice(device);
            let mut info = BuildInfo::manual(scene);
            info.builder = "embree_rtcBuildBVH".into();
            let collapse = serde_json::json!({"collapse": "none", "quality": "medium", "sah_block_size": 4,
                "min_leaf": 4, "max_leaf": MAX_LEAF, "traversal_cost": 1.0, "intersection_cost": 1.0});
            WideBvh { width: MAX_WIDTH as u32, nodes, refs, info, collapse }
        }
    }
}
