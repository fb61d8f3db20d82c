//! The unreliable pixels filled, then the TV (ROF) regularisation
//! (docs/design.md#thesis-inpainting, #thesis-tv); the dual method's edge-aware median
//! before them (#median, #fill, #weighted-tv).

use std::time::Instant;

use crate::image::{Plane, RgbImage};
use crate::inpaint::{edge_aware_fill, laplace_inpaint, InpaintReport};
use crate::refine::{weighted_median, MedianParams};
use crate::tv::{confidence_weights, rof_chambolle, rof_weighted, RofParams, RofReport};

use super::{DepthParams, Progress};

/// The fill and the TV, shared by the methods (docs/design.md#thesis-inpainting, #thesis-tv,
/// #fill, #weighted-tv): their maps and their reports.
pub(super) struct Regularised {
    pub(super) inpainted: Plane,
    pub(super) focus_index: Plane,
    pub(super) inpaint_report: InpaintReport,
    pub(super) rof_report: RofReport,
    pub(super) rof_params: RofParams,
}

/// How the unreliable pixels are filled.
pub(super) enum Fill<'a> {
    /// Thesis: harmonic (Laplace) fill of the unreliable set.
    Laplace,
    /// Confidence-weighted and edge-aware, guided by the all-in-focus image.
    EdgeAware {
        confidence: &'a [f32],
        guide: &'a RgbImage,
    },
}

pub(super) fn regularise(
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
            edge_aware_fill(initial, confidence, guide, &params.dual.edge_aware)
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

/// The dual method's regularisation on one resolution (docs/design.md#median, #fill,
/// #weighted-tv): the edge-aware median of the measured depth (where `confidence` > 0) with
/// `median`'s window, the confidence-weighted edge-aware fill, and the (pixel-weighted)
/// ROF. Returns the refined measured map and the regularised maps.
#[allow(clippy::too_many_arguments)]
pub(super) fn dual_regularise(
    initial: Plane,
    confidence: &[f32],
    aif: &RgbImage,
    median: &MedianParams,
    rof: RofParams,
    params: &DepthParams,
    progress: &dyn Progress,
    timings: &mut Vec<(String, f64)>,
) -> (Plane, Regularised) {
    let unreliable: Vec<bool> = confidence.iter().map(|&c| !(c > 0.0)).collect();
    // The halo of every occluding edge out, before anything spreads it.
    let initial = if params.dual.edge_median {
        let t = Instant::now();
        let reliable: Vec<bool> = unreliable.iter().map(|&u| !u).collect();
        let refined = weighted_median(&initial, &reliable, aif, median);
        timings.push(("edge-aware median".to_string(), t.elapsed().as_secs_f64()));
        refined
    } else {
        initial
    };
    let rof_weights = params
        .dual
        .weighted_rof
        .then(|| confidence_weights(confidence));
    let fill = if params.dual.edge_aware_fill {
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
