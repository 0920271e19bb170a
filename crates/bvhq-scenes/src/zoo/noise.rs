//! Hand-written 3D gradient noise and its fractal sum (fbm) for the zoo's displaced surfaces.
//!
//! Written here rather than taken from a noise crate: the zoo promises bit-identical scenes for a
//! given (kind, budget, seed) across dependency upgrades, and a dozen lines of integer hashing and
//! plain f32 arithmetic (no FMA, no tables built at run time) keep that promise by construction.
//! Perlin-style: a hashed gradient at every lattice point, quintic fade, trilinear blend; the
//! result lies in about [-1, 1].

use glam::Vec3;

/// Hashes a lattice point and a seed to 32 well-mixed bits.
#[inline]
fn hash3(x: i32, y: i32, z: i32, seed: u32) -> u32 {
    let mut h = seed ^ 0x9E37_79B9;
    h = (h ^ x as u32).wrapping_mul(0x85EB_CA6B);
    h = (h ^ (h >> 15) ^ y as u32).wrapping_mul(0xC2B2_AE35);
    h = (h ^ (h >> 13) ^ z as u32).wrapping_mul(0x27D4_EB2F);
    h ^ (h >> 16)
}

/// The 12 cube-edge gradients of Perlin's improved noise, four repeated to make 16 so that
/// the hash picks one with a mask (no modulo, no branch).
const GRADIENTS: [[f32; 3]; 16] = [
    [1.0, 1.0, 0.0],
    [-1.0, 1.0, 0.0],
    [1.0, -1.0, 0.0],
    [-1.0, -1.0, 0.0],
    [1.0, 0.0, 1.0],
    [-1.0, 0.0, 1.0],
    [1.0, 0.0, -1.0],
    [-1.0, 0.0, -1.0],
    [0.0, 1.0, 1.0],
    [0.0, -1.0, 1.0],
    [0.0, 1.0, -1.0],
    [0.0, -1.0, -1.0],
    [1.0, 1.0, 0.0],
    [0.0, -1.0, 1.0],
    [-1.0, 1.0, 0.0],
    [0.0, -1.0, -1.0],
];

/// The dot product of the offset with the gradient picked by the hash.
#[inline]
fn grad_dot(h: u32, x: f32, y: f32, z: f32) -> f32 {
    let g = GRADIENTS[(h & 15) as usize];
    g[0] * x + g[1] * y + g[2] * z
}

#[inline]
fn fade(t: f32) -> f32 {
    t * t * t * (t * (t * 6.0 - 15.0) + 10.0)
}

#[inline]
fn lerp(a: f32, b: f32, t: f32) -> f32 {
    a + (b - a) * t
}

/// Gradient noise at `p`, about in [-1, 1], zero at lattice points.
pub fn gradient(p: Vec3, seed: u32) -> f32 {
    let (fx, fy, fz) = (p.x.floor(), p.y.floor(), p.z.floor());
    let (ix, iy, iz) = (fx as i32, fy as i32, fz as i32);
    let (x, y, z) = (p.x - fx, p.y - fy, p.z - fz);
    let (u, v, w) = (fade(x), fade(y), fade(z));
    let g = |dx: i32, dy: i32, dz: i32| {
        grad_dot(hash3(ix + dx, iy + dy, iz + dz, seed), x - dx as f32, y - dy as f32, z - dz as f32)
    };
    let x00 = lerp(g(0, 0, 0), g(1, 0, 0), u);
    let x10 = lerp(g(0, 1, 0), g(1, 1, 0), u);
    let x01 = lerp(g(0, 0, 1), g(1, 0, 1), u);
    let x11 = lerp(g(0, 1, 1), g(1, 1, 1), u);
    lerp(lerp(x00, x10, v), lerp(x01, x11, v), w)
}

/// Fractal sum of `octaves` gradient-noise layers, each at twice the frequency and half the
/// amplitude of the last (lacunarity 2, gain 0.5), normalised to about [-1, 1].
pub fn fbm(p: Vec3, octaves: u32, seed: u32) -> f32 {
    let (mut sum, mut amp, mut norm, mut q) = (0.0, 1.0, 0.0, p);
    for o in 0..octaves {
        sum += amp * gradient(q, seed.wrapping_add(o.wrapping_mul(0x632B_E5AB)));
        norm += amp;
        amp *= 0.5;
        q *= 2.0;
    }
    sum / norm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_bounded_deterministic_and_varies() {
        let mut lo = f32::MAX;
        let mut hi = f32::MIN;
        for i in 0..2000 {
            let p = Vec3::new(i as f32 * 0.137, (i % 17) as f32 * 0.71, (i % 5) as f32 * 1.3);
            let n = fbm(p, 5, 7);
            assert!(n.is_finite() && n.abs() <= 1.5, "{n} at {p}");
            assert_eq!(n.to_bits(), fbm(p, 5, 7).to_bits());
            lo = lo.min(n);
            hi = hi.max(n);
        }
        assert!(hi - lo > 0.5, "noise barely varies: {lo}..{hi}");
        assert_eq!(gradient(Vec3::new(3.0, -2.0, 5.0), 1), 0.0);
        assert_ne!(fbm(Vec3::new(0.3, 0.4, 0.5), 4, 1), fbm(Vec3::new(0.3, 0.4, 0.5), 4, 2));
    }

    #[test]
    fn noise_is_continuous() {
        let p = Vec3::new(1.23, 4.56, 7.89);
        let d = fbm(p, 4, 3) - fbm(p + Vec3::splat(1e-3), 4, 3);
        assert!(d.abs() < 0.05, "{d}");
    }
}
