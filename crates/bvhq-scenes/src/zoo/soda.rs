//! `soda`: SODA (the Soda Hall model) in Aila et al. (2013): an office floor, a long corridor
//! with offices on both sides (partition walls, door openings with lintels), each office with a
//! desk, a chair, a monitor and a bookshelf. The number of offices grows as the square root of
//! the budget; books (thin boxes) fill the shelves until the budget is spent. Views: five at
//! eye height in the corridor and in an office.

use super::furniture::{chair, chair_triangles, room, shelf, sides_within, table, table_triangles};
use super::mesh::{look_at, MeshBuilder};
use super::Built;
use bvhq_core::rng::Rng;
use glam::Vec3;

const OFFICE_W: f32 = 4.0;
const OFFICE_D: f32 = 5.0;
const HALL: f32 = 1.3;
const HEIGHT: f32 = 3.0;

pub(crate) fn build(detail: f64, seed: u64) -> Built {
    let mut rng = Rng::fork(seed, 0x50DA);
    let per_side = ((detail.sqrt() / 20.0) as usize).clamp(3, 300);
    let length = per_side as f32 * OFFICE_W;
    let (z0, z1) = (-HALL - OFFICE_D, HALL + OFFICE_D);
    let mut m = MeshBuilder::with_capacity(detail as usize);
    room(&mut m, Vec3::new(0.0, 0.0, z0), Vec3::new(length, HEIGHT, z1), 0.3);
    let sides = sides_within(detail * 0.35 / (2 * per_side) as f64, 3, 96, |s| table_triangles(s) + chair_triangles(s));
    let mut offices = Vec::new();
    for side in [-1.0f32, 1.0] {
        let wall_z = side * HALL;
        let (wz0, wz1) = if side < 0.0 { (wall_z - 0.1, wall_z) } else { (wall_z, wall_z + 0.1) };
        for k in 0..per_side {
            let x = k as f32 * OFFICE_W;
            // Corridor wall with a door opening 1 m wide, and a lintel above it.
            let door = x + 0.6 + rng.range_f32(0.0, 0.4);
            m.cuboid(Vec3::new(x, 0.0, wz0), Vec3::new(door, HEIGHT, wz1));
            m.cuboid(Vec3::new(door + 1.0, 0.0, wz0), Vec3::new(x + OFFICE_W, HEIGHT, wz1));
            m.cuboid(Vec3::new(door, 2.1, wz0), Vec3::new(door + 1.0, HEIGHT, wz1));
            if k > 0 {
                let (pz0, pz1) = if side < 0.0 { (z0, wall_z) } else { (wall_z, z1) };
                m.cuboid(Vec3::new(x - 0.05, 0.0, pz0), Vec3::new(x + 0.05, HEIGHT, pz1));
            }
            // Desk by the window, chair, monitor, shelf on a partition wall.
            let far = side * (HALL + OFFICE_D - 0.7);
            let desk = Vec3::new(x + 0.5 * OFFICE_W + 0.4, 0.0, far);
            table(&mut m, desk, 0.8, 0.4, 0.74, sides);
            chair(&mut m, desk - Vec3::Z * (side * 0.8), if side < 0.0 { std::f32::consts::PI } else { 0.0 }, sides);
            m.cuboid(desk + Vec3::new(-0.3, 0.74, -0.05), desk + Vec3::new(0.3, 1.1, 0.05));
            m.cuboid(desk + Vec3::new(-0.05, 0.74, -0.15), desk + Vec3::new(0.05, 0.78, 0.15));
            let shelf_back = Vec3::new(x + OFFICE_W - 0.06, 0.0, side * (HALL + 0.5 * OFFICE_D + 0.3));
            shelf(&mut m, shelf_back, Vec3::Z, 2.0, 0.3, 2.2, 6);
            offices.push((Vec3::new(door + 0.5, 0.0, wall_z), desk, shelf_back));
        }
    }
    // Books until the budget is spent, office by office, board by board; the books a board
    // come from what is left of the budget, so the shelves fill evenly.
    let boards = offices.len() * 5;
    let left = (detail - m.triangle_count() as f64).max(0.0);
    let per_board = ((left / 12.0 / boards as f64).ceil() as usize).max(1);
    let w = 1.9 / per_board as f32;
    'fill: for (o, &(_, _, back)) in offices.iter().enumerate() {
        for board in 0..5 {
            let mut r = Rng::fork(seed, (o * 8 + board) as u64);
            let y = 0.1 + 2.05 * board as f32 / 5.0 + 0.015;
            for b in 0..per_board {
                if (m.triangle_count() as f64) >= detail {
                    break 'fill;
                }
                let z = back.z - 0.95 + (b as f32 + 0.5) * w;
                let (h, depth) = (r.range_f32(0.15, 0.3), r.range_f32(0.15, 0.25));
                let x = back.x - 0.03;
                m.cuboid(Vec3::new(x - depth, y, z - 0.45 * w), Vec3::new(x, y + h, z + 0.45 * w));
            }
        }
    }
    let up = Vec3::Y;
    let (door0, desk0, _) = offices[per_side / 2];
    let (door1, desk1, _) = offices[per_side + per_side / 3];
    let inside = door0 + Vec3::new(0.0, 1.7, -1.2);
    let views = vec![
        look_at("corridor_east", Vec3::new(0.6, 1.7, 0.0), Vec3::new(length, 1.5, 0.0), up, 60.0),
        look_at("corridor_west", Vec3::new(length - 0.6, 1.7, 0.2), Vec3::new(0.0, 1.0, -0.3), up, 60.0),
        look_at("door_south", Vec3::new(door0.x - 0.3, 1.7, 0.0), desk0 + Vec3::Y * 0.72, up, 60.0),
        look_at("door_north", Vec3::new(door1.x + 0.2, 1.7, 0.0), desk1 + Vec3::Y * 0.72, up, 60.0),
        look_at("office", inside, desk0 + Vec3::Y * 0.9, up, 65.0),
    ];
    Built { mesh: m, views }
}
