//! bvhq-study: the main job. Runs the paper's experiments over a scene set and writes the
//! report.
//!
//! - [`runner`]: scenes × builders × kernels, crash-safe and resumable,
//! - [`gpu_cells`]: the same cells on a GPU (CUDA kernels of Aila & Laine), when one is present,
//! - [`analysis`]: Pearson correlation, exact α/β blends, fixed weights across scenes,
//! - [`record`]: one result row per (scene, builder, rotation, layout, kernel),
//! - [`store`]: the result store keyed by everything that determines a cell,
//! - [`identity`]: the build identity (code, executable, SIMD ISA) every cell is keyed by,
//! - [`summary`]: the paper's tables computed from rows alone,
//! - [`out_of_sample`]: the §4 models scored out of sample (leave one builder out, leave one
//!   scene out, bootstrap intervals), their means over scenes and `validation.csv` lines,
//! - [`ray_distribution`]: beyond the paper, RSAH / REPO over a separate ray sample and the
//!   SAH's ray model measured,
//! - [`work`]: time explained by counted work (per-operation costs, calibrated SAH, verdict),
//! - [`validation`]: the fitting tools (NNLS, OLS, leave-one-out, MAPE, bootstrap intervals),
//! - [`wide_trees`]: beyond the paper, the metrics against 4-/8-wide trees and the builders'
//!   order by width,
//! - [`report`]: report.md, report.html (self-contained), results.csv, results.json,
//! - [`images`]: Figure 2 leaf-count images,
//! - [`layout_test`]: the node-permutation test (§6).

#![forbid(unsafe_code)]

pub mod analysis;
pub mod gpu_cells;
pub mod identity;
pub mod images;
pub mod layout_test;
pub mod out_of_sample;
pub mod ray_distribution;
pub mod record;
pub mod report;
pub mod runner;
pub mod store;
pub mod summary;
pub mod validation;
pub mod wide_trees;
pub mod work;
