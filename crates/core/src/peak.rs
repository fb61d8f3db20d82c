//! Per-aperture focus peak (thesis §3.2.4; DESIGN.md §2 step 3), streamed over the focus steps.
//!
//! For each pixel and aperture the tracker keeps the running argmax k* of the focus function
//! F_k and the values at k*−1, k*, k*+1, updated in place as the frames of that aperture
//! arrive in focus order. So memory is O(pixels) per aperture, independent of the number of
//! focus steps. The peak is then refined by the 3-point Gaussian through ln F:
//! μ = k* + (ln F₋ − ln F₊) / (2 (ln F₋ − 2 ln F₀ + ln F₊)), with ln(F + 1e-12); μ = k* at the
//! ends of the range or where the curvature |ln F₋ − 2 ln F₀ + ln F₊| < 1e-9. Units: focus steps.

use crate::image::Plane;

/// Offset inside the logarithm, for F in luma² with luma in [0, 1].
pub const LN_EPSILON: f64 = 1e-12;
/// Below this |curvature| of ln F the fit falls back to k*.
pub const MIN_CURVATURE: f64 = 1e-9;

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

/// Running per-pixel peak state of one aperture's focus functions.
#[derive(Clone, Debug)]
pub struct PeakTracker {
    pub width: usize,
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
    pub fn new(width: usize, height: usize) -> Self {
        let n = width * height;
        PeakTracker {
            width,
            height,
            steps_seen: 0,
            best: vec![f32::NEG_INFINITY; n],
            best_k: vec![0; n],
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
            let v = f.data[i];
            if v > self.best[i] {
                self.before[i] = self.last[i];
                self.best[i] = v;
                self.best_k[i] = k;
                self.after[i] = f32::NAN;
                on_new_max(i);
            } else if k > 0 && self.best_k[i] == k - 1 {
                self.after[i] = v;
            }
            self.last[i] = v;
        }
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

    /// Integer argmax k* per pixel.
    pub fn argmax(&self) -> Plane {
        Plane::from_vec(
            self.width,
            self.height,
            self.best_k.iter().map(|&k| k as f32).collect(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gaussian(k: f64, mu: f64, sigma: f64, amp: f64) -> f32 {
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
