//! Triangle splitting: turning one triangle into several references with tight fragment boxes.

pub mod clip;
pub mod presplit;
