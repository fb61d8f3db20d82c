//! The second look at textureless regions (docs/design.md#textureless): the band along
//! their outline measured again from the widest apertures' colour responses, summed per
//! focus step and warped by the step's registration as in the focus pass.

use std::time::Instant;

use rayon::prelude::*;

use crate::align::{Resampler, Similarity};
use crate::buffers;
use crate::image::{Frame, Plane, RgbImage};
use crate::source::{FrameSource, LoadRequest};
use crate::textureless::{
    apply as apply_edges, colour_response, frame_rows_read, grey_response, wide_apertures, Band,
    EdgeParams, EdgeReport,
};

use super::{check_rows, DepthParams, PipelineError, Progress};

/// The maps [`region_edges`] works on: the measured depth and its confidence on the working
/// grid (`factor`× smaller than the frames), the all-in-focus guide of that grid and the
/// focus window radius there.
pub(super) struct Grid<'a> {
    pub(super) initial: &'a mut [f32],
    pub(super) confidence: &'a mut [f32],
    pub(super) guide: &'a RgbImage,
    pub(super) factor: usize,
    pub(super) edges: &'a EdgeParams,
}

/// Per focus step, the sum of its wide apertures' colour responses
/// ([`crate::textureless::colour_response`]), added in the order of `wide` whatever order
/// the step's frames come in, so that the sum is the same bit for bit whether the focus pass
/// made the responses or [`region_edges`] decoded the frames again. (The band's colour-guided
/// means and the step's warp are linear: the means of the sum are the sum of the means.)
pub(super) struct StepResponses {
    wide: Vec<usize>,
    pending: Vec<Option<Plane>>,
}

impl StepResponses {
    pub(super) fn new(wide: Vec<usize>) -> Self {
        let pending = wide.iter().map(|_| None).collect();
        StepResponses { wide, pending }
    }

    /// Takes aperture `a`'s response in the current step; the step's sum once every wide
    /// aperture of it is in.
    pub(super) fn push(&mut self, a: usize, response: Plane) -> Option<Plane> {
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
/// factor `gain`, or (a source without colour) of its luma, already scaled by that factor
/// (made a plane where it is held as codes).
pub(super) fn edge_response(
    fr: &mut Frame,
    height: usize,
    gain: f32,
    factor: usize,
    rows: &[bool],
) -> Plane {
    match &fr.rgb {
        Some(rgb) => colour_response(rgb, height, gain, factor, rows),
        None => grey_response(fr.luma.make_plane(), height, 1.0, factor, rows),
    }
}

/// The re-measurement of textureless regions' edges ([`crate::textureless`]): selects the
/// band and rewrites the band's data in place from each focus step's summed colour response
/// of the widest apertures ([`StepResponses`]), warped by the step's registration as in the
/// focus pass. `responses`: those sums, made in the focus pass; `None`: the widest apertures'
/// colour frames are streamed once more for them. Returns `None` when there is nothing to
/// measure (no unreliable region).
#[allow(clippy::too_many_arguments)]
pub(super) fn region_edges(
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
    let edge_params = grid.edges;
    let band = Band::select(grid.confidence, grid.guide, edge_params);
    if band.is_empty() {
        return Ok(None);
    }
    let f_numbers = source.f_numbers();
    let wide = wide_apertures(f_numbers.as_deref(), m, edge_params);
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
                        .load(k, a, LoadRequest::new(true).first_rows(need))
                        .map_err(PipelineError::Source)?;
                    check_rows(&fr, k, a, (w, h), need)?;
                    let gain = exposure_factors[k * m + a];
                    if fr.rgb.is_none() {
                        // As the focus pass sees it.
                        fr.luma.scale(gain);
                    }
                    Ok(edge_response(
                        &mut fr,
                        h,
                        gain,
                        grid.factor,
                        &source_rows[k],
                    ))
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
        edge_params,
    );
    timings.push(("textureless edges".to_string(), t.elapsed().as_secs_f64()));
    Ok(Some(EdgeReport {
        frames: n * wide.len(),
        ..report
    }))
}
