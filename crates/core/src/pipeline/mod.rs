//! The whole depth pipeline (docs/design.md#data-flow; the methods: #thesis, #dual) over a
//! [`FrameSource`], streaming: each frame is decoded once for the depth, frames are measured
//! in parallel with a bound on those in flight (`crate::stream`), and the per-pixel peak
//! state is updated in place in focus order, so memory is O(apertures × pixels), independent
//! of the number of focus steps.
//!
//! - [`params`]: every parameter and default;
//! - `frames`: the frames streamed once, normalised, measured in parallel, consumed in order;
//! - `thesis`: the thesis method, exactly;
//! - `dual`: the default method: its pass over the frames (`dual::pass`, a type that
//!   consumes each measured frame and finishes into the per-pixel state), the fit and the
//!   credibility, the textureless regions' edges (`edges`), the regularisation
//!   (`regularise`) at full or working resolution (`working`); a plain focus stack (one
//!   aperture) feeds its steps through `plain`.

mod dual;
mod edges;
mod frames;
pub mod params;
mod plain;
mod regularise;
mod thesis;
mod working;

use std::sync::Arc;

use crate::align::Similarity;
use crate::image::{Frame, Plane, RgbImage};
use crate::inpaint::InpaintReport;
use crate::inspect::{range_and_depth, FarLimit, FocusSamples};
use crate::optics::COC_APS_C_M;
use crate::source::{FrameSource, SourceError};
use crate::textureless::EdgeReport;
use crate::tv::{RofParams, RofReport};

pub use dual::MIN_ALIGN_PX;
pub use frames::IN_FLIGHT_BYTES;
pub use params::{
    DepthParams, DualParams, Method, WindowScale, DUAL_THRESHOLD, EDGE_RESPONSE_BUDGET,
    HELD_STEPS_BUDGET, THESIS_THRESHOLD, UNRELIABLE_WEIGHT,
};

/// Progress reporting (a terminal bar in the CLI, nothing in a library call).
pub trait Progress: Sync {
    /// A stage begins (`name`, e.g. "focus measure"), of `total` units of work (frames, or 1
    /// for a stage that reports no parts).
    fn stage(&self, _name: &str, _total: u64) {}
    /// `n` more units of the current stage are done.
    fn advance(&self, _n: u64) {}
    /// The current stage is done.
    fn finish_stage(&self) {}
}

/// Where the parts of the result that are final before the run ends go
/// ([`estimate_depth_with_outputs`]), so that a caller can start writing them out while the
/// rest is computed (the CLI writes its all-in-focus image, source frames, confidence and
/// initial map so).
pub trait EarlyOutputs: Sync {
    /// A part of the result, final (the same values the [`DepthResult`] will hold). Called on
    /// the pipeline's thread: copy what is kept, or keep the shared part ([`Ready`]).
    fn ready(&self, part: Ready<'_>);
}

/// Takes no early outputs.
struct NoEarlyOutputs;
impl EarlyOutputs for NoEarlyOutputs {
    fn ready(&self, _part: Ready<'_>) {}
}

/// What a run reports to: its progress and its early outputs (the pipeline's stages take it
/// as a [`Progress`], the stages with early outputs call [`Observers::ready`]).
pub(crate) struct Observers<'a> {
    progress: &'a dyn Progress,
    early: &'a dyn EarlyOutputs,
}

impl Observers<'_> {
    /// Hands `part` to the early outputs.
    pub(crate) fn ready(&self, part: Ready<'_>) {
        self.early.ready(part)
    }
}

impl Progress for Observers<'_> {
    fn stage(&self, name: &str, total: u64) {
        self.progress.stage(name, total)
    }
    fn advance(&self, n: u64) {
        self.progress.advance(n)
    }
    fn finish_stage(&self) {
        self.progress.finish_stage()
    }
}

/// Parts of the result handed to [`EarlyOutputs::ready`] as soon as they are final. The large
/// ones are shared, not copied: a receiver that keeps one (to write it while the run goes
/// on) drops it when done, and the result then takes it back without a copy (else, still
/// shared when the run ends, the result gets a copy, fresh pages on the way at large
/// frames; docs/performance.md#24mp).
#[derive(Clone, Debug)]
#[non_exhaustive]
pub enum Ready<'a> {
    /// After the focus pass: [`DepthResult::all_in_focus`] and
    /// [`DepthResult::source_frame`].
    AllInFocus {
        /// The all-in-focus image.
        image: Arc<RgbImage>,
        /// Its source frame per pixel, as [`DepthResult::source_frame`].
        source_frame: &'a [u32],
    },
    /// After the fit: [`DepthResult::credibility`].
    Credibility(Arc<Plane>),
    /// Once final (large frames: after the fit; else after the regularisation, the map being
    /// the one through its edge-aware median): [`DepthResult::initial`].
    Initial(Arc<Plane>),
}

/// The value of `shared` once its other holders are gone, else a copy of it.
pub(crate) fn unshare<T: Clone>(shared: Arc<T>) -> T {
    Arc::try_unwrap(shared).unwrap_or_else(|still| (*still).clone())
}

/// Reports nothing.
pub struct NoProgress;
impl Progress for NoProgress {}

/// Everything the pipeline computes.
#[derive(Clone, Debug)]
pub struct DepthResult {
    /// The frames' width, pixels; every map is this wide.
    pub width: usize,
    /// The frames' height, pixels.
    pub height: usize,
    /// Focus steps N of the stack.
    pub n_focus: usize,
    /// Apertures M of the stack.
    pub n_apertures: usize,
    /// μ_a per aperture (focus steps).
    pub aperture_peaks: Vec<Plane>,
    /// The measured map, focus steps: the thesis's fused map f
    /// (docs/design.md#thesis-fusion); the default method's fit (#fit), within the working
    /// resolution after the textureless pass and the edge-aware median, above it the fit
    /// alone.
    pub initial: Plane,
    /// Credibility c (focus steps, lower is better; docs/design.md#thesis-credibility,
    /// #credibility).
    pub credibility: Plane,
    /// c > T (docs/design.md#threshold): the pixels the fill gives a depth to.
    pub unreliable: Vec<bool>,
    /// After the fill (docs/design.md#thesis-inpainting, #fill), focus steps.
    pub inpainted: Plane,
    /// The final focus-index map d (docs/design.md#thesis-tv, #weighted-tv), focus steps.
    pub focus_index: Plane,
    /// Metres (docs/design.md#metres), when the focus distances are known; NaN where out of
    /// range.
    pub depth_m: Option<Plane>,
    /// Per pixel [`crate::inspect::IN_RANGE`], `NEARER` (than the nearest focus step) or
    /// `BEYOND` (the last step or the widest aperture's hyperfocal distance).
    pub range: Vec<u8>,
    /// The all-in-focus image (docs/design.md#thesis-all-in-focus, #all-in-focus).
    pub all_in_focus: RgbImage,
    /// The frame each all-in-focus pixel came from: k · n_apertures + a. (The dual method
    /// takes that frame's luma and the chroma of the same step's narrowest aperture.)
    pub source_frame: Vec<u32>,
    /// Per frame (k · n_apertures + a), the exposure factor its luma was scaled by to match
    /// frame (0, 0) (1 everywhere without luminance normalisation).
    pub exposure_factors: Vec<f32>,
    /// The weight of each aperture in the fusion (thesis eq. 27) or in the combined curve.
    pub aperture_weights: Vec<f32>,
    /// The focus × aperture surface of a grid of sample pixels.
    pub samples: FocusSamples,
    /// What the fill's solver did.
    pub inpaint_report: InpaintReport,
    /// What the TV solver did.
    pub rof_report: RofReport,
    /// The TV's parameters as run (λ from β, or as given).
    pub rof_params: RofParams,
    /// Per focus step, the similarity registering it to step 0 (when alignment ran).
    pub alignment: Option<Vec<Similarity>>,
    /// Largest displacement of an image corner by the registration, px; a focus step's
    /// frames are only warped when its own displacement reaches [`MIN_ALIGN_PX`].
    pub alignment_px: Option<f64>,
    /// Dual method: what the re-measurement of textureless regions' edges did
    /// (docs/design.md#textureless); `None` when it did not run.
    pub edges: Option<EdgeReport>,
    /// (stage, seconds).
    pub timings: Vec<(String, f64)>,
}

/// Pipeline failure: a frame could not be read, or the input is unusable.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// A frame could not be read (the source's error, with its cause).
    #[error(transparent)]
    Source(SourceError),
    /// The stack or the parameters cannot be used.
    #[error("{0}")]
    Invalid(String),
}

/// Runs the pipeline on `source`, reporting its stages to `progress`.
pub fn estimate_depth(
    source: &dyn FrameSource,
    params: &DepthParams,
    progress: &dyn Progress,
) -> Result<DepthResult, PipelineError> {
    estimate_depth_with_outputs(source, params, progress, &NoEarlyOutputs)
}

/// [`estimate_depth`], handing the parts of the result that are final before the run ends
/// to `early` as they are ([`Ready`]).
pub fn estimate_depth_with_outputs(
    source: &dyn FrameSource,
    params: &DepthParams,
    progress: &dyn Progress,
    early: &dyn EarlyOutputs,
) -> Result<DepthResult, PipelineError> {
    validate(source, params)?;
    let observers = Observers { progress, early };
    let result = match params.method {
        Method::Thesis => thesis::thesis_pipeline(source, params, progress),
        Method::Dual => dual::dual_pipeline(source, params, &observers),
    };
    // The frame buffers the stream recycled are not needed after it.
    crate::buffers::clear();
    result
}

fn validate(source: &dyn FrameSource, params: &DepthParams) -> Result<(), PipelineError> {
    let (w, h) = source.size();
    let (n, m) = (source.n_focus(), source.n_apertures());
    if n < 2 {
        return Err(PipelineError::Invalid(format!(
            "need at least 2 focus steps, got {n}"
        )));
    }
    if m < 1 || w == 0 || h == 0 {
        return Err(PipelineError::Invalid("empty stack".into()));
    }
    if params.dual.radius == Some(0) {
        return Err(PipelineError::Invalid(
            "the focus window radius must be at least 1".into(),
        ));
    }
    if params.focus.window % 2 == 0 || params.focus.mean_window % 2 == 0 {
        return Err(PipelineError::Invalid(
            "focus-measure windows must be odd".into(),
        ));
    }
    Ok(())
}

pub(crate) fn check_size(
    fr: &Frame,
    k: usize,
    a: usize,
    (w, h): (usize, usize),
) -> Result<(), PipelineError> {
    check_rows(fr, k, a, (w, h), h)
}

/// [`check_size`] for a frame of which only the first `rows` rows were asked for
/// ([`LoadRequest::rows`](crate::source::LoadRequest::rows)): as wide as the others, and
/// `rows` to `h` rows high.
pub(crate) fn check_rows(
    fr: &Frame,
    k: usize,
    a: usize,
    (w, h): (usize, usize),
    rows: usize,
) -> Result<(), PipelineError> {
    let (fw, fh) = fr.size();
    if fw != w || !(rows.min(h)..=h).contains(&fh) {
        let part = if rows < h {
            format!(" (its first {rows} rows at least)")
        } else {
            String::new()
        };
        return Err(PipelineError::Invalid(format!(
            "frame (focus {k}, aperture {a}) is {fw}x{fh}, expected {w}x{h}{part}"
        )));
    }
    Ok(())
}

/// Metres and the valid range (docs/design.md#metres): metres (NaN where out of range) when
/// the focus distances are known, and the range mask (from the focus index alone when they
/// are not).
pub(crate) fn metres(
    source: &dyn FrameSource,
    initial: &Plane,
    unreliable: &[bool],
    focus_index: &Plane,
) -> (Option<Plane>, Vec<u8>) {
    let n = source.n_focus();
    let dist = source.focus_distances_m().filter(|d| d.len() == n);
    let widest = source
        .f_numbers()
        .and_then(|f| f.iter().copied().filter(|v| *v > 0.0).reduce(f64::min));
    let far = match (source.focal_length_m(), widest) {
        (Some(f), Some(fn_)) if f > 0.0 => Some(FarLimit {
            focal_length_m: f,
            f_number: fn_,
            // Canon's APS-C circle of confusion, scaled to the sensor when its width is known.
            coc_m: source
                .sensor_width_m()
                .map_or(COC_APS_C_M, |sw| COC_APS_C_M * sw / 0.0223),
        }),
        _ => None,
    };
    let (range, depth) = range_and_depth(initial, focus_index, unreliable, n, dist.as_deref(), far);
    (depth, range)
}
