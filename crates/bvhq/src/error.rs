//! CLI errors: a message and an exit code (2 = bad input or parameters, 1 = other failures).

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

impl From<std::io::Error> for CliError {
    fn from(e: std::io::Error) -> Self {
        CliError::other(e.to_string())
    }
}
