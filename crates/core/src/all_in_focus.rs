//! All-in-focus composition (thesis §3.2.7, §4.2.8; DESIGN.md §2 step 8): at each pixel take
//! the frames of focus step k = round(d) and, of their apertures, the one with the largest
//! focus measure F there. The pipeline feeds the frames of one focus step at a time; state is
//! one best F and one colour per pixel.

use crate::image::{Plane, RgbImage};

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

#[cfg(test)]
mod tests {
    use super::*;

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
}
