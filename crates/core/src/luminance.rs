//! Luminance and its normalisation across the sequence (thesis §3.2.2, eq. 17;
//! docs/design.md#luminance). Luma uses BT.601 weights with no offset,
//! Y = 0.299 R + 0.587 G + 0.114 B on channels scaled to [0, 1]; each frame is then
//! scaled so that its mean equals the mean of the reference frame (focus step 0, widest
//! aperture), undoing Av-mode exposure jitter.

/// 8-bit codes to luma (`code / 255`, then a scale), as the decoders convert a grey file or
/// a JPEG's Y.
pub use crate::image::codes_to_luma;

/// BT.601 luma weight of R (also JPEG's Y; the decoders use these three).
pub const W_R: f32 = 0.299;
/// BT.601 luma weight of G.
pub const W_G: f32 = 0.587;
/// BT.601 luma weight of B.
pub const W_B: f32 = 0.114;

/// BT.601 luma of one 8-bit RGB pixel, in [0, 1].
#[inline]
pub fn luma_rgb8(r: u8, g: u8, b: u8) -> f32 {
    (W_R * r as f32 + W_G * g as f32 + W_B * b as f32) / 255.0
}

/// BT.601 luma of interleaved 8-bit RGB data, in [0, 1].
pub fn luma_from_rgb8(rgb: &[u8]) -> Vec<f32> {
    rgb.chunks_exact(3)
        .map(|p| luma_rgb8(p[0], p[1], p[2]))
        .collect()
}

/// Mean of a luma plane, accumulated in f64 over eight lanes (so that it vectorises; a
/// single running sum is a chain of dependent additions: docs/performance.md#kernels):
/// [`LumaSum`] over the whole plane.
pub fn mean_luma(y: &[f32]) -> f64 {
    let mut sum = LumaSum::new();
    sum.add(y);
    sum.mean()
}

/// [`mean_luma`] accumulated piece by piece, so that a decoder can sum the luma as it writes
/// it: pixel i goes to lane i mod 8, the last len mod 8 pixels to a tail summed on their own,
/// the same additions in the same order as over the whole plane, so the same mean bit for bit.
#[derive(Clone, Copy, Debug)]
pub struct LumaSum {
    lanes: [f64; 8],
    tail: f64,
    len: usize,
}

impl Default for LumaSum {
    fn default() -> Self {
        Self::new()
    }
}

impl LumaSum {
    /// Nothing summed yet.
    pub fn new() -> Self {
        LumaSum {
            lanes: [0.0; 8],
            tail: std::iter::empty::<f64>().sum(),
            len: 0,
        }
    }

    /// The first `len` pixels (a multiple of 8) already summed into eight lanes, pixel i in
    /// lane i mod 8, each lane from 0 in pixel order (a vector loop's accumulators).
    pub fn from_lanes(lanes: [f64; 8], len: usize) -> Self {
        assert!(len.is_multiple_of(8), "whole lanes only");
        LumaSum {
            len,
            lanes,
            ..Self::new()
        }
    }

    /// The next pixels of the plane, in order; only the last piece may have a length that is
    /// not a multiple of 8.
    pub fn add(&mut self, y: &[f32]) {
        assert!(self.len.is_multiple_of(8), "a piece after the tail");
        add_to_lanes(&mut self.lanes, y);
        let rest = y.chunks_exact(8).remainder();
        if !rest.is_empty() {
            self.tail = rest.iter().map(|&v| v as f64).sum();
        }
        self.len += y.len();
    }

    /// The mean of the pixels added (0 before any).
    pub fn mean(&self) -> f64 {
        if self.len == 0 {
            return 0.0;
        }
        (self.lanes.iter().sum::<f64>() + self.tail) / self.len as f64
    }
}

crate::avx2_kernel! {
    /// [`LumaSum::add`]'s whole lanes: pixel i of `y` into lane i mod 8.
    fn add_to_lanes(lanes: &mut [f64; 8], y: &[f32]) {
        for c in y.chunks_exact(8) {
            for (lane, &v) in lanes.iter_mut().zip(c) {
                *lane += v as f64;
            }
        }
    }
}

/// The factor X = mean(Y_ref) / mean(Y_i) of eq. 17; 1 when the frame is black.
pub fn normalisation_factor(reference_mean: f64, frame_mean: f64) -> f32 {
    if frame_mean > 0.0 && reference_mean > 0.0 {
        (reference_mean / frame_mean) as f32
    } else {
        1.0
    }
}

crate::avx2_kernel! {
/// Y_i ← Y_i · factor.
pub fn scale_in_place(y: &mut [f32], factor: f32) {
    if factor != 1.0 {
        y.iter_mut().for_each(|v| *v *= factor);
    }
}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn piecewise_sum_equals_the_whole_plane_bit_for_bit() {
        for n in [0usize, 5, 8, 16, 23, 4099] {
            let y: Vec<f32> = (0..n).map(|i| ((i * 7919) % 1000) as f32 / 999.0).collect();
            let whole = mean_luma(&y);
            // Pieces of whole lanes, then the rest.
            for piece in [8usize, 16, 48] {
                let mut s = LumaSum::new();
                let full = n / piece * piece;
                for c in y[..full].chunks(piece) {
                    s.add(c);
                }
                s.add(&y[full..]);
                assert_eq!(
                    s.mean().to_bits(),
                    whole.to_bits(),
                    "{n} in pieces of {piece}"
                );
            }
            // Lanes summed elsewhere for the first whole lanes.
            let first = n / 8 * 8 / 2 / 8 * 8;
            let mut lanes = [0f64; 8];
            for (i, &v) in y[..first].iter().enumerate() {
                lanes[i % 8] += v as f64;
            }
            let mut s = LumaSum::from_lanes(lanes, first);
            s.add(&y[first..]);
            assert_eq!(s.mean().to_bits(), whole.to_bits(), "{n} from lanes");
        }
    }

    #[test]
    fn mean_luma_matches_the_plain_mean() {
        for n in [0usize, 1, 7, 8, 9, 1000, 4099] {
            let y: Vec<f32> = (0..n).map(|i| ((i * 7919) % 1000) as f32 / 999.0).collect();
            let plain = if n == 0 {
                0.0
            } else {
                y.iter().map(|&v| v as f64).sum::<f64>() / n as f64
            };
            assert!((mean_luma(&y) - plain).abs() < 1e-12, "{n}");
        }
    }

    #[test]
    fn bt601_weights() {
        assert!((luma_rgb8(255, 255, 255) - 1.0).abs() < 1e-6);
        assert!((luma_rgb8(255, 0, 0) - 0.299).abs() < 1e-6);
        assert!((luma_rgb8(0, 255, 0) - 0.587).abs() < 1e-6);
        assert!((luma_rgb8(0, 0, 255) - 0.114).abs() < 1e-6);
    }

    #[test]
    fn normalisation_equalises_means() {
        let reference = vec![0.5f32, 0.3, 0.1, 0.7];
        let mut frame: Vec<f32> = reference.iter().map(|v| v * 0.8).collect();
        let x = normalisation_factor(mean_luma(&reference), mean_luma(&frame));
        scale_in_place(&mut frame, x);
        assert!((mean_luma(&frame) - mean_luma(&reference)).abs() < 1e-6);
        assert_eq!(normalisation_factor(0.5, 0.0), 1.0);
    }
}
