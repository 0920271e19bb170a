//! A builder of your own, in full: top-down object-median splits on the largest axis of the
//! centroids, leaves of at most `max_leaf_size` triangles. docs/extending.md walks through it;
//! `crates/bvhq/tests/library_tour.rs` checks its trees and its SAH against a hand-computed one.

use bvhq_build::common::{build_info, triangle_references};
use bvhq_build::params::invalid;
use bvhq_build::{parse_params, BuildError, BuilderEntry, BuilderParams, ParamBuilder, Params};
use bvhq_core::{Aabb, Bvh, Node, Scene};
use serde::{Deserialize, Serialize};

/// Parameters of the `median` builder; `Default` holds the values of a plain run.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MedianParams {
    /// The largest leaf, in triangles (1..=64).
    pub max_leaf_size: u32,
}

impl Default for MedianParams {
    fn default() -> Self {
        MedianParams { max_leaf_size: 4 }
    }
}

impl Params for MedianParams {
    fn check(&self, builder: &str) -> Result<(), BuildError> {
        if !(1..=64).contains(&self.max_leaf_size) {
            return Err(invalid(builder, "max_leaf_size", self.max_leaf_size, "must be in 1..=64"));
        }
        Ok(())
    }
}

impl BuilderParams for MedianParams {
    const NAME: &'static str = "median";

    fn build_checked(&self, scene: &Scene) -> Result<Bvh, BuildError> {
        let mut refs = triangle_references(scene);
        let mut nodes = vec![Node::leaf(Aabb::EMPTY, 0, 0)];
        let mut work = vec![(0, 0, refs.len())]; // (node, first reference, references)
        while let Some((node, first, count)) = work.pop() {
            let part = &mut refs[first..first + count];
            let bounds = part.iter().fold(Aabb::EMPTY, |b, r| b.union(&r.bounds));
            if count <= self.max_leaf_size as usize {
                nodes[node] = Node::leaf(bounds, first as u32, count as u32);
                continue;
            }
            let centroids = Aabb::from_points(&part.iter().map(|r| r.bounds.center()).collect::<Vec<_>>());
            let axis = centroids.largest_axis();
            // Ties by triangle id: the tree is a function of the scene and the parameters.
            part.sort_by(|a, b| a.bounds.center()[axis].total_cmp(&b.bounds.center()[axis]).then(a.tri.cmp(&b.tri)));
            let left = nodes.len();
            nodes.extend([Node::leaf(Aabb::EMPTY, 0, 0); 2]);
            nodes[node] = Node::inner(bounds, left as u32, left as u32 + 1);
            work.push((left + 1, first + count / 2, count - count / 2));
            work.push((left, first, count / 2));
        }
        let info = build_info(scene, Self::NAME, self.to_json(), Some(self.max_leaf_size), false);
        Ok(Bvh { nodes, refs, info })
    }
}

/// The builder's registry entry, as the built-in ones in `crates/bvhq-build/src/registry.rs`.
pub fn entry() -> BuilderEntry {
    BuilderEntry {
        name: MedianParams::NAME,
        summary: "top-down object-median splits on the largest centroid axis",
        paper: "none: a baseline for the SAH builders",
        make: |kv| Ok(Box::new(ParamBuilder::new(parse_params::<MedianParams>(MedianParams::NAME, kv)?))),
    }
}
