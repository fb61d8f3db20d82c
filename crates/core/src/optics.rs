//! Thin-lens optics (thesis §1.2, docs/design.md#metres). SI units throughout: metres for
//! lengths, dioptres (1/m) for inverse distances; `f_number` is the dimensionless N.
//!
//! - thin lens: 1/f = 1/u + 1/v (u object distance, v image distance);
//! - blur-circle diameter on the sensor for an object at z with the lens focused at s:
//!   c = (f² / N) · |1/z − 1/s| (the small-magnification form used by the simulator);
//! - hyperfocal distance H = f² / (N · CoC).

/// Circle of confusion of an APS-C body such as the Canon 600D, metres.
pub const COC_APS_C_M: f64 = 0.019e-3;

/// Image distance v for an object at `u_m` (thin lens); infinite when u ≤ f.
pub fn image_distance_m(focal_length_m: f64, u_m: f64) -> f64 {
    if u_m <= focal_length_m {
        return f64::INFINITY;
    }
    1.0 / (1.0 / focal_length_m - 1.0 / u_m)
}

/// Blur-circle diameter on the sensor, metres: (f²/N)·|1/z − 1/s|.
pub fn blur_diameter_m(focal_length_m: f64, f_number: f64, z_m: f64, focus_m: f64) -> f64 {
    focal_length_m * focal_length_m / f_number * (1.0 / z_m - 1.0 / focus_m).abs()
}

/// Blur-circle diameter in pixels for a sensor `sensor_width_m` wide imaged on `width_px` pixels.
pub fn blur_diameter_px(
    focal_length_m: f64,
    f_number: f64,
    z_m: f64,
    focus_m: f64,
    sensor_width_m: f64,
    width_px: usize,
) -> f64 {
    blur_diameter_m(focal_length_m, f_number, z_m, focus_m) * width_px as f64 / sensor_width_m
}

/// Hyperfocal distance H = f² / (N · CoC), metres.
pub fn hyperfocal_m(focal_length_m: f64, f_number: f64, coc_m: f64) -> f64 {
    focal_length_m * focal_length_m / (f_number * coc_m)
}

/// `n` focus distances from `near_m` to `far_m`, evenly spaced in dioptres (as a focus motor
/// with a constant step moves the image distance almost linearly in 1/s).
pub fn focus_distances_m(near_m: f64, far_m: f64, n: usize) -> Vec<f64> {
    if n == 1 {
        return vec![near_m];
    }
    let (dn, df) = (1.0 / near_m, 1.0 / far_m);
    (0..n)
        .map(|k| 1.0 / (dn + (df - dn) * k as f64 / (n - 1) as f64))
        .collect()
}

/// Continuous focus index → distance (metres), interpolating linearly in dioptres between
/// the known focus distances of the steps (`distances_m[k]` for step k). Outside the range
/// it extrapolates linearly in dioptres; a non-positive dioptre value (beyond infinity)
/// gives `f64::INFINITY`.
pub fn index_to_distance_m(index: f64, distances_m: &[f64]) -> f64 {
    dioptre_interpolation(index, distances_m, |k| 1.0 / distances_m[k])
}

/// [`index_to_distance_m`] for many pixels: the steps' dioptres are computed once, the same
/// values bit for bit.
#[derive(Clone, Debug)]
pub struct FocusScale {
    distances_m: Vec<f64>,
    dioptres: Vec<f64>,
}

impl FocusScale {
    /// The scale of the focus steps at `distances_m` (metres, one per step).
    pub fn new(distances_m: &[f64]) -> Self {
        FocusScale {
            distances_m: distances_m.to_vec(),
            dioptres: distances_m.iter().map(|&s| 1.0 / s).collect(),
        }
    }

    /// [`index_to_distance_m`]`(index, distances_m)`.
    #[inline(always)]
    pub fn distance_m(&self, index: f64) -> f64 {
        dioptre_interpolation(index, &self.distances_m, |k| self.dioptres[k])
    }

    /// [`FocusScale::distance_m`] of each index (widened to f64), into `out`: with AVX2 four
    /// at a time (the floor, the steps' dioptres gathered, the division), the same operations
    /// in the same order, so the same bits.
    pub fn distances_m(&self, index: &[f32], out: &mut [f64]) {
        assert_eq!(index.len(), out.len());
        #[cfg(target_arch = "x86_64")]
        if self.dioptres.len() >= 2 && crate::simd::has_avx2() {
            // SAFETY: the CPU has AVX2 (checked just above).
            unsafe { self.distances_m_avx2(index, out) };
            return;
        }
        for (o, &i) in out.iter_mut().zip(index) {
            *o = self.distance_m(i as f64);
        }
    }

    /// [`FocusScale::distances_m`] for two steps or more, with AVX2.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn distances_m_avx2(&self, index: &[f32], out: &mut [f64]) {
        use std::arch::x86_64::*;
        let d = &self.dioptres[..];
        let n = d.len();
        debug_assert!(n >= 2 && index.len() == out.len());
        let whole = index.len() / 4 * 4;
        let (zero, top) = (_mm256_setzero_pd(), _mm256_set1_pd((n - 2) as f64));
        let (inf, nan) = (_mm256_set1_pd(f64::INFINITY), _mm256_set1_pd(f64::NAN));
        let abs = _mm256_castsi256_pd(_mm256_set1_epi64x(i64::MAX));
        for x in (0..whole).step_by(4) {
            // SAFETY: x + 4 ≤ whole ≤ index.len() = out.len(); the steps gathered are k0 and
            // k0 + 1 with 0 ≤ k0 ≤ n − 2 (the floor clamped to that range before the
            // conversion; max_pd takes its second operand, 0, for NaN).
            let idx = _mm256_cvtps_pd(_mm_loadu_ps(index.as_ptr().add(x)));
            let k = _mm256_min_pd(_mm256_max_pd(_mm256_floor_pd(idx), zero), top);
            let ki = _mm256_cvttpd_epi32(k);
            let d0 = _mm256_i32gather_pd::<8>(d.as_ptr(), ki);
            let d1 = _mm256_i32gather_pd::<8>(d.as_ptr(), _mm_add_epi32(ki, _mm_set1_epi32(1)));
            let t = _mm256_sub_pd(idx, k);
            let dd = _mm256_add_pd(d0, _mm256_mul_pd(_mm256_sub_pd(d1, d0), t));
            let m = _mm256_blendv_pd(
                _mm256_div_pd(_mm256_set1_pd(1.0), dd),
                inf,
                _mm256_cmp_pd::<_CMP_LE_OQ>(dd, zero),
            );
            // No distance for an index that is not finite.
            let finite = _mm256_cmp_pd::<_CMP_LT_OQ>(_mm256_and_pd(idx, abs), inf);
            _mm256_storeu_pd(out.as_mut_ptr().add(x), _mm256_blendv_pd(nan, m, finite));
        }
        for x in whole..index.len() {
            out[x] = self.distance_m(index[x] as f64);
        }
    }
}

/// The body of [`index_to_distance_m`], with step k's dioptres given by `dioptre(k)`.
#[inline(always)]
fn dioptre_interpolation(index: f64, distances_m: &[f64], dioptre: impl Fn(usize) -> f64) -> f64 {
    let n = distances_m.len();
    if n == 0 || !index.is_finite() {
        return f64::NAN;
    }
    if n == 1 {
        return distances_m[0];
    }
    let k0 = (index.floor().max(0.0) as usize).min(n - 2);
    let t = index - k0 as f64;
    let d0 = dioptre(k0);
    let d1 = dioptre(k0 + 1);
    let d = d0 + (d1 - d0) * t;
    if d <= 0.0 {
        f64::INFINITY
    } else {
        1.0 / d
    }
}

/// Distance (metres) → continuous focus index: the inverse of [`index_to_distance_m`] for
/// monotone focus distances (near → far), linear in dioptres, extrapolated at the ends.
pub fn distance_to_index(distance_m: f64, distances_m: &[f64]) -> f64 {
    let n = distances_m.len();
    if n < 2 {
        return 0.0;
    }
    let d = 1.0 / distance_m;
    let dio: Vec<f64> = distances_m.iter().map(|&s| 1.0 / s).collect();
    // Dioptres decrease with the index (near → far).
    let mut k0 = n - 2;
    for k in 0..n - 1 {
        if d >= dio[k + 1] {
            k0 = k;
            break;
        }
    }
    let (a, b) = (dio[k0], dio[k0 + 1]);
    if (b - a).abs() < 1e-15 {
        return k0 as f64;
    }
    k0 as f64 + (d - a) / (b - a)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn focus_scale_equals_the_per_pixel_conversion_bit_for_bit() {
        for distances in [
            focus_distances_m(0.3, 8.0, 34),
            vec![0.5, 0.7, 1.2, 9.0],
            vec![2.0],
            vec![],
        ] {
            let scale = FocusScale::new(&distances);
            let indices = (-40..400).map(|i| i as f64 * 0.0917);
            for index in indices.chain([f64::NAN, f64::INFINITY, -1e9, 1e9]) {
                let (a, b) = (
                    scale.distance_m(index),
                    index_to_distance_m(index, &distances),
                );
                assert!(
                    a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan()),
                    "{index}"
                );
            }
        }
        // A step past infinity in dioptres.
        let d = [1.0, 4.0];
        assert_eq!(FocusScale::new(&d).distance_m(1.6), f64::INFINITY);
    }

    #[test]
    fn thin_lens_and_blur() {
        let f = 0.018;
        let v = image_distance_m(f, 1.0);
        assert!((1.0 / f - 1.0 / 1.0 - 1.0 / v).abs() < 1e-9);
        assert_eq!(blur_diameter_m(f, 3.5, 0.5, 0.5), 0.0);
        let c = blur_diameter_m(f, 3.5, 0.25, 1.0);
        assert!((c - f * f / 3.5 * 3.0).abs() < 1e-15);
        // 600D at 720 px: 22.3 mm / 720 px → 31 µm pixels.
        let px = blur_diameter_px(f, 3.5, 0.25, 1.0, 0.0223, 720);
        assert!((px - c * 720.0 / 0.0223).abs() < 1e-9);
    }

    #[test]
    fn hyperfocal_of_600d_18mm() {
        let h = hyperfocal_m(0.018, 3.5, COC_APS_C_M);
        assert!((h - 4.872).abs() < 0.01, "{h}");
    }

    #[test]
    fn index_distance_round_trip() {
        let s = focus_distances_m(0.25, 4.87, 34);
        assert!((s[0] - 0.25).abs() < 1e-12 && (s[33] - 4.87).abs() < 1e-9);
        for k in 0..34 {
            assert!((index_to_distance_m(k as f64, &s) - s[k]).abs() < 1e-9);
        }
        for &i in &[0.0, 0.3, 5.5, 17.25, 32.9, 33.0] {
            let z = index_to_distance_m(i, &s);
            assert!((distance_to_index(z, &s) - i).abs() < 1e-9, "{i}");
        }
        // Interpolation is linear in dioptres, not metres.
        let mid = index_to_distance_m(0.5, &s);
        assert!((1.0 / mid - 0.5 * (1.0 / s[0] + 1.0 / s[1])).abs() < 1e-9);
    }

    /// Many distances at once, both kernel copies, bit for bit [`FocusScale::distance_m`] of
    /// each: indices inside, outside and at the ends of the steps, on their floors' edges,
    /// beyond infinity (a non-positive dioptre value), NaN and infinite; 1, 2 and 12 steps;
    /// rows of every remainder.
    #[test]
    fn distances_at_once_are_each_distance() {
        let mut rng = crate::test_rng::Lcg(23);
        for n in [1usize, 2, 12] {
            // Out to 1 km, so that extrapolating past the far end crosses infinity.
            let scale = FocusScale::new(&focus_distances_m(0.3, 1000.0, n));
            for len in [0usize, 3, 4, 9, 257] {
                let index: Vec<f32> = (0..len)
                    .map(|i| match i % 9 {
                        0 => f32::NAN,
                        1 => [f32::INFINITY, f32::NEG_INFINITY][i % 2],
                        2 => (i % 13) as f32,
                        3 => f32::from_bits(((i % 13) as f32).to_bits().wrapping_sub(1)),
                        _ => rng.next() * 30.0 - 10.0,
                    })
                    .collect();
                let expected: Vec<u64> = index
                    .iter()
                    .map(|&i| scale.distance_m(i as f64).to_bits())
                    .collect();
                let (mut fast, mut plain) = (vec![0f64; len], vec![0f64; len]);
                scale.distances_m(&index, &mut fast);
                crate::simd::plain(|| scale.distances_m(&index, &mut plain));
                for (got, label) in [(&fast, "fast"), (&plain, "plain")] {
                    let got: Vec<u64> = got.iter().map(|v| v.to_bits()).collect();
                    assert_eq!(got, expected, "{label}, {n} steps, {len} indices");
                }
            }
        }
    }
}
