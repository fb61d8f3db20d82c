//! The thesis method, exactly (docs/design.md#thesis).

use std::time::Instant;

use rayon::prelude::*;

use crate::all_in_focus::{grey_to_rgb, AllInFocus};
use crate::buffers;
use crate::credibility::{aperture_spread, unreliable_mask};
use crate::focus_measure::thesis_focus_measure;
use crate::fusion::fuse;
use crate::image::{Plane, RgbImage};
use crate::inspect::FocusSamples;
use crate::luminance::scale_in_place;
use crate::peak::PeakTracker;
use crate::source::{FrameSource, LoadRequest};

use super::frames::stream_frames;
use super::regularise::{regularise, Fill};
use super::{check_size, metres, DepthParams, DepthResult, PipelineError, Progress};

/// The thesis method, exactly (docs/design.md#thesis).
pub(crate) fn thesis_pipeline(
    source: &dyn FrameSource,
    params: &DepthParams,
    progress: &dyn Progress,
) -> Result<DepthResult, PipelineError> {
    let (w, h) = source.size();
    let (n, m) = (source.n_focus(), source.n_apertures());
    let mut timings = Vec::new();
    let t0 = Instant::now();

    // Luminance, focus measure and peaks (docs/design.md#luminance, #thesis-focus-measure,
    // #thesis-peak), streaming.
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
        |_, _, mut fr, _| thesis_focus_measure(fr.luma.make_plane(), &params.focus),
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

    // The peaks' Gaussians, the fusion and the credibility (docs/design.md#thesis-peak,
    // #thesis-fusion, #thesis-credibility).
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

    // Fill and TV (docs/design.md#thesis-inpainting, #thesis-tv).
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

    // All-in-focus (docs/design.md#thesis-all-in-focus): read the colour of the needed focus
    // steps only.
    let t = Instant::now();
    let mut aif = AllInFocus::new(&reg.focus_index, n);
    let steps = aif.needed_steps(n);
    progress.stage("all-in-focus", (steps.len() * m) as u64);
    for &k in &steps {
        let frames: Vec<Result<(Plane, RgbImage), PipelineError>> = (0..m)
            .into_par_iter()
            .map(|a| {
                let fr = source
                    .load(k, a, LoadRequest::new(true))
                    .map_err(PipelineError::Source)?;
                check_size(&fr, k, a, (w, h))?;
                let mut y = fr.luma.into_plane();
                let rgb = fr.rgb.unwrap_or_else(|| grey_to_rgb(&y));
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
