//! Depth from a dual bracketing (a camera's focus × aperture bracketing): the algorithms on
//! plain slices, with no file I/O (`dualbracket-io` reads stacks, `dualbracket-sim` renders
//! them).
//!
//! The main types, all at the crate root:
//! - [`FrameSource`]: the frames, frame (k, a) at focus step k (near → far) and aperture a
//!   (widest → narrowest), each a [`Frame`] of [`Luma`] (a [`Plane`], or its 8-bit
//!   [`LumaCodes`]) and colour ([`RgbImage`]) when asked for, as a [`LoadRequest`] says;
//!   [`Subset`] and [`Hooked`] are sources made of another;
//! - [`DepthParams`]: every parameter, with every default in one place
//!   ([`DepthParams::default`] is the default method, [`DepthParams::thesis`] the thesis's);
//!   the default method's own in [`DualParams`];
//! - [`estimate_depth`]: the whole pipeline, streaming the frames once; it reports its
//!   stages to a [`Progress`] ([`NoProgress`]: none), and
//!   [`estimate_depth_with_outputs`] hands the parts of the result final before the end
//!   ([`Ready`]) to an [`EarlyOutputs`] as well;
//! - [`DepthResult`]: the maps: the focus index (and metres), the credibility and the
//!   unreliable mask, the initial and inpainted maps, the all-in-focus image and its source
//!   frames.
//!
//! Each stage is a private module named after it (`focus_measure`, `peak`, `fusion`,
//! `credibility`, `inpaint`, `tv`, `all_in_focus`, `align`, `textureless`, `refine`), and
//! `pipeline` runs them (docs/design.md in the repository gives the method as equations);
//! the root re-exports what the other crates use of them: the parameter and report types
//! that [`DepthParams`] and [`DepthResult`] hold, and a few kernels ([`focus_measure()`],
//! [`grey_to_rgb`], [`luma_with_chroma`], [`fit_curve`]). Five modules stay public, as
//! namespaces whose callers name them:
//! - [`optics`]: the thin-lens formulas (focus index ↔ distance, hyperfocal distance, blur
//!   diameter), shared by the simulator, the capture planner, the CLI and the report;
//! - [`luminance`]: BT.601 luma and the luminance normalisation, which a decoder reproduces
//!   to the bit;
//! - [`buffers`]: the pool of frame buffers that the decoders and the pipeline recycle;
//! - [`metrics`]: a result's errors against a ground truth (the CLI's `eval` and bench);
//! - [`simd`]: the AVX2 dispatch behind the exported [`avx2_kernel!`] and its plain-kernel
//!   switch.
//!
//! ```
//! use dualbracket_core::{
//!     estimate_depth, DepthParams, Frame, FrameSource, LoadRequest, NoProgress, Plane,
//!     SourceError,
//! };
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
//!     fn load(&self, k: usize, _a: usize, _want: LoadRequest) -> Result<Frame, SourceError> {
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

// The stages and the pipeline are private; what callers need of them is re-exported below.
mod align;
mod all_in_focus;
mod credibility;
mod focus_measure;
mod fusion;
mod image;
mod inpaint;
mod inspect;
mod joint_fit;
mod peak;
mod pipeline;
mod refine;
mod source;
mod stream;
#[cfg(test)]
mod test_rng;
mod textureless;
mod tv;

// Public modules: namespaces that callers name as such.
pub mod buffers;
pub mod luminance;
pub mod metrics;
pub mod optics;
pub mod simd;
#[doc(hidden)]
pub mod testing;

pub use align::{downscale, estimate_similarity, AlignParams, Similarity};
pub use all_in_focus::{grey_to_rgb, luma_with_chroma};
pub use focus_measure::{auto_radius, focus_measure, FocusMeasureParams, Operator, SampleGrid};
pub use fusion::ApertureWeights;
pub use image::{Frame, Luma, LumaCodes, Plane, RgbImage};
pub use inpaint::{EdgeAwareParams, InpaintParams, InpaintReport};
pub use inspect::{fit_curve, FocusSamples, BEYOND, IN_RANGE, NEARER};
pub use pipeline::{
    estimate_depth, estimate_depth_with_outputs, DepthParams, DepthResult, DualParams,
    EarlyOutputs, Method, NoProgress, PipelineError, Progress, Ready, WindowScale, DUAL_THRESHOLD,
    EDGE_RESPONSE_BUDGET, HELD_STEPS_BUDGET, IN_FLIGHT_BYTES, MIN_ALIGN_PX, THESIS_THRESHOLD,
    UNRELIABLE_WEIGHT,
};
pub use refine::MedianParams;
pub use source::{FrameSource, Hooked, LoadRequest, SourceError, Subset};
pub use textureless::{EdgeParams, EdgeReport};
pub use tv::{RofParams, RofReport};
