//! `bvhq study` and `bvhq report` (not written yet).

use crate::error::CliError;
use clap::Args;

#[derive(Args)]
pub struct StudyArgs {}
#[derive(Args)]
pub struct ReportArgs {}

pub fn study(_a: StudyArgs) -> Result<(), CliError> {
    Err(CliError::other("not written yet"))
}
pub fn report(_a: ReportArgs) -> Result<(), CliError> {
    Err(CliError::other("not written yet"))
}
