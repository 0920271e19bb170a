//! Small helpers shared by builders: the triangle references, the build record, and a
//! stable radix sort of (key, payload) pairs.

use bvhq_core::{BuildInfo, Reference, Scene};
use rayon::prelude::*;
use std::sync::atomic::{AtomicU64, Ordering};

/// One reference per triangle, with the triangle's exact box, in triangle order.
pub fn triangle_references(scene: &Scene) -> Vec<Reference> {
    (0..scene.triangle_count())
        .into_par_iter()
        .with_min_len(1 << 12)
        .map(|t| Reference { tri: t as u32, bounds: scene.triangle_bounds(t) })
        .collect()
}

/// The build record for a tree made by `builder` with `params` (the scene hash is computed
/// once, when the scene is made, not here).
pub fn build_info(
    scene: &Scene,
    builder: &str,
    params: serde_json::Value,
    max_leaf_size: Option<u32>,
    splits_references: bool,
) -> BuildInfo {
    BuildInfo {
        builder: builder.to_string(),
        params,
        scene_name: scene.name.clone(),
        scene_hash: scene.hash().to_string(),
        scene_triangles: scene.triangle_count() as u32,
        max_leaf_size,
        splits_references,
        kept_start_tree: false,
    }
}

/// Elements per chunk of the radix sort's parallel histogram and scatter.
const SORT_CHUNK: usize = 1 << 16;

/// Sorts `(key, payload)` pairs packed as `payload << 32 | key` by the low `key_bits` bits of
/// the key, stably: pairs with equal keys keep their input order. Least-significant-digit
/// radix sort, 8 bits per pass; a pass whose digit is the same for every pair is skipped.
/// Each pass histograms fixed chunks in parallel and scatters every chunk to its own output
/// positions, so the result does not depend on the thread count. (Pairs in index order with
/// the index as payload thus come out ordered by key, ties by index: the order the builders'
/// `key << 32 | index` sorts give, in at most 4 passes instead of 8.)
pub fn radix_sort_pairs(pairs: Vec<u64>, key_bits: u32) -> Vec<u64> {
    assert!(key_bits <= 32, "radix_sort_pairs sorts by at most 32 key bits");
    let n = pairs.len();
    let chunks = n.div_ceil(SORT_CHUNK);
    // Scatter targets are relaxed atomics so that chunks may write disjoint positions of one
    // array from several threads in safe code (a relaxed store is a plain store on x86).
    let mut src: Vec<AtomicU64> = pairs.into_iter().map(AtomicU64::new).collect();
    let mut dst: Vec<AtomicU64> = (0..n).into_par_iter().map(|_| AtomicU64::new(0)).collect();
    let load = |a: &AtomicU64| a.load(Ordering::Relaxed);
    for shift in (0..key_bits).step_by(8) {
        let mask = (1u64 << (key_bits - shift).min(8)) - 1;
        let digit = |x: u64| ((x >> shift) & mask) as usize;
        let histograms: Vec<[u32; 256]> = src
            .par_chunks(SORT_CHUNK)
            .map(|c| {
                let mut h = [0u32; 256];
                for a in c {
                    h[digit(load(a))] += 1;
                }
                h
            })
            .collect();
        // Start of every (chunk, digit) run in the output: digits in order, chunks in order.
        let mut starts = vec![[0usize; 256]; chunks];
        let mut at = 0usize;
        let mut trivial = false;
        for d in 0..256 {
            let total: usize = histograms.iter().map(|h| h[d] as usize).sum();
            trivial |= total == n;
            for (c, h) in histograms.iter().enumerate() {
                starts[c][d] = at;
                at += h[d] as usize;
            }
        }
        if trivial {
            continue;
        }
        src.par_chunks(SORT_CHUNK).zip(starts).for_each(|(c, mut next)| {
            for a in c {
                let x = load(a);
                let d = digit(x);
                dst[next[d]].store(x, Ordering::Relaxed);
                next[d] += 1;
            }
        });
        std::mem::swap(&mut src, &mut dst);
    }
    src.into_iter().map(AtomicU64::into_inner).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use bvhq_core::rng::Rng;

    /// The same order by the standard library's stable sort.
    fn reference_sort(pairs: &[u64], key_bits: u32) -> Vec<u64> {
        let mask = if key_bits == 32 { u32::MAX as u64 } else { (1u64 << key_bits) - 1 };
        let mut v = pairs.to_vec();
        v.sort_by_key(|x| x & mask);
        v
    }

    #[test]
    fn radix_sort_is_a_stable_sort_by_the_low_key_bits() {
        let mut rng = Rng::new(11);
        for (n, key_bits, key_range) in
            [(0, 32, 1u64 << 32), (1, 30, 1 << 30), (1000, 32, 1 << 32), (70_000, 30, 1 << 30), (150_000, 32, 40)]
        {
            // Payloads number the pairs, so stability shows in the output.
            let pairs: Vec<u64> = (0..n as u64).map(|i| (i << 32) | (rng.next_u64() % key_range)).collect();
            let sorted = radix_sort_pairs(pairs.clone(), key_bits);
            assert_eq!(sorted, reference_sort(&pairs, key_bits), "n {n} key bits {key_bits}");
        }
    }

    #[test]
    fn radix_sort_ignores_bits_above_the_key() {
        // Key bits 0..12 only: bits 12..32 (here the pair's position, reversed) must not count.
        let pairs: Vec<u64> = (0..5000u64).map(|i| (i << 32) | ((5000 - i) << 12) | (i * 7 % 4096)).collect();
        let sorted = radix_sort_pairs(pairs.clone(), 12);
        assert_eq!(sorted, reference_sort(&pairs, 12));
        assert!(sorted.windows(2).all(|w| (w[0] & 0xfff) <= (w[1] & 0xfff)));
    }

    #[test]
    fn radix_sort_gives_the_same_order_on_any_thread_count() {
        let mut rng = Rng::new(5);
        let pairs: Vec<u64> = (0..200_000u64).map(|i| (i << 32) | (rng.next_u64() % 5000)).collect();
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let four = rayon::ThreadPoolBuilder::new().num_threads(4).build().unwrap();
        let a = one.install(|| radix_sort_pairs(pairs.clone(), 32));
        let b = four.install(|| radix_sort_pairs(pairs.clone(), 32));
        assert_eq!(a, b);
    }
}
