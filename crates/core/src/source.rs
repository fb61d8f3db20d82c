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
    /// Focus steps N (at least 2 for the pipeline).
    fn n_focus(&self) -> usize;
    /// Apertures M (at least 1).
    fn n_apertures(&self) -> usize;
    /// Decodes frame (k, a). `want_rgb` asks for the colour too (else a luma-only path may be used).
    fn load(
        &self,
        focus_index: usize,
        aperture_index: usize,
        want_rgb: bool,
    ) -> Result<Frame, SourceError>;
    /// [`FrameSource::load`] for a caller that reads only the frame's first `rows` rows: the
    /// frame returned is at least that high (a source that can stop decoding early returns
    /// just those rows), at most the full height, and as wide as the others.
    fn load_rows(
        &self,
        focus_index: usize,
        aperture_index: usize,
        want_rgb: bool,
        _rows: usize,
    ) -> Result<Frame, SourceError> {
        self.load(focus_index, aperture_index, want_rgb)
    }
    /// [`FrameSource::load`] for a caller that takes the luma as 8-bit codes
    /// ([`Frame::codes`](crate::image::Frame::codes)) where the source decodes it from them;
    /// any other source returns the plane as `load` does.
    fn load_coded(
        &self,
        focus_index: usize,
        aperture_index: usize,
        want_rgb: bool,
    ) -> Result<Frame, SourceError> {
        self.load(focus_index, aperture_index, want_rgb)
    }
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

/// A sub-grid of another source: the focus steps `focus` and apertures `apertures` (indices
/// into `inner`, in order), e.g. every other one for the thesis's table 16 experiments.
pub struct Subset<'a> {
    /// The whole source.
    pub inner: &'a dyn FrameSource,
    /// The focus steps kept, indices into `inner`.
    pub focus: Vec<usize>,
    /// The apertures kept, indices into `inner`.
    pub apertures: Vec<usize>,
}

impl<'a> Subset<'a> {
    /// Every `focus_every`-th focus step and every `aperture_every`-th aperture, from the first.
    pub fn every(inner: &'a dyn FrameSource, focus_every: usize, aperture_every: usize) -> Self {
        Subset {
            focus: (0..inner.n_focus()).step_by(focus_every.max(1)).collect(),
            apertures: (0..inner.n_apertures())
                .step_by(aperture_every.max(1))
                .collect(),
            inner,
        }
    }
}

impl FrameSource for Subset<'_> {
    fn size(&self) -> (usize, usize) {
        self.inner.size()
    }
    fn n_focus(&self) -> usize {
        self.focus.len()
    }
    fn n_apertures(&self) -> usize {
        self.apertures.len()
    }
    fn load(&self, k: usize, a: usize, want_rgb: bool) -> Result<Frame, SourceError> {
        self.inner.load(self.focus[k], self.apertures[a], want_rgb)
    }
    fn load_coded(&self, k: usize, a: usize, want_rgb: bool) -> Result<Frame, SourceError> {
        self.inner
            .load_coded(self.focus[k], self.apertures[a], want_rgb)
    }
    fn load_rows(
        &self,
        k: usize,
        a: usize,
        want_rgb: bool,
        rows: usize,
    ) -> Result<Frame, SourceError> {
        self.inner
            .load_rows(self.focus[k], self.apertures[a], want_rgb, rows)
    }
    fn focus_distances_m(&self) -> Option<Vec<f64>> {
        let d = self.inner.focus_distances_m()?;
        Some(self.focus.iter().map(|&k| d[k]).collect())
    }
    fn focal_length_m(&self) -> Option<f64> {
        self.inner.focal_length_m()
    }
    fn f_numbers(&self) -> Option<Vec<f64>> {
        let f = self.inner.f_numbers()?;
        Some(self.apertures.iter().map(|&a| f[a]).collect())
    }
    fn sensor_width_m(&self) -> Option<f64> {
        self.inner.sensor_width_m()
    }
    fn frame_name(&self, k: usize, a: usize) -> Option<String> {
        self.inner.frame_name(self.focus[k], self.apertures[a])
    }
}
