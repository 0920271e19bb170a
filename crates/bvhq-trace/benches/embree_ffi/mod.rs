//! A hand-written binding of the Embree 3 calls the Embree benches need (`embree` here: scene
//! build, `rtcIntersect1`, `rtcOccluded1`; bvhq-build's `embree_build`, which includes this
//! file by path: the generic builder `rtcBuildBVH` and scene builds of each quality), and the
//! scene set-up both share. Bindings on crates.io could not be searched from the development
//! machine (`cargo search` had no registry access), and the Embree 3 crates known there are not
//! kept up to date; the declarations follow /usr/include/embree3 (3.13) field by field.

#![allow(non_camel_case_types, non_snake_case, dead_code, clippy::upper_case_acronyms)]

use std::ffi::{c_char, c_uint, c_void};

pub type RTCDevice = *mut c_void;
pub type RTCScene = *mut c_void;
pub type RTCGeometry = *mut c_void;
pub type RTCBVH = *mut c_void;
pub type RTCThreadLocalAllocator = *mut c_void;

pub const RTC_BUILD_QUALITY_LOW: c_uint = 0;
pub const RTC_BUILD_QUALITY_MEDIUM: c_uint = 1;
pub const RTC_BUILD_QUALITY_HIGH: c_uint = 2;
pub const RTC_BUILD_FLAG_NONE: c_uint = 0;

pub const RTC_GEOMETRY_TYPE_TRIANGLE: c_uint = 0;
pub const RTC_BUFFER_TYPE_INDEX: c_uint = 0;
pub const RTC_BUFFER_TYPE_VERTEX: c_uint = 1;
pub const RTC_FORMAT_UINT3: c_uint = 0x5003;
pub const RTC_FORMAT_FLOAT3: c_uint = 0x9003;
pub const RTC_INVALID_GEOMETRY_ID: c_uint = u32::MAX;
pub const RTC_INTERSECT_CONTEXT_FLAG_INCOHERENT: c_uint = 0;

/// `struct RTCIntersectContext` with RTC_MAX_INSTANCE_LEVEL_COUNT = 1 and RTC_MIN_WIDTH
/// off (rtcore_config.h of the installed build).
#[repr(C)]
pub struct RTCIntersectContext {
    pub flags: c_uint,
    pub filter: *const c_void,
    pub instID: [c_uint; 1],
}

#[repr(C, align(16))]
#[derive(Clone, Copy)]
pub struct RTCRay {
    pub org: [f32; 3],
    pub tnear: f32,
    pub dir: [f32; 3],
    pub time: f32,
    pub tfar: f32,
    pub mask: c_uint,
    pub id: c_uint,
    pub flags: c_uint,
}

#[repr(C, align(16))]
#[derive(Clone, Copy)]
pub struct RTCHit {
    pub Ng: [f32; 3],
    pub u: f32,
    pub v: f32,
    pub primID: c_uint,
    pub geomID: c_uint,
    pub instID: [c_uint; 1],
}

#[repr(C)]
#[derive(Clone, Copy)]
pub struct RTCRayHit {
    pub ray: RTCRay,
    pub hit: RTCHit,
}

#[repr(C, align(32))]
#[derive(Clone, Copy, Debug)]
pub struct RTCBuildPrimitive {
    pub lower_x: f32,
    pub lower_y: f32,
    pub lower_z: f32,
    pub geomID: c_uint,
    pub upper_x: f32,
    pub upper_y: f32,
    pub upper_z: f32,
    pub primID: c_uint,
}

impl RTCBuildPrimitive {
    /// Primitive `prim_id` of geometry 0 with box `b`.
    pub fn new(b: &bvhq_core::Aabb, prim_id: u32) -> RTCBuildPrimitive {
        RTCBuildPrimitive {
            lower_x: b.min.x,
            lower_y: b.min.y,
            lower_z: b.min.z,
            geomID: 0,
            upper_x: b.max.x,
            upper_y: b.max.y,
            upper_z: b.max.z,
            primID: prim_id,
        }
    }
}

#[repr(C, align(16))]
#[derive(Clone, Copy, Debug)]
pub struct RTCBounds {
    pub lower_x: f32,
    pub lower_y: f32,
    pub lower_z: f32,
    pub align0: f32,
    pub upper_x: f32,
    pub upper_y: f32,
    pub upper_z: f32,
    pub align1: f32,
}

pub type RTCCreateNodeFunction =
    unsafe extern "C" fn(allocator: RTCThreadLocalAllocator, child_count: c_uint, user: *mut c_void) -> *mut c_void;
pub type RTCSetNodeChildrenFunction =
    unsafe extern "C" fn(node: *mut c_void, children: *mut *mut c_void, child_count: c_uint, user: *mut c_void);
pub type RTCSetNodeBoundsFunction =
    unsafe extern "C" fn(node: *mut c_void, bounds: *mut *const RTCBounds, child_count: c_uint, user: *mut c_void);
pub type RTCCreateLeafFunction = unsafe extern "C" fn(
    allocator: RTCThreadLocalAllocator,
    primitives: *const RTCBuildPrimitive,
    count: usize,
    user: *mut c_void,
) -> *mut c_void;
pub type RTCSplitPrimitiveFunction = unsafe extern "C" fn(
    primitive: *const RTCBuildPrimitive,
    dimension: c_uint,
    position: f32,
    left: *mut RTCBounds,
    right: *mut RTCBounds,
    user: *mut c_void,
);
pub type RTCProgressMonitorFunction = unsafe extern "C" fn(ptr: *mut c_void, n: f64) -> bool;

#[repr(C)]
pub struct RTCBuildArguments {
    pub byteSize: usize,
    pub buildQuality: c_uint,
    pub buildFlags: c_uint,
    pub maxBranchingFactor: c_uint,
    pub maxDepth: c_uint,
    pub sahBlockSize: c_uint,
    pub minLeafSize: c_uint,
    pub maxLeafSize: c_uint,
    pub traversalCost: f32,
    pub intersectionCost: f32,
    pub bvh: RTCBVH,
    pub primitives: *mut RTCBuildPrimitive,
    pub primitiveCount: usize,
    pub primitiveArrayCapacity: usize,
    pub createNode: Option<RTCCreateNodeFunction>,
    pub setNodeChildren: Option<RTCSetNodeChildrenFunction>,
    pub setNodeBounds: Option<RTCSetNodeBoundsFunction>,
    pub createLeaf: Option<RTCCreateLeafFunction>,
    pub splitPrimitive: Option<RTCSplitPrimitiveFunction>,
    pub buildProgress: Option<RTCProgressMonitorFunction>,
    pub userPtr: *mut c_void,
}

#[link(name = "embree3")]
extern "C" {
    pub fn rtcNewDevice(config: *const c_char) -> RTCDevice;
    pub fn rtcReleaseDevice(device: RTCDevice);
    pub fn rtcGetDeviceError(device: RTCDevice) -> c_uint;
    pub fn rtcNewScene(device: RTCDevice) -> RTCScene;
    pub fn rtcReleaseScene(scene: RTCScene);
    pub fn rtcNewGeometry(device: RTCDevice, kind: c_uint) -> RTCGeometry;
    pub fn rtcReleaseGeometry(geometry: RTCGeometry);
    pub fn rtcSetNewGeometryBuffer(
        geometry: RTCGeometry,
        kind: c_uint,
        slot: c_uint,
        format: c_uint,
        byte_stride: usize,
        item_count: usize,
    ) -> *mut c_void;
    pub fn rtcCommitGeometry(geometry: RTCGeometry);
    pub fn rtcAttachGeometry(scene: RTCScene, geometry: RTCGeometry) -> c_uint;
    pub fn rtcCommitScene(scene: RTCScene);
    pub fn rtcIntersect1(scene: RTCScene, context: *mut RTCIntersectContext, rayhit: *mut RTCRayHit);
    pub fn rtcOccluded1(scene: RTCScene, context: *mut RTCIntersectContext, ray: *mut RTCRay);
    pub fn rtcSetSceneBuildQuality(scene: RTCScene, quality: c_uint);
    pub fn rtcNewBVH(device: RTCDevice) -> RTCBVH;
    pub fn rtcBuildBVH(args: *const RTCBuildArguments) -> *mut c_void;
    pub fn rtcThreadLocalAlloc(allocator: RTCThreadLocalAllocator, bytes: usize, align: usize) -> *mut c_void;
    pub fn rtcReleaseBVH(bvh: RTCBVH);
}

/// `rtcInitIntersectContext` (an inline function of the header).
pub fn init_context() -> RTCIntersectContext {
    RTCIntersectContext {
        flags: RTC_INTERSECT_CONTEXT_FLAG_INCOHERENT,
        filter: std::ptr::null(),
        instID: [RTC_INVALID_GEOMETRY_ID],
    }
}

/// A committed scene on `device` holding `scene`'s triangles as one mesh in id order
/// (Embree's primID = bvhq's triangle id), built with `quality`; release it with
/// `rtcReleaseScene`.
///
/// # Safety
/// `device` is a live Embree device.
pub unsafe fn commit_triangle_scene(device: RTCDevice, scene: &bvhq_core::Scene, quality: c_uint) -> RTCScene {
    // SAFETY: the calls follow the Embree 3 API: every pointer passed is valid for the call,
    // the buffers returned by rtcSetNewGeometryBuffer hold `item_count` items of
    // `byte_stride` bytes and are filled within those bounds.
    unsafe {
        let es = rtcNewScene(device);
        rtcSetSceneBuildQuality(es, quality);
        let geom = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE);
        let nv = scene.positions.len();
        let vb = rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 12, nv) as *mut f32;
        assert!(!vb.is_null(), "vertex buffer");
        for (i, p) in scene.positions.iter().enumerate() {
            *vb.add(3 * i) = p.x;
            *vb.add(3 * i + 1) = p.y;
            *vb.add(3 * i + 2) = p.z;
        }
        let nt = scene.indices.len();
        let ib = rtcSetNewGeometryBuffer(geom, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 12, nt) as *mut u32;
        assert!(!ib.is_null(), "index buffer");
        for (i, t) in scene.indices.iter().enumerate() {
            for (k, &v) in t.iter().enumerate() {
                *ib.add(3 * i + k) = v;
            }
        }
        rtcCommitGeometry(geom);
        rtcAttachGeometry(es, geom);
        rtcReleaseGeometry(geom);
        rtcCommitScene(es);
        assert_eq!(rtcGetDeviceError(device), 0, "Embree reported an error while building");
        es
    }
}
