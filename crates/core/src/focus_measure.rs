//! Focus measures (thesis §3.2.3, eq. 18; docs/design.md#thesis-focus-measure; the default
//! method's: #focus-measure).
//!
//! The thesis measure is the gray-level variance written as a sum of squared deviations over
//! an r×r window, F(x) = Σ_{y∈Ω(x)} (Y(y) − μ_Ω(x))², followed by an r×r mean filter over F.
//! Windows mirror at the image border (symmetric reflection: index −1 reads index 0).
//! Units: luma in [0, 1], so F is in luma² (no normalisation by the window size).

use rayon::prelude::*;

use crate::image::{Luma, Plane};

/// Symmetric (half-sample) reflection of `i` into 0..n.
#[inline]
pub(crate) fn mirror(i: isize, n: usize) -> usize {
    let n = n as isize;
    if n == 1 {
        return 0;
    }
    let period = 2 * n;
    let mut m = i.rem_euclid(period);
    if m >= n {
        m = period - 1 - m;
    }
    m as usize
}

/// Gray-level variance as a sum over a `window`×`window` neighbourhood (odd `window`).
///
/// Computed per pixel relative to the centre value c: Σ(Y−μ)² = Σ(Y−c)² − (Σ(Y−c))²/n,
/// which keeps f32 accuracy where the neighbourhood is nearly flat (F ≪ Y²), unlike the
/// textbook Σ Y² − n μ².
pub fn gray_level_variance(y: &Plane, window: usize) -> Plane {
    assert!(window % 2 == 1, "window must be odd");
    let (w, h) = (y.width, y.height);
    let r = (window / 2) as isize;
    let ru = r as usize;
    let n = (window * window) as f32;
    let mut out = vec![0f32; w * h];
    // Columns of the border pixels' windows, mirrored; interior windows are contiguous.
    let border_cols =
        |x: usize| -> Vec<usize> { (-r..=r).map(|d| mirror(x as isize + d, w)).collect() };
    out.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(yy, o)| {
            let rows: Vec<&[f32]> = (-r..=r)
                .map(|d| {
                    let ry = mirror(yy as isize + d, h);
                    &y.data[ry * w..(ry + 1) * w]
                })
                .collect();
            let centre_row = &y.data[yy * w..(yy + 1) * w];
            // The same summation order everywhere: window rows, then columns left to right.
            let glv = |x: usize, cols: &[usize]| {
                let c = centre_row[x];
                let (mut s1, mut s2) = (0f32, 0f32);
                for row in &rows {
                    for &cx in cols {
                        let d = row[cx] - c;
                        s1 += d;
                        s2 += d * d;
                    }
                }
                (s2 - s1 * s1 / n).max(0.0)
            };
            for x in 0..w {
                if x >= ru && x + ru < w {
                    let c = centre_row[x];
                    let (mut s1, mut s2) = (0f32, 0f32);
                    for row in &rows {
                        for &v in &row[x - ru..=x + ru] {
                            let d = v - c;
                            s1 += d;
                            s2 += d * d;
                        }
                    }
                    o[x] = (s2 - s1 * s1 / n).max(0.0);
                } else {
                    o[x] = glv(x, &border_cols(x));
                }
            }
        });
    Plane::from_vec(w, h, out)
}

/// `window`×`window` mean filter with mirrored borders (separable; each output sums its
/// window left to right, then top to bottom).
pub fn mean_filter(f: &Plane, window: usize) -> Plane {
    assert!(window % 2 == 1, "window must be odd");
    if window == 1 {
        return f.clone();
    }
    let (w, h) = (f.width, f.height);
    let r = (window / 2) as isize;
    let ru = r as usize;
    let inv = 1.0 / window as f32;
    // Horizontal pass.
    let mut tmp = vec![0f32; w * h];
    tmp.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(yy, out)| {
            let row = &f.data[yy * w..(yy + 1) * w];
            for x in 0..w {
                let mut s = 0f32;
                if x >= ru && x + ru < w {
                    for &v in &row[x - ru..=x + ru] {
                        s += v;
                    }
                } else {
                    for d in -r..=r {
                        s += row[mirror(x as isize + d, w)];
                    }
                }
                out[x] = s * inv;
            }
        });
    // Vertical pass.
    let mut out = vec![0f32; w * h];
    out.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(yy, o)| {
            for d in -r..=r {
                let ry = mirror(yy as isize + d, h);
                let src = &tmp[ry * w..(ry + 1) * w];
                for x in 0..w {
                    o[x] += src[x];
                }
            }
            o.iter_mut().for_each(|v| *v *= inv);
        });
    Plane::from_vec(w, h, out)
}

/// Parameters of the thesis focus measure.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FocusMeasureParams {
    /// Side of the gray-level-variance window (thesis: 3).
    pub window: usize,
    /// Side of the mean filter applied to F (thesis: 3; 1 disables).
    pub mean_window: usize,
}

impl Default for FocusMeasureParams {
    fn default() -> Self {
        FocusMeasureParams {
            window: 3,
            mean_window: 3,
        }
    }
}

/// The thesis focus measure: gray-level variance, then the mean filter.
pub fn thesis_focus_measure(y: &Plane, params: &FocusMeasureParams) -> Plane {
    mean_filter(&gray_level_variance(y, params.window), params.mean_window)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::LumaCodes;

    /// The whole measure, every operator, both box-sum paths (direct and running sums):
    /// the AVX2 copies of its kernels give the baseline's bits.
    #[test]
    fn avx2_kernels_give_the_baseline_bits() {
        let y = Luma::Plane(pseudo_random_plane(97, 61, 5));
        let bits = |p: &Plane| p.data.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        for op in [
            Operator::ModifiedLaplacian,
            Operator::SumModifiedLaplacian,
            Operator::Tenengrad,
            Operator::GrayLevelVariance,
        ] {
            for radius in [1, 3, 6, 7, 25] {
                let fast = focus_measure(&y, op, radius);
                let plain = crate::simd::plain(|| focus_measure(&y, op, radius));
                assert_eq!(bits(&fast), bits(&plain), "{op:?} r {radius}");
            }
        }
    }

    /// The running-sum box mean as two passes over whole planes: every row's horizontal
    /// means, then per band of rows the column running sums down that plane.
    fn two_pass_box_mean(f: &Plane, r: usize) -> Plane {
        let (w, h) = (f.width, f.height);
        let inv = 1.0 / (2 * r + 1) as f64;
        let mut means = vec![0f32; w * h];
        let mut pad = vec![0f32; w + 2 * r + 1];
        for y in 0..h {
            for (i, p) in pad.iter_mut().enumerate() {
                *p = f.at(mirror(i as isize - r as isize, w), y);
            }
            row_window_means(&pad, r, inv, &mut means[y * w..(y + 1) * w]);
        }
        let row = |y: isize| &means[mirror(y, h) * w..][..w];
        let (band, ri) = (column_band(r), r as isize);
        let mut out = vec![0f32; w * h];
        for y0 in (0..h).step_by(band) {
            let mut acc = vec![0f64; w];
            for d in -ri..=ri {
                for (a, &v) in acc.iter_mut().zip(row(y0 as isize + d)) {
                    *a += v as f64;
                }
            }
            for y in y0..(y0 + band).min(h) {
                let (add, sub) = (row(y as isize + ri + 1), row(y as isize - ri));
                for x in 0..w {
                    out[y * w + x] = (acc[x] * inv) as f32;
                    acc[x] += add[x] as f64 - sub[x] as f64;
                }
            }
        }
        Plane::from_vec(w, h, out)
    }

    /// The measure from a coded luma, read row by row, is the measure of its plane, to the
    /// bit: every operator, both box-sum paths and no box, frames of one row or column and
    /// of several pieces, with and without a normalisation factor, in both kernel copies.
    #[test]
    fn the_measure_of_codes_is_the_measure_of_their_plane() {
        for (w, h) in [(61usize, 43usize), (1, 7), (7, 1), (2, 2), (37, 700)] {
            let mut rng = crate::test_rng::Lcg((w * h) as u64);
            let data: Vec<u8> = (0..w * h).map(|_| (rng.next() * 256.0) as u8).collect();
            for scale in [1.0f32, 0.913] {
                let mut codes = LumaCodes::from_vec(w, h, data.clone());
                codes.scale = scale;
                let plane = Luma::Plane(codes.to_plane());
                let codes = Luma::Codes(codes);
                for op in [
                    Operator::ModifiedLaplacian,
                    Operator::SumModifiedLaplacian,
                    Operator::Tenengrad,
                    Operator::GrayLevelVariance,
                ] {
                    for radius in [0usize, 1, 3, 7, 25] {
                        let bits =
                            |p: &Plane| p.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                        let of_plane = bits(&focus_measure(&plane, op, radius));
                        let of_codes = bits(&focus_measure(&codes, op, radius));
                        assert_eq!(of_codes, of_plane, "{op:?} {w}x{h} r {radius} × {scale}");
                        let baseline = crate::simd::plain(|| focus_measure(&codes, op, radius));
                        assert_eq!(bits(&baseline), of_plane, "{op:?} {w}x{h} r {radius}");
                    }
                }
            }
        }
    }

    /// On a coarser grid the measure is the window mean, over 2q + 1 blocks each way
    /// (mirrored at the borders in whole blocks), of the blocks' mean responses, as a plain
    /// f64 reference computes it: every operator (the variance from the blocks' mean luma and
    /// luma²), narrow and wide windows, strides that do and do not divide the frame, frames
    /// of several pieces and bands; from codes the same bits as from their plane.
    #[test]
    fn the_measure_on_a_grid_is_the_window_mean_of_block_means() {
        let bits = |p: &Plane| p.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        for (w, h) in [
            (61usize, 43usize),
            (1, 7),
            (7, 1),
            (2, 2),
            (37, 700),
            (250, 411),
        ] {
            let mut rng = crate::test_rng::Lcg((w * h + 1) as u64);
            let data = (0..w * h).map(|_| (rng.next() * 256.0) as u8).collect();
            let mut codes = LumaCodes::from_vec(w, h, data);
            codes.scale = 0.913;
            let plane = codes.to_plane();
            let (codes, luma) = (Luma::Codes(codes), Luma::Plane(plane.clone()));
            for op in [
                Operator::ModifiedLaplacian,
                Operator::GrayLevelVariance,
                Operator::Tenengrad,
            ] {
                // The responses a window averages: the luma and its square for the variance.
                let responses: Vec<Vec<f64>> = match op {
                    Operator::GrayLevelVariance => vec![
                        plane.data.iter().map(|&v| v as f64).collect(),
                        plane.data.iter().map(|&v| (v * v) as f64).collect(),
                    ],
                    _ => vec![pointwise_response(&plane, op)
                        .data
                        .iter()
                        .map(|&v| v as f64)
                        .collect()],
                };
                for radius in [0usize, 3, 7, 25] {
                    for stride in [2usize, 3, 4] {
                        let grid = SampleGrid::new(w, h, stride);
                        let (gw, gh, q) = (grid.cols(), grid.rows(), grid.block_radius(radius));
                        let window = |resp: &[f64]| -> Vec<f64> {
                            let block = |i: usize, j: usize| {
                                let (xs, ys) = (
                                    i * stride..((i + 1) * stride).min(w),
                                    j * stride..((j + 1) * stride).min(h),
                                );
                                let n = (xs.len() * ys.len()) as f64;
                                ys.flat_map(|y| xs.clone().map(move |x| (x, y)))
                                    .map(|(x, y)| resp[y * w + x])
                                    .sum::<f64>()
                                    / n
                            };
                            let (qi, d) = (q as isize, (2 * q + 1) as f64);
                            (0..gw * gh)
                                .map(|g| {
                                    let (i, j) = ((g % gw) as isize, (g / gw) as isize);
                                    let mut sum = 0.0;
                                    for dj in -qi..=qi {
                                        for di in -qi..=qi {
                                            sum += block(mirror(i + di, gw), mirror(j + dj, gh));
                                        }
                                    }
                                    sum / (d * d)
                                })
                                .collect()
                        };
                        let want: Vec<f64> = match &responses[..] {
                            [luma, square] => window(luma)
                                .iter()
                                .zip(window(square))
                                .map(|(m, s)| (s - m * m).max(0.0))
                                .collect(),
                            [one] => window(one),
                            _ => unreachable!(),
                        };
                        let got = focus_measure_on_grid(&luma, op, radius, grid);
                        let what = format!("{op:?} {w}x{h} r {radius} s {stride}");
                        assert_eq!((got.width, got.height), (gw, gh), "{what}");
                        let scale = want.iter().fold(1e-3f64, |m, v| m.max(v.abs()));
                        for (g, (&a, &b)) in got.data.iter().zip(&want).enumerate() {
                            assert!(
                                (a as f64 - b).abs() <= 2e-5 * scale,
                                "{what} at {g}: {a} vs {b}"
                            );
                        }
                        let of_codes = focus_measure_on_grid(&codes, op, radius, grid);
                        assert_eq!(bits(&of_codes), bits(&got), "{what}: codes");
                        let baseline =
                            crate::simd::plain(|| focus_measure_on_grid(&luma, op, radius, grid));
                        assert_eq!(bits(&baseline), bits(&got), "{what}: baseline");
                    }
                    let full = SampleGrid::full(w, h);
                    assert_eq!(
                        bits(&focus_measure_on_grid(&luma, op, radius, full)),
                        bits(&focus_measure(&luma, op, radius))
                    );
                }
            }
        }
    }

    /// The block means of strides 2 and 3, written out, are the general loop's, to the bit.
    #[test]
    fn block_means_of_small_strides_are_the_general_ones() {
        let mut rng = crate::test_rng::Lcg(17);
        for s in [2usize, 3] {
            for n in [1usize, 2, 3, 7, 64, 65] {
                let sums: Vec<f32> = (0..n).map(|_| 9.0 * rng.next()).collect();
                let mut fast = vec![0f32; n.div_ceil(s)];
                block_means(&sums, s, 2.0, &mut fast);
                let general: Vec<f32> = sums
                    .chunks(s)
                    .map(|p| p.iter().sum::<f32>() / (p.len() as f32 * 2.0))
                    .collect();
                let whole = n / s;
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                let inv = 1.0 / (s as f32 * 2.0);
                let scaled: Vec<f32> = sums[..whole * s]
                    .chunks(s)
                    .map(|p| p.iter().sum::<f32>() * inv)
                    .collect();
                assert_eq!(bits(&fast[..whole]), bits(&scaled), "s {s}, {n} sums");
                assert_eq!(
                    bits(&fast[whole..]),
                    bits(&general[whole..]),
                    "s {s}, {n} sums: tail"
                );
            }
        }
    }

    /// A grid's blocks tile the frame (partial at the right and bottom), every pixel expands
    /// from its block, and windows in blocks are as wide as the pixel window, or nearly.
    #[test]
    fn grid_blocks_tile_the_frame_and_expand_back_over_it() {
        let g = SampleGrid::new(7, 5, 3);
        assert_eq!((g.cols(), g.rows(), g.len()), (3, 2, 6));
        assert_eq!(g.centre_offset(), 1.0);
        assert_eq!(SampleGrid::new(6, 4, 2).centre_offset(), 0.5);
        for (w, h, s) in [(7usize, 5usize, 3usize), (6, 4, 2), (9, 9, 1), (1, 1, 4)] {
            let g = SampleGrid::new(w, h, s);
            let values: Vec<u32> = (0..g.len() as u32).collect();
            let mut out = vec![u32::MAX; w * h];
            g.expand_into(&values, &mut out);
            for y in 0..h {
                for x in 0..w {
                    let i = out[y * w + x] as usize;
                    assert_eq!(
                        (i % g.cols(), i / g.cols()),
                        (x / s, y / s),
                        "{w}x{h} s {s} ({x}, {y})"
                    );
                    assert_eq!(i, g.index(x, y));
                }
            }
        }
        let g2 = SampleGrid::new(6000, 4000, 2);
        assert_eq!(g2.block_radius(25), 12);
        assert_eq!(SampleGrid::new(10, 10, 3).block_radius(2), 0);
        assert_eq!(SampleGrid::full(10, 10).block_radius(7), 7);
        assert_eq!(SampleGrid::for_radius(6000, 4000, 25).stride, 3);
        assert_eq!(SampleGrid::new(6000, 4000, 3).block_radius(25), 8);
        assert_eq!(SampleGrid::for_radius(4000, 3000, 19).stride, 2);
        assert_eq!(SampleGrid::for_radius(720, 480, 3).stride, 1);
    }

    /// A row's window means with AVX2 (the segments' sums in the lanes of a vector) are the
    /// baseline's, to the bit: rows whose segments are and are not a multiple of 4 long, and
    /// windows the segments hold or do not.
    #[test]
    fn row_window_means_in_lanes_equal_the_plain_ones() {
        let mut rng = crate::test_rng::Lcg(3);
        for (w, r) in [
            (64usize, 7usize),
            (203, 7),
            (1001, 25),
            (6000, 25),
            (417, 30),
            (90, 25),
        ] {
            let pad: Vec<f32> = (0..w + 2 * r + 1)
                .map(|_| rng.next() * 10f32.powi((rng.next() * 6.0) as i32 - 5))
                .collect();
            let inv = 1.0 / (2 * r + 1) as f64;
            let (mut fast, mut plain) = (vec![0f32; w], vec![0f32; w]);
            row_window_means(&pad, r, inv, &mut fast);
            crate::simd::plain(|| row_window_means(&pad, r, inv, &mut plain));
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&fast), bits(&plain), "{w} px, r {r}");
        }
    }

    #[test]
    fn running_box_mean_equals_two_passes_over_planes_bit_for_bit() {
        // One band; several bands in one piece and across pieces (h = 600 at r = 7: bands of
        // 60 rows); a last band cut short; frames shorter than the window (mirrored rows).
        for (w, h, r) in [
            (37usize, 60usize, 7usize),
            (41, 600, 7),
            (29, 997, 9),
            (101, 290, 25),
            (13, 5, 8),
            (3, 31, 7),
        ] {
            // Values over six decades, as focus measures have.
            let mut rng = crate::test_rng::Lcg(w as u64 * 31 + h as u64);
            let data = (0..w * h)
                .map(|_| rng.next() * 10f32.powi((rng.next() * 6.0) as i32 - 5))
                .collect();
            let f = Plane::from_vec(w, h, data);
            let plain = two_pass_box_mean(&f, r);
            let bits = |p: &Plane| p.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&box_mean(&f, r)), bits(&plain), "{w}x{h} r {r}");
            let baseline = crate::simd::plain(|| box_mean(&f, r));
            assert_eq!(bits(&baseline), bits(&plain), "{w}x{h} r {r}, baseline");
        }
    }

    fn naive_glv(y: &Plane, window: usize) -> Plane {
        let r = (window / 2) as isize;
        let mut out = Plane::new(y.width, y.height, 0.0);
        for yy in 0..y.height {
            for x in 0..y.width {
                let mut vals = Vec::new();
                for dy in -r..=r {
                    for dx in -r..=r {
                        let sx = mirror(x as isize + dx, y.width);
                        let sy = mirror(yy as isize + dy, y.height);
                        vals.push(y.at(sx, sy) as f64);
                    }
                }
                let mu = vals.iter().sum::<f64>() / vals.len() as f64;
                out.data[yy * y.width + x] =
                    vals.iter().map(|v| (v - mu) * (v - mu)).sum::<f64>() as f32;
            }
        }
        out
    }

    fn pseudo_random_plane(w: usize, h: usize, seed: u64) -> Plane {
        let mut rng = crate::test_rng::Lcg(seed);
        let data = (0..w * h).map(|_| rng.next()).collect();
        Plane::from_vec(w, h, data)
    }

    #[test]
    fn fused_focus_measure_equals_the_box_mean_of_the_response() {
        for (w, h) in [(61, 43), (1, 7), (7, 1), (2, 2)] {
            let y = pseudo_random_plane(w, h, 7);
            for op in [
                Operator::ModifiedLaplacian,
                Operator::SumModifiedLaplacian,
                Operator::Tenengrad,
            ] {
                for radius in [0usize, 1, 3] {
                    let fused = focus_measure(&Luma::Plane(y.clone()), op, radius);
                    let plain = box_mean(&pointwise_response(&y, op), radius);
                    assert_eq!(fused.data, plain.data, "{op:?} {w}x{h} r {radius}");
                }
            }
            // GLV: the window variance E[Y²] − E[Y]².
            let glv = focus_measure(&Luma::Plane(y.clone()), Operator::GrayLevelVariance, 2);
            let sq = Plane::from_vec(w, h, y.data.iter().map(|v| v * v).collect());
            let (m, m2) = (box_mean(&y, 2), box_mean(&sq, 2));
            for i in 0..w * h {
                assert_eq!(glv.data[i], (m2.data[i] - m.data[i] * m.data[i]).max(0.0));
            }
        }
    }

    #[test]
    fn box_mean_matches_the_plain_window_mean() {
        // Small frames (one running sum), rows long enough for the interleaved segments,
        // several vertical bands, degenerate sides, and windows wider than the frame.
        for (w, h, radii) in [
            (23, 17, &[1usize, 2, 4][..]),
            (157, 141, &[1, 3, 6, 7][..]),
            (1, 9, &[1, 3][..]),
            (9, 1, &[2][..]),
            (40, 6, &[25][..]),
        ] {
            let f = pseudo_random_plane(w, h, 11);
            for &radius in radii {
                let fast = box_mean(&f, radius);
                let r = radius as isize;
                for yy in 0..h {
                    for x in 0..w {
                        let mut s = 0f64;
                        for dy in -r..=r {
                            for dx in -r..=r {
                                s += f.at(mirror(x as isize + dx, w), mirror(yy as isize + dy, h))
                                    as f64;
                            }
                        }
                        let plain = s / ((2 * r + 1) * (2 * r + 1)) as f64;
                        assert!(
                            (fast.at(x, yy) as f64 - plain).abs() < 1e-5,
                            "{w}x{h} r {radius} ({x},{yy})"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn operators_respond_to_detail_and_not_to_flat_or_linear_images() {
        let flat = Luma::Plane(Plane::new(16, 12, 0.4));
        let ramp = Luma::Plane(Plane::from_vec(
            16,
            12,
            (0..16 * 12).map(|i| 0.01 * (i % 16) as f32).collect(),
        ));
        let noise = pseudo_random_plane(16, 12, 5);
        let noisy = Luma::Plane(noise.clone());
        for op in [
            Operator::GrayLevelVariance,
            Operator::ModifiedLaplacian,
            Operator::Tenengrad,
            Operator::SumModifiedLaplacian,
        ] {
            assert_eq!(Operator::from_name(op.name()), Some(op));
            assert!(
                focus_measure(&flat, op, 2)
                    .data
                    .iter()
                    .all(|&v| v.abs() < 1e-6),
                "{op:?} on flat"
            );
            let textured = focus_measure(&noisy, op, 2).mean();
            assert!(textured > 1e-3, "{op:?}: {textured}");
            if op == Operator::ModifiedLaplacian || op == Operator::SumModifiedLaplacian {
                // The Laplacian ignores a linear ramp away from the mirrored borders.
                assert!(
                    focus_measure(&ramp, op, 1).at(8, 6).abs() < 1e-6,
                    "{op:?} on ramp"
                );
            }
        }
        // GLV through box sums equals the direct definition divided by the window area.
        let direct = gray_level_variance(&noise, 5);
        let fast = focus_measure(&noisy, Operator::GrayLevelVariance, 2);
        for (a, b) in fast.data.iter().zip(&direct.data) {
            assert!((a * 25.0 - b).abs() < 1e-4, "{a} {b}");
        }
        assert_eq!(auto_radius(720, 480), 5);
        assert_eq!(auto_radius(240, 160), 2);
        assert_eq!(auto_radius(360, 240), 3);
        assert_eq!(auto_radius(96, 64), 2);
        assert_eq!(auto_radius(4080, 3072), 32);
    }

    #[test]
    fn pointwise_kernels_match_their_plain_versions() {
        let y = pseudo_random_plane(19, 13, 21);
        let (w, h) = (19usize, 13usize);
        let at = |x: isize, yy: isize| y.data[mirror(yy, h) * w + mirror(x, w)];
        let lapm = pointwise_response(&y, Operator::ModifiedLaplacian);
        let teng = pointwise_response(&y, Operator::Tenengrad);
        let sml = pointwise_response(&y, Operator::SumModifiedLaplacian);
        for yy in 0..h as isize {
            for x in 0..w as isize {
                let c = 2.0 * at(x, yy);
                let ml = (c - at(x - 1, yy) - at(x + 1, yy)).abs()
                    + (c - at(x, yy - 1) - at(x, yy + 1)).abs();
                let i = yy as usize * w + x as usize;
                assert!((lapm.data[i] - ml * ml).abs() < 1e-5);
                assert!((sml.data[i] - ml).abs() < 1e-5);
                let gx = at(x + 1, yy - 1) + 2.0 * at(x + 1, yy) + at(x + 1, yy + 1)
                    - at(x - 1, yy - 1)
                    - 2.0 * at(x - 1, yy)
                    - at(x - 1, yy + 1);
                let gy = at(x - 1, yy + 1) + 2.0 * at(x, yy + 1) + at(x + 1, yy + 1)
                    - at(x - 1, yy - 1)
                    - 2.0 * at(x, yy - 1)
                    - at(x + 1, yy - 1);
                assert!((teng.data[i] - (gx * gx + gy * gy)).abs() < 1e-4);
            }
        }
    }

    #[test]
    fn mirror_reflects_symmetrically() {
        assert_eq!(mirror(-1, 5), 0);
        assert_eq!(mirror(-2, 5), 1);
        assert_eq!(mirror(5, 5), 4);
        assert_eq!(mirror(6, 5), 3);
        assert_eq!(mirror(3, 1), 0);
    }

    #[test]
    fn glv_matches_naive_definition() {
        let y = pseudo_random_plane(17, 11, 3);
        for window in [1, 3, 5] {
            let a = gray_level_variance(&y, window);
            let b = naive_glv(&y, window);
            for (p, q) in a.data.iter().zip(&b.data) {
                assert!((p - q).abs() <= 1e-5 * (1.0 + q.abs()), "{p} vs {q}");
            }
        }
    }

    #[test]
    fn glv_of_known_patch() {
        // A 3x3 image 0..8: at the centre, mean 4 and Σ(y-4)² = 60.
        let y = Plane::from_vec(3, 3, (0..9).map(|v| v as f32).collect());
        let f = gray_level_variance(&y, 3);
        assert!((f.at(1, 1) - 60.0).abs() < 1e-4);
        // A flat image has zero variance everywhere.
        let flat = Plane::new(8, 6, 0.42);
        assert!(gray_level_variance(&flat, 3).data.iter().all(|&v| v == 0.0));
    }

    #[test]
    fn mean_filter_matches_naive_and_keeps_constants() {
        let f = pseudo_random_plane(13, 9, 7);
        let m = mean_filter(&f, 3);
        for yy in 0..9 {
            for x in 0..13 {
                let mut s = 0.0;
                for dy in -1..=1isize {
                    for dx in -1..=1isize {
                        s += f.at(mirror(x as isize + dx, 13), mirror(yy as isize + dy, 9));
                    }
                }
                assert!((m.at(x, yy) - s / 9.0).abs() < 1e-5);
            }
        }
        let c = Plane::new(7, 5, 2.5);
        assert!(mean_filter(&c, 5)
            .data
            .iter()
            .all(|&v| (v - 2.5).abs() < 1e-6));
    }
}

/// Mean over a (2·radius+1)² window with mirrored borders. Windows up to
/// `DIRECT_MAX_RADIUS` are summed outright (`box_mean_direct`); wider ones by running
/// sums (O(1) per pixel, independent of the radius), accumulated in f64 so long rows do not
/// drift.
///
/// A running sum is one long dependency chain, so each row is cut into `SEGMENTS`
/// segments whose sums run interleaved (independent chains the core overlaps), over a copy
/// of the row padded by mirroring (no index mapping in the loop). The vertical pass runs
/// down bands of rows, each band's column sums started afresh, with the horizontal means in
/// a ring of rows (`box_mean_running`); its loop over a row vectorises.
pub fn box_mean(f: &Plane, radius: usize) -> Plane {
    let w = f.width;
    box_mean_of_rows(w, f.height, radius, |y, o| {
        o.copy_from_slice(&f.data[y * w..(y + 1) * w])
    })
}

/// [`box_mean`] of the w × h plane whose row y `row(y, out)` writes (in parallel, and a row
/// near a band's edge more than once), without that plane ever existing.
pub(crate) fn box_mean_of_rows(
    w: usize,
    h: usize,
    radius: usize,
    row: impl Fn(usize, &mut [f32]) + Sync,
) -> Plane {
    box_mean_of_row_streams(w, h, radius, || &row)
}

/// [`box_mean_of_rows`] whose rows come from streams: each piece of the work the box mean
/// runs in parallel takes a stream of its own (`stream()`) and asks it for rows mostly in
/// order, so that a stream can keep what the next row shares with the last ones (the rows
/// of a 3 × 3 response, say).
pub(crate) fn box_mean_of_row_streams<R: FnMut(usize, &mut [f32])>(
    w: usize,
    h: usize,
    radius: usize,
    stream: impl Fn() -> R + Sync,
) -> Plane {
    if radius > 0 && w > 0 && h > 0 && radius <= DIRECT_MAX_RADIUS {
        return box_mean_direct(w, h, radius, stream);
    }
    if radius == 0 || w == 0 || h == 0 {
        // Written in full: a pooled buffer needs no zeroing.
        let mut out = crate::buffers::take_f32(w * h);
        out.par_chunks_mut(w.max(1))
            .enumerate()
            .for_each_init(&stream, |row, (y, o)| row(y, o));
        return Plane::from_vec(w, h, out);
    }
    box_mean_running(w, h, radius, stream)
}

/// [`box_mean_of_rows`] for wide windows, by running sums: per row the horizontal window
/// means ([`row_window_means`]), and down the columns a running f64 sum of those rows,
/// started afresh at every band of [`column_band`] rows (so that its rounding does not run
/// on over the whole frame).
///
/// Pieces of whole bands run in parallel. Each keeps the horizontal means of the rows its
/// column sums still need in a ring of `2r + 2` rows (1.2 MB for 6000-pixel rows at r = 25,
/// within a core's cache), so no plane of them is ever written and read back; the `2r`
/// rows a piece reads above its first band are computed by both pieces that read them.
fn box_mean_running<R: FnMut(usize, &mut [f32])>(
    w: usize,
    h: usize,
    r: usize,
    stream: impl Fn() -> R + Sync,
) -> Plane {
    let inv = 1.0 / (2 * r + 1) as f64;
    let band = column_band(r);
    // A few pieces a thread, so that the threads' shares even out.
    let bands = h.div_ceil(band);
    let piece = bands.div_ceil(4 * rayon::current_num_threads()).max(1) * band;
    let slots = 2 * r + 2;
    #[derive(Default)]
    struct Scratch {
        pad: Vec<f32>,
        ring: Vec<f32>,
        acc: Vec<f64>,
    }
    // Written in full: a pooled buffer needs no zeroing.
    let mut out = crate::buffers::take_f32(w * h);
    out.par_chunks_mut(piece * w)
        .enumerate()
        .for_each_init(Scratch::default, |s, (p, chunk)| {
            let Scratch { pad, ring, acc } = s;
            let mut row = stream();
            pad.resize(w + 2 * r + 1, 0.0);
            ring.resize(slots * w, 0.0);
            acc.resize(w, 0.0);
            let slot = |v: isize| v.rem_euclid(slots as isize) as usize * w;
            // The horizontal means of (mirrored) row v into its slot of the ring.
            let mut horizontal = |ring: &mut [f32], v: isize| {
                // pad[r + x] = row(x) for x in −r ..= w + r, mirrored outside the row.
                row(mirror(v, h), &mut pad[r..r + w]);
                for i in 0..r {
                    pad[i] = pad[r + mirror(i as isize - r as isize, w)];
                }
                for x in w..w + r + 1 {
                    pad[r + x] = pad[r + mirror(x as isize, w)];
                }
                let at = slot(v);
                row_window_means(pad, r, inv, &mut ring[at..at + w]);
            };
            let (p0, ri, rows) = (p * piece, r as isize, chunk.len() / w);
            // The next row whose horizontal means the ring does not hold yet.
            let mut next = p0 as isize - ri;
            for (j, o) in chunk.chunks_exact_mut(w).enumerate() {
                let y = (p0 + j) as isize;
                if (p0 + j) % band == 0 {
                    while next <= y + ri {
                        horizontal(ring, next);
                        next += 1;
                    }
                    acc.fill(0.0);
                    for d in -ri..=ri {
                        let at = slot(y + d);
                        column_add(acc, &ring[at..at + w]);
                    }
                }
                if (p0 + j + 1) % band == 0 || j + 1 == rows {
                    // The band's last row: its sum goes no further.
                    column_scale(acc, inv, o);
                    continue;
                }
                // Row y + r + 1 takes the slot of row y − r − 1, which no sum needs any more.
                horizontal(ring, y + ri + 1);
                next = y + ri + 2;
                let (add, sub) = (slot(y + ri + 1), slot(y - ri));
                column_step(acc, &ring[add..add + w], &ring[sub..sub + w], inv, o);
            }
        });
    Plane::from_vec(w, h, out)
}

/// Where a measure is evaluated: the `stride` × `stride` blocks of a `width` × `height`
/// frame (those at the right and bottom may be partial), each measured over the window of
/// whole blocks about it (`focus_measure_on_grid`) and standing at its centre. Stride 1 is
/// every pixel (docs/design.md#sample-grid).
///
/// A wide focus window's measure is smooth at the scale of the window, so its curves and
/// their peaks need not be followed at every pixel: at 24 MP (r = 25, a 51-pixel window)
/// blocks of 3 × 3 still sample each window 17 times across.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SampleGrid {
    /// The frame's width, pixels.
    pub width: usize,
    /// The frame's height, pixels.
    pub height: usize,
    /// A block's side, pixels (1: every pixel).
    pub stride: usize,
}

impl SampleGrid {
    /// Every pixel.
    pub fn full(width: usize, height: usize) -> Self {
        SampleGrid {
            width,
            height,
            stride: 1,
        }
    }

    /// Blocks of `stride` × `stride` pixels (a stride of 0 is taken as 1).
    pub fn new(width: usize, height: usize, stride: usize) -> Self {
        SampleGrid {
            width,
            height,
            stride: stride.max(1),
        }
    }

    /// The default grid of a window of radius `r`: a stride of one per `RADIUS_PER_STRIDE`
    /// pixels of radius (every pixel below that), so that a window spans at least 16 blocks.
    pub fn for_radius(width: usize, height: usize, r: usize) -> Self {
        Self::new(width, height, r / RADIUS_PER_STRIDE)
    }

    /// Blocks across.
    pub fn cols(&self) -> usize {
        self.width.div_ceil(self.stride)
    }

    /// Blocks down.
    pub fn rows(&self) -> usize {
        self.height.div_ceil(self.stride)
    }

    /// Blocks.
    pub fn len(&self) -> usize {
        self.cols() * self.rows()
    }

    /// No blocks: the frame is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Where a whole block's point lies from its first pixel, in pixels: its centre.
    pub fn centre_offset(&self) -> f64 {
        (self.stride - 1) as f64 / 2.0
    }

    /// The window radius, in blocks, closest to a window of radius `r` pixels: 2q + 1 blocks
    /// span about 2r + 1 pixels (q = 12 blocks of 2 for r = 25: 50 pixels for 51).
    pub fn block_radius(&self, r: usize) -> usize {
        let blocks = (2 * r + 1) as f64 / self.stride as f64;
        ((blocks - 1.0) / 2.0).round().max(0.0) as usize
    }

    /// The block that holds pixel `x` (of either axis).
    #[inline]
    pub fn cell(&self, x: usize) -> usize {
        x / self.stride
    }

    /// The block that holds pixel (x, y), as an index into a grid plane.
    #[inline]
    pub fn index(&self, x: usize, y: usize) -> usize {
        self.cell(y) * self.cols() + self.cell(x)
    }

    /// A grid plane's values at every pixel of the frame, each pixel its block's value
    /// (row by row in parallel, into `out`: `width` × `height`).
    pub fn expand_into<T: Copy + Send + Sync>(&self, grid: &[T], out: &mut [T]) {
        let (w, gw) = (self.width, self.cols());
        assert_eq!(grid.len(), self.len());
        assert_eq!(out.len(), w * self.height);
        if w == 0 {
            return;
        }
        let s = self.stride;
        out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
            let g = &grid[self.cell(y) * gw..][..gw];
            if s == 1 {
                row.copy_from_slice(g);
                return;
            }
            for (block, &v) in row.chunks_mut(s).zip(g) {
                block.fill(v);
            }
        });
    }

    /// The stream of the grid's rows of block means of the frame rows that `rows()`'s
    /// streams give: row j is the mean of every block of frame rows s·j .. s·j + s (fewer at
    /// the bottom), each block's pixels summed in order, rows first.
    fn block_rows<'a, R: FnMut(usize, &mut [f32]) + 'a>(
        &self,
        rows: impl Fn() -> R + Sync + 'a,
    ) -> impl Fn() -> RowStream<'a> + Sync + 'a {
        let grid = *self;
        move || {
            let mut row = rows();
            let (w, h, s) = (grid.width, grid.height, grid.stride);
            let (mut line, mut acc) = (vec![0f32; w], vec![0f32; w]);
            Box::new(move |j: usize, out: &mut [f32]| {
                let (y0, y1) = (s * j, (s * j + s).min(h));
                row(y0, &mut acc);
                for y in y0 + 1..y1 {
                    row(y, &mut line);
                    for (a, &v) in acc.iter_mut().zip(&line) {
                        *a += v;
                    }
                }
                block_means(&acc, s, (y1 - y0) as f32, out);
            })
        }
    }
}

/// A stream of rows (see [`box_mean_of_row_streams`]), boxed.
type RowStream<'a> = Box<dyn FnMut(usize, &mut [f32]) + 'a>;

crate::avx2_kernel! {
/// out[i] = the sum of `sums[s·i .. s·i + s]` (fewer at the end) over its count times `rows`.
fn block_means(sums: &[f32], s: usize, rows: f32, out: &mut [f32]) {
    let whole = sums.len() / s;
    // Strides 2 and 3 written out: the sums in the order the general case adds them.
    if s == 2 {
        let inv = 1.0 / (2.0 * rows);
        for (o, p) in out.iter_mut().zip(sums.chunks_exact(2)) {
            *o = (p[0] + p[1]) * inv;
        }
    } else if s == 3 {
        let inv = 1.0 / (3.0 * rows);
        for (o, p) in out.iter_mut().zip(sums.chunks_exact(3)) {
            *o = (p[0] + p[1] + p[2]) * inv;
        }
    } else {
        let inv = 1.0 / (s as f32 * rows);
        for (o, p) in out.iter_mut().zip(sums.chunks_exact(s)) {
            *o = p.iter().sum::<f32>() * inv;
        }
    }
    if whole < out.len() {
        let tail = &sums[whole * s..];
        out[whole] = tail.iter().sum::<f32>() / (tail.len() as f32 * rows);
    }
}
}

/// See [`SampleGrid::for_radius`].
pub const RADIUS_PER_STRIDE: usize = 8;

/// Rows a column running sum of [`box_mean_running`] runs over before it is started afresh
/// (at least four windows).
fn column_band(r: usize) -> usize {
    BAND_ROWS.max(4 * (2 * r + 1))
}

crate::avx2_kernel! {
/// acc[x] += row[x], in f64.
fn column_add(acc: &mut [f64], row: &[f32]) {
    for (a, &v) in acc.iter_mut().zip(row) {
        *a += v as f64;
    }
}
}

crate::avx2_kernel! {
/// out[x] = acc[x] · inv.
fn column_scale(acc: &[f64], inv: f64, out: &mut [f32]) {
    for (o, &a) in out.iter_mut().zip(acc) {
        *o = (a * inv) as f32;
    }
}
}

crate::avx2_kernel! {
/// One row of a column running sum: out[x] = acc[x] · inv, then the sum moves down a row,
/// taking in `add` and letting go of `sub` (AVX2: four f64 sums a vector instead of two).
fn column_step(acc: &mut [f64], add: &[f32], sub: &[f32], inv: f64, out: &mut [f32]) {
    for (((o, a), &p), &q) in out.iter_mut().zip(acc.iter_mut()).zip(add).zip(sub) {
        *o = (*a * inv) as f32;
        *a += p as f64 - q as f64;
    }
}
}

/// Windows up to this radius are summed directly ([`box_mean_direct`]), wider ones by
/// running sums.
const DIRECT_MAX_RADIUS: usize = 6;

/// [`box_mean_of_rows`] for small windows: each window summed outright, in f32 (the samples
/// are added in order, no running sum that could carry a large value's rounding into a flat
/// neighbourhood), so both passes are plain adds of shifted rows that vectorise.
///
/// Bands of output rows run in parallel; each computes the horizontal sums of the rows its
/// windows read (its own and `radius` above and below, mirrored at the borders) into a
/// buffer of its own that stays in cache, then adds them up vertically. No intermediate
/// plane; the rows shared by two bands are computed by both.
fn box_mean_direct<R: FnMut(usize, &mut [f32])>(
    w: usize,
    h: usize,
    r: usize,
    stream: impl Fn() -> R + Sync,
) -> Plane {
    let d = 2 * r + 1;
    let scale = 1.0 / (d * d) as f32;
    let band = (8 * d).max(32);
    let mut out = crate::buffers::take_f32(w * h);
    out.par_chunks_mut(band * w)
        .enumerate()
        .for_each(|(b, chunk)| {
            // The band's scratch, this thread's from one frame to the next (no fresh pages).
            crate::buffers::with_scratch(|pad, sums| {
                let mut row = stream();
                let (y0, rows) = (b * band, chunk.len() / w);
                // pad[r + x] = row(x) for x in −r .. w + r, mirrored outside the row.
                pad.resize(w + 2 * r, 0.0);
                sums.resize((rows + 2 * r) * w, 0.0);
                for (j, s) in sums.chunks_exact_mut(w).enumerate() {
                    row(
                        mirror((y0 + j) as isize - r as isize, h),
                        &mut pad[r..r + w],
                    );
                    for i in 0..r {
                        pad[i] = pad[r + mirror(i as isize - r as isize, w)];
                        pad[r + w + i] = pad[r + mirror((w + i) as isize, w)];
                    }
                    window_sums(pad, 1, d, 1.0, s);
                }
                for (t, o) in chunk.chunks_exact_mut(w).enumerate() {
                    window_sums(&sums[t * w..], w, d, scale, o);
                }
            })
        });
    Plane::from_vec(w, h, out)
}

crate::avx2_kernel! {
/// out[x] = scale · Σ_{t < d} src[t · stride + x], the samples added in order of t: the
/// horizontal sums of a padded row (stride 1) or the vertical sums of consecutive rows
/// (stride w). Lanes of 32 keep their sums in registers over the d samples; a row that is
/// not a whole number of lanes ends with one that overlaps the one before (its pixels get
/// the same sums again).
fn window_sums(src: &[f32], stride: usize, d: usize, scale: f32, out: &mut [f32]) {
    const L: usize = 32;
    let n = out.len();
    // A nested function, not a closure: a closure is compiled apart from the kernel (for
    // the baseline target, not AVX2) unless the compiler happens to inline it.
    #[inline(always)]
    fn lane(src: &[f32], stride: usize, d: usize, scale: f32, x: usize, out: &mut [f32]) {
        let mut acc = [0f32; L];
        for t in 0..d {
            let s = &src[t * stride + x..][..L];
            for j in 0..L {
                acc[j] += s[j];
            }
        }
        for (o, a) in out[x..x + L].iter_mut().zip(acc) {
            *o = a * scale;
        }
    }
    if n < L {
        for x in 0..n {
            let mut acc = 0f32;
            for t in 0..d {
                acc += src[t * stride + x];
            }
            out[x] = acc * scale;
        }
        return;
    }
    for x in (0..n - L + 1).step_by(L) {
        lane(src, stride, d, scale, x, out);
    }
    if !n.is_multiple_of(L) {
        lane(src, stride, d, scale, n - L, out);
    }
}
}

/// Independent running sums per row in [`box_mean`] (four: [`row_window_means`] names them).
const SEGMENTS: usize = 4;
const _: () = assert!(
    SEGMENTS == 4,
    "row_window_means is written for four segments"
);
/// Rows per band of [`box_mean`]'s vertical pass (at least four windows).
const BAND_ROWS: usize = 32;

crate::avx2_kernel! {
/// out[x] = mean of row[x − r ..= x + r] with `pad[r + x]` = row(x) for x in −r ..= w + r.
fn row_window_means(pad: &[f32], r: usize, inv: f64, out: &mut [f32]) {
    let w = out.len();
    // pad[x + r + d] = row(x + d) for d in −r ..= r + 1.
    let window_sum = |x: usize| -> f64 { pad[x..=x + 2 * r].iter().map(|&v| v as f64).sum() };
    let seg = w / SEGMENTS;
    if seg < 2 * r + 1 {
        let mut s = window_sum(0);
        for (x, o) in out.iter_mut().enumerate() {
            *o = (s * inv) as f32;
            s += pad[x + 2 * r + 1] as f64 - pad[x] as f64;
        }
        return;
    }
    let mut sums = [0f64; SEGMENTS];
    for (q, s) in sums.iter_mut().enumerate() {
        *s = window_sum(q * seg);
    }
    // The segments' outputs, the samples leaving their windows and those entering, as slices
    // of one length (so the loop has no bounds checks); the sums stay in registers.
    let d = 2 * r + 1;
    let (o0, rest) = out.split_at_mut(seg);
    let (o1, rest) = rest.split_at_mut(seg);
    let (o2, rest) = rest.split_at_mut(seg);
    let o3 = &mut rest[..seg];
    let leave = |q: usize| &pad[q * seg..(q + 1) * seg];
    let enter = |q: usize| &pad[q * seg + d..(q + 1) * seg + d];
    let (l0, l1, l2, l3) = (leave(0), leave(1), leave(2), leave(3));
    let (e0, e1, e2, e3) = (enter(0), enter(1), enter(2), enter(3));
    // With AVX2 the four sums run as the lanes of one vector, four samples at a time
    // ([`segment_sums_avx2`]); the rest of each segment as it is below.
    #[cfg(target_arch = "x86_64")]
    let start = if crate::simd::has_avx2() {
        let n = seg - seg % 4;
        // SAFETY: the CPU has AVX2 (checked just above); every slice holds `seg` ≥ n samples.
        unsafe {
            segment_sums_avx2(
                [e0, e1, e2, e3],
                [l0, l1, l2, l3],
                [&mut o0[..n], &mut o1[..n], &mut o2[..n], &mut o3[..n]],
                &mut sums,
                inv,
            )
        };
        n
    } else {
        0
    };
    #[cfg(not(target_arch = "x86_64"))]
    let start = 0;
    let [mut s0, mut s1, mut s2, mut s3] = sums;
    for t in start..seg {
        o0[t] = (s0 * inv) as f32;
        s0 += e0[t] as f64 - l0[t] as f64;
        o1[t] = (s1 * inv) as f32;
        s1 += e1[t] as f64 - l1[t] as f64;
        o2[t] = (s2 * inv) as f32;
        s2 += e2[t] as f64 - l2[t] as f64;
        o3[t] = (s3 * inv) as f32;
        s3 += e3[t] as f64 - l3[t] as f64;
    }
    // The last segment runs on to the end of the row.
    let mut s = s3;
    for x in SEGMENTS * seg..w {
        out[x] = (s * inv) as f32;
        s += pad[x + 2 * r + 1] as f64 - pad[x] as f64;
    }
}
}

/// [`row_window_means`]'s four running sums over the first `out[q].len()` samples of their
/// segments (a multiple of 4, the same for all four), with AVX2: the four sums are the lanes
/// of one vector of f64, and four consecutive samples of each segment are loaded at once and
/// transposed into four vectors of one sample of every segment. Per sum the same operations
/// in the same order as the scalar loop (output, then the sample entering less the one
/// leaving), so the same bits.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn segment_sums_avx2(
    enter: [&[f32]; 4],
    leave: [&[f32]; 4],
    out: [&mut [f32]; 4],
    sums: &mut [f64; 4],
    inv: f64,
) {
    use std::arch::x86_64::*;
    let n = out[0].len();
    assert!(n.is_multiple_of(4));
    assert!((0..4).all(|q| out[q].len() == n && enter[q].len() >= n && leave[q].len() >= n));
    // Rows a0..a3 (four samples of each segment) into columns (one sample of each).
    #[inline(always)]
    unsafe fn transpose(a: [__m128; 4]) -> [__m128; 4] {
        let (t0, t1) = (_mm_unpacklo_ps(a[0], a[1]), _mm_unpackhi_ps(a[0], a[1]));
        let (t2, t3) = (_mm_unpacklo_ps(a[2], a[3]), _mm_unpackhi_ps(a[2], a[3]));
        [
            _mm_movelh_ps(t0, t2),
            _mm_movehl_ps(t2, t0),
            _mm_movelh_ps(t1, t3),
            _mm_movehl_ps(t3, t1),
        ]
    }
    let mut s = _mm256_loadu_pd(sums.as_ptr());
    let invv = _mm256_set1_pd(inv);
    let [o0, o1, o2, o3] = out;
    for t in (0..n).step_by(4) {
        let load = |v: &[&[f32]; 4]| {
            transpose([
                _mm_loadu_ps(v[0][t..t + 4].as_ptr()),
                _mm_loadu_ps(v[1][t..t + 4].as_ptr()),
                _mm_loadu_ps(v[2][t..t + 4].as_ptr()),
                _mm_loadu_ps(v[3][t..t + 4].as_ptr()),
            ])
        };
        let (e, l) = (load(&enter), load(&leave));
        let mut o = [_mm_setzero_ps(); 4];
        for j in 0..4 {
            o[j] = _mm256_cvtpd_ps(_mm256_mul_pd(s, invv));
            let step = _mm256_sub_pd(_mm256_cvtps_pd(e[j]), _mm256_cvtps_pd(l[j]));
            s = _mm256_add_pd(s, step);
        }
        let o = transpose(o);
        _mm_storeu_ps(o0[t..t + 4].as_mut_ptr(), o[0]);
        _mm_storeu_ps(o1[t..t + 4].as_mut_ptr(), o[1]);
        _mm_storeu_ps(o2[t..t + 4].as_mut_ptr(), o[2]);
        _mm_storeu_ps(o3[t..t + 4].as_mut_ptr(), o[3]);
    }
    _mm256_storeu_pd(sums.as_mut_ptr(), s);
}

/// Focus-measure operators (Pertuz et al. 2013 names), each aggregated by a box mean
/// (docs/design.md#focus-measure).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Operator {
    /// GLVA: local variance of Y over the window.
    GrayLevelVariance,
    /// LAPM energy: mean of ML² where ML = |2Y − Y₋ₓ − Y₊ₓ| + |2Y − Y₋ᵧ − Y₊ᵧ|.
    ModifiedLaplacian,
    /// TENG: mean of Sobel Gx² + Gy².
    Tenengrad,
    /// SML (Nayar): mean of ML (not squared).
    SumModifiedLaplacian,
}

impl Operator {
    /// The operator of a command-line name: `glv`, `lapm`, `teng` or `sml`, or the long
    /// names (`gray-level-variance`, `modified-laplacian`, `tenengrad`,
    /// `sum-modified-laplacian`).
    pub fn from_name(name: &str) -> Option<Operator> {
        match name {
            "glv" | "gray-level-variance" => Some(Operator::GrayLevelVariance),
            "lapm" | "modified-laplacian" => Some(Operator::ModifiedLaplacian),
            "teng" | "tenengrad" => Some(Operator::Tenengrad),
            "sml" | "sum-modified-laplacian" => Some(Operator::SumModifiedLaplacian),
            _ => None,
        }
    }

    /// The short name [`Operator::from_name`] reads.
    pub fn name(&self) -> &'static str {
        match self {
            Operator::GrayLevelVariance => "glv",
            Operator::ModifiedLaplacian => "lapm",
            Operator::Tenengrad => "teng",
            Operator::SumModifiedLaplacian => "sml",
        }
    }
}

/// Window radius that scales with resolution (docs/design.md#focus-measure): about 1/96
/// of the shorter side, at least 2 (a 5×5 window), so that the window covers a similar
/// share of the blur at any size. 1/96 rather than 1/160 with the end-of-bracket rule
/// (docs/robustness.md, change 11).
pub fn auto_radius(width: usize, height: usize) -> usize {
    (width.min(height) as f64 / RADIUS_DIVISOR).round().max(2.0) as usize
}

/// The shorter side over the window radius ([`auto_radius`]).
pub const RADIUS_DIVISOR: f64 = 96.0;

/// How `op`'s windowed measure of a texture scales with the image's magnification m
/// (docs/design.md#magnification): as m^−p. A derivative of an image shrunk by m grows by
/// 1/m, so the squared gradient (TENG) goes as m^−2, the modified Laplacian (SML) as m^−2
/// and its square (LAPM) as m^−4; the gray-level variance over a fixed window changes only
/// with the texture's spectrum (0). Focus breathing shrinks the far steps' images, so
/// their measures are multiplied by m^p.
pub fn magnification_exponent(op: Operator) -> i32 {
    match op {
        Operator::GrayLevelVariance => 0,
        Operator::Tenengrad | Operator::SumModifiedLaplacian => 2,
        Operator::ModifiedLaplacian => 4,
    }
}

/// The single-curve credibility (the fit's width over the peak's contrast, focus steps) is
/// divided by this, so that one threshold serves every operator: a squared gradient's curves
/// are broader and flatter than a squared Laplacian's, their contrast (peak over mean) far
/// lower for the same depth precision. Tenengrad's value was chosen on the robustness
/// suite's one-aperture cells (`eval --suite`; docs/robustness.md), where smaller values flag
/// most pixels whose depth is right. See docs/design.md#credibility.
pub fn single_curve_scale(op: Operator) -> f32 {
    match op {
        Operator::Tenengrad => 16.0,
        _ => 1.0,
    }
}

/// Per-pixel response of `op` before aggregation. Rows run in parallel; each reads its three
/// source rows (mirrored at the borders) as slices, so the inner loop has no index mapping.
#[cfg(test)]
pub fn pointwise_response(y: &Plane, op: Operator) -> Plane {
    let (w, h) = (y.width, y.height);
    if op == Operator::GrayLevelVariance {
        return y.clone();
    }
    let mut out = vec![0f32; w * h];
    out.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(yy, o)| response_row(y, op, yy, o));
    Plane::from_vec(w, h, out)
}

/// Row `yy` of [`pointwise_response`] into `o` (GLV's response is Y itself).
fn response_row(y: &Plane, op: Operator, yy: usize, o: &mut [f32]) {
    let (w, h) = (y.width, y.height);
    let row = |r: isize| -> &[f32] {
        let r = mirror(r, h);
        &y.data[r * w..(r + 1) * w]
    };
    response_of_rows(
        row(yy as isize - 1),
        row(yy as isize),
        row(yy as isize + 1),
        op,
        o,
    );
}

/// The modified Laplacian of one sample `c` with its neighbours left, right, up and down:
/// |2c − l − r| + |2c − u − d| (Nayar and Nakagawa). The one definition of it: the focus
/// measures here (ML, its square LAPM, SML) and the textureless regions' colour response
/// ([`crate::textureless`]) use it.
#[inline(always)]
pub(crate) fn modified_laplacian(c: f32, l: f32, r: f32, u: f32, d: f32) -> f32 {
    let cc = 2.0 * c;
    (cc - l - r).abs() + (cc - u - d).abs()
}

crate::avx2_kernel! {
/// The response of row c, with u the row above and d the row below it (mirrored at the
/// frame's top and bottom), into `o`.
fn response_of_rows(u: &[f32], c: &[f32], d: &[f32], op: Operator, o: &mut [f32]) {
    let w = o.len();
    // Column x's left and right neighbours, mirrored at the borders.
    let (left, right) = (
        |x: usize| if x == 0 { mirror(-1, w) } else { x - 1 },
        |x: usize| {
            if x + 1 == w {
                mirror(w as isize, w)
            } else {
                x + 1
            }
        },
    );
    match op {
        Operator::GrayLevelVariance => o.copy_from_slice(c),
        Operator::ModifiedLaplacian | Operator::SumModifiedLaplacian => {
            let squared = op == Operator::ModifiedLaplacian;
            let ml = |x: usize, l: usize, r: usize| {
                let v = modified_laplacian(c[x], c[l], c[r], u[x], d[x]);
                if squared {
                    v * v
                } else {
                    v
                }
            };
            o[0] = ml(0, left(0), right(0));
            if w > 2 {
                // The interior as zipped slices (no index arithmetic, no bounds checks), one
                // loop per variant: it vectorises.
                let n = w - 2;
                let inner = o[1..w - 1]
                    .iter_mut()
                    .zip(&c[..n])
                    .zip(&c[1..n + 1])
                    .zip(&c[2..])
                    .zip(&u[1..n + 1])
                    .zip(&d[1..n + 1]);
                let v = |l: f32, cc: f32, r: f32, uu: f32, dd: f32| {
                    modified_laplacian(cc, l, r, uu, dd)
                };
                if squared {
                    for (((((o, &l), &cc), &r), &uu), &dd) in inner {
                        let m = v(l, cc, r, uu, dd);
                        *o = m * m;
                    }
                } else {
                    for (((((o, &l), &cc), &r), &uu), &dd) in inner {
                        *o = v(l, cc, r, uu, dd);
                    }
                }
            }
            if w > 1 {
                o[w - 1] = ml(w - 1, left(w - 1), right(w - 1));
            }
        }
        Operator::Tenengrad => {
            let sobel = |x: usize, l: usize, r: usize| {
                let gx = u[r] + 2.0 * c[r] + d[r] - u[l] - 2.0 * c[l] - d[l];
                let gy = d[l] + 2.0 * d[x] + d[r] - u[l] - 2.0 * u[x] - u[r];
                gx * gx + gy * gy
            };
            o[0] = sobel(0, left(0), right(0));
            if w > 2 {
                let n = w - 2;
                let (ul, ux, ur) = (&u[..n], &u[1..n + 1], &u[2..n + 2]);
                let (cl, cr) = (&c[..n], &c[2..n + 2]);
                let (dl, dx, dr) = (&d[..n], &d[1..n + 1], &d[2..n + 2]);
                for (x, o) in o[1..w - 1].iter_mut().enumerate() {
                    let gx = ur[x] + 2.0 * cr[x] + dr[x] - ul[x] - 2.0 * cl[x] - dl[x];
                    let gy = dl[x] + 2.0 * dx[x] + dr[x] - ul[x] - 2.0 * ux[x] - ur[x];
                    *o = gx * gx + gy * gy;
                }
            }
            if w > 1 {
                o[w - 1] = sobel(w - 1, left(w - 1), right(w - 1));
            }
        }
    }
}
}

/// A focus measure: `op` aggregated by a box mean of the given radius. The response is
/// computed row by row straight into the box mean's horizontal pass, never as a plane; a
/// luma held as codes is converted as the rows are read, with the same bits as its plane's.
pub fn focus_measure(y: &Luma, op: Operator, radius: usize) -> Plane {
    let (w, h) = y.size();
    focus_measure_on_grid(y, op, radius, SampleGrid::full(w, h))
}

/// [`focus_measure`] at the points of `grid` only (a plane of its size): the full measure's
/// values there, bit for bit (docs/design.md#focus-measure, #sample-grid).
pub fn focus_measure_on_grid(y: &Luma, op: Operator, radius: usize, grid: SampleGrid) -> Plane {
    assert_eq!((grid.width, grid.height), y.size(), "grid size");
    measure_with(
        grid,
        op,
        radius,
        |yy, o| y.row_into(yy, o),
        || {
            let mut rows = LumaRows::new(y);
            move |yy, o: &mut [f32]| rows.response(op, yy, o)
        },
    )
}

/// The focus measure on `grid` of a luma whose row y `luma_row` writes, and whose response
/// rows the streams from `responses` write (see [`box_mean_of_row_streams`]). On a coarser
/// grid the responses (the luma and its square, for the variance) are averaged over each
/// block first, and the window is [`SampleGrid::block_radius`] whole blocks.
fn measure_with<R: FnMut(usize, &mut [f32])>(
    grid: SampleGrid,
    op: Operator,
    radius: usize,
    luma_row: impl Fn(usize, &mut [f32]) + Sync,
    responses: impl Fn() -> R + Sync,
) -> Plane {
    let (w, h) = (grid.cols(), grid.rows());
    let r = grid.block_radius(radius);
    let coarse = grid.stride > 1;
    match op {
        Operator::GrayLevelVariance => {
            let square = |yy: usize, o: &mut [f32]| {
                luma_row(yy, o);
                for v in o.iter_mut() {
                    *v = *v * *v;
                }
            };
            let (mean, mean_sq) = if coarse {
                (
                    box_mean_of_row_streams(w, h, r, grid.block_rows(|| &luma_row)),
                    box_mean_of_row_streams(w, h, r, grid.block_rows(|| square)),
                )
            } else {
                (
                    box_mean_of_rows(w, h, r, &luma_row),
                    box_mean_of_rows(w, h, r, square),
                )
            };
            let data = mean_sq
                .data
                .iter()
                .zip(&mean.data)
                .map(|(s, m)| (s - m * m).max(0.0))
                .collect();
            Plane::from_vec(w, h, data)
        }
        _ if coarse => box_mean_of_row_streams(w, h, r, grid.block_rows(responses)),
        _ => box_mean_of_row_streams(w, h, r, responses),
    }
}

/// A luma's rows as a stream of response rows reads them: a plane's in place; codes
/// converted, the last three rows kept, so that going down the frame converts each row once.
struct LumaRows<'a> {
    luma: &'a Luma,
    rows: [Vec<f32>; 3],
    /// The source row each slot holds (`usize::MAX`: none yet).
    held: [usize; 3],
}

impl<'a> LumaRows<'a> {
    fn new(luma: &'a Luma) -> Self {
        let w = match luma {
            Luma::Plane(_) => 0,
            Luma::Codes(c) => c.width,
        };
        LumaRows {
            luma,
            rows: [vec![0.0; w], vec![0.0; w], vec![0.0; w]],
            held: [usize::MAX; 3],
        }
    }

    /// Response row `yy` into `o`, as [`response_row`] gives it from the luma plane.
    fn response(&mut self, op: Operator, yy: usize, o: &mut [f32]) {
        let codes = match self.luma {
            Luma::Plane(p) => return response_row(p, op, yy, o),
            Luma::Codes(c) => c,
        };
        let h = codes.height;
        let want = [mirror(yy as isize - 1, h), yy, mirror(yy as isize + 1, h)];
        for &y in &want {
            if !self.held.contains(&y) {
                // A slot whose row this response does not read (three slots, at most two of
                // them holding rows it reads while one is missing).
                let slot = (0..3)
                    .find(|&i| !want.contains(&self.held[i]))
                    .expect("a free slot");
                codes.row_into(y, &mut self.rows[slot]);
                self.held[slot] = y;
            }
        }
        let at = |y: usize| self.held.iter().position(|&r| r == y).expect("held");
        let (u, c, d) = (at(want[0]), at(want[1]), at(want[2]));
        response_of_rows(&self.rows[u], &self.rows[c], &self.rows[d], op, o);
    }
}
