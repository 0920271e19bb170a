//! `vegetation`: VEGETATION in Aila et al. (2013): trees and shrubs with many small leaf quads
//! on branching tubes, over a large rolling terrain (fbm height field). Trees: a curved trunk,
//! 7–11 boughs, 4 twigs a bough, leaves at the twigs; shrubs: leaf clusters on short stems.
//! Shares of the budget: terrain 8%, trees 70%, shrubs 22%; the number of trees grows as the
//! square root of the budget and the leaves a tree with the rest. Views: five at eye height
//! among the trees (kept clear of them), one aerial.

use super::hair::random_unit;
use super::mesh::{grid_cells, look_at, MeshBuilder};
use super::noise::fbm;
use super::Built;
use bvhq_core::rng::Rng;
use glam::{Quat, Vec3};

pub(crate) struct Terrain {
    pub relief: f32,
    pub seed: u32,
}

impl Terrain {
    pub fn height(&self, x: f32, z: f32) -> f32 {
        self.relief * fbm(Vec3::new(x, 0.0, z) / 60.0, 4, self.seed)
    }
}

/// A small leaf: a quad about `size` long at `p`, facing a random direction.
pub(crate) fn leaf(m: &mut MeshBuilder, rng: &mut Rng, p: Vec3, size: f32) {
    let n = random_unit(rng);
    let a = n.any_orthonormal_vector();
    let b = n.cross(a);
    let (w, l) = (0.35 * size, size);
    m.quad([p, p + a * (0.5 * l) - b * w, p + a * l, p + a * (0.5 * l) + b * w]);
}

/// A tree at `foot` with about `leaves` leaves; `sides` for the trunk and boughs.
pub(crate) fn tree(m: &mut MeshBuilder, rng: &mut Rng, foot: Vec3, height: f32, leaves: usize, sides: usize) {
    let lean = random_unit(rng) * 0.08;
    let trunk: Vec<Vec3> = (0..=6)
        .map(|i| {
            let t = i as f32 / 6.0;
            foot + Vec3::new(lean.x * t * t * height, t * height * 0.7, lean.z * t * t * height)
        })
        .collect();
    let r0 = 0.02 * height;
    m.tube(&trunk, |s| r0 * (1.0 - 0.6 * s), sides, true);
    let boughs = 7 + rng.below(5) as usize;
    let twigs = 4;
    let per_twig = (leaves / (boughs * twigs)).max(1);
    let mut path = [Vec3::ZERO; 5];
    for b in 0..boughs {
        let t = 0.35 + 0.6 * (b as f32 + rng.f32()) / boughs as f32;
        let start = trunk[0] + (trunk[6] - trunk[0]) * t;
        let az = rng.range_f32(0.0, std::f32::consts::TAU);
        let out = Quat::from_rotation_y(az) * Vec3::new(1.0, rng.range_f32(0.3, 0.9), 0.0).normalize();
        let len = height * rng.range_f32(0.25, 0.4) * (1.2 - 0.5 * t);
        for (i, q) in path.iter_mut().enumerate() {
            let s = i as f32 / 4.0;
            *q = start + out * (len * s) - Vec3::Y * (0.15 * len * s * s);
        }
        m.tube(&path, |s| 0.5 * r0 * (1.0 - 0.7 * s), (sides / 2).max(3), false);
        for w in 0..twigs {
            let s = 0.4 + 0.6 * w as f32 / twigs as f32;
            let a = start + out * (len * s);
            let dir = (out + random_unit(rng) * 0.8).normalize();
            let b2 = a + dir * (0.3 * len);
            m.cylinder(a, b2, 0.15 * r0, 3, false);
            for _ in 0..per_twig {
                let p = a + (b2 - a) * rng.f32() + random_unit(rng) * (0.12 * len);
                leaf(m, rng, p, 0.04 * height + 0.05);
            }
        }
    }
}

/// A shrub at `foot`: a short stem and a cluster of `leaves` leaves in a squashed ball.
pub(crate) fn shrub(m: &mut MeshBuilder, rng: &mut Rng, foot: Vec3, radius: f32, leaves: usize) {
    m.cylinder(foot, foot + Vec3::Y * radius, 0.03, 3, false);
    let c = foot + Vec3::Y * radius;
    for _ in 0..leaves {
        let d = random_unit(rng);
        let p = c + Vec3::new(d.x, 0.6 * d.y, d.z) * (radius * rng.f32().sqrt());
        leaf(m, rng, p, 0.12 + 0.1 * radius);
    }
}

pub(crate) fn build(detail: f64, seed: u64) -> Built {
    let sides = (detail.sqrt() / 60.0).clamp(4.0, 24.0) as usize;
    let tree_structure = 2.0 * sides as f64 * 6.0 + 9.0 * (2.0 * (sides / 2).max(3) as f64 * 4.0 + 4.0 * 6.0);
    // About the square root of the budget, but leaves at least 60% of a tree.
    let trees = (detail.sqrt() / 4.0).min(0.7 * 0.4 * detail / tree_structure).clamp(3.0, 1200.0) as usize;
    let shrubs = 2 * trees;
    let size = 16.0 + 12.0 * (trees as f32).sqrt();
    let terrain = Terrain { relief: 0.04 * size, seed: seed as u32 };
    let mut m = MeshBuilder::with_capacity(detail as usize);
    let (nx, nz) = grid_cells(detail * 0.08, size, size);
    let h = |x: f32, z: f32| terrain.height(x, z);
    m.height_grid((-0.5 * size, -0.5 * size), (size, size), (nx, nz), h);

    let eyes: Vec<Vec3> = [(-0.25, -0.2), (0.2, -0.3), (0.3, 0.25), (-0.3, 0.3), (0.0, 0.05)]
        .iter()
        .map(|&(fx, fz)| {
            let (x, z) = (fx * size, fz * size);
            Vec3::new(x, h(x, z) + 1.7, z)
        })
        .collect();
    let tree_leaves = ((detail * 0.70 / trees as f64 - tree_structure) / 2.0).max(20.0) as usize;
    let shrub_leaves = ((detail * 0.22 / shrubs as f64 - 6.0) / 2.0).max(4.0) as usize;
    let mut rng = Rng::fork(seed, 0x7EE);
    let mut feet: Vec<Vec3> = Vec::new();
    let mut tries = 0;
    while feet.len() < trees + shrubs && tries < 100 * (trees + shrubs) {
        tries += 1;
        let is_tree = feet.len() < trees;
        let (x, z) = (rng.range_f32(-0.47, 0.47) * size, rng.range_f32(-0.47, 0.47) * size);
        let clear = if is_tree { 9.0 } else { 3.0 };
        if eyes.iter().any(|e| Vec3::new(e.x - x, 0.0, e.z - z).length() < clear) {
            continue;
        }
        let foot = Vec3::new(x, h(x, z) - 0.05, z);
        let mut obj_rng = Rng::fork(seed, feet.len() as u64 + 1);
        if is_tree {
            let height = obj_rng.range_f32(6.0, 14.0);
            tree(&mut m, &mut obj_rng, foot, height, tree_leaves, sides);
        } else {
            let r = obj_rng.range_f32(0.4, 1.2);
            shrub(&mut m, &mut obj_rng, foot, r, shrub_leaves);
        }
        feet.push(foot);
    }

    let up = Vec3::Y;
    let mut views = Vec::new();
    for (i, &eye) in eyes.iter().enumerate() {
        // Look at the nearest tree's trunk (inside the tube, so the ray must cross it).
        let target = feet[..trees.min(feet.len())]
            .iter()
            .min_by(|a, b| (**a - eye).length().total_cmp(&(**b - eye).length()))
            .map(|f| *f + Vec3::Y * 1.0)
            .unwrap_or(Vec3::new(0.0, h(0.0, 0.0), 0.0));
        views.push(look_at(&format!("walk_{}", i + 1), eye, target, up, 60.0));
    }
    let aerial = Vec3::new(-0.6 * size, 0.5 * size, -0.6 * size);
    views.push(look_at("aerial", aerial, Vec3::new(0.0, h(0.0, 0.0), 0.0), up, 55.0));
    Built { mesh: m, views }
}
