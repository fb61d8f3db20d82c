//! The working resolution of large frames: the dual method's maps averaged over blocks for
//! the regularisation, and the result resampled back to full size.

use rayon::prelude::*;

use crate::buffers;
use crate::image::{Plane, RgbImage};

/// The integer factor that brings a `w`×`h` frame to at most `max_mp` megapixels (1 when
/// it already is, or when `max_mp` is not positive).
pub(crate) fn working_factor(w: usize, h: usize, max_mp: f64) -> usize {
    if !(max_mp > 0.0) {
        return 1;
    }
    let mut f = 1usize;
    while ((w.div_ceil(f) * h.div_ceil(f)) as f64) > max_mp * 1e6 {
        f += 1;
    }
    f
}

/// The dual method's inputs averaged over `factor`×`factor` blocks (partial at the right and
/// bottom): the measured depth weighted by confidence, the confidence itself (its block mean
/// where at least half the block was measured, else 0: the block is filled), and the colour.
pub(super) struct Downsampled {
    pub(super) initial: Plane,
    pub(super) confidence: Vec<f32>,
    pub(super) guide: RgbImage,
}

impl Downsampled {
    pub(super) fn new(initial: &Plane, confidence: &[f32], aif: &RgbImage, factor: usize) -> Self {
        let (w, h) = (initial.width, initial.height);
        let (lw, lh) = (w.div_ceil(factor), h.div_ceil(factor));
        let cells: Vec<(f32, f32, [u8; 3])> = (0..lw * lh)
            .into_par_iter()
            .map(|c| {
                let (bx, by) = (c % lw, c / lw);
                let (x0, y0) = (bx * factor, by * factor);
                let (x1, y1) = ((x0 + factor).min(w), (y0 + factor).min(h));
                let (mut wsum, mut vsum, mut measured, mut all) = (0f64, 0f64, 0usize, 0usize);
                let (mut plain, mut rgb) = (0f64, [0u64; 3]);
                for y in y0..y1 {
                    for x in x0..x1 {
                        let i = y * w + x;
                        let cf = confidence[i] as f64;
                        if cf > 0.0 {
                            wsum += cf;
                            vsum += cf * initial.data[i] as f64;
                            measured += 1;
                        }
                        plain += initial.data[i] as f64;
                        all += 1;
                        for k in 0..3 {
                            rgb[k] += aif.data[3 * i + k] as u64;
                        }
                    }
                }
                let colour = rgb.map(|v| ((v + all as u64 / 2) / all as u64) as u8);
                if 2 * measured >= all && wsum > 0.0 {
                    ((vsum / wsum) as f32, (wsum / all as f64) as f32, colour)
                } else {
                    ((plain / all as f64) as f32, 0.0, colour)
                }
            })
            .collect();
        let mut guide = RgbImage::new(lw, lh);
        for (i, c) in cells.iter().enumerate() {
            guide.data[3 * i..3 * i + 3].copy_from_slice(&c.2);
        }
        Downsampled {
            initial: Plane::from_vec(lw, lh, cells.iter().map(|c| c.0).collect()),
            confidence: cells.iter().map(|c| c.1).collect(),
            guide,
        }
    }
}

/// `low` resampled bilinearly to `w`×`h` from `factor`×`factor` blocks, block centres aligned (the inverse of the block
/// averaging of [`Downsampled`]), borders clamped: per output pixel
/// a = r0[x0] + (r0[x1] − r0[x0])·tx, b likewise on r1, a + (b − a)·ty. Each low row's
/// horizontal taps are computed once, for the `factor` or so output rows that read it (not a
/// gather per pixel and row, which was slow at 24 MP: docs/performance.md#regularisation),
/// and each output row is then one blend of two such rows, the same operations, so the same
/// bits as the per-pixel version the tests compare it with (`upsample_bilinear_plain`).
pub(super) fn upsample_bilinear(low: &Plane, factor: usize, w: usize, h: usize) -> Plane {
    let (lw, lh) = (low.width, low.height);
    let xs: Vec<_> = (0..w).map(|x| upsample_tap(x, factor, lw)).collect();
    // The low rows' horizontal taps, w wide each.
    let mut wide = buffers::take_f32(w * lh);
    wide.par_chunks_mut(w.max(1))
        .zip(low.data.par_chunks(lw.max(1)))
        .for_each(|(out, r)| {
            for (o, &(x0, x1, tx)) in out.iter_mut().zip(&xs) {
                *o = r[x0] + (r[x1] - r[x0]) * tx;
            }
        });
    // Every pixel is written: a pooled buffer will do.
    let mut out = buffers::take_f32(w * h);
    out.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(y, row)| {
            let (y0, y1, ty) = upsample_tap(y, factor, lh);
            let (a, b) = (&wide[y0 * w..(y0 + 1) * w], &wide[y1 * w..(y1 + 1) * w]);
            for ((o, &a), &b) in row.iter_mut().zip(a).zip(b) {
                *o = a + (b - a) * ty;
            }
        });
    buffers::give_f32(wide);
    Plane::from_vec(w, h, out)
}

/// Output coordinate `o` of [`upsample_bilinear`] in a low axis of `n` blocks of `factor`:
/// its two blocks and the weight of the second. Block b covers full pixels b·f .. (b+1)·f;
/// its centre is at (b + ½)·f.
fn upsample_tap(o: usize, factor: usize, n: usize) -> (usize, usize, f32) {
    let v = ((o as f64 + 0.5) / factor as f64 - 0.5).clamp(0.0, (n - 1) as f64);
    let i0 = v.floor() as usize;
    (i0, (i0 + 1).min(n - 1), (v - i0 as f64) as f32)
}

/// [`upsample_bilinear`] one output pixel at a time, its taps gathered from the low rows.
#[cfg(test)]
fn upsample_bilinear_plain(low: &Plane, factor: usize, w: usize, h: usize) -> Plane {
    let (lw, lh) = (low.width, low.height);
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        let (y0, y1, ty) = upsample_tap(y, factor, lh);
        let (r0, r1) = (&low.data[y0 * lw..][..lw], &low.data[y1 * lw..][..lw]);
        for x in 0..w {
            let (x0, x1, tx) = upsample_tap(x, factor, lw);
            let a = r0[x0] + (r0[x1] - r0[x0]) * tx;
            let b = r1[x0] + (r1[x1] - r1[x0]) * tx;
            out[y * w + x] = a + (b - a) * ty;
        }
    }
    Plane::from_vec(w, h, out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn working_factor_brings_frames_within_the_budget() {
        assert_eq!(working_factor(720, 480, 1.5), 1);
        assert_eq!(working_factor(1440, 960, 1.5), 1);
        assert_eq!(working_factor(2048, 1536, 1.5), 2);
        assert_eq!(working_factor(4080, 3072, 1.5), 3);
        assert_eq!(working_factor(6000, 4000, 1.5), 4);
        assert_eq!(working_factor(6000, 4000, 0.0), 1);
        for (w, h) in [(9usize, 7usize), (6000, 4000), (4080, 3072)] {
            let f = working_factor(w, h, 0.001);
            assert!((w.div_ceil(f) * h.div_ceil(f)) as f64 <= 1000.0);
        }
    }

    /// Block averages of a smooth ramp, resampled back, give the ramp again (away from the
    /// clamped border); confidence-weighted means ignore unmeasured pixels; a block with
    /// less than half of it measured is to be filled.
    #[test]
    fn downsampling_and_upsampling_invert_on_a_ramp() {
        let (w, h, f) = (37usize, 22usize, 3usize);
        let ramp = Plane::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| 0.25 * (i % w) as f32 + 0.5 * (i / w) as f32)
                .collect(),
        );
        let mut confidence = vec![1f32; w * h];
        // Pixel (0, 0) unmeasured and wrong: block (0, 0) still averages its other 8.
        let mut initial = ramp.clone();
        initial.data[0] = 100.0;
        confidence[0] = 0.0;
        // Block (1, 0) mostly unmeasured: filled.
        for y in 0..3 {
            for x in 3..6 {
                if (x, y) != (3, 0) {
                    confidence[y * w + x] = 0.0;
                }
            }
        }
        let aif = RgbImage::new(w, h);
        let low = Downsampled::new(&initial, &confidence, &aif, f);
        assert_eq!((low.initial.width, low.initial.height), (13, 8));
        let mean_block0: f32 = (0..9)
            .filter(|&k| k != 0)
            .map(|k| ramp.data[(k / 3) * w + k % 3])
            .sum::<f32>()
            / 8.0;
        assert!((low.initial.data[0] - mean_block0).abs() < 1e-5);
        assert_eq!(low.confidence[1], 0.0);
        assert!(low.confidence[2] > 0.0);
        let up = upsample_bilinear(
            &Downsampled::new(&ramp, &vec![1.0; w * h], &aif, f).initial,
            f,
            w,
            h,
        );
        for y in 2..h - 4 {
            for x in 2..w - 4 {
                let (a, b) = (up.data[y * w + x], ramp.data[y * w + x]);
                assert!((a - b).abs() < 1e-4, "({x},{y}): {a} vs {b}");
            }
        }
    }

    /// The row-by-row upsampling equals the per-pixel one bit for bit, at factors 1 to 5 on
    /// frames whose sides are and are not multiples of the factor, single rows and columns
    /// included.
    #[test]
    fn upsampling_by_rows_equals_per_pixel() {
        let mut rng = crate::test_rng::Lcg(31);
        for factor in 1..=5usize {
            for (w, h) in [(37usize, 22usize), (40, 20), (1, 9), (9, 1), (3, 3)] {
                let (lw, lh) = (w.div_ceil(factor), h.div_ceil(factor));
                let low =
                    Plane::from_vec(lw, lh, (0..lw * lh).map(|_| rng.next() * 33.0).collect());
                let (fast, plain) = (
                    upsample_bilinear(&low, factor, w, h),
                    upsample_bilinear_plain(&low, factor, w, h),
                );
                let bits = |p: &Plane| p.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&fast), bits(&plain), "factor {factor}, {w}x{h}");
            }
        }
    }
}
