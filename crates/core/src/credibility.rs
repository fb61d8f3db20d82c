//! Credibility (docs/design.md#thesis-credibility, #credibility), in focus steps, lower
//! is more reliable; a pixel is unreliable where it exceeds T.
//!
//! - The thesis's (eq. 37): the sample standard deviation (N − 1) of the per-aperture peaks
//!   {μ_a} ([`aperture_spread`]); with one aperture there is no spread and it is 0.
//! - The default method's ([`dual_credibility`]): the apertures' peaks weighed by what each
//!   sees ([`peak_contrast`], [`weighted_peak_spread`]), else the fused curve's own width
//!   over contrast ([`curve_credibility`]); with fewer than three apertures, textureless
//!   pixels are unreliable too ([`mark_textureless`]), and so are the pixels that break the
//!   thin-lens bound with a depth no credible neighbour shares ([`isolate_faint`]). From it,
//!   the data confidence the fill and the TV weigh pixels by ([`data_confidence`]).

use crate::image::Plane;

/// Sample standard deviation of the per-aperture peak maps, per pixel.
pub fn aperture_spread(mus: &[Plane]) -> Plane {
    assert!(!mus.is_empty());
    let (w, h) = (mus[0].width, mus[0].height);
    let m = mus.len();
    if m < 2 {
        return Plane::new(w, h, 0.0);
    }
    let data = (0..w * h)
        .map(|i| {
            let mean = mus.iter().map(|p| p.data[i] as f64).sum::<f64>() / m as f64;
            let ss: f64 = mus.iter().map(|p| (p.data[i] as f64 - mean).powi(2)).sum();
            (ss / (m - 1) as f64).sqrt() as f32
        })
        .collect();
    Plane::from_vec(w, h, data)
}

/// Unreliable mask: credibility > threshold (or not finite).
/// Across the cores, in rows (24 MP: 24 M pixels, at the end of the pass).
pub fn unreliable_mask(credibility: &Plane, threshold: f32) -> Vec<bool> {
    use rayon::prelude::*;
    let row = credibility.width.max(1);
    let mut mask = vec![false; credibility.data.len()];
    mask.par_chunks_mut(row)
        .zip(credibility.data.par_chunks(row))
        .for_each(|(m, c)| {
            for (m, &c) in m.iter_mut().zip(c) {
                *m = !(c <= threshold);
            }
        });
    mask
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_end_of_bracket_peak_needs_a_credible_curve_too() {
        // Ten apertures agreeing on step 33 of 34 with good contrast: a spread near 0.
        let agree: Vec<(f32, f32)> = (0..10).map(|_| (33.0, 2.0)).collect();
        let spread = weighted_peak_spread(agree.iter().copied()).unwrap();
        assert!(spread < 0.01, "{spread}");
        // Inside the bracket the spread decides; at an end the fused curve's own credibility
        // (here a wide, flat curve: 4.0) counts when it is the worse.
        assert_eq!(
            dual_credibility(agree.iter().copied(), 10, false, || 4.0),
            spread
        );
        assert_eq!(
            dual_credibility(agree.iter().copied(), 10, true, || 4.0),
            4.0
        );
        // A credible curve at the end keeps the spread.
        assert_eq!(
            dual_credibility(agree.iter().copied(), 10, true, || 0.0),
            spread
        );
        // Fewer than three apertures: the curve alone, at an end or not.
        assert_eq!(
            dual_credibility(agree[..2].iter().copied(), 2, false, || 1.5),
            1.5
        );
        assert_eq!(
            dual_credibility(agree[..2].iter().copied(), 2, true, || 1.5),
            1.5
        );
    }

    #[test]
    fn sample_std_of_known_values() {
        // {2, 4, 4, 4, 5, 5, 7, 9}: sample std = sqrt(32/7).
        let mus: Vec<Plane> = [2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]
            .iter()
            .map(|&v| Plane::new(1, 1, v))
            .collect();
        let c = aperture_spread(&mus);
        assert!((c.data[0] as f64 - (32.0f64 / 7.0).sqrt()).abs() < 1e-5);
        assert_eq!(unreliable_mask(&c, 1.0), vec![true]);
        assert_eq!(unreliable_mask(&Plane::new(1, 1, 0.5), 1.0), vec![false]);
        assert_eq!(
            unreliable_mask(&Plane::new(1, 1, f32::NAN), 1.0),
            vec![true]
        );
        assert_eq!(aperture_spread(&mus[..1]).data, vec![0.0]);
    }
}

/// How much aperture `a`'s focus curve sees at a pixel (docs/design.md#credibility): its
/// peak over its mean level, less one (0 for a flat curve; a noise-only curve stays near
/// the noise's own fluctuation).
#[inline]
pub fn peak_contrast(best: f32, sum: f32, n_steps: usize) -> f32 {
    let mean = sum / n_steps.max(1) as f32;
    if mean > 0.0 && best.is_finite() {
        (best / mean - 1.0).max(0.0)
    } else {
        0.0
    }
}

/// The dual method's credibility with several apertures (docs/design.md#credibility): the
/// spread (focus steps) of the apertures' peaks `(k_a, contrast_a)` about their weighted
/// mean, each weighted by its contrast squared, so that an aperture whose curve sees nothing
/// at this pixel (a narrow one, whose blur hardly changes over the bracket, or one drowned
/// in noise) weighs nothing, where the thesis's equal-weight spread is dominated by those
/// apertures' random argmax. The variance is the reliability-weighted unbiased one (divided
/// by Σw − Σw²/Σw), so that with one aperture that sees and the rest that see nothing it is
/// undefined: `None`, and the caller judges that pixel by its one curve. Lower is more
/// reliable.
pub fn weighted_peak_spread(peaks: impl Iterator<Item = (f32, f32)> + Clone) -> Option<f32> {
    let weight = |c: f32| c * c;
    let (mut sw, mut sw2, mut swk) = (0f64, 0f64, 0f64);
    for (k, c) in peaks.clone() {
        let w = weight(c) as f64;
        sw += w;
        sw2 += w * w;
        swk += w * k as f64;
    }
    if !(sw > 0.0) {
        return None;
    }
    let mean = swk / sw;
    let ss: f64 = peaks
        .map(|(k, c)| weight(c) as f64 * (k as f64 - mean).powi(2))
        .sum();
    let denom = sw - sw2 / sw;
    // Fewer than about 1.5 effective apertures: no spread to speak of.
    if denom < 0.33 * sw {
        return None;
    }
    Some((ss / denom).sqrt() as f32)
}

/// How far focus breathing lowers the weight of a narrow aperture's peak: the exponent q of
/// (N_min / N_a)^q at full breathing ([`breathing_contrast_factors`]).
pub const BREATHING_APERTURE_EXPONENT: f64 = 1.5;

/// The breathing (largest |1 − s_k| over the steps' registered scales) at which
/// [`BREATHING_APERTURE_EXPONENT`] applies in full; less breathing lowers it in proportion.
pub const BREATHING_FULL: f64 = 0.05;

/// Fewer apertures than this keep equal optics ([`breathing_contrast_factors`]): with three
/// or four, lowering the narrow ones leaves many pixels under 1.5 effective apertures, judged
/// by the fused curve alone, and the suite's three-aperture cells lose (docs/robustness.md,
/// change 10).
pub const BREATHING_MIN_APERTURES: usize = 5;

/// How much a stack breathes, from its steps' scales relative to step 0 (registered, or the
/// lens model's): the largest |1 − s_k|, 0 for none.
pub fn breathing_of(scales: impl IntoIterator<Item = f64>) -> f64 {
    scales
        .into_iter()
        .map(|s| (1.0 - s).abs())
        .fold(0.0, f64::max)
}

/// Per aperture, the factor on its peak's contrast γ_a in [`weighted_peak_spread`] under
/// focus breathing (docs/design.md#credibility): (N_min / N_a)^(q·g/2), so that its weight
/// γ_a² falls as (N_min / N_a)^(q·g), with q = [`BREATHING_APERTURE_EXPONENT`] and
/// g = min(1, `breathing` / [`BREATHING_FULL`]), from [`BREATHING_MIN_APERTURES`] apertures
/// on.
///
/// Why: breathing measures each step at another scale, and how a windowed measure answers a
/// change of scale depends on the texture (as m⁻² where it is smooth, hardly or the other way
/// where its detail is at the pixel's size), so after registration every curve carries a
/// trend of its own across the bracket (about ±15 % per pixel at 7 % breathing). A narrow
/// aperture's curve varies little more than that with focus (its blur changes as 1/N per
/// step), so its argmax follows the trend, and its agreement with the others proves less the
/// narrower it is. All ones without breathing, or when the f-numbers are not known.
pub fn breathing_contrast_factors(f_numbers: Option<&[f64]>, m: usize, breathing: f64) -> Vec<f32> {
    breathing_factors(f_numbers, m, breathing, BREATHING_APERTURE_EXPONENT / 2.0)
}

/// The exponent q of (N_min / N_a)^q on the fused curve's weights at full breathing
/// ([`breathing_fused_weights`]).
pub const BREATHING_FUSED_EXPONENT: f64 = 2.0;

/// The fused curve's weights W_a under focus breathing (docs/design.md#combined-curve):
/// `weights` times (N_min / N_a)^(q·g), q = [`BREATHING_FUSED_EXPONENT`], g as in
/// [`breathing_contrast_factors`] (and, as there, unchanged with fewer than
/// [`BREATHING_MIN_APERTURES`] apertures or without f-numbers). The narrow apertures' curves
/// carry breathing's trend into the fused curve as they do into their own argmax. The pass
/// fixes the weights before its first frame, so `breathing` is the lens model's prediction
/// (focal length and focus distances), not the registration's.
pub fn breathing_fused_weights(
    weights: &[f32],
    f_numbers: Option<&[f64]>,
    breathing: f64,
) -> Vec<f32> {
    let f = breathing_factors(
        f_numbers,
        weights.len(),
        breathing,
        BREATHING_FUSED_EXPONENT,
    );
    weights.iter().zip(f).map(|(w, f)| w * f).collect()
}

/// (N_min / N_a)^(exponent·g), g = min(1, |`breathing`| / [`BREATHING_FULL`]), per aperture;
/// all ones without breathing, without f-numbers or with fewer than
/// [`BREATHING_MIN_APERTURES`].
fn breathing_factors(
    f_numbers: Option<&[f64]>,
    m: usize,
    breathing: f64,
    exponent: f64,
) -> Vec<f32> {
    let g = (breathing.abs() / BREATHING_FULL).min(1.0);
    match f_numbers {
        Some(f)
            if f.len() == m
                && m >= BREATHING_MIN_APERTURES
                && g > 0.0
                && f.iter().all(|&n| n.is_finite() && n > 0.0) =>
        {
            let n_min = f.iter().cloned().fold(f64::INFINITY, f64::min);
            f.iter()
                .map(|&n| (n_min / n).powf(exponent * g) as f32)
                .collect()
        }
        _ => vec![1.0; m],
    }
}

/// The default method's credibility of one pixel (focus steps, lower is better): with three
/// or more apertures the contrast-weighted spread of their peaks `(k_a, contrast_a)`
/// ([`weighted_peak_spread`]); with fewer, or where fewer than about 1.5 apertures see
/// anything, the fused curve's own (`own`, see [`curve_credibility`]). Where the fused curve
/// peaks at an end of the bracket (`at_end`) the apertures' argmaxes are clamped there alike
/// (a curve still rising at the end, the blur of a nearby edge spreading into a flat patch,
/// peaks at the end at every aperture), so their agreement proves nothing: the fused curve
/// must be credible too, and the larger of the two counts (docs/design.md#credibility).
#[inline]
pub fn dual_credibility(
    peaks: impl Iterator<Item = (f32, f32)> + Clone,
    n_apertures: usize,
    at_end: bool,
    own: impl FnOnce() -> f32,
) -> f32 {
    if n_apertures >= 3 {
        match weighted_peak_spread(peaks) {
            Some(spread) if at_end => spread.max(own()),
            Some(spread) => spread,
            None => own(),
        }
    } else {
        own()
    }
}

/// A single focus curve's credibility: its Gaussian fit's width (`fit_sigma`, focus steps;
/// not finite: the whole bracket of `n_steps`) over its contrast (`peak_ratio`, the peak over
/// the curve's mean, less one), in the operator's units (`curve_scale`, see
/// [`crate::focus_measure::single_curve_scale`]): a wide or flat curve is unreliable.
#[inline]
pub fn curve_credibility(fit_sigma: f32, peak_ratio: f32, n_steps: usize, curve_scale: f32) -> f32 {
    let contrast = (peak_ratio - 1.0).max(1e-6);
    let sigma = if fit_sigma.is_finite() {
        fit_sigma
    } else {
        n_steps as f32
    };
    sigma / (contrast * curve_scale)
}

/// The data confidence the default method's fill and TV weigh pixels by: none where
/// unreliable, else `gain / (c + 0.05)` (capped at 1000), growing as the credibility `c`
/// improves, and times [`BOUND_WEIGHT`](crate::joint_fit::BOUND_WEIGHT) where `faint` (the
/// pixels that break the thin-lens bound, docs/design.md#thin-lens-bound). Written into
/// `out`, row by row across the cores.
pub fn data_confidence(
    credibility: &Plane,
    unreliable: &[bool],
    faint: Option<&[bool]>,
    gain: f32,
    out: &mut [f32],
) {
    use rayon::prelude::*;
    let w = credibility.width.max(1);
    out.par_chunks_mut(w)
        .zip(credibility.data.par_chunks(w))
        .zip(unreliable.par_chunks(w))
        .enumerate()
        .for_each(|(y, ((out, cred), unrel))| {
            let faint = faint.map(|f| &f[y * w..][..out.len()]);
            for (x, ((o, &c), &u)) in out.iter_mut().zip(cred).zip(unrel).enumerate() {
                *o = if u {
                    0.0
                } else {
                    let weight = if faint.is_some_and(|f| f[x]) {
                        crate::joint_fit::BOUND_WEIGHT
                    } else {
                        1.0
                    };
                    (gain / (c + 0.05)).min(1e3) * weight
                };
            }
        });
}

/// With fewer than three apertures there is no spread of peaks, and a flat, noisy curve can
/// look like a sharp peak: pixels whose all-in-focus texture (`crate::textureless::texture`,
/// judged on the working grid `factor`× smaller at the focus window's `radius` there, so at
/// the scale of the window at any frame size) is below `floor_share` of the image's median
/// are marked unreliable too.
pub fn mark_textureless(
    unreliable: &mut [bool],
    aif: &crate::image::RgbImage,
    factor: usize,
    radius: usize,
    floor_share: f32,
) {
    use rayon::prelude::*;
    let w = aif.width;
    let lw = w.div_ceil(factor);
    let texture = crate::textureless::texture(aif, factor, radius);
    let floor = floor_share * crate::textureless::median(&mut texture.data.clone()).unwrap_or(0.0);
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

#[cfg(test)]
mod weight_tests {
    use super::*;

    /// One pixel's focus curves as the optics shape them (docs/design.md#real-camera): the
    /// blur per focus step falls as 1/N, so the curve's width in steps grows as N, and its
    /// peak over its mean falls. The weight of each aperture's peak must fall with N
    /// accordingly; and when the narrow apertures' argmax is noise, the weighted spread stays
    /// that of the apertures that see, while the thesis's equal-weight spread is dominated by
    /// the noise.
    #[test]
    fn the_weight_of_an_aperture_falls_with_its_f_number_as_the_optics_predict() {
        let f_numbers = [3.5f32, 4.5, 5.6, 7.1, 9.0, 11.0, 14.0, 18.0, 22.0];
        let n = 34usize;
        let mu = 16.3f32;
        let curve = |nf: f32| -> Vec<f32> {
            let width = 1.2 * nf / 3.5;
            (0..n)
                .map(|k| 0.05 + (-(k as f32 - mu).powi(2) / (2.0 * width * width)).exp())
                .collect()
        };
        let contrasts: Vec<f32> = f_numbers
            .iter()
            .map(|&nf| {
                let c = curve(nf);
                let best = c.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
                peak_contrast(best, c.iter().sum(), n)
            })
            .collect();
        for pair in contrasts.windows(2) {
            assert!(
                pair[1] < pair[0],
                "contrast must fall with N: {contrasts:?}"
            );
        }
        // The widest aperture's weight (contrast²) against the narrowest's: the blur per
        // step differs 22/3.5 = 6.3×, the weights by more than that.
        let ratio = (contrasts[0] / contrasts[8]).powi(2);
        assert!(ratio > 6.3, "weight ratio {ratio}");
        // The wide apertures find the peak at 16; the narrow ones (f/14 and beyond), whose
        // curves are nearly flat here, put it anywhere.
        let ks = [16.0f32, 16.0, 17.0, 16.0, 15.0, 16.0, 3.0, 30.0, 8.0];
        let flat = |nf: f32| if nf >= 14.0 { 0.02 } else { 1.0 };
        let peaks = ks
            .iter()
            .zip(&f_numbers)
            .zip(&contrasts)
            .map(|((&k, &nf), &c)| (k, c * flat(nf)));
        let weighted = weighted_peak_spread(peaks).unwrap();
        let mean = ks.iter().sum::<f32>() / ks.len() as f32;
        let equal =
            (ks.iter().map(|k| (k - mean).powi(2)).sum::<f32>() / (ks.len() - 1) as f32).sqrt();
        assert!(weighted < 1.0, "weighted spread {weighted}");
        assert!(equal > 5.0, "equal-weight spread {equal}");
        // One aperture that sees and the rest nothing: no spread to speak of.
        let lone = [(16.0f32, 1.0f32), (3.0, 0.0), (30.0, 0.0)];
        assert_eq!(weighted_peak_spread(lone.into_iter()), None);
    }

    const CANON: [f64; 10] = [3.5, 4.5, 5.6, 6.3, 8.0, 10.0, 13.0, 14.0, 18.0, 22.0];

    /// The breathing factors: ones without breathing, without f-numbers or with fewer than
    /// five apertures; at full breathing the weight (the factor squared) is (N_min/N)^q,
    /// falling with N; half the breathing gives half the exponent.
    #[test]
    fn breathing_lowers_the_narrow_apertures_weight_as_their_f_number_grows() {
        let f = &CANON[..];
        assert_eq!(breathing_contrast_factors(Some(f), 10, 0.0), vec![1.0; 10]);
        assert_eq!(breathing_contrast_factors(None, 10, 0.07), vec![1.0; 10]);
        let three = [3.5, 8.0, 22.0];
        assert_eq!(
            breathing_contrast_factors(Some(&three), 3, 0.07),
            vec![1.0; 3]
        );
        let full = breathing_contrast_factors(Some(f), 10, 0.07);
        for (c, n) in full.iter().zip(f) {
            let want = (3.5 / n).powf(BREATHING_APERTURE_EXPONENT);
            assert!(
                ((c * c) as f64 - want).abs() < 1e-6,
                "{n}: {} against {want}",
                c * c
            );
        }
        assert_eq!(full[0], 1.0);
        assert!(full.windows(2).all(|p| p[1] < p[0]), "{full:?}");
        let half = breathing_contrast_factors(Some(f), 10, BREATHING_FULL / 2.0);
        let want = (3.5f64 / 22.0).powf(BREATHING_APERTURE_EXPONENT / 2.0);
        assert!(((half[9] * half[9]) as f64 - want).abs() < 1e-6);
        // Breathing either way (a stack shot far to near magnifies) counts alike.
        assert_eq!(breathing_contrast_factors(Some(f), 10, -0.07), full);
    }

    /// The fused curve's weights: the given ones without breathing or with three apertures;
    /// at full breathing times (N_min/N)², so that they fall faster than the thesis's 1/a.
    #[test]
    fn breathing_lowers_the_narrow_apertures_share_of_the_fused_curve() {
        let thesis: Vec<f32> = (1..=10).map(|a| 1.0 / a as f32).collect();
        assert_eq!(breathing_fused_weights(&thesis, Some(&CANON), 0.0), thesis);
        assert_eq!(breathing_fused_weights(&thesis, None, 0.07), thesis);
        let three = [1.0f32, 0.5, 1.0 / 3.0];
        assert_eq!(
            breathing_fused_weights(&three, Some(&[3.5, 8.0, 22.0]), 0.07),
            three.to_vec()
        );
        let w = breathing_fused_weights(&thesis, Some(&CANON), 0.07);
        for ((wa, ta), n) in w.iter().zip(&thesis).zip(&CANON) {
            let want = ta * (3.5 / n).powf(BREATHING_FUSED_EXPONENT) as f32;
            assert!((wa - want).abs() < 1e-6, "{n}: {wa} against {want}");
        }
        assert_eq!(w[0], 1.0);
        // f/22 against f/3.5: 1/10 · (3.5/22)² of the widest's weight, 0.25 % of it.
        assert!((w[9] - 0.1 * (3.5f32 / 22.0).powi(2)).abs() < 1e-6);
    }

    /// A breathing stack's pixel: the five wide apertures agree on step 16, the five narrow
    /// ones (f/10 to f/22), whose curves are flat but for the trend breathing left, read the
    /// far end with a fifth to a quarter of the widest's contrast. With equal optics the
    /// spread (4.9 steps) condemns the pixel at the default threshold T = 2.75; with the
    /// breathing factors (2.55) it is credible.
    #[test]
    fn under_breathing_a_trend_in_the_narrow_apertures_does_not_condemn_a_pixel() {
        let ks = [
            16.0f32, 16.0, 17.0, 16.0, 15.0, 33.0, 33.0, 32.0, 33.0, 33.0,
        ];
        let contrasts = [1.2f32, 1.0, 0.8, 0.7, 0.55, 0.3, 0.25, 0.25, 0.2, 0.2];
        let spread = |factors: &[f32]| {
            weighted_peak_spread(
                ks.iter()
                    .zip(&contrasts)
                    .zip(factors)
                    .map(|((&k, &c), &f)| (k, f * c)),
            )
            .expect("enough apertures")
        };
        let equal = spread(&[1.0; 10]);
        let weighted = spread(&breathing_contrast_factors(Some(&CANON), 10, 0.07));
        let t = crate::DepthParams::default().credibility_threshold;
        assert!(equal > t, "equal optics {equal} against T = {t}");
        assert!(
            weighted < t,
            "with the breathing factors {weighted} against T = {t}"
        );
    }
}

/// How far [`isolate_faint`] looks for a credible neighbour, in focus-window radii (the
/// window and the blur beside an edge both scale with the frame; 3, 5 and 8 were measured,
/// docs/robustness.md, change 7).
pub const FAINT_CONTEXT_RADII: usize = 5;

/// The depth difference (focus steps) within which a credible neighbour vouches for a faint
/// pixel in [`isolate_faint`]: the gross error of docs/design.md#metrics.
pub const FAINT_TOLERANCE_STEPS: f32 = 2.0;

/// The pixels that break the thin-lens bound (`faint`, docs/design.md#thin-lens-bound)
/// stay measured data of the faintest weight only where a credible pixel (neither faint nor
/// unreliable) within `radius` px measured about the same depth (within `tolerance` steps):
/// a background seen beside an occluder's blur, whose neighbours see it too. A faint pixel
/// that no credible neighbour vouches for measured the blur of a nearby edge alone (often
/// at an end of the bracket, far from every depth around it) and is made unreliable, to be
/// filled. The neighbourhood is sampled every `radius / 6` px. Returns how many were.
pub fn isolate_faint(
    faint: &mut [bool],
    unreliable: &mut [bool],
    initial: &Plane,
    radius: usize,
    tolerance: f32,
) -> usize {
    use rayon::prelude::*;
    let (w, h) = (initial.width, initial.height);
    let step = (radius / 6).max(1);
    let (f, u, d) = (&*faint, &*unreliable, &initial.data);
    let vouched = |x: usize, y: usize| {
        let depth = d[y * w + x];
        let (y0, y1) = (y.saturating_sub(radius), (y + radius).min(h - 1));
        let (x0, x1) = (x.saturating_sub(radius), (x + radius).min(w - 1));
        (y0..=y1).step_by(step).any(|yy| {
            (x0..=x1).step_by(step).any(|xx| {
                let j = yy * w + xx;
                !f[j] && !u[j] && (d[j] - depth).abs() <= tolerance
            })
        })
    };
    let isolated: Vec<usize> = (0..h)
        .into_par_iter()
        .flat_map_iter(|y| {
            (0..w)
                .filter(move |&x| f[y * w + x] && !u[y * w + x] && !vouched(x, y))
                .map(move |x| y * w + x)
        })
        .collect();
    for &i in &isolated {
        faint[i] = false;
        unreliable[i] = true;
    }
    isolated.len()
}

#[cfg(test)]
mod isolate_faint_tests {
    use super::*;

    /// A 40 × 20 map at depth 10, credible, with a faint pixel at (20, 10) of depth `faint`,
    /// and, where `ring`, the credible pixels within `gap` px of it made unreliable.
    fn case(faint_depth: f32, gap: usize) -> (Vec<bool>, Vec<bool>, Plane) {
        let (w, h) = (40, 20);
        let mut initial = Plane::new(w, h, 10.0);
        let mut faint = vec![false; w * h];
        let mut unreliable = vec![false; w * h];
        let i = 10 * w + 20;
        initial.data[i] = faint_depth;
        faint[i] = true;
        for y in 0..h {
            for x in 0..w {
                let (dx, dy) = (x.abs_diff(20), y.abs_diff(10));
                if (dx, dy) != (0, 0) && dx.max(dy) <= gap {
                    unreliable[y * w + x] = true;
                }
            }
        }
        (faint, unreliable, initial)
    }

    #[test]
    fn a_faint_pixel_its_neighbours_agree_with_stays_faint() {
        let (mut faint, mut unreliable, initial) = case(11.5, 0);
        assert_eq!(
            isolate_faint(&mut faint, &mut unreliable, &initial, 9, 2.0),
            0
        );
        assert!(faint[10 * 40 + 20] && !unreliable[10 * 40 + 20]);
    }

    #[test]
    fn a_faint_pixel_no_neighbour_agrees_with_is_unreliable() {
        let (mut faint, mut unreliable, initial) = case(33.0, 0);
        assert_eq!(
            isolate_faint(&mut faint, &mut unreliable, &initial, 9, 2.0),
            1
        );
        assert!(!faint[10 * 40 + 20] && unreliable[10 * 40 + 20]);
    }

    #[test]
    fn only_credible_neighbours_within_the_radius_vouch() {
        // Every pixel within 9 px unreliable: the agreeing ones beyond do not count...
        let (mut faint, mut unreliable, initial) = case(10.0, 9);
        assert_eq!(
            isolate_faint(&mut faint, &mut unreliable, &initial, 9, 2.0),
            1
        );
        // ...but one credible pixel at the window's edge does.
        let (mut faint, mut unreliable, initial) = case(10.0, 9);
        unreliable[40 + 11] = false; // (11, 1): the window's corner
        assert_eq!(
            isolate_faint(&mut faint, &mut unreliable, &initial, 9, 2.0),
            0
        );
        // Another faint pixel does not vouch (itself vouched for by the credible pixels
        // beyond the ring, it stays faint).
        let (mut faint, mut unreliable, initial) = case(10.0, 9);
        let other = 40 + 11; // (11, 1)
        unreliable[other] = false;
        faint[other] = true;
        assert_eq!(
            isolate_faint(&mut faint, &mut unreliable, &initial, 9, 2.0),
            1
        );
        assert!(unreliable[10 * 40 + 20] && faint[other]);
    }
}
