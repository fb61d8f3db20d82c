//! The depth-from-dual-bracketing algorithms on plain slices: no file I/O.
//!
//! Each stage of DESIGN.md §2 is a module named after it.

pub mod image;
pub mod optics;
pub mod source;
