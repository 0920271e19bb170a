//! The error for bad input: a file (or other named source), the place in it, and what is wrong.
//!
//! Every loader, reader and input check reports through this type so that the CLI can print
//! `FILE:PLACE: MESSAGE` and exit with code 2.

use std::fmt;

/// Bad input: names the file, the place (`line 12`, `byte 3456`, `triangle 7`), and the problem.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InputError {
    /// The file path or other source name (`zoo:city`, `<memory>`).
    pub file: String,
    /// Where in the file, when known: `line 12`, `byte 3456`, `face 7`, `accessor 2`.
    pub place: Option<String>,
    /// What is wrong, in words.
    pub message: String,
}

impl InputError {
    /// An error in `file` with no particular place.
    pub fn new(file: impl Into<String>, message: impl Into<String>) -> Self {
        InputError { file: file.into(), place: None, message: message.into() }
    }
    /// An error in `file` at `place` (`line 12`, `byte 3456`).
    pub fn at(file: impl Into<String>, place: impl Into<String>, message: impl Into<String>) -> Self {
        InputError { file: file.into(), place: Some(place.into()), message: message.into() }
    }
    /// Sets the file name (for errors raised before the caller knew it).
    pub fn in_file(mut self, file: impl Into<String>) -> Self {
        self.file = file.into();
        self
    }
}

impl fmt::Display for InputError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.place {
            Some(p) => write!(f, "{}: {}: {}", self.file, p, self.message),
            None => write!(f, "{}: {}", self.file, self.message),
        }
    }
}

impl std::error::Error for InputError {}
