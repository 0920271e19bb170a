//! Ray sets: primary, diffuse, shadow and ambient-occlusion rays from a scene's viewpoints,
//! and the `.rays` file (docs/formats.md, "Ray files").
//!
//! Following Aila, Karras & Laine (HPG 2013) and Aila & Laine (HPG 2009): one primary ray
//! through the centre of every pixel of a pinhole camera per viewpoint; from each primary hit,
//! `spp` diffuse rays, cosine-weighted about the geometric normal flipped towards the incoming
//! ray, from Halton points (bases 2 and 3) under a per-pixel Cranley–Patterson rotation drawn
//! from `Rng::fork(seed, pixel)`; t_min = 0, t_max = ∞, closest hit. Pixels whose primary ray
//! misses emit no secondary rays. Shadow rays go from each primary hit to a point light, AO
//! rays are cosine-weighted with a limited length; both are any-hit.
//!
//! Defaults (all recorded in the file header): 256×192 pixels, 8 samples per pixel, seed 1,
//! origins offset by Wächter & Binder's method (*A Fast and Robust Method for Avoiding
//! Self-Intersection*, Ray Tracing Gems ch. 6) along the flipped normal, light at the bounds'
//! centre plus one diagonal along the up axis, AO length 10% of the diagonal. The reference
//! setting of the paper's framework is 1024×768 and 32 samples.
//!
//! [`RaySet::generate`] never returns a set that [`RaySet::from_bytes`] would refuse: a camera
//! whose basis cannot be formed (`up` parallel to the view direction, eye at the look-at point,
//! coordinates so large that the arithmetic overflows), a non-finite light, AO length or ray,
//! and an empty set are errors naming the scene and the viewpoint.
//!
//! The primary hit of a pixel is the closest hit with exact ties broken by the smallest
//! triangle id, so the rays depend on the scene and the parameters only, not on the tree used
//! to find them.

use crate::layout::TraceLayout;
use crate::scalar::{trace_rays, Hit};
use crate::triangle::{intersect, RayPre};
use bvhq_core::{rng::Rng, Bvh, InputError, Scene, Vec3, Viewpoint};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The first eight bytes of every `.rays` file.
pub const MAGIC: &[u8; 8] = b"BVHQRAYS";
/// The format version written after the magic; readers reject any other.
pub const VERSION: u32 = 1;
/// Bytes per ray in a file: origin xyz, direction xyz, t_min, t_max as f32.
pub const RAY_BYTES: usize = 32;

/// One ray. Directions are unit length when generated, but any finite non-zero direction
/// is traced correctly.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C)]
pub struct Ray {
    /// Origin, in scene units.
    pub org: [f32; 3],
    /// Direction (unit length when generated; distances are in units of its length).
    pub dir: [f32; 3],
    /// Hits closer than this are ignored (0 for generated rays).
    pub t_min: f32,
    /// Hits farther than this are ignored (∞ for closest-hit rays, the light or AO distance for
    /// occlusion rays).
    pub t_max: f32,
}

impl Ray {
    /// A ray from `org` along `dir` over `[t_min, t_max]`.
    pub fn new(org: Vec3, dir: Vec3, t_min: f32, t_max: f32) -> Ray {
        Ray { org: org.to_array(), dir: dir.to_array(), t_min, t_max }
    }
    /// Why this ray cannot be traced, if it cannot: non-finite origin, NaN, infinite or zero
    /// direction, t_min not finite or negative, t_max NaN or below t_min.
    pub fn problem(&self) -> Option<&'static str> {
        if !self.org.iter().all(|c| c.is_finite()) {
            return Some("origin is not finite");
        }
        if !self.dir.iter().all(|c| c.is_finite()) {
            return Some("direction is not finite");
        }
        if self.dir.iter().all(|&c| c == 0.0) {
            return Some("direction has zero length");
        }
        if !self.t_min.is_finite() || self.t_min < 0.0 {
            return Some("t_min must be finite and >= 0");
        }
        if self.t_max.is_nan() || self.t_max < self.t_min {
            return Some("t_max must be >= t_min");
        }
        None
    }
}

/// The kinds of rays a [`RaySet`] holds (the paper's primary and diffuse rays, plus shadow
/// and ambient-occlusion rays).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RayKind {
    /// One ray through the centre of each pixel; closest hit.
    Primary,
    /// Cosine-weighted rays from each primary hit, `spp` per pixel; closest hit.
    Diffuse,
    /// From each primary hit to the point light; any hit.
    Shadow,
    /// Cosine-weighted rays of bounded length from each primary hit, `spp` per pixel; any hit.
    Ao,
}

impl RayKind {
    /// The kind named `primary`, `diffuse`, `shadow` or `ao`.
    pub fn parse(s: &str) -> Option<RayKind> {
        match s {
            "primary" => Some(RayKind::Primary),
            "diffuse" => Some(RayKind::Diffuse),
            "shadow" => Some(RayKind::Shadow),
            "ao" => Some(RayKind::Ao),
            _ => None,
        }
    }
    /// The kind's name, as [`RayKind::parse`] reads it.
    pub fn name(&self) -> &'static str {
        match self {
            RayKind::Primary => "primary",
            RayKind::Diffuse => "diffuse",
            RayKind::Shadow => "shadow",
            RayKind::Ao => "ao",
        }
    }
    /// Closest hit for primary and diffuse rays, any hit for shadow and AO rays.
    pub fn query(&self) -> Query {
        match self {
            RayKind::Primary | RayKind::Diffuse => Query::Closest,
            RayKind::Shadow | RayKind::Ao => Query::Any,
        }
    }
}

/// Closest hit (the nearest triangle, ties to the smallest id) or any hit (occlusion).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Query {
    /// The nearest triangle (exact ties to the smallest triangle id).
    Closest,
    /// Any triangle in range (occlusion).
    Any,
}

/// How secondary ray origins leave the surface.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "method", rename_all = "snake_case")]
pub enum OriginOffset {
    /// Wächter & Binder (Ray Tracing Gems ch. 6): the hit point from barycentrics, moved
    /// along the flipped normal by 256 ulps (by 1/65536 near the origin).
    Normal,
    /// The hit point o + t·d pulled back along the primary ray by `fraction` of the scene
    /// diagonal (the paper framework's 1e-2 in absolute units).
    PullBack {
        /// The pull-back distance as a fraction of the scene diagonal, in `[0, 0.1]`.
        fraction: f32,
    },
}

/// Everything that determines a ray set.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RayParams {
    /// Which rays.
    pub kind: RayKind,
    /// Viewpoint names; empty = all of the scene's viewpoints.
    pub viewpoints: Vec<String>,
    /// Image width in pixels per viewpoint (1..=16384).
    pub width: u32,
    /// Image height in pixels per viewpoint (1..=16384).
    pub height: u32,
    /// Secondary rays per pixel (diffuse and AO; shadow rays are one per pixel).
    pub spp: u32,
    /// Seed of the per-pixel random streams (diffuse and AO directions).
    pub seed: u64,
    /// How secondary ray origins leave the surface.
    pub offset: OriginOffset,
    /// Point light for shadow rays; `None` = bounds centre + diagonal × up.
    pub light: Option<[f32; 3]>,
    /// AO ray length as a fraction of the scene diagonal.
    pub ao_fraction: f32,
}

impl Default for RayParams {
    fn default() -> Self {
        RayParams {
            kind: RayKind::Diffuse,
            viewpoints: Vec::new(),
            width: 256,
            height: 192,
            spp: 8,
            seed: 1,
            offset: OriginOffset::Normal,
            light: None,
            ao_fraction: 0.1,
        }
    }
}

impl RayParams {
    /// Range checks; the error names the parameter.
    pub fn check(&self) -> Result<(), String> {
        if !(1..=16384).contains(&self.width) || !(1..=16384).contains(&self.height) {
            return Err(format!("res {}x{}: each side must be in 1..=16384", self.width, self.height));
        }
        if !(1..=4096).contains(&self.spp) {
            return Err(format!("spp {}: must be in 1..=4096", self.spp));
        }
        if !(self.ao_fraction > 0.0 && self.ao_fraction <= 10.0) {
            return Err(format!("ao length {}: must be in (0, 10] (fraction of the scene diagonal)", self.ao_fraction));
        }
        if let OriginOffset::PullBack { fraction } = self.offset {
            if !(0.0..=0.1).contains(&fraction) {
                return Err(format!("pull-back {fraction}: must be in [0, 0.1] (fraction of the scene diagonal)"));
            }
        }
        if let Some(l) = self.light {
            if !l.iter().all(|c| c.is_finite()) {
                return Err("light position must be finite".into());
            }
        }
        Ok(())
    }
}

/// The JSON header of a ray file: the scene, every parameter, the cameras used and the count.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RayHeader {
    /// Always `bvhq-rays`.
    pub format: String,
    /// The scene's name.
    pub scene_name: String,
    /// The scene's content hash; tracing checks it against the tree's.
    pub scene_hash: String,
    /// Which rays.
    pub kind: RayKind,
    /// Closest or any hit.
    pub query: Query,
    /// Every parameter the rays were generated with.
    pub params: RayParams,
    /// The resolved light position (shadow rays) and AO length, in scene units.
    pub light: [f32; 3],
    /// AO ray length, in scene units.
    pub ao_length: f32,
    /// The cameras the rays came from.
    pub viewpoints: Vec<Viewpoint>,
    /// Pixels whose primary ray hit the scene.
    pub primary_hits: u64,
    /// Number of rays in the set.
    pub rays: u64,
}

/// A ray set with its header.
#[derive(Clone, Debug, PartialEq)]
pub struct RaySet {
    /// Where the rays came from.
    pub header: RayHeader,
    /// The rays, in the order they are traced and their hits reported.
    pub rays: Vec<Ray>,
}

/// Radical inverse of `i` in `base` (Halton).
pub fn radical_inverse(mut i: u64, base: u64) -> f64 {
    let inv = 1.0 / base as f64;
    let mut f = inv;
    let mut r = 0.0;
    while i > 0 {
        r += (i % base) as f64 * f;
        i /= base;
        f *= inv;
    }
    r
}

/// Orthonormal basis around a unit vector (Duff et al., JCGT 2017).
fn basis(n: Vec3) -> (Vec3, Vec3) {
    let sign = 1.0f32.copysign(n.z);
    let a = -1.0 / (sign + n.z);
    let b = n.x * n.y * a;
    (Vec3::new(1.0 + sign * n.x * n.x * a, sign * b, -sign * n.x), Vec3::new(b, sign + n.y * n.y * a, -n.y))
}

/// Wächter & Binder's offset of `p` along `n` (Ray Tracing Gems, ch. 6, listing 6-1).
pub fn offset_along_normal(p: Vec3, n: Vec3) -> Vec3 {
    const ORIGIN: f32 = 1.0 / 32.0;
    const FLOAT_SCALE: f32 = 1.0 / 65536.0;
    const INT_SCALE: f32 = 256.0;
    let mut out = [0.0f32; 3];
    for a in 0..3 {
        let of_i = (INT_SCALE * n[a]) as i32;
        let shifted =
            f32::from_bits((p[a].to_bits() as i32).wrapping_add(if p[a] < 0.0 { -of_i } else { of_i }) as u32);
        out[a] = if p[a].abs() < ORIGIN { p[a] + FLOAT_SCALE * n[a] } else { shifted };
    }
    Vec3::from_array(out)
}

/// Why `view` cannot make primary rays, if it cannot: a non-finite position, direction or
/// field of view, or a camera basis that cannot be formed.
pub fn camera_problem(view: &Viewpoint) -> Option<&'static str> {
    if !(view.eye.is_finite() && view.target.is_finite() && view.up.is_finite()) {
        return Some("eye, target or up is not finite");
    }
    if !(view.fov_y_deg.is_finite() && view.fov_y_deg > 0.0 && view.fov_y_deg < 180.0) {
        return Some("fov_y_deg must be in (0, 180)");
    }
    let forward = (view.target - view.eye).normalize();
    // `normalize` of an overflowing vector gives zero rather than NaN: check the length too
    if !(forward.is_finite() && forward.is_normalized()) {
        return Some("the view direction (target - eye) is zero or overflows");
    }
    let right = forward.cross(view.up).normalize();
    if !(right.is_finite() && right.is_normalized()) {
        return Some("up is zero or parallel to the view direction");
    }
    None
}

/// The primary ray through the centre of pixel (x, y).
pub fn primary_ray(view: &Viewpoint, width: u32, height: u32, x: u32, y: u32) -> Ray {
    let forward = (view.target - view.eye).normalize();
    let right = forward.cross(view.up).normalize();
    let up = right.cross(forward);
    let tan = (0.5 * view.fov_y_deg.to_radians()).tan();
    let aspect = width as f32 / height as f32;
    let px = (2.0 * (x as f32 + 0.5) / width as f32 - 1.0) * tan * aspect;
    let py = (1.0 - 2.0 * (y as f32 + 0.5) / height as f32) * tan;
    Ray::new(view.eye, (forward + right * px + up * py).normalize(), 0.0, f32::INFINITY)
}

impl RaySet {
    /// Generates rays for `scene`; `bvh` (any valid tree of the scene) finds the primary hits.
    pub fn generate(scene: &Scene, bvh: &Bvh, params: &RayParams) -> Result<RaySet, InputError> {
        params.check().map_err(|m| InputError::new(&scene.source, m))?;
        let layout = TraceLayout::from_bvh(bvh, scene)?;
        let views: Vec<Viewpoint> = if params.viewpoints.is_empty() {
            scene.viewpoints.clone()
        } else {
            let mut v = Vec::new();
            for name in &params.viewpoints {
                match scene.viewpoints.iter().find(|w| &w.name == name) {
                    Some(w) => v.push(w.clone()),
                    None => {
                        let known: Vec<&str> = scene.viewpoints.iter().map(|w| w.name.as_str()).collect();
                        return Err(InputError::new(
                            &scene.source,
                            format!("no viewpoint '{name}' (the scene has: {})", known.join(", ")),
                        ));
                    }
                }
            }
            v
        };
        if views.is_empty() {
            return Err(InputError::new(&scene.source, "the scene has no viewpoints"));
        }
        for v in &views {
            if let Some(p) = camera_problem(v) {
                return Err(InputError::at(&scene.source, format!("viewpoint '{}'", v.name), p));
            }
        }
        let bounds = scene.bounds();
        let diag = bounds.extent().length().max(f32::MIN_POSITIVE);
        if !diag.is_finite() {
            return Err(InputError::new(&scene.source, "the scene's bounding box diagonal is not finite in f32"));
        }
        let light = params.light.map(Vec3::from_array).unwrap_or(bounds.center() + scene.up.normalize() * diag);
        let ao_length = params.ao_fraction * diag;
        if !light.is_finite() {
            return Err(InputError::new(&scene.source, format!("the light position {light} is not finite")));
        }
        if !(ao_length.is_finite() && ao_length > 0.0) {
            return Err(InputError::new(&scene.source, format!("the AO length {ao_length} is not finite and > 0")));
        }
        let (w, h) = (params.width, params.height);
        let pixels_per_view = w as u64 * h as u64;

        let mut rays = Vec::new();
        let mut primary_hits = 0u64;
        for (vi, view) in views.iter().enumerate() {
            let prim: Vec<Ray> = (0..pixels_per_view)
                .map(|p| primary_ray(view, w, h, (p % w as u64) as u32, (p / w as u64) as u32))
                .collect();
            let hits = {
                let parts: Vec<Vec<Hit>> =
                    prim.par_chunks(4096).map(|c| trace_rays(&layout, c, crate::Query::Closest, false).hits).collect();
                parts.concat()
            };
            let bad_ray = |rays: &[Ray]| -> Result<(), InputError> {
                match rays.iter().enumerate().find_map(|(i, r)| r.problem().map(|p| (i, p))) {
                    Some((i, p)) => Err(InputError::at(
                        &scene.source,
                        format!("viewpoint '{}'", view.name),
                        format!("generated ray {i} is not traceable: {p}"),
                    )),
                    None => Ok(()),
                }
            };
            bad_ray(&prim)?;
            if params.kind == RayKind::Primary {
                primary_hits += hits.iter().filter(|h| h.is_hit()).count() as u64;
                rays.extend_from_slice(&prim);
                continue;
            }
            let per_pixel: Vec<Vec<Ray>> = (0..pixels_per_view as usize)
                .into_par_iter()
                .map(|p| {
                    let hit = hits[p];
                    if !hit.is_hit() {
                        return Vec::new();
                    }
                    let pixel = vi as u64 * pixels_per_view + p as u64;
                    secondary(scene, &prim[p], hit, pixel, params, diag, light, ao_length)
                })
                .collect();
            primary_hits += hits.iter().filter(|h| h.is_hit()).count() as u64;
            let first = rays.len();
            for v in per_pixel {
                rays.extend(v);
            }
            bad_ray(&rays[first..])?;
        }
        if rays.is_empty() {
            let names: Vec<&str> = views.iter().map(|v| v.name.as_str()).collect();
            return Err(InputError::new(
                &scene.source,
                format!(
                    "no {} rays: {primary_hits} of {} primary rays from viewpoints {} hit the scene",
                    params.kind.name(),
                    pixels_per_view * views.len() as u64,
                    names.join(", ")
                ),
            ));
        }
        let header = RayHeader {
            format: "bvhq-rays".into(),
            scene_name: scene.name.clone(),
            scene_hash: scene.hash().to_string(),
            kind: params.kind,
            query: params.kind.query(),
            params: params.clone(),
            light: light.to_array(),
            ao_length,
            viewpoints: views,
            primary_hits,
            rays: rays.len() as u64,
        };
        Ok(RaySet { header, rays })
    }

    /// Number of rays.
    pub fn len(&self) -> usize {
        self.rays.len()
    }
    /// True for a set with no rays.
    pub fn is_empty(&self) -> bool {
        self.rays.is_empty()
    }
    /// Closest or any hit, as the header records.
    pub fn query(&self) -> Query {
        self.header.query
    }

    /// Checks that the rays were made for `scene` (by content hash).
    pub fn check_scene(&self, scene: &Scene, file: &str) -> Result<(), InputError> {
        if self.header.scene_hash != scene.hash() {
            return Err(InputError::new(
                file,
                format!(
                    "rays were made for scene '{}' (hash {}), but the tree's scene '{}' has hash {}",
                    self.header.scene_name,
                    self.header.scene_hash,
                    scene.name,
                    scene.hash()
                ),
            ));
        }
        Ok(())
    }

    /// Serialises to the `.rays` format.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut header = self.header.clone();
        header.rays = self.rays.len() as u64;
        let hjson = serde_json::to_vec(&header).expect("header serialises");
        let mut out = Vec::with_capacity(16 + hjson.len() + self.rays.len() * RAY_BYTES + 16);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&VERSION.to_le_bytes());
        out.extend_from_slice(&(hjson.len() as u32).to_le_bytes());
        out.extend_from_slice(&hjson);
        for r in &self.rays {
            for v in r.org.iter().chain(r.dir.iter()).chain([r.t_min, r.t_max].iter()) {
                out.extend_from_slice(&v.to_le_bytes());
            }
        }
        let check = blake3::hash(&out);
        out.extend_from_slice(&check.as_bytes()[..16]);
        out
    }

    /// Parses a `.rays` file; every problem is an [`InputError`] naming `file` and the place.
    pub fn from_bytes(bytes: &[u8], file: &str) -> Result<RaySet, InputError> {
        let need = |n: usize, what: &str| -> Result<(), InputError> {
            if bytes.len() < n {
                Err(InputError::at(
                    file,
                    format!("byte {}", bytes.len()),
                    format!("file ends inside the {what}: truncated"),
                ))
            } else {
                Ok(())
            }
        };
        need(16, "file header")?;
        if &bytes[..8] != MAGIC {
            return Err(InputError::at(file, "byte 0", "not a bvhq ray file (bad magic)"));
        }
        let version = u32::from_le_bytes(bytes[8..12].try_into().unwrap());
        if version != VERSION {
            return Err(InputError::at(
                file,
                "byte 8",
                format!("ray file format version {version}, this bvhq reads version {VERSION}"),
            ));
        }
        let hlen = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        need(16 + hlen, "JSON header")?;
        let header: RayHeader = serde_json::from_slice(&bytes[16..16 + hlen])
            .map_err(|e| InputError::at(file, "byte 16", format!("bad JSON header: {e}")))?;
        if header.format != "bvhq-rays" {
            return Err(InputError::at(file, "byte 16", format!("header format '{}' is not bvhq-rays", header.format)));
        }
        if header.query != header.kind.query() {
            return Err(InputError::at(file, "byte 16", "header query does not match the ray kind"));
        }
        if !(header.light.iter().all(|c| c.is_finite()) && header.ao_length.is_finite()) {
            return Err(InputError::at(file, "byte 16", "header light or ao_length is not finite"));
        }
        if let Some(v) = header.viewpoints.iter().find(|v| camera_problem(v).is_some()) {
            return Err(InputError::at(
                file,
                "byte 16",
                format!("header viewpoint '{}': {}", v.name, camera_problem(v).unwrap_or_default()),
            ));
        }
        let body_start = 16 + hlen;
        let body = (header.rays as u128) * RAY_BYTES as u128 + 16;
        if (bytes.len() - body_start) as u128 != body {
            return Err(InputError::at(
                file,
                format!("byte {body_start}"),
                format!(
                    "header promises {} rays ({} bytes with the checksum) but {} bytes follow: truncated or corrupt",
                    header.rays,
                    body,
                    bytes.len() - body_start
                ),
            ));
        }
        let check_at = bytes.len() - 16;
        if blake3::hash(&bytes[..check_at]).as_bytes()[..16] != bytes[check_at..] {
            return Err(InputError::at(file, format!("byte {check_at}"), "checksum mismatch: the file is corrupt"));
        }
        let mut rays = Vec::with_capacity(header.rays as usize);
        for (i, chunk) in bytes[body_start..check_at].chunks_exact(RAY_BYTES).enumerate() {
            let f = |k: usize| f32::from_le_bytes(chunk[4 * k..4 * k + 4].try_into().unwrap());
            let ray = Ray { org: [f(0), f(1), f(2)], dir: [f(3), f(4), f(5)], t_min: f(6), t_max: f(7) };
            if let Some(p) = ray.problem() {
                return Err(InputError::at(file, format!("ray {i} (byte {})", body_start + i * RAY_BYTES), p));
            }
            rays.push(ray);
        }
        Ok(RaySet { header, rays })
    }

    /// Writes atomically.
    pub fn write(&self, path: &Path) -> std::io::Result<()> {
        bvhq_core::treefile::write_atomic(path, &self.to_bytes())
    }

    /// Reads a `.rays` file, checking its header, checksum and every ray.
    pub fn read(path: &Path) -> Result<RaySet, InputError> {
        let name = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| InputError::new(&name, format!("cannot read: {e}")))?;
        RaySet::from_bytes(&bytes, &name)
    }
}

/// The secondary rays of one pixel whose primary ray hit.
#[allow(clippy::too_many_arguments)]
fn secondary(
    scene: &Scene,
    primary: &Ray,
    hit: Hit,
    pixel: u64,
    params: &RayParams,
    diag: f32,
    light: Vec3,
    ao_length: f32,
) -> Vec<Ray> {
    let [a, b, c] = scene.triangle(hit.tri as usize);
    let tri = crate::triangle::TraceTri { v: [a.to_array(), b.to_array(), c.to_array()], id: hit.tri };
    let d = Vec3::from_array(primary.dir);
    let mut n = (b - a).cross(c - a);
    if !n.is_finite() || n.length_squared() == 0.0 || !n.normalize().is_finite() {
        return Vec::new(); // a sliver whose normal cannot be formed: no secondary rays
    }
    n = n.normalize();
    if n.dot(d) > 0.0 {
        n = -n;
    }
    let org = match params.offset {
        OriginOffset::Normal => {
            let bary = intersect(&RayPre::new(primary), &tri).expect("the primary hit repeats").barycentrics();
            let p = a * bary[0] + b * bary[1] + c * bary[2];
            offset_along_normal(p, n)
        }
        OriginOffset::PullBack { fraction } => Vec3::from_array(primary.org) + d * hit.t - d * (fraction * diag),
    };
    let (b1, b2) = basis(n);
    let cosine = |s: u32, rng_u: f32, rng_v: f32| -> Vec3 {
        let u = (radical_inverse(s as u64, 2) as f32 + rng_u).fract();
        let v = (radical_inverse(s as u64, 3) as f32 + rng_v).fract();
        let r = u.sqrt();
        let (sin, cos) = (2.0 * std::f32::consts::PI * v).sin_cos();
        (b1 * (r * cos) + b2 * (r * sin) + n * (1.0 - u).max(0.0).sqrt()).normalize()
    };
    match params.kind {
        RayKind::Primary => unreachable!(),
        RayKind::Diffuse | RayKind::Ao => {
            let mut rng = Rng::fork(params.seed, pixel);
            let (ru, rv) = (rng.f32(), rng.f32());
            let t_max = if params.kind == RayKind::Ao { ao_length } else { f32::INFINITY };
            (0..params.spp)
                .map(|s| cosine(s, ru, rv))
                .filter(|dir| dir.is_finite() && dir.length_squared() > 0.0)
                .map(|dir| Ray::new(org, dir, 0.0, t_max))
                .collect()
        }
        RayKind::Shadow => {
            let to = light - org;
            let dist = to.length();
            if dist == 0.0 || !dist.is_finite() || to.dot(n) <= 0.0 {
                return Vec::new(); // the surface faces away from the light
            }
            vec![Ray::new(org, to / dist, 0.0, dist)]
        }
    }
}
