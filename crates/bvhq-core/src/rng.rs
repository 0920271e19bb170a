//! A small deterministic random number generator (SplitMix64 seeding a xoshiro256++ stream).
//!
//! Written here rather than taken from `rand`: scenes, rays and annealing schedules must stay
//! bit-identical for a given seed across dependency upgrades, and `rand` does not promise
//! value stability of its generators and distributions across versions. These few lines do.

/// xoshiro256++ state; the same seed gives the same stream on every platform and version.
#[derive(Clone, Debug)]
pub struct Rng {
    s: [u64; 4],
}

fn splitmix64(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    /// A generator whose four state words are SplitMix64 draws from `seed`.
    pub fn new(seed: u64) -> Rng {
        let mut x = seed;
        Rng { s: [splitmix64(&mut x), splitmix64(&mut x), splitmix64(&mut x), splitmix64(&mut x)] }
    }

    /// An independent stream for sub-task `k` (e.g. one per pixel or per object).
    pub fn fork(seed: u64, k: u64) -> Rng {
        let mut x = seed ^ k.wrapping_mul(0xD1B5_4A32_D192_ED03);
        Rng::new(splitmix64(&mut x))
    }

    /// The next 64 raw bits of the xoshiro256++ stream.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.s;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1) with 24 bits.
    #[inline]
    pub fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
    }

    /// Uniform in [0, 1) with 53 bits.
    #[inline]
    pub fn f64(&mut self) -> f64 {
        Rng::unit_f64_of(self.next_u64())
    }

    /// The [`Rng::f64`] value of one raw draw (for callers that draw ahead).
    #[inline]
    pub fn unit_f64_of(raw: u64) -> f64 {
        (raw >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    #[inline]
    pub fn range_f32(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f32()
    }

    /// Uniform integer in 0..n (n > 0), by Lemire's multiply-shift (negligible bias for n ≪ 2^64).
    #[inline]
    pub fn below(&mut self, n: u64) -> u64 {
        Rng::below_of(self.next_u64(), n)
    }

    /// The [`Rng::below`] value of one raw draw (for callers that draw ahead).
    #[inline]
    pub fn below_of(raw: u64, n: u64) -> u64 {
        ((raw as u128 * n as u128) >> 64) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_and_in_range() {
        let a: Vec<u64> = {
            let mut r = Rng::new(7);
            (0..5).map(|_| r.next_u64()).collect()
        };
        let b: Vec<u64> = {
            let mut r = Rng::new(7);
            (0..5).map(|_| r.next_u64()).collect()
        };
        assert_eq!(a, b);
        assert_ne!(Rng::new(7).next_u64(), Rng::new(8).next_u64());
        let mut r = Rng::new(1);
        let mut sum = 0.0;
        for _ in 0..10000 {
            let x = r.f32();
            assert!((0.0..1.0).contains(&x));
            sum += x as f64;
            assert!(r.below(10) < 10);
        }
        assert!((sum / 10000.0 - 0.5).abs() < 0.02);
    }
}
