//! Per-aperture focus peak (thesis §3.2.4; docs/design.md#thesis-peak), streamed over the focus
//! steps.
//!
//! For each pixel and aperture the tracker keeps the running argmax k* of the focus function
//! F_k and the values at k*−1, k*, k*+1, updated in place as the frames of that aperture
//! arrive in focus order. So memory is O(pixels) per aperture, independent of the number of
//! focus steps. The peak is then refined by the 3-point Gaussian through ln F:
//! μ = k* + (ln F₋ − ln F₊) / (2 (ln F₋ − 2 ln F₀ + ln F₊)), with ln(F + 1e-12); μ = k* at the
//! ends of the range or where the curvature |ln F₋ − 2 ln F₀ + ln F₊| < 1e-9. Units: focus steps.

use rayon::prelude::*;

use crate::image::Plane;

/// Offset inside the logarithm, for F in luma² with luma in [0, 1].
pub(crate) const LN_EPSILON: f64 = 1e-12;
/// Below this |curvature| of ln F the fit falls back to k*.
pub(crate) const MIN_CURVATURE: f64 = 1e-9;

/// 3-point Gaussian peak through (k*−1, f_prev), (k*, f_peak), (k*+1, f_next).
/// `f_prev`/`f_next` are `None` at the ends of the range.
#[inline]
pub fn gaussian_3pt(k_star: usize, f_prev: Option<f32>, f_peak: f32, f_next: Option<f32>) -> f32 {
    let (Some(fm), Some(fp)) = (f_prev, f_next) else {
        return k_star as f32;
    };
    let lm = (fm as f64 + LN_EPSILON).ln();
    let l0 = (f_peak as f64 + LN_EPSILON).ln();
    let lp = (fp as f64 + LN_EPSILON).ln();
    let curvature = lm - 2.0 * l0 + lp;
    if curvature.abs() < MIN_CURVATURE {
        return k_star as f32;
    }
    (k_star as f64 + (lm - lp) / (2.0 * curvature)) as f32
}

/// One pixel's update of [`PeakTracker`] at step `k` with value `v`; true at a new maximum.
#[inline(always)]
fn peak_step(
    k: u32,
    v: f32,
    best: &mut f32,
    best_k: &mut u32,
    before: &mut f32,
    after: &mut f32,
    last: &mut f32,
) -> bool {
    let new_max = v > *best;
    if new_max {
        *before = *last;
        *best = v;
        *best_k = k;
        *after = f32::NAN;
    } else if k > 0 && *best_k == k - 1 {
        *after = v;
    }
    *last = v;
    new_max
}

/// Running per-pixel peak state of one aperture's focus functions.
#[derive(Clone, Debug)]
pub struct PeakTracker {
    /// Pixels across.
    pub width: usize,
    /// Pixels down.
    pub height: usize,
    /// Number of focus steps seen so far.
    pub steps_seen: usize,
    /// F at k* (the running maximum).
    pub best: Vec<f32>,
    /// k* (first index of the maximum, as argmax).
    pub best_k: Vec<u32>,
    /// F at k* − 1 (NaN when k* = 0).
    pub before: Vec<f32>,
    /// F at k* + 1 (NaN until seen, or when k* is the last step).
    pub after: Vec<f32>,
    /// F of the previous focus step.
    pub last: Vec<f32>,
}

impl PeakTracker {
    /// A tracker of `width` × `height` pixels before any focus step.
    pub fn new(width: usize, height: usize) -> Self {
        let n = width * height;
        PeakTracker {
            width,
            height,
            steps_seen: 0,
            best: vec![f32::NEG_INFINITY; n],
            best_k: crate::buffers::filled(n, 0),
            before: vec![f32::NAN; n],
            after: vec![f32::NAN; n],
            last: vec![f32::NAN; n],
        }
    }

    /// Bytes of state per pixel (for the memory-design test).
    pub const BYTES_PER_PIXEL: usize = 4 * 4 + 4;

    /// Feeds the focus measure of the next focus step (steps must arrive in order 0, 1, 2, …).
    /// Returns, per pixel, whether this step became the new maximum (used to gather the
    /// colour at the peak in the same pass).
    pub fn update(&mut self, f: &Plane, mut on_new_max: impl FnMut(usize)) {
        assert_eq!(
            (f.width, f.height),
            (self.width, self.height),
            "focus measure size"
        );
        let k = self.steps_seen as u32;
        for i in 0..f.data.len() {
            if peak_step(
                k,
                f.data[i],
                &mut self.best[i],
                &mut self.best_k[i],
                &mut self.before[i],
                &mut self.after[i],
                &mut self.last[i],
            ) {
                on_new_max(i);
            }
        }
        self.steps_seen += 1;
    }

    /// [`PeakTracker::update`] without the callback, rows in parallel; the same state.
    pub fn update_parallel(&mut self, f: &Plane) {
        assert_eq!(
            (f.width, f.height),
            (self.width, self.height),
            "focus measure size"
        );
        let (k, w) = (self.steps_seen as u32, self.width.max(1));
        f.data
            .par_chunks(w)
            .zip(self.best.par_chunks_mut(w))
            .zip(self.best_k.par_chunks_mut(w))
            .zip(self.before.par_chunks_mut(w))
            .zip(self.after.par_chunks_mut(w))
            .zip(self.last.par_chunks_mut(w))
            .for_each(|(((((fr, best), best_k), before), after), last)| {
                for x in 0..fr.len() {
                    peak_step(
                        k,
                        fr[x],
                        &mut best[x],
                        &mut best_k[x],
                        &mut before[x],
                        &mut after[x],
                        &mut last[x],
                    );
                }
            });
        self.steps_seen += 1;
    }

    /// Gaussian-refined peak μ per pixel (focus steps).
    pub fn gaussian_means(&self) -> Plane {
        let data = (0..self.best.len())
            .map(|i| {
                let opt = |v: f32| if v.is_nan() { None } else { Some(v) };
                gaussian_3pt(
                    self.best_k[i] as usize,
                    opt(self.before[i]),
                    self.best[i],
                    opt(self.after[i]),
                )
            })
            .collect();
        Plane::from_vec(self.width, self.height, data)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(super) fn gaussian(k: f64, mu: f64, sigma: f64, amp: f64) -> f32 {
        (amp * (-(k - mu) * (k - mu) / (2.0 * sigma * sigma)).exp()) as f32
    }

    #[test]
    fn three_point_fit_returns_exact_gaussian_mean() {
        for &(mu, sigma) in &[(5.3, 1.7), (5.0, 0.8), (4.6, 3.0), (7.49, 2.2)] {
            let k = (mu as f64).round() as usize;
            let f = |k: usize| gaussian(k as f64, mu, sigma, 0.01);
            let est = gaussian_3pt(k, Some(f(k - 1)), f(k), Some(f(k + 1)));
            assert!((est as f64 - mu).abs() < 1e-4, "mu {mu}: {est}");
        }
    }

    #[test]
    fn ends_and_flat_curves_fall_back_to_argmax() {
        assert_eq!(gaussian_3pt(0, None, 1.0, Some(0.5)), 0.0);
        assert_eq!(gaussian_3pt(9, Some(0.5), 1.0, None), 9.0);
        assert_eq!(gaussian_3pt(4, Some(1.0), 1.0, Some(1.0)), 4.0);
    }

    #[test]
    fn streaming_tracker_equals_whole_curve_fit() {
        // Pixels with sampled Gaussians of different means, one frame at a time.
        let mus = [0.2f64, 3.7, 6.1, 9.0, 4.4];
        let n = 10;
        let mut t = PeakTracker::new(mus.len(), 1);
        for k in 0..n {
            let f = Plane::from_vec(
                mus.len(),
                1,
                mus.iter()
                    .map(|&m| gaussian(k as f64, m, 1.5, 1.0))
                    .collect(),
            );
            t.update(&f, |_| {});
        }
        let est = t.gaussian_means();
        for (i, &m) in mus.iter().enumerate() {
            let k_star = (0..n)
                .max_by(|&a, &b| {
                    gaussian(a as f64, m, 1.5, 1.0).total_cmp(&gaussian(b as f64, m, 1.5, 1.0))
                })
                .unwrap();
            assert_eq!(t.best_k[i] as usize, k_star);
            if k_star > 0 && k_star < n - 1 {
                assert!(
                    (est.data[i] as f64 - m).abs() < 1e-3,
                    "{m} → {}",
                    est.data[i]
                );
            } else {
                assert_eq!(est.data[i], k_star as f32);
            }
        }
    }

    #[test]
    fn ties_keep_the_first_maximum() {
        let mut t = PeakTracker::new(1, 1);
        for v in [0.1f32, 0.5, 0.5, 0.2] {
            t.update(&Plane::from_vec(1, 1, vec![v]), |_| {});
        }
        assert_eq!(t.best_k[0], 1);
        assert_eq!(t.before[0], 0.1);
        assert_eq!(t.after[0], 0.5);
    }
}

/// Result of the windowed Gaussian fit at one pixel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GaussianFit {
    /// Peak position, focus steps.
    pub mean: f32,
    /// Width, focus steps (NaN when the curve is not concave there).
    pub sigma: f32,
    /// Peak height of the fitted Gaussian (units of F).
    pub amplitude: f32,
    /// Weighted RMS residual of ln F about the fit.
    pub residual: f32,
}

/// Weighted least-squares Gaussian (docs/design.md#fit) through samples `(t, F)` around the
/// argmax at offset 0: a parabola a + b·t + c·t² fitted to ln F with weights F² (Guo 2011's
/// weighting, which trusts the peak over the noisy tails). Falls back to the 3-point rule
/// when fewer than three samples exist and to t = 0 when the parabola is not concave. The
/// mean is clamped to [−1, 1] around the argmax.
pub fn gaussian_fit_window(samples: &[(f32, f32)]) -> (f32, f32, f32, f32) {
    fit_window(samples, true)
}

/// The mean offset and σ of [`gaussian_fit_window`], without its residual.
pub(crate) fn gaussian_fit_mean_sigma(samples: &[(f32, f32)]) -> (f32, f32) {
    let (t, sigma, _, _) = fit_window(samples, false);
    (t, sigma)
}

/// [`gaussian_fit_window`]; the residual is 0 unless `with_residual`. The logs are taken in
/// f32 (logf: a relative error of ~1e-7 in F, far below any frame's noise), the sums in f64.
#[inline(always)]
fn fit_window(samples: &[(f32, f32)], with_residual: bool) -> (f32, f32, f32, f32) {
    let mut s = [0f64; 5];
    let mut r = [0f64; 3];
    let peak = samples.iter().map(|p| p.1).fold(0f32, f32::max).max(1e-30) as f64;
    // Each sample's log, taken once for the fit and its residual (on the stack for the
    // short windows of the streaming tracker).
    let mut stack = [0f64; 16];
    let mut heap = Vec::new();
    let logs: &mut [f64] = if samples.len() <= stack.len() {
        &mut stack[..samples.len()]
    } else {
        heap.resize(samples.len(), 0.0);
        &mut heap
    };
    for (l, &(_, f)) in logs.iter_mut().zip(samples) {
        *l = (f + LN_EPSILON as f32).ln() as f64;
    }
    let inv_peak = 1.0 / peak;
    for (&(t, f), &l) in samples.iter().zip(logs.iter()) {
        let (t, f) = (t as f64, f as f64 * inv_peak);
        let wgt = f * f;
        let mut tp = 1.0;
        for q in s.iter_mut() {
            *q += wgt * tp;
            tp *= t;
        }
        r[0] += wgt * l;
        r[1] += wgt * l * t;
        r[2] += wgt * l * t * t;
    }
    if samples.len() < 3 {
        return (0.0, f32::NAN, peak as f32, 0.0);
    }
    // Solve the symmetric [s0 s1 s2; s1 s2 s3; s2 s3 s4] [a b c]ᵀ = r by Cramer's rule,
    // written with the matrix's cofactors (each shared by the three unknowns).
    let c00 = s[2] * s[4] - s[3] * s[3];
    let c01 = s[2] * s[3] - s[1] * s[4];
    let c02 = s[1] * s[3] - s[2] * s[2];
    let c11 = s[0] * s[4] - s[2] * s[2];
    let c12 = s[1] * s[2] - s[0] * s[3];
    let c22 = s[0] * s[2] - s[1] * s[1];
    let det = s[0] * c00 + s[1] * c01 + s[2] * c02;
    if det.abs() < 1e-18 {
        return (0.0, f32::NAN, peak as f32, 0.0);
    }
    let inv_det = 1.0 / det;
    let a = (c00 * r[0] + c01 * r[1] + c02 * r[2]) * inv_det;
    let b = (c01 * r[0] + c11 * r[1] + c12 * r[2]) * inv_det;
    let c = (c02 * r[0] + c12 * r[1] + c22 * r[2]) * inv_det;
    let residual = if with_residual {
        let (mut num, mut den) = (0f64, 0f64);
        for (&(t, f), &l) in samples.iter().zip(logs.iter()) {
            let (t, f) = (t as f64, f as f64 * inv_peak);
            let wgt = f * f;
            let e = l - (a + b * t + c * t * t);
            num += wgt * e * e;
            den += wgt;
        }
        (num / den.max(1e-300)).sqrt()
    } else {
        0.0
    };
    if c >= -MIN_CURVATURE {
        return (0.0, f32::NAN, peak as f32, residual as f32);
    }
    let mean = (-b / (2.0 * c)).clamp(-1.0, 1.0);
    let sigma = (-1.0 / (2.0 * c)).sqrt();
    let amplitude = (a - b * b / (4.0 * c)).exp();
    (mean as f32, sigma as f32, amplitude as f32, residual as f32)
}

/// One pixel's update of [`CurveTracker`] at step `k` with value `v`; true at a new maximum.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn curve_step<const HALF: usize>(
    k: u32,
    v: f32,
    best: &mut f32,
    best_k: &mut u32,
    before: &mut [f32; HALF],
    after: &mut [f32; HALF],
    recent: &mut [f32; HALF],
    sum: &mut f32,
) -> bool {
    *sum += v;
    let new_max = v > *best;
    if new_max {
        *best = v;
        *best_k = k;
        *before = *recent;
        *after = [f32::NAN; HALF];
    } else {
        let d = (k - *best_k) as usize;
        if d >= 1 && d <= HALF {
            after[d - 1] = v;
        }
    }
    for j in (1..HALF).rev() {
        recent[j] = recent[j - 1];
    }
    if HALF > 0 {
        recent[0] = v;
    }
    new_max
}

/// `a` where the mask is all ones, `b` where it is zero.
#[inline(always)]
fn select(mask: u32, a: f32, b: f32) -> f32 {
    f32::from_bits((a.to_bits() & mask) | (b.to_bits() & !mask))
}

/// [`curve_step`] on `N` pixels at once (N = the slices' length), written with masks.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn step_lanes<const HALF: usize, const N: usize>(
    k: u32,
    v: &[f32],
    best: &mut [f32],
    best_k: &mut [u32],
    sum: &mut [f32],
    before: &mut [[f32; HALF]],
    after: &mut [[f32; HALF]],
    recent: &mut [[f32; HALF]],
    peaked: &mut [bool],
) {
    let (v, best, best_k, sum) = (&v[..N], &mut best[..N], &mut best_k[..N], &mut sum[..N]);
    let (before, after, recent) = (&mut before[..N], &mut after[..N], &mut recent[..N]);
    let peaked = &mut peaked[..N];
    // Field by field over the lanes, each a loop of its own (so that it vectorises, the
    // interleaved [f32; HALF] fields included); per pixel the same reads and writes, in the
    // same order of dependence, as curve_step.
    let (mut up, mut d) = ([0u32; N], [0u32; N]);
    for x in 0..N {
        sum[x] += v[x];
        up[x] = ((v[x] > best[x]) as u32).wrapping_neg();
        // Steps since the peak so far (k ≥ best_k always); only read where not up.
        d[x] = k.wrapping_sub(best_k[x]);
    }
    for j in 0..HALF {
        for x in 0..N {
            let here = ((d[x] == j as u32 + 1) as u32).wrapping_neg();
            after[x][j] = select(up[x], f32::NAN, select(here, v[x], after[x][j]));
            before[x][j] = select(up[x], recent[x][j], before[x][j]);
        }
    }
    for x in 0..N {
        best[x] = select(up[x], v[x], best[x]);
        best_k[x] = (k & up[x]) | (best_k[x] & !up[x]);
        peaked[x] = up[x] != 0;
    }
    for j in (1..HALF).rev() {
        for x in 0..N {
            recent[x][j] = recent[x][j - 1];
        }
    }
    if HALF > 0 {
        for x in 0..N {
            recent[x][0] = v[x];
        }
    }
}

/// One row of a [`CurveTracker`]'s state (see [`CurveTracker::par_rows`]).
pub(crate) struct CurveRow<'a, const HALF: usize> {
    /// The step being fed: the tracker's `steps_seen`.
    k: u32,
    best: &'a mut [f32],
    best_k: &'a mut [u32],
    before: &'a mut [[f32; HALF]],
    after: &'a mut [[f32; HALF]],
    recent: &'a mut [[f32; HALF]],
    sum: &'a mut [f32],
}

impl<const HALF: usize> CurveRow<'_, HALF> {
    /// Feeds the whole row its values of the step being fed, `peaked[x]` set where the curve
    /// peaks anew: [`CurveTracker::update`]'s per-pixel step on every pixel, the same state,
    /// but without branches (every field is a select), so that the row runs without
    /// mispredictions or index checks.
    /// The row then expects the next step: a caller may feed several steps to a row while it
    /// is in cache, and then calls [`CurveTracker::finish_step`] once per step.
    /// With AVX2 and HALF = 2 (the pipeline's), whole lanes of eight by intrinsics
    /// ([`step_lanes_half2_avx2`]; criterion `curve tracker update 720x480`,
    /// docs/performance.md#kernels). (The same source compiled for AVX2 was slower: the
    /// compiler made its selects masked stores, slow on AMD's cores.)
    pub fn step_row(&mut self, values: &[f32], peaked: &mut [bool]) {
        let n = values.len();
        let k = self.k;
        let (best, best_k, sum) = (
            &mut self.best[..n],
            &mut self.best_k[..n],
            &mut self.sum[..n],
        );
        let (before, after, recent) = (
            &mut self.before[..n],
            &mut self.after[..n],
            &mut self.recent[..n],
        );
        let peaked = &mut peaked[..n];
        // Lanes of 8 pixels, every field a bitwise select on the lane's mask (so the lanes
        // vectorise), then the rest of the row the same way.
        const L: usize = 8;
        let full = n - n % L;
        let (v0, v1) = values.split_at(full);
        let (b0, b1) = best.split_at_mut(full);
        let (k0, k1) = best_k.split_at_mut(full);
        let (s0, s1) = sum.split_at_mut(full);
        let (bf0, bf1) = before.split_at_mut(full);
        let (af0, af1) = after.split_at_mut(full);
        let (r0, r1) = recent.split_at_mut(full);
        let (p0, p1) = peaked.split_at_mut(full);
        #[cfg(target_arch = "x86_64")]
        let start = if HALF == 2 && crate::simd::has_avx2() {
            // The [f32; 2] fields as plain floats, two a pixel.
            let flat = |f: &mut [[f32; HALF]]| {
                // SAFETY: [f32; HALF] is HALF contiguous f32s.
                unsafe {
                    std::slice::from_raw_parts_mut(f.as_mut_ptr() as *mut f32, f.len() * HALF)
                }
            };
            let (bf, af, r) = (flat(&mut bf0[..]), flat(&mut af0[..]), flat(&mut r0[..]));
            // SAFETY: the CPU has AVX2 (checked just above); every slice holds `full` pixels.
            unsafe { step_lanes_half2_avx2(k, v0, b0, k0, s0, bf, af, r, p0) };
            full
        } else {
            0
        };
        #[cfg(not(target_arch = "x86_64"))]
        let start = 0;
        for (((((((v, b), bk), s), bf), af), r), p) in v0[start..]
            .chunks_exact(L)
            .zip(b0[start..].chunks_exact_mut(L))
            .zip(k0[start..].chunks_exact_mut(L))
            .zip(s0[start..].chunks_exact_mut(L))
            .zip(bf0[start..].chunks_exact_mut(L))
            .zip(af0[start..].chunks_exact_mut(L))
            .zip(r0[start..].chunks_exact_mut(L))
            .zip(p0[start..].chunks_exact_mut(L))
        {
            step_lanes::<HALF, L>(k, v, b, bk, s, bf, af, r, p);
        }
        let m = n - full;
        for x in 0..m {
            let one = |x: usize| x..x + 1;
            step_lanes::<HALF, 1>(
                k,
                &v1[one(x)],
                &mut b1[one(x)],
                &mut k1[one(x)],
                &mut s1[one(x)],
                &mut bf1[one(x)],
                &mut af1[one(x)],
                &mut r1[one(x)],
                &mut p1[one(x)],
            );
        }
        self.k += 1;
    }
}

/// [`step_lanes`] with HALF = 2 on whole lanes of eight pixels with AVX2: `v.len()` pixels (a
/// multiple of 8), the `[f32; 2]` fields as two floats a pixel (`before`, `after`, `recent`:
/// 2·`v.len()` each). The same operations per pixel, each select a blend of the same values.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn step_lanes_half2_avx2(
    k: u32,
    v: &[f32],
    best: &mut [f32],
    best_k: &mut [u32],
    sum: &mut [f32],
    before: &mut [f32],
    after: &mut [f32],
    recent: &mut [f32],
    peaked: &mut [bool],
) {
    use std::arch::x86_64::*;
    let n = v.len();
    assert!(n.is_multiple_of(8));
    assert!(best.len() >= n && best_k.len() >= n && sum.len() >= n && peaked.len() >= n);
    assert!(before.len() >= 2 * n && after.len() >= 2 * n && recent.len() >= 2 * n);
    let kv = _mm256_set1_epi32(k as i32);
    let nan = _mm256_set1_ps(f32::NAN);
    // Pixel p's lane twice, for the two floats of its [f32; 2], in the first four pixels'
    // half and the last four's.
    let (lo, hi) = (
        _mm256_setr_epi32(0, 0, 1, 1, 2, 2, 3, 3),
        _mm256_setr_epi32(4, 4, 5, 5, 6, 6, 7, 7),
    );
    // j + 1 for each float of a pixel's pair.
    let steps = _mm256_setr_epi32(1, 2, 1, 2, 1, 2, 1, 2);
    let mut i = 0;
    while i < n {
        // SAFETY (every load and store): pixels i..i + 8 and floats 2i..2i + 16, within the
        // slices (asserted above).
        let vv = _mm256_loadu_ps(v.as_ptr().add(i));
        let b = _mm256_loadu_ps(best.as_ptr().add(i));
        let s = _mm256_loadu_ps(sum.as_ptr().add(i));
        _mm256_storeu_ps(sum.as_mut_ptr().add(i), _mm256_add_ps(s, vv));
        let up = _mm256_cmp_ps::<_CMP_GT_OQ>(vv, b);
        let bk = _mm256_loadu_si256(best_k.as_ptr().add(i) as *const __m256i);
        let d = _mm256_sub_epi32(kv, bk);
        // best: v > best ? v : best, which vmaxps is to the bit.
        _mm256_storeu_ps(best.as_mut_ptr().add(i), _mm256_max_ps(vv, b));
        let bk = _mm256_castps_si256(crate::simd::opaque(_mm256_castsi256_ps(bk)));
        let nk = _mm256_castps_si256(_mm256_blendv_ps(
            _mm256_castsi256_ps(bk),
            _mm256_castsi256_ps(kv),
            up,
        ));
        _mm256_storeu_si256(best_k.as_mut_ptr().add(i) as *mut __m256i, nk);
        // The flags: the comparison's lanes narrowed to bytes of 0 or 1.
        let m16 = crate::simd::mask_to_i16(up);
        let m8 = _mm_and_si128(_mm_packs_epi16(m16, m16), _mm_set1_epi8(1));
        _mm_storel_epi64(peaked.as_mut_ptr().add(i) as *mut __m128i, m8);
        for (half, idx) in [(0usize, lo), (1, hi)] {
            let at = 2 * i + 8 * half;
            let up2 = _mm256_permutevar8x32_ps(up, idx);
            let v2 = _mm256_permutevar8x32_ps(vv, idx);
            let here = _mm256_castsi256_ps(_mm256_cmpeq_epi32(
                _mm256_permutevar8x32_epi32(d, idx),
                steps,
            ));
            let a = crate::simd::opaque(_mm256_loadu_ps(after.as_ptr().add(at)));
            let a = _mm256_blendv_ps(_mm256_blendv_ps(a, v2, here), nan, up2);
            _mm256_storeu_ps(after.as_mut_ptr().add(at), a);
            let r = _mm256_loadu_ps(recent.as_ptr().add(at));
            let bf = crate::simd::opaque(_mm256_loadu_ps(before.as_ptr().add(at)));
            _mm256_storeu_ps(before.as_mut_ptr().add(at), _mm256_blendv_ps(bf, r, up2));
            // recent becomes [v, recent[0]] per pixel.
            let shifted = _mm256_moveldup_ps(r);
            _mm256_storeu_ps(
                recent.as_mut_ptr().add(at),
                _mm256_blend_ps::<0b0101_0101>(shifted, v2),
            );
        }
        i += 8;
    }
}

crate::avx2_kernel! {
    /// [`CurveTracker::fit_mean_sigma_into`].
    // `!(a < b)` on purpose: NaN must fail each test as the scalar fit's early returns do.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    fn fit_mean_sigma_into[const HALF: usize](
        tracker: &CurveTracker<HALF>,
        start: usize,
        means: &mut [f32],
        sigmas: &mut [f32],
    ) {
        assert_eq!(means.len(), sigmas.len(), "one σ per mean");
        const L: usize = 8;
        // The window's slots in fit order: the argmax, then per j before and after.
        let slots = 2 * HALF + 1;
        assert!(slots <= 16, "windows of at most 16 samples");
        let offset = |s: usize| -> f64 {
            match s {
                0 => 0.0,
                s if s % 2 == 1 => -(s.div_ceil(2) as f64),
                s => (s / 2) as f64,
            }
        };
        // Per slot and lane: F (0 where missing) and ln F (0 where missing); made once, and
        // only the window's slots reset per lane group.
        let mut f = [[0f32; L]; 16];
        let mut logs = [[0f64; L]; 16];
        for (c, (mc, sc)) in means.chunks_mut(L).zip(sigmas.chunks_mut(L)).enumerate() {
            let i0 = start + c * L;
            let lanes = mc.len();
            f[..slots].fill([0f32; L]);
            logs[..slots].fill([0f64; L]);
            let mut count = [0u32; L];
            for j in 0..lanes {
                let i = i0 + j;
                // The argmax is always a sample (as in the window); the others where seen.
                let mut put = |s: usize, v: f32| {
                    f[s][j] = v;
                    logs[s][j] = (v + LN_EPSILON as f32).ln() as f64;
                    count[j] += 1;
                };
                put(0, tracker.best[i]);
                for h in 0..HALF {
                    for (s, v) in [
                        (2 * h + 1, tracker.before[i][h]),
                        (2 * h + 2, tracker.after[i][h]),
                    ] {
                        if !v.is_nan() {
                            put(s, v);
                        }
                    }
                }
            }
            // Element-wise over the 8 lanes (the unused ones compute on zeros), each
            // operation its own loop so that it vectorises; per lane the same operations in
            // the same order as the scalar fit.
            let mut inv_peak = [0f64; L];
            for (j, ip) in inv_peak.iter_mut().enumerate() {
                let peak = (0..slots).map(|s| f[s][j]).fold(0f32, f32::max).max(1e-30);
                *ip = 1.0 / peak as f64;
            }
            let (mut sm, mut r) = ([[0f64; L]; 5], [[0f64; L]; 3]);
            for s in 0..slots {
                let t = offset(s);
                for j in 0..L {
                    let fv = f[s][j] as f64 * inv_peak[j];
                    let (wgt, l) = (fv * fv, logs[s][j]);
                    let mut tp = 1.0;
                    for q in sm.iter_mut() {
                        q[j] += wgt * tp;
                        tp *= t;
                    }
                    r[0][j] += wgt * l;
                    r[1][j] += wgt * l * t;
                    r[2][j] += wgt * l * t * t;
                }
            }
            let (mut t_out, mut s_out) = ([0f32; L], [0f32; L]);
            for j in 0..L {
                let s = |q: usize| sm[q][j];
                let c00 = s(2) * s(4) - s(3) * s(3);
                let c01 = s(2) * s(3) - s(1) * s(4);
                let c02 = s(1) * s(3) - s(2) * s(2);
                let det = s(0) * c00 + s(1) * c01 + s(2) * c02;
                let inv_det = 1.0 / det;
                let c11 = s(0) * s(4) - s(2) * s(2);
                let c12 = s(1) * s(2) - s(0) * s(3);
                let c22 = s(0) * s(2) - s(1) * s(1);
                let (r0, r1, r2) = (r[0][j], r[1][j], r[2][j]);
                let b = (c01 * r0 + c11 * r1 + c12 * r2) * inv_det;
                let cc = (c02 * r0 + c12 * r1 + c22 * r2) * inv_det;
                let mean = (-b / (2.0 * cc)).clamp(-1.0, 1.0);
                let sigma = (-1.0 / (2.0 * cc)).sqrt();
                // The scalar fit's early returns, as comparisons that NaN fails the same way.
                let fitted = count[j] >= 3 && !(det.abs() < 1e-18) && !(cc >= -MIN_CURVATURE);
                // As bitwise selects: written as branches, the AVX2 copy stored them with
                // masked stores, which are slow on AMD's cores.
                let fit = (fitted as u32).wrapping_neg();
                t_out[j] = select(fit, mean as f32, 0.0);
                s_out[j] = select(fit, sigma as f32, f32::NAN);
            }
            for j in 0..lanes {
                mc[j] = tracker.best_k[i0 + j] as f32 + t_out[j];
                sc[j] = s_out[j];
            }
        }
        }
}

/// Running per-pixel state for a windowed Gaussian fit (docs/design.md#fit) of one focus
/// curve: the argmax, the `HALF` samples before and after it, and the curve's sum (for its
/// mean level). Memory is (2 + 3·HALF + 1) values per pixel, independent of the number of
/// focus steps.
#[derive(Clone, Debug)]
pub struct CurveTracker<const HALF: usize> {
    /// Curves across (pixels, or blocks of a [`crate::focus_measure::SampleGrid`]).
    pub width: usize,
    /// Curves down.
    pub height: usize,
    /// Number of focus steps seen so far.
    pub steps_seen: usize,
    /// F at k* (the running maximum; −∞ before the first step).
    pub best: Vec<f32>,
    /// k* (first index of the maximum, as argmax).
    pub best_k: Vec<u32>,
    /// `before[i][j]` = F at k* − 1 − j (NaN when outside the range).
    pub before: Vec<[f32; HALF]>,
    /// `after[i][j]` = F at k* + 1 + j (NaN until seen).
    pub after: Vec<[f32; HALF]>,
    /// The last HALF values, most recent first.
    pub recent: Vec<[f32; HALF]>,
    /// The sum of the curve's values so far (its mean level, with `steps_seen`).
    pub sum: Vec<f32>,
}

impl<const HALF: usize> CurveTracker<HALF> {
    /// A tracker of `width` × `height` curves before any focus step.
    pub fn new(width: usize, height: usize) -> Self {
        let n = width * height;
        CurveTracker {
            width,
            height,
            steps_seen: 0,
            // Written across the cores (see buffers::filled); the zeros too, so that they
            // are not calloc'd.
            best: crate::buffers::filled(n, f32::NEG_INFINITY),
            best_k: crate::buffers::filled(n, 0),
            before: crate::buffers::filled(n, [f32::NAN; HALF]),
            after: crate::buffers::filled(n, [f32::NAN; HALF]),
            recent: crate::buffers::filled(n, [f32::NAN; HALF]),
            sum: crate::buffers::filled(n, 0.0),
        }
    }

    /// Feeds the next focus step's measure; `on_new_max(i)` is called where it is the new peak.
    pub fn update(&mut self, f: &Plane, mut on_new_max: impl FnMut(usize)) {
        assert_eq!(
            (f.width, f.height),
            (self.width, self.height),
            "focus measure size"
        );
        let k = self.steps_seen as u32;
        for i in 0..f.data.len() {
            if curve_step(
                k,
                f.data[i],
                &mut self.best[i],
                &mut self.best_k[i],
                &mut self.before[i],
                &mut self.after[i],
                &mut self.recent[i],
                &mut self.sum[i],
            ) {
                on_new_max(i);
            }
        }
        self.steps_seen += 1;
    }

    /// [`CurveTracker::update`] without the callback, rows in parallel; the same state. The
    /// pixels that peaked anew are those with `best_k == steps_seen − 1` afterwards.
    pub fn update_parallel(&mut self, f: &Plane) {
        assert_eq!(
            (f.width, f.height),
            (self.width, self.height),
            "focus measure size"
        );
        let w = self.width.max(1);
        self.par_rows().zip(f.data.par_chunks(w)).for_each_init(
            Vec::new,
            |peaked, (mut row, fr)| {
                peaked.resize(fr.len(), false);
                row.step_row(fr, peaked);
            },
        );
        self.finish_step();
    }

    /// The state row by row, in parallel, for a caller that feeds step `steps_seen` (and
    /// possibly the next ones, [`CurveRow::step_row`]) inside a row pass of its own, then calls
    /// [`CurveTracker::finish_step`] per step fed; the same state as
    /// [`CurveTracker::update_parallel`].
    pub(crate) fn par_rows(&mut self) -> impl IndexedParallelIterator<Item = CurveRow<'_, HALF>> {
        let (k, w) = (self.steps_seen as u32, self.width.max(1));
        self.best
            .par_chunks_mut(w)
            .zip(self.best_k.par_chunks_mut(w))
            .zip(self.before.par_chunks_mut(w))
            .zip(self.after.par_chunks_mut(w))
            .zip(self.recent.par_chunks_mut(w))
            .zip(self.sum.par_chunks_mut(w))
            .map(
                move |(((((best, best_k), before), after), recent), sum)| CurveRow {
                    k,
                    best,
                    best_k,
                    before,
                    after,
                    recent,
                    sum,
                },
            )
    }

    /// Ends the step fed through `CurveTracker::par_rows` (the pipeline's row step).
    pub fn finish_step(&mut self) {
        self.steps_seen += 1;
    }

    /// The fit at pixel i.
    pub fn fit(&self, i: usize) -> GaussianFit {
        let (samples, n) = self.window(i);
        let (t, sigma, amplitude, residual) = gaussian_fit_window(&samples[..n]);
        GaussianFit {
            mean: self.best_k[i] as f32 + t,
            sigma,
            amplitude,
            residual,
        }
    }

    /// The fit's peak position (focus steps) and σ at pixel i: [`CurveTracker::fit`] without
    /// the amplitude's and the residual's cost.
    pub fn fit_mean_sigma(&self, i: usize) -> (f32, f32) {
        let (samples, n) = self.window(i);
        let (t, sigma) = gaussian_fit_mean_sigma(&samples[..n]);
        (self.best_k[i] as f32 + t, sigma)
    }

    /// [`CurveTracker::fit_mean_sigma`] of the pixels `start..start + means.len()`, bit for
    /// bit, into `means` and `sigmas`: in lanes of 8 pixels, each window's samples in fixed
    /// slots (a missing sample weighs 0 and adds exact zeros to every sum), every early
    /// return a select, so that the lanes run without branches.
    // `!(a < b)` on purpose: NaN must fail each test as the scalar fit's early returns do.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    pub fn fit_mean_sigma_into(&self, start: usize, means: &mut [f32], sigmas: &mut [f32]) {
        fit_mean_sigma_into(self, start, means, sigmas)
    }

    /// The samples (offset, F) around pixel i's argmax, and how many.
    #[inline]
    fn window(&self, i: usize) -> ([(f32, f32); 16], usize) {
        let mut samples = [(0f32, 0f32); 16];
        let mut n = 0;
        samples[n] = (0.0, self.best[i]);
        n += 1;
        for j in 0..HALF {
            if !self.before[i][j].is_nan() {
                samples[n] = (-(j as f32) - 1.0, self.before[i][j]);
                n += 1;
            }
            if !self.after[i][j].is_nan() {
                samples[n] = (j as f32 + 1.0, self.after[i][j]);
                n += 1;
            }
        }
        (samples, n)
    }

    /// The bytes of its per-pixel state.
    pub fn state_bytes(&self) -> usize {
        let n = self.width * self.height;
        n * (3 * std::mem::size_of::<f32>() + 3 * std::mem::size_of::<[f32; HALF]>())
    }

    /// Peak-to-mean ratio of the curve at pixel i (≥ 1; ≈ 1 for a flat, textureless curve).
    pub fn peak_ratio(&self, i: usize) -> f32 {
        let mean = self.sum[i] / self.steps_seen.max(1) as f32;
        if mean > 0.0 {
            self.best[i] / mean
        } else {
            1.0
        }
    }
}

#[cfg(test)]
mod window_tests {
    use super::tests::gaussian;
    use super::*;

    #[test]
    fn windowed_fit_recovers_mean_sigma_and_amplitude_of_a_sampled_gaussian() {
        for &(mu, sigma, amp) in &[(5.3f64, 1.7f64, 0.02f64), (5.0, 0.9, 1.0), (3.6, 3.0, 0.5)] {
            let mut t = CurveTracker::<2>::new(1, 1);
            for k in 0..12 {
                t.update(
                    &Plane::from_vec(1, 1, vec![gaussian(k as f64, mu, sigma, amp)]),
                    |_| {},
                );
            }
            let fit = t.fit(0);
            assert!((fit.mean as f64 - mu).abs() < 1e-3, "{mu}: {fit:?}");
            assert!(
                (fit.sigma as f64 - sigma).abs() < 1e-2 * sigma,
                "{sigma}: {fit:?}"
            );
            assert!(
                (fit.amplitude as f64 - amp).abs() < 1e-2 * amp,
                "{amp}: {fit:?}"
            );
            assert!(fit.residual < 1e-4);
            assert!(t.peak_ratio(0) > 1.0);
        }
    }

    #[test]
    fn windowed_tracker_matches_a_whole_curve_fit_on_noisy_curves() {
        // A plain fit over the full stored curve (the reference) vs the streaming tracker.
        let mut rng = crate::test_rng::Lcg(7);
        let mut rnd = || rng.next();
        for _ in 0..50 {
            let mu = 2.0 + 8.0 * rnd() as f64;
            let curve: Vec<f32> = (0..13)
                .map(|k| gaussian(k as f64, mu, 1.8, 1.0) * (0.95 + 0.1 * rnd()) + 0.01)
                .collect();
            let mut t = CurveTracker::<2>::new(1, 1);
            for &v in &curve {
                t.update(&Plane::from_vec(1, 1, vec![v]), |_| {});
            }
            let ks = (0..13).fold(0, |b, k| if curve[k] > curve[b] { k } else { b });
            let samples: Vec<(f32, f32)> = (ks.saturating_sub(2)..(ks + 3).min(13))
                .map(|k| (k as f32 - ks as f32, curve[k]))
                .collect();
            let (off, ..) = gaussian_fit_window(&samples);
            assert_eq!(t.best_k[0] as usize, ks);
            assert!((t.fit(0).mean - (ks as f32 + off)).abs() < 1e-5);
            // The pipeline's cheaper call gives the same mean and σ, bit for bit.
            assert_eq!(t.fit_mean_sigma(0), (t.fit(0).mean, t.fit(0).sigma));
            assert!(
                (t.fit(0).mean as f64 - mu).abs() < 0.35,
                "{mu} {:?}",
                t.fit(0)
            );
        }
    }

    /// Both copies of the row step: the AVX2 lanes where the CPU has them, and the baseline.
    #[test]
    fn parallel_updates_equal_the_plain_ones() {
        parallel_updates_equal_the_plain_ones_here();
        crate::simd::plain(parallel_updates_equal_the_plain_ones_here);
    }

    fn parallel_updates_equal_the_plain_ones_here() {
        let (w, h) = (37, 23);
        let mut rng = crate::test_rng::Lcg(11);
        let mut rnd = || rng.next();
        let mut plain = PeakTracker::new(w, h);
        let mut fast = PeakTracker::new(w, h);
        let mut cplain = CurveTracker::<2>::new(w, h);
        let mut cfast = CurveTracker::<2>::new(w, h);
        for _ in 0..9 {
            // Coarse values, so that ties occur, and a few NaNs and infinities.
            let f = Plane::from_vec(
                w,
                h,
                (0..w * h)
                    .map(|_| match (rnd() * 40.0) as u32 {
                        0 => f32::NAN,
                        1 => f32::NEG_INFINITY,
                        2 => f32::INFINITY,
                        _ => (rnd() * 6.0).floor(),
                    })
                    .collect(),
            );
            let mut peaked = Vec::new();
            plain.update(&f, |_| {});
            fast.update_parallel(&f);
            cplain.update(&f, |i| peaked.push(i));
            // Odd steps through the row pass (its flags checked), even ones through
            // update_parallel (its best_k checked).
            if cfast.steps_seen % 2 == 1 {
                let flags: Vec<bool> = cfast
                    .par_rows()
                    .zip(f.data.par_chunks(w))
                    .flat_map_iter(|(mut row, fr)| {
                        let mut p = vec![false; w];
                        row.step_row(fr, &mut p);
                        p
                    })
                    .collect();
                cfast.finish_step();
                let fast_peaked: Vec<usize> = (0..w * h).filter(|&i| flags[i]).collect();
                assert_eq!(peaked, fast_peaked);
            } else {
                cfast.update_parallel(&f);
                let k = cfast.steps_seen as u32 - 1;
                // (At step 0 every best_k is 0, peaked or not.)
                if k > 0 {
                    let fast_peaked: Vec<usize> =
                        (0..w * h).filter(|&i| cfast.best_k[i] == k).collect();
                    assert_eq!(peaked, fast_peaked);
                }
            }
        }
        let bits = |v: &[f32]| {
            v.iter()
                .map(|&x| crate::simd::value_bits(x))
                .collect::<Vec<_>>()
        };
        assert_eq!(plain.best_k, fast.best_k);
        assert_eq!(bits(&plain.before), bits(&fast.before));
        assert_eq!(bits(&plain.after), bits(&fast.after));
        assert_eq!(bits(&plain.best), bits(&fast.best));
        assert_eq!(cplain.best_k, cfast.best_k);
        assert_eq!(bits(&cplain.sum), bits(&cfast.sum));
        for i in 0..w * h {
            assert_eq!(bits(&cplain.before[i]), bits(&cfast.before[i]));
            assert_eq!(bits(&cplain.after[i]), bits(&cfast.after[i]));
            assert_eq!(
                format!("{:?}", cplain.fit(i)),
                format!("{:?}", cfast.fit(i))
            );
        }
    }

    #[test]
    fn lane_fit_equals_the_per_pixel_fit_bit_for_bit() {
        // Stacks of 1 to 7 steps (so windows lack samples at either end), peaked curves with
        // noise (concave fits), flat and rising ones, zeros, NaN and infinities; a width that
        // leaves a partial lane, and a start inside the plane.
        let (w, h) = (21, 5);
        let mut rng = crate::test_rng::Lcg(23);
        let mut rnd = || rng.next();
        for steps in 1..=7 {
            let mut t = CurveTracker::<2>::new(w, h);
            let centres: Vec<f32> = (0..w * h).map(|_| rnd() * 8.0 - 1.0).collect();
            let kinds: Vec<u32> = (0..w * h).map(|_| (rnd() * 10.0) as u32).collect();
            for k in 0..steps {
                let f = Plane::from_vec(
                    w,
                    h,
                    (0..w * h)
                        .map(|i| {
                            let d = k as f32 - centres[i];
                            match (kinds[i], (rnd() * 30.0) as u32) {
                                (_, 0) => f32::NAN,
                                (_, 1) => f32::INFINITY,
                                (_, 2) => f32::NEG_INFINITY,
                                (0, _) => 0.0,
                                (1, _) => 0.25,
                                (2, _) => k as f32,
                                _ => (-d * d / 3.0).exp() * 5.0 + rnd() * 0.3,
                            }
                        })
                        .collect(),
                );
                t.update(&f, |_| {});
            }
            for start in [0, 3] {
                let len = w * h - start;
                let (mut means, mut sigmas) = (vec![0f32; len], vec![0f32; len]);
                t.fit_mean_sigma_into(start, &mut means, &mut sigmas);
                let mut fitted = 0;
                for j in 0..len {
                    let (m, s) = t.fit_mean_sigma(start + j);
                    assert_eq!(
                        (
                            crate::simd::value_bits(means[j]),
                            crate::simd::value_bits(sigmas[j])
                        ),
                        (crate::simd::value_bits(m), crate::simd::value_bits(s)),
                        "steps {steps}, pixel {}: lanes ({}, {}), plain ({m}, {s})",
                        start + j,
                        means[j],
                        sigmas[j]
                    );
                    fitted += s.is_finite() as usize;
                }
                if steps >= 3 {
                    assert!(fitted > len / 4, "{fitted} of {len} concave fits");
                }
            }
        }
    }

    #[test]
    fn a_flat_curve_has_ratio_one_and_no_concave_fit() {
        let mut t = CurveTracker::<2>::new(1, 1);
        for _ in 0..8 {
            t.update(&Plane::new(1, 1, 0.3), |_| {});
        }
        assert!((t.peak_ratio(0) - 1.0).abs() < 1e-6);
        assert!(t.fit(0).sigma.is_nan());
        assert_eq!(t.fit(0).mean, 0.0);
    }
}
