//! `conference`: CONFERENCE in Aila et al. (2013): a simple room with many repeated tables and
//! chairs. Table groups (a table, four chairs) on a grid at a 3.2 m pitch, the room sized to
//! hold them; a podium and screen at the front, wall panels and ceiling lights. The budget sets
//! the number of groups (about the square root of the budget) and the tessellation of their
//! round parts; 10% goes to panels and lights. Views: five at eye height between the groups.

use super::furniture::{chair, chair_triangles, room, sides_within, table, table_triangles};
use super::mesh::{look_at, MeshBuilder};
use super::Built;
use bvhq_core::rng::Rng;
use glam::{Quat, Vec3};

const PITCH: f32 = 3.2;

/// The point at arc length `s` along the room's walls (counter-clockwise from the `max.z`
/// wall's `min.x` end) at floor height, and the wall's inward normal there.
fn wall_point(min: Vec3, max: Vec3, s: f32) -> (Vec3, Vec3) {
    let (wx, wz) = (max.x - min.x, max.z - min.z);
    if s < wx {
        (Vec3::new(min.x + s, 0.0, max.z), Vec3::NEG_Z)
    } else if s < wx + wz {
        (Vec3::new(max.x, 0.0, max.z - (s - wx)), Vec3::NEG_X)
    } else if s < 2.0 * wx + wz {
        (Vec3::new(max.x - (s - wx - wz), 0.0, min.z), Vec3::Z)
    } else {
        (Vec3::new(min.x, 0.0, (min.z + (s - 2.0 * wx - wz)).min(max.z)), Vec3::X)
    }
}

pub(crate) fn build(detail: f64, seed: u64) -> Built {
    let mut rng = Rng::fork(seed, 0xC0);
    let groups = (detail.sqrt() / 3.0).clamp(6.0, 600.0) as usize;
    let cols = ((groups as f32 * 1.6).sqrt().ceil() as usize).max(2);
    let rows = groups.div_ceil(cols);
    let group_cost = |s: usize| table_triangles(s) + 4 * chair_triangles(s);
    let sides = sides_within(detail * 0.9 / groups as f64, 3, 256, group_cost);
    let (front, back) = (4.0, 2.0);
    let min = Vec3::new(-front, 0.0, 0.0);
    let max = Vec3::new(cols as f32 * PITCH + back, 3.5, rows as f32 * PITCH);
    let mut m = MeshBuilder::with_capacity(detail as usize);
    room(&mut m, min, max, 0.3);
    // Podium and screen at the front wall.
    m.cuboid(Vec3::new(-front, 0.0, 0.3 * max.z), Vec3::new(-front + 2.0, 0.4, 0.7 * max.z));
    m.cuboid(Vec3::new(-front, 1.0, 0.25 * max.z), Vec3::new(-front + 0.05, 3.0, 0.75 * max.z));
    for i in 0..groups {
        let (c, r) = (i % cols, i / cols);
        let p = Vec3::new((c as f32 + 0.5) * PITCH, 0.0, (r as f32 + 0.5) * PITCH);
        let turn = rng.range_f32(-0.08, 0.08);
        table(&mut m, p, 0.6, 0.45, 0.74, sides);
        for k in 0..4 {
            let a = k as f32 * std::f32::consts::FRAC_PI_2 + turn + rng.range_f32(-0.15, 0.15);
            let off = Quat::from_rotation_y(a) * Vec3::new(0.0, 0.0, -0.8 - 0.15 * rng.f32());
            chair(&mut m, p + off, a, sides);
        }
    }
    // Wall panels and ceiling lights share the rest.
    let rest = (detail - m.triangle_count() as f64).max(0.0) / 12.0;
    let lights = (rest * 0.3) as usize;
    let panels = (rest * 0.7) as usize;
    let perimeter = 2.0 * (max.x - min.x + max.z - min.z);
    let step = perimeter / panels.max(1) as f32;
    for k in 0..panels {
        let (a, b) = wall_point(min, max, (k as f32 + 0.5) * step);
        let half = Vec3::new(0.45 * step, 0.9, 0.02);
        let rot = Quat::from_rotation_arc(Vec3::Z, b);
        m.oriented_box(a + b * 0.02 + Vec3::Y * 1.6, half, rot);
    }
    let (lx, lz) = super::mesh::grid_cells(2.0 * lights as f64, max.x - min.x, max.z - min.z);
    for j in 0..lz {
        for i in 0..lx {
            let x = min.x + (i as f32 + 0.5) * (max.x - min.x) / lx as f32;
            let z = min.z + (j as f32 + 0.5) * (max.z - min.z) / lz as f32;
            m.cuboid(Vec3::new(x - 0.3, 3.42, z - 0.3), Vec3::new(x + 0.3, 3.5, z + 0.3));
        }
    }

    // Eyes between four groups (free space), looking at tables.
    let gap = |c: usize, r: usize| Vec3::new(c as f32 * PITCH, 1.7, r as f32 * PITCH);
    let table_top = |c: usize, r: usize| Vec3::new((c as f32 + 0.5) * PITCH, 0.73, (r as f32 + 0.5) * PITCH);
    let (cl, rl) = (cols - 1, rows - 1);
    let up = Vec3::Y;
    let views = vec![
        look_at("back_corner", Vec3::new(max.x - 0.8, 1.7, max.z - 0.8), table_top(0, 0), up, 60.0),
        look_at("aisle", gap(1, (rows / 2).max(1)), table_top(cl, rows / 2), up, 60.0),
        look_at("from_podium", Vec3::new(-front + 1.0, 2.1, 0.5 * max.z), table_top(cl / 2, rl / 2), up, 60.0),
        look_at(
            "side_wall",
            Vec3::new(cols as f32 * PITCH * 0.5, 1.7, 0.3),
            table_top(cl / 2 + 1, rl.min(1)),
            up,
            60.0,
        ),
        look_at("podium_view", gap(cols / 2, (rows / 2).max(1)), Vec3::new(-front + 0.02, 2.0, 0.5 * max.z), up, 60.0),
    ];
    Built { mesh: m, views }
}
