//! The depth-from-dual-bracketing algorithms on plain slices: no file I/O.
//!
//! Each stage of DESIGN.md §2 is a module named after it; [`pipeline::estimate_depth`]
//! runs them all over any [`source::FrameSource`].

pub mod align;
pub mod all_in_focus;
pub mod buffers;
pub mod credibility;
pub mod focus_measure;
pub mod fusion;
pub mod image;
pub mod inpaint;
pub mod inspect;
pub mod luminance;
pub mod metrics;
pub mod optics;
pub mod peak;
pub mod pipeline;
pub mod refine;
pub mod simd;
pub mod source;
pub mod stream;
#[cfg(test)]
mod test_rng;
pub mod textureless;
pub mod tv;

pub use pipeline::{
    estimate_depth, DepthParams, DepthResult, Method, NoProgress, PipelineError, Progress, Ready,
};
