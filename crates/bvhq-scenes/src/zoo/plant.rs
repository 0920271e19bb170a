//! `plant`: POWERPLANT in Aila et al. (2013): a three-level steel frame (I-section columns and
//! beams), floor gratings of many long thin bars, pipe runs routed along the axes with rounded
//! bends, vertical tanks with domed tops, a chimney, stairs between levels, all on a concrete
//! yard. Shares of the budget: gratings 30%, pipes 40% (the filler: runs are added until the
//! budget is spent), tanks and chimney 10%, frame and stairs the rest. Views: four from the
//! yard at eye height, one from a grating, one aerial.

use super::furniture::staircase;
use super::mesh::{look_at, MeshBuilder};
use super::Built;
use bvhq_core::rng::Rng;
use glam::Vec3;

const FRAME_X: f32 = 36.0;
const FRAME_Z: f32 = 24.0;
const LEVEL: f32 = 6.0;
const LEVELS: usize = 3;

/// An I-section member from `a` to `b` (web and two flanges, 36 triangles).
fn i_beam(m: &mut MeshBuilder, a: Vec3, b: Vec3, depth: f32, up: Vec3) {
    let t = (b - a).normalize();
    let side = up.cross(t).try_normalize().unwrap_or_else(|| t.any_orthonormal_vector());
    let h = t.cross(side);
    let (web, flange) = (0.2 * depth, 0.06 * depth);
    m.beam(a, b, web, depth, h);
    for s in [-0.5, 0.5] {
        m.beam(a + h * (s * depth), b + h * (s * depth), 0.6 * depth, flange, h);
    }
}

/// An axis-aligned pipe run through `corners` with bends of radius `bend` (each bend `arc`
/// segments), as one tube.
fn pipe_run(m: &mut MeshBuilder, corners: &[Vec3], radius: f32, bend: f32, arc: usize, sides: usize) {
    let mut path = vec![corners[0]];
    for w in corners.windows(3) {
        let (a, b, c) = (w[0], w[1], w[2]);
        let (d0, d1) = ((b - a).normalize(), (c - b).normalize());
        let r = bend.min(0.45 * (b - a).length()).min(0.45 * (c - b).length());
        let (p, q) = (b - d0 * r, b + d1 * r);
        for k in 0..=arc {
            // A quadratic Bézier from p through b to q: close to a circular bend.
            let t = k as f32 / arc as f32;
            path.push(p * (1.0 - t) * (1.0 - t) + b * (2.0 * t * (1.0 - t)) + q * (t * t));
        }
    }
    path.push(corners[corners.len() - 1]);
    path.dedup_by(|a, b| (*a - *b).length() < 1e-4);
    m.tube(&path, |_| radius, sides, true);
}

pub(crate) fn build(detail: f64, seed: u64) -> Built {
    let mut m = MeshBuilder::with_capacity(detail as usize);
    let mut rng = Rng::fork(seed, 0x9A);
    m.cuboid(Vec3::new(-40.0, -0.5, -40.0), Vec3::new(FRAME_X + 40.0, 0.0, FRAME_Z + 40.0));
    // Frame: columns on a 6 m grid, beams at every level.
    let (nx, nz) = ((FRAME_X / 6.0) as usize, (FRAME_Z / 6.0) as usize);
    let top = LEVEL * LEVELS as f32;
    for j in 0..=nz {
        for i in 0..=nx {
            let p = Vec3::new(i as f32 * 6.0, 0.0, j as f32 * 6.0);
            i_beam(&mut m, p, p + Vec3::Y * top, 0.35, Vec3::X);
        }
    }
    for l in 1..=LEVELS {
        let y = l as f32 * LEVEL;
        for j in 0..=nz {
            i_beam(&mut m, Vec3::new(0.0, y, j as f32 * 6.0), Vec3::new(FRAME_X, y, j as f32 * 6.0), 0.4, Vec3::Y);
        }
        for i in 0..=nx {
            i_beam(&mut m, Vec3::new(i as f32 * 6.0, y, 0.0), Vec3::new(i as f32 * 6.0, y, FRAME_Z), 0.4, Vec3::Y);
        }
    }
    // Gratings: bars along x and cross bars along z at every level (12 triangles a bar).
    let bars = (detail * 0.30 / LEVELS as f64 / 12.0).max(8.0);
    let along = (bars * 0.8) as usize;
    let across = (bars * 0.2) as usize;
    for l in 1..=LEVELS {
        let y = l as f32 * LEVEL + 0.2;
        for k in 0..along {
            let z = (k as f32 + 0.5) / along as f32 * FRAME_Z;
            m.cuboid(Vec3::new(0.0, y, z - 0.004), Vec3::new(FRAME_X, y + 0.03, z + 0.004));
        }
        for k in 0..across {
            let x = (k as f32 + 0.5) / across as f32 * FRAME_X;
            m.cuboid(Vec3::new(x - 0.004, y - 0.02, 0.0), Vec3::new(x + 0.004, y, FRAME_Z));
        }
    }
    // Stairs from level to level at the +x end.
    let sides = (detail.sqrt() / 40.0).clamp(6.0, 48.0) as usize;
    for l in 0..LEVELS {
        let foot = Vec3::new(FRAME_X - 5.5, l as f32 * LEVEL, if l % 2 == 0 { 1.0 } else { 3.0 });
        let dir = if l % 2 == 0 { Vec3::Z } else { -Vec3::Z };
        let foot = if l % 2 == 0 { foot } else { foot + Vec3::Z * 10.0 };
        staircase(&mut m, foot, dir, 1.0, 24, (LEVEL / 24.0, 0.3), sides.min(12));
    }
    // Tanks and a chimney beside the frame.
    let tank_sides = (detail * 0.10 / 6.0 / 20.0).sqrt().clamp(8.0, 400.0) as usize;
    let rows = (tank_sides / 4).max(3);
    for t in 0..4 {
        let c = Vec3::new(4.0 + t as f32 * 8.0, 0.0, FRAME_Z + 8.0);
        let (r, h) = (rng.range_f32(2.0, 3.2), rng.range_f32(8.0, 14.0));
        let mut profile: Vec<(f32, f32)> = vec![(0.0, 0.0), (r, 0.0)];
        for k in 0..=rows {
            let th = k as f32 / rows as f32 * std::f32::consts::FRAC_PI_2;
            let y = (h - r * 0.5) + 0.5 * r * th.sin();
            profile.push((if k == rows { 0.0 } else { r * th.cos() }, y / h));
        }
        profile.insert(2, (r, 0.5));
        m.lathe_between(c, c + Vec3::Y * h, &profile, tank_sides, false);
    }
    let chimney = Vec3::new(FRAME_X + 12.0, 0.0, -12.0);
    m.lathe_between(chimney, chimney + Vec3::Y * 60.0, &[(3.0, 0.0), (2.2, 0.6), (1.8, 1.0)], tank_sides, true);

    // Pipe runs until the budget is spent: from a tank or the frame, along the axes, at rack
    // heights (above head height in the yard).
    let pipe_sides = (detail.sqrt() / 60.0).clamp(5.0, 24.0) as usize;
    let arc = (pipe_sides / 2).max(3);
    let mut k = 0u64;
    while (m.triangle_count() as f64) < detail && k < 1_000_000 {
        let mut r = Rng::fork(seed, 1000 + k);
        k += 1;
        let y0 = r.range_f32(3.0, top - 1.0);
        let start = Vec3::new(r.range_f32(0.5, FRAME_X - 0.5), y0, r.range_f32(0.5, FRAME_Z - 0.5));
        let mut corners = vec![start];
        let mut p = start;
        for s in 0..3 + r.below(4) {
            let len = r.range_f32(3.0, 14.0) * if r.f32() < 0.5 { -1.0 } else { 1.0 };
            p = match (s + r.below(2)) % 3 {
                0 => Vec3::new((p.x + len).clamp(-6.0, FRAME_X + 6.0), p.y, p.z),
                1 => Vec3::new(p.x, (p.y + 0.4 * len).clamp(3.0, top + 2.0), p.z),
                _ => Vec3::new(p.x, p.y, (p.z + len).clamp(-3.0, FRAME_Z + 7.0)),
            };
            if (p - corners[corners.len() - 1]).length() > 0.5 {
                corners.push(p);
            }
        }
        if corners.len() >= 2 {
            let radius = 0.05 + 0.3 * r.f32() * r.f32();
            pipe_run(&mut m, &corners, radius, 3.0 * radius, arc, pipe_sides);
        }
    }

    // Targets are on column axes (inside a member), so every view ray hits steel.
    let up = Vec3::Y;
    let views = vec![
        look_at("yard_front", Vec3::new(-16.0, 1.7, 4.0), Vec3::new(12.0, 6.0, 12.0), up, 60.0),
        look_at(
            "yard_tanks",
            Vec3::new(FRAME_X + 10.0, 1.7, FRAME_Z + 16.0),
            Vec3::new(12.0, 5.0, FRAME_Z + 8.0),
            up,
            60.0,
        ),
        look_at("yard_side", Vec3::new(FRAME_X + 12.0, 1.7, 6.0), Vec3::new(FRAME_X, 8.0, 12.0), up, 60.0),
        look_at("under_frame", Vec3::new(9.0, 1.7, 3.0), Vec3::new(FRAME_X - 6.0, 4.0, 18.0), up, 70.0),
        look_at(
            "on_grating",
            Vec3::new(3.0, LEVEL * 2.0 + 1.9, 9.0),
            Vec3::new(FRAME_X - 6.0, LEVEL * 2.0 + 1.0, 18.0),
            up,
            70.0,
        ),
        look_at("aerial", Vec3::new(-45.0, 50.0, -35.0), Vec3::new(FRAME_X * 0.5, 6.0, FRAME_Z * 0.5), up, 50.0),
    ];
    Built { mesh: m, views }
}
