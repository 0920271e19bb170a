//! The `bvhq` command line. Each group of subcommands lives in its own `cmd_*.rs`; this file
//! only parses and dispatches, and turns errors into messages and exit codes
//! (2 for bad input, bad parameters or an output that cannot be written, each message naming
//! the file; 1 for anything else).

#![forbid(unsafe_code)]

mod cmd_build;
mod cmd_gpu;
mod cmd_import;
mod cmd_scenes;
mod cmd_study;
mod cmd_trace;
mod error;

use clap::{Parser, Subcommand};
use error::CliError;

#[derive(Parser)]
#[command(name = "bvhq", version, about = "Which BVH is really fastest to ray trace, and why", long_about = None)]
struct Cli {
    /// Worker threads for parallel steps (default: all cores).
    #[arg(long, global = true)]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// List, generate and describe scenes (the built-in zoo and files).
    #[command(subcommand)]
    Scenes(cmd_scenes::ScenesCommand),
    /// List the registered builders with their default parameters.
    Builders(cmd_build::BuildersArgs),
    /// Build a tree with one builder and write a .bvhq file.
    Build(cmd_build::BuildArgs),
    /// Print the quality metrics of a tree file.
    Metrics(cmd_build::MetricsArgs),
    /// Check every invariant of a tree file against its scene.
    Validate(cmd_build::ValidateArgs),
    /// Write a tree file as documented JSON.
    Export(cmd_build::ExportArgs),
    /// Write a .bvhq file from the JSON form of a tree (made by `export` or another tool),
    /// checked against its scene.
    Import(cmd_import::ImportArgs),
    /// Build a scene with every builder (or some) and print the metrics table.
    Compare(cmd_build::CompareArgs),
    /// Build-time benchmark of builders (Mtris/s and SAH).
    Bench(cmd_build::BenchArgs),
    /// Generate a ray file (primary, diffuse, shadow or AO rays) for a scene.
    Rays(cmd_trace::RaysArgs),
    /// Trace a ray file through a tree and report ns/ray, counters and LCV.
    Trace(cmd_trace::TraceArgs),
    /// Compare several trees on one ray file with interleaved timing.
    BenchTrace(cmd_trace::BenchTraceArgs),
    /// The main job: build, measure and explain every builder on a scene set; writes a report.
    Study(cmd_study::StudyArgs),
    /// Re-render the report from stored study results (merging several folders).
    Report(cmd_study::ReportArgs),
    /// The GPU kernels (CUDA; when a GPU and the GPU library are present).
    #[command(subcommand)]
    Gpu(cmd_gpu::GpuCommand),
}

fn run(cli: Cli) -> Result<(), CliError> {
    if let Some(t) = cli.threads {
        if t == 0 || t > 4096 {
            return Err(CliError::usage(format!("--threads {t}: must be in 1..=4096")));
        }
        rayon::ThreadPoolBuilder::new().num_threads(t).build_global().map_err(|e| CliError::other(e.to_string()))?;
    }
    match cli.command {
        Command::Scenes(c) => cmd_scenes::run(c),
        Command::Builders(a) => cmd_build::builders(a),
        Command::Build(a) => cmd_build::build(a),
        Command::Metrics(a) => cmd_build::metrics(a),
        Command::Validate(a) => cmd_build::validate(a),
        Command::Export(a) => cmd_build::export(a),
        Command::Import(a) => cmd_import::import(a),
        Command::Compare(a) => cmd_build::compare(a),
        Command::Bench(a) => cmd_build::bench(a),
        Command::Rays(a) => cmd_trace::rays(a),
        Command::Trace(a) => cmd_trace::trace(a),
        Command::BenchTrace(a) => cmd_trace::bench_trace(a),
        Command::Study(a) => cmd_study::study(a),
        Command::Report(a) => cmd_study::report(a),
        Command::Gpu(c) => cmd_gpu::run(c),
    }
}

fn main() {
    let cli = Cli::parse();
    if let Err(e) = run(cli) {
        eprintln!("bvhq: {}", e.message);
        std::process::exit(e.code);
    }
}
