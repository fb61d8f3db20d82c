//! All-in-focus composition (thesis §3.2.7, §4.2.8; DESIGN.md §2 step 8): at each pixel take
//! the frames of focus step k = round(d) and, of their apertures, the one with the largest
//! focus measure F there. The pipeline feeds the frames of one focus step at a time; state is
//! one best F and one colour per pixel.

use crate::image::{Plane, RgbImage};
use crate::luminance::{W_B, W_G, W_R};

/// Focus step whose frames supply pixel i: round(d) clamped to the range.
#[inline]
pub fn source_step(d: f32, n_focus: usize) -> usize {
    if !d.is_finite() {
        return 0;
    }
    (d.round().max(0.0) as usize).min(n_focus.saturating_sub(1))
}

/// Running composition.
#[derive(Clone, Debug)]
pub struct AllInFocus {
    step: Vec<u32>,
    best: Vec<f32>,
    pub image: RgbImage,
    /// The frame id (as given to [`AllInFocus::offer`]) each pixel's colour came from.
    pub source: Vec<u32>,
}

impl AllInFocus {
    /// `depth` is the final focus-index map d.
    pub fn new(depth: &Plane, n_focus: usize) -> Self {
        AllInFocus {
            step: depth
                .data
                .iter()
                .map(|&d| source_step(d, n_focus) as u32)
                .collect(),
            best: vec![f32::NEG_INFINITY; depth.len()],
            image: RgbImage::new(depth.width, depth.height),
            source: vec![0; depth.len()],
        }
    }

    /// Focus steps that some pixel needs (so the others need not be read again).
    pub fn needed_steps(&self, n_focus: usize) -> Vec<usize> {
        let mut need = vec![false; n_focus];
        for &k in &self.step {
            need[k as usize] = true;
        }
        (0..n_focus).filter(|&k| need[k]).collect()
    }

    /// Offers a frame of focus step `k`, identified by `frame_id`, with its focus measure
    /// `f` and colour `rgb`.
    pub fn offer(&mut self, k: usize, frame_id: u32, f: &Plane, rgb: &RgbImage) {
        for i in 0..self.step.len() {
            if self.step[i] as usize == k && f.data[i] > self.best[i] {
                self.best[i] = f.data[i];
                self.source[i] = frame_id;
                self.image.data[3 * i..3 * i + 3].copy_from_slice(&rgb.data[3 * i..3 * i + 3]);
            }
        }
    }
}

/// Grey → RGB by replication (for grey stacks), from luma in [0, 1].
pub fn grey_to_rgb(y: &Plane) -> RgbImage {
    let mut out = RgbImage::new(y.width, y.height);
    for (i, &v) in y.data.iter().enumerate() {
        let b = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
        out.data[3 * i..3 * i + 3].copy_from_slice(&[b, b, b]);
    }
    out
}

/// One all-in-focus pixel of the dual method from its luma and another frame's chroma:
/// `luma` is the normalised luma in [0, 1] (the frame's luma times its exposure factor) of
/// the aperture with the largest measure, `rgb` an 8-bit colour of the same pixel in the
/// step's narrowest aperture and `factor` that frame's exposure factor. Cb and Cr (BT.601,
/// as JPEG codes them) are taken from `rgb` scaled by `factor`, Y from `luma`, and the
/// result converted back to 8-bit RGB, rounded and clamped. With `luma` the luma of
/// `rgb · factor` this is `rgb · factor` again.
#[inline]
pub fn luma_with_chroma(luma: f32, rgb: [u8; 3], factor: f32) -> [u8; 3] {
    let [r, g, b] = rgb.map(|c| c as f32 * factor);
    let y = W_R * r + W_G * g + W_B * b;
    // R − Y and B − Y carry the chroma; G follows from Y's definition.
    let (dr, db) = (r - y, b - y);
    let y = 255.0 * luma;
    let (r, b) = (y + dr, y + db);
    let g = (y - W_R * r - W_B * b) / W_G;
    [r, g, b].map(|c| (c + 0.5).clamp(0.0, 255.0) as u8)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::luminance::luma_rgb8;

    #[test]
    fn picks_the_sharpest_aperture_of_the_rounded_step() {
        let depth = Plane::from_vec(3, 1, vec![0.4, 1.6, 7.0]);
        let mut aif = AllInFocus::new(&depth, 3);
        assert_eq!(aif.needed_steps(3), vec![0, 2]);
        let red = RgbImage::from_vec(3, 1, vec![255, 0, 0, 255, 0, 0, 255, 0, 0]);
        let blue = RgbImage::from_vec(3, 1, vec![0, 0, 255, 0, 0, 255, 0, 0, 255]);
        aif.offer(0, 10, &Plane::from_vec(3, 1, vec![1.0, 9.0, 9.0]), &red);
        aif.offer(0, 11, &Plane::from_vec(3, 1, vec![2.0, 9.0, 9.0]), &blue);
        aif.offer(2, 20, &Plane::from_vec(3, 1, vec![9.0, 3.0, 5.0]), &red);
        aif.offer(2, 21, &Plane::from_vec(3, 1, vec![9.0, 8.0, 4.0]), &blue);
        // Pixel 0 (step 0): blue is sharper; step-2 frames do not touch it.
        assert_eq!(aif.image.pixel(0, 0), [0, 0, 255]);
        // Pixel 1: d = 1.6 rounds to step 2, where blue is sharper.
        assert_eq!(aif.image.pixel(1, 0), [0, 0, 255]);
        assert_eq!(aif.image.pixel(2, 0), [255, 0, 0]);
        assert_eq!(aif.source, vec![11, 21, 20]);
    }

    #[test]
    fn luma_with_chroma_keeps_the_colour_and_moves_only_the_luma() {
        for c in [
            [0u8, 0, 0],
            [255, 255, 255],
            [200, 30, 90],
            [12, 240, 100],
            [90, 90, 91],
        ] {
            let luma = |c: [u8; 3], f: f32| luma_rgb8(c[0], c[1], c[2]) * f;
            // Its own luma gives the colour back.
            assert_eq!(luma_with_chroma(luma(c, 1.0), c, 1.0), c, "{c:?}");
            // An exposure factor scales the colour.
            let half = luma_with_chroma(luma(c, 0.5), c, 0.5);
            for k in 0..3 {
                assert!(
                    (half[k] as f32 - c[k] as f32 * 0.5).abs() <= 0.51,
                    "{c:?} {half:?}"
                );
            }
            // Another luma keeps R − Y and B − Y: a brighter grey stays grey.
            let out = luma_with_chroma(0.6, c, 1.0);
            let back = luma(out, 1.0);
            if out.iter().all(|&v| v > 0 && v < 255) {
                assert!((back - 0.6).abs() < 0.004, "{c:?} {out:?} {back}");
                let d = |o: [u8; 3], k: usize| o[k] as f32 - 255.0 * luma(o, 1.0);
                let din = |k: usize| c[k] as f32 - 255.0 * luma(c, 1.0);
                assert!((d(out, 0) - din(0)).abs() < 1.5 && (d(out, 2) - din(2)).abs() < 1.5);
            }
        }
    }
}
