//! The builder registry: every builder by name, with a one-line summary and its paper.
//! The CLI and the study find builders only here.

use crate::builders::{agglo, binned_sah, lbvh, ploc, sbvh, streelet, sweep_sah};
use crate::optimize::{anneal, bittner, reinsertion, rotations, treelet};
use crate::{parse_params, BuildError, Builder, BuilderParams, ParamBuilder};

/// Makes a builder from `key=value` overrides of its default parameters.
pub type MakeBuilder = fn(&[(String, String)]) -> Result<Box<dyn Builder>, BuildError>;

/// One registered builder: its name, what it does, the paper it implements, and how to make it.
pub struct BuilderEntry {
    /// The name the CLI, the study and [`make_builder`] know it by (`sweep_sah`).
    pub name: &'static str,
    /// One line on what it does, for `bvhq builders`.
    pub summary: &'static str,
    /// The paper it implements.
    pub paper: &'static str,
    /// Makes the builder from `key=value` overrides of its default parameters.
    pub make: MakeBuilder,
}

/// The nine builders of Aila, Karras & Laine 2013, in the order of the paper's tables.
pub const PAPER_BUILDERS: [&str; 9] =
    ["lbvh", "sweep_sah", "sbvh", "agglo", "bittner", "hill_climb", "anneal", "treelet", "streelet"];

/// All registered builders.
pub fn registry() -> &'static [BuilderEntry] {
    &ENTRIES
}

static ENTRIES: [BuilderEntry; 12] = [
    BuilderEntry {
        name: "lbvh",
        summary: "Morton-code radix tree, one triangle per leaf",
        paper: "Karras 2012, Maximizing Parallelism in the Construction of BVHs, Octrees, and k-d Trees (after Lauterbach et al. 2009)",
        make: make::<lbvh::LbvhParams>,
    },
    BuilderEntry {
        name: "sweep_sah",
        summary: "top-down full-sweep SAH object splits (the paper's BBVH)",
        paper: "MacDonald & Booth 1990, Heuristics for Ray Tracing Using Space Subdivision",
        make: make::<sweep_sah::SweepSahParams>,
    },
    BuilderEntry {
        name: "binned_sah",
        summary: "top-down binned SAH object splits over centroid bounds (16 bins)",
        paper: "Wald 2007, On fast Construction of SAH-based Bounding Volume Hierarchies",
        make: make::<binned_sah::BinnedSahParams>,
    },
    BuilderEntry {
        name: "agglo",
        summary: "exact greedy agglomerative clustering (surface-area distance), then the SAH leaf collapse",
        paper: "Walter, Bala, Kulkarni & Pingali 2008, Fast Agglomerative Clustering for Rendering",
        make: make::<agglo::AggloParams>,
    },
    BuilderEntry {
        name: "ploc",
        summary: "parallel locally-ordered clustering over Morton order, then the SAH leaf collapse",
        paper: "Meister & Bittner 2018, Parallel Locally-Ordered Clustering for Bounding Volume Hierarchy Construction",
        make: make::<ploc::PlocParams>,
    },
    BuilderEntry {
        name: "reinsertion",
        summary: "parallel reinsertion optimiser started from PLOC or LBVH, then the SAH leaf collapse",
        paper: "Meister & Bittner 2018, Parallel Reinsertion for Bounding Volume Hierarchy Optimization",
        make: make::<reinsertion::ReinsertionParams>,
    },
    BuilderEntry {
        name: "sbvh",
        summary: "full-sweep SAH with spatial splits (chopped binning, reference unsplitting), alpha = 1e-5",
        paper: "Stich, Friedrich & Dietrich 2009, Spatial Splits in Bounding Volume Hierarchies",
        make: make::<sbvh::SbvhParams>,
    },
    BuilderEntry {
        name: "streelet",
        summary: "triangle-splitting pre-pass (30% quota), LBVH, treelet restructuring, SAH leaf collapse",
        paper: "Karras & Aila 2013, Fast Parallel Construction of High-Quality Bounding Volume Hierarchies",
        make: make::<streelet::StreeletParams>,
    },
    BuilderEntry {
        name: "bittner",
        summary: "LBVH optimised by removing and reinserting inefficient nodes (branch and bound), then SAH leaf collapse",
        paper: "Bittner, Hapala & Havran 2013, Fast Insertion-Based Optimization of Bounding Volume Hierarchies",
        make: make::<bittner::BittnerParams>,
    },
    BuilderEntry {
        name: "hill_climb",
        summary: "LBVH optimised by greedy tree rotations (hill climbing), then SAH leaf collapse",
        paper: "Kensler 2008, Tree Rotations for Improving Bounding Volume Hierarchies",
        make: make::<rotations::HillClimbParams>,
    },
    BuilderEntry {
        name: "anneal",
        summary: "LBVH optimised by tree rotations under simulated annealing, then SAH leaf collapse",
        paper: "Kensler 2008, Tree Rotations for Improving Bounding Volume Hierarchies",
        make: make::<anneal::AnnealParams>,
    },
    BuilderEntry {
        name: "treelet",
        summary: "LBVH optimised by treelet restructuring (7-leaf DP, 3 rounds), then SAH leaf collapse",
        paper: "Karras & Aila 2013, Fast Parallel Construction of High-Quality Bounding Volume Hierarchies",
        make: make::<treelet::TreeletBuilderParams>,
    },
];

/// Makes the builder of parameter set `P` from `key=value` overrides of its defaults.
fn make<P: BuilderParams>(kv: &[(String, String)]) -> Result<Box<dyn Builder>, BuildError> {
    Ok(Box::new(ParamBuilder::new(parse_params::<P>(P::NAME, kv)?)))
}

/// Finds a builder by name and makes it with the given parameter overrides.
pub fn make_builder(name: &str, kv: &[(String, String)]) -> Result<Box<dyn Builder>, BuildError> {
    let entry =
        registry().iter().find(|e| e.name == name).ok_or_else(|| BuildError::UnknownBuilder(name.to_string()))?;
    (entry.make)(kv)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_entry_makes_the_builder_of_its_name() {
        let scene = bvhq_core::testing::random_soup(50, 0.2, 1);
        for (i, e) in registry().iter().enumerate() {
            assert!(registry()[..i].iter().all(|o| o.name != e.name), "{} registered twice", e.name);
            let b = (e.make)(&[]).unwrap();
            assert_eq!(b.name(), e.name);
            let bvh = b.build(&scene).unwrap();
            assert_eq!(bvh.info.builder, e.name);
            assert_eq!(bvh.info.params, b.params());
        }
        for name in PAPER_BUILDERS {
            assert!(make_builder(name, &[]).is_ok(), "{name}");
        }
        assert!(matches!(make_builder("nope", &[]), Err(BuildError::UnknownBuilder(_))));
    }

    #[test]
    fn builders_made_directly_check_their_parameters_before_building() {
        let scene = bvhq_core::testing::random_soup(20, 0.2, 1);
        let lbvh = lbvh::Lbvh::new(lbvh::LbvhParams { morton_bits: 12 });
        assert!(lbvh.build(&scene).unwrap_err().to_string().contains("morton_bits"));
        let bad = bittner::BittnerParams { patience: 0, ..Default::default() };
        assert!(bittner::Bittner::new(bad).build(&scene).unwrap_err().to_string().contains("patience"));
        let bad = anneal::AnnealParams { cooling: 0.0, ..Default::default() };
        assert!(anneal::Anneal::new(bad).build(&scene).unwrap_err().to_string().contains("cooling"));
    }
}
