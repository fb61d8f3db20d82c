//! Where the pipeline gets its frames: a grid of N focus steps × M apertures, loaded one
//! frame at a time so that nothing holds the whole focus volume.

use crate::image::Frame;

/// Error from a frame source; its message names the file.
pub type SourceError = Box<dyn std::error::Error + Send + Sync>;

/// What a caller asks of frame (k, a) ([`FrameSource::load`]). A source honours `rgb`; the
/// rest it may take as a hint only: a source without codes gives the plane, one that cannot
/// stop decoding early gives the whole frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LoadRequest {
    /// The colour too ([`Frame::rgb`]); else a luma-only path may be used.
    pub rgb: bool,
    /// The luma as the 8-bit codes it is decoded from ([`Luma::Codes`](crate::image::Luma)),
    /// where the source decodes it from them; else the plane.
    pub codes: bool,
    /// Only the frame's first `rows` rows are read: the frame is at least that high (a
    /// source that can stop decoding early gives just those rows), at most the full height,
    /// and as wide as the others. `None`: the whole frame.
    pub rows: Option<usize>,
}

impl LoadRequest {
    /// The whole frame's luma as a plane, and its colour where `rgb`.
    pub fn new(rgb: bool) -> Self {
        LoadRequest {
            rgb,
            codes: false,
            rows: None,
        }
    }

    /// The same, with the luma as codes where the source has them.
    pub fn coded(self, codes: bool) -> Self {
        LoadRequest { codes, ..self }
    }

    /// The same, of the frame's first `rows` rows.
    pub fn first_rows(self, rows: usize) -> Self {
        LoadRequest {
            rows: Some(rows),
            ..self
        }
    }
}

/// A dual bracketing: frame (k, a) is focus step k = 0..n_focus (near → far) at aperture
/// a = 0..n_apertures (widest → narrowest). Every cell is present (validated by the loader).
pub trait FrameSource: Sync {
    /// (width, height) of every frame.
    fn size(&self) -> (usize, usize);
    /// Focus steps N (at least 2 for the pipeline).
    fn n_focus(&self) -> usize;
    /// Apertures M (at least 1).
    fn n_apertures(&self) -> usize;
    /// Decodes frame (k, a) as `request` asks (a source may ignore all but
    /// [`LoadRequest::rgb`]).
    fn load(
        &self,
        focus_index: usize,
        aperture_index: usize,
        request: LoadRequest,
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

/// Another source as it is, each of its loads through `hook`: a source that watches or gates
/// the loads of another (thumbnails kept as frames go by, a stop honoured between frames, a
/// request changed) and forwards everything else. The hook is given the inner source, the
/// frame and the request, and loads the frame itself (or not).
///
/// ```
/// # use dualbracket_core::{FrameSource, Hooked, LoadRequest};
/// # fn f(stack: &dyn FrameSource) {
/// // The frames with their luma as planes, whatever the caller asks.
/// let planes = Hooked::new(stack, |inner, k, a, request: LoadRequest| {
///     inner.load(k, a, request.coded(false))
/// });
/// # }
/// ```
pub struct Hooked<'a, H> {
    inner: &'a dyn FrameSource,
    hook: H,
}

impl<'a, H> Hooked<'a, H>
where
    H: Fn(&dyn FrameSource, usize, usize, LoadRequest) -> Result<Frame, SourceError> + Sync,
{
    /// `inner`, its loads through `hook`.
    pub fn new(inner: &'a dyn FrameSource, hook: H) -> Self {
        Hooked { inner, hook }
    }
}

impl<H> FrameSource for Hooked<'_, H>
where
    H: Fn(&dyn FrameSource, usize, usize, LoadRequest) -> Result<Frame, SourceError> + Sync,
{
    fn size(&self) -> (usize, usize) {
        self.inner.size()
    }
    fn n_focus(&self) -> usize {
        self.inner.n_focus()
    }
    fn n_apertures(&self) -> usize {
        self.inner.n_apertures()
    }
    fn load(&self, k: usize, a: usize, request: LoadRequest) -> Result<Frame, SourceError> {
        (self.hook)(self.inner, k, a, request)
    }
    fn focus_distances_m(&self) -> Option<Vec<f64>> {
        self.inner.focus_distances_m()
    }
    fn focal_length_m(&self) -> Option<f64> {
        self.inner.focal_length_m()
    }
    fn f_numbers(&self) -> Option<Vec<f64>> {
        self.inner.f_numbers()
    }
    fn sensor_width_m(&self) -> Option<f64> {
        self.inner.sensor_width_m()
    }
    fn frame_name(&self, k: usize, a: usize) -> Option<String> {
        self.inner.frame_name(k, a)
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
    fn load(&self, k: usize, a: usize, request: LoadRequest) -> Result<Frame, SourceError> {
        self.inner.load(self.focus[k], self.apertures[a], request)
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
