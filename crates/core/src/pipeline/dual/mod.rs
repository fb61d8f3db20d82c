//! The default method (docs/design.md#dual): one pass over the frames ([`pass`]), the fit
//! and the credibility per sample point, then the textureless regions' edges and the
//! regularisation, at full resolution or on a working grid for large frames.

mod pass;

use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;

use crate::align::Similarity;
use crate::buffers;
use crate::credibility::{
    breathing_contrast_factors, breathing_of, curve_credibility, data_confidence, dual_credibility,
    isolate_faint, mark_textureless, peak_contrast, unreliable_mask, FAINT_CONTEXT_RADII,
    FAINT_TOLERANCE_STEPS,
};
use crate::focus_measure::single_curve_scale;
use crate::image::{Plane, RgbImage};
use crate::joint_fit;
use crate::source::FrameSource;
use crate::textureless::EdgeReport;

use super::edges::{region_edges, Grid};
use super::frames::stream_frames;
use super::regularise::{dual_regularise, Regularised};
use super::working::{upsample_bilinear, Downsampled};
use super::{
    metres, unshare, DepthParams, DepthResult, Observers, PipelineError, Progress, Ready,
    WindowScale,
};
use crate::peak::CurveTracker;
use pass::{AperturePeaks, DualPass, PassOutput};

/// Registration runs on frames halved until at most this wide: LK's ~0.02 px precision there
/// is ~1e-4 in scale, well inside the 0.05 % target, at a fraction of the cost.
const ALIGN_MAX_WIDTH: usize = 400;

/// Below this corner displacement (px) a focus step's frames are left as they are.
pub const MIN_ALIGN_PX: f64 = 0.5;

/// Half-width of the dual method's Gaussian-fit window (5 samples).
pub(super) const FIT_HALF: usize = 2;

/// The method beyond the thesis; see [`super::Method::Dual`].
pub(crate) fn dual_pipeline(
    source: &dyn FrameSource,
    params: &DepthParams,
    progress: &Observers,
) -> Result<DepthResult, PipelineError> {
    let (w, h) = source.size();
    let (n, m) = (source.n_focus(), source.n_apertures());
    let scale = WindowScale::new(w, h, &params.dual);
    let mut timings = Vec::new();
    let t0 = Instant::now();

    progress.stage("focus measure", (n * m) as u64);
    let (mut pass, measure) = DualPass::new(source, params, &scale);
    let exposure_factors = stream_frames(
        source,
        params,
        true,
        &|_, a| measure.wants_rgb(a),
        pass.aligning(),
        progress,
        |_, a, fr, gain| measure.measure(a, fr, gain),
        |k, a, measured| pass.consume(k, a, measured),
    )?;
    let PassOutput {
        tracker,
        mut source_frame,
        aif,
        peaks,
        samples,
        alignment,
        align_s,
        step_warps,
        edge_responses,
        weights: aperture_weights,
    } = pass.finish(&exposure_factors);
    let aif = Arc::new(aif);
    progress.ready(Ready::AllInFocus {
        image: Arc::clone(&aif),
        source_frame: if source_frame.is_empty() {
            &tracker.best_k
        } else {
            &source_frame
        },
    });
    // The frames' colour buffers are not needed after the pass (a large frame decoded again
    // for the textureless pass takes a new one): less held while the regularisation runs and
    // the outputs are written (docs/performance.md#24mp).
    buffers::clear_u8();
    if alignment.is_some() {
        timings.push(("alignment (in the focus pass)".to_string(), align_s));
    }
    progress.finish_stage();
    timings.push((
        "focus measure + peaks".to_string(),
        t0.elapsed().as_secs_f64(),
    ));

    let t = Instant::now();
    let Fitted {
        initial,
        credibility,
        faint,
    } = fit_and_credibility(
        &tracker,
        peaks,
        source.f_numbers().as_deref(),
        breathing(alignment.as_ref().map(|(a, _)| &a[..])),
        params,
        &scale,
        (w, h),
        (n, m),
    );
    // A plain stack's source frames are its curves' peaks; the tracker is unmapped on a thread
    // of its own while the work below goes on (docs/performance.md#24mp).
    if source_frame.is_empty() {
        let mut tracker = tracker;
        source_frame = std::mem::take(&mut tracker.best_k);
        let bytes = tracker.state_bytes();
        buffers::drop_large(tracker, bytes);
    } else {
        let bytes = tracker.state_bytes();
        buffers::drop_large(tracker, bytes);
    }
    let credibility = Arc::new(credibility);
    progress.ready(Ready::Credibility(Arc::clone(&credibility)));
    let mut unreliable = unreliable_mask(&credibility, params.credibility_threshold);
    if m < 3 && params.dual.texture_floor > 0.0 {
        mark_textureless(
            &mut unreliable,
            &aif,
            scale.factor,
            scale.working_radius,
            params.dual.texture_floor,
        );
    }
    // The bound-breaking pixels that no credible neighbour vouches for are unreliable.
    let mut faint = faint;
    if let Some(faint) = faint.as_mut() {
        isolate_faint(
            faint,
            &mut unreliable,
            &initial,
            FAINT_CONTEXT_RADII * scale.radius,
            FAINT_TOLERANCE_STEPS,
        );
    }
    timings.push(("fit + credibility".to_string(), t.elapsed().as_secs_f64()));
    let mut confidence = buffers::take_f32(w * h);
    data_confidence(
        &credibility,
        &unreliable,
        faint.as_deref(),
        params.dual.confidence_gain,
        &mut confidence,
    );
    drop(faint);
    let measured = Measured {
        initial,
        confidence,
        unreliable,
        step_warps: &step_warps,
        exposure_factors: &exposure_factors,
        edge_responses,
    };
    let Regularisation {
        initial,
        unreliable,
        reg,
        edges,
    } = regularise_measured(
        source,
        params,
        &scale,
        &aif,
        measured,
        progress,
        &mut timings,
    )?;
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
        aperture_weights,
        samples,
        inpaint_report: reg.inpaint_report,
        rof_report: reg.rof_report,
        rof_params: reg.rof_params,
        alignment: alignment.as_ref().map(|(a, _)| a.clone()),
        alignment_px: alignment.map(|(_, px)| px),
        edges,
        timings,
    })
}

/// The measured map and what the regularisation reads besides the all-in-focus guide.
struct Measured<'a> {
    initial: Plane,
    confidence: Vec<f32>,
    unreliable: Vec<bool>,
    /// Per focus step, the similarity its frames were warped by.
    step_warps: &'a [Option<Similarity>],
    exposure_factors: &'a [f32],
    /// The textureless pass's summed colour responses, when the focus pass made them.
    edge_responses: Option<Vec<Plane>>,
}

/// What [`regularise_measured`] returns: the measured map (final: handed to
/// [`Ready::Initial`]), the pixels filled, the regularised maps and what the textureless pass
/// did.
struct Regularisation {
    initial: Arc<Plane>,
    unreliable: Vec<bool>,
    reg: Regularised,
    edges: Option<EdgeReport>,
}

/// The textureless regions' edges measured again, then the regularisation, on the working
/// grid (frames above the working resolution: block means, and the results resampled back)
/// or at full size.
fn regularise_measured(
    source: &dyn FrameSource,
    params: &DepthParams,
    scale: &WindowScale,
    aif: &RgbImage,
    measured: Measured,
    progress: &Observers,
    timings: &mut Vec<(String, f64)>,
) -> Result<Regularisation, PipelineError> {
    let (w, h) = (aif.width, aif.height);
    let Measured {
        initial,
        confidence,
        unreliable,
        step_warps,
        exposure_factors,
        mut edge_responses,
    } = measured;
    let rof = params.rof(source.n_apertures());
    let factor = scale.factor;
    let mut edges = None;
    // The edges of textureless regions are measured again on the working grid, just before
    // the regularisation.
    let (initial, unreliable, reg) = if factor == 1 {
        let (mut initial, mut confidence) = (initial, confidence);
        if params.dual.region_edges {
            edges = region_edges(
                source,
                params,
                Grid {
                    initial: &mut initial.data,
                    confidence: &mut confidence,
                    guide: aif,
                    factor: 1,
                    edges: &scale.edges,
                },
                step_warps,
                exposure_factors,
                edge_responses.take(),
                progress,
                timings,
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
            aif,
            &scale.median,
            rof,
            params,
            progress,
            timings,
        );
        let initial = Arc::new(initial);
        progress.ready(Ready::Initial(Arc::clone(&initial)));
        (initial, unreliable, reg)
    } else {
        // Final already at full size: written while the regularisation runs.
        let initial = Arc::new(initial);
        progress.ready(Ready::Initial(Arc::clone(&initial)));
        let t = Instant::now();
        let mut low = Downsampled::new(&initial, &confidence, aif, factor);
        timings.push((
            "to working resolution".to_string(),
            t.elapsed().as_secs_f64(),
        ));
        if params.dual.region_edges {
            edges = region_edges(
                source,
                params,
                Grid {
                    initial: &mut low.initial.data,
                    confidence: &mut low.confidence,
                    guide: &low.guide,
                    factor,
                    edges: &scale.edges,
                },
                step_warps,
                exposure_factors,
                edge_responses.take(),
                progress,
                timings,
            )?;
        }
        let (_, reg) = dual_regularise(
            low.initial,
            &low.confidence,
            &low.guide,
            &scale.median,
            rof,
            params,
            progress,
            timings,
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
    Ok(Regularisation {
        initial,
        unreliable,
        reg,
        edges,
    })
}

/// What [`fit_and_credibility`] makes: the two full-size maps of a `w`×`h` frame and, with
/// the thin-lens bound, the pixels that break it.
struct Fitted {
    initial: Plane,
    credibility: Plane,
    /// The pixels the thin-lens bound makes the faintest data (docs/design.md#thin-lens-bound).
    faint: Option<Vec<bool>>,
}

/// How much the stack breathes: the largest |1 − s_k| over the steps' registered scales (0
/// without registration).
fn breathing(alignment: Option<&[Similarity]>) -> f64 {
    alignment.map_or(0.0, |a| breathing_of(a.iter().map(|s| s.scale)))
}

/// Per sample point, the fit of the fused curve (the depth, focus steps; with
/// [`DualParams::joint_fit_depth`](crate::DualParams::joint_fit_depth) the joint thin-lens
/// fit's where the pixel is measured data) and the credibility ([`dual_credibility`]), each
/// pixel of a coarser grid taking its block's; then the thin-lens bound on the apertures'
/// peaks. `f_numbers`: the stack's, where known.
fn fit_and_credibility(
    tracker: &CurveTracker<FIT_HALF>,
    peaks: AperturePeaks,
    f_numbers: Option<&[f64]>,
    breathing: f64,
    params: &DepthParams,
    scale: &WindowScale,
    (w, h): (usize, usize),
    (n, m): (usize, usize),
) -> Fitted {
    let npx = w * h;
    let grid = scale.grid;
    let (gw, s) = (grid.cols(), grid.stride);
    // Straight into the two maps: no pair vector (192 MB at 24 MP) and no second pass.
    // Per row: the fit in lanes (fit_mean_sigma_into), then the credibility per pixel.
    // Both written in full: the pooled planes of the pass will do (no fresh pages).
    // On a coarser grid, per grid row the fit into scratch rows, then the rows of its
    // blocks from them.
    let (mut initial, mut credibility) = (buffers::take_f32(npx), buffers::take_f32(npx));
    let curve_scale = single_curve_scale(params.dual.operator);
    let threshold = params.credibility_threshold;
    // The joint thin-lens fit, where its windows were kept: its apertures' relative
    // curvatures (from the f-numbers, else from the stack itself).
    let joint = peaks.windows.as_ref().map(|windows| {
        let kappa = joint_fit::kappa_from_f_numbers(f_numbers, m).unwrap_or_else(|| {
            joint_fit::calibrate_kappa(&peaks.best, &peaks.k, &peaks.sum, windows, n)
        });
        (windows, kappa)
    });
    // Under focus breathing a narrow aperture's peak weighs less (breathing_contrast_factors).
    let contrast_factor = breathing_contrast_factors(f_numbers, m, breathing);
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
                // No per-pixel allocation: the apertures' argmax and contrast read in place.
                let apertures = (0..m).map(|a| {
                    (
                        peaks.k[a][i] as f32,
                        contrast_factor[a] * peak_contrast(peaks.best[a][i], peaks.sum[a][i], n),
                    )
                });
                let own = || curve_credibility(fit_sigma, tracker.peak_ratio(i), n, curve_scale);
                let k = tracker.best_k[i] as usize;
                let credibility = dual_credibility(apertures, m, k == 0 || k + 1 == n, own);
                cred_row[x] = credibility;
                // Only where the pixel is measured data (the fill ignores the others' depth).
                let joint_mean = joint
                    .as_ref()
                    .filter(|_| credibility <= threshold && params.gaussian_fit)
                    .and_then(|(windows, kappa)| {
                        joint_fit::fit_pixel(windows, &peaks.best, &peaks.k, kappa, i)
                    })
                    .map(|f| {
                        f.depth
                            .clamp(fit_mean - 1.5, fit_mean + 1.5)
                            .clamp(0.0, (n - 1) as f32)
                    });
                mean_row[x] = match joint_mean {
                    Some(depth) => depth,
                    None if params.gaussian_fit => fit_mean,
                    None => tracker.best_k[i] as f32,
                };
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
    drop(joint);
    // The thin-lens bound on each pixel's widest and narrowest peaks.
    let faint = (params.dual.thin_lens_bound && m > 1).then(|| {
        let (wide, narrow) = joint_fit::extreme_apertures(f_numbers, m);
        let (best, sum, cred) = (&peaks.best, &peaks.sum, &credibility);
        joint_fit::bound_mask(
            npx,
            |i| {
                let g = grid.index(i % w, i / w);
                (best[wide][g], best[narrow][g], sum[wide][g] / n as f32)
            },
            |i| cred[i] <= threshold,
        )
    });
    Fitted {
        initial: Plane::from_vec(w, h, initial),
        credibility: Plane::from_vec(w, h, credibility),
        faint,
    }
}
