//! Edge-aware weighted median of the measured depth, guided by the all-in-focus colour
//! (docs/design.md#median).
//!
//! A windowed focus measure lends a textured foreground's energy to the background pixels
//! within its window (and its defocus blur to a few more), so those pixels take the
//! foreground's depth, confidently and consistently across apertures: the halo at every
//! occluding edge. Among the pixels of the same colour around such a pixel, most lie
//! farther from the edge and carry the background's depth, so the median of the measured
//! depths over a window, each weighted by colour similarity, gives the background back,
//! while a depth edge that follows an image edge stays where it is (Ma et al. 2013,
//! "Constant time weighted median filtering for stereo matching and beyond").
//!
//! Per pixel p the samples are the measured pixels q on a (2·radius/stride + 1)² grid of
//! stride `stride` around p (coordinates clamped to the image), with weight
//! w(p, q) = exp(−‖I_p − I_q‖² / (2σ²)), I in 8-bit RGB units, set to 0 below
//! [`MIN_WEIGHT`]. The output is the smallest sampled value at which the cumulative weight,
//! in value order, reaches half of the total.

use rayon::prelude::*;

use crate::image::{Plane, RgbImage};

/// Weights below this are 0: such a neighbour is of another surface.
pub const MIN_WEIGHT: f32 = 1e-3;

/// Controls of [`weighted_median`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MedianParams {
    /// Half-width of the window, pixels.
    pub radius: usize,
    /// Spacing of the samples within it, pixels (≥ 1).
    pub stride: usize,
    /// Colour scale σ, 8-bit units.
    pub sigma: f32,
}

impl MedianParams {
    /// For a focus-measure window of half-width `focus_radius`: a window four times as wide,
    /// sampled every `focus_radius` pixels (81 samples at any resolution), σ = 5% of the
    /// 8-bit range. Tuned on the desk simulation and the HCI light field (see `eval --ablation`).
    pub fn for_focus_radius(focus_radius: usize) -> Self {
        let stride = focus_radius.max(1);
        MedianParams {
            radius: 4 * stride,
            stride,
            sigma: 0.05 * 255.0,
        }
    }
}

/// The colour weight for a squared RGB distance `d2` (8-bit units).
#[inline]
fn colour_weight(d2: u32, sigma: f32) -> f32 {
    let w = (-(d2 as f32) / (2.0 * sigma * sigma)).exp();
    if w < MIN_WEIGHT {
        0.0
    } else {
        w
    }
}

#[inline]
#[cfg(test)]
fn colour_d2(guide: &RgbImage, i: usize, j: usize) -> u32 {
    let (a, b) = (&guide.data[3 * i..3 * i + 3], &guide.data[3 * j..3 * j + 3]);
    (0..3)
        .map(|c| {
            let d = a[c] as i32 - b[c] as i32;
            (d * d) as u32
        })
        .sum()
}

/// The weighted median of `samples` (value, weight), in place: the smallest sampled value v
/// whose samples ≤ v weigh at least half of the total; `None` if there is no weight. Sums are
/// in f64, exact for f32 weights within [`MIN_WEIGHT`, 1], so the answer does not depend on
/// the order of the samples. Plainly: sort, then scan.
#[cfg(test)]
fn median_by_sort(samples: &mut [(f32, f32)]) -> Option<f32> {
    let total: f64 = samples.iter().map(|s| s.1 as f64).sum();
    if !(total > 0.0) {
        return None;
    }
    samples.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    scan(samples, 0.0, 0.5 * total)
}

/// The first value at which `acc` plus the running weight reaches `half`, on sorted samples.
fn scan(sorted: &[(f32, f32)], mut acc: f64, half: f64) -> Option<f32> {
    for &(v, w) in sorted {
        acc += w as f64;
        if acc >= half {
            return Some(v);
        }
    }
    sorted.last().map(|s| s.0)
}

/// [`median_by_sort`] by selection: around a median-of-three pivot, the weights below and at
/// the pivot are summed (one pass, no branches), and only the side that holds the
/// half-weight point is kept, compacted in place (a second pass, the store index advanced
/// by the comparison, since the comparisons with the pivot are unpredictable); the last few
/// samples are sorted. The answer is the same as sorting's whatever the pivots.
fn median_by_select(samples: &mut [(f32, f32)]) -> Option<f32> {
    let total = weight_sum(samples);
    if !(total > 0.0) {
        return None;
    }
    let half = 0.5 * total;
    let mut n = samples.len();
    // The weight of the samples dropped below the kept ones (all smaller than those).
    let mut below = 0.0f64;
    loop {
        let part = &mut samples[..n];
        if n <= 12 {
            part.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
            return scan(part, below, half).or(Some(part[n - 1].0));
        }
        let (a, b, c) = (part[0].0, part[n / 2].0, part[n - 1].0);
        let pivot = a.max(b).min(a.min(b).max(c));
        let (w_lt, w_eq) = weights_around(part, pivot);
        n = if below + w_lt >= half {
            keep(part, |v| v < pivot)
        } else if below + w_lt + w_eq >= half {
            return Some(pivot);
        } else {
            below += w_lt + w_eq;
            keep(part, |v| v > pivot)
        };
    }
}

/// The weights (f64, exact: see [`median_by_sort`]) of the samples below `pivot` and equal
/// to it, in four lanes of each.
#[inline(always)]
fn weights_around(part: &[(f32, f32)], pivot: f32) -> (f64, f64) {
    let (mut lt, mut eq) = ([0f64; 4], [0f64; 4]);
    let lanes = part.chunks_exact(4);
    let rest = lanes.remainder();
    for c in lanes {
        for j in 0..4 {
            let (v, w) = (c[j].0, c[j].1 as f64);
            lt[j] += if v < pivot { w } else { 0.0 };
            eq[j] += if v == pivot { w } else { 0.0 };
        }
    }
    for (j, &(v, w)) in rest.iter().enumerate() {
        lt[j] += if v < pivot { w as f64 } else { 0.0 };
        eq[j] += if v == pivot { w as f64 } else { 0.0 };
    }
    (
        (lt[0] + lt[1]) + (lt[2] + lt[3]),
        (eq[0] + eq[1]) + (eq[2] + eq[3]),
    )
}

/// Moves the samples whose value satisfies `kept` to the front, in order, without
/// branches; returns how many there are (the rest of `part` is left as it was).
#[inline(always)]
fn keep(part: &mut [(f32, f32)], kept: impl Fn(f32) -> bool) -> usize {
    let mut store = 0usize;
    for i in 0..part.len() {
        let e = part[i];
        part[store] = e;
        store += kept(e.0) as usize;
    }
    store
}

/// Σ of the samples' weights in f64, over four lanes: the sums are exact (see
/// [`median_by_sort`]), so their order does not matter, and four chains of additions run
/// side by side instead of one.
#[inline]
fn weight_sum(samples: &[(f32, f32)]) -> f64 {
    let mut acc = [0f64; 4];
    let lanes = samples.chunks_exact(4);
    let tail: f64 = lanes.remainder().iter().map(|e| e.1 as f64).sum();
    for c in lanes {
        for j in 0..4 {
            acc[j] += c[j].1 as f64;
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// The sample offsets of one axis: −radius..=radius in steps of `stride`.
fn offsets(p: &MedianParams) -> Vec<isize> {
    let (r, s) = (p.radius as isize, p.stride.max(1) as isize);
    (-(r / s)..=r / s).map(|k| k * s).collect()
}

/// Edge-aware weighted median of `values` over the pixels where `valid` is true, at every
/// valid pixel; the other pixels, and a valid one with no weighted sample, keep their value.
pub fn weighted_median(
    values: &Plane,
    valid: &[bool],
    guide: &RgbImage,
    params: &MedianParams,
) -> Plane {
    let (w, h) = (values.width, values.height);
    assert_eq!(valid.len(), w * h);
    assert_eq!((guide.width, guide.height), (w, h), "guide size");
    let offs = offsets(params);
    // The weights as a table over the squared distance, up to where they reach 0.
    let mut lut = Vec::new();
    loop {
        let wt = colour_weight(lut.len() as u32, params.sigma);
        if wt == 0.0 {
            break;
        }
        lut.push(wt);
    }
    // One 0 past the end, where every larger distance maps (no branch on the distance).
    lut.push(0.0);
    let beyond = lut.len() - 1;
    let clamp = |v: isize, n: usize| v.clamp(0, n as isize - 1) as usize;
    // Per pixel, its colour and its value, NaN where not valid (one load tells both).
    let colour: Vec<[i16; 4]> = guide
        .data
        .par_chunks_exact(3)
        .map(|c| [c[0] as i16, c[1] as i16, c[2] as i16, 0])
        .collect();
    let vals: Vec<f32> = values
        .data
        .par_iter()
        .zip(valid)
        .map(|(&v, &ok)| if ok { v } else { f32::NAN })
        .collect();
    let (reach, stride) = (*offs.last().unwrap() as usize, params.stride.max(1));
    // The colour as three planes too, for the blocks of eight pixels (SampleBlock).
    let planes: [Vec<u8>; 3] =
        std::array::from_fn(|c| guide.data.par_chunks_exact(3).map(|px| px[c]).collect());
    let block = SampleBlock::new(&vals, &planes, w, stride, offs.len(), &lut);
    let mut out = values.data.clone();
    out.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            let rows: Vec<usize> = offs.iter().map(|&d| clamp(y as isize + d, h)).collect();
            let mut cols = vec![0usize; offs.len()];
            let mut samples = vec![(0f32, 0f32); offs.len() * offs.len()];
            let mut lanes = block.as_ref().map(|b| b.buffers());
            let mut x = 0;
            while x < w {
                let i = y * w + x;
                // Eight pixels inside the image at once, where the CPU can.
                if let (Some(b), Some(lanes)) = (&block, lanes.as_mut()) {
                    if x >= reach && x + LANES + reach <= w {
                        if valid[i..i + LANES].iter().any(|&v| v) {
                            let counts = b.gather(&rows, x - reach, i, lanes);
                            for (j, (lane, &n)) in lanes.iter_mut().zip(&counts).enumerate() {
                                if valid[i + j] {
                                    if let Some(m) = median_by_select(&mut lane[..n]) {
                                        row[x + j] = m;
                                    }
                                }
                            }
                        }
                        x += LANES;
                        continue;
                    }
                }
                // One pixel at a time: near the sides, or without AVX2.
                let px = x;
                x += 1;
                if !valid[i] {
                    continue;
                }
                // Column offsets: a plain run inside the image, clamped near its sides.
                if px >= reach && px + reach < w {
                    for (k, c) in cols.iter_mut().enumerate() {
                        *c = px - reach + k * stride;
                    }
                } else {
                    for (c, &d) in cols.iter_mut().zip(&offs) {
                        *c = clamp(px as isize + d, w);
                    }
                }
                let c = colour[i];
                // Every sample is written; only those with a value and a weight are kept
                // (the count advances without a branch, so mispredictions at colour edges and
                // unmeasured pixels cost nothing).
                let mut n = 0;
                for &yy in &rows {
                    let (rv, rc) = (&vals[yy * w..(yy + 1) * w], &colour[yy * w..(yy + 1) * w]);
                    for &xx in &cols {
                        let (v, g) = (rv[xx], rc[xx]);
                        let d = [c[0] - g[0], c[1] - g[1], c[2] - g[2]];
                        let d2 = (d[0] as i32 * d[0] as i32
                            + d[1] as i32 * d[1] as i32
                            + d[2] as i32 * d[2] as i32) as usize;
                        let wt = lut[d2.min(beyond)];
                        samples[n] = (v, wt);
                        n += (wt > 0.0 && !v.is_nan()) as usize;
                    }
                }
                if let Some(m) = median_by_select(&mut samples[..n]) {
                    row[px] = m;
                }
            }
        });
    Plane::from_vec(w, h, out)
}

/// Pixels whose samples [`SampleBlock`] gathers at once.
const LANES: usize = 8;

/// The samples of eight neighbouring pixels inside the image, gathered at once with AVX2:
/// sample (row, column k) of pixel x + j lies at column x − reach + k·stride + j, so the
/// eight pixels' samples are eight consecutive pixels, loaded, weighted and tested as one
/// vector. Each pixel keeps its samples in its own buffer in the scalar loop's order, the
/// same values and weights (the same table, the exact integer distance).
struct SampleBlock<'a> {
    vals: &'a [f32],
    planes: &'a [Vec<u8>; 3],
    width: usize,
    stride: usize,
    per_axis: usize,
    lut: &'a [f32],
}

impl<'a> SampleBlock<'a> {
    /// None where the CPU has no AVX2.
    #[allow(unused_variables)]
    fn new(
        vals: &'a [f32],
        planes: &'a [Vec<u8>; 3],
        width: usize,
        stride: usize,
        per_axis: usize,
        lut: &'a [f32],
    ) -> Option<Self> {
        #[cfg(target_arch = "x86_64")]
        if crate::simd::has_avx2() {
            return Some(SampleBlock {
                vals,
                planes,
                width,
                stride,
                per_axis,
                lut,
            });
        }
        None
    }

    /// One sample buffer a lane.
    fn buffers(&self) -> [Vec<(f32, f32)>; LANES] {
        std::array::from_fn(|_| vec![(0f32, 0f32); self.per_axis * self.per_axis])
    }

    /// The kept samples of pixels `centre`..`centre` + 8 (indices into the image), whose
    /// first sample column is `first_col`, on the sample rows `rows`: into `lanes`, with
    /// their counts. The caller guarantees every sampled column lies inside the image.
    #[allow(unused_variables)]
    fn gather(
        &self,
        rows: &[usize],
        first_col: usize,
        centre: usize,
        lanes: &mut [Vec<(f32, f32)>; LANES],
    ) -> [usize; LANES] {
        let w = self.width;
        let last = first_col + (self.per_axis - 1) * self.stride + LANES;
        assert!(last <= w && rows.iter().all(|&r| (r + 1) * w <= self.vals.len()));
        assert!(centre + LANES <= self.vals.len());
        assert!(lanes.iter().all(|l| l.len() >= rows.len() * self.per_axis));
        // SAFETY: built only where the CPU has AVX2 (new); every load stays inside the
        // planes and every store inside the lanes (the asserts above).
        #[cfg(target_arch = "x86_64")]
        unsafe {
            self.gather_avx2(rows, first_col, centre, lanes)
        }
        #[cfg(not(target_arch = "x86_64"))]
        unreachable!("SampleBlock is only built with AVX2")
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn gather_avx2(
        &self,
        rows: &[usize],
        first_col: usize,
        centre: usize,
        lanes: &mut [Vec<(f32, f32)>; LANES],
    ) -> [usize; LANES] {
        use std::arch::x86_64::*;
        let w = self.width;
        let load8 = |p: &[u8], at: usize| {
            _mm256_cvtepu8_epi32(_mm_loadl_epi64(p.as_ptr().add(at) as *const __m128i))
        };
        let [pr, pg, pb] = self.planes;
        let (cr, cg, cb) = (load8(pr, centre), load8(pg, centre), load8(pb, centre));
        let beyond = _mm256_set1_epi32(self.lut.len() as i32 - 1);
        let zero = _mm256_setzero_ps();
        let mut counts = [0usize; LANES];
        let (mut tv, mut tw) = ([0f32; LANES], [0f32; LANES]);
        let out: [*mut (f32, f32); LANES] = std::array::from_fn(|j| lanes[j].as_mut_ptr());
        for &yy in rows {
            for k in 0..self.per_axis {
                let at = yy * w + first_col + k * self.stride;
                let v = _mm256_loadu_ps(self.vals.as_ptr().add(at));
                let dr = _mm256_sub_epi32(cr, load8(pr, at));
                let dg = _mm256_sub_epi32(cg, load8(pg, at));
                let db = _mm256_sub_epi32(cb, load8(pb, at));
                let d2 = _mm256_add_epi32(
                    _mm256_add_epi32(_mm256_mullo_epi32(dr, dr), _mm256_mullo_epi32(dg, dg)),
                    _mm256_mullo_epi32(db, db),
                );
                let idx = _mm256_min_epi32(d2, beyond);
                let wt = _mm256_i32gather_ps::<4>(self.lut.as_ptr(), idx);
                let keep = _mm256_and_ps(
                    _mm256_cmp_ps::<_CMP_GT_OQ>(wt, zero),
                    _mm256_cmp_ps::<_CMP_ORD_Q>(v, v),
                );
                let bits = _mm256_movemask_ps(keep) as u32;
                _mm256_storeu_ps(tv.as_mut_ptr(), v);
                _mm256_storeu_ps(tw.as_mut_ptr(), wt);
                for j in 0..LANES {
                    *out[j].add(counts[j]) = (tv[j], tw[j]);
                    counts[j] += ((bits >> j) & 1) as usize;
                }
            }
        }
        counts
    }
}

/// [`weighted_median`] written plainly (every sample, weights computed directly), for tests.
#[cfg(test)]
pub fn weighted_median_plain(
    values: &Plane,
    valid: &[bool],
    guide: &RgbImage,
    params: &MedianParams,
) -> Plane {
    let (w, h) = (values.width, values.height);
    let offs = offsets(params);
    let mut out = values.data.clone();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            if !valid[i] {
                continue;
            }
            let mut samples = Vec::new();
            for &dy in &offs {
                for &dx in &offs {
                    let yy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                    let xx = (x as isize + dx).clamp(0, w as isize - 1) as usize;
                    let j = yy * w + xx;
                    if valid[j] {
                        let wt = colour_weight(colour_d2(guide, i, j), params.sigma);
                        samples.push((values.data[j], wt));
                    }
                }
            }
            if let Some(m) = median_by_sort(&mut samples) {
                out[i] = m;
            }
        }
    }
    Plane::from_vec(w, h, out)
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::test_rng::Lcg;

    #[test]
    fn fast_median_equals_the_plain_one_on_random_input() {
        let (w, h) = (37, 23);
        let mut rng = Lcg(7);
        let values = Plane::from_vec(w, h, (0..w * h).map(|_| 30.0 * rng.next()).collect());
        let valid: Vec<bool> = (0..w * h).map(|_| rng.next() > 0.2).collect();
        // Few colours, so that many weights are large and some are cut to 0.
        let mut guide = RgbImage::new(w, h);
        for v in guide.data.iter_mut() {
            *v = (rng.next() * 4.0).floor() as u8 * 12;
        }
        for params in [
            MedianParams::for_focus_radius(1),
            MedianParams::for_focus_radius(2),
            MedianParams {
                radius: 5,
                stride: 2,
                sigma: 20.0,
            },
        ] {
            let fast = weighted_median(&values, &valid, &guide, &params);
            let plain = weighted_median_plain(&values, &valid, &guide, &params);
            assert_eq!(fast.data, plain.data, "{params:?}");
            // Invalid pixels are untouched; valid ones moved somewhere.
            for i in 0..w * h {
                if !valid[i] {
                    assert_eq!(fast.data[i], values.data[i]);
                }
            }
            assert!(fast.data.iter().zip(&values.data).any(|(a, b)| a != b));
        }
    }

    /// Wide enough for many blocks of eight pixels inside the image (SampleBlock), with
    /// whole blocks unmeasured and colours that cut some weights to 0 and keep others.
    #[test]
    fn blocks_of_eight_equal_the_plain_median() {
        let (w, h) = (131, 29);
        let mut rng = Lcg(19);
        let values = Plane::from_vec(w, h, (0..w * h).map(|_| 40.0 * rng.next()).collect());
        let valid: Vec<bool> = (0..w * h)
            .map(|i| (i % w) / 8 != 5 && rng.next() > 0.15)
            .collect();
        let mut guide = RgbImage::new(w, h);
        for v in guide.data.iter_mut() {
            *v = (rng.next() * 6.0).floor() as u8 * 9 + (rng.next() * 3.0) as u8;
        }
        for params in [
            MedianParams::for_focus_radius(1),
            MedianParams::for_focus_radius(3),
            MedianParams::for_focus_radius(6),
        ] {
            let fast = weighted_median(&values, &valid, &guide, &params);
            let plain = weighted_median_plain(&values, &valid, &guide, &params);
            assert_eq!(fast.data, plain.data, "{params:?}");
            let moved = fast.data.iter().zip(&values.data).filter(|(a, b)| a != b);
            assert!(moved.count() > w * h / 2, "{params:?}");
        }
    }

    /// A foreground square (one colour, depth 5) on a background (another colour, depth 20)
    /// whose measured depth has a 3-pixel halo of the foreground's depth outside the square:
    /// the median gives the background back and keeps the square's edge where the colour
    /// edge is.
    #[test]
    fn removes_a_halo_and_keeps_the_colour_edge() {
        let (w, h) = (60, 50);
        let inside = |x: usize, y: usize| (20..40).contains(&x) && (15..35).contains(&y);
        let near = |x: usize, y: usize| (17..43).contains(&x) && (12..38).contains(&y);
        let mut guide = RgbImage::new(w, h);
        let mut truth = vec![0f32; w * h];
        let mut measured = vec![0f32; w * h];
        let mut rng = Lcg(3);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                // Textured colours, well apart: ±6 units around 60 and 180.
                let base = if inside(x, y) { 60.0 } else { 180.0 };
                for c in 0..3 {
                    guide.data[3 * i + c] = (base + 12.0 * (rng.next() - 0.5)) as u8;
                }
                truth[i] = if inside(x, y) { 5.0 } else { 20.0 };
                let noise = 0.4 * (rng.next() - 0.5);
                measured[i] = if near(x, y) { 5.0 } else { 20.0 } + noise;
            }
        }
        let valid = vec![true; w * h];
        let values = Plane::from_vec(w, h, measured);
        let params = MedianParams::for_focus_radius(3);
        let out = weighted_median(&values, &valid, &guide, &params);
        let err = |p: &[f32]| {
            p.iter()
                .zip(&truth)
                .filter(|(a, b)| (*a - *b).abs() > 1.0)
                .count()
        };
        let halo = (26 * 26 - 20 * 20) as usize;
        assert_eq!(err(&values.data), halo);
        assert_eq!(err(&out.data), 0, "halo pixels left");
        // And the noise is smaller.
        let rms = |p: &[f32]| {
            (p.iter()
                .zip(&truth)
                .map(|(a, b)| ((a - b) as f64).powi(2))
                .sum::<f64>()
                / p.len() as f64)
                .sqrt()
        };
        assert!(
            rms(&out.data) < 0.5 * 0.4 / 12f64.sqrt(),
            "{}",
            rms(&out.data)
        );
    }

    #[test]
    fn selection_equals_sorting_with_ties_and_zero_weights() {
        let mut rng = Lcg(11);
        for n in [1usize, 2, 5, 13, 40, 81, 200] {
            for levels in [3.0f32, 50.0, 1e6] {
                let s: Vec<(f32, f32)> = (0..n)
                    .map(|_| {
                        let w = if rng.next() < 0.2 {
                            0.0
                        } else {
                            MIN_WEIGHT.max(rng.next())
                        };
                        ((rng.next() * levels).floor(), w)
                    })
                    .collect();
                let (mut a, mut b) = (s.clone(), s.clone());
                assert_eq!(
                    median_by_select(&mut a),
                    median_by_sort(&mut b),
                    "{n} {levels}"
                );
            }
        }
        assert_eq!(median_by_select(&mut [(1.0, 0.0)]), None);
        assert_eq!(
            median_by_select(&mut [(3.0, 0.4), (1.0, 0.2), (2.0, 0.3)]),
            Some(2.0)
        );
    }

    #[test]
    fn fast_median_equals_the_plain_one_with_ties_zero_weights_and_small_frames() {
        // Few depth levels (many ties), two far-apart colours (weights cut to 0 between
        // them), and frames narrower and shorter than the window.
        let mut rng = Lcg(11);
        for (w, h) in [(1usize, 1usize), (3, 2), (9, 17), (40, 6)] {
            for levels in [3.0f32, 50.0] {
                let values = Plane::from_vec(
                    w,
                    h,
                    (0..w * h).map(|_| (rng.next() * levels).floor()).collect(),
                );
                let valid: Vec<bool> = (0..w * h).map(|_| rng.next() > 0.3).collect();
                let mut guide = RgbImage::new(w, h);
                for px in guide.data.chunks_exact_mut(3) {
                    let c = if rng.next() < 0.5 { 10 } else { 200 };
                    px.copy_from_slice(&[c, c, c]);
                }
                for params in [
                    MedianParams::for_focus_radius(1),
                    MedianParams::for_focus_radius(3),
                ] {
                    let fast = weighted_median(&values, &valid, &guide, &params);
                    let plain = weighted_median_plain(&values, &valid, &guide, &params);
                    assert_eq!(fast.data, plain.data, "{w}x{h} {levels} {params:?}");
                }
            }
        }
    }

    #[test]
    fn no_valid_neighbour_keeps_the_value() {
        let values = Plane::from_vec(3, 1, vec![1.0, 2.0, 3.0]);
        let guide = RgbImage {
            width: 3,
            height: 1,
            data: vec![0, 0, 0, 255, 255, 255, 0, 0, 0],
        };
        let out = weighted_median(
            &values,
            &[true, true, false],
            &guide,
            &MedianParams::for_focus_radius(1),
        );
        // Pixel 0's only similar valid sample is itself; pixel 1's too; 2 is not valid.
        assert_eq!(out.data, vec![1.0, 2.0, 3.0]);
    }
}
