//! Where the pipeline gets its frames: a grid of N focus steps × M apertures, loaded one
//! frame at a time so that nothing holds the whole focus volume.

use crate::image::Frame;

/// Error from a frame source; its message names the file.
pub type SourceError = Box<dyn std::error::Error + Send + Sync>;

/// A dual bracketing: frame (k, a) is focus step k = 0..n_focus (near → far) at aperture
/// a = 0..n_apertures (widest → narrowest). Every cell is present (validated by the loader).
pub trait FrameSource: Sync {
    /// (width, height) of every frame.
    fn size(&self) -> (usize, usize);
    fn n_focus(&self) -> usize;
    fn n_apertures(&self) -> usize;
    /// Decodes frame (k, a). `want_rgb` asks for the colour too (else a luma-only path may be used).
    fn load(
        &self,
        focus_index: usize,
        aperture_index: usize,
        want_rgb: bool,
    ) -> Result<Frame, SourceError>;
    /// Focus distance of each step in metres, when known.
    fn focus_distances_m(&self) -> Option<Vec<f64>> {
        None
    }
    /// Lens focal length in metres, when known.
    fn focal_length_m(&self) -> Option<f64> {
        None
    }
    /// f-number of each aperture, when known.
    fn f_numbers(&self) -> Option<Vec<f64>> {
        None
    }
    /// Sensor width in metres, when known (pixel pitch, circle of confusion, intrinsics).
    fn sensor_width_m(&self) -> Option<f64> {
        None
    }
    /// A name for frame (k, a) that a person recognises (its file name), when there is one.
    fn frame_name(&self, _focus_index: usize, _aperture_index: usize) -> Option<String> {
        None
    }
}
