//! The `dualbracket` Python package's native module (`dualbracket._dualbracket`), over the
//! workspace's crates: the depth pipeline on stack folders or numpy arrays, the stack loader,
//! the simulator and the metrics. The pure-Python package in `python/dualbracket` wraps it
//! (progress bars, many stacks, docs); docs/python.md describes the API.
//!
//! Without the `extension` feature (the workspace's own builds) only the plain-Rust parts are
//! compiled: [`params`], the one mapping of Python keywords onto the core's `DepthParams`,
//! and [`arrays`], frames in memory as a `FrameSource`. Both are unit-tested by `cargo test`.

pub mod arrays;
pub mod params;

#[cfg(feature = "extension")]
mod py;
