//! Build speed of bvhq's builders side by side with Embree 3's generic BVH builder
//! (`rtcNewBVH` + `rtcBuildBVH`) on the same triangles, in one run: bvhq `lbvh` against
//! Embree's RTC_BUILD_QUALITY_LOW (Morton codes), `binned_sah` against MEDIUM (binned SAH) and
//! `sbvh` against HIGH (binned SAH with spatial splits).
//!
//! Embree builds a binary tree through this file's callbacks (create node, set children, set
//! bounds, create leaf; for HIGH also split primitive, which cuts the triangle at the plane
//! as Embree's own triangle splitter does), with settings
//! comparable to bvhq's: at most 8 primitives per leaf, traversal cost 1.2 and intersection
//! cost 1 (C_inn, C_tri), block size 1; HIGH gets an array of twice the primitive count for
//! its split references. Each side's tree is scored with the same SAH: C_inn 1.2 per inner
//! node area, C_tri 1 per distinct triangle per leaf area, over the root's area (bvhq's with
//! the bench common helper; Embree's from the bounds its callbacks stored).
//!
//! Threads: every contender runs with 1 and with 2 threads, bvhq inside a rayon pool of that
//! size, Embree on a device made with "threads=N" (one device per thread count). Timing: one
//! warm-up round, then `BVHQ_BUILD_ROUNDS` (default 3) interleaved rounds (one build of each
//! contender per round, the order rotated each round); medians in ms and the ratio bvhq /
//! Embree of the medians. Embree's time includes the copy of its primitive array (the build
//! consumes it) but not the reading of the scene; bvhq's includes computing its references.
//!
//! Beside the generic builder, each quality's own scene build (`rtcCommitScene` after
//! `rtcSetSceneBuildQuality`: Embree's BVH8 (or BVH4) over 4-triangle leaves, what its renderers
//! trace; faster than `rtcBuildBVH`, which calls back for every node and leaf) is timed on
//! the same device, from the copy of the triangles into Embree's buffers; its tree is not
//! visible through the API, so it has no SAH column.
//!
//! Scenes: the Stanford dragon from ../shared/scenes (or $BVHQ_SHARED/scenes) and the zoo's
//! conference at 1M triangles (about 10 minutes in all on 2 cores, most of it sbvh);
//! `BVHQ_BUILD_SCENES=a,b` picks others (a file name in the shared folder, a path, or a
//! `zoo:KIND:BUDGET:SEED` spec of `bvhq_scenes::open_scene`), `BVHQ_BUILD_PAIRS=sbvh,lbvh`
//! restricts the pairs (named by the bvhq builder), `BVHQ_BUILD_THREADS=1,2` the thread
//! counts.
//!
//! Run: `cargo bench -p bvhq-build --features embree --bench embree_build` (needs the
//! system's libembree3; Debian: libembree-dev).

use bvhq_build::make_builder;
use bvhq_core::stats::median;
use bvhq_core::{Aabb, Scene, Vec3};
use std::time::Instant;

#[path = "common/mod.rs"]
mod common;

/// The Embree 3 binding, shared with bvhq-trace's Embree bench.
#[path = "../../bvhq-trace/benches/embree_ffi/mod.rs"]
mod ffi;

/// The nodes the callbacks build in Embree's thread-local memory (freed with the RTCBVH).
/// Both start with the tag, so a child pointer can be read as either.
#[repr(C)]
struct InnerNode {
    tag: u32,
    children: [*const u32; 2],
    bounds: [Aabb; 2],
}

#[repr(C)]
struct LeafNode {
    tag: u32,
    /// Primitives in the leaf.
    count: u32,
    /// Distinct triangles among them (a leaf may hold two fragments of one triangle).
    distinct: u32,
}

const INNER: u32 = 0;
const LEAF: u32 = 1;

unsafe extern "C" fn create_node(
    alloc: ffi::RTCThreadLocalAllocator,
    count: u32,
    _: *mut std::ffi::c_void,
) -> *mut std::ffi::c_void {
    assert_eq!(count, 2, "maxBranchingFactor is 2");
    let p = ffi::rtcThreadLocalAlloc(alloc, std::mem::size_of::<InnerNode>(), 16) as *mut InnerNode;
    p.write(InnerNode { tag: INNER, children: [std::ptr::null(); 2], bounds: [Aabb::EMPTY; 2] });
    p as *mut _
}

unsafe extern "C" fn set_children(
    node: *mut std::ffi::c_void,
    children: *mut *mut std::ffi::c_void,
    count: u32,
    _: *mut std::ffi::c_void,
) {
    let n = &mut *(node as *mut InnerNode);
    for i in 0..count as usize {
        n.children[i] = *children.add(i) as *const u32;
    }
}

unsafe extern "C" fn set_bounds(
    node: *mut std::ffi::c_void,
    bounds: *mut *const ffi::RTCBounds,
    count: u32,
    _: *mut std::ffi::c_void,
) {
    let n = &mut *(node as *mut InnerNode);
    for i in 0..count as usize {
        let b = &**bounds.add(i);
        n.bounds[i] = Aabb::new(Vec3::new(b.lower_x, b.lower_y, b.lower_z), Vec3::new(b.upper_x, b.upper_y, b.upper_z));
    }
}

unsafe extern "C" fn create_leaf(
    alloc: ffi::RTCThreadLocalAllocator,
    prims: *const ffi::RTCBuildPrimitive,
    count: usize,
    _: *mut std::ffi::c_void,
) -> *mut std::ffi::c_void {
    let prims = std::slice::from_raw_parts(prims, count);
    // at most maxLeafSize (8) primitives: a quadratic distinct count is cheapest
    let distinct = (0..count).filter(|&i| prims[..i].iter().all(|p| p.primID != prims[i].primID)).count();
    let p = ffi::rtcThreadLocalAlloc(alloc, std::mem::size_of::<LeafNode>(), 16) as *mut LeafNode;
    p.write(LeafNode { tag: LEAF, count: count as u32, distinct: distinct as u32 });
    p as *mut _
}

/// Splits a reference at a plane the way Embree's own triangle splitter does (so that HIGH
/// runs at the speed of Embree's scene builds): the triangle's vertices and its edges'
/// crossings with the plane bound each side, intersected with that side's half of the
/// reference box. Looser than bvhq's fragment clipping (the triangle, not the fragment, is
/// cut), never less conservative than Embree's scenes.
unsafe extern "C" fn split_primitive(
    prim: *const ffi::RTCBuildPrimitive,
    dim: u32,
    pos: f32,
    left: *mut ffi::RTCBounds,
    right: *mut ffi::RTCBounds,
    user: *mut std::ffi::c_void,
) {
    let scene = &*(user as *const Scene);
    let p = &*prim;
    let b = Aabb::new(Vec3::new(p.lower_x, p.lower_y, p.lower_z), Vec3::new(p.upper_x, p.upper_y, p.upper_z));
    let axis = dim as usize;
    let tri = scene.triangle(p.primID as usize);
    let (mut lb, mut rb) = (Aabb::EMPTY, Aabb::EMPTY);
    for i in 0..3 {
        let (v0, v1) = (tri[i], tri[(i + 1) % 3]);
        let (a0, a1) = (v0[axis], v1[axis]);
        if a0 <= pos {
            lb.grow(v0);
        }
        if a0 >= pos {
            rb.grow(v0);
        }
        if (a0 < pos && pos < a1) || (a1 < pos && pos < a0) {
            let mut c = v0 + (v1 - v0) * ((pos - a0) / (a1 - a0));
            c[axis] = pos;
            lb.grow(c);
            rb.grow(c);
        }
    }
    let (mut below, mut above) = (b, b);
    below.max[axis] = below.max[axis].min(pos);
    above.min[axis] = above.min[axis].max(pos);
    let out = |a: Aabb| ffi::RTCBounds {
        lower_x: a.min.x,
        lower_y: a.min.y,
        lower_z: a.min.z,
        align0: 0.0,
        upper_x: a.max.x,
        upper_y: a.max.y,
        upper_z: a.max.z,
        align1: 0.0,
    };
    *left = out(lb.intersection(&below));
    *right = out(rb.intersection(&above));
}

/// SAH terms of an Embree tree below `node` whose box is `bounds` (Σ 1.2·A(inner) +
/// Σ A(leaf)·distinct) and its number of references.
unsafe fn embree_sah(node: *const u32, bounds: &Aabb) -> (f64, u64) {
    let a = bounds.surface_area_f64();
    if *node == LEAF {
        let leaf = &*(node as *const LeafNode);
        return (a * leaf.distinct as f64, leaf.count as u64);
    }
    let n = &*(node as *const InnerNode);
    let (l, r) = (embree_sah(n.children[0], &n.bounds[0]), embree_sah(n.children[1], &n.bounds[1]));
    (1.2 * a + l.0 + r.0, l.1 + r.1)
}

/// One Embree device (a thread count) with the scene's primitives.
struct EmbreeBuilder<'a> {
    device: ffi::RTCDevice,
    scene: &'a Scene,
    prims: Vec<ffi::RTCBuildPrimitive>,
    root_bounds: Aabb,
}

impl<'a> EmbreeBuilder<'a> {
    fn new(scene: &'a Scene, threads: usize) -> EmbreeBuilder<'a> {
        let config = std::ffi::CString::new(format!("threads={threads}")).unwrap();
        // SAFETY: a NUL-terminated configuration string, valid for the call.
        let device = unsafe { ffi::rtcNewDevice(config.as_ptr()) };
        assert!(!device.is_null(), "rtcNewDevice failed");
        let mut root_bounds = Aabb::EMPTY;
        let prims = (0..scene.triangle_count())
            .map(|t| {
                let b = Aabb::from_points(&scene.triangle(t));
                root_bounds.grow_aabb(&b);
                ffi::RTCBuildPrimitive::new(&b, t as u32)
            })
            .collect();
        EmbreeBuilder { device, scene, prims, root_bounds }
    }

    /// Builds once: (ms, SAH, duplicate fraction).
    fn build(&self, quality: u32) -> (f64, f64, f64) {
        let n = self.prims.len();
        let capacity = if quality == ffi::RTC_BUILD_QUALITY_HIGH { 2 * n } else { n };
        let t0 = Instant::now();
        let mut prims = Vec::with_capacity(capacity);
        prims.extend_from_slice(&self.prims);
        // SAFETY: the arguments follow rtcore_builder.h: `prims` has room for `capacity`
        // primitives (Embree writes split ones beyond `n`), the callbacks match the
        // declared signatures, and the user pointer (the scene) outlives the build.
        unsafe {
            let bvh = ffi::rtcNewBVH(self.device);
            let args = ffi::RTCBuildArguments {
                byteSize: std::mem::size_of::<ffi::RTCBuildArguments>(),
                buildQuality: quality,
                buildFlags: ffi::RTC_BUILD_FLAG_NONE,
                maxBranchingFactor: 2,
                maxDepth: 1024,
                sahBlockSize: 1,
                minLeafSize: 1,
                maxLeafSize: 8,
                traversalCost: 1.2,
                intersectionCost: 1.0,
                bvh,
                primitives: prims.as_mut_ptr(),
                primitiveCount: n,
                primitiveArrayCapacity: capacity,
                createNode: Some(create_node),
                setNodeChildren: Some(set_children),
                setNodeBounds: Some(set_bounds),
                createLeaf: Some(create_leaf),
                splitPrimitive: Some(split_primitive),
                buildProgress: None,
                userPtr: self.scene as *const Scene as *mut _,
            };
            let root = ffi::rtcBuildBVH(&args) as *const u32;
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            assert!(!root.is_null(), "rtcBuildBVH failed (error {})", ffi::rtcGetDeviceError(self.device));
            // the root's box: its children's union (a leaf root has the scene's box)
            let root_bounds = if *root == LEAF {
                self.root_bounds
            } else {
                (*(root as *const InnerNode)).bounds.iter().fold(Aabb::EMPTY, |a, b| a.union(b))
            };
            let (sah, refs) = embree_sah(root, &root_bounds);
            ffi::rtcReleaseBVH(bvh);
            (ms, sah / root_bounds.surface_area_f64(), refs as f64 / n as f64 - 1.0)
        }
    }
}

impl EmbreeBuilder<'_> {
    /// Builds Embree's own acceleration structure once (`rtcCommitScene` with `quality` on
    /// this device: BVH8 or BVH4 with 4-triangle leaves, as its renderers use): ms, from the
    /// copy of the triangles into Embree's buffers to the committed scene.
    fn commit(&self, quality: u32) -> f64 {
        let t0 = Instant::now();
        // SAFETY: the device is live; the scene is released once, after the build.
        unsafe {
            let es = ffi::commit_triangle_scene(self.device, self.scene, quality);
            let ms = t0.elapsed().as_secs_f64() * 1e3;
            ffi::rtcReleaseScene(es);
            ms
        }
    }
}

impl Drop for EmbreeBuilder<'_> {
    fn drop(&mut self) {
        // SAFETY: the device was made by rtcNewDevice and every BVH on it is released.
        unsafe { ffi::rtcReleaseDevice(self.device) }
    }
}

fn list(var: &str, default: &[&str]) -> Vec<String> {
    match std::env::var(var) {
        Ok(s) => s.split(',').map(str::trim).filter(|s| !s.is_empty()).map(String::from).collect(),
        Err(_) => default.iter().map(|s| s.to_string()).collect(),
    }
}

fn open(spec: &str) -> Option<Scene> {
    let in_shared = common::shared_scenes().join(spec);
    let path = if !spec.starts_with("zoo:") && in_shared.exists() {
        in_shared.to_string_lossy().into_owned()
    } else {
        spec.to_string()
    };
    match bvhq_scenes::open_scene(&path) {
        Ok(s) => Some(s),
        Err(e) => {
            println!("{spec}: skipped ({e})");
            None
        }
    }
}

/// The pairs: (bvhq builder, Embree quality, its name).
const PAIRS: [(&str, u32, &str); 3] = [
    ("lbvh", ffi::RTC_BUILD_QUALITY_LOW, "LOW"),
    ("binned_sah", ffi::RTC_BUILD_QUALITY_MEDIUM, "MEDIUM"),
    ("sbvh", ffi::RTC_BUILD_QUALITY_HIGH, "HIGH"),
];

fn main() {
    let scenes = list("BVHQ_BUILD_SCENES", &["stanford-dragon.ply", "zoo:conference:1000000:1"]);
    let wanted = list("BVHQ_BUILD_PAIRS", &["lbvh", "binned_sah", "sbvh"]);
    let threads: Vec<usize> = list("BVHQ_BUILD_THREADS", &["1", "2"]).iter().filter_map(|s| s.parse().ok()).collect();
    let rounds: usize = std::env::var("BVHQ_BUILD_ROUNDS").ok().and_then(|s| s.parse().ok()).unwrap_or(3).max(1);
    let pairs: Vec<_> = PAIRS.iter().filter(|p| wanted.iter().any(|w| w == p.0)).collect();
    println!("rounds: {rounds} (after one warm-up), medians in ms");
    println!(
        "{:<26} {:>8} {:>3} {:>11} {:>10} {:>8} {:>11} {:>7} {:>10} {:>7} {:>8} {:>8} {:>8} {:>8}",
        "scene",
        "tris",
        "thr",
        "bvhq",
        "bvhq ms",
        "embree",
        "embree ms",
        "ratio",
        "scene ms",
        "ratio",
        "SAH bvhq",
        "SAH emb",
        "dup bvhq",
        "dup emb"
    );
    for spec in &scenes {
        let Some(scene) = open(spec) else { continue };
        for &t in &threads {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build().expect("rayon pool");
            let embree = EmbreeBuilder::new(&scene, t);
            let builders: Vec<_> = pairs.iter().map(|p| make_builder(p.0, &[]).expect("builder")).collect();
            // contender 3i: bvhq's builder of pair i; 3i + 1: rtcBuildBVH at its quality;
            // 3i + 2: rtcCommitScene at that quality
            let k = 3 * pairs.len();
            let mut times = vec![Vec::new(); k];
            let mut sah = vec![f64::NAN; k];
            let mut dup = vec![f64::NAN; k];
            for round in 0..=rounds {
                for j in 0..k {
                    let c = (j + round) % k;
                    let i = c / 3;
                    let (ms, s, d) = match c % 3 {
                        0 => {
                            let t0 = Instant::now();
                            let bvh = pool.install(|| builders[i].build(&scene).expect("build"));
                            let ms = t0.elapsed().as_secs_f64() * 1e3;
                            (ms, common::sah(&bvh), bvh.refs.len() as f64 / scene.triangle_count() as f64 - 1.0)
                        }
                        1 => embree.build(pairs[i].1),
                        _ => (embree.commit(pairs[i].1), f64::NAN, f64::NAN),
                    };
                    (sah[c], dup[c]) = (s, d);
                    if round > 0 {
                        times[c].push(ms);
                    }
                }
            }
            for (i, p) in pairs.iter().enumerate() {
                let (tb, te, ts) = (median(&times[3 * i]), median(&times[3 * i + 1]), median(&times[3 * i + 2]));
                println!(
                    "{:<26} {:>8} {:>3} {:>11} {:>10.1} {:>8} {:>11.1} {:>7.2} {:>10.1} {:>7.2} {:>8.3} {:>8.3} {:>8.4} {:>8.4}",
                    spec,
                    scene.triangle_count(),
                    t,
                    p.0,
                    tb,
                    p.2,
                    te,
                    tb / te,
                    ts,
                    tb / ts,
                    sah[3 * i],
                    sah[3 * i + 1],
                    dup[3 * i],
                    dup[3 * i + 1]
                );
            }
        }
    }
}
