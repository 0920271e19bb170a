//! `sizes`: widely varying triangle sizes (FAIRY, BUBS in Aila et al. 2013): tiny, finely
//! tessellated figures, flowers, mushrooms and pebbles in a 6 m garden, a tree stump and a
//! small house, all on a 20 km ground plane of two triangles (a span of about 10¹⁴ in triangle
//! area). The budget sets the tessellation of the small objects (each about 1/(√budget/2.5)
//! of it) and objects are added until it is spent. Views: four low views into the garden, one aerial.

use super::hair::random_unit;
use super::mesh::{look_at, MeshBuilder};
use super::noise::fbm;
use super::Built;
use bvhq_core::rng::Rng;
use glam::Vec3;

const GARDEN: f32 = 3.0;

/// A tiny figure (about 0.3 m): body, head, limbs and two pairs of wings.
fn figure(m: &mut MeshBuilder, rng: &mut Rng, foot: Vec3, n: usize, s: u32) {
    let h = rng.range_f32(0.2, 0.35);
    let body = foot + Vec3::Y * (0.55 * h);
    m.cube_sphere(n, move |p| body + p.normalize() * Vec3::new(0.12, 0.22, 0.1) * h * (1.0 + 0.1 * fbm(p * 3.0, 3, s)));
    m.sphere(foot + Vec3::Y * (0.88 * h), 0.1 * h, 2 * n, n);
    let limb = |a: Vec3, b: Vec3| [a, 0.5 * (a + b) + Vec3::Y * 0.02 * h, b];
    for side in [-1.0f32, 1.0] {
        let leg = limb(body + Vec3::new(side * 0.05 * h, -0.1 * h, 0.0), foot + Vec3::new(side * 0.07 * h, 0.0, 0.0));
        m.tube(&leg, |_| 0.025 * h, n.max(3), true);
        let arm =
            limb(body + Vec3::new(side * 0.1 * h, 0.12 * h, 0.0), body + Vec3::new(side * 0.3 * h, 0.3 * h, 0.05 * h));
        m.tube(&arm, |_| 0.018 * h, n.max(3), true);
        for (lift, span) in [(0.2, 0.5), (0.0, 0.35)] {
            let root = body + Vec3::new(0.0, lift * h, -0.08 * h);
            m.grid(n, n, false, false, |u, v| {
                let w = (std::f32::consts::PI * v).sin();
                root + Vec3::new(side * u * span * h, (v - 0.5) * 0.4 * h * (0.3 + u), -0.05 * h * w * u)
            });
        }
    }
}

/// A flower: a curved stem, a ring of petal grids, a round centre.
fn flower(m: &mut MeshBuilder, rng: &mut Rng, foot: Vec3, n: usize) {
    let h = rng.range_f32(0.1, 0.4);
    let bend = random_unit(rng) * 0.15 * h;
    let stem: Vec<Vec3> = (0..=n.max(2))
        .map(|i| {
            let t = i as f32 / n.max(2) as f32;
            foot + Vec3::Y * (h * t) + Vec3::new(bend.x, 0.0, bend.z) * (t * t)
        })
        .collect();
    let top = stem[stem.len() - 1];
    m.tube(&stem, |_| 0.004, 4, false);
    m.sphere(top, 0.012, 2 * n, n);
    let petals = 5 + rng.below(4) as usize;
    for k in 0..petals {
        let a = k as f32 / petals as f32 * std::f32::consts::TAU;
        let (dir, side) = (Vec3::new(a.cos(), 0.0, a.sin()), Vec3::new(-a.sin(), 0.0, a.cos()));
        m.grid(n, n, false, false, |u, v| {
            let w = (0.15 + 0.85 * (std::f32::consts::PI * u).sin()) * (v - 0.5);
            top + dir * (0.01 + 0.04 * u) + side * (0.03 * w) + Vec3::Y * (0.012 * u * u - 0.004 * (w * 4.0).powi(2))
        });
    }
}

/// A mushroom: a stalk and a cap as one surface of revolution.
fn mushroom(m: &mut MeshBuilder, rng: &mut Rng, foot: Vec3, n: usize) {
    let h = rng.range_f32(0.03, 0.12);
    let mut profile = vec![(0.0, 0.0), (0.12 * h, 0.0), (0.1 * h, 0.6)];
    let rows = n.max(3);
    for i in 0..=rows {
        let th = i as f32 / rows as f32 * std::f32::consts::FRAC_PI_2;
        let r = 0.5 * h * th.cos();
        profile.push((if i == rows { 0.0 } else { r }, 0.6 + 0.4 * th.sin()));
    }
    m.lathe_between(foot, foot + Vec3::Y * h, &profile, 4 * n, false);
}

pub(crate) fn build(detail: f64, seed: u64) -> Built {
    let mut m = MeshBuilder::with_capacity(detail as usize);
    let big = 10_000.0;
    m.quad([
        Vec3::new(-big, 0.0, big),
        Vec3::new(big, 0.0, big),
        Vec3::new(big, 0.0, -big),
        Vec3::new(-big, 0.0, -big),
    ]);
    // Medium objects: a house and a tree stump.
    m.cuboid(Vec3::new(-12.0, 0.0, -14.0), Vec3::new(-4.0, 5.0, -8.0));
    m.lathe_between(Vec3::new(-12.0, 5.0, -11.0), Vec3::new(-4.0, 5.0, -11.0), &[(4.3, 0.0), (4.3, 1.0)], 3, true);
    let objects = (detail.sqrt() / 2.5).clamp(8.0, 2000.0) as usize;
    let n = ((detail / objects as f64 / 40.0).sqrt()).clamp(2.0, 80.0) as usize;
    let stump_sides = (8 * n).min(256);
    m.lathe_between(
        Vec3::new(4.0, 0.0, -4.0),
        Vec3::new(4.0, 0.6, -4.0),
        &[(0.5, 0.0), (0.35, 0.3), (0.33, 1.0), (0.0, 1.0)],
        stump_sides,
        false,
    );

    let eyes =
        [Vec3::new(-2.5, 0.5, 2.5), Vec3::new(2.6, 0.45, 2.2), Vec3::new(0.0, 0.6, -2.9), Vec3::new(-2.8, 0.4, -1.0)];
    let mut rng = Rng::fork(seed, 0x512E);
    let mut k = 0;
    let mut tries = 0;
    let s32 = seed as u32;
    // Objects until the budget is spent.
    while (m.triangle_count() as f64) < detail && tries < 50 * objects {
        tries += 1;
        let p = Vec3::new(rng.range_f32(-GARDEN, GARDEN), 0.0, rng.range_f32(-GARDEN, GARDEN));
        if eyes.iter().any(|e| Vec3::new(e.x - p.x, 0.0, e.z - p.z).length() < 0.8) {
            continue;
        }
        let mut r = Rng::fork(seed, k as u64 + 1);
        let (before, checkpoint) = (m.triangle_count() as f64, m.checkpoint());
        match k % 4 {
            0 => figure(&mut m, &mut r, p, n, s32.wrapping_add(k as u32)),
            1 | 3 => flower(&mut m, &mut r, p, n),
            _ => {
                if r.f32() < 0.5 {
                    mushroom(&mut m, &mut r, p, n)
                } else {
                    let (c, rad, sk) = (p + Vec3::Y * 0.01, r.range_f32(0.01, 0.04), s32.wrapping_add(k as u32));
                    m.cube_sphere(n, move |q| {
                        c + q.normalize() * rad * (1.0 + 0.3 * fbm(q * 2.0, 3, sk)) * Vec3::new(1.0, 0.6, 1.0)
                    });
                }
            }
        }
        // The last object stays only if it brings the count closer to the budget.
        if m.triangle_count() as f64 - detail > detail - before {
            m.rollback(checkpoint);
            break;
        }
        k += 1;
    }
    let up = Vec3::Y;
    let views = vec![
        look_at("garden_1", eyes[0], Vec3::new(0.0, 0.0, 0.0), up, 50.0),
        look_at("garden_2", eyes[1], Vec3::new(-0.5, 0.05, -0.5), up, 50.0),
        look_at("stump", eyes[2], Vec3::new(4.0, 0.3, -4.0), up, 50.0),
        look_at("house", eyes[3], Vec3::new(-8.0, 2.5, -11.0), up, 60.0),
        look_at("aerial", Vec3::new(8.0, 9.0, 12.0), Vec3::new(0.0, 0.0, 0.0), up, 50.0),
    ];
    Built { mesh: m, views }
}
