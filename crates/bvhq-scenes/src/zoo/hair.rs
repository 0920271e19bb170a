//! `hair`: the hardest overlap case, HAIRBALL in Aila et al. (2013): many long, thin, curly,
//! low-poly tubes (3 sides, open ends) wound around a sphere. Each strand starts at a random
//! root on the unit head, follows a great-circle arc about a random axis (up to 1.5 turns)
//! while rising to 1.3–1.8 and wiggling in a helix, tapering to a tip. The budget sets the
//! segments per strand (8–48) and the number of strands; 3% goes to the head. Views: three
//! around the ball.

use super::mesh::MeshBuilder;
use super::Built;
use bvhq_core::rng::Rng;
use glam::{Quat, Vec3};

/// A uniform random unit vector.
pub(crate) fn random_unit(rng: &mut Rng) -> Vec3 {
    let z = rng.range_f32(-1.0, 1.0);
    let a = rng.range_f32(0.0, std::f32::consts::TAU);
    let r = (1.0 - z * z).max(0.0).sqrt();
    Vec3::new(r * a.cos(), r * a.sin(), z)
}

pub(crate) fn build(detail: f64, seed: u64) -> Built {
    let head_sides = ((detail * 0.03 / 2.0).sqrt()).clamp(8.0, 400.0) as usize;
    let mut m = MeshBuilder::with_capacity(detail as usize);
    m.sphere(Vec3::ZERO, 1.0, head_sides, head_sides / 2);
    let segments = (detail.sqrt() / 15.0).clamp(8.0, 48.0) as usize;
    let sides = 3;
    let remaining = (detail - m.triangle_count() as f64).max(0.0);
    let strands = (remaining / (2 * sides * segments) as f64).round().max(1.0) as usize;
    let mut path = Vec::with_capacity(segments + 1);
    for k in 0..strands {
        let mut rng = Rng::fork(seed, k as u64);
        let root = random_unit(&mut rng);
        let axis = root.cross(random_unit(&mut rng)).try_normalize().unwrap_or_else(|| root.any_orthonormal_vector());
        let turn = rng.range_f32(0.5, 1.5) * std::f32::consts::TAU;
        let lift = rng.range_f32(0.3, 0.8);
        let (curl, phase, wiggle) = (rng.range_f32(6.0, 16.0), rng.range_f32(0.0, 6.3), rng.range_f32(0.02, 0.06));
        path.clear();
        for i in 0..=segments {
            let t = i as f32 / segments as f32;
            let dir = Quat::from_axis_angle(axis, turn * t) * root;
            let side = axis.cross(dir);
            let a = curl * t * std::f32::consts::TAU + phase;
            let r = 1.0 + 0.01 + lift * t.sqrt();
            path.push(dir * r + (side * a.cos() + axis * a.sin()) * (wiggle * t));
        }
        m.tube(&path, |s| 0.006 * (1.0 - 0.7 * s), sides, false);
    }
    Built { mesh: m, views: Vec::new() }
}
