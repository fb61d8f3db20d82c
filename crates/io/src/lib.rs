//! Stack loading and output writing for dualbracket: the `bracket.json` manifest
//! (DESIGN.md §4), EXIF fallback, JPEG/PNG/TIFF decoding with a fast luma path, stack
//! validation, light-field → focus × aperture stack synthesis, and atomic writers for
//! TIFF (f32), PNG (8/16-bit) and JPEG, and 3D exports of a depth map (a coloured PLY point
//! cloud and a GLB mesh cut at depth edges, [`export`]).
//!
//! ```no_run
//! use dualbracket_core::source::FrameSource;
//! let stack = dualbracket_io::Stack::open(std::path::Path::new("my_stack"))?;
//! for line in &stack.assumptions {
//!     eprintln!("assumed: {line}");
//! }
//! let frame = stack.load(0, 0, false)?; // luma only
//! println!("{}×{} luma, mean {:.3}", frame.luma.width, frame.luma.height, frame.luma.mean());
//! # Ok::<(), Box<dyn std::error::Error + Send + Sync>>(())
//! ```

pub mod decode;
pub mod error;
pub mod exif;
pub mod export;
mod jpeg;
pub mod lightfield;
pub mod manifest;
pub mod stack;
pub mod write;

pub use decode::{
    decode_frame, decode_frame_coded, read_dimensions, read_pfm, read_png_gray8, read_tiff_f32,
};
pub use error::IoError;
pub use exif::{read_exif, ExifInfo};
pub use export::{write_glb_mesh, write_ply_point_cloud, Intrinsics};
pub use lightfield::{lightfield_to_stack, LightFieldOptions, LightFieldSummary};
pub use manifest::{FrameEntry, GroundTruth, Manifest};
pub use stack::{Stack, StackFrame, StackOrigin};
