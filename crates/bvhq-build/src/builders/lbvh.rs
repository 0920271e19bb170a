//! LBVH: linear BVH over Morton codes (Lauterbach et al. 2009), with the binary radix tree of
//! Karras, *Maximizing Parallelism in the Construction of BVHs, Octrees, and k-d Trees*
//! (HPG 2012).
//!
//! Reference-box centroids are quantised in the centroid bounds (default 10 bits per axis,
//! 30-bit codes; 21 bits per axis gives 63-bit codes), radix sorted with ties broken by
//! reference index, and the radix tree's n − 1 inner nodes are found independently (in
//! parallel) from the sorted codes, equal codes told apart by their sorted position
//! (δ = 64 + clz(i ⊕ j)). Boxes are computed bottom-up by a post-order walk from the root
//! (forked near the root with rayon::join when there are several threads; unions are exact,
//! so the boxes do not depend on the schedule). One reference per leaf, as the LBVH of Aila,
//! Karras & Laine 2013.
//!
//! Equal codes (coincident centroids, e.g. identical triangles) split by position, the top
//! bit in which their indices differ, so a run of equal codes becomes a balanced subtree and
//! the tree's depth stays logarithmic in such runs.
//!
//! 30-bit codes are sorted as (index, code) pairs by a stable 4-pass radix sort
//! ([`radix_sort_pairs`]: ties stay in index order, the same order as sorting the unique
//! `code << 32 | index` keys in 8 passes). Boxes need no parent array or arrival counters:
//! on several threads, one post-order walk after the per-node children; on one thread, the
//! same radix tree and its boxes come from one monotonic-stack pass
//! ([`radix_tree_children_sequential`]; it finishes each node after its children) instead of
//! two binary searches per node and a separate walk.
//!
//! Node layout: inner nodes 0..n−1 (root 0, Karras's numbering), then leaves n−1..2n−1 in
//! Morton order; leaf k holds reference k of the sorted reference array.

use crate::common::{build_info, radix_sort_pairs, triangle_references};
use crate::params::{invalid, BuildError, Params};
use crate::{BuilderParams, ParamBuilder};
use bvhq_core::{Aabb, Bvh, Node, Reference, Scene, Vec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicU32, Ordering};

/// Parameters of the `lbvh` builder (Karras 2012): Morton codes, binary radix tree, one
/// triangle per leaf.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LbvhParams {
    /// Bits per axis of the Morton code: 10 (30-bit codes, the default) or 21 (63-bit codes).
    pub morton_bits: u32,
}

impl Default for LbvhParams {
    fn default() -> Self {
        LbvhParams { morton_bits: 10 }
    }
}

impl Params for LbvhParams {
    fn check(&self, builder: &str) -> Result<(), BuildError> {
        if self.morton_bits != 10 && self.morton_bits != 21 {
            return Err(invalid(
                builder,
                "morton_bits",
                self.morton_bits,
                "must be 10 (30-bit codes) or 21 (63-bit codes)",
            ));
        }
        Ok(())
    }
}

/// The `lbvh` builder.
pub type Lbvh = ParamBuilder<LbvhParams>;

impl BuilderParams for LbvhParams {
    const NAME: &'static str = "lbvh";

    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        let refs = triangle_references(scene);
        Ok(lbvh_from_refs(scene, refs, self, Self::NAME, self.to_json(), false))
    }
}

/// Spreads the low 10 bits of `v` to every third bit (bit k goes to bit 3k).
#[inline]
fn spread_bits_10(v: u32) -> u64 {
    let mut x = (v & 0x3ff) as u64;
    x = (x | (x << 16)) & 0x0300_00ff;
    x = (x | (x << 8)) & 0x0300_f00f;
    x = (x | (x << 4)) & 0x030c_30c3;
    x = (x | (x << 2)) & 0x0924_9249;
    x
}

/// Spreads the low 21 bits of `v` to every third bit.
#[inline]
fn spread_bits_21(v: u32) -> u64 {
    let mut x = (v & 0x1f_ffff) as u64;
    x = (x | (x << 32)) & 0x001f_0000_0000_ffff;
    x = (x | (x << 16)) & 0x001f_0000_ff00_00ff;
    x = (x | (x << 8)) & 0x100f_00f0_0f00_f00f;
    x = (x | (x << 4)) & 0x10c3_0c30_c30c_30c3;
    x = (x | (x << 2)) & 0x1249_2492_4924_9249;
    x
}

/// Quantises points into a box on a grid of 2^bits cells per axis.
#[derive(Clone, Copy, Debug)]
pub struct MortonGrid {
    /// The grid's lower corner (the bounds' `min`).
    pub origin: Vec3,
    /// Cells per unit length per axis (0 on an axis where the box is flat).
    pub scale: Vec3,
    /// Bits per axis of a cell coordinate (2^bits cells per axis).
    pub bits: u32,
}

impl MortonGrid {
    /// The grid of 2^`bits` cells per axis over `bounds`.
    pub fn new(bounds: &Aabb, bits: u32) -> MortonGrid {
        let cells = (1u64 << bits) as f32;
        let e = bounds.extent();
        let inv = |d: f32| if d > 0.0 { cells / d } else { 0.0 };
        MortonGrid { origin: bounds.min, scale: Vec3::new(inv(e.x), inv(e.y), inv(e.z)), bits }
    }

    /// The grid cell of `p` per axis, clamped to 0..2^bits − 1.
    #[inline]
    pub fn cell(&self, p: Vec3) -> [u32; 3] {
        let max = ((1u64 << self.bits) - 1) as f32;
        let q = ((p - self.origin) * self.scale).clamp(Vec3::ZERO, Vec3::splat(max));
        [q.x as u32, q.y as u32, q.z as u32]
    }

    /// The Morton code of `p`: x in the highest bit of each triple, then y, then z.
    #[inline]
    pub fn code(&self, p: Vec3) -> u64 {
        let [x, y, z] = self.cell(p);
        if self.bits == 10 {
            (spread_bits_10(x) << 2) | (spread_bits_10(y) << 1) | spread_bits_10(z)
        } else {
            (spread_bits_21(x) << 2) | (spread_bits_21(y) << 1) | spread_bits_21(z)
        }
    }
}

/// Sort key for 63-bit codes: the code, then the reference index (rdst level 0 = least
/// significant byte).
#[derive(Clone, Copy)]
struct WideKey {
    code: u64,
    index: u32,
}

impl rdst::RadixKey for WideKey {
    const LEVELS: usize = 12;
    #[inline]
    fn get_level(&self, level: usize) -> u8 {
        if level < 4 {
            (self.index >> (8 * level)) as u8
        } else {
            (self.code >> (8 * (level - 4))) as u8
        }
    }
}

/// Morton codes of the reference centroids in ascending order, with the permutation that
/// sorts them (ties broken by reference index). Every key is unique, so the order does not
/// depend on the sort's internals or the thread count.
pub fn sorted_morton_codes(refs: &[Reference], bits: u32) -> (Vec<u64>, Vec<u32>) {
    use rdst::RadixSort;
    let centroid_bounds = refs
        .par_iter()
        .fold(
            || Aabb::EMPTY,
            |mut b, r| {
                b.grow(r.bounds.center());
                b
            },
        )
        .reduce(|| Aabb::EMPTY, |a, b| a.union(&b));
    let grid = MortonGrid::new(&centroid_bounds, bits);
    if bits <= 10 {
        // (index, code) pairs sorted stably by the 30-bit code: ties stay in index order.
        let pairs: Vec<u64> =
            refs.par_iter().enumerate().map(|(i, r)| ((i as u64) << 32) | grid.code(r.bounds.center())).collect();
        radix_sort_pairs(pairs, 3 * bits).into_par_iter().map(|p| (p & 0xffff_ffff, (p >> 32) as u32)).unzip()
    } else {
        let mut keys: Vec<WideKey> = refs
            .par_iter()
            .enumerate()
            .map(|(i, r)| WideKey { code: grid.code(r.bounds.center()), index: i as u32 })
            .collect();
        keys.radix_sort_unstable();
        keys.into_par_iter().map(|k| (k.code, k.index)).unzip()
    }
}

/// Length of the common prefix of sorted keys i and j, where key k is (code k, k): equal
/// codes are told apart by their position. −1 when j is out of range (Karras 2012).
#[inline]
fn common_prefix(codes: &[u64], i: usize, j: isize) -> i32 {
    if j < 0 || j as usize >= codes.len() {
        return -1;
    }
    let j = j as usize;
    let x = codes[i] ^ codes[j];
    if x != 0 {
        x.leading_zeros() as i32
    } else {
        64 + ((i ^ j) as u32).leading_zeros() as i32
    }
}

/// Child of a radix-tree inner node: an inner node index, or a leaf (sorted position).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RadixChild {
    /// An inner node of the radix tree, by index.
    Inner(u32),
    /// A leaf: the position of its reference in Morton order.
    Leaf(u32),
}

/// The children of inner node `i` of the Karras radix tree over sorted `codes` (n ≥ 2,
/// i < n − 1). Inner node 0 is the root.
pub fn radix_tree_children(codes: &[u64], i: usize) -> [RadixChild; 2] {
    let ii = i as isize;
    // Direction of the node's range: towards the neighbour with the longer common prefix.
    let d: isize = if common_prefix(codes, i, ii + 1) > common_prefix(codes, i, ii - 1) { 1 } else { -1 };
    let delta_min = common_prefix(codes, i, ii - d);
    // Upper bound of the range length by doubling, then the exact length by binary search.
    let mut l_max: isize = 2;
    while common_prefix(codes, i, ii + l_max * d) > delta_min {
        l_max *= 2;
    }
    let mut l: isize = 0;
    let mut t = l_max / 2;
    while t >= 1 {
        if common_prefix(codes, i, ii + (l + t) * d) > delta_min {
            l += t;
        }
        t /= 2;
    }
    let j = ii + l * d;
    // Split position: the last key sharing more than delta_node bits with key i.
    let delta_node = common_prefix(codes, i, j);
    let mut s: isize = 0;
    let mut t = l;
    loop {
        t = (t + 1) >> 1;
        if common_prefix(codes, i, ii + (s + t) * d) > delta_node {
            s += t;
        }
        if t <= 1 {
            break;
        }
    }
    let gamma = ii + s * d + d.min(0);
    let left = if ii.min(j) == gamma { RadixChild::Leaf(gamma as u32) } else { RadixChild::Inner(gamma as u32) };
    let right =
        if ii.max(j) == gamma + 1 { RadixChild::Leaf(gamma as u32 + 1) } else { RadixChild::Inner(gamma as u32 + 1) };
    [left, right]
}

/// Every inner node's children, in Karras's numbering, from one sequential pass: the radix
/// tree is the Cartesian tree of the adjacent common prefixes δᵢ = δ(i, i + 1) (the split of
/// a key range is its unique minimum δ: sorted keys sharing p bits change bit p + 1 exactly
/// once). A monotonic stack gives each split's nearest smaller δ on both sides, hence its key
/// range [a, b] (the neighbour below it on the stack and the one that pops it); the split
/// is its parent's left child (Karras number b) when the nearer
/// smaller δ — the parent — is on the right, else the right child (number a); the root is 0.
/// The same children as [`radix_tree_children`] for every node, at a few operations per key
/// and about one unpredictable branch, against two binary searches per node (the per-node
/// form is the one that runs in parallel).
pub fn radix_tree_children_sequential(codes: &[u64], encode: impl Fn(RadixChild) -> u32) -> Vec<[u32; 2]> {
    let mut children = vec![[0u32; 2]; codes.len().saturating_sub(1)];
    radix_tree_splits(codes, |number, left, right| children[number] = [encode(left), encode(right)]);
    children
}

/// The pass of [`radix_tree_children_sequential`]: `emit(number, left, right)` for every inner
/// node, in post-order (a split leaves the stack after both its children have), so a caller
/// can compute each node's box from its children's as it goes.
fn radix_tree_splits(codes: &[u64], mut emit: impl FnMut(usize, RadixChild, RadixChild)) {
    let n = codes.len();
    assert!(n >= 2, "a radix tree needs two keys");
    let m = n - 1;
    // Splits whose right neighbour with a smaller δ is not known yet, with their δ; δ is
    // increasing from bottom to top, so the entry below a split is its previous smaller one.
    let mut stack: Vec<(usize, i32)> = Vec::with_capacity(128);
    for i in 0..=m {
        // Position m is a sentinel below every δ: it completes the splits left on the stack.
        let di = if i < m { common_prefix(codes, i, i as isize + 1) } else { i32::MIN };
        while let Some(&(s, ds)) = stack.last() {
            if ds <= di {
                break;
            }
            stack.pop();
            let prev = stack.last().copied();
            let next = (i < m).then_some((i, di));
            let a = prev.map_or(0, |(p, _)| p + 1);
            let b = next.map_or(n - 1, |(q, _)| q);
            let number = match (prev, next) {
                (None, None) => 0,
                (None, Some(_)) => b,
                (Some(_), None) => a,
                (Some((_, dp)), Some((_, dq))) => {
                    if dq > dp {
                        b
                    } else {
                        a
                    }
                }
            };
            let left = if a == s { RadixChild::Leaf(s as u32) } else { RadixChild::Inner(s as u32) };
            let right = if s + 1 == b { RadixChild::Leaf(s as u32 + 1) } else { RadixChild::Inner(s as u32 + 1) };
            emit(number, left, right);
        }
        if i < m {
            stack.push((i, di));
        }
    }
}

/// A box written by one task of the bottom-up walk and read after it: six f32 stored as bits
/// in relaxed atomics (plain loads and stores); rayon::join orders the accesses.
struct SharedBox([AtomicU32; 6]);

impl SharedBox {
    fn new() -> Self {
        SharedBox(std::array::from_fn(|_| AtomicU32::new(0)))
    }
    #[inline]
    fn store(&self, b: &Aabb) {
        let v = [b.min.x, b.min.y, b.min.z, b.max.x, b.max.y, b.max.z];
        for (a, x) in self.0.iter().zip(v) {
            a.store(x.to_bits(), Ordering::Relaxed);
        }
    }
    #[inline]
    fn load(&self) -> Aabb {
        let v: [f32; 6] = std::array::from_fn(|k| f32::from_bits(self.0[k].load(Ordering::Relaxed)));
        Aabb::new(Vec3::new(v[0], v[1], v[2]), Vec3::new(v[3], v[4], v[5]))
    }
}

/// Up to this many threads the radix tree and its boxes come from the sequential pass
/// ([`radix_tree_splits`]); with more, from the per-node searches and a parallel walk, whose
/// twice larger work then pays (on 2 threads the sequential pass measured faster).
const FUSED_MAX_THREADS: usize = 2;

/// The bottom-up box walk forks at inner nodes above this depth.
const PARALLEL_WALK_DEPTH: u32 = 10;

/// The post-order box walk over the radix tree (nodes numbered as in [`lbvh_from_refs`]).
struct BoxWalk<'a> {
    children: &'a [[u32; 2]],
    boxes: &'a [SharedBox],
    /// The sorted references, one per leaf.
    leaves: &'a [Reference],
}

impl BoxWalk<'_> {
    /// The box of node `node` at depth `depth`, stored for every inner node on the way.
    fn subtree_box(&self, node: u32, depth: u32) -> Aabb {
        let inner_count = self.children.len();
        if node as usize >= inner_count {
            return self.leaves[node as usize - inner_count].bounds;
        }
        let [l, r] = self.children[node as usize];
        let (lb, rb) = if depth < PARALLEL_WALK_DEPTH {
            rayon::join(|| self.subtree_box(l, depth + 1), || self.subtree_box(r, depth + 1))
        } else {
            (self.subtree_box(l, depth + 1), self.subtree_box(r, depth + 1))
        };
        let b = lb.union(&rb);
        self.boxes[node as usize].store(&b);
        b
    }
}

/// An LBVH over `refs`: one reference per leaf, Morton codes of reference-box centroids
/// quantised in the centroid bounds. `builder_name`, `builder_params` and
/// `splits_references` go into the tree's [`bvhq_core::BuildInfo`]. `refs` must not be empty.
pub fn lbvh_from_refs(
    scene: &Scene,
    refs: Vec<Reference>,
    params: &LbvhParams,
    builder_name: &str,
    builder_params: serde_json::Value,
    splits_references: bool,
) -> Bvh {
    assert!(!refs.is_empty(), "lbvh_from_refs needs at least one reference");
    let info = build_info(scene, builder_name, builder_params, Some(1), splits_references);
    let n = refs.len();
    if n == 1 {
        return Bvh { nodes: vec![Node::leaf(refs[0].bounds, 0, 1)], refs, info };
    }
    let (codes, order) = sorted_morton_codes(&refs, params.morton_bits);
    let sorted_refs: Vec<Reference> = order.par_iter().map(|&i| refs[i as usize]).collect();
    drop(refs);

    // Node index of a radix-tree child: inner nodes first, then leaves.
    let inner_count = n - 1;
    let node_index = |c: RadixChild| match c {
        RadixChild::Inner(i) => i,
        RadixChild::Leaf(k) => (inner_count + k as usize) as u32,
    };
    if rayon::current_num_threads() <= FUSED_MAX_THREADS {
        // One pass makes every inner node with its box, in post-order (children first), while
        // another thread (when there is one) writes the leaves.
        let mut nodes = vec![Node::inner(Aabb::EMPTY, 0, 0); 2 * n - 1];
        let (inner, leaves) = nodes.split_at_mut(inner_count);
        rayon::join(
            || {
                radix_tree_splits(&codes, |number, left, right| {
                    let child_box = |c: RadixChild, inner: &[Node]| match c {
                        RadixChild::Inner(i) => inner[i as usize].bounds,
                        RadixChild::Leaf(k) => sorted_refs[k as usize].bounds,
                    };
                    let b = child_box(left, inner).union(&child_box(right, inner));
                    inner[number] = Node::inner(b, node_index(left), node_index(right));
                })
            },
            || {
                leaves.par_iter_mut().zip(&sorted_refs).enumerate().for_each(|(k, (leaf, r))| {
                    *leaf = Node::leaf(r.bounds, k as u32, 1);
                })
            },
        );
        return Bvh { nodes, refs: sorted_refs, info };
    }
    let children: Vec<[u32; 2]> =
        (0..inner_count).into_par_iter().map(|i| radix_tree_children(&codes, i).map(node_index)).collect();

    // Boxes bottom-up: a post-order walk from the root (each box the exact union of its
    // children's, so forking the walk near the root does not change the result).
    let boxes: Vec<SharedBox> = (0..inner_count).into_par_iter().map(|_| SharedBox::new()).collect();
    let walk = BoxWalk { children: &children, boxes: &boxes, leaves: &sorted_refs };
    walk.subtree_box(0, 0);

    let mut nodes: Vec<Node> = Vec::with_capacity(2 * n - 1);
    nodes.par_extend(children.par_iter().enumerate().map(|(i, c)| Node::inner(boxes[i].load(), c[0], c[1])));
    nodes.par_extend(sorted_refs.par_iter().enumerate().map(|(k, r)| Node::leaf(r.bounds, k as u32, 1)));
    Bvh { nodes, refs: sorted_refs, info }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Builder;
    use bvhq_core::testing;

    fn naive_spread(v: u32, bits: u32) -> u64 {
        (0..bits).map(|k| (((v >> k) & 1) as u64) << (3 * k)).sum()
    }

    #[test]
    fn bit_spreading_matches_naive() {
        let mut r = bvhq_core::rng::Rng::new(7);
        for _ in 0..1000 {
            let v = r.next_u64() as u32;
            assert_eq!(spread_bits_10(v), naive_spread(v & 0x3ff, 10));
            assert_eq!(spread_bits_21(v), naive_spread(v & 0x1f_ffff, 21));
        }
        assert_eq!(spread_bits_10(0x3ff), 0x0924_9249);
        assert_eq!(spread_bits_21(0x1f_ffff), 0x1249_2492_4924_9249);
    }

    #[test]
    fn grid_corners_and_flat_axes() {
        let b = Aabb::new(Vec3::ZERO, Vec3::new(1.0, 2.0, 0.0));
        let g = MortonGrid::new(&b, 10);
        assert_eq!(g.cell(Vec3::ZERO), [0, 0, 0]);
        assert_eq!(g.cell(Vec3::new(1.0, 2.0, 0.0)), [1023, 1023, 0]);
        assert_eq!(g.cell(Vec3::new(0.5, 1.0, 0.0)), [512, 512, 0]);
        assert_eq!(g.code(Vec3::new(1.0, 2.0, 0.0)), (0x0924_9249 << 2) | (0x0924_9249 << 1));
        let g = MortonGrid::new(&b, 21);
        assert_eq!(g.cell(Vec3::new(1.0, 2.0, 0.0)), [(1 << 21) - 1, (1 << 21) - 1, 0]);
    }

    #[test]
    fn params_are_checked() {
        assert!(LbvhParams { morton_bits: 10 }.check("lbvh").is_ok());
        assert!(LbvhParams { morton_bits: 21 }.check("lbvh").is_ok());
        let e = LbvhParams { morton_bits: 12 }.check("lbvh").unwrap_err();
        assert!(e.to_string().contains("morton_bits"), "{e}");
    }

    #[test]
    fn valid_trees_on_small_scenes() {
        for bits in [10, 21] {
            for scene in
                [testing::random_soup(1, 0.1, 1), testing::random_soup(2, 0.1, 1), testing::awkward_soup(50, 3)]
            {
                let bvh = Lbvh::new(LbvhParams { morton_bits: bits }).build(&scene).unwrap();
                bvh.validate(&scene).unwrap();
                assert_eq!(bvh.leaf_count(), scene.triangle_count());
            }
        }
    }

    #[test]
    fn sequential_radix_tree_equals_karras_per_node() {
        let mut rng = bvhq_core::rng::Rng::new(11);
        for case in 0..300 {
            let n = 2 + (case * 7) % 90;
            // Few distinct codes in some cases (many equal keys), wide spreads in others.
            let spread = [2u64, 8, 1 << 10, 1 << 30][case % 4];
            let mut codes: Vec<u64> = (0..n).map(|_| (rng.f32() as f64 * spread as f64) as u64).collect();
            codes.sort_unstable();
            let encode = |c: RadixChild| match c {
                RadixChild::Inner(i) => 2 * i,
                RadixChild::Leaf(k) => 2 * k + 1,
            };
            let seq = radix_tree_children_sequential(&codes, encode);
            for (i, c) in seq.iter().enumerate() {
                assert_eq!(*c, radix_tree_children(&codes, i).map(encode), "case {case} (n {n}) node {i}");
            }
        }
    }

    #[test]
    fn all_equal_codes_give_a_balanced_tree() {
        // Coincident triangles: every code is equal, so the index bits alone shape the tree.
        let p = vec![Vec3::ZERO, Vec3::X, Vec3::Y];
        let scene = Scene::new("same", "<test>", p, vec![[0, 1, 2]; 64]).unwrap();
        let bvh = Lbvh::new(LbvhParams::default()).build(&scene).unwrap();
        bvh.validate(&scene).unwrap();
        assert_eq!(bvh.max_depth(), 6);
    }
}
