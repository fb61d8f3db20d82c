//! What a person needs to look inside the result: the focus-measure surface (focus ×
//! aperture, thesis fig. 33/37/40) of a grid of sample pixels with a Gaussian fitted to each
//! curve, and the valid-range mask (depth nearer than the nearest focus step, or beyond the
//! far end of the bracketing, where a focus index says nothing in metres).
//!
//! The samples are recorded during the pipeline's single streaming pass, so the report can
//! show a pixel's whole surface without keeping the focus volume: at most `max_samples`
//! pixels × N × M values.

use rayon::prelude::*;

use crate::image::Plane;
use crate::optics::{hyperfocal_m, FocusScale};
use crate::peak::{gaussian_fit_window, GaussianFit};

/// Focus-measure values of a regular grid of sample pixels, every focus step and aperture.
#[derive(Clone, Debug, PartialEq)]
pub struct FocusSamples {
    /// Sample (c, r) is pixel (c·stride + stride/2, r·stride + stride/2).
    pub stride: usize,
    /// Samples across.
    pub cols: usize,
    /// Samples down.
    pub rows: usize,
    /// Focus steps of each sample's surface.
    pub n_focus: usize,
    /// Apertures of each sample's surface.
    pub n_apertures: usize,
    /// values[(s · n_focus + k) · n_apertures + a] for sample s = r·cols + c.
    pub values: Vec<f32>,
}

impl FocusSamples {
    /// The grid for a `width` × `height` frame with at most about `max_samples` pixels.
    pub fn new(
        width: usize,
        height: usize,
        n_focus: usize,
        n_apertures: usize,
        max_samples: usize,
    ) -> Self {
        let npx = (width * height).max(1) as f64;
        let stride = ((npx / max_samples.max(1) as f64).sqrt().ceil() as usize).max(1);
        let cols = width.div_ceil(stride);
        let rows = height.div_ceil(stride);
        let cols = (0..cols)
            .filter(|c| c * stride + stride / 2 < width)
            .count();
        let rows = (0..rows)
            .filter(|r| r * stride + stride / 2 < height)
            .count();
        FocusSamples {
            stride,
            cols,
            rows,
            n_focus,
            n_apertures,
            values: vec![0.0; cols * rows * n_focus * n_apertures],
        }
    }

    /// Samples: `cols * rows`.
    pub fn len(&self) -> usize {
        self.cols * self.rows
    }

    /// No samples (none were asked for, or the frame is empty).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Pixel coordinates of sample `s`.
    pub fn pixel(&self, s: usize) -> (usize, usize) {
        let (c, r) = (s % self.cols, s / self.cols);
        (
            c * self.stride + self.stride / 2,
            r * self.stride + self.stride / 2,
        )
    }

    /// The sample nearest to pixel (x, y).
    pub fn nearest(&self, x: usize, y: usize) -> usize {
        let c = (x / self.stride).min(self.cols.saturating_sub(1));
        let r = (y / self.stride).min(self.rows.saturating_sub(1));
        r * self.cols + c
    }

    /// Records frame (k, a)'s focus measure at every sample.
    pub fn record(&mut self, k: usize, a: usize, f: &Plane) {
        self.record_by(k, a, |x, y| f.data[y * f.width + x]);
    }

    /// Records frame (k, a)'s focus measure at every sample, as `value(x, y)` gives it.
    pub fn record_by(&mut self, k: usize, a: usize, value: impl Fn(usize, usize) -> f32) {
        let (n, m) = (self.n_focus, self.n_apertures);
        for s in 0..self.len() {
            let (x, y) = self.pixel(s);
            self.values[(s * n + k) * m + a] = value(x, y);
        }
    }

    /// The focus curve of sample `s` at aperture `a`, over the focus steps.
    pub fn curve(&self, s: usize, a: usize) -> Vec<f32> {
        let (n, m) = (self.n_focus, self.n_apertures);
        (0..n).map(|k| self.values[(s * n + k) * m + a]).collect()
    }

    /// The curve of sample `s` combined over apertures with `weights` (the dual method's).
    pub fn combined_curve(&self, s: usize, weights: &[f32]) -> Vec<f32> {
        let (n, m) = (self.n_focus, self.n_apertures);
        (0..n)
            .map(|k| {
                (0..m)
                    .map(|a| weights[a] * self.values[(s * n + k) * m + a])
                    .sum()
            })
            .collect()
    }
}

/// The Gaussian through the samples within `half` steps of a curve's argmax (the thesis's
/// 3-point rule for `half` = 1, the dual method's weighted window for `half` = 2).
pub fn fit_curve(curve: &[f32], half: usize) -> GaussianFit {
    let nan = GaussianFit {
        mean: f32::NAN,
        sigma: f32::NAN,
        amplitude: f32::NAN,
        residual: f32::NAN,
    };
    let Some((k_star, _)) = curve
        .iter()
        .enumerate()
        .filter(|(_, v)| v.is_finite())
        .max_by(|a, b| a.1.total_cmp(b.1))
    else {
        return nan;
    };
    let lo = k_star.saturating_sub(half);
    let hi = (k_star + half).min(curve.len() - 1);
    let samples: Vec<(f32, f32)> = (lo..=hi)
        .filter(|&k| curve[k].is_finite())
        .map(|k| (k as f32 - k_star as f32, curve[k]))
        .collect();
    let (t, sigma, amplitude, residual) = gaussian_fit_window(&samples);
    GaussianFit {
        mean: k_star as f32 + t,
        sigma,
        amplitude,
        residual,
    }
}

/// A pixel of [`DepthResult::range`](crate::DepthResult::range) in range.
pub const IN_RANGE: u8 = 0;
/// At or nearer than the nearest focus step: the focus curve's peak is not bracketed there.
pub const NEARER: u8 = 1;
/// At or beyond the far end: the peak is not bracketed by the last focus step, or the depth
/// is past the widest aperture's hyperfocal distance, where everything farther is as sharp.
pub const BEYOND: u8 = 2;

/// What the lens says about the far limit, when known.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FarLimit {
    /// Focal length, metres.
    pub focal_length_m: f64,
    /// Widest aperture's f-number.
    pub f_number: f64,
    /// Circle of confusion, metres.
    pub coc_m: f64,
}

impl FarLimit {
    /// The widest aperture's hyperfocal distance, metres ([`crate::optics::hyperfocal_m`]).
    pub fn hyperfocal_m(&self) -> f64 {
        hyperfocal_m(self.focal_length_m, self.f_number, self.coc_m)
    }
}

/// Within this many focus steps of either end the final depth counts as at that end.
pub const END_MARGIN: f32 = 0.25;

/// Per pixel: [`IN_RANGE`], [`NEARER`] or [`BEYOND`].
///
/// A measured pixel whose fitted peak (`initial`) lies at or outside the first or last of the
/// `n_focus` steps has a focus curve that only rises toward that end: its depth is at or past
/// that end, not at it (a one-sided fit cannot say how far); so is any pixel whose final
/// depth is within [`END_MARGIN`] of an end (the regularised map of a region past an end
/// settles there). With focus distances and a [`FarLimit`], a final depth past the
/// hyperfocal distance is beyond.
#[cfg(test)]
pub fn range_mask(
    initial: &Plane,
    final_index: &Plane,
    unreliable: &[bool],
    n_focus: usize,
    distances_m: Option<&[f64]>,
    far: Option<FarLimit>,
) -> Vec<u8> {
    range_and_depth(initial, final_index, unreliable, n_focus, distances_m, far).0
}

/// [`range_mask`], and with focus distances the final depth in metres
/// ([`FocusScale::distance_m`] of the final focus index; NaN out of range): one pass, each
/// pixel's distance computed once for both.
pub(crate) fn range_and_depth(
    initial: &Plane,
    final_index: &Plane,
    unreliable: &[bool],
    n_focus: usize,
    distances_m: Option<&[f64]>,
    far: Option<FarLimit>,
) -> (Vec<u8>, Option<Plane>) {
    let last = n_focus.saturating_sub(1) as f32;
    let hyperfocal = far.map(|f| f.hyperfocal_m());
    let scale = distances_m.map(FocusScale::new);
    let (w, h) = (final_index.width, final_index.height);
    let mut range = vec![IN_RANGE; w * h];
    // Every pixel is written: a pooled buffer will do.
    let mut depth = scale.as_ref().map(|_| crate::buffers::take_f32(w * h));
    let row = w.max(1);
    let ends = Ends {
        last,
        scale: scale.as_ref(),
        hyperfocal,
    };
    let rows = final_index
        .data
        .par_chunks(row)
        .zip(initial.data.par_chunks(row))
        .zip(unreliable.par_chunks(row));
    // Per row, the distances of its indices first (FocusScale::distances_m, in lanes), then
    // the flags.
    let distances = |d: &[f32], m: &mut Vec<f64>| {
        m.clear();
        m.resize(d.len(), f64::NAN);
        if let Some(s) = &scale {
            s.distances_m(d, m);
        }
    };
    match depth.as_mut() {
        Some(depth) => rows
            .zip(range.par_chunks_mut(row))
            .zip(depth.par_chunks_mut(row))
            .for_each_init(Vec::new, |m, ((((d, v), u), r), o)| {
                distances(d, m);
                classify_row(&ends, d, v, u, m, r, Some(o))
            }),
        None => {
            rows.zip(range.par_chunks_mut(row))
                .for_each_init(Vec::new, |m, (((d, v), u), r)| {
                    distances(d, m);
                    classify_row(&ends, d, v, u, m, r, None)
                })
        }
    }
    (range, depth.map(|d| Plane::from_vec(w, h, d)))
}

/// What [`range_and_depth`] tells the ends of the range by.
struct Ends<'a> {
    last: f32,
    scale: Option<&'a FocusScale>,
    hyperfocal: Option<f64>,
}

/// One row of [`range_and_depth`]: the flags of final depths `d` (measured `v`, `u`
/// unreliable, distances `m`: NaN without focus distances) into `range`, and the distances
/// in range into `depth` when it is given: [`classify`] per pixel, with AVX2 eight at a time
/// (the same comparisons and conversions, so the same flags and bits).
fn classify_row(
    ends: &Ends<'_>,
    d: &[f32],
    v: &[f32],
    u: &[bool],
    m: &[f64],
    range: &mut [u8],
    depth: Option<&mut [f32]>,
) {
    let n = d.len();
    let (v, u, m, range) = (&v[..n], &u[..n], &m[..n], &mut range[..n]);
    let mut depth = depth.map(|o| &mut o[..n]);
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if crate::simd::has_avx2() {
        // SAFETY: the CPU has AVX2 (checked just above).
        done = unsafe { classify_lanes_avx2(ends, d, v, u, m, range, depth.as_deref_mut()) };
    }
    for x in done..n {
        let (flag, kept) = classify(ends, d[x], v[x], u[x], m[x]);
        range[x] = flag;
        if let Some(o) = depth.as_deref_mut() {
            o[x] = kept;
        }
    }
}

/// [`classify_row`]'s whole lanes of 8 with AVX2; returns how many pixels it did. Every
/// slice is `d`'s length.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn classify_lanes_avx2(
    ends: &Ends<'_>,
    d: &[f32],
    v: &[f32],
    u: &[bool],
    m: &[f64],
    range: &mut [u8],
    mut depth: Option<&mut [f32]>,
) -> usize {
    use std::arch::x86_64::*;
    let whole = d.len() / 8 * 8;
    let abs = _mm256_castsi256_ps(_mm256_set1_epi32(i32::MAX));
    let inf = _mm256_set1_ps(f32::INFINITY);
    let (zero, near_end) = (_mm256_setzero_ps(), _mm256_set1_ps(END_MARGIN));
    let (last, far_end) = (
        _mm256_set1_ps(ends.last),
        _mm256_set1_ps(ends.last - END_MARGIN),
    );
    // Past the hyperfocal distance where both are known (else no distance is: never).
    let hyperfocal = match (ends.hyperfocal, ends.scale) {
        (Some(h), Some(_)) => Some(_mm256_set1_pd(h)),
        _ => None,
    };
    let (one, nan) = (_mm256_set1_pd(1.0), _mm256_set1_ps(f32::NAN));
    for x in (0..whole).step_by(8) {
        // SAFETY: x + 8 ≤ whole ≤ the length of every slice.
        let dv = _mm256_loadu_ps(d.as_ptr().add(x));
        let vv = _mm256_loadu_ps(v.as_ptr().add(x));
        let ub = _mm256_cvtepu8_epi32(_mm_loadl_epi64(u.as_ptr().add(x).cast()));
        let reliable = _mm256_castsi256_ps(_mm256_cmpeq_epi32(ub, _mm256_setzero_si256()));
        let finite_of = |a: __m256| _mm256_cmp_ps::<_CMP_LT_OQ>(_mm256_and_ps(a, abs), inf);
        let measured = _mm256_and_ps(reliable, finite_of(vv));
        let finite = finite_of(dv);
        let nearer = _mm256_and_ps(
            finite,
            _mm256_or_ps(
                _mm256_cmp_ps::<_CMP_LE_OQ>(dv, near_end),
                _mm256_and_ps(measured, _mm256_cmp_ps::<_CMP_LE_OQ>(vv, zero)),
            ),
        );
        let mut beyond = _mm256_or_ps(
            _mm256_cmp_ps::<_CMP_GE_OQ>(dv, far_end),
            _mm256_and_ps(measured, _mm256_cmp_ps::<_CMP_GE_OQ>(vv, last)),
        );
        let (m_lo, m_hi) = (
            _mm256_loadu_pd(m.as_ptr().add(x)),
            _mm256_loadu_pd(m.as_ptr().add(x + 4)),
        );
        if let Some(h) = hyperfocal {
            // The two halves' masks as 1.0 or 0.0 in f32, then a mask again.
            let past = _mm256_set_m128(
                _mm256_cvtpd_ps(_mm256_and_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(m_hi, h), one)),
                _mm256_cvtpd_ps(_mm256_and_pd(_mm256_cmp_pd::<_CMP_GT_OQ>(m_lo, h), one)),
            );
            beyond = _mm256_or_ps(beyond, _mm256_cmp_ps::<_CMP_GT_OQ>(past, zero));
        }
        let beyond = _mm256_andnot_ps(nearer, _mm256_and_ps(finite, beyond));
        let flags = _mm256_or_si256(
            _mm256_and_si256(
                _mm256_castps_si256(nearer),
                _mm256_set1_epi32(NEARER as i32),
            ),
            _mm256_and_si256(
                _mm256_castps_si256(beyond),
                _mm256_set1_epi32(BEYOND as i32),
            ),
        );
        let mut f = [0i32; 8];
        _mm256_storeu_si256(f.as_mut_ptr().cast(), flags);
        for (r, &f) in range[x..x + 8].iter_mut().zip(&f) {
            *r = f as u8;
        }
        if let Some(o) = depth.as_deref_mut() {
            let kept = _mm256_set_m128(_mm256_cvtpd_ps(m_hi), _mm256_cvtpd_ps(m_lo));
            let out = _mm256_blendv_ps(kept, nan, _mm256_or_ps(nearer, beyond));
            _mm256_storeu_ps(o.as_mut_ptr().add(x), out);
        }
    }
    whole
}

/// One pixel of [`classify_row`], of distance `m`: its flag, and its distance where in range
/// (else NaN); the rules [`classify_lanes_avx2`] applies eight at a time.
#[inline(always)]
fn classify(ends: &Ends<'_>, di: f32, v: f32, unreliable: bool, m: f64) -> (u8, f32) {
    let measured = !unreliable & v.is_finite();
    let finite = di.is_finite();
    let nearer = finite & ((di <= END_MARGIN) | (measured & (v <= 0.0)));
    let beyond =
        finite & !nearer & ((di >= ends.last - END_MARGIN) | (measured & (v >= ends.last)));
    let past_hyperfocal = match (ends.hyperfocal, ends.scale) {
        (Some(h), Some(_)) => m > h,
        _ => false,
    };
    let beyond = beyond | (finite & !nearer & past_hyperfocal);
    let flag = if nearer {
        NEARER
    } else if beyond {
        BEYOND
    } else {
        IN_RANGE
    };
    let m = if nearer | beyond { f64::NAN } else { m };
    (flag, m as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_grid_covers_the_frame_within_budget() {
        let s = FocusSamples::new(720, 480, 3, 2, 2500);
        assert_eq!(s.stride, 12);
        assert_eq!((s.cols, s.rows), (60, 40));
        assert!(s.len() <= 2500);
        let (x, y) = s.pixel(s.len() - 1);
        assert!(x < 720 && y < 480);
        assert_eq!(s.nearest(x, y), s.len() - 1);
        assert_eq!(s.nearest(0, 0), 0);
        let tiny = FocusSamples::new(5, 3, 2, 1, 2500);
        assert_eq!((tiny.stride, tiny.len()), (1, 15));
    }

    #[test]
    fn records_the_values_of_the_sampled_pixels() {
        let (w, h) = (40, 30);
        let mut s = FocusSamples::new(w, h, 2, 3, 50);
        for k in 0..2 {
            for a in 0..3 {
                let f = Plane::from_vec(
                    w,
                    h,
                    (0..w * h).map(|i| (i * 10 + k * 3 + a) as f32).collect(),
                );
                s.record(k, a, &f);
            }
        }
        for i in 0..s.len() {
            let (x, y) = s.pixel(i);
            for a in 0..3 {
                let c = s.curve(i, a);
                assert_eq!(
                    c,
                    vec![
                        ((y * w + x) * 10 + a) as f32,
                        ((y * w + x) * 10 + 3 + a) as f32
                    ]
                );
            }
            let comb = s.combined_curve(i, &[1.0, 0.0, 2.0]);
            assert_eq!(comb[0], ((y * w + x) * 10) as f32 * 3.0 + 4.0);
        }
    }

    #[test]
    fn fit_of_a_sampled_gaussian_is_exact() {
        let (mu, sigma) = (6.3f64, 1.4f64);
        let curve: Vec<f32> = (0..15)
            .map(|k| (0.7 * (-(k as f64 - mu).powi(2) / (2.0 * sigma * sigma)).exp()) as f32)
            .collect();
        for half in [1, 2] {
            let fit = fit_curve(&curve, half);
            assert!((fit.mean as f64 - mu).abs() < 1e-3, "{half}: {fit:?}");
            assert!((fit.sigma as f64 - sigma).abs() < 1e-3, "{half}: {fit:?}");
            assert!((fit.amplitude as f64 - 0.7).abs() < 1e-3, "{half}: {fit:?}");
        }
        assert!(fit_curve(&[f32::NAN, f32::NAN], 2).mean.is_nan());
    }

    #[test]
    fn range_mask_marks_unbracketed_peaks_and_the_hyperfocal_limit() {
        let initial = Plane::from_vec(8, 1, vec![0.0, 0.4, 3.0, 9.0, 8.6, f32::NAN, 5.0, 0.0]);
        let final_ = Plane::from_vec(8, 1, vec![0.3, 0.4, 3.0, 8.6, 8.6, 4.0, 0.2, 0.5]);
        let unreliable = [false, false, false, false, false, false, true, true];
        assert_eq!(
            range_mask(&initial, &final_, &unreliable, 10, None, None),
            vec![NEARER, IN_RANGE, IN_RANGE, BEYOND, IN_RANGE, IN_RANGE, NEARER, IN_RANGE]
        );
        // 18 mm at f/3.5 with a 0.019 mm CoC: H = 4.87 m; focus steps out to 10 m.
        let dist: Vec<f64> = crate::optics::focus_distances_m(0.5, 10.0, 10);
        let far = FarLimit {
            focal_length_m: 0.018,
            f_number: 3.5,
            coc_m: crate::optics::COC_APS_C_M,
        };
        let first_beyond = (0..10).find(|&k| dist[k] > far.hyperfocal_m()).unwrap() as f32;
        let d = Plane::from_vec(2, 1, vec![first_beyond - 1.0, first_beyond]);
        assert_eq!(
            range_mask(&d, &d, &[false, false], 10, Some(&dist), Some(far)),
            vec![IN_RANGE, BEYOND]
        );
    }

    /// The flags and distances in lanes, both kernel copies, against the rules one pixel at a
    /// time with [`crate::optics::index_to_distance_m`]: random depths across and past both
    /// ends, NaN and infinite ones, measured and unreliable pixels, rows of every length.
    #[test]
    fn lanes_classify_as_the_rules_per_pixel() {
        let n = 12usize;
        let dist: Vec<f64> = crate::optics::focus_distances_m(0.3, 8.0, n);
        let far = FarLimit {
            focal_length_m: 0.018,
            f_number: 3.5,
            coc_m: crate::optics::COC_APS_C_M,
        };
        let h = far.hyperfocal_m();
        let plain = |di: f32, v: f32, u: bool, scaled: bool, far: bool| -> (u8, f32) {
            let last = (n - 1) as f32;
            let measured = !u && v.is_finite();
            if !di.is_finite() {
                (IN_RANGE, f32::NAN)
            } else if di <= END_MARGIN || (measured && v <= 0.0) {
                (NEARER, f32::NAN)
            } else if di >= last - END_MARGIN || (measured && v >= last) {
                (BEYOND, f32::NAN)
            } else if !scaled {
                (IN_RANGE, f32::NAN)
            } else {
                let m = crate::optics::index_to_distance_m(di as f64, &dist);
                if far && m > h {
                    (BEYOND, f32::NAN)
                } else {
                    (IN_RANGE, m as f32)
                }
            }
        };
        let mut rng = crate::test_rng::Lcg(7);
        for (w, rows) in [(1usize, 3usize), (7, 2), (8, 2), (37, 5), (203, 4)] {
            let mut value = || -> f32 {
                match (rng.next() * 20.0) as u32 {
                    0 => f32::NAN,
                    1 => f32::INFINITY,
                    2 => f32::NEG_INFINITY,
                    3 => 0.25,
                    _ => rng.next() * 14.0 - 1.5,
                }
            };
            let d: Vec<f32> = (0..w * rows).map(|_| value()).collect();
            let v: Vec<f32> = (0..w * rows).map(|_| value()).collect();
            let u: Vec<bool> = (0..w * rows).map(|i| i % 3 == 0).collect();
            let (dp, vp) = (
                Plane::from_vec(w, rows, d.clone()),
                Plane::from_vec(w, rows, v.clone()),
            );
            for (scaled, with_far) in [(false, false), (true, false), (true, true)] {
                let distances = scaled.then_some(&dist[..]);
                let limit = with_far.then_some(far);
                let fast = range_and_depth(&vp, &dp, &u, n, distances, limit);
                let base =
                    crate::simd::plain(|| range_and_depth(&vp, &dp, &u, n, distances, limit));
                for (range, depth) in [fast, base] {
                    assert_eq!(depth.is_some(), scaled);
                    for i in 0..w * rows {
                        let (flag, m) = plain(d[i], v[i], u[i], scaled, with_far);
                        assert_eq!(
                            range[i], flag,
                            "pixel {i} of {w}x{rows}: d {} v {}",
                            d[i], v[i]
                        );
                        if let Some(depth) = &depth {
                            assert_eq!(
                                depth.data[i].to_bits(),
                                m.to_bits(),
                                "pixel {i}: d {}",
                                d[i]
                            );
                        }
                    }
                }
            }
        }
    }
}
