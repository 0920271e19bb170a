//! CLI errors: a message and an exit code (2 = bad input, bad parameters or an output that
//! cannot be written; 1 = other failures).
//!
//! There is deliberately no conversion from `std::io::Error`: an I/O error without the path it
//! happened on is no use to the person reading it, so each call site names the file
//! ([`CliError::write`] for outputs; readers report through `InputError`).

pub struct CliError {
    pub code: i32,
    pub message: String,
}

impl CliError {
    pub fn usage(message: impl Into<String>) -> Self {
        CliError { code: 2, message: message.into() }
    }
    pub fn other(message: impl Into<String>) -> Self {
        CliError { code: 1, message: message.into() }
    }
    /// An output that cannot be written (missing or read-only folder, a directory in the way):
    /// exit 2, with the path. `bvhq_core::output` errors already start with the path.
    pub fn write(path: &std::path::Path, e: std::io::Error) -> Self {
        let m = e.to_string();
        let p = path.display().to_string();
        CliError::usage(if m.starts_with(&p) { m } else { format!("{p}: cannot write: {m}") })
    }
}

impl From<bvhq_core::InputError> for CliError {
    fn from(e: bvhq_core::InputError) -> Self {
        CliError::usage(e.to_string())
    }
}

impl From<bvhq_build::BuildError> for CliError {
    fn from(e: bvhq_build::BuildError) -> Self {
        use bvhq_build::BuildError::*;
        let code = match e {
            UnknownParam { .. } | InvalidParam { .. } | UnknownBuilder(_) | Input(_) => 2,
            Other(_) => 1,
        };
        CliError { code, message: e.to_string() }
    }
}
