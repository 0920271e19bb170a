//! `mixed`: SANMIGUEL in Aila et al. (2013), architecture with fine detail and vegetation: a
//! courtyard house. A 24 m square courtyard ringed by an arcade (turned columns, arches of
//! voussoirs) in front of two-storey walls with window frames, a tiled floor, a fountain, trees
//! with leaves, planters, and tables with chairs set with plates, cups and bottles. Shares of
//! the budget: architecture 25%, trees 30%, planters 12%, tables 15%, tableware the rest (the
//! filler: place settings are added until the budget is spent). Views: six at eye height.

use super::atrium::{arch, column};
use super::furniture::{bottle, chair, chair_triangles, planter, sides_within, table, table_triangles};
use super::mesh::{grid_cells, look_at, MeshBuilder};
use super::vegetation::tree;
use super::Built;
use bvhq_core::rng::Rng;
use glam::{Quat, Vec3};

const HALF: f32 = 12.0;
const ARCADE: f32 = 3.0;

pub(crate) fn build(detail: f64, seed: u64) -> Built {
    let mut rng = Rng::fork(seed, 0x5A);
    let mut m = MeshBuilder::with_capacity(detail as usize);
    let outer = HALF + ARCADE;
    let wall_h = 8.0;
    // Ground slab, house walls behind the arcade, the arcade roof.
    m.cuboid(Vec3::new(-outer - 1.0, -0.3, -outer - 1.0), Vec3::new(outer + 1.0, -0.02, outer + 1.0));
    for rot in 0..4 {
        let q = Quat::from_rotation_y(rot as f32 * std::f32::consts::FRAC_PI_2);
        let mark = m.mark();
        m.cuboid(Vec3::new(-outer - 0.4, 0.0, -outer - 0.4), Vec3::new(outer + 0.4, wall_h, -outer));
        m.cuboid(Vec3::new(-outer, 3.6, -outer), Vec3::new(outer, 3.9, -HALF + 0.3));
        // Window frames on the upper floor of the house wall (above the arcade roof).
        let windows = (detail.sqrt() / 40.0).clamp(2.0, 40.0) as usize;
        for w in 0..windows {
            let x = -outer + (w as f32 + 0.5) * 2.0 * outer / windows as f32;
            let (hw, y0, y1) = (0.3 * outer / windows as f32, 4.6, 6.8);
            m.cuboid(Vec3::new(x - hw, y0, -outer), Vec3::new(x + hw, y0 + 0.08, -outer + 0.15));
            m.cuboid(Vec3::new(x - hw, y1, -outer), Vec3::new(x + hw, y1 + 0.08, -outer + 0.15));
            m.cuboid(Vec3::new(x - hw, y0, -outer), Vec3::new(x - hw + 0.08, y1, -outer + 0.15));
            m.cuboid(Vec3::new(x + hw - 0.08, y0, -outer), Vec3::new(x + hw, y1, -outer + 0.15));
        }
        m.transform_since(mark, &glam::Affine3A::from_quat(q));
    }
    // Arcade: columns and arches on all four sides.
    let per_side = (detail.sqrt() / 25.0).clamp(3.0, 8.0) as usize;
    let sides = (detail * 0.12 / (4 * per_side) as f64).sqrt().clamp(6.0, 400.0) as usize;
    let voussoirs = (detail * 0.08 / (12 * 4 * per_side) as f64).round().clamp(3.0, 3000.0) as usize;
    let spacing = 2.0 * HALF / per_side as f32;
    for rot in 0..4 {
        let q = Quat::from_rotation_y(rot as f32 * std::f32::consts::FRAC_PI_2);
        let mark = m.mark();
        for i in 0..per_side {
            let x = -HALF + spacing * i as f32;
            column(&mut m, Vec3::new(x, 0.0, -HALF), 3.0, 0.22, sides);
            arch(
                &mut m,
                Vec3::new(x + 0.3, 3.0, -HALF),
                Vec3::new(x + spacing - 0.3, 3.0, -HALF),
                0.45,
                0.25,
                voussoirs,
            );
        }
        m.transform_since(mark, &glam::Affine3A::from_quat(q));
    }
    // Floor tiles in the courtyard.
    let (tx, tz) = grid_cells(detail * 0.05 / 6.0, 1.0, 1.0);
    let (sx, sz) = (2.0 * HALF / tx as f32, 2.0 * HALF / tz as f32);
    for j in 0..tz {
        for i in 0..tx {
            let (x, z) = (-HALF + sx * i as f32, -HALF + sz * j as f32);
            m.cuboid(Vec3::new(x + 0.03 * sx, -0.02, z + 0.03 * sz), Vec3::new(x + 0.97 * sx, 0.01, z + 0.97 * sz));
        }
    }
    // Fountain.
    let fountain = [(0.0, 0.0), (2.0, 0.0), (2.0, 0.15), (1.8, 0.2), (0.3, 0.25), (0.25, 0.8), (0.7, 0.85), (0.0, 1.0)];
    m.lathe_between(Vec3::ZERO, Vec3::Y * 1.4, &fountain, sides.max(12), false);

    let eyes = [
        Vec3::new(-8.5, 1.7, 8.5),
        Vec3::new(8.0, 1.7, -3.0),
        Vec3::new(-HALF - 1.5, 1.7, -2.0),
        Vec3::new(3.5, 1.7, HALF + 1.5),
        Vec3::new(0.0, 1.7, -6.5),
        Vec3::new(-4.0, 1.7, -9.0),
    ];
    let clear = |p: Vec3, r: f32| eyes.iter().all(|e| Vec3::new(e.x - p.x, 0.0, e.z - p.z).length() > r);
    // Trees at four spots, planters around the fountain.
    let tree_spots =
        [Vec3::new(-7.0, 0.0, -7.0), Vec3::new(7.0, 0.0, -8.0), Vec3::new(7.5, 0.0, 7.0), Vec3::new(-7.0, 0.0, 3.0)];
    let tree_sides = (sides / 2).clamp(4, 24);
    let tree_structure = 2.0 * tree_sides as f64 * 6.0 + 9.0 * (2.0 * (tree_sides / 2).max(3) as f64 * 4.0 + 24.0);
    let trees = (detail.sqrt() / 40.0).clamp(2.0, 4.0) as usize;
    let leaves = ((detail * 0.30 / trees as f64 - tree_structure) / 2.0).max(20.0) as usize;
    for (k, &p) in tree_spots.iter().take(trees).enumerate() {
        let mut r = Rng::fork(seed, 100 + k as u64);
        let height = r.range_f32(6.0, 8.0);
        tree(&mut m, &mut r, p, height, leaves, tree_sides);
    }
    let foliage = (detail * 0.12 / 6.0 / 12.0).sqrt().clamp(2.0, 300.0) as usize;
    let planters = (detail.sqrt() / 25.0).clamp(4.0, 8.0) as u32;
    for k in 0..planters {
        let a = k as f32 / planters as f32 * std::f32::consts::TAU;
        let p = Vec3::new(3.2 * a.cos(), 0.0, 3.2 * a.sin());
        planter(&mut m, p, 0.3, 0.5, sides.max(8), foliage, seed as u32 + k);
    }
    // Tables under the arcade and in the courtyard.
    let group_sides = sides_within(detail * 0.15 / (detail.sqrt() / 15.0).clamp(4.0, 12.0), 3, 96, |s| {
        table_triangles(s) + 2 * chair_triangles(s)
    });
    let mut tables = Vec::new();
    let mut tries = 0;
    let table_count = (detail.sqrt() / 15.0).clamp(4.0, 12.0) as usize;
    while tables.len() < table_count && tries < 2000 {
        tries += 1;
        let p = if tables.len() % 2 == 0 {
            let t = rng.range_f32(-HALF + 1.0, HALF - 1.0);
            Quat::from_rotation_y(rng.below(4) as f32 * std::f32::consts::FRAC_PI_2) * Vec3::new(t, 0.0, -HALF - 1.5)
        } else {
            Vec3::new(rng.range_f32(-HALF + 1.5, HALF - 1.5), 0.0, rng.range_f32(-HALF + 1.5, HALF - 1.5))
        };
        let near_tree = tree_spots.iter().any(|t| (*t - p).length() < 4.0) || p.length() < 4.5;
        if near_tree || !clear(p, 2.0) || tables.iter().any(|q: &Vec3| (*q - p).length() < 2.5) {
            continue;
        }
        let a = rng.range_f32(0.0, std::f32::consts::TAU);
        table(&mut m, p, 0.45, 0.45, 0.75, group_sides);
        for c in [0.0, std::f32::consts::PI] {
            chair(&mut m, p + Quat::from_rotation_y(a + c) * Vec3::new(0.0, 0.0, -0.75), a + c, group_sides);
        }
        tables.push(p);
    }
    // Place settings until the budget is spent: plate, cup, sometimes a bottle.
    let ware_sides = ((detail.sqrt() / 10.0) as usize).clamp(6, 128);
    let mut k = 0;
    while (m.triangle_count() as f64) < detail && k < 4_000_000 && !tables.is_empty() {
        let mut r = Rng::fork(seed, 10_000 + k as u64);
        let t = tables[k % tables.len()];
        let ring = k / tables.len();
        let a = r.range_f32(0.0, std::f32::consts::TAU);
        let rad = 0.08 + 0.3 * (ring as f32 * 0.618).fract();
        let p = t + Vec3::new(a.cos() * rad, 0.75, a.sin() * rad);
        match r.below(3) {
            0 => m.lathe_between(
                p,
                p + Vec3::Y * 0.02,
                &[(0.0, 0.0), (0.06, 0.0), (0.11, 1.0), (0.1, 1.0)],
                ware_sides,
                false,
            ),
            1 => m.lathe_between(
                p,
                p + Vec3::Y * 0.09,
                &[(0.0, 0.0), (0.03, 0.0), (0.04, 1.0), (0.037, 1.0)],
                ware_sides,
                false,
            ),
            _ => bottle(&mut m, p, 0.3, 0.035, ware_sides),
        }
        k += 1;
    }

    let up = Vec3::Y;
    let views = vec![
        look_at("courtyard_corner", eyes[0], Vec3::new(7.0, 2.0, -8.0), up, 60.0),
        look_at("by_the_trees", eyes[1], Vec3::new(0.0, 0.7, 0.0), up, 60.0),
        look_at("west_arcade", eyes[2], Vec3::new(-HALF - 1.5, 1.0, HALF), up, 60.0),
        look_at("south_arcade", eyes[3], Vec3::new(-HALF, 2.0, HALF + 1.0), up, 60.0),
        look_at("fountain", eyes[4], Vec3::new(0.0, 1.2, 0.0), up, 60.0),
        look_at("tree", eyes[5], tree_spots[0] + Vec3::Y, up, 60.0),
    ];
    Built { mesh: m, views }
}
