//! The depth-from-dual-bracketing algorithms on plain slices: no file I/O.
//!
//! Each stage of DESIGN.md §2 is a module named after it.

pub mod credibility;
pub mod focus_measure;
pub mod fusion;
pub mod image;
pub mod inpaint;
pub mod luminance;
pub mod optics;
pub mod peak;
pub mod source;
pub mod tv;
