//! Depth from a dual bracketing (a camera's focus × aperture bracketing): the algorithms on
//! plain slices, with no file I/O (`dualbracket-io` reads stacks, `dualbracket-sim` renders
//! them).
//!
//! The main types:
//! - [`FrameSource`](source::FrameSource): the frames, frame (k, a) at focus step k (near →
//!   far) and aperture a (widest → narrowest), each a [`Frame`](image::Frame) of luma (and
//!   colour when asked for);
//! - [`DepthParams`]: every parameter, with every default in one place
//!   ([`DepthParams::default`] is the default method, [`DepthParams::thesis`] the thesis's);
//!   the default method's own in [`DualParams`];
//! - [`estimate_depth`]: the whole pipeline, streaming the frames once; it reports to a
//!   [`Progress`] (stages, and the parts of the result final before the end, [`Ready`]);
//! - [`DepthResult`]: the maps: the focus index (and metres), the credibility and the
//!   unreliable mask, the initial and inpainted maps, the all-in-focus image and its source
//!   frames.
//!
//! Each stage is a module named after it (`focus_measure`, `peak`, `fusion`, `credibility`,
//! `inpaint`, `tv`, `all_in_focus`, `align`, `textureless`, `refine`); [`pipeline`] runs them
//! (docs/design.md in the repository gives the method as equations).
//!
//! ```
//! use dualbracket_core::image::{Frame, Plane};
//! use dualbracket_core::source::{FrameSource, SourceError};
//! use dualbracket_core::{estimate_depth, DepthParams, NoProgress};
//!
//! /// Four focus steps × two apertures of a texture that is sharpest at step 2.
//! struct Stack;
//! impl FrameSource for Stack {
//!     fn size(&self) -> (usize, usize) {
//!         (32, 24)
//!     }
//!     fn n_focus(&self) -> usize {
//!         4
//!     }
//!     fn n_apertures(&self) -> usize {
//!         2
//!     }
//!     fn load(&self, k: usize, _a: usize, _rgb: bool) -> Result<Frame, SourceError> {
//!         let contrast = 1.0 / (1.0 + (k as f32 - 2.0).abs());
//!         let luma = (0..32 * 24)
//!             .map(|i| 0.5 + 0.4 * contrast * if (i % 32 + i / 32) % 2 == 0 { 1.0 } else { -1.0 })
//!             .collect();
//!         Ok(Frame::new(Plane::from_vec(32, 24, luma), None, None))
//!     }
//! }
//!
//! let result = estimate_depth(&Stack, &DepthParams::thesis(), &NoProgress)?;
//! assert!((result.focus_index.at(16, 12) - 2.0).abs() < 0.5);
//! # Ok::<(), dualbracket_core::PipelineError>(())
//! ```

#![warn(missing_docs)]

pub mod align;
pub mod all_in_focus;
pub mod buffers;
pub mod credibility;
pub mod focus_measure;
pub mod fusion;
pub mod image;
pub mod inpaint;
pub mod inspect;
pub mod joint_fit;
pub mod luminance;
pub mod metrics;
pub mod optics;
pub mod peak;
pub mod pipeline;
pub mod refine;
pub mod simd;
pub mod source;
pub(crate) mod stream;
#[cfg(test)]
mod test_rng;
pub mod textureless;
pub mod tv;

pub use pipeline::{
    estimate_depth, DepthParams, DepthResult, DualParams, Method, NoProgress, PipelineError,
    Progress, Ready, WindowScale,
};
