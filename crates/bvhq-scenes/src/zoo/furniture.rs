//! Furniture shared by the interior kinds (`atrium`, `conference`, `bar`, `soda`, `mixed`):
//! tables, chairs, planters, bottles, shelves, staircases. `sides` is the tessellation of round
//! parts, so a kind scales detail by passing more sides; each function returns nothing and
//! appends to the builder. Sizes in metres, +Y up, items stand on `floor.y`.

use super::mesh::MeshBuilder;
use super::noise::fbm;
use glam::{Quat, Vec3};

/// Triangles of one [`table`] with `sides`.
pub fn table_triangles(sides: usize) -> usize {
    12 + 4 * (4 * sides - 4)
}

/// A table: a top slab `2·half_x × 2·half_z` at `height` on four round legs.
pub fn table(m: &mut MeshBuilder, floor: Vec3, half_x: f32, half_z: f32, height: f32, sides: usize) {
    let top = 0.04;
    m.cuboid(floor + Vec3::new(-half_x, height - top, -half_z), floor + Vec3::new(half_x, height, half_z));
    for (sx, sz) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
        let p = floor + Vec3::new(sx * (half_x - 0.08), 0.0, sz * (half_z - 0.08));
        m.cylinder(p, p + Vec3::Y * (height - top), 0.03, sides, true);
    }
}

/// Triangles of one [`chair`] with `sides`.
pub fn chair_triangles(sides: usize) -> usize {
    36 + 4 * (4 * sides - 4)
}

/// A chair on the floor at `floor`, its back towards `-facing` (angle about +Y, radians; at 0
/// the sitter looks along +Z): a seat, a back rest with a top rail, round legs.
pub fn chair(m: &mut MeshBuilder, floor: Vec3, facing: f32, sides: usize) {
    let mark = m.mark();
    let (w, d, seat) = (0.22, 0.22, 0.45);
    m.cuboid(Vec3::new(-w, seat - 0.04, -d), Vec3::new(w, seat, d));
    m.cuboid(Vec3::new(-w, seat, -d - 0.03), Vec3::new(w, seat + 0.42, -d));
    m.cuboid(Vec3::new(-w - 0.01, seat + 0.42, -d - 0.04), Vec3::new(w + 0.01, seat + 0.47, -d + 0.01));
    for (sx, sz) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
        let p = Vec3::new(sx * (w - 0.03), 0.0, sz * (d - 0.03));
        m.cylinder(p, p + Vec3::Y * (seat - 0.04), 0.018, sides, true);
    }
    m.transform_since(mark, &glam::Affine3A::from_rotation_translation(Quat::from_rotation_y(facing), floor));
}

/// A pot (surface of revolution, open at the top) with a noise-displaced bush (`12·foliage²`
/// triangles) sitting in it.
pub fn planter(m: &mut MeshBuilder, floor: Vec3, radius: f32, height: f32, sides: usize, foliage: usize, seed: u32) {
    let profile =
        [(0.0, 0.0), (0.7 * radius, 0.0), (0.8 * radius, 0.15), (radius, 0.8), (1.1 * radius, 0.95), (radius, 1.0)];
    m.lathe_between(floor, floor + Vec3::Y * height, &profile, sides, false);
    let c = floor + Vec3::Y * (height + 0.9 * radius);
    let r = 1.3 * radius;
    m.cube_sphere(foliage.max(1), move |p| {
        let d = p.normalize();
        c + d * r * (1.0 + 0.35 * fbm(d * 2.5, 4, seed))
    });
}

/// Triangles of one [`bottle`] with `sides`.
pub fn bottle_triangles(sides: usize) -> usize {
    2 * sides * 6 + sides
}

/// A bottle: body, shoulder, neck, closed bottom (apex) and open mouth.
pub fn bottle(m: &mut MeshBuilder, floor: Vec3, height: f32, radius: f32, sides: usize) {
    let r = radius;
    let profile = [(0.0, 0.0), (r, 0.0), (r, 0.55), (0.9 * r, 0.65), (0.4 * r, 0.75), (0.3 * r, 0.8), (0.3 * r, 1.0)];
    m.lathe_between(floor, floor + Vec3::Y * height, &profile, sides.max(3), false);
}

/// A shelf unit with its back centred on `floor`, `width` wide along `along` (unit,
/// horizontal), `depth` deep towards `along × Y`, `shelves` boards from the floor to `height`,
/// with two side panels (12 triangles a board).
pub fn shelf(m: &mut MeshBuilder, floor: Vec3, along: Vec3, width: f32, depth: f32, height: f32, shelves: usize) {
    let out = along.cross(Vec3::Y).normalize();
    let rot = Quat::from_rotation_arc(Vec3::X, along);
    let mid = floor + out * (0.5 * depth);
    for i in 0..shelves {
        let y = 0.1 + (height - 0.15) * i as f32 / (shelves.max(2) - 1) as f32;
        m.oriented_box(mid + Vec3::Y * y, Vec3::new(0.5 * width, 0.015, 0.5 * depth), rot);
    }
    for s in [-1.0, 1.0] {
        m.oriented_box(
            mid + along * (s * 0.5 * width) + Vec3::Y * (0.5 * height),
            Vec3::new(0.015, 0.5 * height, 0.5 * depth),
            rot,
        );
    }
}

/// A straight staircase of `steps` boxes, each `step.0` higher and `step.1` further along
/// `dir` (unit, horizontal) from `foot`, `width` wide, with a round hand rail on each side.
pub fn staircase(m: &mut MeshBuilder, foot: Vec3, dir: Vec3, width: f32, steps: usize, step: (f32, f32), sides: usize) {
    let (rise, run) = step;
    let rot = Quat::from_rotation_arc(Vec3::Z, dir);
    for i in 0..steps {
        // Step i is a solid block from the floor up to its tread.
        let c = foot + dir * (run * (i as f32 + 0.5));
        let h = rise * (i as f32 + 1.0);
        m.oriented_box(c + Vec3::Y * (0.5 * h), Vec3::new(0.5 * width, 0.5 * h, 0.5 * run), rot);
    }
    let side = Vec3::Y.cross(dir).normalize();
    for s in [-1.0, 1.0] {
        let off = side * (s * 0.5 * width);
        let a = foot + off + Vec3::Y * 0.9;
        let b = foot + off + dir * (run * steps as f32) + Vec3::Y * (0.9 + rise * steps as f32);
        m.cylinder(a, b, 0.025, sides, true);
        for k in 0..=steps / 4 {
            let t = (4 * k).min(steps) as f32;
            let p = foot + off + dir * (run * (t.max(0.5) - 0.5)) + Vec3::Y * (rise * t.max(1.0));
            let q = a + (b - a) * ((run * (t.max(0.5) - 0.5)) / (run * steps as f32));
            m.cylinder(p, q, 0.015, sides, false);
        }
    }
}

/// A closed room `[min, max]` (inner faces): floor, ceiling and four walls as slabs `wall`
/// thick outside the box (12 triangles each: the long thin triangles of architecture).
pub fn room(m: &mut MeshBuilder, min: Vec3, max: Vec3, wall: f32) {
    let w = wall;
    m.cuboid(Vec3::new(min.x - w, min.y - w, min.z - w), Vec3::new(max.x + w, min.y, max.z + w));
    m.cuboid(Vec3::new(min.x - w, max.y, min.z - w), Vec3::new(max.x + w, max.y + w, max.z + w));
    m.cuboid(Vec3::new(min.x - w, min.y, min.z - w), Vec3::new(max.x + w, max.y, min.z));
    m.cuboid(Vec3::new(min.x - w, min.y, max.z), Vec3::new(max.x + w, max.y, max.z + w));
    m.cuboid(Vec3::new(min.x - w, min.y, min.z), Vec3::new(min.x, max.y, max.z));
    m.cuboid(Vec3::new(max.x, min.y, min.z), Vec3::new(max.x + w, max.y, max.z));
}

/// The largest tessellation `sides` (at least `min`) whose `cost(sides)` fits in `budget`.
pub fn sides_within(budget: f64, min: usize, max: usize, cost: impl Fn(usize) -> usize) -> usize {
    let mut s = min;
    while s < max && (cost(s + 1) as f64) <= budget {
        s += 1;
    }
    s
}
