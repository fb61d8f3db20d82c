//! Rust errors as Python exceptions, each naming the file and the cause: a missing file or
//! folder is `FileNotFoundError` (its `filename` set), other operating-system failures
//! `PermissionError`/`OSError`, a stack that cannot be used `StackError`, a frame that does
//! not decode `DecodeError` (a `StackError`), a bad parameter `ValueError`/`TypeError`, and
//! results already in an output folder `FileExistsError`.

use pyo3::exceptions::{
    PyException, PyFileExistsError, PyFileNotFoundError, PyOSError, PyPermissionError,
    PyRuntimeError, PyTypeError, PyValueError,
};
use pyo3::prelude::*;

use dualbracket_core::PipelineError;
use dualbracket_io::IoError;

use crate::params::ParamError;

pyo3::create_exception!(
    dualbracket,
    DualbracketError,
    PyException,
    "Base class of the errors dualbracket raises itself (OS errors stay OSError)."
);
pyo3::create_exception!(
    dualbracket,
    StackError,
    DualbracketError,
    "A stack that cannot be used: a bad manifest, missing or duplicate frames, mixed sizes, \
     too few focus steps. The message names the file."
);
pyo3::create_exception!(
    dualbracket,
    DecodeError,
    StackError,
    "A frame that cannot be decoded (corrupt, truncated or unsupported). The message names the file."
);

/// An OS error on `path` as the matching OSError subclass, with errno and filename set.
fn os_error(source: &std::io::Error, message: String, path: Option<String>) -> PyErr {
    let errno = source.raw_os_error().unwrap_or(0);
    let args = (errno, message, path);
    match source.kind() {
        std::io::ErrorKind::NotFound => PyFileNotFoundError::new_err(args),
        std::io::ErrorKind::PermissionDenied => PyPermissionError::new_err(args),
        std::io::ErrorKind::AlreadyExists => PyFileExistsError::new_err(args),
        _ => PyOSError::new_err(args),
    }
}

/// An io-crate error: its message (which names the file) under the exception of its cause.
pub fn io_error(e: &IoError, message: String) -> PyErr {
    match e {
        IoError::Io { path, source } => os_error(source, message, Some(path.display().to_string())),
        IoError::Decode { .. } | IoError::Unsupported { .. } => DecodeError::new_err(message),
        _ => StackError::new_err(message),
    }
}

/// A parameter's error: `TypeError` for an unknown keyword or a wrong type, else `ValueError`.
pub fn param_error(e: ParamError) -> PyErr {
    match e {
        ParamError::Unknown(_) | ParamError::Type { .. } => PyTypeError::new_err(e.to_string()),
        ParamError::Value { .. } => PyValueError::new_err(e.to_string()),
    }
}

/// An error of the pipeline: a frame that would not load, or a stack it cannot use.
pub fn pipeline_error(e: &PipelineError) -> PyErr {
    let message = e.to_string();
    match e {
        PipelineError::Source(source) => match source.downcast_ref::<IoError>() {
            Some(io) => io_error(io, message),
            None => StackError::new_err(message),
        },
        PipelineError::Invalid(_) => StackError::new_err(message),
    }
}

/// An error with a chain of causes (the library's `anyhow` errors): the whole chain as the
/// message ("outer: cause: cause"), under the exception of the most telling cause in it.
pub fn chain_error(e: &(dyn std::error::Error + 'static)) -> PyErr {
    let mut parts = vec![e.to_string()];
    let mut cause = e.source();
    while let Some(c) = cause {
        let s = c.to_string();
        // anyhow's context often repeats its cause's text: keep each piece once.
        if !parts.last().is_some_and(|p| p.ends_with(&s)) {
            parts.push(s);
        }
        cause = c.source();
    }
    let message = parts.join(": ");
    let mut cur: Option<&(dyn std::error::Error + 'static)> = Some(e);
    while let Some(c) = cur {
        if let Some(io) = c.downcast_ref::<IoError>() {
            return io_error(io, message);
        }
        if let Some(p) = c.downcast_ref::<PipelineError>() {
            return match p {
                PipelineError::Source(s) => match s.downcast_ref::<IoError>() {
                    Some(io) => io_error(io, message),
                    None => StackError::new_err(message),
                },
                PipelineError::Invalid(_) => StackError::new_err(message),
            };
        }
        if let Some(os) = c.downcast_ref::<std::io::Error>() {
            return os_error(os, message, None);
        }
        if let Some(s) = c.downcast_ref::<dualbracket_sim::SimError>() {
            return match s {
                dualbracket_sim::SimError::Io(io) => io_error(io, message),
                // A configuration the simulator refuses names its field: a bad value.
                _ => PyValueError::new_err(message),
            };
        }
        cur = c.source();
    }
    DualbracketError::new_err(message)
}

/// A panic inside the computation (a bug, not bad input) as a `RuntimeError` rather than
/// PyO3's `PanicException`, which `except Exception` does not catch.
pub fn panic_error(payload: Box<dyn std::any::Any + Send>) -> PyErr {
    let what = payload
        .downcast_ref::<&str>()
        .map(|s| s.to_string())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "unknown panic".into());
    PyRuntimeError::new_err(format!(
        "dualbracket: internal error (please report it): {what}"
    ))
}
