//! One error type for everything the io crate does, split by cause (after image-rs's
//! `error.rs`). Every variant names the file it is about.

use std::path::{Path, PathBuf};

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum IoError {
    /// The operating system refused (missing file, permission, disk full).
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The bytes are not a valid image of the format the file claims.
    #[error("{}: cannot decode: {message}", path.display())]
    Decode { path: PathBuf, message: String },
    /// Encoding an output failed.
    #[error("{}: cannot encode: {message}", path.display())]
    Encode { path: PathBuf, message: String },
    /// The format is recognised but not supported (e.g. a pixel layout we do not read).
    #[error("{}: unsupported: {message}", path.display())]
    Unsupported { path: PathBuf, message: String },
    /// The manifest or metadata is malformed or inconsistent.
    #[error("{}: {message}", path.display())]
    Manifest { path: PathBuf, message: String },
    /// The stack as a whole is invalid (mixed sizes, missing or duplicate cells, ...).
    #[error("{}: {message}", path.display())]
    Stack { path: PathBuf, message: String },
    /// A size limit (dimensions, frame count, total pixels) was exceeded.
    #[error("{}: exceeds limit: {message}", path.display())]
    Limits { path: PathBuf, message: String },
}

impl IoError {
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        IoError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
    pub fn decode(path: &Path, message: impl Into<String>) -> Self {
        IoError::Decode {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
    pub fn encode(path: &Path, message: impl Into<String>) -> Self {
        IoError::Encode {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
    pub fn unsupported(path: &Path, message: impl Into<String>) -> Self {
        IoError::Unsupported {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
    pub fn manifest(path: &Path, message: impl Into<String>) -> Self {
        IoError::Manifest {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
    pub fn stack(path: &Path, message: impl Into<String>) -> Self {
        IoError::Stack {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
    pub fn limits(path: &Path, message: impl Into<String>) -> Self {
        IoError::Limits {
            path: path.to_path_buf(),
            message: message.into(),
        }
    }
}
