//! `bar`: BAR in Aila et al. (2013): a 14 × 9 m bar room with a long counter (foot rail,
//! stools), back shelves crowded with bottles (surfaces of revolution), tables with chairs,
//! hanging lamps and ceiling beams. Shares of the budget: bottles about 45% (the filler:
//! bottles are added until the budget is spent), stools and lamps 20%, tables 30%.
//! Views: four at eye height.

use super::furniture::{
    bottle, bottle_triangles, chair, chair_triangles, room, shelf, sides_within, table, table_triangles,
};
use super::mesh::{look_at, MeshBuilder};
use super::Built;
use bvhq_core::rng::Rng;
use glam::{Quat, Vec3};

const ROOM: Vec3 = Vec3::new(14.0, 3.2, 9.0);

pub(crate) fn build(detail: f64, seed: u64) -> Built {
    let mut rng = Rng::fork(seed, 0xBA);
    let mut m = MeshBuilder::with_capacity(detail as usize);
    room(&mut m, Vec3::ZERO, ROOM, 0.25);
    for k in 0..7 {
        let x = (k as f32 + 0.5) * ROOM.x / 7.0;
        m.cuboid(Vec3::new(x - 0.12, ROOM.y - 0.3, 0.0), Vec3::new(x + 0.12, ROOM.y, ROOM.z));
    }
    // Counter along the back wall (z small), bottles on shelves behind it.
    let (c0, c1) = (2.0, 12.0);
    m.cuboid(Vec3::new(c0, 0.0, 1.4), Vec3::new(c1, 1.05, 2.0));
    m.cuboid(Vec3::new(c0 - 0.1, 1.05, 1.3), Vec3::new(c1 + 0.1, 1.1, 2.1));
    let sides = sides_within(detail * 0.20 / 40.0 / 3.0, 4, 96, |s| 4 * s - 4);
    m.cylinder(Vec3::new(c0, 0.2, 2.15), Vec3::new(c1, 0.2, 2.15), 0.025, sides, true);
    let stools = 10;
    for k in 0..stools {
        let p = Vec3::new(c0 + (k as f32 + 0.5) * (c1 - c0) / stools as f32, 0.0, 2.6);
        m.lathe_between(p, p + Vec3::Y * 0.05, &[(0.0, 0.0), (0.22, 0.0), (0.2, 1.0), (0.0, 1.0)], sides, false);
        m.cylinder(p, p + Vec3::Y * 0.72, 0.03, sides, false);
        m.cylinder(p + Vec3::Y * 0.72, p + Vec3::Y * 0.78, 0.2, sides, true);
    }
    for k in 0..6 {
        let p = Vec3::new(c0 + (k as f32 + 0.5) * (c1 - c0) / 6.0, ROOM.y, 1.7);
        m.cylinder(p, p - Vec3::Y * 0.9, 0.005, 3, false);
        let shade = [(0.0, 0.0), (0.05, 0.0), (0.18, 0.7), (0.25, 1.0)];
        m.lathe_between(p - Vec3::Y * 0.9, p - Vec3::Y * 1.1, &shade, sides, false);
    }
    // Tables with chairs in the front half.
    let group_sides = sides_within(detail * 0.30 / 8.0, 3, 128, |s| table_triangles(s) + 3 * chair_triangles(s));
    for k in 0..8 {
        let (i, j) = (k % 4, k / 4);
        let p = Vec3::new(2.0 + i as f32 * 3.2, 0.0, 5.0 + j as f32 * 2.6);
        table(&mut m, p, 0.4, 0.4, 0.75, group_sides);
        for c in 0..3 {
            let a = c as f32 / 3.0 * std::f32::consts::TAU + rng.range_f32(-0.2, 0.2);
            chair(&mut m, p + Quat::from_rotation_y(a) * Vec3::new(0.0, 0.0, -0.7), a, group_sides);
        }
    }
    let shelves = 5;
    shelf(&mut m, Vec3::new(0.5 * ROOM.x, 0.0, 0.0), Vec3::X, ROOM.x - 2.0, 0.35, 2.6, shelves);
    // Bottles until the budget is spent, row by row on the shelves.
    let bottle_sides = ((detail.sqrt() / 12.0) as usize).clamp(6, 64);
    let per_shelf_row =
        ((detail * 0.45 / bottle_triangles(bottle_sides) as f64) / (shelves as f64 * 2.0)).ceil().max(8.0) as usize;
    let mut k = 0usize;
    while (m.triangle_count() as f64) < detail && k < 2_000_000 {
        let row = (k / per_shelf_row) % (shelves * 2);
        let (level, depth_row) = (row / 2, row % 2);
        let slot = k % per_shelf_row;
        let y = 0.1 + (2.6 - 0.15) * level as f32 / (shelves - 1) as f32 + 0.015;
        let x = 1.05 + (ROOM.x - 2.1) * (slot as f32 + 0.5) / per_shelf_row as f32;
        let pitch = (ROOM.x - 2.1) / per_shelf_row as f32;
        let radius = (0.4 * pitch).min(0.045);
        let height = if level + 1 == shelves { 0.3 } else { rng.range_f32(0.18, 0.4).min(0.6) };
        let z = 0.1 + 0.15 * depth_row as f32 + 0.02 * (k / (per_shelf_row * shelves * 2)) as f32;
        bottle(&mut m, Vec3::new(x, y, z), height, radius, bottle_sides);
        k += 1;
    }
    let up = Vec3::Y;
    let views = vec![
        look_at("entrance", Vec3::new(13.0, 1.7, 8.3), Vec3::new(6.0, 1.2, 1.0), up, 60.0),
        look_at("at_the_counter", Vec3::new(7.0, 1.6, 3.4), Vec3::new(5.0, 1.3, 0.15), up, 60.0),
        look_at("behind_the_counter", Vec3::new(3.0, 1.7, 0.9), Vec3::new(6.0, 0.7, 5.0), up, 60.0),
        look_at("tables", Vec3::new(0.8, 1.7, 8.2), Vec3::new(5.2, 0.73, 5.0), up, 60.0),
    ];
    Built { mesh: m, views }
}
