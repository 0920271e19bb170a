//! A tour of bvhq as a library: a scene (a file or a zoo spec), trees from the builder
//! registry plus a builder of one's own ([`median`]), their SAH and EPO (Aila, Karras & Laine,
//! HPG 2013, Eq. 1 and 3), diffuse rays traced by the scalar kernel with counters (LCV: the
//! standard deviation of leaves visited per ray) and timed, and a small table.
//!
//! ```sh
//! cargo run --release --example library_tour -- [SCENE] [BUILDER...]
//! cargo run --release --example library_tour -- zoo:city:20000:1 lbvh sweep_sah median
//! ```
//!
//! `crates/bvhq/tests/library_tour.rs` runs [`tour`] on a small scene, so this stays working.

pub mod median;

use bvhq_build::{registry, BuildError, Builder};
use bvhq_metrics::{tree_metrics, CostModel};
use bvhq_trace::{measure_interleaved, trace_scalar, CounterSummary, Kernel, RayKind, RayParams, RaySet};
use bvhq_trace::{TimingParams, TraceLayout};

/// What the tour measured for one builder.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// The builder's registry name.
    pub builder: String,
    /// Leaves of the tree.
    pub leaves: usize,
    /// SAH cost (Eq. 1), C_inn = 1.2, C_tri = 1.0.
    pub sah: f64,
    /// End-point overlap (Eq. 3), exact.
    pub epo: f64,
    /// Leaves visited per diffuse ray, mean and standard deviation (the LCV).
    pub leaves_per_ray: (f64, f64),
    /// Triangle tests per ray, mean.
    pub tris_per_ray: f64,
    /// Rays that hit a triangle.
    pub hits: usize,
    /// Median scalar-kernel time per ray, in nanoseconds.
    pub ns_per_ray: f64,
}

/// Makes a builder by name: the registry's own, or the [`median`] builder of this example.
pub fn make(name: &str) -> Result<Box<dyn Builder>, BuildError> {
    let own = [median::entry()];
    let entry = registry().iter().chain(own.iter()).find(|e| e.name == name);
    (entry.ok_or_else(|| BuildError::UnknownBuilder(name.to_string()))?.make)(&[])
}

/// Builds every one of `builders` over the scene `spec`, checks each tree, computes its
/// metrics and traces the same diffuse rays (`res` pixels per viewpoint, `spp` per pixel,
/// seed 1) with each, timing `reps` runs of the scalar kernel.
pub fn tour(
    spec: &str,
    builders: &[&str],
    res: (u32, u32),
    spp: u32,
    reps: usize,
) -> Result<Vec<Row>, Box<dyn std::error::Error>> {
    let scene = bvhq_scenes::open_scene(spec)?;
    let params = RayParams { kind: RayKind::Diffuse, width: res.0, height: res.1, spp, ..RayParams::default() };
    // The rays depend on the scene and the parameters only; any tree finds the primary hits.
    let rays = RaySet::generate(&scene, &bvhq_trace::brute::median_split_tree(&scene), &params)?;
    let mut rows = Vec::new();
    for name in builders {
        let bvh = make(name)?.build(&scene)?;
        bvh.validate(&scene)?;
        let m = tree_metrics(&bvh, &scene, CostModel::default());
        let layout = TraceLayout::from_bvh(&bvh, &scene)?;
        let traced = trace_scalar(&layout, &rays, true);
        let c = CounterSummary::of(traced.counters.as_deref().unwrap_or_default());
        let timing = TimingParams { warmup: 1, reps, pin: false, ..TimingParams::default() };
        let t = &measure_interleaved(&[&layout], &rays, Kernel::Scalar, &timing)[0];
        rows.push(Row {
            builder: name.to_string(),
            leaves: bvh.leaf_count(),
            sah: m.sah,
            epo: m.epo,
            leaves_per_ray: (c.leaves.mean, c.leaves.sd),
            tris_per_ray: c.tris.mean,
            hits: traced.hits.iter().filter(|h| h.is_hit()).count(),
            ns_per_ray: t.median_ns_per_ray,
        });
    }
    Ok(rows)
}

/// The rows as a Markdown table.
pub fn table(rows: &[Row]) -> String {
    let mut s = String::from("| builder | leaves | SAH | EPO | leaves/ray | LCV | tris/ray | hits | ns/ray |\n");
    s += "|---|---:|---:|---:|---:|---:|---:|---:|---:|\n";
    for r in rows {
        s += &format!(
            "| {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.1} | {} | {:.1} |\n",
            r.builder,
            r.leaves,
            r.sah,
            r.epo,
            r.leaves_per_ray.0,
            r.leaves_per_ray.1,
            r.tris_per_ray,
            r.hits,
            r.ns_per_ray
        );
    }
    s
}

#[allow(dead_code)] // the tests include this file for `tour` and `table`
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let spec = args.first().map(String::as_str).unwrap_or("zoo:city:20000:1");
    let named: Vec<&str> = args.iter().skip(1).map(String::as_str).collect();
    let builders = if named.is_empty() { vec!["lbvh", "sweep_sah", "median"] } else { named };
    let rows = tour(spec, &builders, (128, 96), 4, 5)?;
    println!("{spec}: diffuse rays, 128x96 pixels per viewpoint, 4 per pixel, seed 1\n");
    print!("{}", table(&rows));
    Ok(())
}
