//! `scanned`: a finely tessellated scanned object (DRAGON, BUDDHA, ARMADILLO in Aila et al. 2013).
//!
//! A closed cube-sphere (`4·(xy + yz + zx)` triangles for x, y, z cells along the axes, in
//! the body's proportions, picked to land on the budget) displaced along the sphere's
//! normal by two layers of gradient-noise fbm: broad lobes (3 octaves, ±30%) and fine grain
//! (3–8 octaves, growing with the tessellation, ±8%), stretched to a 3 : 2 : 1.6 body. Being
//! star-shaped about its centre it never self-intersects. Views: three around the object.

use super::mesh::MeshBuilder;
use super::noise::fbm;
use super::Built;
use glam::Vec3;

pub(crate) fn build(detail: f64, seed: u64) -> Built {
    // Cells along x, y, z in about the body's 1.5 : 1 : 0.8 proportions, the triple whose
    // count 4·(xy + yz + zx) is nearest the budget.
    let base = (detail / (4.0 * (1.5 + 0.8 + 1.2))).sqrt();
    let near = |k: f64| (k * base).round().max(2.0) as i64;
    let mut best = ([2usize; 3], f64::INFINITY);
    for dx in -2..=2 {
        for dy in -2..=2 {
            for dz in -2..=2 {
                let c = [near(1.5) + dx, near(1.0) + dy, near(0.8) + dz].map(|v| v.max(1) as usize);
                let tris = 4 * (c[0] * c[1] + c[1] * c[2] + c[2] * c[0]);
                let off = (tris as f64 - detail).abs();
                if off < best.1 {
                    best = (c, off);
                }
            }
        }
    }
    let cells = best.0;
    let n = cells[1];
    // More fine octaves as the surface gets finer, one per doubling of the resolution, the
    // finest about six cells across (3..=8 octaves).
    let fine_octaves = (1.0 + (n as f32 / 42.0).log2()).clamp(3.0, 8.0) as u32;
    let s = seed as u32 ^ (seed >> 32) as u32;
    let mut mesh = MeshBuilder::with_capacity(detail as usize);
    mesh.cube_sphere_cells(cells, |p| {
        let dir = p.normalize();
        let lobes = 0.30 * fbm(dir * 1.3 + Vec3::splat(11.0), 3, s);
        let grain = 0.08 * fbm(dir * 7.0 - Vec3::splat(5.0), fine_octaves, s.wrapping_add(0x5EED));
        dir * (1.0 + lobes + grain) * Vec3::new(1.5, 1.0, 0.8)
    });
    Built { mesh, views: Vec::new() }
}
