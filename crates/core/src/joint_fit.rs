//! The joint thin-lens fit of one depth to a pixel's whole focus × aperture surface
//! (docs/design.md#joint-fit: one depth explains every aperture), and the thin-lens bound
//! on the apertures' peaks (docs/design.md#thin-lens-bound).
//!
//! For a pixel at depth μ (in focus steps, uniform in dioptres), frame (k, a) has blur
//! c(k, a) = (f²/N_a)·|1/z − 1/s_k| / pitch ∝ |k − μ| / N_a: every aperture sees the same
//! focus profile G, stretched along the focus axis by its f-number,
//! F(k, a) = G((k − μ)·N_ref/N_a). Near the peak, ln F(k, a) ≈ α_a − ½ θ κ_a (k − μ)², with
//! one depth μ and one curvature θ for the whole surface, and κ_a = (N_ref/N_a)² the
//! aperture's curvature relative to the widest's (narrow apertures give wide, flat curves).
//!
//! The pipeline keeps per aperture only its running peak and the two samples beside it
//! ([`ApertureWindows`]), so the fit sees each aperture's curve at its own peak: three
//! samples (two at an end of the bracket). Writing ν = θμ, the model is linear,
//! ln F = α′_a + ν κ_a k − ½ θ κ_a k², with a free α′_a per aperture; eliminating the α′_a
//! leaves a 2 × 2 weighted least-squares system in (ν, θ) ([`joint_fit`]). Its outputs are
//! the depth μ = ν/θ, the depth's standard error (delta method, from the fit's residual
//! pooled with a prior noise level) and the residual itself. With one aperture and three
//! samples the fit is exact and μ is the thesis's 3-point Gaussian (tested).
//!
//! A second, simpler consequence of the same optics ([`bound_mask`]): in focus every
//! aperture sees the same image, and out of focus a narrower aperture blurs less, so at
//! every focus step F(k, a) ≤ F(k, a′) for N_a < N_a′ when the pixel's measure comes from
//! its own texture (G falls with the blur). The apertures' peaks then satisfy
//! max_k F(·, a) ≤ max_k F(·, a′). A window near a strong edge that holds no edge of its own
//! breaks this: the edge's blur spreads into it, more at the wide apertures (its measure
//! *grows* with the blur), and its curves peak where the blur reaches it, often at an end
//! of the bracket, at every wide aperture alike.

use rayon::prelude::*;

use crate::peak::LN_EPSILON;

/// Per aperture and pixel, the samples beside the running peak of the aperture's curve
/// (the peak itself and its index are the pass's per-aperture peak and its step):
/// `[F(k* − 1), F(k* + 1), F(last step)]`, NaN where not (yet) seen.
pub type Window = [f32; 3];

/// The side samples of every aperture's peak, streamed with the frames.
#[derive(Clone, Debug)]
pub struct ApertureWindows {
    /// Per aperture, per pixel of the measure's grid.
    pub windows: Vec<Vec<Window>>,
}

impl ApertureWindows {
    /// `m` apertures' windows over `pixels` sample points, none seen yet.
    pub fn new(m: usize, pixels: usize) -> Self {
        ApertureWindows {
            windows: (0..m)
                .map(|_| crate::buffers::filled(pixels, [f32::NAN; 3]))
                .collect(),
        }
    }
}

/// One aperture's windows split into rows for a row-parallel pass over a frame; a no-op
/// without windows. Each row is taken by one task only (the lock is never contended).
pub struct WindowRows<'a>(Vec<std::sync::Mutex<&'a mut [Window]>>);

impl<'a> WindowRows<'a> {
    /// Aperture `a`'s windows in rows of `row` sample points.
    pub fn new(windows: Option<&'a mut ApertureWindows>, a: usize, row: usize) -> Self {
        WindowRows(match windows {
            Some(w) => w.windows[a]
                .chunks_mut(row.max(1))
                .map(std::sync::Mutex::new)
                .collect(),
            None => Vec::new(),
        })
    }

    /// [`track_row`] on row `y`.
    #[inline]
    pub fn track(&self, y: usize, k: usize, values: &[f32], peak_k: &[u16]) {
        if let Some(r) = self.0.get(y) {
            let mut r = r.lock().unwrap_or_else(|e| e.into_inner());
            track_row(k as u16, values, peak_k, &mut r);
        }
    }
}

/// One row's update at focus step `k`: `values` the aperture's measure, `peak_k` its
/// argmax *after* this step's update (so `peak_k == k` where the step is the new peak,
/// which [`crate::fusion::fold_aperture_row`] sets with a strict `>`, the first maximum
/// kept). The same state as [`crate::peak::PeakTracker`]'s `before`/`after`/`last`.
#[inline]
pub fn track_row(k: u16, values: &[f32], peak_k: &[u16], windows: &mut [Window]) {
    let n = values.len();
    let (peak_k, windows) = (&peak_k[..n], &mut windows[..n]);
    for x in 0..n {
        let v = values[x];
        let w = &mut windows[x];
        let pk = peak_k[x];
        if pk == k {
            w[0] = w[2];
            w[1] = f32::NAN;
        } else if k > 0 && pk == k - 1 {
            w[1] = v;
        }
        w[2] = v;
    }
}

/// One aperture's view of a pixel's curve for the fit: its peak's step, the peak, the
/// samples beside it (NaN outside the bracket), and its relative curvature κ_a.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PeakSamples {
    /// The step of the aperture's peak.
    pub k: f32,
    /// The curve one step before the peak (NaN before the bracket).
    pub before: f32,
    /// The peak.
    pub peak: f32,
    /// The curve one step after the peak (NaN after the bracket).
    pub after: f32,
    /// The aperture's curvature relative to the widest's, κ_a.
    pub kappa: f32,
}

/// What [`joint_fit`] found.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct JointFit {
    /// The depth, focus steps (continuous).
    pub depth: f32,
    /// The widest aperture's curvature θ of ln F (1 / steps²); positive for a peak.
    pub curvature: f32,
    /// Weighted residual sum of squares of ln F about the model.
    pub rss: f32,
    /// Degrees of freedom of the residual (samples − apertures − 2).
    pub dof: u32,
    /// Var(depth) per unit noise variance of ln F (the delta method's J M⁻¹ Jᵀ): the
    /// depth's variance is this times the noise variance.
    pub var_factor: f32,
}

impl JointFit {
    /// The depth's standard error (focus steps) with the residual pooled with a prior
    /// noise variance `prior_var` of ln F worth `prior_dof` degrees of freedom (Bayesian
    /// shrinkage of the per-pixel estimate, which has only a few degrees of freedom).
    pub fn standard_error(&self, prior_var: f32, prior_dof: f32) -> f32 {
        let var = (self.rss + prior_var * prior_dof) / (self.dof as f32 + prior_dof).max(1e-6);
        (self.var_factor * var).sqrt()
    }
}

/// The joint fit over the apertures' peak samples (module docs). Weights: F² relative to
/// the pixel's largest sample (the existing windowed fit's, Guo 2011), so that noisy tails
/// weigh little. `None` where the surface has no concave peak (θ ≤ 0) or the system is
/// singular. The depth is not clamped.
// `!(a > b)` on purpose: NaN must fail each test.
#[allow(clippy::neg_cmp_op_on_partial_ord)]
pub fn joint_fit(apertures: &[PeakSamples]) -> Option<JointFit> {
    let top = apertures
        .iter()
        .map(|p| p.peak)
        .filter(|v| v.is_finite())
        .fold(0f32, f32::max)
        .max(1e-30) as f64;
    // Offsets from a reference step keep the sums well conditioned.
    let k0 = apertures.first()?.k as f64;
    let (mut m00, mut m01, mut m11) = (0f64, 0f64, 0f64);
    let (mut r0, mut r1, mut yy) = (0f64, 0f64, 0f64);
    let (mut samples, mut groups) = (0u32, 0u32);
    for p in apertures {
        let kap = p.kappa as f64;
        // Up to three samples: (t, ln F, w).
        let mut s = [(0f64, 0f64, 0f64); 3];
        let mut len = 0;
        for (dt, f) in [(-1.0, p.before), (0.0, p.peak), (1.0, p.after)] {
            if f.is_finite() && f > 0.0 {
                let t = p.k as f64 + dt - k0;
                let w = (f as f64 / top).powi(2);
                // The log in f32 (a relative error of ~1e-7, far below any frame's noise),
                // as the windowed fit takes it; the sums in f64.
                s[len] = (t, (f + LN_EPSILON as f32).ln() as f64, w);
                len += 1;
            }
        }
        if len < 2 {
            continue;
        }
        let s = &s[..len];
        // The aperture's weighted means of x1 = κt, x2 = −½κt², ln F, removed (α′_a).
        let sw: f64 = s.iter().map(|q| q.2).sum();
        if !(sw > 0.0) {
            continue;
        }
        let x = |t: f64| (kap * t, -0.5 * kap * t * t);
        let (mut mx1, mut mx2, mut ml) = (0f64, 0f64, 0f64);
        for &(t, l, w) in s {
            let (a, b) = x(t);
            mx1 += w * a;
            mx2 += w * b;
            ml += w * l;
        }
        let (mx1, mx2, ml) = (mx1 / sw, mx2 / sw, ml / sw);
        for &(t, l, w) in s {
            let (a, b) = x(t);
            let (d1, d2, dl) = (a - mx1, b - mx2, l - ml);
            m00 += w * d1 * d1;
            m01 += w * d1 * d2;
            m11 += w * d2 * d2;
            r0 += w * d1 * dl;
            r1 += w * d2 * dl;
            yy += w * dl * dl;
        }
        samples += len as u32;
        groups += 1;
    }
    let det = m00 * m11 - m01 * m01;
    if !(det > 1e-18 * (m00 * m11).max(1e-300)) {
        return None;
    }
    let (i00, i01, i11) = (m11 / det, -m01 / det, m00 / det);
    let nu = i00 * r0 + i01 * r1;
    let theta = i01 * r0 + i11 * r1;
    if !(theta > 0.0) {
        return None;
    }
    let mu = nu / theta;
    let rss = (yy - (nu * r0 + theta * r1)).max(0.0);
    // Delta method: ∂μ/∂ν = 1/θ, ∂μ/∂θ = −μ/θ.
    let (j0, j1) = (1.0 / theta, -mu / theta);
    let var_factor = (j0 * j0 * i00 + 2.0 * j0 * j1 * i01 + j1 * j1 * i11).max(0.0);
    Some(JointFit {
        depth: (k0 + mu) as f32,
        curvature: theta as f32,
        rss: rss as f32,
        dof: samples.saturating_sub(groups + 2),
        var_factor: var_factor as f32,
    })
}

/// κ_a = (N_ref / N_a)² for known f-numbers (N_ref the widest), else `None`.
pub fn kappa_from_f_numbers(f_numbers: Option<&[f64]>, m: usize) -> Option<Vec<f32>> {
    let f = f_numbers.filter(|f| f.len() == m && f.iter().all(|v| *v > 0.0 && v.is_finite()))?;
    let widest = f.iter().cloned().fold(f64::INFINITY, f64::min);
    Some(
        f.iter()
            .map(|&n| ((widest / n) * (widest / n)) as f32)
            .collect(),
    )
}

/// κ_a estimated from the data where the f-numbers are unknown (a light field's apertures):
/// per aperture, the median ratio of its 3-point curvature of ln F at its peak to the widest
/// aperture's, over the pixels where both peak at the same step (±1) with a concave window
/// and the aperture's own peak is among its clearest (top 2 % by peak over mean). Clamped
/// to [1e-3, 1]; 1 where too few pixels qualify.
pub fn calibrate_kappa(
    bests: &[Vec<f32>],
    ks: &[Vec<u16>],
    sums: &[Vec<f32>],
    windows: &ApertureWindows,
    n_steps: usize,
) -> Vec<f32> {
    let m = bests.len();
    let curv = |a: usize, i: usize| -> Option<f64> {
        let [b, f, _] = windows.windows[a][i];
        let p = bests[a][i];
        if !(b > 0.0 && f > 0.0 && p > 0.0) {
            return None;
        }
        let c = (b as f64).ln() - 2.0 * (p as f64).ln() + (f as f64).ln();
        (c < 0.0).then_some(c)
    };
    (0..m)
        .map(|a| {
            if a == 0 {
                return 1.0;
            }
            let contrast: Vec<f32> = (0..bests[a].len())
                .map(|i| crate::credibility::peak_contrast(bests[a][i], sums[a][i], n_steps))
                .collect();
            let mut sorted = contrast.clone();
            let q = (sorted.len() * 98 / 100).min(sorted.len().saturating_sub(1));
            if sorted.is_empty() {
                return 1.0;
            }
            let (_, &mut cut, _) = sorted.select_nth_unstable_by(q, f32::total_cmp);
            let mut ratios: Vec<f64> = (0..bests[a].len())
                .filter(|&i| contrast[i] >= cut && (ks[a][i] as i32 - ks[0][i] as i32).abs() <= 1)
                .filter_map(|i| Some(curv(a, i)? / curv(0, i)?))
                .collect();
            if ratios.len() < 50 {
                return 1.0;
            }
            let mid = ratios.len() / 2;
            let (_, &mut r, _) = ratios.select_nth_unstable_by(mid, f64::total_cmp);
            r.clamp(1e-3, 1.0) as f32
        })
        .collect()
}

/// The fill weight of a pixel the thin-lens bound rejects ([`bound_mask`]), relative to
/// the confidence its credibility gives it: the limit of a vanishing weight (the suite's
/// maps are the same from 1e-4 to 1e-5). Such a pixel is measured data only where its
/// region of the guide image holds nothing better: the edge-aware fill takes the region's
/// other pixels wherever they reach it and keeps the pixel's own value where none do (a
/// background seen only beside a bright occluder's blur).
pub const BOUND_WEIGHT: f32 = 1e-4;

/// The thin-lens bound counts where the narrowest aperture misses at least this share of
/// the widest's peak over its curve's mean level, in ln F: ln(peak_w / peak_n) ≥
/// BOUND_SHARE · ln(peak_w / mean_w). A pixel that sees its own texture misses little of it
/// (noise: the suite's such pixels miss 5–25 %); one whose widest peak is an edge's blur
/// misses most (the full-size desk's and steps' 50–160 %). Half, the midpoint: below it,
/// on a plain slanted plane (photograph-like texture, full size) the few measured pixels of
/// its near half were made faint and the plane's error doubled.
pub const BOUND_SHARE: f32 = 0.5;

/// The widest and the narrowest aperture: by f-number where known, else by index (0 is the
/// widest, docs/design.md#notation).
pub fn extreme_apertures(f_numbers: Option<&[f64]>, m: usize) -> (usize, usize) {
    match f_numbers.filter(|f| f.len() == m && m > 0 && f.iter().all(|v| *v > 0.0)) {
        Some(f) => {
            let by = |better: fn(f64, f64) -> bool| {
                (0..m).fold(0, |b, a| if better(f[a], f[b]) { a } else { b })
            };
            (by(|a, b| a < b), by(|a, b| a > b))
        }
        None => (0, m.saturating_sub(1)),
    }
}

/// The thin-lens bound on a pixel's widest and narrowest peaks (module docs): true where
/// `widest / narrowest` exceeds 1, or, where the stack's own ratios over the `reliable`
/// pixels run higher (narrow apertures that lose fine detail to diffraction, a lens soft
/// wide open), their median plus two standard deviations (1.4826 × MAD); and where the
/// narrowest misses at least [`BOUND_SHARE`] of the widest's contrast. `peaks(i)` gives pixel
/// i's (widest peak, narrowest peak, widest curve's mean). NaN or non-positive peaks pass.
pub fn bound_mask(
    len: usize,
    peaks: impl Fn(usize) -> (f32, f32, f32) + Sync,
    reliable: impl Fn(usize) -> bool + Sync,
) -> Vec<bool> {
    let ratio = |i: usize| {
        let (w, n, _) = peaks(i);
        if w > 0.0 && n > 0.0 && w.is_finite() && n.is_finite() {
            w / n
        } else {
            f32::NAN
        }
    };
    let mut typical: Vec<f32> = (0..len)
        .into_par_iter()
        .filter(|&i| reliable(i))
        .map(ratio)
        .filter(|r| r.is_finite())
        .collect();
    let median = |v: &mut [f32]| {
        let mid = v.len() / 2;
        *v.select_nth_unstable_by(mid, f32::total_cmp).1
    };
    let tau = if typical.is_empty() {
        1.0
    } else {
        let med = median(&mut typical);
        let mut dev: Vec<f32> = typical.iter().map(|r| (r - med).abs()).collect();
        // Two standard deviations (1.4826 MAD) above the typical ratio.
        (med + 2.0 * 1.4826 * median(&mut dev)).max(1.0)
    };
    (0..len)
        .into_par_iter()
        .map(|i| {
            let r = ratio(i);
            let (w, _, mean) = peaks(i);
            r > tau && r.ln() >= BOUND_SHARE * (w / mean).ln().max(0.0)
        })
        .collect()
}

/// [`joint_fit`] at pixel `i` of the measure's grid: per aperture its peak's step (`ks`),
/// the peak (`bests`) and its `windows`, with the relative curvatures `kappa`.
pub fn fit_pixel(
    windows: &ApertureWindows,
    bests: &[Vec<f32>],
    ks: &[Vec<u16>],
    kappa: &[f32],
    i: usize,
) -> Option<JointFit> {
    const MAX: usize = 32;
    let m = bests.len().min(MAX);
    let mut p = [PeakSamples {
        k: 0.0,
        before: f32::NAN,
        peak: f32::NAN,
        after: f32::NAN,
        kappa: 1.0,
    }; MAX];
    for (a, s) in p.iter_mut().enumerate().take(m) {
        let [before, after, _] = windows.windows[a][i];
        *s = PeakSamples {
            k: ks[a][i] as f32,
            before,
            peak: bests[a][i],
            after,
            kappa: kappa[a],
        };
    }
    joint_fit(&p[..m])
}

/// The pooled noise variance of ln F: the median over `fits` of rss / dof (fits with dof > 0).
#[cfg(test)]
pub fn pooled_noise_var(fits: &[Option<JointFit>]) -> Option<f32> {
    let mut v: Vec<f32> = fits
        .par_iter()
        .filter_map(|f| f.filter(|f| f.dof > 0).map(|f| f.rss / f.dof as f32))
        .collect();
    if v.is_empty() {
        return None;
    }
    let mid = v.len() / 2;
    let (_, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    Some(*m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::peak::gaussian_3pt;

    /// The samples of ln F(k, a) = α_a − ½ θ κ_a (k − μ)² around each aperture's argmax.
    fn surface(mu: f64, theta: f64, kappas: &[f32], n: usize, alpha: &[f64]) -> Vec<PeakSamples> {
        kappas
            .iter()
            .zip(alpha)
            .map(|(&kap, &al)| {
                let f = |k: i64| {
                    if k < 0 || k >= n as i64 {
                        f32::NAN
                    } else {
                        let t = k as f64 - mu;
                        (al - 0.5 * theta * kap as f64 * t * t).exp() as f32
                    }
                };
                let ks = (mu.round() as i64).clamp(0, n as i64 - 1);
                PeakSamples {
                    k: ks as f32,
                    before: f(ks - 1),
                    peak: f(ks),
                    after: f(ks + 1),
                    kappa: kap,
                }
            })
            .collect()
    }

    #[test]
    fn exact_surfaces_give_their_depth_and_no_residual() {
        let f = [3.5f64, 4.5, 5.6, 6.3, 8.0, 10.0, 13.0, 14.0, 18.0, 22.0];
        let kap = kappa_from_f_numbers(Some(&f), f.len()).unwrap();
        for &mu in &[0.6f64, 5.5, 12.27, 20.8, 32.4] {
            for m in [1usize, 3, 10] {
                let alpha: Vec<f64> = (0..m).map(|a| -2.0 - 0.1 * a as f64).collect();
                let s = surface(mu, 0.8, &kap[..m], 34, &alpha);
                let fit = joint_fit(&s).expect("a peak");
                assert!(
                    (fit.depth as f64 - mu).abs() < 1e-3,
                    "μ {mu}, m {m}: {fit:?}"
                );
                assert!((fit.curvature as f64 - 0.8).abs() < 1e-3, "{fit:?}");
                assert!(fit.rss < 1e-9, "{fit:?}");
            }
        }
    }

    #[test]
    fn one_aperture_is_the_three_point_gaussian() {
        for &(mu, sigma) in &[(5.3f64, 1.7f64), (5.0, 0.8), (4.6, 3.0), (7.49, 2.2)] {
            let k = mu.round() as usize;
            let g =
                |k: usize| (0.01 * (-(k as f64 - mu).powi(2) / (2.0 * sigma * sigma)).exp()) as f32;
            let three = gaussian_3pt(k, Some(g(k - 1)), g(k), Some(g(k + 1)));
            let fit = joint_fit(&[PeakSamples {
                k: k as f32,
                before: g(k - 1),
                peak: g(k),
                after: g(k + 1),
                kappa: 1.0,
            }])
            .unwrap();
            assert!((fit.depth - three).abs() < 1e-4, "{} vs {three}", fit.depth);
            assert_eq!(fit.dof, 0);
        }
    }

    #[test]
    fn apertures_that_disagree_leave_a_residual_and_a_wide_error() {
        let kap = [1.0f32, 0.6, 0.4];
        let agree = surface(10.2, 0.8, &kap, 34, &[-2.0, -2.0, -2.0]);
        // The second and third apertures' curves moved by 3 steps.
        let mut disagree = agree.clone();
        for p in &mut disagree[1..] {
            let moved = surface(13.2, 0.8, &[p.kappa], 34, &[-2.0])[0];
            *p = moved;
        }
        let (a, d) = (joint_fit(&agree).unwrap(), joint_fit(&disagree).unwrap());
        assert!(a.rss < 1e-9 && d.rss > 1e-3, "{a:?} {d:?}");
        let prior = 1e-4;
        assert!(d.standard_error(prior, 2.0) > 5.0 * a.standard_error(prior, 2.0));
    }

    #[test]
    fn a_curve_cut_off_by_the_end_of_the_bracket_gives_no_depth() {
        // Every aperture peaks at the last step: each window holds a slope only, which fixes
        // θ·(μ − 32.5) and not μ (a depth at the end and one far beyond look alike).
        let kap = [1.0f32, 0.6, 0.4];
        let s = surface(32.7, 0.8, &kap, 34, &[-2.0; 3]);
        assert!(s.iter().all(|p| p.k == 33.0 && p.after.is_nan()));
        assert_eq!(joint_fit(&s), None);
        // A depth half a step further in: every peak lies inside, with a sample beyond it.
        let s2 = surface(32.45, 0.8, &kap, 34, &[-2.0; 3]);
        assert!(s2.iter().all(|p| p.k == 32.0 && p.after.is_finite()));
        let fit = joint_fit(&s2).unwrap();
        assert!((fit.depth - 32.45).abs() < 1e-3, "{fit:?}");
        // Flat or convex: no peak.
        let flat = [PeakSamples {
            k: 5.0,
            before: 1.0,
            peak: 1.0,
            after: 1.0,
            kappa: 1.0,
        }];
        assert_eq!(joint_fit(&flat), None);
    }

    #[test]
    fn the_pooled_noise_is_the_median_per_degree_of_freedom() {
        let fit = |rss: f32, dof: u32| {
            Some(JointFit {
                depth: 0.0,
                curvature: 1.0,
                rss,
                dof,
                var_factor: 1.0,
            })
        };
        let fits = [fit(2.0, 1), fit(6.0, 2), fit(1.0, 0), None, fit(10.0, 2)];
        assert_eq!(pooled_noise_var(&fits), Some(3.0));
        assert_eq!(pooled_noise_var(&[None]), None);
        // No residual of its own: the prior alone.
        let f = fit(0.0, 0).unwrap();
        assert!((f.standard_error(4.0, 2.0) - 2.0).abs() < 1e-6);
    }

    #[test]
    fn the_bound_is_taken_against_the_stacks_own_ratio() {
        // Ratios 0.9 everywhere but three pixels; the bound is 1 (the typical ratio is below).
        let mut r = vec![0.9f32; 100];
        (r[3], r[50], r[70]) = (1.05, 2.0, 0.5);
        let mask = bound_mask(r.len(), |i| (r[i], 1.0, r[i]), |_| true);
        let hit: Vec<usize> = (0..r.len()).filter(|&i| mask[i]).collect();
        assert_eq!(hit, vec![3, 50]);
        // Narrow apertures that lose detail (diffraction): every ratio near 1.3, one at 2.
        let mut rng = crate::test_rng::Lcg(5);
        // Spread ±0.1 about 1.3 (uniform: σ ≈ 0.058).
        let r: Vec<f32> = (0..1000)
            .map(|i| if i == 7 { 2.0 } else { 1.2 + 0.2 * rng.next() })
            .collect();
        let mask = bound_mask(r.len(), |i| (r[i], 1.0, r[i]), |_| true);
        let hit = (0..r.len()).filter(|&i| mask[i]).count();
        assert!(mask[7] && hit < 50, "{hit}");
        // A pixel whose widest curve has a clear peak of its own (10× its mean) and a
        // narrowest peak 10 % lower misses little of that contrast: it passes; one whose
        // widest peak is hardly above its mean, and 10 % above the narrowest's, does not
        // (no reliable pixels: the bound is 1).
        let mask = bound_mask(
            2,
            |i| (1.1, 1.0, if i == 0 { 0.11 } else { 1.0 }),
            |_| false,
        );
        assert_eq!(mask, vec![false, true]);
        // Missing peaks pass.
        assert_eq!(
            bound_mask(
                2,
                |i| if i == 0 {
                    (f32::NAN, 1.0, 1.0)
                } else {
                    (2.0, 0.0, 1.0)
                },
                |_| true
            ),
            vec![false, false]
        );
        assert_eq!(extreme_apertures(Some(&[8.0, 3.5, 22.0]), 3), (1, 2));
        assert_eq!(extreme_apertures(None, 4), (0, 3));
    }

    #[test]
    fn the_row_tracker_keeps_the_samples_beside_the_peak() {
        // Against a PeakTracker fed the same curves.
        let curves: [&[f32]; 4] = [
            &[0.1, 0.5, 0.5, 0.2],
            &[0.9, 0.5, 0.4, 0.2],
            &[0.1, 0.2, 0.3, 0.4],
            &[0.3, 0.2, 0.6, 0.1],
        ];
        let n = curves[0].len();
        let mut t = crate::peak::PeakTracker::new(curves.len(), 1);
        let mut best = vec![f32::NEG_INFINITY; curves.len()];
        let mut best_k = vec![0u16; curves.len()];
        let mut win = vec![[f32::NAN; 3]; curves.len()];
        for k in 0..n {
            let row: Vec<f32> = curves.iter().map(|c| c[k]).collect();
            t.update(
                &crate::image::Plane::from_vec(curves.len(), 1, row.clone()),
                |_| {},
            );
            for x in 0..row.len() {
                if row[x] > best[x] {
                    best[x] = row[x];
                    best_k[x] = k as u16;
                }
            }
            track_row(k as u16, &row, &best_k, &mut win);
        }
        for x in 0..curves.len() {
            let same = |a: f32, b: f32| a == b || (a.is_nan() && b.is_nan());
            assert!(
                same(win[x][0], t.before[x]),
                "{x}: {:?} {}",
                win[x],
                t.before[x]
            );
            assert!(
                same(win[x][1], t.after[x]),
                "{x}: {:?} {}",
                win[x],
                t.after[x]
            );
            assert_eq!(best_k[x] as u32, t.best_k[x]);
        }
    }
}
