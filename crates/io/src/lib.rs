//! Stack loading and output writing for dualbracket: the `bracket.json` manifest
//! (docs/design.md#manifest), EXIF fallback, JPEG/PNG/TIFF decoding with a fast luma path, stack
//! validation, light-field → focus × aperture stack synthesis, and atomic writers for
//! TIFF (f32), PNG (8/16-bit) and JPEG, and 3D exports of a depth map (a coloured PLY point
//! cloud and a GLB mesh cut at depth edges, [`export`]).
//!
//! ```no_run
//! use dualbracket_core::{FrameSource, LoadRequest};
//! let stack = dualbracket_io::Stack::open(std::path::Path::new("my_stack"))?;
//! for line in &stack.assumptions {
//!     eprintln!("assumed: {line}");
//! }
//! let frame = stack.load(0, 0, LoadRequest::new(false))?; // luma only
//! let (w, h) = frame.size();
//! println!("{w}×{h} luma, mean {:.3}", frame.luma.mean());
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
    decode_frame, frame_from_samples, read_dimensions, read_pfm, read_png_gray8, read_tiff_f32,
    DecodedFrame, Samples,
};
pub use error::IoError;
pub use exif::{read_exif, ExifInfo};
pub use export::{write_glb_mesh, write_ply_point_cloud, Intrinsics};
pub use lightfield::{lightfield_to_stack, LightFieldOptions, LightFieldSummary};
pub use manifest::{FrameEntry, GroundTruth, Manifest};
pub use stack::{Stack, StackFrame, StackOrigin};

/// The decoders on bytes, for the fuzz harness (`tests/differential_fuzz.rs`); not an API.
#[doc(hidden)]
pub mod fuzzing {
    use dualbracket_core::LoadRequest;

    /// Our own JPEG decoder's picture of `data`.
    pub struct Ours {
        pub width: usize,
        pub height: usize,
        /// 1 (the luma, or a grey file's grey) or 3 (RGB).
        pub channels: usize,
        pub pixels: Vec<u8>,
        /// Beside RGB `pixels`: the file's Y.
        pub luma: Option<Vec<u8>>,
    }

    /// Our own JPEG decoder on `data`: its luma, or (`colour`) its RGB; `whole`: the frame
    /// header's height is the file's own (else lowered, as `decode_frame` lowers it for the
    /// first rows).
    /// Else why it leaves the file to zune-jpeg: (whether the data is corrupt, else only
    /// unsupported; the reason).
    pub fn ours(data: &[u8], colour: bool, whole: bool) -> Result<Ours, (bool, &'static str)> {
        use crate::jpeg::Skip;
        match crate::jpeg::decode(data, colour, whole) {
            Ok(d) => Ok(Ours {
                width: d.width,
                height: d.height,
                channels: d.channels,
                pixels: d.pixels,
                luma: d.luma,
            }),
            Err(Skip::Corrupt(why)) => Err((true, why)),
            Err(Skip::Unsupported(why)) => Err((false, why)),
        }
    }

    /// A JPEG file's bytes decoded as [`crate::decode_frame`] decodes a file.
    pub fn jpeg_frame(
        data: Vec<u8>,
        request: LoadRequest,
    ) -> Result<crate::DecodedFrame, crate::IoError> {
        let path = std::path::Path::new("fuzz.jpg");
        crate::decode::decode_jpeg(path, data, request)
    }
}
