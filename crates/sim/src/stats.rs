//! Image statistics for comparing simulated frames with photographs: the noise level in flat
//! areas and the share of image power at fine scales.
//!
//! * Noise: Immerkær's estimator (J. Immerkær, "Fast noise variance estimation", CVIU 64(2),
//!   1996): σ = √(π/2) · mean |I ∗ N| / 6 with the mask N = [1 −2 1; −2 4 −2; 1 −2 1], which
//!   cancels planes and is insensitive to smooth shading. It is evaluated only over the
//!   flattest [`FLAT_BLOCK_SHARE`] of [`BLOCK`]×[`BLOCK`] blocks, ranked by their mean
//!   Sobel gradient magnitude (of the luma), so that edges and texture do not count as
//!   noise. It assumes white noise: spatially correlated noise (demosaiced, JPEG-smoothed)
//!   reads lower than its per-pixel σ.
//! * Fine detail: the share of the luma's power spectrum at radial frequencies above a
//!   cut-off ([`HIGH_FREQ_CUTOFF`] = 0.25 cycles/px), from a 2D FFT (radix-2, written here;
//!   the image, less its weighted mean, times a separable Hann window against edge leakage,
//!   zero-padded to powers of two — the padding interpolates the spectrum and leaves the
//!   share unchanged). White noise has a flat spectrum over the square |f_x|, |f_y| ≤ ½, so
//!   its share above 0.25 cycles/px is 1 − π·0.25² = 1 − π/16 ≈ 0.804.

use dualbracket_core::RgbImage;

/// Side of the blocks the noise estimator ranks, pixels.
pub const BLOCK: usize = 16;
/// Share of the blocks, the flattest, over which the noise is measured.
pub const FLAT_BLOCK_SHARE: f64 = 0.15;
/// Radial frequency (cycles/px) above which power counts as fine detail.
pub const HIGH_FREQ_CUTOFF: f64 = 0.25;

/// What [`image_stats`] measures.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ImageStats {
    /// Noise σ in flat areas, in 8-bit code units (/255): for RGB the root mean square of
    /// the three channels' σ, each measured over the same flattest blocks.
    pub noise_sigma_255: f64,
    /// Noise σ of the luma (BT.601) in the same blocks, /255.
    pub luma_noise_sigma_255: f64,
    /// Share of the luma's power above [`HIGH_FREQ_CUTOFF`] cycles/px (0..1).
    pub high_freq_share: f64,
    /// Number of blocks the noise was measured over.
    pub flat_blocks: usize,
}

/// Statistics of an 8-bit image with `channels` = 1 (luma) or 3 (RGB, interleaved),
/// `width`×`height`, row-major.
pub fn image_stats(width: usize, height: usize, channels: usize, data: &[u8]) -> ImageStats {
    assert!(channels == 1 || channels == 3, "channels must be 1 or 3");
    assert_eq!(data.len(), width * height * channels, "data size");
    let plane = |c: usize| -> Vec<f64> {
        data.iter()
            .skip(c)
            .step_by(channels)
            .map(|&v| v as f64)
            .collect()
    };
    let luma: Vec<f64> = if channels == 1 {
        plane(0)
    } else {
        data.chunks_exact(3)
            .map(|p| 0.299 * p[0] as f64 + 0.587 * p[1] as f64 + 0.114 * p[2] as f64)
            .collect()
    };
    let blocks = flat_blocks(&luma, width, height);
    let luma_sigma = immerkaer_sigma(&luma, width, height, &blocks);
    let sigma = if channels == 1 {
        luma_sigma
    } else {
        let ms: f64 = (0..3)
            .map(|c| immerkaer_sigma(&plane(c), width, height, &blocks).powi(2))
            .sum::<f64>()
            / 3.0;
        ms.sqrt()
    };
    ImageStats {
        noise_sigma_255: sigma,
        luma_noise_sigma_255: luma_sigma,
        high_freq_share: high_frequency_share(&luma, width, height, HIGH_FREQ_CUTOFF),
        flat_blocks: blocks.len(),
    }
}

/// [`image_stats`] of an RGB image.
pub fn rgb_image_stats(img: &RgbImage) -> ImageStats {
    image_stats(img.width, img.height, 3, &img.data)
}

/// Noise σ of a plane (any units; the result is in the same units) over its flattest
/// blocks: [`image_stats`]' estimator for one channel.
pub fn flat_noise_sigma(plane: &[f64], width: usize, height: usize) -> f64 {
    let blocks = flat_blocks(plane, width, height);
    immerkaer_sigma(plane, width, height, &blocks)
}

/// Block origins (x, y) of the flattest [`FLAT_BLOCK_SHARE`] of the blocks (at least one):
/// blocks tile the image inside a 1-pixel border, of side [`BLOCK`] (smaller for a small
/// image), ranked by the mean Sobel gradient magnitude over their pixels.
fn flat_blocks(plane: &[f64], w: usize, h: usize) -> Vec<(usize, usize, usize)> {
    if w < 3 || h < 3 {
        return Vec::new();
    }
    let b = BLOCK.min(w - 2).min(h - 2);
    let at = |x: usize, y: usize| plane[y * w + x];
    let mut ranked = Vec::new();
    let mut y0 = 1;
    while y0 + b < h {
        let mut x0 = 1;
        while x0 + b < w {
            let mut g = 0.0;
            for y in y0..y0 + b {
                for x in x0..x0 + b {
                    let gx = (at(x + 1, y - 1) + 2.0 * at(x + 1, y) + at(x + 1, y + 1))
                        - (at(x - 1, y - 1) + 2.0 * at(x - 1, y) + at(x - 1, y + 1));
                    let gy = (at(x - 1, y + 1) + 2.0 * at(x, y + 1) + at(x + 1, y + 1))
                        - (at(x - 1, y - 1) + 2.0 * at(x, y - 1) + at(x + 1, y - 1));
                    g += gx.hypot(gy);
                }
            }
            ranked.push((g, x0, y0));
            x0 += b;
        }
        y0 += b;
    }
    ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
    let keep = ((ranked.len() as f64 * FLAT_BLOCK_SHARE).round() as usize).clamp(1, ranked.len());
    ranked
        .into_iter()
        .take(keep)
        .map(|(_, x, y)| (x, y, b))
        .collect()
}

/// Immerkær's σ over the pixels of `blocks` (each pixel with its 3×3 neighbourhood inside).
fn immerkaer_sigma(plane: &[f64], w: usize, _h: usize, blocks: &[(usize, usize, usize)]) -> f64 {
    let at = |x: usize, y: usize| plane[y * w + x];
    let (mut sum, mut n) = (0.0, 0usize);
    for &(x0, y0, b) in blocks {
        for y in y0..y0 + b {
            for x in x0..x0 + b {
                let r = at(x - 1, y - 1) - 2.0 * at(x, y - 1) + at(x + 1, y - 1)
                    - 2.0 * at(x - 1, y)
                    + 4.0 * at(x, y)
                    - 2.0 * at(x + 1, y)
                    + at(x - 1, y + 1)
                    - 2.0 * at(x, y + 1)
                    + at(x + 1, y + 1);
                sum += r.abs();
                n += 1;
            }
        }
    }
    if n == 0 {
        return 0.0;
    }
    (std::f64::consts::PI / 2.0).sqrt() * sum / (6.0 * n as f64)
}

/// Share of the power of `plane` (`width`×`height`, row-major) at radial frequencies above
/// `cutoff` cycles/px, from its Hann-windowed, zero-padded 2D FFT with the weighted mean
/// removed (so the DC term is zero); 0 for a constant plane.
pub fn high_frequency_share(plane: &[f64], width: usize, height: usize, cutoff: f64) -> f64 {
    assert_eq!(plane.len(), width * height);
    if width == 0 || height == 0 {
        return 0.0;
    }
    let hann = |n: usize| -> Vec<f64> {
        (0..n)
            .map(|i| 0.5 - 0.5 * (std::f64::consts::TAU * (i as f64 + 0.5) / n as f64).cos())
            .collect()
    };
    let (wx, wy) = (hann(width), hann(height));
    let (mut sw, mut swv) = (0.0, 0.0);
    for y in 0..height {
        for x in 0..width {
            let k = wx[x] * wy[y];
            sw += k;
            swv += k * plane[y * width + x];
        }
    }
    let mean = if sw > 0.0 { swv / sw } else { 0.0 };
    let (nw, nh) = (width.next_power_of_two(), height.next_power_of_two());
    let mut re = vec![0.0f64; nw * nh];
    let mut im = vec![0.0f64; nw * nh];
    for y in 0..height {
        for x in 0..width {
            re[y * nw + x] = (plane[y * width + x] - mean) * wx[x] * wy[y];
        }
    }
    // Rows, then columns.
    let (mut cr, mut ci) = (vec![0.0; nh], vec![0.0; nh]);
    for y in 0..nh {
        fft(&mut re[y * nw..(y + 1) * nw], &mut im[y * nw..(y + 1) * nw]);
    }
    let (mut total, mut high) = (0.0, 0.0);
    for x in 0..nw {
        for y in 0..nh {
            cr[y] = re[y * nw + x];
            ci[y] = im[y * nw + x];
        }
        fft(&mut cr, &mut ci);
        let fx = freq(x, nw);
        for y in 0..nh {
            let p = cr[y] * cr[y] + ci[y] * ci[y];
            total += p;
            let fy = freq(y, nh);
            if fx * fx + fy * fy > cutoff * cutoff {
                high += p;
            }
        }
    }
    if total > 0.0 {
        high / total
    } else {
        0.0
    }
}

/// Frequency (cycles/sample) of FFT bin `i` of `n`.
fn freq(i: usize, n: usize) -> f64 {
    if i < n.div_ceil(2) {
        i as f64 / n as f64
    } else {
        (i as f64 - n as f64) / n as f64
    }
}

/// In-place iterative radix-2 complex FFT (forward); `re.len()` a power of two.
fn fft(re: &mut [f64], im: &mut [f64]) {
    let n = re.len();
    debug_assert!(n.is_power_of_two() && im.len() == n);
    if n < 2 {
        return;
    }
    let mut j = 0;
    for i in 1..n {
        let mut bit = n >> 1;
        while j & bit != 0 {
            j ^= bit;
            bit >>= 1;
        }
        j |= bit;
        if i < j {
            re.swap(i, j);
            im.swap(i, j);
        }
    }
    let mut len = 2;
    while len <= n {
        let ang = -std::f64::consts::TAU / len as f64;
        let half = len / 2;
        let twiddles: Vec<(f64, f64)> = (0..half)
            .map(|k| {
                let (s, c) = (ang * k as f64).sin_cos();
                (c, s)
            })
            .collect();
        for start in (0..n).step_by(len) {
            for (k, &(c, s)) in twiddles.iter().enumerate() {
                let (a, b) = (start + k, start + k + half);
                let (xr, xi) = (re[b] * c - im[b] * s, re[b] * s + im[b] * c);
                re[b] = re[a] - xr;
                im[b] = im[a] - xi;
                re[a] += xr;
                im[a] += xi;
            }
        }
        len <<= 1;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn noisy_image(w: usize, h: usize, sigma: f64, f: impl Fn(usize, usize) -> f64) -> Vec<u8> {
        let mut rng = Rng::new(42);
        let mut out = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let v = f(x, y) + sigma * rng.gaussian();
                out.push(v.round().clamp(0.0, 255.0) as u8);
            }
        }
        out
    }

    #[test]
    fn fft_matches_a_direct_dft() {
        let n = 16;
        let x: Vec<f64> = (0..n)
            .map(|i| ((i * 7 % 5) as f64).sin() + i as f64 * 0.1)
            .collect();
        let (mut re, mut im) = (x.clone(), vec![0.0; n]);
        fft(&mut re, &mut im);
        for k in 0..n {
            let (mut sr, mut si) = (0.0, 0.0);
            for (t, &v) in x.iter().enumerate() {
                let a = -std::f64::consts::TAU * (k * t) as f64 / n as f64;
                sr += v * a.cos();
                si += v * a.sin();
            }
            assert!(
                (sr - re[k]).abs() < 1e-9 && (si - im[k]).abs() < 1e-9,
                "bin {k}"
            );
        }
    }

    #[test]
    fn flat_noise_sigma_is_recovered() {
        for sigma in [1.5, 3.0, 8.0] {
            let img = noisy_image(320, 240, sigma, |_, _| 128.0);
            let s = image_stats(320, 240, 1, &img);
            assert!(
                (s.noise_sigma_255 - sigma).abs() < 0.15 * sigma,
                "σ {sigma}: measured {}",
                s.noise_sigma_255
            );
        }
    }

    #[test]
    fn noise_sigma_ignores_edges_and_shading() {
        // A smooth ramp with a few hard-edged bars, plus noise of σ 3 on every channel.
        let (w, h, sigma) = (320, 240, 3.0);
        let f = |x: usize, y: usize| {
            let bar = if x % 120 < 40 && y > 60 { 60.0 } else { 0.0 };
            60.0 + 0.3 * x as f64 + 0.1 * y as f64 + bar
        };
        let mut rng = Rng::new(7);
        let mut rgb = Vec::with_capacity(3 * w * h);
        for y in 0..h {
            for x in 0..w {
                for c in 0..3 {
                    let v = f(x, y) + 10.0 * c as f64 + sigma * rng.gaussian();
                    rgb.push(v.round().clamp(0.0, 255.0) as u8);
                }
            }
        }
        let s = image_stats(w, h, 3, &rgb);
        assert!(
            (s.noise_sigma_255 - sigma).abs() < 0.15 * sigma,
            "{}",
            s.noise_sigma_255
        );
        // The luma averages the channels' independent noise.
        let luma_sigma = sigma * (0.299f64.powi(2) + 0.587f64.powi(2) + 0.114f64.powi(2)).sqrt();
        assert!(
            (s.luma_noise_sigma_255 - luma_sigma).abs() < 0.2 * luma_sigma,
            "{} vs {luma_sigma}",
            s.luma_noise_sigma_255
        );
    }

    #[test]
    fn low_frequency_image_has_no_high_frequency_share() {
        let (w, h) = (300, 200);
        let img: Vec<f64> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                100.0 + 40.0 * (x * 0.02).sin() * (y * 0.031).cos() + 0.2 * x
            })
            .collect();
        let share = high_frequency_share(&img, w, h, HIGH_FREQ_CUTOFF);
        assert!(share < 1e-4, "{share}");
    }

    #[test]
    fn white_noise_share_is_the_area_outside_the_disc() {
        let (w, h) = (256, 192);
        let mut rng = Rng::new(3);
        let img: Vec<f64> = (0..w * h).map(|_| rng.gaussian()).collect();
        let share = high_frequency_share(&img, w, h, HIGH_FREQ_CUTOFF);
        let want = 1.0 - std::f64::consts::PI / 16.0;
        assert!((share - want).abs() < 0.02, "{share} vs {want}");
    }
}
