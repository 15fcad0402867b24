//! The host's error type: a message that names the file, line or byte and
//! what was expected, with the error it came from (an I/O error, a core
//! error) kept as its [`source`](std::error::Error::source).

use std::fmt;
use std::path::Path;
use std::sync::Arc;

/// What an [`Error`] came from.
type Source = Arc<dyn std::error::Error + Send + Sync + 'static>;

/// An error for a person to read.
#[derive(Debug, Clone)]
pub struct Error {
    message: String,
    source: Option<Source>,
}

impl Error {
    /// An error with this message.
    pub fn new(message: impl Into<String>) -> Self {
        Error {
            message: message.into(),
            source: None,
        }
    }

    /// This error, caused by `source`.
    pub fn caused_by(mut self, source: impl std::error::Error + Send + Sync + 'static) -> Self {
        self.source = Some(Arc::new(source));
        self
    }

    /// An error about a file.
    pub fn file(path: &Path, message: impl fmt::Display) -> Self {
        Error::new(format!("{}: {message}", path.display()))
    }

    /// An error about a line of a file (1-based).
    pub fn line(path: &Path, line: usize, message: impl fmt::Display) -> Self {
        Error::new(format!("{}:{line}: {message}", path.display()))
    }

    /// The message.
    pub fn message(&self) -> &str {
        &self.message
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for Error {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        self.source
            .as_deref()
            .map(|e| e as &(dyn std::error::Error + 'static))
    }
}

/// Errors are equal when their messages are: what a person reads.
impl PartialEq for Error {
    fn eq(&self, other: &Self) -> bool {
        self.message == other.message
    }
}

impl Eq for Error {}

/// Result with the host's error.
pub type Result<T> = std::result::Result<T, Error>;

/// Reads a whole file, naming it on failure.
pub fn read_file(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|e| Error::file(path, format!("cannot read: {e}")).caused_by(e))
}

/// Writes a whole file, naming it on failure.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    std::fs::write(path, bytes)
        .map_err(|e| Error::file(path, format!("cannot write: {e}")).caused_by(e))
}

/// Writes one line of output, as an error if the output is gone.
pub fn say(out: &mut dyn std::io::Write, line: impl fmt::Display) -> Result<()> {
    writeln!(out, "{line}").map_err(|e| Error::new(format!("cannot write output: {e}")))
}

/// A piece of an input as an error message quotes it: in quotes and
/// escaped, and cut to its first 40 characters (with its length) when
/// longer, so that a huge malformed value does not flood the terminal.
pub fn quoted(text: &str) -> String {
    const SHOWN: usize = 40;
    let count = text.chars().count();
    if count <= SHOWN {
        format!("{text:?}")
    } else {
        let head: String = text.chars().take(SHOWN).collect();
        format!("{head:?}… ({count} characters)")
    }
}
