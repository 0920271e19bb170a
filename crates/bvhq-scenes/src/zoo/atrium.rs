//! `atrium`: an architectural interior standing in for SPONZA and SIBENIK (Aila et al. 2013):
//! a 32 × 14 m court with two storeys of arcades on both long sides (turned columns, arches of
//! voussoirs, gallery slabs, balustrades), long plain walls (long thin triangles), a tiled
//! floor, a staircase, hanging curtains (displaced grids) and furniture (tables, chairs,
//! planters). Detail shares of the budget: columns 22%, arches 14%, curtains 14%,
//! furniture 22%, and the floor tiles take the rest. Open to the sky like SPONZA. Views: five at eye height.

use super::furniture::{chair, chair_triangles, planter, sides_within, staircase, table, table_triangles};
use super::mesh::{grid_cells, look_at, MeshBuilder};
use super::noise::fbm;
use super::Built;
use bvhq_core::rng::Rng;
use glam::{Quat, Vec3};

const HALF_L: f32 = 16.0;
const HALF_W: f32 = 7.0;
const ARCADE_Z: f32 = 5.0;

/// Triangles of one [`column`] with `sides`.
pub(crate) fn column_triangles(sides: usize) -> usize {
    let rows = (sides / 2).max(4);
    2 * sides * (rows + 4) + 2 * (sides - 2)
}

/// A turned column from `foot` of `height`: plinth, base torus-like bulge, tapering shaft,
/// capital; `sides` around, about `sides / 2` profile rows.
pub(crate) fn column(m: &mut MeshBuilder, foot: Vec3, height: f32, radius: f32, sides: usize) {
    let rows = (sides / 2).max(4);
    let mut profile = Vec::with_capacity(rows + 4);
    profile.push((1.35 * radius, 0.0));
    profile.push((1.35 * radius, 0.05));
    for i in 0..=rows {
        let t = i as f32 / rows as f32;
        // Entasis: a slight swelling a third of the way up, then the taper.
        let r = radius * (1.0 + 0.06 * (std::f32::consts::PI * t).sin() - 0.12 * t);
        profile.push((r, 0.08 + 0.8 * t));
    }
    profile.push((1.45 * radius, 0.93));
    profile.push((1.45 * radius, 1.0));
    m.lathe_between(foot, foot + Vec3::Y * height, &profile, sides, true);
}

/// A semicircular arch of `voussoirs` boxes springing at `a` and `b` (same height).
pub(crate) fn arch(m: &mut MeshBuilder, a: Vec3, b: Vec3, depth: f32, thickness: f32, voussoirs: usize) {
    let c = 0.5 * (a + b);
    let r = 0.5 * (b - a).length();
    let along = (b - a).normalize();
    for k in 0..voussoirs {
        let th = (k as f32 + 0.5) / voussoirs as f32 * std::f32::consts::PI;
        let dir = -along * th.cos() + Vec3::Y * th.sin();
        let center = c + dir * (r + 0.5 * thickness);
        let half_len = 0.5 * std::f32::consts::PI * r / voussoirs as f32 * 0.97;
        let rot = Quat::from_rotation_arc(Vec3::X, along) * Quat::from_rotation_z(th - std::f32::consts::FRAC_PI_2);
        m.oriented_box(center, Vec3::new(half_len, 0.5 * thickness, 0.5 * depth), rot);
    }
}

pub(crate) fn build(detail: f64, seed: u64) -> Built {
    let mut rng = Rng::fork(seed, 0xA7);
    let mut m = MeshBuilder::with_capacity(detail as usize);
    let (h1, slab, h2) = (4.0, 0.4, 3.2);
    let floor2 = h1 + 1.1 + slab;
    let top = floor2 + h2 + 1.0;

    // Walls, gallery slabs, cornices: a few very long thin boxes.
    m.cuboid(Vec3::new(-HALF_L - 0.5, 0.0, -HALF_W - 0.4), Vec3::new(HALF_L + 0.5, top + 1.5, -HALF_W));
    m.cuboid(Vec3::new(-HALF_L - 0.5, 0.0, HALF_W), Vec3::new(HALF_L + 0.5, top + 1.5, HALF_W + 0.4));
    m.cuboid(Vec3::new(-HALF_L - 0.5, 0.0, -HALF_W), Vec3::new(-HALF_L, top + 1.5, HALF_W));
    m.cuboid(Vec3::new(HALF_L, 0.0, -HALF_W), Vec3::new(HALF_L + 0.5, top + 1.5, HALF_W));
    m.cuboid(Vec3::new(-HALF_L, -0.3, -HALF_W), Vec3::new(HALF_L, -0.02, HALF_W));
    for s in [-1.0f32, 1.0] {
        let (z0, z1) = if s < 0.0 { (-HALF_W, -ARCADE_Z + 0.5) } else { (ARCADE_Z - 0.5, HALF_W) };
        m.cuboid(Vec3::new(-HALF_L, floor2 - slab, z0), Vec3::new(HALF_L, floor2, z1));
        m.cuboid(Vec3::new(-HALF_L, top, z0), Vec3::new(HALF_L, top + 0.3, z1));
        // Balustrade: a rail and posts along the upper gallery edge.
        let z = s * (ARCADE_Z - 0.3);
        m.cuboid(Vec3::new(-HALF_L, floor2 + 0.95, z - 0.06), Vec3::new(HALF_L, floor2 + 1.05, z + 0.06));
        let posts = (detail / 2000.0).sqrt().clamp(8.0, 120.0) as usize;
        for i in 0..posts {
            let x = -HALF_L + (i as f32 + 0.5) * 2.0 * HALF_L / posts as f32;
            m.cuboid(Vec3::new(x - 0.04, floor2, z - 0.04), Vec3::new(x + 0.04, floor2 + 0.95, z + 0.04));
        }
    }

    // Columns and arches, both storeys, both sides.
    let columns = (detail.sqrt() / 10.0).clamp(5.0, 10.0) as usize;
    let column_sides = sides_within(detail * 0.22 / (4 * columns) as f64, 6, 512, column_triangles);
    let arches = 4 * (columns - 1);
    let voussoirs = (detail * 0.14 / (12.0 * arches as f64)).round().clamp(3.0, 4000.0) as usize;
    let spacing = 2.0 * HALF_L / columns as f32;
    for s in [-1.0f32, 1.0] {
        let z = s * ARCADE_Z;
        for (y0, h, r) in [(0.0, h1, 0.32), (floor2, h2, 0.22)] {
            for i in 0..columns {
                let x = -HALF_L + spacing * (i as f32 + 0.5);
                column(&mut m, Vec3::new(x, y0, z), h, r, column_sides);
                if i + 1 < columns {
                    let (a, b) = (Vec3::new(x + 1.4 * r, y0 + h, z), Vec3::new(x + spacing - 1.4 * r, y0 + h, z));
                    arch(&mut m, a, b, 2.0 * r, 0.3, voussoirs);
                }
            }
        }
    }

    // A staircase up to the gallery at the +x end.
    staircase(
        &mut m,
        Vec3::new(HALF_L - 9.0, 0.0, -ARCADE_Z + 2.2),
        Vec3::X,
        1.6,
        20,
        (floor2 / 20.0, 0.4),
        column_sides.min(24),
    );

    // Curtains hanging in the upper arcade: displaced grids.
    let curtains = 6;
    let (cu, cv) = grid_cells(detail * 0.14 / curtains as f64, 2.5, 3.0);
    let s32 = seed as u32;
    for k in 0..curtains {
        let side = if k % 2 == 0 { -1.0 } else { 1.0 };
        let x0 = -HALF_L + 2.0 * HALF_L * (0.12 + 0.3 * (k / 2) as f32);
        let z = side * (ARCADE_Z - 0.05);
        let seed_k = s32.wrapping_add(k as u32 * 7919);
        m.grid(cu, cv, false, false, |u, v| {
            let fold =
                0.12 * (u * 9.0 * std::f32::consts::PI).sin() + 0.05 * fbm(Vec3::new(u * 4.0, v * 3.0, 0.0), 3, seed_k);
            let sway = 0.3 * v * v;
            Vec3::new(x0 + 2.3 * u, top - 0.2 - 3.0 * v, z - side * (fold + sway))
        });
    }

    // Furniture in the court: groups of a table with chairs, and planters; kept clear of the
    // viewpoints' eyes.
    let eyes = eye_points(floor2, spacing);
    let group_sides = (detail * 0.22 / 40.0 / 20.0).sqrt().clamp(4.0, 64.0) as usize;
    let group_tris = table_triangles(group_sides) + 4 * chair_triangles(group_sides);
    let groups = ((detail * 0.15) / group_tris as f64).round().clamp(2.0, 40.0) as usize;
    let foliage = ((detail * 0.07 / 8.0 / 12.0).sqrt()).clamp(2.0, 200.0) as usize;
    let planter_sides = group_sides.max(6);
    let mut placed: Vec<Vec3> = Vec::new();
    let mut tries = 0;
    let planters = (detail.sqrt() / 12.0).clamp(3.0, 8.0) as usize;
    while placed.len() < groups + planters && tries < 4000 {
        tries += 1;
        let p = Vec3::new(rng.range_f32(-HALF_L + 2.0, HALF_L - 10.0), 0.0, rng.range_f32(-3.2, 3.2));
        let clear_of_eyes = eyes.iter().all(|e| Vec3::new(e.x - p.x, 0.0, e.z - p.z).length() > 2.2);
        if !clear_of_eyes || placed.iter().any(|q| (*q - p).length() < 2.4) {
            continue;
        }
        if placed.len() < groups {
            table(&mut m, p, 0.5, 0.5, 0.75, group_sides);
            for c in 0..4 {
                let a = c as f32 * std::f32::consts::FRAC_PI_2;
                let off = Quat::from_rotation_y(a) * Vec3::new(0.0, 0.0, -0.8);
                chair(&mut m, p + off, a, group_sides);
            }
        } else {
            planter(&mut m, p, 0.35, 0.6, planter_sides, foliage, s32.wrapping_add(placed.len() as u32));
        }
        placed.push(p);
    }
    // Floor tiles in the court take what is left of the budget.
    let (tiles_x, tiles_z) =
        grid_cells((detail - m.triangle_count() as f64).max(24.0) / 6.0, 2.0 * HALF_L, 2.0 * (ARCADE_Z + 0.5));
    let (tx, tz) = (2.0 * HALF_L / tiles_x as f32, 2.0 * (ARCADE_Z + 0.5) / tiles_z as f32);
    let gap = 0.04 * tx.min(tz);
    for j in 0..tiles_z {
        for i in 0..tiles_x {
            let x = -HALF_L + tx * i as f32;
            let z = -(ARCADE_Z + 0.5) + tz * j as f32;
            let h = 0.005 + 0.01 * rng.f32();
            m.cuboid(Vec3::new(x + gap, -0.02, z + gap), Vec3::new(x + tx - gap, h, z + tz - gap));
        }
    }

    let up = Vec3::Y;
    let views = vec![
        look_at("court_long", eyes[0], Vec3::new(8.0, 3.0, 1.5), up, 60.0),
        look_at("ground_gallery", eyes[1], Vec3::new(HALF_L - 2.0, 1.2, ARCADE_Z - 0.3), up, 60.0),
        look_at("upper_gallery", eyes[2], Vec3::new(0.0, 0.5, 0.0), up, 60.0),
        look_at("stairs", eyes[3], Vec3::new(HALF_L - 5.0, 2.0, -ARCADE_Z + 2.2), up, 60.0),
        look_at("furniture", eyes[4], Vec3::new(-4.0, 0.4, 0.0), up, 60.0),
    ];
    Built { mesh: m, views }
}

/// Eye points: in the court, in the ground gallery between two columns, on the upper gallery,
/// and two in the court facing the stairs and the furniture.
fn eye_points(floor2: f32, spacing: f32) -> [Vec3; 5] {
    [
        Vec3::new(-HALF_L + 2.0, 1.7, 0.0),
        Vec3::new(-HALF_L + 2.0 * spacing, 1.7, ARCADE_Z + 1.2),
        Vec3::new(HALF_L - 4.5, floor2 + 1.7, -ARCADE_Z - 1.0),
        Vec3::new(-2.0, 1.7, -2.5),
        Vec3::new(2.0, 1.7, 3.0),
    ]
}
