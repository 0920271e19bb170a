//! The zoo's small geometry toolkit: a [`MeshBuilder`] that appends indexed triangles for boxes,
//! beams, cylinders, surfaces of revolution, tubes along curves, spheres, tori, closed
//! displaced cube-spheres, height grids and quads, plus transforms of what was just added and
//! a look-at helper for viewpoints. No per-triangle allocation: every primitive writes straight
//! into the two growing arrays. Winding is counter-clockwise seen from outside where a
//! primitive has an outside.

use bvhq_core::Viewpoint;
use glam::{Affine3A, Vec3};
use rayon::prelude::*;

#[derive(Clone, Debug, Default)]
pub struct MeshBuilder {
    pub positions: Vec<Vec3>,
    pub indices: Vec<[u32; 3]>,
}

impl MeshBuilder {
    pub fn new() -> MeshBuilder {
        MeshBuilder::default()
    }

    pub fn with_capacity(triangles: usize) -> MeshBuilder {
        MeshBuilder { positions: Vec::with_capacity(triangles / 2 + 16), indices: Vec::with_capacity(triangles + 16) }
    }

    #[inline]
    pub fn triangle_count(&self) -> usize {
        self.indices.len()
    }

    /// The number of vertices so far: pass it to [`MeshBuilder::transform_since`] to move
    /// what is added after it.
    #[inline]
    pub fn mark(&self) -> usize {
        self.positions.len()
    }

    /// The current sizes, to undo what is added after it with [`MeshBuilder::rollback`].
    pub fn checkpoint(&self) -> (usize, usize) {
        (self.positions.len(), self.indices.len())
    }

    /// Drops every vertex and triangle added since `checkpoint`.
    pub fn rollback(&mut self, checkpoint: (usize, usize)) {
        self.positions.truncate(checkpoint.0);
        self.indices.truncate(checkpoint.1);
    }

    #[inline]
    pub fn vertex(&mut self, p: Vec3) -> u32 {
        self.positions.push(p);
        (self.positions.len() - 1) as u32
    }

    #[inline]
    pub fn triangle(&mut self, a: u32, b: u32, c: u32) {
        self.indices.push([a, b, c]);
    }

    /// A planar quad `p0 p1 p2 p3` (counter-clockwise) as two triangles.
    pub fn quad(&mut self, p: [Vec3; 4]) {
        let a = self.vertex(p[0]);
        let b = self.vertex(p[1]);
        let c = self.vertex(p[2]);
        let d = self.vertex(p[3]);
        self.triangle(a, b, c);
        self.triangle(a, c, d);
    }

    /// Applies `m` to every vertex added since `mark`.
    pub fn transform_since(&mut self, mark: usize, m: &Affine3A) {
        for p in &mut self.positions[mark..] {
            *p = m.transform_point3(*p);
        }
    }

    /// Moves every vertex added since `mark` by `f` (in parallel; `f` must be a pure function of
    /// the position so that the result does not depend on the thread count).
    pub fn displace_since(&mut self, mark: usize, f: impl Fn(Vec3) -> Vec3 + Sync) {
        self.positions[mark..].par_iter_mut().for_each(|p| *p = f(*p));
    }

    /// Appends another builder's triangles, transformed by `m` (instancing).
    pub fn append(&mut self, other: &MeshBuilder, m: &Affine3A) {
        let base = self.positions.len() as u32;
        self.positions.extend(other.positions.iter().map(|&p| m.transform_point3(p)));
        self.indices.extend(other.indices.iter().map(|t| [t[0] + base, t[1] + base, t[2] + base]));
    }

    /// A parametric surface over `nu × nv` cells (`2·nu·nv` triangles); `f(u, v)` with u, v in
    /// [0, 1]. With `wrap_u` (`wrap_v`) the last column (row) reuses the first, closing the
    /// surface around (a tube, a torus).
    pub fn grid(&mut self, nu: usize, nv: usize, wrap_u: bool, wrap_v: bool, f: impl Fn(f32, f32) -> Vec3) {
        let cols = if wrap_u { nu } else { nu + 1 };
        let rows = if wrap_v { nv } else { nv + 1 };
        let base = self.positions.len() as u32;
        for j in 0..rows {
            let v = j as f32 / nv as f32;
            for i in 0..cols {
                self.positions.push(f(i as f32 / nu as f32, v));
            }
        }
        let at = |i: usize, j: usize| base + ((j % rows) * cols + (i % cols)) as u32;
        for j in 0..nv {
            for i in 0..nu {
                let (a, b, c, d) = (at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1));
                self.indices.push([a, b, c]);
                self.indices.push([a, c, d]);
            }
        }
    }

    /// An axis-aligned box (12 triangles).
    pub fn cuboid(&mut self, min: Vec3, max: Vec3) {
        let base = self.positions.len() as u32;
        for k in 0..8u32 {
            let pick = |bit: u32, lo: f32, hi: f32| if k & bit != 0 { hi } else { lo };
            self.positions.push(Vec3::new(pick(1, min.x, max.x), pick(2, min.y, max.y), pick(4, min.z, max.z)));
        }
        // Faces as corner-bit quads, counter-clockwise from outside.
        const FACES: [[u32; 4]; 6] =
            [[0, 4, 6, 2], [1, 3, 7, 5], [0, 1, 5, 4], [2, 6, 7, 3], [0, 2, 3, 1], [4, 5, 7, 6]];
        for f in FACES {
            self.indices.push([base + f[0], base + f[1], base + f[2]]);
            self.indices.push([base + f[0], base + f[2], base + f[3]]);
        }
    }

    /// A box centred on `center` with half-extents `half`, rotated by `m` about its centre.
    pub fn oriented_box(&mut self, center: Vec3, half: Vec3, rotation: glam::Quat) {
        let mark = self.mark();
        self.cuboid(-half, half);
        self.transform_since(mark, &Affine3A::from_rotation_translation(rotation, center));
    }

    /// A box-section beam from `a` to `b`, `width` wide and `height` tall; its height axis is
    /// as close to `up` as the direction allows (12 triangles). Long thin triangles by design.
    pub fn beam(&mut self, a: Vec3, b: Vec3, width: f32, height: f32, up: Vec3) {
        let axis = b - a;
        let len = axis.length();
        if len <= 0.0 {
            return;
        }
        let t = axis / len;
        let side = up.cross(t).try_normalize().unwrap_or_else(|| t.any_orthonormal_vector());
        let h = t.cross(side);
        let mark = self.mark();
        self.cuboid(Vec3::new(-0.5 * width, -0.5 * height, 0.0), Vec3::new(0.5 * width, 0.5 * height, len));
        let m = Affine3A::from_cols(side.into(), h.into(), t.into(), a.into());
        self.transform_since(mark, &m);
    }

    /// A closed cylinder from `a` to `b` with `sides` sides (`4·sides − 4` triangles with caps).
    pub fn cylinder(&mut self, a: Vec3, b: Vec3, radius: f32, sides: usize, caps: bool) {
        self.lathe_between(a, b, &[(radius, 0.0), (radius, 1.0)], sides, caps);
    }

    /// A surface of revolution about the segment `a → b`: `profile` lists (radius, t) with t in
    /// [0, 1] along the segment. A profile point with radius 0 becomes an apex (a fan, no
    /// degenerate triangles). With `caps`, open ends are closed by fans.
    pub fn lathe_between(&mut self, a: Vec3, b: Vec3, profile: &[(f32, f32)], sides: usize, caps: bool) {
        let axis = b - a;
        let len = axis.length();
        if len <= 0.0 || profile.len() < 2 || sides < 3 {
            return;
        }
        let t = axis / len;
        let u = t.any_orthonormal_vector();
        let w = t.cross(u);
        let mut rings: Vec<(u32, bool)> = Vec::with_capacity(profile.len());
        for &(r, s) in profile {
            let c = a + axis * s;
            if r <= 0.0 {
                rings.push((self.vertex(c), true));
            } else {
                let first = self.positions.len() as u32;
                for k in 0..sides {
                    let (sn, cs) = (k as f32 / sides as f32 * std::f32::consts::TAU).sin_cos();
                    self.positions.push(c + (u * cs + w * sn) * r);
                }
                rings.push((first, false));
            }
        }
        let idx = |first: u32, k: usize| first + (k % sides) as u32;
        for pair in rings.windows(2) {
            let ((r0, apex0), (r1, apex1)) = (pair[0], pair[1]);
            for k in 0..sides {
                match (apex0, apex1) {
                    (false, false) => {
                        let (p, q, r, s) = (idx(r0, k), idx(r0, k + 1), idx(r1, k + 1), idx(r1, k));
                        self.indices.push([p, q, r]);
                        self.indices.push([p, r, s]);
                    }
                    (true, false) => self.indices.push([r0, idx(r1, k + 1), idx(r1, k)]),
                    (false, true) => self.indices.push([idx(r0, k), idx(r0, k + 1), r1]),
                    (true, true) => {}
                }
            }
        }
        if caps {
            let (first, apex) = rings[0];
            if !apex {
                for k in 1..sides - 1 {
                    self.indices.push([first, idx(first, k + 1), idx(first, k)]);
                }
            }
            let (last, apex) = rings[rings.len() - 1];
            if !apex {
                for k in 1..sides - 1 {
                    self.indices.push([last, idx(last, k), idx(last, k + 1)]);
                }
            }
        }
    }

    /// A UV sphere with `sides` around and `rings` from pole to pole (`2·sides·(rings − 1)`
    /// triangles, fans at the poles).
    pub fn sphere(&mut self, center: Vec3, radius: f32, sides: usize, rings: usize) {
        let rings = rings.max(2);
        let profile: Vec<(f32, f32)> = (0..=rings)
            .map(|i| {
                let th = i as f32 / rings as f32 * std::f32::consts::PI;
                let r = if i == 0 || i == rings { 0.0 } else { th.sin() * radius };
                (r, 0.5 - 0.5 * th.cos())
            })
            .collect();
        self.lathe_between(center - Vec3::Y * radius, center + Vec3::Y * radius, &profile, sides, false);
    }

    /// A torus around `axis` through `center` (`2·nu·nv` triangles).
    pub fn torus(&mut self, center: Vec3, axis: Vec3, major: f32, minor: f32, nu: usize, nv: usize) {
        let t = axis.normalize();
        let u = t.any_orthonormal_vector();
        let w = t.cross(u);
        self.grid(nu, nv, true, true, |a, b| {
            let (sa, ca) = (a * std::f32::consts::TAU).sin_cos();
            let (sb, cb) = (b * std::f32::consts::TAU).sin_cos();
            let radial = u * ca + w * sa;
            center + radial * (major + minor * cb) + t * (minor * sb)
        });
    }

    /// A tube of `sides` sides along the polyline `path` (at least 2 points), radius `radius(s)`
    /// for s in [0, 1] along it; ring frames by parallel transport (no twisting). Open ends
    /// (`2·sides·(n − 1)` triangles for n points) unless `caps`.
    pub fn tube(&mut self, path: &[Vec3], radius: impl Fn(f32) -> f32, sides: usize, caps: bool) {
        let n = path.len();
        if n < 2 || sides < 3 {
            return;
        }
        let base = self.positions.len() as u32;
        let tangent = |i: usize| {
            let (a, b) = (path[i.saturating_sub(1)], path[(i + 1).min(n - 1)]);
            (b - a).try_normalize().unwrap_or(Vec3::Y)
        };
        let mut normal = tangent(0).any_orthonormal_vector();
        for (i, &p) in path.iter().enumerate() {
            let t = tangent(i);
            normal = (normal - t * normal.dot(t)).try_normalize().unwrap_or_else(|| t.any_orthonormal_vector());
            let binormal = t.cross(normal);
            let r = radius(i as f32 / (n - 1) as f32);
            for k in 0..sides {
                let (sn, cs) = (k as f32 / sides as f32 * std::f32::consts::TAU).sin_cos();
                self.positions.push(p + (normal * cs + binormal * sn) * r);
            }
        }
        let at = |i: usize, k: usize| base + (i * sides + k % sides) as u32;
        for i in 0..n - 1 {
            for k in 0..sides {
                let (a, b, c, d) = (at(i, k), at(i, k + 1), at(i + 1, k + 1), at(i + 1, k));
                self.indices.push([a, b, c]);
                self.indices.push([a, c, d]);
            }
        }
        if caps {
            for k in 1..sides - 1 {
                self.indices.push([at(0, 0), at(0, k + 1), at(0, k)]);
                self.indices.push([at(n - 1, 0), at(n - 1, k), at(n - 1, k + 1)]);
            }
        }
    }

    /// A closed surface over the unit cube's six faces, each split into `n × n` cells
    /// (`12·n²` triangles); `f` maps a point on the cube `[-1, 1]³` to the surface (e.g.
    /// normalise and displace). `f` runs in parallel and must be pure.
    pub fn cube_sphere(&mut self, n: usize, f: impl Fn(Vec3) -> Vec3 + Sync) {
        self.cube_sphere_cells([n, n, n], f);
    }

    /// [`MeshBuilder::cube_sphere`] with `cells[a]` cells along cube axis a
    /// (`4·(nx·ny + ny·nz + nz·nx)` triangles), for elongated shapes and fine control of the
    /// count. Seam vertices are computed from the same integers on both faces, so the surface is
    /// closed bit for bit.
    pub fn cube_sphere_cells(&mut self, cells: [usize; 3], f: impl Fn(Vec3) -> Vec3 + Sync) {
        let cells = cells.map(|c| c.max(1));
        let mark = self.mark();
        let coord = |i: usize, n: usize| (2 * i as i64 - n as i64) as f32 / n as f32;
        // Face (axis, sign): its u and v axes are chosen so that u × v points outwards.
        for face in 0..6 {
            let axis = face / 2;
            let sign = if face % 2 == 0 { 1.0 } else { -1.0 };
            let (nu, nv) = match axis {
                0 => (cells[1], cells[2]),
                1 => (cells[2], cells[0]),
                _ => (cells[0], cells[1]),
            };
            let base = self.positions.len() as u32;
            for j in 0..=nv {
                for i in 0..=nu {
                    // `+ 0.0` turns -0.0 into 0.0, so mirrored seam vertices match bit for bit.
                    let (a, b) = (coord(i, nu), coord(j, nv));
                    let (a, b) = (a * sign + 0.0, b);
                    let p = match axis {
                        0 => Vec3::new(sign, a, b),
                        1 => Vec3::new(b, sign, a),
                        _ => Vec3::new(a, b, sign),
                    };
                    self.positions.push(p);
                }
            }
            let at = |i: usize, j: usize| base + (j * (nu + 1) + i) as u32;
            for j in 0..nv {
                for i in 0..nu {
                    let (a, b, c, d) = (at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1));
                    self.indices.push([a, b, c]);
                    self.indices.push([a, c, d]);
                }
            }
        }
        self.displace_since(mark, f);
    }

    /// A height field over `[min.0, min.0 + size.0] × [min.1, min.1 + size.1]` (x, z) with
    /// `cells.0 × cells.1` cells, y = `h(x, z)` (`2·cells.0·cells.1` triangles, facing +Y).
    pub fn height_grid(
        &mut self,
        min: (f32, f32),
        size: (f32, f32),
        cells: (usize, usize),
        h: impl Fn(f32, f32) -> f32,
    ) {
        // Rows along -z so that the grid's (u, v) winding faces +Y.
        self.grid(cells.0, cells.1, false, false, |u, v| {
            let (x, z) = (min.0 + u * size.0, min.1 + (1.0 - v) * size.1);
            Vec3::new(x, h(x, z), z)
        });
    }

    pub fn into_parts(self) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        (self.positions, self.indices)
    }
}

/// A camera at `eye` looking at `target`, its up vector `world_up` made orthogonal to the view.
pub fn look_at(name: &str, eye: Vec3, target: Vec3, world_up: Vec3, fov_y_deg: f32) -> Viewpoint {
    let view = (target - eye).normalize();
    let right = view.cross(world_up).try_normalize().unwrap_or_else(|| view.any_orthonormal_vector());
    let up = right.cross(view).normalize();
    Viewpoint { name: name.to_string(), eye, target, up, fov_y_deg }
}

/// Cells `(nx, nz)` of a grid with aspect `sx : sz` holding about `triangles` triangles.
pub fn grid_cells(triangles: f64, sx: f32, sz: f32) -> (usize, usize) {
    let cells = (triangles / 2.0).max(1.0);
    let nx = (cells * (sx / sz) as f64).sqrt().round().max(1.0);
    let nz = (cells / nx).round().max(1.0);
    (nx as usize, nz as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn signed_volume(m: &MeshBuilder) -> f64 {
        m.indices
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| m.positions[i as usize].as_dvec3());
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    /// Every undirected edge used exactly twice, in opposite directions: closed and consistently wound.
    fn assert_closed(m: &MeshBuilder) {
        use std::collections::HashMap;
        let key = |p: Vec3| p.to_array().map(f32::to_bits);
        let mut edges: HashMap<([u32; 3], [u32; 3]), i32> = HashMap::new();
        for t in &m.indices {
            for k in 0..3 {
                let (a, b) = (key(m.positions[t[k] as usize]), key(m.positions[t[(k + 1) % 3] as usize]));
                *edges.entry((a, b)).or_default() += 1;
            }
        }
        for (&(a, b), &c) in &edges {
            assert_eq!(c, 1, "edge used {c} times");
            assert_eq!(edges.get(&(b, a)), Some(&1), "edge without its twin");
        }
    }

    #[test]
    fn cuboid_is_closed_outward_with_the_right_volume() {
        let mut m = MeshBuilder::new();
        m.cuboid(Vec3::ZERO, Vec3::new(1.0, 2.0, 3.0));
        assert_eq!(m.triangle_count(), 12);
        assert_closed(&m);
        assert!((signed_volume(&m) - 6.0).abs() < 1e-9);
        let mut b = MeshBuilder::new();
        b.beam(Vec3::ZERO, Vec3::new(0.0, 0.0, 4.0), 1.0, 0.5, Vec3::Y);
        assert_closed(&b);
        assert!((signed_volume(&b) - 2.0).abs() < 1e-5);
    }

    #[test]
    fn counts_match_the_documented_formulas() {
        let mut m = MeshBuilder::new();
        m.cylinder(Vec3::ZERO, Vec3::Y, 1.0, 8, true);
        assert_eq!(m.triangle_count(), 4 * 8 - 4);
        assert_closed(&m);
        assert!(signed_volume(&m) > 2.0, "cylinder wound inwards");
        let mut s = MeshBuilder::new();
        s.sphere(Vec3::ZERO, 1.0, 12, 8);
        assert_eq!(s.triangle_count(), 2 * 12 * 7);
        assert_closed(&s);
        let v = signed_volume(&s);
        assert!(v > 3.5 && v < 4.19, "sphere volume {v}");
        let mut t = MeshBuilder::new();
        t.torus(Vec3::ZERO, Vec3::Y, 2.0, 0.5, 16, 8);
        assert_eq!(t.triangle_count(), 2 * 16 * 8);
        assert_closed(&t);
        let mut tb = MeshBuilder::new();
        tb.tube(&[Vec3::ZERO, Vec3::X, Vec3::new(2.0, 1.0, 0.0)], |_| 0.1, 5, true);
        assert_eq!(tb.triangle_count(), 2 * 5 * 2 + 2 * 3);
        assert_closed(&tb);
        let mut g = MeshBuilder::new();
        g.height_grid((0.0, 0.0), (2.0, 1.0), (4, 3), |_, _| 0.0);
        assert_eq!(g.triangle_count(), 24);
        let n = g.indices[0].map(|i| g.positions[i as usize]);
        assert!((n[1] - n[0]).cross(n[2] - n[0]).y > 0.0, "height grid faces down");
    }

    #[test]
    fn cube_sphere_is_closed_and_outward() {
        let mut m = MeshBuilder::new();
        m.cube_sphere(7, |p| p.normalize() * 2.0);
        assert_eq!(m.triangle_count(), 12 * 49);
        assert_closed(&m);
        let v = signed_volume(&m);
        let exact = 4.0 / 3.0 * std::f64::consts::PI * 8.0;
        assert!(v > 0.9 * exact && v < exact, "{v} vs {exact}");
    }

    #[test]
    fn anisotropic_cube_sphere_is_closed() {
        let mut m = MeshBuilder::new();
        m.cube_sphere_cells([9, 4, 6], |p| p.normalize() * Vec3::new(3.0, 1.0, 2.0));
        assert_eq!(m.triangle_count(), 4 * (9 * 4 + 4 * 6 + 6 * 9));
        assert_closed(&m);
        assert!(signed_volume(&m) > 0.0);
    }

    #[test]
    fn look_at_up_is_orthogonal() {
        let v = look_at("a", Vec3::ZERO, Vec3::new(1.0, 0.3, 2.0), Vec3::Y, 60.0);
        assert!((v.target - v.eye).normalize().dot(v.up).abs() < 1e-6);
        assert!(v.up.y > 0.0);
        assert_eq!(grid_cells(200.0, 2.0, 1.0), (14, 7));
    }
}
