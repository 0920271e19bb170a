//! `bvhq rays`, `bvhq trace`, `bvhq bench-trace` (not written yet).

use crate::error::CliError;
use clap::Args;

#[derive(Args)]
pub struct RaysArgs {}
#[derive(Args)]
pub struct TraceArgs {}
#[derive(Args)]
pub struct BenchTraceArgs {}

pub fn rays(_a: RaysArgs) -> Result<(), CliError> {
    Err(CliError::other("not written yet"))
}
pub fn trace(_a: TraceArgs) -> Result<(), CliError> {
    Err(CliError::other("not written yet"))
}
pub fn bench_trace(_a: BenchTraceArgs) -> Result<(), CliError> {
    Err(CliError::other("not written yet"))
}
