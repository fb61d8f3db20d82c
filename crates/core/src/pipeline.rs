//! The whole depth pipeline (DESIGN.md §2, steps 1–9) over a [`FrameSource`], streaming:
//! each frame is decoded once for the depth (a second, colour read of only the needed focus
//! steps composes the thesis's all-in-focus image), frames are measured in parallel in
//! bounded batches, and per-aperture [`PeakTracker`]s are updated in place in focus order,
//! so memory is O(apertures × pixels), independent of the number of focus steps.

use std::time::Instant;

use rayon::prelude::*;

use crate::all_in_focus::{grey_to_rgb, AllInFocus};
use crate::credibility::{aperture_spread, unreliable_mask};
use crate::focus_measure::{thesis_focus_measure, FocusMeasureParams};
use crate::fusion::{fuse, ApertureWeights};
use crate::image::{Frame, Plane, RgbImage};
use crate::inpaint::{laplace_inpaint, InpaintParams, InpaintReport};
use crate::luminance::{mean_luma, normalisation_factor, scale_in_place};
use crate::optics::index_to_distance_m;
use crate::peak::PeakTracker;
use crate::source::{FrameSource, SourceError};
use crate::tv::{rof_chambolle, RofParams, RofReport};

/// Which depth method to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Method {
    /// The thesis method exactly (DESIGN.md §2). Currently also the default.
    #[default]
    Thesis,
}

impl Method {
    pub fn from_name(name: &str) -> Option<Method> {
        match name {
            "thesis" | "default" => Some(Method::Thesis),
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
    /// Frames measured concurrently (bounded memory: this many focus-measure planes in flight).
    pub frames_in_flight: usize,
}

impl Default for DepthParams {
    fn default() -> Self {
        DepthParams {
            method: Method::Thesis,
            normalise_luminance: true,
            focus: FocusMeasureParams::default(),
            weights: ApertureWeights::Thesis,
            credibility_threshold: 1.0,
            beta: 1.0,
            tv_tau: 0.25,
            tv_tolerance: 1e-3,
            tv_max_iterations: 1000,
            lambda: None,
            inpaint: InpaintParams::default(),
            frames_in_flight: 2 * rayon::current_num_threads().max(1),
        }
    }
}

impl DepthParams {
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
    /// Step 4: fused initial map f.
    pub initial: Plane,
    /// Step 5: credibility c (focus steps, lower is better).
    pub credibility: Plane,
    /// Step 5: c > T.
    pub unreliable: Vec<bool>,
    /// Step 6.
    pub inpainted: Plane,
    /// Step 7: the final focus-index map d.
    pub focus_index: Plane,
    /// Step 9: metres, when the focus distances are known.
    pub depth_m: Option<Plane>,
    /// Step 8.
    pub all_in_focus: RgbImage,
    pub inpaint_report: InpaintReport,
    pub rof_report: RofReport,
    pub rof_params: RofParams,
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

struct Measured {
    f: Plane,
    factor: f32,
}

fn measure(frame: Frame, reference_mean: Option<f64>, params: &DepthParams) -> (Measured, f64) {
    let mut y = frame.luma;
    let mean = mean_luma(&y.data);
    let factor = match (params.normalise_luminance, reference_mean) {
        (true, Some(r)) => normalisation_factor(r, mean),
        _ => 1.0,
    };
    scale_in_place(&mut y.data, factor);
    (
        Measured {
            f: thesis_focus_measure(&y, &params.focus),
            factor,
        },
        mean,
    )
}

/// Runs the pipeline on `source`.
pub fn estimate_depth(
    source: &dyn FrameSource,
    params: &DepthParams,
    progress: &dyn Progress,
) -> Result<DepthResult, PipelineError> {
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
    let check_size = |fr: &Frame, k: usize, a: usize| -> Result<(), PipelineError> {
        if (fr.luma.width, fr.luma.height) != (w, h) {
            return Err(PipelineError::Invalid(format!(
                "frame (focus {k}, aperture {a}) is {}x{}, expected {w}x{h}",
                fr.luma.width, fr.luma.height
            )));
        }
        Ok(())
    };
    let mut timings = Vec::new();
    let t0 = Instant::now();

    // Steps 1–3, streaming. The reference frame (0, 0) goes first: its mean normalises the rest.
    progress.stage("focus measure", (n * m) as u64);
    let mut trackers: Vec<PeakTracker> = (0..m).map(|_| PeakTracker::new(w, h)).collect();
    let mut factors = vec![1f32; n * m];
    let first = source.load(0, 0, false).map_err(PipelineError::Source)?;
    check_size(&first, 0, 0)?;
    let (meas, reference_mean) = measure(first, None, params);
    trackers[0].update(&meas.f, |_| {});
    progress.advance(1);
    let order: Vec<(usize, usize)> = (0..n)
        .flat_map(|k| (0..m).map(move |a| (k, a)))
        .skip(1)
        .collect();
    let batch = params.frames_in_flight.max(1);
    for chunk in order.chunks(batch) {
        let measured: Vec<Result<Measured, PipelineError>> = chunk
            .par_iter()
            .map(|&(k, a)| {
                let fr = source.load(k, a, false).map_err(PipelineError::Source)?;
                check_size(&fr, k, a)?;
                Ok(measure(fr, Some(reference_mean), params).0)
            })
            .collect();
        for (&(k, a), res) in chunk.iter().zip(measured) {
            let meas = res?;
            factors[k * m + a] = meas.factor;
            trackers[a].update(&meas.f, |_| {});
            progress.advance(1);
        }
    }
    progress.finish_stage();
    timings.push((
        "focus measure + peaks".to_string(),
        t0.elapsed().as_secs_f64(),
    ));

    // Steps 3–5.
    let t = Instant::now();
    let aperture_peaks: Vec<Plane> = trackers.par_iter().map(|t| t.gaussian_means()).collect();
    drop(trackers);
    let weights = params.weights.weights(m);
    let initial = fuse(&aperture_peaks, &weights);
    let credibility = aperture_spread(&aperture_peaks);
    let unreliable = unreliable_mask(&credibility, params.credibility_threshold);
    timings.push((
        "fusion + credibility".to_string(),
        t.elapsed().as_secs_f64(),
    ));

    // Step 6.
    let t = Instant::now();
    progress.stage("inpainting", 1);
    let (inpainted, inpaint_report) = laplace_inpaint(&initial, &unreliable, &params.inpaint);
    progress.finish_stage();
    timings.push(("inpainting".to_string(), t.elapsed().as_secs_f64()));

    // Step 7.
    let t = Instant::now();
    progress.stage("TV regularisation", 1);
    let rof_params = params.rof(m);
    let (focus_index, rof_report) = rof_chambolle(&inpainted, &rof_params);
    progress.finish_stage();
    timings.push(("TV (ROF)".to_string(), t.elapsed().as_secs_f64()));

    // Step 8: read the colour of the needed focus steps only.
    let t = Instant::now();
    let mut aif = AllInFocus::new(&focus_index, n);
    let steps = aif.needed_steps(n);
    progress.stage("all-in-focus", (steps.len() * m) as u64);
    for &k in &steps {
        let frames: Vec<Result<(Plane, RgbImage), PipelineError>> = (0..m)
            .into_par_iter()
            .map(|a| {
                let fr = source.load(k, a, true).map_err(PipelineError::Source)?;
                check_size(&fr, k, a)?;
                let rgb = fr.rgb.clone().unwrap_or_else(|| grey_to_rgb(&fr.luma));
                let mut y = fr.luma;
                scale_in_place(&mut y.data, factors[k * m + a]);
                Ok((thesis_focus_measure(&y, &params.focus), rgb))
            })
            .collect();
        for r in frames {
            let (f, rgb) = r?;
            aif.offer(k, &f, &rgb);
            progress.advance(1);
        }
    }
    progress.finish_stage();
    timings.push(("all-in-focus".to_string(), t.elapsed().as_secs_f64()));

    // Step 9.
    let depth_m = source
        .focus_distances_m()
        .filter(|d| d.len() == n)
        .map(|dist| {
            Plane::from_vec(
                w,
                h,
                focus_index
                    .data
                    .iter()
                    .map(|&d| index_to_distance_m(d as f64, &dist) as f32)
                    .collect(),
            )
        });

    Ok(DepthResult {
        width: w,
        height: h,
        n_focus: n,
        n_apertures: m,
        aperture_peaks,
        initial,
        credibility,
        unreliable,
        inpainted,
        focus_index,
        depth_m,
        all_in_focus: aif.image,
        inpaint_report,
        rof_report,
        rof_params,
        timings,
    })
}
