//! `city`: large spatial extent (CITY, BABYLONIAN, ARABIC, ITALIAN in Aila et al. 2013): a grid
//! of 64 m blocks between 14 m streets, three by three lots a block, one building a lot:
//! setback towers whose height falls off from the centre (6–170 m), a ledge at every floor,
//! vertical fins on the facades (more with the budget), water tanks and plant boxes on the roofs,
//! kerbed sidewalks on a ground slab. The budget sets the fins per facade and the extent: lots
//! are built from the centre outwards until it is spent. Views: four from street level at intersections, two aerial.

use super::mesh::{look_at, MeshBuilder};
use super::Built;
use bvhq_core::rng::Rng;
use glam::Vec3;

const BLOCK: f32 = 64.0;
const STREET: f32 = 14.0;
const LOTS: usize = 3;
const FLOOR: f32 = 3.5;

/// One building on the footprint `[x0, x1] × [z0, z1]`; returns its centre at half height.
fn building(m: &mut MeshBuilder, rng: &mut Rng, foot: [f32; 4], height: f32, fins: usize, sides: usize) -> Vec3 {
    let [mut x0, mut z0, mut x1, mut z1] = foot;
    let tiers = if height > 40.0 { 1 + rng.below(3) as usize } else { 1 };
    let mut y = 0.0;
    for t in 0..tiers {
        let top = if t + 1 == tiers { height } else { y + (height - y) * rng.range_f32(0.45, 0.7) };
        m.cuboid(Vec3::new(x0, y, z0), Vec3::new(x1, top, z1));
        let mut f = y + FLOOR;
        while f < top - 1.0 {
            m.cuboid(Vec3::new(x0 - 0.2, f, z0 - 0.2), Vec3::new(x1 + 0.2, f + 0.3, z1 + 0.2));
            f += FLOOR;
        }
        for k in 0..fins {
            let s = (k as f32 + 0.5) / fins as f32;
            let (x, z) = (x0 + (x1 - x0) * s, z0 + (z1 - z0) * s);
            m.cuboid(Vec3::new(x - 0.15, y, z0 - 0.35), Vec3::new(x + 0.15, top, z0));
            m.cuboid(Vec3::new(x - 0.15, y, z1), Vec3::new(x + 0.15, top, z1 + 0.35));
            m.cuboid(Vec3::new(x0 - 0.35, y, z - 0.15), Vec3::new(x0, top, z + 0.15));
            m.cuboid(Vec3::new(x1, y, z - 0.15), Vec3::new(x1 + 0.35, top, z + 0.15));
        }
        y = top;
        let (sx, sz) = (0.15 * (x1 - x0), 0.15 * (z1 - z0));
        (x0, z0, x1, z1) = (x0 + sx, z0 + sz, x1 - sx, z1 - sz);
    }
    // Roof clutter: a water tank on legs and plant boxes.
    let (cx, cz) = (0.5 * (x0 + x1), 0.5 * (z0 + z1));
    if rng.f32() < 0.6 {
        let r = 0.12 * (x1 - x0).min(z1 - z0);
        let base = Vec3::new(cx + rng.range_f32(-0.2, 0.2) * (x1 - x0), height, cz);
        for (dx, dz) in [(-0.7, -0.7), (0.7, -0.7), (0.7, 0.7), (-0.7, 0.7)] {
            let p = base + Vec3::new(dx * r, 0.0, dz * r);
            m.cylinder(p, p + Vec3::Y * 2.0, 0.08, sides.min(8), false);
        }
        let profile = [(r, 0.0), (r, 0.8), (0.0, 1.0)];
        m.lathe_between(base + Vec3::Y * 2.0, base + Vec3::Y * (2.0 + 1.6 * r), &profile, sides, true);
    }
    for _ in 0..1 + rng.below(3) {
        let (px, pz) = (rng.range_f32(x0, x1 - 2.0), rng.range_f32(z0, z1 - 2.0));
        m.cuboid(Vec3::new(px, height, pz), Vec3::new(px + 2.0, height + 1.2, pz + 1.5));
    }
    Vec3::new(0.5 * (foot[0] + foot[2]), 0.5 * height, 0.5 * (foot[1] + foot[3]))
}

pub(crate) fn build(detail: f64, seed: u64) -> Built {
    // Facade fins grow with the budget; the rest of the budget sets the number of lots.
    let fins = ((detail.sqrt() / 250.0) as usize).min(24);
    let sides = (6.0 + detail.sqrt() / 40.0).min(48.0) as usize;
    let per_building =
        12.0 * 1.6 + 12.0 * 9.0 + 48.0 * fins as f64 * 1.6 + 0.6 * (6.0 * sides as f64 + 32.0) + 24.0 + 12.0;
    // A square grid of lots with room to spare; buildings go up from the centre outwards until
    // the budget is spent, so the city is round and the outer corners stay empty (plazas).
    let lots_estimate = (detail / per_building).max(4.0);
    let side_lots = (((lots_estimate * 2.0).sqrt().ceil() as usize).div_ceil(LOTS) * LOTS).max(LOTS);
    let blocks = side_lots / LOTS;
    let pitch = BLOCK + STREET;
    let lot = BLOCK / LOTS as f32;
    let (blocks_x, blocks_z) = (blocks, blocks);
    let ext = blocks as f32 * pitch + STREET;
    let (ext_x, ext_z) = (ext, ext);
    let center = Vec3::new(0.5 * ext, 0.0, 0.5 * ext);
    let radius = 0.5 * ext;

    let mut m = MeshBuilder::with_capacity(detail as usize);
    m.cuboid(Vec3::new(0.0, -1.0, 0.0), Vec3::new(ext_x, 0.0, ext_z));
    for bz in 0..blocks_z {
        for bx in 0..blocks_x {
            let (x, z) = (STREET + bx as f32 * pitch, STREET + bz as f32 * pitch);
            m.cuboid(Vec3::new(x, 0.0, z), Vec3::new(x + BLOCK, 0.15, z + BLOCK));
        }
    }
    // Lots by (exact, integer) distance of their index from the grid centre, ties by index.
    let mut order: Vec<(i64, usize, usize)> = Vec::with_capacity(side_lots * side_lots);
    for j in 0..side_lots {
        for i in 0..side_lots {
            let (di, dj) = (2 * i as i64 + 1 - side_lots as i64, 2 * j as i64 + 1 - side_lots as i64);
            order.push((di * di + dj * dj, j, i));
        }
    }
    order.sort_unstable();
    let mut centers = Vec::new();
    for &(_, j, i) in &order {
        if m.triangle_count() as f64 >= detail {
            break;
        }
        let mut rng = Rng::fork(seed, (j * side_lots + i) as u64);
        let x = STREET + (i / LOTS) as f32 * pitch + (i % LOTS) as f32 * lot;
        let z = STREET + (j / LOTS) as f32 * pitch + (j % LOTS) as f32 * lot;
        let margin = |r: &mut Rng| r.range_f32(1.0, 4.0);
        let foot = [x + margin(&mut rng), z + margin(&mut rng), x + lot - margin(&mut rng), z + lot - margin(&mut rng)];
        let d = (Vec3::new(x + 0.5 * lot, 0.0, z + 0.5 * lot) - center).length() / radius;
        let u = rng.f32();
        let height = 6.0 + u * u * (20.0 + 150.0 * (1.0 - d.min(1.0)).powi(2));
        let (before, checkpoint) = (m.triangle_count() as f64, m.checkpoint());
        let c = building(&mut m, &mut rng, foot, height, fins, sides);
        // Near the end of the budget, a building that would overshoot it by more than it was
        // short is left out (its lot stays a plaza) and smaller ones further out are tried.
        if m.triangle_count() as f64 - detail > detail - before {
            m.rollback(checkpoint);
            continue;
        }
        centers.push(c);
    }

    // Views: from the street intersections nearest the four quarter points, each aimed at the
    // tallest building of its quarter, and two aerial views.
    let up = Vec3::Y;
    let intersection = |fx: f32, fz: f32| {
        let snap = |v: f32, n: usize| (((v / pitch).round() as usize).min(n) as f32) * pitch + 0.5 * STREET;
        Vec3::new(snap(fx * ext_x, blocks_x), 1.7, snap(fz * ext_z, blocks_z))
    };
    let mut views = Vec::new();
    for (q, (fx, fz)) in [(0.3, 0.3), (0.7, 0.3), (0.3, 0.7), (0.7, 0.7)].into_iter().enumerate() {
        let eye = intersection(fx, fz);
        let target = centers
            .iter()
            .filter(|c| (**c - eye).length() > 20.0)
            .min_by(|a, b| {
                let score = |c: &Vec3| (*c - eye).length() - 2.0 * c.y;
                score(a).total_cmp(&score(b))
            })
            .map(|c| Vec3::new(c.x, c.y.min(12.0), c.z))
            .unwrap_or(center);
        views.push(look_at(&format!("street_{}", q + 1), eye, target, up, 60.0));
    }
    let tallest = centers.iter().copied().max_by(|a, b| a.y.total_cmp(&b.y)).unwrap_or(center);
    let corner = Vec3::new(-0.15 * ext_x, 0.45 * radius + 2.0 * tallest.y, -0.15 * ext_z);
    views.push(look_at("aerial_oblique", corner, Vec3::new(center.x, 0.0, center.z), up, 50.0));
    let above = Vec3::new(center.x + 0.05 * ext_x, 1.6 * radius + 2.0 * tallest.y, center.z + 0.35 * ext_z);
    views.push(look_at("aerial_steep", above, Vec3::new(center.x, 0.0, center.z), up, 50.0));
    Built { mesh: m, views }
}
