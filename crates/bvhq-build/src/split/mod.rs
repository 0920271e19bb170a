//! Triangle splitting: turning one triangle into several references with tight fragment boxes.

pub mod presplit;
