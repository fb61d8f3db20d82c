//! The simulator's error type: a bad configuration, or a file that could not be written.

use dualbracket_io::IoError;

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// The configuration is inconsistent (the message names the field).
    #[error("invalid simulator configuration: {0}")]
    Config(String),
    /// Writing a frame, a ground-truth map or the manifest failed (the message names the file).
    #[error(transparent)]
    Io(#[from] IoError),
}
