//! For the workspace's tests and benches, not an API (hidden from the docs): a frame source
//! made in memory from a function, with the options the pipeline's tests need, and the
//! stages' kernels that the benches time and the tests call directly.

use std::sync::atomic::{AtomicUsize, Ordering};

pub use crate::align::{warp, Resampler, StepRegistration};
pub use crate::all_in_focus::source_step;
pub use crate::focus_measure::box_mean;
pub use crate::fusion::fold_aperture_row;
pub use crate::inpaint::{edge_aware_fill, laplace_inpaint};
pub use crate::joint_fit::{joint_fit, kappa_from_f_numbers, track_row, PeakSamples};
pub use crate::peak::{CurveTracker, PeakTracker};
pub use crate::refine::weighted_median;
pub use crate::textureless::colour_response;
pub use crate::tv::{rof_chambolle, rof_weighted};

use crate::image::{Frame, LumaCodes, Plane, RgbImage};
use crate::source::{FrameSource, Hooked, LoadRequest, SourceError};

/// `n` focus steps × `m` apertures of `width` × `height` frames in memory: frame (k, a)'s
/// luma is `luma(k, a)` (row-major), its colour (where asked for and the stack has colour)
/// `colour` of each pixel's luma, and its loads are counted.
pub struct TestStack<F> {
    /// Pixels across.
    pub width: usize,
    /// Pixels down.
    pub height: usize,
    /// Focus steps.
    pub n: usize,
    /// Apertures.
    pub m: usize,
    /// Frame (k, a)'s luma.
    pub luma: F,
    /// A pixel's colour from its luma (`None`: a source without colour).
    pub colour: Option<fn(f32) -> [u8; 3]>,
    /// The luma rounded to 8-bit codes (luma = code / 255), handed over as codes where they
    /// are asked for ([`LoadRequest::codes`]), else as their plane.
    pub quantised: bool,
    /// The frames loaded so far.
    pub loads: AtomicUsize,
}

impl<F: Fn(usize, usize) -> Vec<f32> + Sync> TestStack<F> {
    /// The stack of `luma`, without colour, its luma as planes.
    pub fn new(width: usize, height: usize, n: usize, m: usize, luma: F) -> Self {
        TestStack {
            width,
            height,
            n,
            m,
            luma,
            colour: None,
            quantised: false,
            loads: AtomicUsize::new(0),
        }
    }

    /// With each pixel's colour `colour` of its luma.
    pub fn with_colour(self, colour: fn(f32) -> [u8; 3]) -> Self {
        TestStack {
            colour: Some(colour),
            ..self
        }
    }

    /// With its luma quantised to codes ([`TestStack::quantised`]).
    pub fn quantised(self) -> Self {
        TestStack {
            quantised: true,
            ..self
        }
    }
}

/// A grey pixel of luma `v` (clamped to [0, 1], truncated to 8 bits).
pub fn grey(v: f32) -> [u8; 3] {
    let b = (v.clamp(0.0, 1.0) * 255.0) as u8;
    [b, b, b]
}

impl<F: Fn(usize, usize) -> Vec<f32> + Sync> FrameSource for TestStack<F> {
    fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }
    fn n_focus(&self) -> usize {
        self.n
    }
    fn n_apertures(&self) -> usize {
        self.m
    }
    fn load(&self, k: usize, a: usize, request: LoadRequest) -> Result<Frame, SourceError> {
        self.loads.fetch_add(1, Ordering::Relaxed);
        let (w, h) = (self.width, self.height);
        let data = (self.luma)(k, a);
        let rgb = self.colour.filter(|_| request.rgb).map(|colour| {
            let mut img = RgbImage::new(w, h);
            for (px, &v) in img.data.chunks_exact_mut(3).zip(&data) {
                px.copy_from_slice(&colour(v));
            }
            img
        });
        if !self.quantised {
            return Ok(Frame::new(Plane::from_vec(w, h, data), rgb, None));
        }
        let codes = data
            .iter()
            .map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect();
        let codes = LumaCodes::from_vec(w, h, codes);
        Ok(match request.codes {
            true => Frame::new(codes, rgb, None),
            false => Frame::new(codes.to_plane(), rgb, None),
        })
    }
}

/// `source` with its frames' luma as planes, whatever the caller asks (a source without
/// codes).
pub fn planes_only(source: &dyn FrameSource) -> impl FrameSource + '_ {
    Hooked::new(source, |inner, k, a, request| {
        inner.load(k, a, request.coded(false))
    })
}
