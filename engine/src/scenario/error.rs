//! [`ScenarioError`]: a mistake in a scenario file, with the file, line and key it is about.
//!
//! Display is `path:line: `key`: message`, e.g.
//! ``scenarios/foo.toml:12: `systems[0].rate_hz`: must be > 0 (got -5)``; the line and key parts
//! are left out when unknown (a file that cannot be read, a table missing at the top level).

use std::fmt;
use std::path::{Path, PathBuf};

/// A mistake in a scenario file, found while parsing, validating or simulating it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub struct ScenarioError {
    /// The scenario file.
    pub path: PathBuf,
    /// 1-based line the mistake is on, when there is one.
    pub line: Option<usize>,
    /// Dotted key path with array indices, e.g. `systems[1].sensors[2].segment`.
    pub key: Option<String>,
    /// What is wrong and, where possible, how to fix it.
    pub message: String,
}

impl ScenarioError {
    /// An error at a line and key of the file: the constructor for later stages (e.g. the
    /// simulator when a segment name cannot be mapped onto the clip).
    pub fn at(
        path: impl AsRef<Path>,
        line: usize,
        key: impl Into<String>,
        message: impl Into<String>,
    ) -> ScenarioError {
        ScenarioError {
            path: path.as_ref().to_path_buf(),
            line: Some(line),
            key: Some(key.into()),
            message: message.into(),
        }
    }

    /// An error about the whole file (no line, no key).
    pub fn new(path: impl AsRef<Path>, message: impl Into<String>) -> ScenarioError {
        ScenarioError {
            path: path.as_ref().to_path_buf(),
            line: None,
            key: None,
            message: message.into(),
        }
    }
}

impl fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.path.display())?;
        if let Some(line) = self.line {
            write!(f, ":{line}")?;
        }
        if let Some(key) = &self.key {
            write!(f, ": `{key}`")?;
        }
        write!(f, ": {}", self.message)
    }
}
