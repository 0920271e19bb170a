//! Small generated scenes for tests across crates (random soups, clusters, grids).
//! Deterministic from the seed.

use crate::{rng::Rng, Scene, Vec3};

/// `n` random triangles in the unit cube, each with edges up to `size`.
pub fn random_soup(n: usize, size: f32, seed: u64) -> Scene {
    let mut r = Rng::new(seed);
    let mut p = Vec::with_capacity(3 * n);
    for _ in 0..n {
        let c = Vec3::new(r.f32(), r.f32(), r.f32());
        for _ in 0..3 {
            p.push(c + size * Vec3::new(r.f32() - 0.5, r.f32() - 0.5, r.f32() - 0.5));
        }
    }
    let idx = (0..n as u32).map(|t| [3 * t, 3 * t + 1, 3 * t + 2]).collect();
    Scene::new(format!("soup{n}"), format!("test:soup:{n}:{seed}"), p, idx).unwrap()
}

/// A soup with awkward cases mixed in: exact duplicates, coincident triangles, collinear
/// (zero-area) and point triangles, and very long thin slivers.
pub fn awkward_soup(n: usize, seed: u64) -> Scene {
    let base = random_soup(n.max(4), 0.1, seed);
    let mut p = base.positions.clone();
    let mut idx = base.indices.clone();
    let mut r = Rng::new(seed ^ 0xABCD);
    for k in 0..n / 4 + 1 {
        let t = idx[r.below(idx.len() as u64) as usize];
        idx.push(t); // exact duplicate
        let a = Vec3::new(r.f32(), r.f32(), r.f32());
        let v = p.len() as u32;
        p.push(a);
        p.push(a + Vec3::X * 0.1);
        p.push(a + Vec3::X * 0.2); // collinear
        idx.push([v, v + 1, v + 2]);
        idx.push([v, v, v]); // a point
        let b = Vec3::new(r.f32(), r.f32(), r.f32());
        let w = p.len() as u32;
        p.push(b);
        p.push(b + Vec3::new(0.9, 0.0, 0.0));
        p.push(b + Vec3::new(0.0, 1e-4, 0.0)); // sliver
        idx.push([w, w + 1, w + 2]);
        if k % 2 == 0 {
            idx.push([w, w + 2, w + 1]); // coincident, reversed winding
        }
    }
    Scene::new(format!("awkward{n}"), format!("test:awkward:{n}:{seed}"), p, idx).unwrap()
}

/// `clusters` well separated groups of `per` small triangles (a tree can split them cleanly).
pub fn clustered(clusters: usize, per: usize, seed: u64) -> Scene {
    let mut r = Rng::new(seed);
    let mut p = Vec::new();
    let mut idx = Vec::new();
    for c in 0..clusters {
        let centre = Vec3::new(c as f32 * 10.0, 0.0, 0.0);
        for _ in 0..per {
            let v = p.len() as u32;
            let q = centre + Vec3::new(r.f32(), r.f32(), r.f32());
            p.push(q);
            p.push(q + Vec3::new(0.1, 0.0, 0.0));
            p.push(q + Vec3::new(0.0, 0.1, 0.05));
            idx.push([v, v + 1, v + 2]);
        }
    }
    Scene::new(format!("clustered{clusters}x{per}"), "test:clustered", p, idx).unwrap()
}

/// A closed icosphere of radius 1 at the origin with `subdivisions` levels (20·4^s triangles).
pub fn icosphere(subdivisions: u32) -> Scene {
    let t = (1.0 + 5f32.sqrt()) / 2.0;
    let mut p: Vec<Vec3> = [
        (-1.0, t, 0.0),
        (1.0, t, 0.0),
        (-1.0, -t, 0.0),
        (1.0, -t, 0.0),
        (0.0, -1.0, t),
        (0.0, 1.0, t),
        (0.0, -1.0, -t),
        (0.0, 1.0, -t),
        (t, 0.0, -1.0),
        (t, 0.0, 1.0),
        (-t, 0.0, -1.0),
        (-t, 0.0, 1.0),
    ]
    .iter()
    .map(|&(x, y, z)| Vec3::new(x, y, z).normalize())
    .collect();
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..subdivisions {
        let mut mid = std::collections::HashMap::new();
        let mut midpoint = |a: u32, b: u32, p: &mut Vec<Vec3>| -> u32 {
            let key = (a.min(b), a.max(b));
            *mid.entry(key).or_insert_with(|| {
                p.push(((p[a as usize] + p[b as usize]) * 0.5).normalize());
                p.len() as u32 - 1
            })
        };
        let mut nf = Vec::with_capacity(f.len() * 4);
        for [a, b, c] in f {
            let ab = midpoint(a, b, &mut p);
            let bc = midpoint(b, c, &mut p);
            let ca = midpoint(c, a, &mut p);
            nf.extend_from_slice(&[[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = nf;
    }
    Scene::new(format!("icosphere{subdivisions}"), "test:icosphere", p, f).unwrap()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generators_are_deterministic_and_valid() {
        assert_eq!(random_soup(50, 0.1, 3).hash(), random_soup(50, 0.1, 3).hash());
        assert_ne!(random_soup(50, 0.1, 3).hash(), random_soup(50, 0.1, 4).hash());
        let a = awkward_soup(20, 1);
        assert!(a.degenerate_count() > 0);
        assert_eq!(icosphere(2).triangle_count(), 320);
        assert!((icosphere(4).total_area() - 4.0 * std::f64::consts::PI).abs() < 0.1);
        assert_eq!(clustered(3, 5, 0).triangle_count(), 15);
    }
}
