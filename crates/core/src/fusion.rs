//! Fusion of the per-aperture peaks (thesis eq. 28, 36; docs/design.md#thesis-fusion):
//! f(x) = Σ_a W_a μ_a(x) / Σ_a W_a, with the thesis weights W_a = 1/a (a = 1 for the widest
//! aperture). Units: focus steps.

use crate::image::Plane;

/// Per-aperture weights W_a.
#[derive(Clone, Debug, PartialEq)]
pub enum ApertureWeights {
    /// W_a = 1/a, a = 1..M (thesis eq. 36).
    Thesis,
    /// All apertures equal.
    Uniform,
    /// Explicit weights, one per aperture (widest first).
    Custom(Vec<f32>),
}

impl ApertureWeights {
    /// The weights of `n_apertures` apertures, widest first (not normalised). Panics if
    /// custom weights are not one per aperture.
    pub fn weights(&self, n_apertures: usize) -> Vec<f32> {
        match self {
            ApertureWeights::Thesis => (1..=n_apertures).map(|a| 1.0 / a as f32).collect(),
            ApertureWeights::Uniform => vec![1.0; n_apertures],
            ApertureWeights::Custom(w) => {
                assert_eq!(w.len(), n_apertures, "one weight per aperture");
                w.clone()
            }
        }
    }
}

/// Weighted mean of the per-aperture maps.
pub fn fuse(mus: &[Plane], weights: &[f32]) -> Plane {
    assert!(!mus.is_empty() && mus.len() == weights.len());
    let (w, h) = (mus[0].width, mus[0].height);
    let total: f32 = weights.iter().sum();
    let mut out = vec![0f32; w * h];
    for (mu, &wa) in mus.iter().zip(weights) {
        for (o, &m) in out.iter_mut().zip(&mu.data) {
            *o += wa * m;
        }
    }
    out.iter_mut().for_each(|v| *v /= total);
    Plane::from_vec(w, h, out)
}

/// One row of one aperture's focus measure folded into the dual method's per-step state:
/// `combined += w_a · v` (the aperture-weighted curve, docs/design.md#combined-curve), the
/// aperture's running argmax over focus steps (`ap_best`, `ap_k`: the thesis's credibility
/// spread), and the step's best aperture (`step_best`, `step_a`: where the all-in-focus
/// colour comes from). Selects without branches, so the row vectorises; a NaN measure changes
/// no maximum. With AVX2, eight pixels at a time by intrinsics (`fold_lanes_avx2`): the
/// same row compiled for AVX2 by [`crate::avx2_kernel`] was much slower (the u16 selects
/// mixed with f32 lanes; docs/performance.md#kernels).
#[allow(clippy::too_many_arguments)]
#[inline]
pub fn fold_aperture_row(
    row: &[f32],
    weight: f32,
    k: u16,
    a: u16,
    combined: &mut [f32],
    ap_best: &mut [f32],
    ap_k: &mut [u16],
    step_best: &mut [f32],
    step_a: &mut [u16],
) {
    let n = row.len();
    let (combined, ap_best, ap_k) = (&mut combined[..n], &mut ap_best[..n], &mut ap_k[..n]);
    let (step_best, step_a) = (&mut step_best[..n], &mut step_a[..n]);
    // Lanes of 8: a maximum is a blend, an argmax an integer mask select.
    const L: usize = 8;
    #[inline(always)]
    fn lanes(
        v: &[f32],
        weight: f32,
        (k, a): (u16, u16),
        comb: &mut [f32],
        (ab, ak): (&mut [f32], &mut [u16]),
        (sb, sa): (&mut [f32], &mut [u16]),
    ) {
        for j in 0..v.len() {
            comb[j] += weight * v[j];
            let up = v[j] > ab[j];
            ab[j] = if up { v[j] } else { ab[j] };
            let m = (up as u16).wrapping_neg();
            ak[j] = (ak[j] & !m) | (k & m);
            let up = v[j] > sb[j];
            sb[j] = if up { v[j] } else { sb[j] };
            let m = (up as u16).wrapping_neg();
            sa[j] = (sa[j] & !m) | (a & m);
        }
    }
    // Whole lanes, then the rest: the two calls are written out, since one closure serving
    // both is not inlined per call and the fixed-width lanes then lose their vectorisation
    // (docs/performance.md#kernels).
    let full = n - n % L;
    #[cfg(target_arch = "x86_64")]
    let start = if crate::simd::has_avx2() {
        // SAFETY: the CPU has AVX2 (checked just above); every slice is `n` long.
        unsafe {
            fold_lanes_avx2(
                &row[..full],
                weight,
                (k, a),
                combined,
                (ap_best, ap_k),
                (step_best, step_a),
            )
        };
        full
    } else {
        0
    };
    #[cfg(not(target_arch = "x86_64"))]
    let start = 0;
    for i in (start..full).step_by(L) {
        let r = i..i + L;
        lanes(
            &row[r.clone()],
            weight,
            (k, a),
            &mut combined[r.clone()],
            (&mut ap_best[r.clone()], &mut ap_k[r.clone()]),
            (&mut step_best[r.clone()], &mut step_a[r]),
        );
    }
    let r = full..n;
    lanes(
        &row[r.clone()],
        weight,
        (k, a),
        &mut combined[r.clone()],
        (&mut ap_best[r.clone()], &mut ap_k[r.clone()]),
        (&mut step_best[r.clone()], &mut step_a[r]),
    );
}

/// [`fold_aperture_row`]'s whole lanes of eight with AVX2, `row.len()` a multiple of 8 and
/// the state slices at least as long: the same operations per pixel (a multiplication, then
/// an addition; `>` false for NaN), the u16 selects on the f32 comparison's mask packed to 16
/// bits. The maxima are `vmaxps(v, best)`, which is `v > best ? v : best` to the bit (NaN and
/// signed zeros included): written as a select, the compiler makes it a masked store, which
/// is slow on AMD's cores (docs/performance.md#kernels).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn fold_lanes_avx2(
    row: &[f32],
    weight: f32,
    (k, a): (u16, u16),
    comb: &mut [f32],
    (ap_best, ap_k): (&mut [f32], &mut [u16]),
    (step_best, step_a): (&mut [f32], &mut [u16]),
) {
    use std::arch::x86_64::*;
    let n = row.len();
    assert!(n.is_multiple_of(8));
    assert!(comb.len() >= n && ap_best.len() >= n && ap_k.len() >= n);
    assert!(step_best.len() >= n && step_a.len() >= n);
    let wv = _mm256_set1_ps(weight);
    let (kv, av) = (_mm_set1_epi16(k as i16), _mm_set1_epi16(a as i16));
    // A running maximum of `v` at `best` and its argument at `arg` (`value` where v is above).
    // SAFETY: eight f32 at `best` and eight u16 at `arg`, the caller's.
    #[inline(always)]
    unsafe fn running_max(v: __m256, best: *mut f32, arg: *mut u16, value: __m128i) {
        let b = _mm256_loadu_ps(best);
        let up = _mm256_cmp_ps::<_CMP_GT_OQ>(v, b);
        _mm256_storeu_ps(best, _mm256_max_ps(v, b));
        let g = _mm_loadu_si128(arg as *const __m128i);
        let g = _mm_blendv_epi8(g, value, crate::simd::mask_to_i16(up));
        _mm_storeu_si128(arg as *mut __m128i, g);
    }
    let mut i = 0;
    while i < n {
        // SAFETY (the loads and stores): i + 8 <= n, within every slice (asserted above).
        let v = _mm256_loadu_ps(row.as_ptr().add(i));
        let c = _mm256_loadu_ps(comb.as_ptr().add(i));
        _mm256_storeu_ps(
            comb.as_mut_ptr().add(i),
            _mm256_add_ps(c, _mm256_mul_ps(wv, v)),
        );
        running_max(v, ap_best.as_mut_ptr().add(i), ap_k.as_mut_ptr().add(i), kv);
        running_max(
            v,
            step_best.as_mut_ptr().add(i),
            step_a.as_mut_ptr().add(i),
            av,
        );
        i += 8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thesis_weights_and_weighted_mean() {
        assert_eq!(
            ApertureWeights::Thesis.weights(3),
            vec![1.0, 0.5, 1.0 / 3.0]
        );
        let mus = vec![Plane::new(2, 1, 3.0), Plane::new(2, 1, 6.0)];
        // (1·3 + 0.5·6) / 1.5 = 4.
        let f = fuse(&mus, &ApertureWeights::Thesis.weights(2));
        assert!(f.data.iter().all(|&v| (v - 4.0).abs() < 1e-6));
    }

    /// [`fold_aperture_row`] as plain branches, pixel by pixel.
    #[allow(clippy::too_many_arguments)]
    fn fold_plain(
        row: &[f32],
        weight: f32,
        k: u16,
        a: u16,
        combined: &mut [f32],
        ap_best: &mut [f32],
        ap_k: &mut [u16],
        step_best: &mut [f32],
        step_a: &mut [u16],
    ) {
        for x in 0..row.len() {
            let v = row[x];
            combined[x] += weight * v;
            if v > ap_best[x] {
                ap_best[x] = v;
                ap_k[x] = k;
            }
            if v > step_best[x] {
                step_best[x] = v;
                step_a[x] = a;
            }
        }
    }

    /// Both copies: the AVX2 lanes where the CPU has them, and the baseline ones.
    #[test]
    fn fast_row_fold_equals_the_plain_one() {
        fast_row_fold_equals_the_plain_one_here();
        crate::simd::plain(fast_row_fold_equals_the_plain_one_here);
    }

    fn fast_row_fold_equals_the_plain_one_here() {
        let mut rng = crate::test_rng::Lcg(7);
        let mut rnd = || rng.next();
        for n in [1usize, 7, 16, 33, 720] {
            let init = |r: &mut dyn FnMut() -> f32| -> Vec<f32> { (0..n).map(|_| r()).collect() };
            let mut fast = (
                init(&mut rnd),
                vec![f32::NEG_INFINITY; n],
                vec![0u16; n],
                vec![f32::NEG_INFINITY; n],
                vec![0u16; n],
            );
            let mut plain = fast.clone();
            for step in 0..5u16 {
                for ap in 0..3u16 {
                    // Ties, NaNs and equal values included.
                    let row: Vec<f32> = (0..n)
                        .map(|i| match i % 11 {
                            3 => f32::NAN,
                            5 => 0.5,
                            _ => rnd(),
                        })
                        .collect();
                    let w = 1.0 / (ap + 1) as f32;
                    let (c, b, k, sb, sa) = &mut fast;
                    fold_aperture_row(&row, w, step, ap, c, b, k, sb, sa);
                    let (c, b, k, sb, sa) = &mut plain;
                    fold_plain(&row, w, step, ap, c, b, k, sb, sa);
                }
            }
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&fast.0), bits(&plain.0), "combined, n = {n}");
            assert_eq!(bits(&fast.1), bits(&plain.1), "aperture best, n = {n}");
            assert_eq!(fast.2, plain.2, "aperture argmax, n = {n}");
            assert_eq!(bits(&fast.3), bits(&plain.3), "step best, n = {n}");
            assert_eq!(fast.4, plain.4, "step aperture, n = {n}");
        }
    }
}

/// `acc += row`, element by element (an aperture's running curve sum; it vectorises).
pub(crate) fn add_row(acc: &mut [f32], row: &[f32]) {
    for (a, &v) in acc.iter_mut().zip(row) {
        *a += v;
    }
}
