//! Accuracy metrics (docs/design.md#metrics) of an estimated focus-index map against ground
//! truth.
//!
//! - focus-step errors: |d − d*| where both are continuous focus indices, which are linear in
//!   dioptres between the steps, so an error of 1 is one focus step measured in dioptres;
//! - metric errors: absrel = mean |z − z*| / z*, rmse_m = sqrt(mean (z − z*)²);
//! - all-in-focus PSNR (dB) against the sharp render, peak 255;
//! - light-field disparity errors (HCI benchmark, Honauer et al. 2016): MSE and RMSE in px,
//!   badpix(0.07) = share of |e| > 0.07 px, bumpiness = 100 · mean min(0.05, ‖∇²e‖_F)
//!   (Frobenius norm of the finite-difference Hessian of the error e).
//!
//! Pixels closer than `border` to the image edge, and pixels whose ground truth is not
//! finite, are excluded.

use serde::Serialize;

use crate::image::{Plane, RgbImage};

/// Errors in focus steps.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct StepMetrics {
    /// Pixels compared: inside the border, a finite truth and a finite estimate.
    pub pixels: usize,
    /// Mean absolute error.
    pub mae_steps: f64,
    /// Root-mean-square error.
    pub rmse_steps: f64,
    /// Median absolute error (the upper one of an even count).
    pub median_steps: f64,
    /// Share of the pixels compared within one focus step.
    pub within_1_step: f64,
    /// Pixels compared that the low-texture mask marks.
    pub low_texture_pixels: usize,
    /// Mean absolute error over those (`None` without a mask or without such pixels).
    pub mae_steps_low_texture: Option<f64>,
    /// Pixels inside the border with a finite truth whose estimate is not finite (not
    /// compared).
    pub nan_pixels: usize,
}

fn inside(i: usize, w: usize, h: usize, border: usize) -> bool {
    let (x, y) = (i % w, i / w);
    x >= border && y >= border && x + border < w && y + border < h
}

/// Focus-step errors of `estimate` against `truth` (both continuous focus indices).
pub fn step_metrics(
    estimate: &Plane,
    truth: &Plane,
    low_texture: Option<&[bool]>,
    border: usize,
) -> StepMetrics {
    assert_eq!(
        (estimate.width, estimate.height),
        (truth.width, truth.height)
    );
    let (w, h) = (truth.width, truth.height);
    let mut errs = Vec::with_capacity(truth.len());
    let (mut lt_sum, mut lt_n, mut nan) = (0f64, 0usize, 0usize);
    for i in 0..truth.len() {
        let t = truth.data[i];
        if !t.is_finite() || !inside(i, w, h, border) {
            continue;
        }
        let e = estimate.data[i];
        if !e.is_finite() {
            nan += 1;
            continue;
        }
        let err = (e - t).abs() as f64;
        errs.push(err);
        if low_texture.is_some_and(|m| m[i]) {
            lt_sum += err;
            lt_n += 1;
        }
    }
    let n = errs.len();
    if n == 0 {
        return StepMetrics {
            nan_pixels: nan,
            ..Default::default()
        };
    }
    let mae = errs.iter().sum::<f64>() / n as f64;
    let rmse = (errs.iter().map(|e| e * e).sum::<f64>() / n as f64).sqrt();
    let within = errs.iter().filter(|&&e| e <= 1.0).count() as f64 / n as f64;
    let mut sorted = errs;
    sorted.sort_by(f64::total_cmp);
    StepMetrics {
        pixels: n,
        mae_steps: mae,
        rmse_steps: rmse,
        median_steps: sorted[n / 2],
        within_1_step: within,
        low_texture_pixels: lt_n,
        mae_steps_low_texture: (lt_n > 0).then(|| lt_sum / lt_n as f64),
        nan_pixels: nan,
    }
}

/// Metric-depth errors: (absrel, rmse_m).
pub fn metric_depth_errors(estimate_m: &Plane, truth_m: &Plane, border: usize) -> (f64, f64) {
    let (w, h) = (truth_m.width, truth_m.height);
    let (mut rel, mut sq, mut n) = (0f64, 0f64, 0usize);
    for i in 0..truth_m.len() {
        let (e, t) = (estimate_m.data[i] as f64, truth_m.data[i] as f64);
        if !(t.is_finite() && t > 0.0 && e.is_finite()) || !inside(i, w, h, border) {
            continue;
        }
        rel += (e - t).abs() / t;
        sq += (e - t) * (e - t);
        n += 1;
    }
    if n == 0 {
        return (f64::NAN, f64::NAN);
    }
    (rel / n as f64, (sq / n as f64).sqrt())
}

/// PSNR in dB of two RGB images (peak 255); infinite when identical.
pub fn psnr_rgb(a: &RgbImage, b: &RgbImage) -> f64 {
    assert_eq!(a.data.len(), b.data.len());
    let mse = a
        .data
        .iter()
        .zip(&b.data)
        .map(|(&x, &y)| ((x as f64) - (y as f64)).powi(2))
        .sum::<f64>()
        / a.data.len().max(1) as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (255.0f64 * 255.0 / mse).log10()
    }
}

/// Linear interpolation of a per-step table at a continuous index, extrapolating at the ends.
pub fn interpolate_table(index: f64, table: &[f64]) -> f64 {
    let n = table.len();
    if n == 1 {
        return table[0];
    }
    let k0 = (index.floor().max(0.0) as usize).min(n - 2);
    let t = index - k0 as f64;
    table[k0] + (table[k0 + 1] - table[k0]) * t
}

/// Disparity errors (HCI benchmark metrics).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct DisparityMetrics {
    /// Pixels compared: inside the border, with a finite error.
    pub pixels: usize,
    /// Mean squared error, px².
    pub mse: f64,
    /// Root-mean-square error, px.
    pub rmse: f64,
    /// Share of the pixels compared with |e| > 0.07 px.
    pub badpix_007: f64,
    /// 100 · mean min(0.05, ‖∇²e‖_F) over the pixels with all eight neighbours (see the
    /// module doc).
    pub bumpiness: f64,
}

/// Disparity metrics of `estimate` against `truth` (px).
pub fn disparity_metrics(estimate: &Plane, truth: &Plane, border: usize) -> DisparityMetrics {
    let (w, h) = (truth.width, truth.height);
    let err: Vec<f64> = (0..truth.len())
        .map(|i| (estimate.data[i] - truth.data[i]) as f64)
        .collect();
    let (mut sq, mut bad, mut n) = (0f64, 0usize, 0usize);
    let (mut bump, mut nb) = (0f64, 0usize);
    for i in 0..truth.len() {
        if !err[i].is_finite() || !inside(i, w, h, border) {
            continue;
        }
        sq += err[i] * err[i];
        bad += (err[i].abs() > 0.07) as usize;
        n += 1;
        let (x, y) = (i % w, i / w);
        if x >= 1 && y >= 1 && x + 1 < w && y + 1 < h {
            let e = |dx: isize, dy: isize| {
                err[((y as isize + dy) as usize) * w + (x as isize + dx) as usize]
            };
            let hxx = e(1, 0) - 2.0 * e(0, 0) + e(-1, 0);
            let hyy = e(0, 1) - 2.0 * e(0, 0) + e(0, -1);
            let hxy = (e(1, 1) - e(1, -1) - e(-1, 1) + e(-1, -1)) / 4.0;
            let fro = (hxx * hxx + hyy * hyy + 2.0 * hxy * hxy).sqrt();
            if fro.is_finite() {
                bump += fro.min(0.05);
                nb += 1;
            }
        }
    }
    if n == 0 {
        return DisparityMetrics::default();
    }
    let mse = sq / n as f64;
    DisparityMetrics {
        pixels: n,
        mse,
        rmse: mse.sqrt(),
        badpix_007: bad as f64 / n as f64,
        bumpiness: if nb > 0 {
            100.0 * bump / nb as f64
        } else {
            0.0
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_metrics_of_known_errors() {
        let truth = Plane::from_vec(4, 1, vec![1.0, 2.0, 3.0, f32::NAN]);
        let est = Plane::from_vec(4, 1, vec![1.5, 4.0, 3.0, 0.0]);
        let m = step_metrics(&est, &truth, Some(&[false, true, true, false]), 0);
        assert_eq!(m.pixels, 3);
        assert!((m.mae_steps - 2.5 / 3.0).abs() < 1e-9);
        assert!((m.within_1_step - 2.0 / 3.0).abs() < 1e-9);
        assert_eq!(m.mae_steps_low_texture, Some(1.0));
    }

    #[test]
    fn metric_and_psnr() {
        let t = Plane::from_vec(2, 1, vec![1.0, 2.0]);
        let e = Plane::from_vec(2, 1, vec![1.1, 1.8]);
        let (absrel, rmse) = metric_depth_errors(&e, &t, 0);
        assert!((absrel - 0.1).abs() < 1e-6);
        assert!((rmse - (0.025f64).sqrt()).abs() < 1e-6);
        let a = RgbImage::from_vec(1, 1, vec![10, 20, 30]);
        let b = RgbImage::from_vec(1, 1, vec![11, 20, 30]);
        assert!((psnr_rgb(&a, &b) - 10.0 * (255.0f64.powi(2) * 3.0).log10()).abs() < 1e-9);
        assert!(psnr_rgb(&a, &a).is_infinite());
    }

    #[test]
    fn disparity_metrics_of_a_constant_offset() {
        let t = Plane::new(8, 8, 0.5);
        let e = Plane::new(8, 8, 0.6);
        let m = disparity_metrics(&e, &t, 0);
        assert!((m.mse - 0.01).abs() < 1e-6);
        assert_eq!(m.badpix_007, 1.0);
        assert!(m.bumpiness < 1e-4, "a constant error is not bumpy");
        assert!((interpolate_table(1.5, &[0.0, 1.0, 3.0]) - 2.0).abs() < 1e-12);
        assert!((interpolate_table(-1.0, &[0.0, 1.0, 3.0]) + 1.0).abs() < 1e-12);
    }
}

/// How well a credibility map ranks the errors (docs/design.md#metrics), and how well the
/// unreliable mask catches the initial map's gross errors.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ConfidenceMetrics {
    /// Sparsification: MAE (focus steps) of the pixels left after removing the given share
    /// of the least credible ones (shares 0, 0.1, …, 0.9), and the oracle's (removing by
    /// true error).
    pub sparsification: Vec<(f64, f64, f64)>,
    /// Area between the sparsification curve and the oracle's (lower is better).
    pub ause: f64,
    /// Share of the initial map's gross errors (> `GROSS_ERROR_STEPS`) that the mask flags.
    pub mask_recall: Option<f64>,
    /// Share of the flagged pixels that are gross errors of the initial map.
    pub mask_precision: Option<f64>,
}

/// A gross error of the initial map, focus steps.
pub const GROSS_ERROR_STEPS: f32 = 2.0;

/// [`ConfidenceMetrics`] of `credibility` (lower = more reliable) and `unreliable` for the
/// errors of `initial` against `truth`.
pub fn confidence_metrics(
    initial: &Plane,
    credibility: &Plane,
    unreliable: &[bool],
    truth: &Plane,
    border: usize,
) -> ConfidenceMetrics {
    let (w, h) = (truth.width, truth.height);
    let mut pairs: Vec<(f32, f32)> = Vec::with_capacity(truth.len());
    let (mut gross, mut flagged, mut caught) = (0usize, 0usize, 0usize);
    for i in 0..truth.len() {
        let (t, e) = (truth.data[i], initial.data[i]);
        if !t.is_finite() || !inside(i, w, h, border) {
            continue;
        }
        let err = if e.is_finite() {
            (e - t).abs()
        } else {
            f32::INFINITY
        };
        let c = credibility.data[i];
        pairs.push((if c.is_finite() { c } else { f32::INFINITY }, err.min(1e6)));
        let g = err > GROSS_ERROR_STEPS;
        gross += g as usize;
        flagged += unreliable[i] as usize;
        caught += (g && unreliable[i]) as usize;
    }
    let n = pairs.len();
    if n == 0 {
        return ConfidenceMetrics::default();
    }
    // Per removed share 0, 0.1, …, 0.9: the MAE of the pixels left, `v` being the errors in
    // the order the pixels are kept (the last removed first).
    let curve = |v: Vec<f32>| -> Vec<f64> {
        let mut prefix = Vec::with_capacity(v.len() + 1);
        prefix.push(0f64);
        for e in v {
            prefix.push(prefix.last().unwrap() + e as f64);
        }
        (0..10)
            .map(|s| {
                let keep = ((n as f64) * (1.0 - s as f64 / 10.0)).round().max(1.0) as usize;
                prefix[keep] / keep as f64
            })
            .collect()
    };
    let mut by_cred = pairs.clone();
    by_cred.sort_by(|a, b| a.0.total_cmp(&b.0));
    let est = curve(by_cred.iter().map(|p| p.1).collect());
    let mut by_err: Vec<f32> = pairs.iter().map(|p| p.1).collect();
    by_err.sort_by(f32::total_cmp);
    let oracle = curve(by_err);
    let sparsification: Vec<(f64, f64, f64)> = (0..10)
        .map(|s| (s as f64 / 10.0, est[s], oracle[s]))
        .collect();
    let ause = sparsification.iter().map(|(_, e, o)| e - o).sum::<f64>() / 10.0;
    ConfidenceMetrics {
        sparsification,
        ause,
        mask_recall: (gross > 0).then(|| caught as f64 / gross as f64),
        mask_precision: (flagged > 0).then(|| caught as f64 / flagged as f64),
    }
}

#[cfg(test)]
mod confidence_tests {
    use super::*;

    #[test]
    fn a_credibility_that_ranks_by_error_has_zero_ause_and_a_perfect_mask() {
        let truth = Plane::from_vec(4, 1, vec![0.0; 4]);
        let initial = Plane::from_vec(4, 1, vec![0.1, 3.0, 0.2, 5.0]);
        let m = confidence_metrics(
            &initial,
            &initial.clone(),
            &[false, true, false, true],
            &truth,
            0,
        );
        assert!(m.ause.abs() < 1e-9, "{m:?}");
        assert_eq!((m.mask_recall, m.mask_precision), (Some(1.0), Some(1.0)));
        // Reversed ranking: worse than the oracle; a mask flagging one good and one bad pixel.
        let reversed = Plane::from_vec(4, 1, vec![9.0, 0.0, 8.0, 1.0]);
        let m = confidence_metrics(&initial, &reversed, &[true, true, false, false], &truth, 0);
        assert!(m.ause > 0.5, "{m:?}");
        assert_eq!((m.mask_recall, m.mask_precision), (Some(0.5), Some(0.5)));
    }
}
