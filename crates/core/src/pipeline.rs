//! The whole depth pipeline (DESIGN.md §2, steps 1–9) over a [`FrameSource`], streaming:
//! each frame is decoded once for the depth (a second, colour read of only the needed focus
//! steps composes the thesis's all-in-focus image), frames are measured in parallel with a
//! bound on those in flight ([`crate::stream`]), and the per-pixel peak state is updated in
//! place in focus order,
//! so memory is O(apertures × pixels), independent of the number of focus steps.

use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;

use crate::align::{
    downscale, downscale_codes, lens_model_scales, levels_for, AlignParams, Resampler, Similarity,
    StepRegistration,
};
use crate::all_in_focus::{compose_row, grey_to_rgb, AllInFocus};
use crate::buffers;
use crate::credibility::{aperture_spread, peak_contrast, unreliable_mask, weighted_peak_spread};
use crate::focus_measure::{
    auto_radius, focus_measure_of_codes_on_grid, focus_measure_on_grid, magnification_exponent,
    single_curve_scale, thesis_focus_measure, FocusMeasureParams, Operator, SampleGrid,
};
use crate::fusion::{add_row, fold_aperture_row, fuse, ApertureWeights};
use crate::image::{code_to_luma, Frame, LumaCodes, Plane, RgbImage};
use crate::inpaint::{
    edge_aware_fill, laplace_inpaint, EdgeAwareParams, InpaintParams, InpaintReport,
};
use crate::inspect::{range_and_depth, FarLimit, FocusSamples};
use crate::luminance::{mean_luma, normalisation_factor, scale_in_place};
use crate::optics::COC_APS_C_M;
use crate::peak::{CurveRow, CurveTracker, PeakTracker};
use crate::refine::{weighted_median, MedianParams};
use crate::source::{FrameSource, SourceError};
use crate::textureless::{
    apply as apply_edges, colour_response, frame_rows_read, grey_response, median, texture,
    wide_apertures, Band, EdgeParams, EdgeReport,
};
use crate::tv::{rof_chambolle, rof_weighted, RofParams, RofReport};

/// Which depth method to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Method {
    /// The thesis method exactly (DESIGN.md §2).
    Thesis,
    /// Beyond the thesis (DESIGN.md §3): one focus curve per pixel combining all apertures,
    /// a scalable focus operator and window, a windowed weighted Gaussian fit, a credibility
    /// from the fit's sharpness, and the all-in-focus image gathered in the same pass (luma
    /// of the aperture with the largest measure, chroma of the step's narrowest aperture);
    /// then textureless regions re-measured along their outline, the edge-aware median, the
    /// confidence-weighted edge-aware fill and the pixel-weighted TV.
    #[default]
    Dual,
}

impl Method {
    pub fn from_name(name: &str) -> Option<Method> {
        match name {
            "thesis" => Some(Method::Thesis),
            "dual" | "default" => Some(Method::Dual),
            _ => None,
        }
    }
}

/// Every parameter of the pipeline; `Default` is the thesis's choice.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthParams {
    pub method: Method,
    /// Step 1: scale each frame's luma to the reference frame's mean.
    pub normalise_luminance: bool,
    /// Step 2: window sizes.
    pub focus: FocusMeasureParams,
    /// Step 4: W_a.
    pub weights: ApertureWeights,
    /// Step 5: T, in focus steps.
    pub credibility_threshold: f32,
    /// Step 7: β (λ = 1/(2 β Σ W_a)).
    pub beta: f32,
    /// Step 7: τ, tolerance and iteration cap (λ comes from β unless `lambda` is set).
    pub tv_tau: f32,
    pub tv_tolerance: f32,
    pub tv_max_iterations: usize,
    pub lambda: Option<f32>,
    /// Step 6 solver.
    pub inpaint: InpaintParams,
    /// Frames measured but not yet consumed, at most (bounded memory: this many focus-measure
    /// planes in flight). Large frames have fewer (see [`IN_FLIGHT_BYTES`]).
    pub frames_in_flight: usize,
    /// Dual method: focus operator and window radius (`None` = [`auto_radius`]).
    pub operator: Operator,
    pub radius: Option<usize>,
    /// Dual method: the focus curves are followed per block of `stride` × `stride` pixels
    /// ([`SampleGrid`]: the block's mean response, windowed over whole blocks; `None` =
    /// [`SampleGrid::for_radius`]: every pixel up to a radius of 15, blocks of 2 × 2 from 16
    /// (12 MP's 19), of 3 × 3 from 24 (24 MP's 25). Each pixel takes its depth, credibility
    /// and source frame from its block; its colour is its own.
    pub measure_stride: Option<usize>,
    /// Dual method: register the focus steps against focus breathing.
    pub align: bool,
    /// Dual method: edge-aware fill, and the data confidence per unit of credibility.
    pub edge_aware: EdgeAwareParams,
    pub confidence_gain: f32,
    /// At most this many sample pixels keep their whole focus × aperture surface (for the
    /// report); 0 keeps none.
    pub inspect_samples: usize,
    /// Refine the peak by a Gaussian fit (thesis: the 3-point rule; dual: the weighted
    /// window); off, the depth is the argmax k* (thesis chapter 4's "fit off" experiment).
    pub gaussian_fit: bool,
    /// Dual method: the confidence-weighted edge-aware fill; off, the thesis's Laplace fill.
    pub edge_aware_fill: bool,
    /// Dual method: frames above this many megapixels are regularised (median, fill, TV) at
    /// the largest working resolution within it, then resampled to full size; 0 = never.
    pub max_regularise_mp: f64,
    /// Dual method: the measured depth through the edge-aware weighted median
    /// ([`crate::refine`]) before the fill, against halos at occluding edges.
    pub edge_median: bool,
    /// Dual method: the TV fidelity weighted per pixel by the data confidence (Chambolle–Pock);
    /// off, the thesis's constant weight (Chambolle's projection).
    pub weighted_rof: bool,
    /// Dual method with fewer than three apertures: a pixel whose all-in-focus texture (the
    /// windowed colour modified Laplacian) is below this share of the image's median is
    /// unreliable; 0 = off.
    pub texture_floor: f32,
    /// Dual method: measure the edges of textureless regions again, colour-guided, from the
    /// widest apertures ([`crate::textureless`]), so that they are filled from their own
    /// outline rather than from their neighbours.
    pub region_edges: bool,
    /// Dual method, frames within `max_regularise_mp`: the widest apertures' responses
    /// [`region_edges`] reads are made in the focus pass and kept (one plane per focus step)
    /// when they take at most this many bytes; beyond it (and at larger frames) those frames
    /// are decoded again after the pass. 0 = always.
    pub edge_response_budget: usize,
    /// Dual method with several apertures: a focus step's frames (its lumas and its colour)
    /// are held after the step, for up to four steps within this many bytes, so that the
    /// all-in-focus colour of a pixel whose curve peaks again meanwhile is gathered once,
    /// not at every new peak. 0 gathers at every step.
    pub held_steps_budget: usize,
}

/// Fidelity weight of an inpainted pixel in the weighted ROF (a measured pixel's is ~1).
pub const UNRELIABLE_WEIGHT: f32 = 0.1;

/// The thesis's credibility threshold T (focus steps of aperture spread, DESIGN.md §2).
pub const THESIS_THRESHOLD: f32 = 1.0;
/// The dual method's credibility threshold (focus steps of its credibility: the
/// contrast-weighted spread of the apertures' peaks, or the fit width over contrast).
pub const DUAL_THRESHOLD: f32 = 2.5;

impl Default for DepthParams {
    fn default() -> Self {
        DepthParams {
            method: Method::Dual,
            normalise_luminance: true,
            focus: FocusMeasureParams::default(),
            weights: ApertureWeights::Thesis,
            credibility_threshold: DUAL_THRESHOLD,
            beta: 1.0,
            tv_tau: 0.25,
            tv_tolerance: 1e-3,
            tv_max_iterations: 1000,
            lambda: None,
            inpaint: InpaintParams::default(),
            frames_in_flight: 2 * rayon::current_num_threads().max(1),
            operator: Operator::Tenengrad,
            radius: None,
            measure_stride: None,
            align: true,
            edge_aware: EdgeAwareParams::default(),
            confidence_gain: 1.0,
            inspect_samples: 2500,
            gaussian_fit: true,
            edge_aware_fill: true,
            weighted_rof: true,
            edge_median: true,
            max_regularise_mp: 1.5,
            region_edges: true,
            edge_response_budget: EDGE_RESPONSE_BUDGET,
            held_steps_budget: HELD_STEPS_BUDGET,
            texture_floor: 0.1,
        }
    }
}

impl DepthParams {
    /// The thesis method with all of its own defaults (DESIGN.md §2).
    pub fn thesis() -> Self {
        DepthParams {
            method: Method::Thesis,
            credibility_threshold: THESIS_THRESHOLD,
            ..DepthParams::default()
        }
    }

    /// The ROF parameters for `n_apertures`.
    pub fn rof(&self, n_apertures: usize) -> RofParams {
        let w = self.weights.weights(n_apertures);
        let mut p = RofParams::thesis(self.beta, &w);
        if let Some(l) = self.lambda {
            p.lambda = l;
        }
        p.tau = self.tv_tau;
        p.tolerance = self.tv_tolerance;
        p.max_iterations = self.tv_max_iterations;
        p
    }
}

/// Progress reporting (a terminal bar in the CLI, nothing in a library call).
pub trait Progress: Sync {
    fn stage(&self, _name: &str, _total: u64) {}
    fn advance(&self, _n: u64) {}
    fn finish_stage(&self) {}
    /// A part of the result that is final before the run ends (the same values the
    /// [`DepthResult`] will hold), so that a caller can start writing it out while the rest
    /// is computed. Called on the pipeline's thread: copy what is kept.
    fn ready(&self, _part: Ready<'_>) {}
}

/// Parts of the result handed to [`Progress::ready`] as soon as they are final. The large
/// ones are shared, not copied: a receiver that keeps one (to write it while the run goes
/// on) drops it when done, and the result then takes it back without a copy (else, still
/// shared when the run ends, the result gets a copy: at 24 MP these copies were 168 MB of
/// fresh pages on the way).
#[derive(Clone, Debug)]
#[non_exhaustive]
pub enum Ready<'a> {
    /// After the focus pass: [`DepthResult::all_in_focus`] and
    /// [`DepthResult::source_frame`].
    AllInFocus {
        image: Arc<RgbImage>,
        source_frame: &'a [u32],
    },
    /// After the fit: [`DepthResult::credibility`].
    Credibility(Arc<Plane>),
    /// Once final (large frames: after the fit; else after the regularisation's median):
    /// [`DepthResult::initial`].
    Initial(Arc<Plane>),
}

/// The value of `shared` once its other holders are gone, else a copy of it.
fn unshare<T: Clone>(shared: Arc<T>) -> T {
    Arc::try_unwrap(shared).unwrap_or_else(|still| (*still).clone())
}

/// Reports nothing.
pub struct NoProgress;
impl Progress for NoProgress {}

/// Everything the pipeline computes.
#[derive(Clone, Debug)]
pub struct DepthResult {
    pub width: usize,
    pub height: usize,
    pub n_focus: usize,
    pub n_apertures: usize,
    /// μ_a per aperture (focus steps).
    pub aperture_peaks: Vec<Plane>,
    /// Step 4: fused initial map f (the dual method: the fit through the edge-aware median).
    pub initial: Plane,
    /// Step 5: credibility c (focus steps, lower is better).
    pub credibility: Plane,
    /// Step 5: c > T.
    pub unreliable: Vec<bool>,
    /// Step 6.
    pub inpainted: Plane,
    /// Step 7: the final focus-index map d.
    pub focus_index: Plane,
    /// Step 9: metres, when the focus distances are known; NaN where out of range.
    pub depth_m: Option<Plane>,
    /// Per pixel [`crate::inspect::IN_RANGE`], `NEARER` (than the nearest focus step) or
    /// `BEYOND` (the last step or the widest aperture's hyperfocal distance).
    pub range: Vec<u8>,
    /// Step 8.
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
    pub inpaint_report: InpaintReport,
    pub rof_report: RofReport,
    pub rof_params: RofParams,
    /// Per focus step, the similarity registering it to step 0 (when alignment ran).
    pub alignment: Option<Vec<Similarity>>,
    /// Largest displacement of an image corner by the registration, px; a focus step's
    /// frames are only warped when its own displacement reaches [`MIN_ALIGN_PX`].
    pub alignment_px: Option<f64>,
    /// Dual method: what the re-measurement of textureless regions' edges did
    /// ([`crate::textureless`]); `None` when it did not run.
    pub edges: Option<EdgeReport>,
    /// (stage, seconds).
    pub timings: Vec<(String, f64)>,
}

/// Pipeline failure: a frame could not be read, or the input is unusable.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("{0}")]
    Source(SourceError),
    #[error("{0}")]
    Invalid(String),
}

/// Runs the pipeline on `source`.
pub fn estimate_depth(
    source: &dyn FrameSource,
    params: &DepthParams,
    progress: &dyn Progress,
) -> Result<DepthResult, PipelineError> {
    validate(source, params)?;
    let result = match params.method {
        Method::Thesis => thesis_pipeline(source, params, progress),
        Method::Dual => dual_pipeline(source, params, progress),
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
    if params.focus.window % 2 == 0 || params.focus.mean_window % 2 == 0 {
        return Err(PipelineError::Invalid(
            "focus-measure windows must be odd".into(),
        ));
    }
    Ok(())
}

fn check_size(fr: &Frame, k: usize, a: usize, (w, h): (usize, usize)) -> Result<(), PipelineError> {
    check_rows(fr, k, a, (w, h), h)
}

/// [`check_size`] for a frame of which only the first `rows` rows were asked for
/// ([`FrameSource::load_rows`]): as wide as the others, and `rows` to `h` rows high.
fn check_rows(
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

/// Streams every frame once in focus-major order ([`frame_order`]): the reference frame
/// (0, 0) first (its mean luma normalises the others), then the rest measured in parallel by
/// `map` and handed to `consume` strictly in order ([`crate::stream::for_each_ordered`]),
/// with at most `frames_in_flight` frames measured but not yet consumed ([`in_flight`]).
/// With `coded`, frames are loaded by [`FrameSource::load_coded`] and their codes left
/// unscaled: `map` gets the factor they are to be scaled by. Returns the per-frame
/// normalisation factors.
#[allow(clippy::too_many_arguments)]
fn stream_frames<T: Send>(
    source: &dyn FrameSource,
    params: &DepthParams,
    coded: bool,
    want_rgb: &(dyn Fn(usize, usize) -> bool + Sync),
    narrowest_first: bool,
    progress: &dyn Progress,
    map: impl Fn(usize, usize, Frame, f32) -> T + Sync,
    mut consume: impl FnMut(usize, usize, T) + Send,
) -> Result<Vec<f32>, PipelineError> {
    let size = source.size();
    let (n, m) = (source.n_focus(), source.n_apertures());
    let mut factors = vec![1f32; n * m];
    let normalise = |mut fr: Frame, reference_mean: Option<f64>| -> (Frame, f32, f64) {
        // The decoder's sum where it kept one (the plane is scaled next: it would be stale).
        let mean = fr.luma_mean.take().unwrap_or_else(|| match &fr.codes {
            Some(c) => c.mean(),
            None => mean_luma(&fr.luma.data),
        });
        let factor = match (params.normalise_luminance, reference_mean) {
            (true, Some(r)) => normalisation_factor(r, mean),
            _ => 1.0,
        };
        // Codes stay as they are: their consumer scales the luma by the factor `map` is given.
        if fr.codes.is_none() {
            scale_in_place(&mut fr.luma.data, factor);
        }
        (fr, factor, mean)
    };
    let load = |k: usize, a: usize| {
        if coded {
            source.load_coded(k, a, want_rgb(k, a))
        } else {
            source.load(k, a, want_rgb(k, a))
        }
        .map_err(PipelineError::Source)
    };
    let order = frame_order(n, m, narrowest_first);
    let order = &order[1..];
    // The reference frame is measured while the next frame decodes (its decoding does not
    // need the reference's mean, only its normalisation does): at 24 MP one core was
    // otherwise idle for a frame's decoding at the start.
    let (first, next) = rayon::join(
        || -> Result<_, PipelineError> {
            let first = load(0, 0)?;
            check_size(&first, 0, 0, size)?;
            let (first, _, reference_mean) = normalise(first, None);
            Ok((map(0, 0, first, 1.0), reference_mean))
        },
        || order.first().map(|&(k, a)| load(k, a)),
    );
    let (first, reference_mean) = first?;
    consume(0, 0, first);
    progress.advance(1);
    let next = std::sync::Mutex::new(next);
    crate::stream::for_each_ordered(
        order.len(),
        in_flight(params.frames_in_flight, size),
        |i| {
            let (k, a) = order[i];
            let prefetched = if i == 0 {
                next.lock().unwrap_or_else(|e| e.into_inner()).take()
            } else {
                None
            };
            let fr = match prefetched {
                Some(fr) => fr?,
                None => load(k, a)?,
            };
            check_size(&fr, k, a, size)?;
            let (fr, factor, _) = normalise(fr, Some(reference_mean));
            Ok((map(k, a, fr, factor), factor))
        },
        |i, (value, factor)| {
            let (k, a) = order[i];
            factors[k * m + a] = factor;
            consume(k, a, value);
            progress.advance(1);
            Ok(())
        },
    )?;
    Ok(factors)
}

/// What the frames measured but not yet consumed may hold in all (a frame: its focus
/// measure and its colour, 7 bytes a pixel), unless that is fewer frames than threads.
pub const IN_FLIGHT_BYTES: usize = 256 << 20;

/// Frames of `size` measured but not yet consumed, at most: `frames_in_flight`, fewer where
/// they would hold more than [`IN_FLIGHT_BYTES`], and not fewer than the threads (each
/// decodes one). At 24 MP, 2 on 2 cores instead of 4, which in 3 + 3 runs alternating took
/// the peak from 2520–2591 MB to 2385 MB, and the CPU time from 16.4–16.8 s to 15.9–16.0 s.
fn in_flight(frames_in_flight: usize, (w, h): (usize, usize)) -> usize {
    let frame_bytes = (w * h).saturating_mul(7).max(1);
    let threads = rayon::current_num_threads().max(1);
    frames_in_flight.min((IN_FLIGHT_BYTES / frame_bytes).max(threads))
}

/// The order frames are streamed in: focus-major, (0, 0) first; with `narrowest_first`
/// every later step starts with its narrowest aperture (m − 1), so that step's registration
/// is known before its other apertures arrive.
fn frame_order(n: usize, m: usize, narrowest_first: bool) -> Vec<(usize, usize)> {
    (0..n)
        .flat_map(|k| {
            let apertures: Vec<usize> = if narrowest_first && k > 0 && m > 1 {
                std::iter::once(m - 1).chain(0..m - 1).collect()
            } else {
                (0..m).collect()
            };
            apertures.into_iter().map(move |a| (k, a))
        })
        .collect()
}

/// Steps 5–7 and 9, shared by the methods: unreliable mask → Laplace inpainting → ROF → metres.
struct Regularised {
    inpainted: Plane,
    focus_index: Plane,
    inpaint_report: InpaintReport,
    rof_report: RofReport,
    rof_params: RofParams,
}

/// How the unreliable pixels are filled.
enum Fill<'a> {
    /// Thesis: harmonic (Laplace) fill of the unreliable set.
    Laplace,
    /// Confidence-weighted and edge-aware, guided by the all-in-focus image.
    EdgeAware {
        confidence: &'a [f32],
        guide: &'a RgbImage,
    },
}

fn regularise(
    initial: &Plane,
    unreliable: &[bool],
    fill: Fill,
    rof_params: RofParams,
    rof_weights: Option<&[f32]>,
    params: &DepthParams,
    progress: &dyn Progress,
    timings: &mut Vec<(String, f64)>,
) -> Regularised {
    let t = Instant::now();
    progress.stage("inpainting", 1);
    let (inpainted, inpaint_report) = match fill {
        Fill::Laplace => laplace_inpaint(initial, unreliable, &params.inpaint),
        Fill::EdgeAware { confidence, guide } => {
            edge_aware_fill(initial, confidence, guide, &params.edge_aware)
        }
    };
    progress.finish_stage();
    timings.push(("inpainting".to_string(), t.elapsed().as_secs_f64()));
    let t = Instant::now();
    progress.stage("TV regularisation", 1);
    let (focus_index, rof_report) = match rof_weights {
        Some(c) => rof_weighted(&inpainted, c, &rof_params),
        None => rof_chambolle(&inpainted, &rof_params),
    };
    progress.finish_stage();
    timings.push(("TV (ROF)".to_string(), t.elapsed().as_secs_f64()));
    Regularised {
        inpainted,
        focus_index,
        inpaint_report,
        rof_report,
        rof_params,
    }
}

/// Step 9 and the valid range: metres (NaN where out of range) when the focus distances are
/// known, and the range mask (from the focus index alone when they are not).
fn metres(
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

/// The thesis method, exactly (DESIGN.md §2).
fn thesis_pipeline(
    source: &dyn FrameSource,
    params: &DepthParams,
    progress: &dyn Progress,
) -> Result<DepthResult, PipelineError> {
    let (w, h) = source.size();
    let (n, m) = (source.n_focus(), source.n_apertures());
    let mut timings = Vec::new();
    let t0 = Instant::now();

    // Steps 1–3, streaming.
    progress.stage("focus measure", (n * m) as u64);
    let mut trackers: Vec<PeakTracker> = (0..m).map(|_| PeakTracker::new(w, h)).collect();
    let mut samples = FocusSamples::new(w, h, n, m, params.inspect_samples);
    let factors = stream_frames(
        source,
        params,
        false,
        &|_, _| false,
        false,
        progress,
        |_, _, fr, _| thesis_focus_measure(&fr.luma, &params.focus),
        |k, a, f| {
            samples.record(k, a, &f);
            trackers[a].update_parallel(&f);
            buffers::give_f32(f.data);
        },
    )?;
    progress.finish_stage();
    timings.push((
        "focus measure + peaks".to_string(),
        t0.elapsed().as_secs_f64(),
    ));

    // Steps 3–5.
    let t = Instant::now();
    let aperture_peaks: Vec<Plane> = trackers
        .par_iter()
        .map(|t| {
            if params.gaussian_fit {
                t.gaussian_means()
            } else {
                Plane::from_vec(w, h, t.best_k.iter().map(|&k| k as f32).collect())
            }
        })
        .collect();
    drop(trackers);
    let weights = params.weights.weights(m);
    let initial = fuse(&aperture_peaks, &weights);
    let credibility = aperture_spread(&aperture_peaks);
    let unreliable = unreliable_mask(&credibility, params.credibility_threshold);
    timings.push((
        "fusion + credibility".to_string(),
        t.elapsed().as_secs_f64(),
    ));

    // Steps 6–7.
    let reg = regularise(
        &initial,
        &unreliable,
        Fill::Laplace,
        params.rof(m),
        None,
        params,
        progress,
        &mut timings,
    );

    // Step 8: read the colour of the needed focus steps only.
    let t = Instant::now();
    let mut aif = AllInFocus::new(&reg.focus_index, n);
    let steps = aif.needed_steps(n);
    progress.stage("all-in-focus", (steps.len() * m) as u64);
    for &k in &steps {
        let frames: Vec<Result<(Plane, RgbImage), PipelineError>> = (0..m)
            .into_par_iter()
            .map(|a| {
                let fr = source.load(k, a, true).map_err(PipelineError::Source)?;
                check_size(&fr, k, a, (w, h))?;
                let rgb = fr.rgb.clone().unwrap_or_else(|| grey_to_rgb(&fr.luma));
                let mut y = fr.luma;
                scale_in_place(&mut y.data, factors[k * m + a]);
                Ok((thesis_focus_measure(&y, &params.focus), rgb))
            })
            .collect();
        for (a, r) in frames.into_iter().enumerate() {
            let (f, rgb) = r?;
            aif.offer(k, (k * m + a) as u32, &f, &rgb);
            progress.advance(1);
        }
    }
    progress.finish_stage();
    timings.push(("all-in-focus".to_string(), t.elapsed().as_secs_f64()));

    let (depth_m, range) = metres(source, &initial, &unreliable, &reg.focus_index);
    Ok(DepthResult {
        width: w,
        height: h,
        n_focus: n,
        n_apertures: m,
        aperture_peaks,
        initial,
        credibility,
        unreliable,
        inpainted: reg.inpainted,
        focus_index: reg.focus_index,
        depth_m,
        range,
        all_in_focus: aif.image,
        source_frame: aif.source,
        exposure_factors: factors,
        aperture_weights: weights,
        samples,
        inpaint_report: reg.inpaint_report,
        rof_report: reg.rof_report,
        rof_params: reg.rof_params,
        alignment: None,
        alignment_px: None,
        edges: None,
        timings,
    })
}

/// Registration runs on frames halved until at most this wide: LK's ~0.02 px precision there
/// is ~1e-4 in scale, well inside the 0.05 % target, at a fraction of the cost.
const ALIGN_MAX_WIDTH: usize = 400;

/// Below this corner displacement (px) a focus step's frames are left as they are.
pub const MIN_ALIGN_PX: f64 = 0.5;

/// Steps 5–7 of the dual method on one resolution: the edge-aware median of the measured
/// depth (where `confidence` > 0), the confidence-weighted edge-aware fill, and the
/// (pixel-weighted) ROF. Returns the refined measured map and the regularised maps.
#[allow(clippy::too_many_arguments)]
fn dual_regularise(
    initial: Plane,
    confidence: &[f32],
    aif: &RgbImage,
    radius: usize,
    rof: RofParams,
    params: &DepthParams,
    progress: &dyn Progress,
    timings: &mut Vec<(String, f64)>,
) -> (Plane, Regularised) {
    let unreliable: Vec<bool> = confidence.iter().map(|&c| !(c > 0.0)).collect();
    // The halo of every occluding edge out, before anything spreads it.
    let initial = if params.edge_median {
        let t = Instant::now();
        let reliable: Vec<bool> = unreliable.iter().map(|&u| !u).collect();
        let refined = weighted_median(
            &initial,
            &reliable,
            aif,
            &MedianParams::for_focus_radius(radius),
        );
        timings.push(("edge-aware median".to_string(), t.elapsed().as_secs_f64()));
        refined
    } else {
        initial
    };
    // Pixel weights of the TV fidelity (thesis eq. 29–31): the data confidence relative to
    // its median over the measured pixels, within [1/4, 4]; the inpainted pixels get
    // UNRELIABLE_WEIGHT, so TV mostly decides them.
    let rof_weights: Option<Vec<f32>> = params.weighted_rof.then(|| {
        let mut measured: Vec<f32> = confidence.iter().copied().filter(|&c| c > 0.0).collect();
        let median = median(&mut measured).unwrap_or(1.0);
        confidence
            .iter()
            .map(|&c| {
                if c > 0.0 {
                    (c / median).clamp(0.25, 4.0)
                } else {
                    UNRELIABLE_WEIGHT
                }
            })
            .collect()
    });
    let fill = if params.edge_aware_fill {
        Fill::EdgeAware {
            confidence,
            guide: aif,
        }
    } else {
        Fill::Laplace
    };
    let reg = regularise(
        &initial,
        &unreliable,
        fill,
        rof,
        rof_weights.as_deref(),
        params,
        progress,
        timings,
    );
    (initial, reg)
}

/// The integer factor that brings a `w`×`h` frame to at most `max_mp` megapixels (1 when
/// it already is, or when `max_mp` is not positive).
pub fn working_factor(w: usize, h: usize, max_mp: f64) -> usize {
    if !(max_mp > 0.0) {
        return 1;
    }
    let mut f = 1usize;
    while ((w.div_ceil(f) * h.div_ceil(f)) as f64) > max_mp * 1e6 {
        f += 1;
    }
    f
}

/// The dual method's inputs averaged over `factor`×`factor` blocks (partial at the right and
/// bottom): the measured depth weighted by confidence, the confidence itself (its block mean
/// where at least half the block was measured, else 0: the block is filled), and the colour.
struct Downsampled {
    initial: Plane,
    confidence: Vec<f32>,
    guide: RgbImage,
}

impl Downsampled {
    fn new(initial: &Plane, confidence: &[f32], aif: &RgbImage, factor: usize) -> Self {
        let (w, h) = (initial.width, initial.height);
        let (lw, lh) = (w.div_ceil(factor), h.div_ceil(factor));
        let cells: Vec<(f32, f32, [u8; 3])> = (0..lw * lh)
            .into_par_iter()
            .map(|c| {
                let (bx, by) = (c % lw, c / lw);
                let (x0, y0) = (bx * factor, by * factor);
                let (x1, y1) = ((x0 + factor).min(w), (y0 + factor).min(h));
                let (mut wsum, mut vsum, mut measured, mut all) = (0f64, 0f64, 0usize, 0usize);
                let (mut plain, mut rgb) = (0f64, [0u64; 3]);
                for y in y0..y1 {
                    for x in x0..x1 {
                        let i = y * w + x;
                        let cf = confidence[i] as f64;
                        if cf > 0.0 {
                            wsum += cf;
                            vsum += cf * initial.data[i] as f64;
                            measured += 1;
                        }
                        plain += initial.data[i] as f64;
                        all += 1;
                        for k in 0..3 {
                            rgb[k] += aif.data[3 * i + k] as u64;
                        }
                    }
                }
                let colour = rgb.map(|v| ((v + all as u64 / 2) / all as u64) as u8);
                if 2 * measured >= all && wsum > 0.0 {
                    ((vsum / wsum) as f32, (wsum / all as f64) as f32, colour)
                } else {
                    ((plain / all as f64) as f32, 0.0, colour)
                }
            })
            .collect();
        let mut guide = RgbImage::new(lw, lh);
        for (i, c) in cells.iter().enumerate() {
            guide.data[3 * i..3 * i + 3].copy_from_slice(&c.2);
        }
        Downsampled {
            initial: Plane::from_vec(lw, lh, cells.iter().map(|c| c.0).collect()),
            confidence: cells.iter().map(|c| c.1).collect(),
            guide,
        }
    }
}

/// `low` resampled bilinearly to `w`×`h` from `factor`×`factor` blocks, block centres aligned (the inverse of the block
/// averaging of [`Downsampled`]), borders clamped: per output pixel
/// a = r0[x0] + (r0[x1] − r0[x0])·tx, b likewise on r1, a + (b − a)·ty. Each low row's
/// horizontal taps are computed once, for the `factor` or so output rows that read it (they
/// were a gather per pixel and row: 0.2 s of CPU for the two planes of a 24 MP run), and each
/// output row is then one blend of two such rows, the same operations, so the same bits as
/// the per-pixel version the tests compare it with (`upsample_bilinear_plain`).
fn upsample_bilinear(low: &Plane, factor: usize, w: usize, h: usize) -> Plane {
    let (lw, lh) = (low.width, low.height);
    let xs: Vec<_> = (0..w).map(|x| upsample_tap(x, factor, lw)).collect();
    // The low rows' horizontal taps, w wide each.
    let mut wide = buffers::take_f32(w * lh);
    wide.par_chunks_mut(w.max(1))
        .zip(low.data.par_chunks(lw.max(1)))
        .for_each(|(out, r)| {
            for (o, &(x0, x1, tx)) in out.iter_mut().zip(&xs) {
                *o = r[x0] + (r[x1] - r[x0]) * tx;
            }
        });
    // Every pixel is written: a pooled buffer will do.
    let mut out = buffers::take_f32(w * h);
    out.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            let (y0, y1, ty) = upsample_tap(y, factor, lh);
            let (a, b) = (&wide[y0 * w..(y0 + 1) * w], &wide[y1 * w..(y1 + 1) * w]);
            for ((o, &a), &b) in row.iter_mut().zip(a).zip(b) {
                *o = a + (b - a) * ty;
            }
        });
    buffers::give_f32(wide);
    Plane::from_vec(w, h, out)
}

/// Output coordinate `o` of [`upsample_bilinear`] in a low axis of `n` blocks of `factor`:
/// its two blocks and the weight of the second. Block b covers full pixels b·f .. (b+1)·f;
/// its centre is at (b + ½)·f.
fn upsample_tap(o: usize, factor: usize, n: usize) -> (usize, usize, f32) {
    let v = ((o as f64 + 0.5) / factor as f64 - 0.5).clamp(0.0, (n - 1) as f64);
    let i0 = v.floor() as usize;
    (i0, (i0 + 1).min(n - 1), (v - i0 as f64) as f32)
}

/// [`upsample_bilinear`] one output pixel at a time, its taps gathered from the low rows.
#[cfg(test)]
fn upsample_bilinear_plain(low: &Plane, factor: usize, w: usize, h: usize) -> Plane {
    let (lw, lh) = (low.width, low.height);
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        let (y0, y1, ty) = upsample_tap(y, factor, lh);
        let (r0, r1) = (&low.data[y0 * lw..][..lw], &low.data[y1 * lw..][..lw]);
        for x in 0..w {
            let (x0, x1, tx) = upsample_tap(x, factor, lw);
            let a = r0[x0] + (r0[x1] - r0[x0]) * tx;
            let b = r1[x0] + (r1[x1] - r1[x0]) * tx;
            out[y * w + x] = a + (b - a) * ty;
        }
    }
    Plane::from_vec(w, h, out)
}

/// The maps [`region_edges`] works on: the measured depth and its confidence on the working
/// grid (`factor`× smaller than the frames), the all-in-focus guide of that grid and the
/// focus window radius there.
struct Grid<'a> {
    initial: &'a mut [f32],
    confidence: &'a mut [f32],
    guide: &'a RgbImage,
    factor: usize,
    radius: usize,
}

/// Per focus step, the sum of its wide apertures' colour responses
/// ([`crate::textureless::colour_response`]), added in the order of `wide` whatever order
/// the step's frames come in, so that the sum is the same bit for bit whether the focus pass
/// made the responses or [`region_edges`] decoded the frames again. (The band's colour-guided
/// means and the step's warp are linear: the means of the sum are the sum of the means.)
struct StepResponses {
    wide: Vec<usize>,
    pending: Vec<Option<Plane>>,
}

impl StepResponses {
    fn new(wide: Vec<usize>) -> Self {
        let pending = wide.iter().map(|_| None).collect();
        StepResponses { wide, pending }
    }

    /// Takes aperture `a`'s response in the current step; the step's sum once every wide
    /// aperture of it is in.
    fn push(&mut self, a: usize, response: Plane) -> Option<Plane> {
        let j = self
            .wide
            .iter()
            .position(|&w| w == a)
            .expect("a wide aperture's response");
        self.pending[j] = Some(response);
        if self.pending.iter().any(Option::is_none) {
            return None;
        }
        let mut planes = self.pending.iter_mut().filter_map(Option::take);
        let mut sum = planes.next()?;
        for p in planes {
            sum.data
                .par_chunks_mut(1 << 14)
                .zip(p.data.par_chunks(1 << 14))
                .for_each(|(s, v)| s.iter_mut().zip(v).for_each(|(s, v)| *s += v));
            buffers::give_f32(p.data);
        }
        Some(sum)
    }
}

/// A frame's colour response as [`region_edges`] sums it: of its colour at its exposure
/// factor `gain`, or (a source without colour) of its luma, already scaled by that factor.
fn edge_response(fr: &Frame, height: usize, gain: f32, factor: usize, rows: &[bool]) -> Plane {
    match &fr.rgb {
        Some(rgb) => colour_response(rgb, height, gain, factor, rows),
        None => grey_response(&fr.luma, height, 1.0, factor, rows),
    }
}

/// Kept responses at most this many bytes by default (one plane per focus step: 47 MB for
/// 34 steps of 720×480). At 1440×960 the 188 MB they would take, fresh pages each, cost
/// more than decoding the frames again (34 × 1 steps: 2.33 → 2.53 s, same sitting).
pub const EDGE_RESPONSE_BUDGET: usize = 64 << 20;

/// Default [`DepthParams::held_steps_budget`]: at 720 × 480 with ten apertures a step counts
/// 13.5 MB, so one step is held (340 frames: CPU −3 to −6 %; two or four steps gathered no
/// faster, with the lumas still planes then, and peaked 13 or 38 MB higher).
pub const HELD_STEPS_BUDGET: usize = 24 << 20;

/// The re-measurement of textureless regions' edges ([`crate::textureless`]): selects the
/// band and rewrites the band's data in place from each focus step's summed colour response
/// of the widest apertures ([`StepResponses`]), warped by the step's registration as in the
/// focus pass. `responses`: those sums, made in the focus pass; `None`: the widest apertures'
/// colour frames are streamed once more for them. Returns `None` when there is nothing to
/// measure (no unreliable region).
#[allow(clippy::too_many_arguments)]
fn region_edges(
    source: &dyn FrameSource,
    params: &DepthParams,
    grid: Grid,
    step_warps: &[Option<Similarity>],
    exposure_factors: &[f32],
    responses: Option<Vec<Plane>>,
    progress: &dyn Progress,
    timings: &mut Vec<(String, f64)>,
) -> Result<Option<EdgeReport>, PipelineError> {
    let t = Instant::now();
    let (w, h) = source.size();
    let (n, m) = (source.n_focus(), source.n_apertures());
    let (lw, lh) = (grid.guide.width, grid.guide.height);
    let edge_params = EdgeParams::for_focus_radius(grid.radius);
    let band = Band::select(grid.confidence, grid.guide, &edge_params);
    if band.is_empty() {
        return Ok(None);
    }
    let f_numbers = source.f_numbers();
    let wide = wide_apertures(f_numbers.as_deref(), m, &edge_params);
    let samplers: Vec<Option<Resampler>> = (0..n)
        .map(|k| {
            step_warps
                .get(k)
                .copied()
                .flatten()
                .map(|s| Resampler::new(lw, lh, &s.scaled(grid.factor as f64)))
        })
        .collect();
    let band_rows = band.rows();
    // Per band pixel, its curve over the focus steps.
    let mut curves = vec![0f32; band.len() * n];
    let mut measure_step = |k: usize, response: Plane| {
        let response = match &samplers[k] {
            Some(sm) => {
                let mut warped = vec![0f32; lw * lh];
                warped
                    .par_chunks_mut(lw)
                    .enumerate()
                    .filter(|(y, _)| band_rows[*y])
                    .for_each_init(Vec::new, |scratch, (y, row)| {
                        sm.row(&response, y, scratch, row)
                    });
                buffers::give_f32(response.data);
                Plane::from_vec(lw, lh, warped)
            }
            None => response,
        };
        for (curve, v) in curves.chunks_mut(n).zip(band.guided_means(&response)) {
            curve[k] = v;
        }
        buffers::give_f32(response.data);
    };
    match responses {
        Some(responses) => {
            assert_eq!(responses.len(), n, "one response per focus step");
            progress.stage("textureless edges", n as u64);
            for (k, response) in responses.into_iter().enumerate() {
                measure_step(k, response);
                progress.advance(1);
            }
        }
        None => {
            let frames: Vec<(usize, usize)> = (0..n)
                .flat_map(|k| wide.iter().map(move |&a| (k, a)))
                .collect();
            // Per step, the grid rows of the frame the band's windows read.
            let source_rows: Vec<Vec<bool>> = samplers
                .iter()
                .map(|sm| match sm {
                    Some(sm) => {
                        let mut rows = vec![false; lh];
                        for y in (0..lh).filter(|&y| band_rows[y]) {
                            let (y0, y1) = sm.source_rows(y);
                            rows[y0] = true;
                            rows[y1] = true;
                        }
                        rows
                    }
                    None => band_rows.to_vec(),
                })
                .collect();
            progress.stage("textureless edges", frames.len() as u64);
            let mut sums = StepResponses::new(wide.clone());
            crate::stream::for_each_ordered(
                frames.len(),
                params.frames_in_flight,
                |i| {
                    let (k, a) = frames[i];
                    // Only the rows down to the band's last one are decoded (a JPEG stops
                    // there).
                    let need = frame_rows_read(h, grid.factor, &source_rows[k]);
                    let mut fr = source
                        .load_rows(k, a, true, need)
                        .map_err(PipelineError::Source)?;
                    check_rows(&fr, k, a, (w, h), need)?;
                    let gain = exposure_factors[k * m + a];
                    if fr.rgb.is_none() {
                        // As the focus pass sees it.
                        scale_in_place(&mut fr.luma.data, gain);
                    }
                    Ok(edge_response(&fr, h, gain, grid.factor, &source_rows[k]))
                },
                |i, response| {
                    let (k, a) = frames[i];
                    if let Some(sum) = sums.push(a, response) {
                        measure_step(k, sum);
                    }
                    progress.advance(1);
                    Ok(())
                },
            )?;
        }
    }
    progress.finish_stage();
    let report = apply_edges(
        grid.initial,
        grid.confidence,
        grid.guide,
        &band,
        &curves,
        n,
        &edge_params,
    );
    timings.push(("textureless edges".to_string(), t.elapsed().as_secs_f64()));
    Ok(Some(EdgeReport {
        frames: n * wide.len(),
        ..report
    }))
}

/// Row y of the measure `f` in the reference geometry: resampled by the step's `sampler`
/// into `warped`, or the row itself where the step is used as it is.
#[inline]
fn reference_row<'a>(
    f: &'a Plane,
    sampler: Option<&Resampler>,
    y: usize,
    warped: &'a mut Vec<f32>,
    scratch: &mut Vec<f32>,
) -> &'a [f32] {
    let w = f.width;
    match sampler {
        Some(sm) => {
            warped.resize(w, 0.0);
            sm.row(f, y, scratch, warped);
            &warped[..]
        }
        None => &f.data[y * w..(y + 1) * w],
    }
}

/// Row y of a colour frame in the reference geometry, span by span (the colour's
/// [`reference_row`], for the pixels that take it): a warped row is blended vertically into
/// the caller's scratch once, at the first span asked for.
struct ColourRow<'a> {
    rgb: &'a RgbImage,
    sampler: Option<&'a Resampler>,
    y: usize,
    blended: bool,
}

impl<'a> ColourRow<'a> {
    fn new(rgb: &'a RgbImage, sampler: Option<&'a Resampler>, y: usize) -> Self {
        ColourRow {
            rgb,
            sampler,
            y,
            blended: false,
        }
    }

    /// Pixels x0..x1 into `out` (3 bytes a pixel); `scratch` holds the blended row between
    /// the calls of one row.
    fn span(&mut self, x0: usize, x1: usize, scratch: &mut Vec<f32>, out: &mut [u8]) {
        match self.sampler {
            Some(sm) => {
                if !self.blended {
                    sm.rgb_row(self.rgb, self.y, scratch);
                    self.blended = true;
                }
                sm.rgb_span(scratch, x0, x1, out)
            }
            None => {
                let i = 3 * self.y * self.rgb.width;
                out.copy_from_slice(&self.rgb.data[i + 3 * x0..i + 3 * x1]);
            }
        }
    }
}

/// One step of a plain focus stack (one aperture), as [`plain_steps_pass`] feeds it.
struct PlainStep {
    k: usize,
    /// The frame's focus measure, in its own geometry.
    measure: Plane,
    colour: Option<RgbImage>,
    /// Into the reference geometry (None: used as it is): the colour's, at every pixel.
    sampler: Option<Resampler>,
    /// The measure's, on the measure's grid (None: the colour's, or used as it is).
    grid_sampler: Option<Resampler>,
    /// The aperture's weight.
    weight: f32,
}

/// One pass of a plain focus stack's `steps` (consecutive, in order) over the rows of the
/// curve tracker: per row, each step's measure row in the reference geometry feeds the
/// tracker while the row's state is in cache. A pixel's source frame is the step of its
/// curve's peak, the tracker's `best_k` (with one aperture the frame index k·m + a is k; a
/// curve that never rises above −∞ or NaN keeps step 0, as every pixel starts). Its colour
/// is gathered later ([`gather_colour`]), once the source has stood for a while. The same
/// state as feeding the steps one pass each.
fn plain_steps_pass(steps: &[PlainStep], tracker: &mut CurveTracker<FIT_HALF>) {
    let w = tracker.width;
    #[derive(Default)]
    struct Scratch {
        warped: Vec<f32>,
        warp: Vec<f32>,
        values: Vec<f32>,
        peaked: Vec<bool>,
    }
    tracker
        .par_rows()
        .enumerate()
        .for_each_init(Scratch::default, |s, (y, mut curve)| {
            let Scratch {
                warped,
                warp,
                values,
                peaked,
            } = s;
            for st in steps {
                let sampler = st.grid_sampler.as_ref().or(st.sampler.as_ref());
                let row = reference_row(&st.measure, sampler, y, warped, warp);
                // The weight is 1 for the widest aperture (the thesis's 1/a), and 1 · v is v
                // to the bit: the row as it is.
                let row = if st.weight == 1.0 {
                    row
                } else {
                    values.clear();
                    values.extend(row.iter().map(|&v| st.weight * v));
                    &values[..]
                };
                peaked.resize(w, false);
                curve.step_row(row, peaked);
            }
        });
    for _ in steps {
        tracker.finish_step();
    }
}

/// A focus step once its measures have fed the tracker: its colour (a dual bracketing's: its
/// narrowest aperture's) and, with several apertures, its lumas per aperture (None: the
/// narrowest, whose luma follows from its colour), kept until [`gather_colour`] takes them.
struct HeldColour {
    k: usize,
    colour: Option<RgbImage>,
    lumas: Vec<Option<StepLuma>>,
    sampler: Option<Resampler>,
}

impl HeldColour {
    /// Its planes back to the pool.
    fn give_back(self) {
        if let Some(rgb) = self.colour {
            buffers::give_u8(rgb.data);
        }
        for luma in self.lumas.into_iter().flatten() {
            luma.give_back();
        }
    }
}

/// A frame's normalised luma as a focus step keeps it for the all-in-focus gather: its plane,
/// or the 8-bit codes it was decoded from with the frame's exposure factor (a quarter of the
/// bytes, and no plane made of them: only the pixels that take this frame's luma convert it,
/// with [`code_to_luma`], as [`LumaCodes::row_into`] does, so the same bits).
enum StepLuma {
    Plane(Plane),
    Codes(LumaCodes, f32),
}

impl StepLuma {
    /// Pixel (x, y) in the reference geometry: through `sampler`, or as it is.
    #[inline]
    fn at(&self, sampler: Option<&Resampler>, x: usize, y: usize) -> f32 {
        match (self, sampler) {
            (StepLuma::Plane(p), Some(sm)) => sm.sample(p, x, y),
            (StepLuma::Plane(p), None) => p.data[y * p.width + x],
            (StepLuma::Codes(c, gain), Some(sm)) => {
                sm.sample_by(c.width, |i| code_to_luma(c.data[i], *gain), x, y)
            }
            (StepLuma::Codes(c, gain), None) => code_to_luma(c.data[y * c.width + x], *gain),
        }
    }

    fn give_back(self) {
        match self {
            StepLuma::Plane(p) => buffers::give_f32(p.data),
            StepLuma::Codes(c, _) => buffers::give_u8(c.data),
        }
    }
}

/// The all-in-focus colour of the pixels whose source frame is still one of `held`'s step
/// (frames k·m .. k·m + m − 1 of `m` apertures): its colour in the reference geometry and,
/// into `luma` (several apertures), their source aperture's luma, NaN for the narrowest's.
/// A pixel's source changes only when its curve peaks anew, so gathering a step's frames
/// once they have been held for a few steps (and every held step at the end) gives each
/// pixel the colour of its final source, as gathering at every new peak would, but a rising
/// curve's colour is no longer gathered at every step.
fn gather_colour(
    held: &HeldColour,
    aif: &mut RgbImage,
    luma: Option<&mut [f32]>,
    source_frame: &[u32],
    m: usize,
    grid: SampleGrid,
) {
    // Every step has a colour (a source without one gives its grey as RGB), so a pixel's
    // last gather is its final source's.
    let Some(rgb) = &held.colour else {
        debug_assert!(false, "a held step without colour");
        return;
    };
    let (w, gw, s) = (aif.width, grid.cols(), grid.stride);
    let (first, m32) = ((held.k * m) as u32, m as u32);
    let row =
        |rgb_row: &mut Vec<f32>, y: usize, aif_row: &mut [u8], mut l_row: Option<&mut [f32]>| {
            let src_row = &source_frame[grid.cell(y) * gw..][..gw];
            let mut colour = ColourRow::new(rgb, held.sampler.as_ref(), y);
            // A step is the source of a few pixels of a row, in runs: pieces of the row
            // without one are passed over by a compare that vectorises.
            const PIECE: usize = 32;
            for (p, piece) in src_row.chunks(PIECE).enumerate() {
                if !piece
                    .iter()
                    .fold(false, |any, &f| any | (f.wrapping_sub(first) < m32))
                {
                    continue;
                }
                // Runs of the step's grid points, and the pixels of their blocks in this row
                // at once.
                let ours = |i: usize| piece[i].wrapping_sub(first) < m32;
                let mut i = 0;
                while i < piece.len() {
                    if !ours(i) {
                        i += 1;
                        continue;
                    }
                    let start = i;
                    while i < piece.len() && ours(i) {
                        i += 1;
                    }
                    let (x0, x1) = ((p * PIECE + start) * s, ((p * PIECE + i) * s).min(w));
                    colour.span(x0, x1, rgb_row, &mut aif_row[3 * x0..3 * x1]);
                    if let Some(l_row) = l_row.as_deref_mut() {
                        // Each point's pixels take its source aperture's luma.
                        for (cell, &f) in (p * PIECE + start..).zip(&piece[start..i]) {
                            let luma = &held.lumas[(f - first) as usize];
                            let block = cell * s..((cell + 1) * s).min(w);
                            for (x, l) in block.clone().zip(&mut l_row[block]) {
                                *l = match luma {
                                    Some(luma) => luma.at(held.sampler.as_ref(), x, y),
                                    None => f32::NAN,
                                };
                            }
                        }
                    }
                }
            }
        };
    match luma {
        Some(l) => aif
            .data
            .par_chunks_mut(3 * w)
            .zip(l.par_chunks_mut(w))
            .enumerate()
            .for_each_init(Vec::new, |rgb_row, (y, (a, l))| row(rgb_row, y, a, Some(l))),
        None => aif
            .data
            .par_chunks_mut(3 * w)
            .enumerate()
            .for_each_init(Vec::new, |rgb_row, (y, a)| row(rgb_row, y, a, None)),
    }
}

/// Steps of a plain focus stack whose colour is held after their pass before it is
/// gathered: a pixel whose curve peaks anew within them takes the later step's colour
/// without gathering the earlier one. Each held step costs a frame's colour (72 MB at 24 MP);
/// 4 rather than 2 gathers fewer colours that a later peak overwrites (24 MP, 2 rounds of 4
/// runs: wall −1 to −5 %, CPU −1 to −5 %, peak +44 to +110 MB; 8 no better).
const HELD_STEPS: usize = 4;

/// Steps of a plain focus stack fed to the tracker in one pass over its state.
const STEPS_PER_PASS: usize = 4;

/// Feeds a plain focus stack's steps: [`STEPS_PER_PASS`] a pass (see [`plain_steps_pass`]), their colours
/// held for [`HELD_STEPS`] and then gathered ([`gather_colour`]).
struct PlainFeed {
    /// The first steps of a pass, waiting for the rest.
    pending: Vec<PlainStep>,
    held: std::collections::VecDeque<HeldColour>,
}

impl PlainFeed {
    fn new() -> Self {
        PlainFeed {
            pending: Vec::with_capacity(STEPS_PER_PASS),
            held: std::collections::VecDeque::with_capacity(HELD_STEPS + STEPS_PER_PASS),
        }
    }

    /// Feeds `step`; `last`: the stack's last step, after which every colour is gathered.
    fn push(
        &mut self,
        step: PlainStep,
        last: bool,
        tracker: &mut CurveTracker<FIT_HALF>,
        aif: &mut RgbImage,
        grid: SampleGrid,
    ) {
        if self.pending.len() + 1 < STEPS_PER_PASS && !last {
            self.pending.push(step);
            return;
        }
        let mut steps = std::mem::take(&mut self.pending);
        steps.push(step);
        plain_steps_pass(&steps, tracker);
        for st in steps {
            buffers::give_f32(st.measure.data);
            self.held.push_back(HeldColour {
                k: st.k,
                colour: st.colour,
                lumas: Vec::new(),
                sampler: st.sampler,
            });
        }
        let keep = if last { 0 } else { HELD_STEPS };
        while self.held.len() > keep {
            let h = self.held.pop_front().expect("a held step");
            gather_colour(&h, aif, None, &tracker.best_k, 1, grid);
            h.give_back();
        }
    }
}

/// Frames from this size (4 MP: a tracker of 144 MB, mapped rather than taken from the heap)
/// build the pass's state on a thread of their own.
const BACKGROUND_MIN_PIXELS: usize = 4_000_000;

/// A value built on a thread of its own (see its use in [`dual_pipeline`]), waited for at its
/// first use.
struct Background<T> {
    handle: Option<std::thread::JoinHandle<T>>,
    value: Option<T>,
}

impl<T: Send + 'static> Background<T> {
    fn spawn(build: impl FnOnce() -> T + Send + 'static) -> Self {
        Background {
            handle: Some(std::thread::spawn(build)),
            value: None,
        }
    }

    fn ready(value: T) -> Self {
        Background {
            handle: None,
            value: Some(value),
        }
    }

    fn get(&mut self) -> &mut T {
        if let Some(handle) = self.handle.take() {
            // The build writes its state across the pool's threads: a worker that waits for
            // it runs the pool's work meanwhile rather than leaving its core idle, and blocks
            // only once there is none (or off the pool).
            while !handle.is_finished() && rayon::yield_now() == Some(rayon::Yield::Executed) {}
            // A panic while building is the caller's own.
            let value = handle
                .join()
                .unwrap_or_else(|p| std::panic::resume_unwind(p));
            self.value = Some(value);
        }
        self.value.as_mut().expect("built")
    }

    fn into_inner(mut self) -> T {
        self.get();
        self.value.take().expect("built")
    }
}

/// Half-width of the dual method's Gaussian-fit window (5 samples).
const FIT_HALF: usize = 2;

/// The method beyond the thesis; see [`Method::Dual`].
fn dual_pipeline(
    source: &dyn FrameSource,
    params: &DepthParams,
    progress: &dyn Progress,
) -> Result<DepthResult, PipelineError> {
    let (w, h) = source.size();
    let (n, m) = (source.n_focus(), source.n_apertures());
    let npx = w * h;
    let radius = params.radius.unwrap_or_else(|| auto_radius(w, h));
    let weights = params.weights.weights(m);
    let mut timings = Vec::new();
    let t0 = Instant::now();
    // Where the focus curves are followed (see DepthParams::measure_stride); the state of
    // the pass is the grid's size, the images it gathers the frame's.
    let grid = match params.measure_stride {
        Some(stride) => SampleGrid::new(w, h, stride),
        None => SampleGrid::for_radius(w, h, radius),
    };
    let (gw, gh, gpx, s) = (grid.cols(), grid.rows(), grid.len(), grid.stride);

    // Alignment streams with the frames: each focus step's narrowest aperture comes first
    // (after the reference frame), is registered to step 0 at a reduced resolution, and its
    // similarity then resamples the measures and lumas of every aperture of the step, and
    // its own colour.
    let levels = levels_for(w, ALIGN_MAX_WIDTH);
    let mut registration = params.align.then(|| {
        let seed = match (source.focal_length_m(), source.focus_distances_m()) {
            (Some(f), Some(d)) if d.len() == n && d.iter().all(|&s| s > f) => {
                Some(lens_model_scales(f, &d))
            }
            _ => None,
        };
        StepRegistration::new(seed, AlignParams::default())
    });
    let mut alignment: Vec<Similarity> = Vec::with_capacity(n);
    // Per focus step, the similarity its frames were warped by (None: used as they are).
    let mut step_warps: Vec<Option<Similarity>> = Vec::with_capacity(n);
    let mut alignment_px = 0f64;
    let mut align_s = 0f64;
    let (cx, cy) = crate::align::centre(w, h);
    let corner = cx.hypot(cy);
    let scale_up = (1usize << levels) as f64;
    // The current step's resampler (None: its frames are used as they are), and its
    // measure's on a coarser grid.
    let mut step_sampler: Option<Resampler> = None;
    let mut step_grid_sampler: Option<Resampler> = None;

    // One pass: per focus step, the aperture-weighted curve and, per pixel, the luma of the
    // aperture with the largest measure; at the step's last aperture the curve feeds the tracker.
    progress.stage("focus measure", (n * m) as u64);
    // The curve tracker and the source frames (960 MB at 24 MP with several apertures, written
    // in full) are built on a thread of their own while the first frame is read, and taken at
    // their first use; small ones here (another thread's allocations come from a heap of its
    // own, which the planes of the pass could not reuse). A plain stack's source frames are
    // its tracker's peaks, taken from it after the fit.
    let source_px = if m > 1 { gpx } else { 0 };
    let build = move || {
        (
            CurveTracker::<FIT_HALF>::new(gw, gh),
            buffers::filled(source_px, 0u32),
        )
    };
    let mut state = if npx >= BACKGROUND_MIN_PIXELS {
        Background::spawn(build)
    } else {
        Background::ready(build())
    };
    // The per-step state exists with several apertures only: with one, the step's curve is
    // its frame's measure, and its best aperture that one.
    let step_px = if m > 1 { gpx } else { 0 };
    // The state read before it is written is filled, not calloc'd (see buffers::filled).
    let mut combined = buffers::filled(step_px, 0f32);
    let mut step_best = buffers::filled(step_px, f32::NEG_INFINITY);
    // Per pixel, the aperture with the largest measure at the current focus step. The step's
    // (normalised) lumas are kept past its last aperture (HeldColour): the pixels whose
    // source frame is one of the step's take their luma from that frame and their chroma from
    // the step's narrowest aperture, the one frame of the step decoded in colour
    // (all_in_focus::luma_with_chroma).
    let mut step_a = buffers::filled(step_px, 0u16);
    let mut step_luma: Vec<Option<StepLuma>> = (0..m).map(|_| None).collect();
    let mut step_colour: Option<RgbImage> = None;
    // A step's frames (m − 1 lumas and a colour) are held for up to HELD_STEPS steps within
    // `params.held_steps_budget`, so that a pixel whose curve peaks again within them is
    // gathered once (see gather_colour). The lumas are counted as planes, though a source
    // with codes holds a quarter of that (StepLuma).
    let step_bytes = ((m.max(1) - 1) * 4 + 3) * npx;
    let steps_held = (params.held_steps_budget / step_bytes.max(1)).min(HELD_STEPS);
    let mut held_steps: std::collections::VecDeque<HeldColour> =
        std::collections::VecDeque::with_capacity(steps_held + 1);
    let mut seen_in_step = 0usize;
    let mut aif = RgbImage::new(w, h);
    // Per pixel, the luma its colour gets at the end (NaN: its colour's own, the narrowest
    // aperture's); only with several apertures.
    let mut aif_luma = (m > 1).then(|| buffers::filled(npx, f32::NAN));
    let mut samples = FocusSamples::new(w, h, n, m, params.inspect_samples);
    // Per aperture, the running argmax only (6 bytes a pixel): its spread across apertures is
    // the thesis's dual-bracketing credibility, cheap enough to keep.
    let mut aperture_best: Vec<Vec<f32>> = (0..m)
        .map(|_| buffers::filled(step_px, f32::NEG_INFINITY))
        .collect();
    let mut aperture_k: Vec<Vec<u16>> = (0..m).map(|_| buffers::filled(step_px, 0)).collect();
    // Per aperture, the curve's running sum: its mean level, against which the peak's
    // contrast (how much that aperture sees at the pixel) weighs its argmax in the credibility.
    let mut aperture_sum: Vec<Vec<f32>> = (0..m).map(|_| buffers::filled(step_px, 0f32)).collect();
    let aligning = registration.is_some();
    // A plain focus stack's steps between the frames and the tracker (see PlainFeed).
    let mut plain = PlainFeed::new();
    let narrowest = |a: usize| a + 1 == m;
    // Large frames are regularised at a working resolution (their depth is smooth at the
    // scale of the focus window anyway), then brought back to full size.
    let factor = working_factor(w, h, params.max_regularise_mp);
    let low_radius = ((radius as f64 / factor as f64).round() as usize).max(1);
    // The widest apertures, which region_edges measures textureless regions' edges from, are
    // decoded in colour. At frames within the working resolution their responses are made
    // here and summed per step (StepResponses) when those sums fit the budget; else
    // region_edges decodes those frames once more. (Larger frames would pay for the block
    // means on every frame, 4 % of the pass at 24 MP, whether or not a region turns up.)
    let edge_wide = if params.region_edges {
        let f_numbers = source.f_numbers();
        let edge_params = EdgeParams::for_focus_radius(low_radius);
        wide_apertures(f_numbers.as_deref(), m, &edge_params)
    } else {
        Vec::new()
    };
    let mut edge_sums = (!edge_wide.is_empty()
        && factor == 1
        && n.saturating_mul(npx * 4) <= params.edge_response_budget)
        .then(|| StepResponses::new(edge_wide.clone()));
    let fused_edges = edge_sums.is_some();
    let all_rows = if fused_edges {
        vec![true; h]
    } else {
        Vec::new()
    };
    let mut edge_responses: Vec<Plane> = Vec::new();
    let exposure_factors = stream_frames(
        source,
        params,
        true,
        &|_, a| narrowest(a) || edge_wide.contains(&a),
        aligning,
        progress,
        |_, a, mut fr, gain| {
            // A frame's luma goes to its measure, its registration (a step's narrowest
            // aperture) and the pixels whose source it becomes, which read it from the codes
            // (no plane of it, 96 MB a frame at 24 MP); a frame without colour whose grey is
            // its step's colour or its edge response has its plane.
            let from_codes = fr.codes.is_some()
                && (fr.rgb.is_some() || !(narrowest(a) || fused_edges && edge_wide.contains(&a)));
            if !from_codes {
                fr.ensure_plane(gain);
            }
            let response = (fused_edges && edge_wide.contains(&a))
                .then(|| edge_response(&fr, h, gain, 1, &all_rows));
            // Measure in the frame's own geometry; the consumer resamples the (smooth,
            // box-filtered) measure into the reference geometry row by row: resampling the
            // image itself would low-pass it by an amount that varies across the frame and
            // bias the measure. The colour is sampled only where a pixel needs it.
            let (f, small) = match &fr.codes {
                Some(c) => (
                    focus_measure_of_codes_on_grid(c, gain, params.operator, radius, grid),
                    (aligning && narrowest(a)).then(|| downscale_codes(c, gain, levels)),
                ),
                None => (
                    focus_measure_on_grid(&fr.luma, params.operator, radius, grid),
                    (aligning && narrowest(a)).then(|| downscale(&fr.luma, levels)),
                ),
            };
            // The narrowest aperture carries its colour (its luma follows from it), the
            // others their luma: one plane per frame in flight, as before.
            let (luma, colour) = if narrowest(a) {
                // A source without colour: its grey, at the frame's own exposure like any
                // colour (the exposure factor is applied when the image is composed).
                let rgb = fr.rgb.unwrap_or_else(|| {
                    let raw = fr.luma.data.iter().map(|&v| v / gain).collect();
                    grey_to_rgb(&Plane::from_vec(w, h, raw))
                });
                buffers::give_f32(fr.luma.data);
                if let Some(c) = fr.codes {
                    buffers::give_u8(c.data);
                }
                (None, Some(rgb))
            } else {
                if let Some(rgb) = fr.rgb.take() {
                    buffers::give_u8(rgb.data);
                }
                let luma = match fr.codes {
                    Some(codes) => StepLuma::Codes(codes, gain),
                    None => StepLuma::Plane(fr.luma),
                };
                (Some(luma), None)
            };
            (f, luma, colour, small, response)
        },
        |k, a, (mut f, luma, colour, small, response)| {
            if let (Some(sums), Some(r)) = (edge_sums.as_mut(), response) {
                if let Some(sum) = sums.push(a, r) {
                    edge_responses.push(sum);
                }
            }
            if let (Some(reg), Some(small)) = (registration.as_mut(), small) {
                let t = Instant::now();
                let s = reg.push(small);
                let s = Similarity {
                    scale: s.scale,
                    tx: s.tx * scale_up,
                    ty: s.ty * scale_up,
                };
                // Resampling low-passes a frame, which itself biases focus measures: a step
                // is only warped when it moves the image corners by at least MIN_ALIGN_PX.
                let px = (s.scale - 1.0).abs() * corner + s.tx.hypot(s.ty);
                alignment_px = alignment_px.max(px);
                step_sampler = (px >= MIN_ALIGN_PX).then(|| Resampler::new(w, h, &s));
                step_grid_sampler = (px >= MIN_ALIGN_PX && grid.stride > 1)
                    .then(|| Resampler::new(gw, gh, &s.on_grid(&grid)));
                step_warps.push((px >= MIN_ALIGN_PX).then_some(s));
                alignment.push(s);
                align_s += t.elapsed().as_secs_f64();
            }
            // Breathing shrinks a far step's image (scale < 1), which raises its focus
            // measure by scale^−p whatever the focus; undone here, so that weak textures'
            // flat curves do not peak at the far end (see magnification_exponent).
            if let Some(s) = alignment.last().filter(|_| aligning) {
                let p = magnification_exponent(params.operator);
                if p != 0 && s.scale != 1.0 {
                    let c = s.scale.powi(p) as f32;
                    f.data.iter_mut().for_each(|v| *v *= c);
                }
            }
            let sampler = &step_sampler;
            // The measure's own sampler: the frame's, or its grid's.
            match step_grid_sampler.as_ref().or(sampler.as_ref()) {
                Some(sm) => {
                    samples.record_by(k, a, |x, y| sm.sample(&f, grid.cell(x), grid.cell(y)))
                }
                None => samples.record_by(k, a, |x, y| f.data[grid.index(x, y)]),
            }
            let wa = weights[a];
            if m == 1 {
                // A plain focus stack: its steps feed the tracker four at a time, in one pass
                // over the tracker's state (36 bytes a pixel, read and written once a pass), so
                // that at large frames that memory traffic is a quarter; their colours are
                // gathered a few steps later, once per source that stands (PlainFeed).
                let step = PlainStep {
                    k,
                    measure: f,
                    colour,
                    // With one aperture every frame is its step's first and sets its own
                    // sampler (when aligning), so the step takes it.
                    sampler: step_sampler.take(),
                    grid_sampler: step_grid_sampler.take(),
                    weight: wa,
                };
                let (tracker, _) = state.get();
                plain.push(step, k + 1 == n, tracker, &mut aif, grid);
                return;
            }
            step_luma[a] = luma;
            if colour.is_some() {
                step_colour = colour;
            }
            seen_in_step += 1;
            if seen_in_step < m {
                // Row-parallel: every row's state is its own.
                let measure_sampler = step_grid_sampler.as_ref().or(sampler.as_ref());
                combined
                    .par_chunks_mut(gw)
                    .zip(aperture_best[a].par_chunks_mut(gw))
                    .zip(aperture_k[a].par_chunks_mut(gw))
                    .zip(step_best.par_chunks_mut(gw))
                    .zip(step_a.par_chunks_mut(gw))
                    .zip(aperture_sum[a].par_chunks_mut(gw))
                    .enumerate()
                    .for_each_init(
                        || (Vec::new(), Vec::new()),
                        |(warped, scratch),
                         (y, (((((comb, ap_best), ap_k), best), best_a), ap_sum))| {
                            let row = reference_row(&f, measure_sampler, y, warped, scratch);
                            fold_aperture_row(
                                row, wa, k as u16, a as u16, comb, ap_best, ap_k, best, best_a,
                            );
                            add_row(ap_sum, row);
                        },
                    );
            } else {
                // The step's last frame: its fold and the curve's update in one pass over
                // each row (the step's curve never leaves the cache), which then leaves the
                // row's step state reset; where the curve peaks anew, the pixel's source
                // frame. The step's frames are then held, and their colour gathered once
                // the sources have stood for a few steps (gather_colour).
                seen_in_step = 0;
                // Per row in flight: the warped measure row, the warp's scratch, the points
                // that peaked anew.
                type RowScratch = (Vec<f32>, Vec<f32>, Vec<bool>);
                // The step's state rows.
                type StepRows<'r> = (
                    (&'r mut [f32], &'r mut [f32], &'r mut [u16]),
                    (&'r mut [f32], &'r mut [u16], &'r mut [f32]),
                );
                let measure_sampler = step_grid_sampler.as_ref().or(sampler.as_ref());
                let fused = |(warped, scratch, peaked): &mut RowScratch,
                             j: usize,
                             ((comb, ap_best, ap_k), (best, best_a, ap_sum)): StepRows<'_>,
                             mut curve: CurveRow<'_, FIT_HALF>,
                             src_row: &mut [u32]| {
                    let row = reference_row(&f, measure_sampler, j, warped, scratch);
                    fold_aperture_row(
                        row, wa, k as u16, a as u16, comb, ap_best, ap_k, best, best_a,
                    );
                    add_row(ap_sum, row);
                    // The curve's update, the whole row at once (branch-free), with the
                    // points where it peaks anew flagged.
                    peaked.resize(gw, false);
                    curve.step_row(comb, peaked);
                    for (g, x) in peaked.iter().zip(0..gw) {
                        // Where the curve peaks anew, and everywhere at the first step (so
                        // that a pixel whose curve never rises above −∞ or NaN still gets a
                        // colour: the first step's).
                        if *g || k == 0 {
                            src_row[x] = (k * m + best_a[x] as usize) as u32;
                        }
                    }
                    comb.fill(0.0);
                    best.fill(f32::NEG_INFINITY);
                };
                let (tracker, source_frame) = state.get();
                combined
                    .par_chunks_mut(gw)
                    .zip(aperture_best[a].par_chunks_mut(gw))
                    .zip(aperture_k[a].par_chunks_mut(gw))
                    .zip(step_best.par_chunks_mut(gw))
                    .zip(step_a.par_chunks_mut(gw))
                    .zip(aperture_sum[a].par_chunks_mut(gw))
                    .zip(tracker.par_rows())
                    .zip(source_frame.par_chunks_mut(gw))
                    .enumerate()
                    .for_each_init(
                        RowScratch::default,
                        |s, (y, (((((((c, ab), ak), b), ba), su), cr), sr))| {
                            fused(s, y, ((c, ab, ak), (b, ba, su)), cr, sr)
                        },
                    );
                tracker.finish_step();
                held_steps.push_back(HeldColour {
                    k,
                    colour: step_colour.take(),
                    lumas: std::mem::replace(&mut step_luma, (0..m).map(|_| None).collect()),
                    sampler: step_sampler.clone(),
                });
                let keep = if k + 1 == n { 0 } else { steps_held };
                let l = aif_luma.as_mut().expect("several apertures keep the lumas");
                while held_steps.len() > keep {
                    let h = held_steps.pop_front().expect("a held step");
                    gather_colour(&h, &mut aif, Some(l), source_frame, m, grid);
                    h.give_back();
                }
            }
            buffers::give_f32(f.data);
        },
    )?;
    let (mut tracker, mut source_frame) = state.into_inner();
    // A plain stack's source frames are its curves' peaks (see plain_steps_pass): on the
    // frame's grid taken from the tracker once the fit has read them, else each pixel its
    // block's, now.
    if s > 1 {
        let on_grid = if m == 1 {
            &tracker.best_k
        } else {
            &source_frame
        };
        let mut full = buffers::filled(npx, 0u32);
        grid.expand_into(on_grid, &mut full);
        source_frame = full;
    }
    let sources: &[u32] = if m == 1 && s == 1 {
        &tracker.best_k
    } else {
        &source_frame
    };
    // Per source frame, the exposure factor of its step's narrowest aperture (no division
    // per pixel).
    let chroma_factor: Vec<f32> = (0..n * m)
        .map(|f| exposure_factors[f / m * m + m - 1])
        .collect();
    // The all-in-focus colours: each pixel's chroma (its step's narrowest aperture, scaled by
    // that frame's exposure factor) with its luma (all_in_focus::luma_with_chroma).
    aif.data
        .par_chunks_mut(3 * w)
        .enumerate()
        .for_each(|(y, row)| {
            let lumas = aif_luma.as_ref().map(|l| &l[y * w..(y + 1) * w]);
            compose_row(row, &sources[y * w..(y + 1) * w], &chroma_factor, lumas);
        });
    drop(aif_luma);
    let aif = Arc::new(aif);
    progress.ready(Ready::AllInFocus {
        image: Arc::clone(&aif),
        source_frame: sources,
    });
    // The frames' colour buffers are not needed after the pass (a large frame decoded again
    // for the textureless pass takes a new one): 0.5 GB less held at 24 MP while the
    // regularisation runs and the outputs are written.
    buffers::clear_u8();
    let (alignment, alignment_px) = if aligning {
        timings.push(("alignment (in the focus pass)".to_string(), align_s));
        (Some(alignment), Some(alignment_px))
    } else {
        (None, None)
    };
    progress.finish_stage();
    timings.push((
        "focus measure + peaks".to_string(),
        t0.elapsed().as_secs_f64(),
    ));

    // Fit and credibility (focus steps): with three or more apertures the spread of the
    // per-aperture peaks (as the thesis, on argmax), else the fit's width over its contrast.
    let t = Instant::now();
    // Straight into the two maps: no pair vector (192 MB at 24 MP) and no second pass.
    // Per row: the fit in lanes (fit_mean_sigma_into), then the credibility per pixel.
    // Both written in full: the pooled planes of the pass will do (no fresh pages).
    // On a coarser grid, per grid row the fit into scratch rows, then the rows of its
    // blocks from them.
    let (mut initial, mut credibility) = (buffers::take_f32(npx), buffers::take_f32(npx));
    let curve_scale = single_curve_scale(params.operator);
    #[derive(Default)]
    struct FitRows {
        means: Vec<f32>,
        sigmas: Vec<f32>,
        creds: Vec<f32>,
    }
    initial
        .par_chunks_mut(w * s)
        .zip(credibility.par_chunks_mut(w * s))
        .enumerate()
        .for_each_init(FitRows::default, |fit, (j, (mean_rows, cred_rows))| {
            let FitRows {
                means,
                sigmas,
                creds,
            } = fit;
            let (mean_row, cred_row) = if s == 1 {
                (&mut mean_rows[..], &mut cred_rows[..])
            } else {
                means.resize(gw, 0f32);
                creds.resize(gw, 0f32);
                (&mut means[..], &mut creds[..])
            };
            sigmas.resize(gw, 0f32);
            tracker.fit_mean_sigma_into(j * gw, mean_row, sigmas);
            for x in 0..gw {
                let i = j * gw + x;
                let (fit_mean, fit_sigma) = (mean_row[x], sigmas[x]);
                // The fused curve's own: its fit width over its contrast, in the operator's
                // units (see single_curve_scale).
                let own = || {
                    let contrast = (tracker.peak_ratio(i) - 1.0).max(1e-6);
                    let sigma = if fit_sigma.is_finite() {
                        fit_sigma
                    } else {
                        n as f32
                    };
                    sigma / (contrast * curve_scale)
                };
                let credibility = if m >= 3 {
                    // No per-pixel allocation: the apertures' argmax and contrast read in place.
                    let peaks = (0..m).map(|a| {
                        (
                            aperture_k[a][i] as f32,
                            peak_contrast(aperture_best[a][i], aperture_sum[a][i], n),
                        )
                    });
                    weighted_peak_spread(peaks).unwrap_or_else(own)
                } else {
                    own()
                };
                mean_row[x] = if params.gaussian_fit {
                    fit_mean
                } else {
                    tracker.best_k[i] as f32
                };
                cred_row[x] = credibility;
            }
            if s > 1 {
                for (out, row) in [(mean_rows, &*means), (cred_rows, &*creds)] {
                    for out_row in out.chunks_mut(w) {
                        for (block, &v) in out_row.chunks_mut(s).zip(row) {
                            block.fill(v);
                        }
                    }
                }
            }
        });
    drop((aperture_best, aperture_sum, aperture_k));
    // Unmapped while the work below goes on (70–80 ms at 24 MP).
    if m == 1 && s == 1 {
        source_frame = std::mem::take(&mut tracker.best_k);
    }
    let bytes = tracker.state_bytes();
    buffers::drop_large(tracker, bytes);
    let initial = Plane::from_vec(w, h, initial);
    let credibility = Arc::new(Plane::from_vec(w, h, credibility));
    progress.ready(Ready::Credibility(Arc::clone(&credibility)));
    let mut unreliable = unreliable_mask(&credibility, params.credibility_threshold);
    // Without the aperture spread a flat, noisy curve can look like a sharp peak: with fewer
    // than three apertures, pixels without texture in the all-in-focus image are unreliable too.
    if m < 3 && params.texture_floor > 0.0 {
        // On the working grid, so that the texture is judged at the scale of the focus
        // window at any frame size (and costs little on large frames).
        let lw = w.div_ceil(factor);
        let texture = texture(&aif, factor, low_radius);
        let floor = params.texture_floor * median(&mut texture.data.clone()).unwrap_or(0.0);
        unreliable
            .par_chunks_mut(w)
            .enumerate()
            .for_each(|(y, row)| {
                let t = &texture.data[(y / factor) * lw..][..lw];
                // Per working-grid pixel, its run of the row (no division per pixel).
                for (run, &t) in row.chunks_mut(factor).zip(t) {
                    let low = t < floor;
                    for u in run {
                        *u |= low;
                    }
                }
            });
    }
    timings.push(("fit + credibility".to_string(), t.elapsed().as_secs_f64()));
    let mut rof = params.rof(m);
    if params.lambda.is_none() {
        rof.lambda = 1.0 / (2.0 * params.beta);
    }
    // Data confidence: none where unreliable, else growing as the credibility improves.
    let mut confidence = buffers::take_f32(npx);
    confidence
        .par_chunks_mut(w)
        .zip(credibility.data.par_chunks(w))
        .zip(unreliable.par_chunks(w))
        .for_each(|((out, cred), unrel)| {
            for ((o, &c), &u) in out.iter_mut().zip(cred).zip(unrel) {
                *o = if u {
                    0.0
                } else {
                    (params.confidence_gain / (c + 0.05)).min(1e3)
                };
            }
        });
    // The edges of textureless regions are measured again on the working grid, just before
    // the regularisation.
    let mut edges = None;
    let mut edge_responses = fused_edges.then_some(edge_responses);
    let (initial, unreliable, reg) = if factor == 1 {
        let (mut initial, mut confidence) = (initial, confidence);
        if params.region_edges {
            edges = region_edges(
                source,
                params,
                Grid {
                    initial: &mut initial.data,
                    confidence: &mut confidence,
                    guide: &aif,
                    factor: 1,
                    radius,
                },
                &step_warps,
                &exposure_factors,
                edge_responses.take(),
                progress,
                &mut timings,
            )?;
        }
        // The pixels filled are those without data after it.
        let unreliable = if edges.is_some() {
            confidence.iter().map(|&c| !(c > 0.0)).collect()
        } else {
            unreliable
        };
        let (initial, reg) = dual_regularise(
            initial,
            &confidence,
            &aif,
            radius,
            rof,
            params,
            progress,
            &mut timings,
        );
        let initial = Arc::new(initial);
        progress.ready(Ready::Initial(Arc::clone(&initial)));
        (initial, unreliable, reg)
    } else {
        // Final already at full size: written while the regularisation runs.
        let initial = Arc::new(initial);
        progress.ready(Ready::Initial(Arc::clone(&initial)));
        let t = Instant::now();
        let mut low = Downsampled::new(&initial, &confidence, &aif, factor);
        timings.push((
            "to working resolution".to_string(),
            t.elapsed().as_secs_f64(),
        ));
        if params.region_edges {
            edges = region_edges(
                source,
                params,
                Grid {
                    initial: &mut low.initial.data,
                    confidence: &mut low.confidence,
                    guide: &low.guide,
                    factor,
                    radius: low_radius,
                },
                &step_warps,
                &exposure_factors,
                edge_responses.take(),
                progress,
                &mut timings,
            )?;
        }
        let (_, reg) = dual_regularise(
            low.initial,
            &low.confidence,
            &low.guide,
            low_radius,
            rof,
            params,
            progress,
            &mut timings,
        );
        let t = Instant::now();
        let reg = Regularised {
            inpainted: upsample_bilinear(&reg.inpainted, factor, w, h),
            focus_index: upsample_bilinear(&reg.focus_index, factor, w, h),
            ..reg
        };
        timings.push(("to full resolution".to_string(), t.elapsed().as_secs_f64()));
        (initial, unreliable, reg)
    };
    let (depth_m, range) = metres(source, &initial, &unreliable, &reg.focus_index);
    Ok(DepthResult {
        width: w,
        height: h,
        n_focus: n,
        n_apertures: m,
        aperture_peaks: Vec::new(),
        initial: unshare(initial),
        credibility: unshare(credibility),
        unreliable,
        inpainted: reg.inpainted,
        focus_index: reg.focus_index,
        depth_m,
        range,
        all_in_focus: unshare(aif),
        source_frame,
        exposure_factors,
        aperture_weights: weights,
        samples,
        inpaint_report: reg.inpaint_report,
        rof_report: reg.rof_report,
        rof_params: reg.rof_params,
        alignment,
        alignment_px,
        edges,
        timings,
    })
}

#[cfg(test)]
mod working_resolution_tests {
    use super::*;

    #[test]
    fn large_frames_have_fewer_in_flight_but_one_a_thread() {
        let threads = rayon::current_num_threads().max(1);
        // 720×480 and 1440×960 frames: as asked.
        assert_eq!(in_flight(8, (720, 480)), 8);
        assert_eq!(in_flight(4, (1440, 960)), 4);
        // 24 MP: 168 MB a frame, more than the budget: one a thread (never more than asked).
        assert_eq!(in_flight(4, (6000, 4000)), threads.min(4));
        assert_eq!(in_flight(1, (6000, 4000)), 1);
        // In between, what fits the budget.
        let fits = IN_FLIGHT_BYTES / (2000 * 1000 * 7);
        assert_eq!(in_flight(100, (2000, 1000)), fits.max(threads));
    }

    #[test]
    fn working_factor_brings_frames_within_the_budget() {
        assert_eq!(working_factor(720, 480, 1.5), 1);
        assert_eq!(working_factor(1440, 960, 1.5), 1);
        assert_eq!(working_factor(2048, 1536, 1.5), 2);
        assert_eq!(working_factor(4080, 3072, 1.5), 3);
        assert_eq!(working_factor(6000, 4000, 1.5), 4);
        assert_eq!(working_factor(6000, 4000, 0.0), 1);
        for (w, h) in [(9usize, 7usize), (6000, 4000), (4080, 3072)] {
            let f = working_factor(w, h, 0.001);
            assert!((w.div_ceil(f) * h.div_ceil(f)) as f64 <= 1000.0);
        }
    }

    /// Block averages of a smooth ramp, resampled back, give the ramp again (away from the
    /// clamped border); confidence-weighted means ignore unmeasured pixels; a block with
    /// less than half of it measured is to be filled.
    #[test]
    fn downsampling_and_upsampling_invert_on_a_ramp() {
        let (w, h, f) = (37usize, 22usize, 3usize);
        let ramp = Plane::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| 0.25 * (i % w) as f32 + 0.5 * (i / w) as f32)
                .collect(),
        );
        let mut confidence = vec![1f32; w * h];
        // Pixel (0, 0) unmeasured and wrong: block (0, 0) still averages its other 8.
        let mut initial = ramp.clone();
        initial.data[0] = 100.0;
        confidence[0] = 0.0;
        // Block (1, 0) mostly unmeasured: filled.
        for y in 0..3 {
            for x in 3..6 {
                if (x, y) != (3, 0) {
                    confidence[y * w + x] = 0.0;
                }
            }
        }
        let aif = RgbImage::new(w, h);
        let low = Downsampled::new(&initial, &confidence, &aif, f);
        assert_eq!((low.initial.width, low.initial.height), (13, 8));
        let mean_block0: f32 = (0..9)
            .filter(|&k| k != 0)
            .map(|k| ramp.data[(k / 3) * w + k % 3])
            .sum::<f32>()
            / 8.0;
        assert!((low.initial.data[0] - mean_block0).abs() < 1e-5);
        assert_eq!(low.confidence[1], 0.0);
        assert!(low.confidence[2] > 0.0);
        let up = upsample_bilinear(
            &Downsampled::new(&ramp, &vec![1.0; w * h], &aif, f).initial,
            f,
            w,
            h,
        );
        for y in 2..h - 4 {
            for x in 2..w - 4 {
                let (a, b) = (up.data[y * w + x], ramp.data[y * w + x]);
                assert!((a - b).abs() < 1e-4, "({x},{y}): {a} vs {b}");
            }
        }
    }

    /// The row-by-row upsampling equals the per-pixel one bit for bit, at factors 1 to 5 on
    /// frames whose sides are and are not multiples of the factor, single rows and columns
    /// included.
    #[test]
    fn upsampling_by_rows_equals_per_pixel() {
        let mut rng = crate::test_rng::Lcg(31);
        for factor in 1..=5usize {
            for (w, h) in [(37usize, 22usize), (40, 20), (1, 9), (9, 1), (3, 3)] {
                let (lw, lh) = (w.div_ceil(factor), h.div_ceil(factor));
                let low =
                    Plane::from_vec(lw, lh, (0..lw * lh).map(|_| rng.next() * 33.0).collect());
                let (fast, plain) = (
                    upsample_bilinear(&low, factor, w, h),
                    upsample_bilinear_plain(&low, factor, w, h),
                );
                let bits = |p: &Plane| p.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&fast), bits(&plain), "factor {factor}, {w}x{h}");
            }
        }
    }
}

#[cfg(test)]
mod plain_pass_tests {
    use super::*;
    use crate::test_rng::Lcg;

    /// The plain feed (steps in pairs, colours gathered HELD_STEPS later) leaves the same
    /// tracker, colours and source frames as a plain per-pixel reference that feeds one step
    /// at a time and samples a pixel's colour at each new peak, with and without a warp, for
    /// step counts that leave a pair short, NaN and −∞ measures included; on the full grid
    /// and on coarser ones (a pixel's source is its block's point's, its colour its own).
    #[test]
    fn the_plain_feed_equals_one_step_at_a_time() {
        let (w, h) = (23, 17);
        for (n, stride) in [
            (1, 1),
            (2, 1),
            (4, 1),
            (5, 1),
            (7, 1),
            (9, 1),
            (5, 2),
            (9, 3),
        ] {
            let grid = SampleGrid::new(w, h, stride);
            let (gw, gh) = (grid.cols(), grid.rows());
            let mut rng = Lcg(5 + n as u64);
            let make = |rng: &mut Lcg| -> Vec<PlainStep> {
                (0..n)
                    .map(|k| {
                        let measure = (0..gw * gh)
                            .map(|_| match (rng.next() * 30.0) as u32 {
                                0 => f32::NAN,
                                1 => f32::NEG_INFINITY,
                                _ => (rng.next() * 5.0).floor(),
                            })
                            .collect();
                        let colour = (0..3 * w * h).map(|_| (rng.next() * 255.0) as u8).collect();
                        let s = Similarity {
                            scale: 1.0 + 0.01 * k as f64,
                            tx: 0.3 * k as f64,
                            ty: -0.2,
                        };
                        let warped = k % 3 != 1;
                        PlainStep {
                            k,
                            measure: Plane::from_vec(gw, gh, measure),
                            colour: Some(RgbImage::from_vec(w, h, colour)),
                            sampler: warped.then(|| Resampler::new(w, h, &s)),
                            grid_sampler: (warped && stride > 1)
                                .then(|| Resampler::new(gw, gh, &s.on_grid(&grid))),
                            weight: 0.5 + k as f32,
                        }
                    })
                    .collect()
            };
            let steps = make(&mut rng);
            // The reference: per step, the measure warped point by point, the per-point
            // tracker update, and at each new peak (and everywhere at step 0) the source
            // and the bilinear colour of the pixels of the point's block.
            let mut t1 = CurveTracker::<FIT_HALF>::new(gw, gh);
            let mut a1 = RgbImage::new(w, h);
            let mut s1 = vec![u32::MAX; w * h];
            for st in &steps {
                let measure_sampler = st.grid_sampler.as_ref().or(st.sampler.as_ref());
                let warped: Vec<f32> = (0..gw * gh)
                    .map(|i| {
                        let v = match measure_sampler {
                            Some(sm) => sm.sample(&st.measure, i % gw, i / gw),
                            None => st.measure.data[i],
                        };
                        st.weight * v
                    })
                    .collect();
                let mut peaked = vec![st.k == 0; gw * gh];
                t1.update(&Plane::from_vec(gw, gh, warped), |i| peaked[i] = true);
                let rgb = st.colour.as_ref().unwrap();
                for i in (0..w * h).filter(|&i| peaked[grid.index(i % w, i / w)]) {
                    s1[i] = st.k as u32;
                    let (x, y) = (i % w, i / w);
                    let c = match &st.sampler {
                        Some(sm) => sm.sample_rgb(rgb, x, y),
                        None => rgb.data[3 * i..3 * i + 3].try_into().unwrap(),
                    };
                    a1.data[3 * i..3 * i + 3].copy_from_slice(&c);
                }
            }
            let mut t2 = CurveTracker::<FIT_HALF>::new(gw, gh);
            let mut a2 = RgbImage::new(w, h);
            let mut feed = PlainFeed::new();
            for st in make(&mut Lcg(5 + n as u64)) {
                let last = st.k + 1 == n;
                feed.push(st, last, &mut t2, &mut a2, grid);
            }
            assert!(feed.pending.is_empty() && feed.held.is_empty());
            let bits = |v: &[f32]| {
                v.iter()
                    .map(|&x| crate::simd::value_bits(x))
                    .collect::<Vec<_>>()
            };
            let flat = |v: &[[f32; FIT_HALF]]| bits(&v.concat());
            let what = format!("{n} steps, stride {stride}");
            assert_eq!((t1.steps_seen, t2.steps_seen), (n, n));
            assert_eq!(t1.best_k, t2.best_k);
            assert_eq!(bits(&t1.best), bits(&t2.best));
            assert_eq!(bits(&t1.sum), bits(&t2.sum));
            assert_eq!(flat(&t1.before), flat(&t2.before));
            assert_eq!(flat(&t1.after), flat(&t2.after));
            assert_eq!(flat(&t1.recent), flat(&t2.recent));
            // The source frames are the curves' peaks, each pixel its block's.
            let mut s2 = vec![0u32; w * h];
            grid.expand_into(&t2.best_k, &mut s2);
            assert_eq!(s1, s2, "{what}: source frames");
            assert_eq!(a1.data, a2.data, "{what}: colours");
            // Every pixel has a source, the step of its peak wherever the curve has one
            // above −∞.
            assert!(s1.iter().all(|&k| (k as usize) < n));
            for i in 0..w * h {
                let g = grid.index(i % w, i / w);
                if t1.best[g] > f32::NEG_INFINITY {
                    assert_eq!(s1[i], t1.best_k[g], "{what}: pixel {i}");
                }
            }
        }
    }
}
