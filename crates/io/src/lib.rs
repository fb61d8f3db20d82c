//! Stack loading and output writing for dualbracket: the `bracket.json` manifest
//! (DESIGN.md §4), EXIF fallback, JPEG/PNG/TIFF decoding with a fast luma path, stack
//! validation, and atomic writers for TIFF (f32), PNG (8/16-bit) and JPEG.

pub mod error;
pub mod manifest;
pub mod write;

pub use error::IoError;
pub use manifest::{FrameEntry, GroundTruth, Manifest};
