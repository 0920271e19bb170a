//! The report: `report.md`, a self-contained `report.html` (inline SVG figures, no network),
//! `results.csv`, `validation.csv` (the out-of-sample statistics) and `results.json`, all made
//! from stored rows alone (so `bvhq report` can redo it and merge folders).
//!
//! In-sample numbers (a fit scored on the builders or scenes it was fitted on) and
//! out-of-sample ones (scored on builders or scenes left out of the fit) are in separate
//! tables whose titles and columns say which they are.

use crate::analysis::mean_of_present;
use crate::out_of_sample::{CompareRow, ValidationRow, STATISTICS};
use crate::record::ResultRow;
use crate::summary::{summarise, SceneFit, Summary};
use crate::work::WORK_STATISTICS;
use std::fmt::Write as _;
use std::path::Path;

fn f(v: Option<f64>, digits: usize) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{x:.digits$}"),
        _ => "–".into(),
    }
}

fn alpha_beta(fit: &SceneFit) -> (String, String) {
    let se =
        fit.sah_epo.as_ref().map(|b| format!("{:.3} (α={:.2})", b.correlation, b.weights[1])).unwrap_or("–".into());
    let sel = fit
        .sah_epo_lcv
        .as_ref()
        .map(|b| format!("{:.3} (α={:.2}, β={:.2})", b.correlation, b.weights[1], b.weights[2]))
        .unwrap_or("–".into());
    (se, sel)
}

/// The CPU of a row's machine description (its `cpu` field; the whole text if it is not
/// the JSON the study writes).
fn cpu_of(machine: &str) -> String {
    serde_json::from_str::<serde_json::Value>(machine)
        .ok()
        .and_then(|m| m.get("cpu").and_then(|c| c.as_str()).map(String::from))
        .unwrap_or_else(|| machine.to_string())
}

/// Warnings about what the rows mix: several build identities, several CPUs, or the same cell
/// (scene, rotation, builder, layout, kernel) more than once. Shown first in the report (and
/// printed by `bvhq report`), since such rows are not one experiment.
pub fn mixture_warnings(rows: &[ResultRow]) -> Vec<String> {
    use std::collections::BTreeMap;
    let mut out = Vec::new();
    let count = |key: &dyn Fn(&ResultRow) -> String| {
        let mut m: BTreeMap<String, usize> = BTreeMap::new();
        for r in rows {
            *m.entry(key(r)).or_default() += 1;
        }
        m
    };
    let listed =
        |m: &BTreeMap<String, usize>| m.iter().map(|(k, n)| format!("{k} ({n} rows)")).collect::<Vec<_>>().join("; ");
    let builds = count(&|r| if r.build_id.is_empty() { "(none recorded)".into() } else { r.build_id.clone() });
    if builds.len() > 1 {
        out.push(format!(
            "The rows come from {} different builds: {}. Timings and trees of different code are not one experiment; re-run the study with one build to compare them.",
            builds.len(),
            listed(&builds)
        ));
    }
    let cpus = count(&|r| cpu_of(&r.machine));
    if cpus.len() > 1 {
        out.push(format!(
            "The rows were measured on {} different CPUs: {}. ns/ray of different machines do not compare.",
            cpus.len(),
            listed(&cpus)
        ));
    }
    let gpus = count(&|r| r.gpu.gpu_name.clone().unwrap_or_default());
    let gpus: Vec<&String> = gpus.keys().filter(|g| !g.is_empty()).collect();
    if gpus.len() > 1 {
        out.push(format!(
            "The GPU rows were measured on {} different GPUs: {}. ns/ray of different GPUs do not compare.",
            gpus.len(),
            gpus.iter().map(|g| g.as_str()).collect::<Vec<_>>().join(", ")
        ));
    }
    let cells = count(&|r| format!("{} rot {} {} {} {}", r.scene, r.rotation_deg, r.builder, r.layout, r.kernel));
    let dups: Vec<String> = cells.iter().filter(|(_, n)| **n > 1).map(|(c, n)| format!("{c} ×{n}")).collect();
    if !dups.is_empty() {
        out.push(format!(
            "{} cells appear more than once (every copy enters the fits): {}{}.",
            dups.len(),
            dups.iter().take(5).cloned().collect::<Vec<_>>().join("; "),
            if dups.len() > 5 { "; …" } else { "" }
        ));
    }
    out
}

/// What the report says of the GPU rows (kernels `gpu_scalar`, `gpu_simd`): the devices, and
/// how many GPU hits differ from the CPU scalar kernel's; `None` without GPU rows.
pub fn gpu_note(rows: &[ResultRow]) -> Option<String> {
    let gpu: Vec<&ResultRow> = rows.iter().filter(|r| r.gpu.gpu_name.is_some()).collect();
    if gpu.is_empty() {
        return None;
    }
    let mut devices: Vec<String> = gpu
        .iter()
        .map(|r| {
            let g = &r.gpu;
            format!(
                "{} (compute {}, {:.0} MHz, memory {:.0} MHz, driver {}, runtime {})",
                g.gpu_name.as_deref().unwrap_or("?"),
                g.gpu_compute_capability.as_deref().unwrap_or("?"),
                g.gpu_clock_mhz.unwrap_or(0.0),
                g.gpu_memory_clock_mhz.unwrap_or(0.0),
                g.gpu_driver.unwrap_or(0),
                g.gpu_runtime.unwrap_or(0)
            )
        })
        .collect();
    devices.sort();
    devices.dedup();
    let rays: u64 = gpu.iter().map(|r| r.rays).sum();
    let differing: u64 = gpu.iter().map(|r| r.gpu.gpu_hit_differences.unwrap_or(0)).sum();
    let mut note = format!(
        "GPU kernels (`gpu_simd`: persistent warps of 32 lanes; `gpu_scalar`: the same kernel with 31 of 32 lanes exited at launch, as in the paper) measured on {}. GPU hits that differ from the CPU scalar kernel's: {differing} of {rays} rays over {} rows.",
        devices.join("; "),
        gpu.len()
    );
    if gpu.iter().any(|r| r.gpu.gpu_emulation == Some(true)) {
        note.push_str(" **Some GPU rows come from the host emulation of the GPU kernels: their times are a CPU's and say nothing about a GPU.**");
    }
    Some(note)
}

/// Markdown tables of the whole summary. `notices` (and the [`mixture_warnings`] of the
/// rows) come first, under "Warnings".
pub fn markdown(rows: &[ResultRow], s: &Summary, extra_notes: &str, notices: &[String]) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "# bvhq study report\n");
    let warnings: Vec<String> = notices.iter().cloned().chain(mixture_warnings(rows)).collect();
    if !warnings.is_empty() {
        let _ = writeln!(out, "## Warnings\n");
        for w in &warnings {
            let _ = writeln!(out, "**Warning:** {w}\n");
        }
    }
    let _ = writeln!(out, "{extra_notes}\n");
    let _ = writeln!(
        out,
        "Correlations are Pearson coefficients over the builders of one scene (n = samples per scene, \
         usually 9–12): with so few samples a single noisy measurement moves them; the relative measurement \
         spread (IQR/median) is given per scene.\n"
    );
    let _ = writeln!(out, "## Table 2 (in-sample): correlation with ns/ray across scenes\n");
    let _ = writeln!(out, "| kernel | scenes | | SAH | SAH+EPO | SAH+EPO+LCV | mean α (SAH+EPO) |");
    let _ = writeln!(out, "|---|---:|---|---:|---:|---:|---:|");
    for a in &s.aggregates {
        let _ = writeln!(
            out,
            "| {} | {} | average | {} | {} | {} | {} |",
            a.kernel,
            a.scenes,
            f(a.mean_sah, 3),
            f(a.mean_sah_epo, 3),
            f(a.mean_sah_epo_lcv, 3),
            f(a.mean_alpha, 2)
        );
        let _ = writeln!(
            out,
            "| | | minimum | {} | {} | {} | |",
            f(a.min_sah, 3),
            f(a.min_sah_epo, 3),
            f(a.min_sah_epo_lcv, 3)
        );
    }
    let _ = writeln!(out, "\nThe three fits are nested least-squares fits on the same samples (in-sample): SAH ≤ SAH+EPO ≤ SAH+EPO+LCV holds by construction in every scene, so the ordering of the columns is no evidence that EPO or LCV add predictive power. The test is out of sample: see *Out of sample* below, where each builder is predicted by a fit that did not see it and each scene by fixed weights fitted on the other scenes.\n");
    let _ = writeln!(out, "Paper (22 GPU scenes): scalar average 0.915 / 0.994 / 0.996, minimum 0.652 / 0.988 / 0.988; SIMD average 0.933 / 0.979 / 0.993, minimum 0.660 / 0.907 / 0.988.\n");
    if let Some(note) = gpu_note(rows) {
        let _ = writeln!(out, "{note}\n");
    }
    let _ = writeln!(out, "### Fixed weights shared by all scenes (§4.3)\n");
    let _ = writeln!(out, "| kernel | best fixed weights | mean correlation | with the paper's weights |");
    let _ = writeln!(out, "|---|---|---:|---:|");
    for a in &s.aggregates {
        let w = a
            .fixed
            .as_ref()
            .map(|b| {
                if b.weights.len() == 3 {
                    format!("α={:.2}, β={:.2}", b.weights[1], b.weights[2])
                } else {
                    format!("α={:.2}", b.weights[1])
                }
            })
            .unwrap_or("–".into());
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} |",
            a.kernel,
            w,
            f(a.fixed.as_ref().map(|b| b.correlation), 3),
            f(a.paper_fixed_mean, 3)
        );
    }
    let _ = writeln!(out, "\nPaper: scalar α = 0.71 (mean 0.980); SIMD α = 0.14, β = 0.76 (mean 0.981). These weights are fitted on the scenes they are scored on (in-sample); the left-out-scene column below scores each scene with weights fitted on the others.\n");
    out.push_str(&out_of_sample_markdown(s));
    out.push_str(&work_markdown(s));
    out.push_str(&ray_model_markdown(s));
    out.push_str(&wide_markdown(s));

    let _ = writeln!(out, "## Table 1: per scene\n");
    let _ = writeln!(
        out,
        "\"kept start tree: yes\" marks an optimiser whose own tree came out worse by SAH than its collapsed start tree, which it returned instead.\n"
    );
    for fit in s.fits.iter().filter(|f| f.rotation_deg == 0.0) {
        let (se, sel) = alpha_beta(fit);
        let spread = fit.rel_spread.iter().copied().fold(0.0f64, f64::max);
        let _ = writeln!(
            out,
            "### {} ({} triangles), {} kernel — n = {}, max spread {:.1}%\n",
            fit.scene,
            fit.triangles,
            fit.kernel,
            fit.samples(),
            100.0 * spread
        );
        let _ = writeln!(out, "| | {} |", fit.builders.join(" | "));
        let _ = writeln!(out, "|---|{}", "---:|".repeat(fit.builders.len()));
        let line = |name: &str, v: &[f64], d: usize| {
            format!("| {name} | {} |", v.iter().map(|x| format!("{x:.d$}")).collect::<Vec<_>>().join(" | "))
        };
        let _ = writeln!(out, "{}", line("ns/ray", &fit.ns_per_ray, 1));
        let _ = writeln!(out, "{}", line("SAH", &fit.sah, 2));
        let _ = writeln!(out, "{}", line("EPO", &fit.epo, 2));
        let _ = writeln!(out, "{}", line("LCV", &fit.lcv, 2));
        let kept: Vec<&str> = fit.kept_start_tree.iter().map(|&k| if k { "yes" } else { "no" }).collect();
        let _ = writeln!(out, "| kept start tree | {} |", kept.join(" | "));
        let _ = writeln!(out, "\ncorrelation: SAH {}, SAH+EPO {}, SAH+EPO+LCV {}\n", f(fit.corr_sah, 3), se, sel);
    }

    if !s.rotation.is_empty() {
        let _ = writeln!(out, "## Rotated scenes (§4.4): 45° about (1,1,1), SIMD kernel, rotated ÷ original\n");
        let _ = writeln!(out, "| builder | scenes | ns/ray | SAH | EPO | predicted (1−ᾱ)SAH+ᾱEPO |");
        let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|");
        for r in &s.rotation {
            let _ = writeln!(
                out,
                "| {} | {} | {:.2} | {:.2} | {:.2} | {:.2} |",
                r.builder, r.scenes, r.ns_ratio, r.sah_ratio, r.epo_ratio, r.predicted_ratio
            );
        }
        let _ =
            writeln!(out, "\nEPO ratios leave out scenes whose original EPO is below {} (a ratio to nearly zero says nothing). Paper: SIMD time +168% on average, SAH +10–50%, EPO +290%, composite prediction +165%.\n", crate::summary::MIN_EPO_FOR_RATIO);
    }
    let _ = writeln!(out, "## Top-down builders (§5), means over scenes\n");
    let _ = writeln!(
        out,
        "| builder | scenes | (ns/ray)/SAH vs sweep_sah | EPO vs lbvh | LCV vs lbvh | SAH vs best | scalar/SIMD |"
    );
    let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|---:|");
    for t in &s.top_down {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} |",
            t.builder,
            t.scenes,
            f(t.ns_per_sah_vs_sweep, 3),
            f(t.epo_vs_lbvh, 2),
            f(t.lcv_vs_lbvh, 2),
            f(t.sah_vs_best, 3),
            f(t.simd_speedup, 2)
        );
    }
    let _ = writeln!(out, "\nPaper: (ns/ray)/SAH 10% below BBVH for SBVH/STreelet, 5–10% above for non-top-down builders; EPO vs LBVH 0.45 Bittner, 0.46 BBVH, 0.81 annealing, 1.07 Agglo; BBVH SAH ≥16% above the best on average.\n");
    if !s.layout.is_empty() {
        let _ = writeln!(out, "## Node layout (§6): randomly permuted ÷ depth-first ns/ray\n");
        let _ = writeln!(out, "| builder | kernel | scenes | mean | min | max |");
        let _ = writeln!(out, "|---|---|---:|---:|---:|---:|");
        for l in &s.layout {
            let _ = writeln!(
                out,
                "| {} | {} | {} | {:.3} | {:.3} | {:.3} |",
                l.builder, l.kernel, l.scenes, l.ratio, l.min_ratio, l.max_ratio
            );
        }
        let _ = writeln!(
            out,
            "\nPaper (GPU): < 1% change. On a CPU the node layout is a cache question: see the ratio above.\n"
        );
    }
    let mut machines: Vec<&str> = rows.iter().map(|r| r.machine.as_str()).collect();
    machines.sort_unstable();
    machines.dedup();
    let _ = writeln!(out, "## Machine\n");
    if machines.is_empty() {
        let _ = writeln!(out, "–\n");
    }
    for m in machines {
        let _ = writeln!(out, "{m}\n");
    }
    let mut builds: Vec<&str> = rows.iter().map(|r| r.build_id.as_str()).collect();
    builds.sort_unstable();
    builds.dedup();
    let _ = writeln!(out, "## Build\n");
    for b in builds {
        let _ = writeln!(out, "{}\n", if b.is_empty() { "(none recorded)" } else { b });
    }
    out
}

fn pct(v: Option<f64>) -> String {
    match v {
        Some(x) if x.is_finite() => format!("{:.1}%", 100.0 * x),
        _ => "–".into(),
    }
}

/// The in-sample correlation with its bootstrap interval.
fn with_ci(r: Option<f64>, lo: Option<f64>, hi: Option<f64>) -> String {
    match (lo, hi) {
        (Some(_), Some(_)) => format!("{} [{}, {}]", f(r, 3), f(lo, 3), f(hi, 3)),
        _ => f(r, 3),
    }
}

const OOS_HEADER: &str = "in-sample r [bootstrap 95%] | out-of-sample r, centred | out-of-sample MAPE, centred | out-of-sample r, uncentred | out-of-sample MAPE, uncentred | fixed weights, in-sample r | fixed weights, left-out scene r |";

/// One Markdown table row of `cells`.
fn md_row(cells: impl IntoIterator<Item = String>) -> String {
    let mut row = String::from("|");
    for c in cells {
        let _ = write!(row, " {c} |");
    }
    row
}

/// The cells of [`OOS_HEADER`] from [`ValidationRow::statistics`] (or a mean's).
fn oos_cells(s: &[Option<f64>; STATISTICS]) -> [String; 7] {
    let [r, lo, hi, lc_r, lc_m, lu_r, lu_m, fixed_in, fixed_out] = *s;
    [with_ci(r, lo, hi), f(lc_r, 3), pct(lc_m), f(lu_r, 3), pct(lu_m), f(fixed_in, 3), f(fixed_out, 3)]
}

/// The cells of the per-scene work table from [`WorkFit::statistics`] (or a mean's): costs
/// per operation, fit scores, correlations.
fn work_cells(s: &[Option<f64>; WORK_STATISTICS]) -> Vec<String> {
    s.iter()
        .enumerate()
        .map(|(i, &v)| match i {
            0..=2 => f(v, 2),
            4 | 6 => pct(v),
            _ => f(v, 3),
        })
        .collect()
}

/// The out-of-sample section: means over scenes, then every scene.
pub fn out_of_sample_markdown(s: &Summary) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "## Out of sample: predicting builders and scenes left out of the fit\n");
    let _ = writeln!(
        out,
        "Out-of-sample columns predict each builder of a scene by a fit on the scene's other builders (leave one builder out), or each scene by fixed weights fitted on the other scenes (leave one scene out, the honest form of §4.3); in-sample columns repeat Table 1 and Table 2's fixed weights for comparison. Centred: ns/ray ≈ a·SAH + b·EPO + c·LCV + d with a, b, c ≥ 0 and a free d; uncentred: the same without d, which must predict the time itself. MAPE: mean |predicted − measured| ÷ measured. The bootstrap interval resamples builders ({} resamples, seed {}) and refits the blend on each; with so few builders it is wide.\n",
        crate::out_of_sample::BOOTSTRAP_RESAMPLES,
        crate::out_of_sample::BOOTSTRAP_SEED
    );
    let _ = writeln!(out, "### Means over scenes\n");
    let _ = writeln!(out, "| kernel | model | scenes | {OOS_HEADER}");
    let _ = writeln!(out, "|---|---|---:|{}", "---:|".repeat(7));
    for m in &s.validation_means {
        let head = [m.kernel.clone(), m.model.clone(), m.scenes.to_string()];
        let _ = writeln!(out, "{}", md_row(head.into_iter().chain(oos_cells(&m.statistics()))));
    }
    let _ = writeln!(out, "\nThe interval of a mean is the mean of the scenes' interval ends.\n");
    let _ = writeln!(out, "### Per scene\n");
    let _ = writeln!(out, "| scene | kernel | model | builders | {OOS_HEADER}");
    let _ = writeln!(out, "|---|---|---|---:|{}", "---:|".repeat(7));
    for v in s.validation.iter().filter(|v| v.rotation_deg == 0.0) {
        let head = [v.scene.clone(), v.kernel.clone(), v.model.clone(), v.builders.to_string()];
        let _ = writeln!(out, "{}", md_row(head.into_iter().chain(oos_cells(&v.statistics()))));
    }
    out.push('\n');
    out
}

/// Beyond the paper: the SAH's ray model measured on a separate ray sample, and how the
/// ray-distribution metrics (RSAH, REPO) follow the counted work. Empty when no row has them.
pub fn ray_model_markdown(s: &Summary) -> String {
    let mut out = String::new();
    let has_models = s.validation.iter().any(|v| crate::out_of_sample::is_beyond_paper(&v.model));
    if s.ray_model.is_empty() && !has_models {
        return out;
    }
    let _ = writeln!(
        out,
        "## Where the SAH's ray model fails (beyond the paper)
"
    );
    let _ = writeln!(
        out,
        "The SAH assumes uniformly distributed lines through the root box, so that P(hit child | hit parent) = SA(child)/SA(parent). These numbers measure that assumption with a ray sample *separate from the timed rays* (the same generator and kind, another seed, a quarter of the rays: `metric_ray_params` in results.csv), on one tree per scene (binned_sah when present): the correlation over the children of inner nodes of SA(child)/SA(parent) with the measured fraction of the parent's rays that meet the child (unclipped segments), the fraction of rays that miss the root box, and the fraction whose segment up to its closest hit meets no leaf box. The ray model departs strongly when either fraction is above {:.0}%; a correlation below {} alone only makes it depart, since rays starting on surfaces meet every box around their origin whatever its area.\n",
        100.0 * crate::ray_distribution::MISS_FRACTION_STRONG,
        crate::ray_distribution::RATIO_R_WEAK
    );
    let _ = writeln!(
        out,
        "| scene | tree | sample rays | r(SA ratio, measured ratio) | miss the root | meet no leaf | verdict |"
    );
    let _ = writeln!(out, "|---|---|---:|---:|---:|---:|---|");
    for r in &s.ray_model {
        let _ = writeln!(
            out,
            "{}",
            md_row([
                r.scene.clone(),
                r.builder.clone(),
                r.rays.map(|n| n.to_string()).unwrap_or("–".into()),
                f(r.sah_ratio_r, 3),
                pct(r.root_miss),
                pct(r.no_leaf),
                r.verdict.clone(),
            ])
        );
    }
    let strong: Vec<String> = s
        .ray_model
        .iter()
        .filter(|r| r.strong)
        .map(|r| {
            format!(
                "{} (r {}, {} miss the root, {} meet no leaf)",
                r.scene,
                f(r.sah_ratio_r, 2),
                pct(r.root_miss),
                pct(r.no_leaf)
            )
        })
        .collect();
    let _ = writeln!(
        out,
        "\nScenes where the ray model departs strongly: {}.\n",
        if strong.is_empty() { "none".to_string() } else { strong.join("; ") }
    );
    let _ = writeln!(
        out,
        "### Ray-distribution metrics and counted work\n\nRSAH = Σ_inner C_inn·p(n) + Σ_leaf C_tri·T(n)·p(n) with p(n) the fraction of the sample's segments that meet box(n): clipped at the closest hit (RSAH, the work of an ideal ordered traversal) or running to t_max (RSAH_open, the SAH's assumption with the sample's rays); REPO weighs each node by the sample's hit points inside its box on geometry outside its subtree instead of uniform surface area. The models `RSAH`, `RSAH+REPO` and `RSAH+REPO+LCV` of *Out of sample* are beyond the paper; like the paper's, their in-sample fits are nested, so a larger in-sample r for a larger model is no evidence — compare the out-of-sample columns.\n"
    );
    let _ = writeln!(out, "| scene | kernel | r(SAH, work) | r(RSAH, work) | r(RSAH_open, work) | r(EPO, work) | r(REPO, work) | r(SAH, time) | r(RSAH, time) |");
    let _ = writeln!(out, "|---|---|{}", "---:|".repeat(7));
    for w in s.work.iter().filter(|w| w.rotation_deg == 0.0 && w.rsah_work_r.is_some()) {
        let _ = writeln!(
            out,
            "{}",
            md_row(
                [w.scene.clone(), w.kernel.clone()].into_iter().chain(
                    [
                        w.sah_work_r,
                        w.rsah_work_r,
                        w.rsah_open_work_r,
                        w.epo_work_r,
                        w.repo_work_r,
                        w.sah_time_r,
                        w.rsah_time_r
                    ]
                    .into_iter()
                    .map(|v| f(v, 3))
                )
            )
        );
    }
    out.push('\n');
    out
}

/// The "Wide trees" section (empty without wide rows).
pub fn wide_markdown(s: &Summary) -> String {
    let mut out = String::new();
    if s.wide.is_empty() {
        return out;
    }
    let _ = writeln!(
        out,
        "## Wide trees (beyond the paper)\n\nEach builder's binary tree collapsed to W children per node and traced by the wide kernel \
         (one ray at a time, all W child boxes tested at once). SAH+EPO is fitted (centred, non-negative) to the wide kernel's \
         ns/ray with the metrics of the binary tree and with SAH_W / EPO_W of the wide tree (one C_inn per wide-node visit): \
         in sample and leave one builder out (LOBO). *Fastest* names the builder whose tree traces fastest at W and, for \
         comparison, with the binary scalar kernel; ρ is Spearman's rank correlation over builders of the two kernels' ns/ray \
         (1: the same order); speed-up is the median over builders of scalar ÷ wide ns/ray; collapse is the median collapse \
         time ÷ build time.\n"
    );
    let _ = writeln!(
        out,
        "| scene | W | n | binary r | binary LOBO r | binary LOBO MAPE | wide r | wide LOBO r | wide LOBO MAPE | fastest (W) | fastest (binary) | ρ | speed-up | collapse |"
    );
    let _ = writeln!(out, "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---|---:|---:|---:|");
    for w in &s.wide {
        let cells = md_row([
            w.scene.clone(),
            w.width.to_string(),
            w.builders.to_string(),
            f(w.binary_r, 3),
            f(w.binary_loo_r, 3),
            pct(w.binary_loo_mape),
            f(w.wide_r, 3),
            f(w.wide_loo_r, 3),
            pct(w.wide_loo_mape),
            w.fastest.clone(),
            w.fastest_binary.clone(),
            f(w.rank_r, 2),
            w.median_speedup.map(|x| format!("{x:.2}×")).unwrap_or_else(|| "–".into()),
            pct(w.collapse_share),
        ]);
        let _ = writeln!(out, "{cells}");
    }
    let mean = |v: Vec<Option<f64>>| crate::analysis::mean_of_present(v);
    let mut widths: Vec<u32> = s.wide.iter().map(|w| w.width).collect();
    widths.sort_unstable();
    widths.dedup();
    let _ = writeln!(out);
    for width in widths {
        let ws: Vec<&crate::wide_trees::WideRow> = s.wide.iter().filter(|w| w.width == width).collect();
        let _ = writeln!(
            out,
            "Means at W = {width} over {} scenes: LOBO r {} with the binary metrics, {} with the wide metrics; MAPE {} and {}; ρ {}.\n",
            ws.len(),
            f(mean(ws.iter().map(|w| w.binary_loo_r).collect()), 3),
            f(mean(ws.iter().map(|w| w.wide_loo_r).collect()), 3),
            pct(mean(ws.iter().map(|w| w.binary_loo_mape).collect())),
            pct(mean(ws.iter().map(|w| w.wide_loo_mape).collect())),
            f(mean(ws.iter().map(|w| w.rank_r).collect()), 2),
        );
    }
    out
}

fn verdict(d: &str) -> &'static str {
    match d {
        "sah_wrong_about_work" => "SAH wrong about the work",
        "time_departs_from_work" => "time departs from the work",
        "work_explains_time" => "SAH follows the work, the work the time",
        _ => "–",
    }
}

/// The time-explained-by-work section: global and per-scene fits of ns/ray on counted work.
pub fn work_markdown(s: &Summary) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "## Time explained by work\n");
    let _ = writeln!(
        out,
        "ns/ray ≈ a·(inner nodes visited) + b·(leaves visited) + c·(triangles tested) + d per ray, by least squares (counters of the scalar kernel, the same rays). In-sample: the fit scored on the builders it was fitted on; out-of-sample: each builder predicted by the fit on the others (globally: the builder's rows of every scene left out together). Counted work = C_inn·inner + C_tri·triangles with the SAH's C_inn = {}, C_tri = {}; the calibrated SAH takes C_inn / C_tri from the kernel's global fit (a ÷ c).\n",
        bvhq_core::C_INN,
        bvhq_core::C_TRI
    );
    let _ = writeln!(out, "### One fit per kernel over all scenes\n");
    let _ = writeln!(out, "| kernel | scenes | samples | ns per inner visit | ns per leaf visit | ns per triangle test | fixed ns | in-sample r | in-sample MAPE | out-of-sample r | out-of-sample MAPE | calibrated C_inn/C_tri |");
    let _ = writeln!(out, "|---|---:|---:|{}", "---:|".repeat(9));
    let c = |l: &Option<crate::validation::LinearFit>, i: usize| {
        f(l.as_ref().map(|l| if i < 3 { l.coef[i] } else { l.intercept }), 2)
    };
    for g in &s.work_global {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            g.kernel,
            g.scenes,
            g.samples,
            c(&g.costs, 0),
            c(&g.costs, 1),
            c(&g.costs, 2),
            c(&g.costs, 3),
            f(g.fit_r, 3),
            pct(g.fit_mape),
            f(g.loo_r, 3),
            pct(g.loo_mape),
            f(g.calibrated_ratio, 2)
        );
    }
    let _ = writeln!(out, "\n### Per scene\n");
    let _ = writeln!(
        out,
        "A metric is wrong about the work when it correlates with the counted work below {t}; time departs from the work when the metric follows the work (≥ {t}) but the work correlates with time below {t}.\n",
        t = crate::work::WORK_THRESHOLD
    );
    let _ = writeln!(out, "| scene | kernel | ns per inner | ns per leaf | ns per triangle | in-sample r | in-sample MAPE | out-of-sample r | out-of-sample MAPE | r(work, time) | r(SAH, work) | r(EPO, work) | r(SAH+EPO, work) | r(LCV, work) | r(SAH, time) | r(EPO, time) | r(LCV, time) | r(calibrated SAH, time) | verdict |");
    let _ = writeln!(out, "|---|---|{}---|", "---:|".repeat(WORK_STATISTICS));
    for w in s.work.iter().filter(|w| w.rotation_deg == 0.0) {
        let head = [w.scene.clone(), w.kernel.clone()];
        let cells = head.into_iter().chain(work_cells(&w.statistics())).chain([verdict(&w.diagnosis).to_string()]);
        let _ = writeln!(out, "{}", md_row(cells));
    }
    // Means over the scenes of each kernel (each column over the scenes where it exists).
    let mut kernels: Vec<&str> = s.work.iter().map(|w| w.kernel.as_str()).collect();
    kernels.sort_unstable();
    kernels.dedup();
    for k in kernels {
        let ws: Vec<&crate::work::WorkFit> = s.work.iter().filter(|w| w.kernel == k && w.rotation_deg == 0.0).collect();
        let stats: Vec<[Option<f64>; WORK_STATISTICS]> = ws.iter().map(|w| w.statistics()).collect();
        let means = std::array::from_fn(|i| mean_of_present(stats.iter().map(|s| s[i].filter(|x| x.is_finite()))));
        let head = [format!("mean of {} scenes", ws.len()), k.to_string()];
        // the verdict cell stays blank
        let _ = writeln!(out, "{} |", md_row(head.into_iter().chain(work_cells(&means))));
    }
    out.push('\n');
    out
}

/// `validation.csv`: one row per scene × rotation × kernel × model ([`ValidationRow`]).
pub fn validation_csv(s: &Summary) -> String {
    let mut csv = String::from(ValidationRow::CSV_HEADER);
    csv.push('\n');
    for v in &s.validation {
        csv.push_str(&v.csv_line());
        csv.push('\n');
    }
    csv
}

/// The text `bvhq report --compare A B` prints: |Δr| per scene × kernel × model between two
/// runs, in-sample and out-of-sample (leave one builder out, centred), then the largest of each.
pub fn compare_text(rows: &[CompareRow], a: &str, b: &str) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "|Δr| between {a} (A) and {b} (B), unrotated scenes");
    let _ = writeln!(
        out,
        "{:<24} {:<10} {:<12} {:>8} {:>8} {:>8}   {:>8} {:>8} {:>8}",
        "scene", "kernel", "model", "in A", "in B", "|Δ| in", "out A", "out B", "|Δ| out"
    );
    let g = |v: Option<f64>| f(v, 3);
    for r in rows {
        let _ = writeln!(
            out,
            "{:<24} {:<10} {:<12} {:>8} {:>8} {:>8}   {:>8} {:>8} {:>8}",
            r.scene,
            r.kernel,
            r.model,
            g(r.in_sample_a),
            g(r.in_sample_b),
            g(r.in_sample_delta),
            g(r.loo_a),
            g(r.loo_b),
            g(r.loo_delta)
        );
    }
    let largest = |get: &dyn Fn(&CompareRow) -> Option<f64>, what: &str| match rows
        .iter()
        .filter_map(|r| get(r).map(|d| (d, r)))
        .max_by(|x, y| x.0.total_cmp(&y.0))
    {
        Some((d, r)) => format!("largest |Δr| {what}: {d:.3} ({} {} {})\n", r.scene, r.kernel, r.model),
        None => format!("largest |Δr| {what}: – (no scene, kernel and model in both runs)\n"),
    };
    out.push_str(&largest(&|r| r.in_sample_delta, "in-sample"));
    out.push_str(&largest(&|r| r.loo_delta, "out-of-sample"));
    out
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// Maps a predictor onto the scale of the measurements by least squares (a·p + b), which
/// keeps its correlation: the paper's "normalised to ns/ray".
pub fn to_ns_scale(pred: &[f64], ns: &[f64]) -> Vec<f64> {
    let n = pred.len() as f64;
    let mp = pred.iter().sum::<f64>() / n;
    let mn = ns.iter().sum::<f64>() / n;
    let spp: f64 = pred.iter().map(|p| (p - mp).powi(2)).sum();
    let spn: f64 = pred.iter().zip(ns).map(|(p, x)| (p - mp) * (x - mn)).sum();
    let a = if spp > 0.0 { spn / spp } else { 0.0 };
    pred.iter().map(|p| mn + a * (p - mp)).collect()
}

/// Figure 1: measured ns/ray beside the SAH-only and SAH+EPO predictions, as grouped bars.
fn figure_bars(fit: &SceneFit) -> String {
    let sah_pred = to_ns_scale(&fit.sah, &fit.ns_per_ray);
    let se_pred = match &fit.sah_epo {
        Some(b) => to_ns_scale(&crate::analysis::combine(&[&fit.sah, &fit.epo], &b.weights), &fit.ns_per_ray),
        None => sah_pred.clone(),
    };
    let n = fit.builders.len();
    let (w, h, left, bottom) = (60.0 * n as f64 + 60.0, 220.0, 50.0, 40.0);
    let max = fit.ns_per_ray.iter().chain(&sah_pred).chain(&se_pred).copied().fold(0.0f64, f64::max).max(1e-9);
    let mut s = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" role="img" aria-label="Figure 1 bars">"#
    );
    let plot_h = h - bottom - 10.0;
    let _ = write!(s, r##"<line x1="{left}" y1="10" x2="{left}" y2="{}" stroke="#444"/>"##, h - bottom);
    for k in 0..=4 {
        let v = max * k as f64 / 4.0;
        let y = h - bottom - plot_h * k as f64 / 4.0;
        let _ =
            write!(s, r##"<text x="{}" y="{}" font-size="9" text-anchor="end">{:.0}</text>"##, left - 3.0, y + 3.0, v);
    }
    let colors = ["#333", "#e08030", "#3070c0"];
    for (i, b) in fit.builders.iter().enumerate() {
        let x0 = left + 10.0 + 60.0 * i as f64;
        for (j, v) in [fit.ns_per_ray[i], sah_pred[i], se_pred[i]].iter().enumerate() {
            let bh = plot_h * (v / max).max(0.0);
            let _ = write!(
                s,
                r#"<rect x="{:.1}" y="{:.1}" width="14" height="{:.1}" fill="{}"><title>{}: {:.1}</title></rect>"#,
                x0 + 15.0 * j as f64,
                h - bottom - bh,
                bh,
                colors[j],
                esc(b),
                v
            );
        }
        let _ = write!(
            s,
            r#"<text x="{:.1}" y="{}" font-size="9" text-anchor="middle">{}</text>"#,
            x0 + 22.0,
            h - bottom + 12.0,
            esc(b)
        );
    }
    let _ = write!(
        s,
        r##"<text x="{left}" y="{}" font-size="10"><tspan fill="#333">■ measured</tspan> <tspan fill="#e08030">■ SAH</tspan> <tspan fill="#3070c0">■ SAH+EPO</tspan> (ns/ray)</text></svg>"##,
        h - 8.0
    );
    s
}

/// Figure 1 (bottom): predicted vs measured scatter for SAH and SAH+EPO.
fn figure_scatter(fit: &SceneFit) -> String {
    let sah_pred = to_ns_scale(&fit.sah, &fit.ns_per_ray);
    let se_pred = match &fit.sah_epo {
        Some(b) => to_ns_scale(&crate::analysis::combine(&[&fit.sah, &fit.epo], &b.weights), &fit.ns_per_ray),
        None => sah_pred.clone(),
    };
    let all: Vec<f64> = fit.ns_per_ray.iter().chain(&sah_pred).chain(&se_pred).copied().collect();
    let lo = all.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = all.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let span = (hi - lo).max(1e-9);
    let (sz, m) = (220.0, 30.0);
    let map = |v: f64| m + (sz - 2.0 * m) * (v - lo) / span;
    let mut s = format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{sz}" height="{sz}" role="img" aria-label="Figure 1 scatter">"#
    );
    let _ = write!(s, r##"<line x1="{m}" y1="{}" x2="{}" y2="{m}" stroke="#000"/>"##, sz - m, sz - m);
    for (pred, color) in [(&sah_pred, "#e08030"), (&se_pred, "#3070c0")] {
        for (i, (&x, &y)) in fit.ns_per_ray.iter().zip(pred.iter()).enumerate() {
            let _ = write!(
                s,
                r#"<circle cx="{:.1}" cy="{:.1}" r="3.5" fill="{color}"><title>{}: measured {:.1}, predicted {:.1}</title></circle>"#,
                map(x),
                sz - map(y),
                esc(&fit.builders[i]),
                x,
                y
            );
        }
    }
    let _ = write!(
        s,
        r#"<text x="{}" y="{}" font-size="10" text-anchor="middle">measured ns/ray →</text><text x="10" y="{}" font-size="10" transform="rotate(-90 10 {})" text-anchor="middle">predicted</text></svg>"#,
        sz / 2.0,
        sz - 6.0,
        sz / 2.0,
        sz / 2.0
    );
    s
}

const CSS: &str = "body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222}\
table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #ccc;padding:3px 7px;text-align:right}\
th:first-child,td:first-child{text-align:left}h2{border-bottom:1px solid #ddd;margin-top:2em}\
.fig{display:flex;gap:1em;flex-wrap:wrap;align-items:flex-end}.img{display:inline-block;margin:3px;text-align:center;font-size:11px}\
.img img{image-rendering:pixelated;border:1px solid #ccc}\
.warning{background:#fde8e8;border-left:5px solid #c02020;padding:0.5em 0.8em}";

/// A minimal Markdown-table-to-HTML conversion for the report's own Markdown (headings,
/// paragraphs and pipe tables only).
fn md_to_html(md: &str) -> String {
    let mut out = String::new();
    let mut in_table = false;
    for line in md.lines() {
        let t = line.trim();
        if t.starts_with('|') {
            let cells: Vec<&str> = t.trim_matches('|').split('|').map(|c| c.trim()).collect();
            if cells.iter().all(|c| c.chars().all(|ch| ch == '-' || ch == ':') && !c.is_empty()) {
                continue;
            }
            if !in_table {
                out.push_str("<table>");
                in_table = true;
                let _ = write!(
                    out,
                    "<tr>{}</tr>",
                    cells.iter().map(|c| format!("<th>{}</th>", esc(c))).collect::<String>()
                );
                continue;
            }
            let _ =
                write!(out, "<tr>{}</tr>", cells.iter().map(|c| format!("<td>{}</td>", esc(c))).collect::<String>());
            continue;
        }
        if in_table {
            out.push_str("</table>\n");
            in_table = false;
        }
        if let Some(h) = t.strip_prefix("### ") {
            let _ = writeln!(out, "<h3>{}</h3>", esc(h));
        } else if let Some(h) = t.strip_prefix("## ") {
            let _ = writeln!(out, "<h2>{}</h2>", esc(h));
        } else if let Some(h) = t.strip_prefix("# ") {
            let _ = writeln!(out, "<h1>{}</h1>", esc(h));
        } else if let Some(w) = t.strip_prefix("**Warning:** ") {
            let _ = writeln!(out, "<p class=\"warning\"><strong>Warning:</strong> {}</p>", esc(w));
        } else if !t.is_empty() {
            let _ = writeln!(out, "<p>{}</p>", esc(t));
        }
    }
    if in_table {
        out.push_str("</table>\n");
    }
    out
}

/// The self-contained HTML report: the Markdown tables, then Figure 1 per scene and kernel,
/// then the Figure 2 leaf-count images (`images`: (scene, builder, data-URI PNG)).
pub fn html(
    rows: &[ResultRow],
    s: &Summary,
    notes: &str,
    notices: &[String],
    images: &[(String, String, String)],
) -> String {
    let mut out = String::new();
    let _ = write!(
        out,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\"><title>bvhq study report</title><style>{CSS}</style></head><body>"
    );
    out.push_str(&md_to_html(&markdown(rows, s, notes, notices)));
    let _ = write!(out, "<h2>Figure 1: measured vs predicted ns/ray</h2>");
    for fit in s.fits.iter().filter(|f| f.rotation_deg == 0.0) {
        let _ = write!(
            out,
            "<h3>{} — {}</h3><div class=\"fig\" data-figure=\"1\">{}{}</div>",
            esc(&fit.scene),
            esc(&fit.kernel),
            figure_bars(fit),
            figure_scatter(fit)
        );
    }
    if !images.is_empty() {
        let _ = write!(out, "<h2>Figure 2: leaves visited per pixel, primary rays</h2><p>Brighter = more leaves; one scale per scene.</p>");
        let mut scene = "";
        for (sc, b, uri) in images {
            if sc != scene {
                let _ = write!(out, "<h3>{}</h3>", esc(sc));
                scene = sc;
            }
            let _ = write!(
                out,
                "<div class=\"img\" data-figure=\"2\"><img src=\"{uri}\" alt=\"leaves per pixel, {} on {}\"><br>{}</div>",
                esc(b),
                esc(sc),
                esc(b)
            );
        }
    }
    out.push_str(SELF_CHECK);
    out.push_str("</body></html>\n");
    out
}

/// A self-check run by the browser: every section has its table and every figure its SVG or
/// image; the result lands in `body[data-selfcheck]` ("ok" or the first problem), so a headless
/// browser test can read it from the DOM.
const SELF_CHECK: &str = r#"<script>
(function () {
  var problems = [];
  var tables = document.querySelectorAll("table");
  if (tables.length < 4) problems.push("only " + tables.length + " tables");
  document.querySelectorAll("table").forEach(function (t, i) {
    if (t.rows.length < 2) problems.push("table " + i + " is empty");
  });
  var figs = document.querySelectorAll("[data-figure='1']");
  if (figs.length < 1) problems.push("no Figure 1");
  figs.forEach(function (f, i) {
    if (f.querySelectorAll("svg").length !== 2) problems.push("Figure 1 #" + i + " lacks its plots");
  });
  document.querySelectorAll("[data-figure='2'] img").forEach(function (img, i) {
    if (!img.complete || img.naturalWidth === 0) problems.push("Figure 2 image " + i + " did not load");
  });
  document.body.setAttribute("data-selfcheck", problems.length ? "fail: " + problems.join("; ") : "ok");
})();
</script>"#;

/// Rows in an existing `results.csv` (lines after the header); `None` when there is none.
pub fn existing_csv_rows(dir: &Path) -> Option<usize> {
    let text = std::fs::read_to_string(dir.join("results.csv")).ok()?;
    Some(text.lines().filter(|l| !l.trim().is_empty()).count().saturating_sub(1))
}

/// Writes report.md, report.html, results.csv, validation.csv and results.json into `dir`,
/// each atomically (all five are made in memory first). `notices` are shown first in both reports.
pub fn write_report(
    dir: &Path,
    rows: &[ResultRow],
    notes: &str,
    notices: &[String],
    images: &[(String, String, String)],
) -> std::io::Result<Summary> {
    let s = summarise(rows);
    let md = markdown(rows, &s, notes, notices);
    let page = html(rows, &s, notes, notices, images);
    let mut csv = ResultRow::csv_header();
    csv.push('\n');
    for r in rows {
        csv.push_str(&r.csv_line());
        csv.push('\n');
    }
    let validation = validation_csv(&s);
    let json = serde_json::json!({"rows": rows, "summary": s, "warnings": notices.iter().cloned().chain(mixture_warnings(rows)).collect::<Vec<_>>()});
    let json = serde_json::to_vec_pretty(&json).map_err(std::io::Error::other)?;
    let w = |name: &str, bytes: &[u8]| bvhq_core::output::write_file(&dir.join(name), bytes);
    w("report.md", md.as_bytes())?;
    w("report.html", page.as_bytes())?;
    w("results.csv", csv.as_bytes())?;
    w("validation.csv", validation.as_bytes())?;
    w("results.json", &json)?;
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normalisation_keeps_correlation_and_mean() {
        let p = [1.0, 2.0, 4.0];
        let x = [10.0, 19.0, 41.0];
        let q = to_ns_scale(&p, &x);
        assert!((q.iter().sum::<f64>() - x.iter().sum::<f64>()).abs() < 1e-9);
        let r1 = crate::analysis::pearson(&p, &x).unwrap();
        let r2 = crate::analysis::pearson(&q, &x).unwrap();
        assert!((r1 - r2).abs() < 1e-12);
    }

    fn row(builder: &str, sah: f64, ns: f64, build: &str) -> ResultRow {
        let mut r = ResultRow::example();
        r.builder = builder.into();
        r.sah = sah;
        r.ns_per_ray = ns;
        r.build_id = build.into();
        r
    }

    #[test]
    fn report_lists_kept_start_trees_and_warns_about_mixtures() {
        let mut rows =
            vec![row("lbvh", 10.0, 100.0, "b1"), row("bittner", 8.0, 90.0, "b1"), row("agglo", 9.0, 95.0, "b1")];
        rows[1].kept_start_tree = true;
        let md = markdown(&rows, &summarise(&rows), "", &[]);
        assert!(md.contains("| | lbvh | bittner | agglo |"), "{md}");
        assert!(md.contains("| kept start tree | no | yes | no |"), "{md}");
        assert!(!md.contains("Warning"), "{md}");
        assert!(md.contains("nested least-squares fits on the same samples (in-sample)"));
        // another build, another CPU, and a cell twice
        rows.push(row("lbvh", 10.0, 101.0, "b2"));
        rows[0].machine = r#"{"cpu":"CPU A"}"#.into();
        let w = mixture_warnings(&rows);
        assert_eq!(w.len(), 3, "{w:?}");
        assert!(w[0].starts_with("The rows come from 2 different builds: b1 (3 rows); b2 (1 rows)"), "{}", w[0]);
        assert!(w[1].contains("2 different CPUs") && w[1].contains("CPU A (1 rows)"), "{}", w[1]);
        assert!(
            w[2].starts_with("1 cells appear more than once") && w[2].contains("s rot 0 lbvh depth_first scalar ×2"),
            "{}",
            w[2]
        );
        let md = markdown(
            &rows,
            &summarise(&rows),
            "",
            &["unreadable result cell left out: cells/row-x.json: empty file".into()],
        );
        let first = md.find("**Warning:** unreadable result cell left out: cells/row-x.json").unwrap();
        assert!(first < md.find("**Warning:** The rows come from 2 different builds").unwrap());
        assert!(md.find("## Warnings").unwrap() < md.find("## Table 2").unwrap());
    }

    #[test]
    fn md_tables_become_html_tables() {
        let h = md_to_html("# T\n\n| a | b |\n|---|---:|\n| 1 | 2 |\n\ntext");
        assert!(h.contains("<h1>T</h1>"));
        assert!(h.contains("<th>a</th>") && h.contains("<td>2</td>"));
        assert!(h.contains("<p>text</p>"));
        let w = md_to_html("**Warning:** rows <mixed>");
        assert_eq!(w.trim(), "<p class=\"warning\"><strong>Warning:</strong> rows &lt;mixed&gt;</p>");
    }

    /// Eight builders of two scenes, scalar and throughput kernels, ns = 2·SAH + 3·EPO + 10 +
    /// a wobble.
    fn validation_rows() -> Vec<ResultRow> {
        let mut rows = Vec::new();
        for scene in ["a", "bb"] {
            for kernel in ["scalar", "throughput"] {
                for i in 0..8 {
                    let mut r = ResultRow::example();
                    r.scene = scene.into();
                    r.kernel = kernel.into();
                    r.builder = format!("b{i}");
                    r.sah = 50.0 + 10.0 * ((i * 7 + scene.len() * 3) % 5) as f64 + i as f64;
                    r.epo = 5.0 + 4.0 * ((i * 3 + scene.len()) % 4) as f64;
                    r.lcv = 1.0 + ((i * 5 + 2) % 3) as f64;
                    r.mean_inner_visited = 20.0 + ((i * 5) % 7) as f64;
                    r.mean_leaves_visited = 3.0 + ((i * 3) % 5) as f64;
                    r.mean_triangles_tested = 8.0 + ((i * 11) % 9) as f64;
                    r.ns_per_ray = 2.0 * r.sah + 3.0 * r.epo + 10.0 + 4.0 * ((i * 13) as f64).sin();
                    r.ns_per_ray_q1 = r.ns_per_ray;
                    r.ns_per_ray_q3 = r.ns_per_ray;
                    rows.push(r);
                }
            }
        }
        rows
    }

    #[test]
    fn report_labels_in_sample_and_out_of_sample_and_writes_validation_csv() {
        let rows = validation_rows();
        let s = summarise(&rows);
        let md = markdown(&rows, &s, "", &[]);
        assert!(md.contains("## Table 2 (in-sample): correlation with ns/ray across scenes"), "{md}");
        assert!(md.contains("nested") && md.contains("The test is out of sample"));
        let oos = md.find("## Out of sample: predicting builders and scenes left out of the fit").unwrap();
        assert!(md.find("## Table 2").unwrap() < oos && oos < md.find("## Table 1").unwrap());
        assert!(md.contains("## Time explained by work"));
        // every scene × kernel × model of the summary is a line of the per-scene table, with its
        // numbers as printed
        for v in &s.validation {
            let head = [v.scene.clone(), v.kernel.clone(), v.model.clone(), v.builders.to_string()];
            let line = md_row(head.into_iter().chain(oos_cells(&v.statistics())));
            assert!(md.contains(&line), "missing: {line}");
        }
        for m in &s.validation_means {
            let cell = format!(
                "| {} | {} | {} | {} | {} |",
                m.kernel,
                m.model,
                m.scenes,
                with_ci(m.in_sample_r, m.in_sample_r_ci_low, m.in_sample_r_ci_high),
                f(m.loo_centred_r, 3)
            );
            assert!(md.contains(&cell), "missing: {cell}");
        }
        assert_eq!(s.work_global.len(), 2);
        let sah_work: Vec<f64> =
            s.work.iter().filter(|w| w.kernel == "scalar").map(|w| w.sah_work_r.unwrap()).collect();
        let mean_row = "| mean of 2 scenes | scalar | ";
        let line = md.lines().find(|l| l.starts_with(mean_row)).unwrap_or_else(|| panic!("no work mean row: {md}"));
        let cells: Vec<&str> = line.split(" | ").collect();
        assert_eq!(cells[10], f(Some((sah_work[0] + sah_work[1]) / 2.0), 3), "{line}");
        for w in &s.work {
            assert!(md.contains(&format!(
                "| {} | {} | {} |",
                w.scene,
                w.kernel,
                f(w.costs.as_ref().map(|c| c.coef[0]), 2)
            )));
        }
        let dir = tempfile::tempdir().unwrap();
        write_report(dir.path(), &rows, "", &[], &[]).unwrap();
        let csv = std::fs::read_to_string(dir.path().join("validation.csv")).unwrap();
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(lines[0], ValidationRow::CSV_HEADER);
        assert_eq!(lines.len(), 1 + 2 * 2 * 3);
        let cols = lines[0].split(',').count();
        let first = &s.validation[0];
        assert_eq!(lines[1], first.csv_line());
        assert!(lines[1].starts_with("\"a\",0,\"scalar\",\"SAH\",8,"), "{}", lines[1]);
        for l in &lines[1..] {
            // the weights are `;`-joined, so every line has the header's column count
            assert_eq!(l.split(',').count(), cols, "{l}");
        }
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.path().join("results.json")).unwrap()).unwrap();
        assert_eq!(json["summary"]["validation"].as_array().unwrap().len(), 12);
        assert!(json["summary"]["work_global"][0]["costs"]["coef"].is_array());
        let html = std::fs::read_to_string(dir.path().join("report.html")).unwrap();
        assert!(html.contains("<h2>Out of sample: predicting builders and scenes left out of the fit</h2>"));
        assert!(html.contains("<th>out-of-sample r, centred</th>"));
    }

    #[test]
    fn compare_text_lists_every_cell_and_the_largest_difference() {
        let rows = validation_rows();
        let mut other = rows.clone();
        for r in other.iter_mut().filter(|r| r.scene == "bb" && r.kernel == "throughput") {
            r.ns_per_ray += 30.0 * (r.sah * 0.7).cos();
        }
        let c = crate::out_of_sample::compare(&summarise(&rows), &summarise(&other));
        let t = compare_text(&c, "A", "B");
        assert_eq!(t.lines().count(), 2 + 12 + 2, "{t}");
        let big = c
            .iter()
            .filter(|r| r.loo_delta.is_some())
            .max_by(|x, y| x.loo_delta.unwrap().total_cmp(&y.loo_delta.unwrap()))
            .unwrap();
        assert_eq!((big.scene.as_str(), big.kernel.as_str()), ("bb", "throughput"));
        assert!(
            t.contains(&format!(
                "largest |Δr| out-of-sample: {:.3} (bb throughput {})",
                big.loo_delta.unwrap(),
                big.model
            )),
            "{t}"
        );
        assert!(compare_text(&[], "A", "B").contains("largest |Δr| in-sample: – (no scene"));
    }

    #[test]
    fn validation_csv_header_is_the_documented_column_order() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../docs/formats.md");
        let doc = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
        let section = doc.split("### Out-of-sample statistics (`validation.csv`)").nth(1).expect("documented");
        let section = section.split("\n#").next().unwrap();
        let documented: Vec<&str> =
            section.lines().filter_map(|l| l.strip_prefix("| `")).map(|l| l.split('`').next().unwrap()).collect();
        assert_eq!(ValidationRow::CSV_HEADER.split(',').collect::<Vec<_>>(), documented);
    }

    /// The wide-trees section: one row per scene and width, one line of means per width.
    #[test]
    fn wide_section_has_one_mean_line_per_width() {
        let mut rows = crate::wide_trees::tests::planted();
        let mut other = rows.clone();
        for r in &mut other {
            r.scene = "t".into();
        }
        rows.extend(other.iter().cloned());
        for r in &mut other {
            r.scene = "u".into();
            r.kernel = r.kernel.replace("wide4", "wide8");
            r.wide.tree_width = if r.wide.tree_width == 4 { 8 } else { 2 };
        }
        rows.extend(other);
        let md = wide_markdown(&summarise(&rows));
        assert_eq!(md.matches("| s | 4 | 6 |").count() + md.matches("| t | 4 | 6 |").count(), 2, "{md}");
        assert_eq!(md.matches("| u | 8 | 6 |").count(), 1, "{md}");
        assert_eq!(md.matches("Means at W = 4 over 2 scenes").count(), 1, "{md}");
        assert_eq!(md.matches("Means at W = 8 over 1 scenes").count(), 1, "{md}");
        assert!(md.find("Means at W = 4").unwrap() < md.find("Means at W = 8").unwrap());
        assert!(wide_markdown(&summarise(&rows[..0])).is_empty());
    }
}
