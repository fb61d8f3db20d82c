//! The "turbo" colour map (Mikhailov 2019, Google), evaluated with its published polynomial
//! approximation, and mapping of a scalar plane to colours over a value range.

use dualbracket_core::{Plane, RgbImage};

/// Turbo colour of t ∈ [0, 1] (clamped), 8-bit RGB.
pub fn turbo(t: f32) -> [u8; 3] {
    let x = t.clamp(0.0, 1.0) as f64;
    let poly = |c: [f64; 6]| c[0] + x * (c[1] + x * (c[2] + x * (c[3] + x * (c[4] + x * c[5]))));
    let r = poly([
        0.13572138,
        4.61539260,
        -42.66032258,
        132.13108234,
        -152.94239396,
        59.28637943,
    ]);
    let g = poly([
        0.09140261,
        2.19418839,
        4.84296658,
        -14.18503333,
        4.27729857,
        2.82956604,
    ]);
    let b = poly([
        0.10667330,
        12.64194608,
        -60.58204836,
        110.36276771,
        -89.90310912,
        27.34824973,
    ]);
    let q = |v: f64| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    [q(r), q(g), q(b)]
}

/// Colours `plane` linearly between `lo` and `hi`; non-finite values become black.
pub fn colorize(plane: &Plane, lo: f32, hi: f32) -> RgbImage {
    let mut out = RgbImage::new(plane.width, plane.height);
    let span = if hi > lo { hi - lo } else { 1.0 };
    for (i, &v) in plane.data.iter().enumerate() {
        let c = if v.is_finite() {
            turbo((v - lo) / span)
        } else {
            [0, 0, 0]
        };
        out.data[3 * i..3 * i + 3].copy_from_slice(&c);
    }
    out
}

/// Colours a boolean mask: white where true, black elsewhere.
pub fn mask_image(width: usize, height: usize, mask: &[bool]) -> RgbImage {
    let mut out = RgbImage::new(width, height);
    for (i, &m) in mask.iter().enumerate() {
        let v = if m { 255 } else { 0 };
        out.data[3 * i..3 * i + 3].copy_from_slice(&[v, v, v]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turbo_ends_and_middle() {
        // Dark at 0, blue early, dark red at 1, bright green-yellow in the middle.
        let (a, m, b) = (turbo(0.0), turbo(0.5), turbo(1.0));
        assert!(a.iter().map(|&v| v as u32).sum::<u32>() < 150);
        let blue = turbo(0.15);
        assert!(blue[2] > blue[0] && blue[2] > blue[1]);
        assert!(b[0] > b[1] && b[0] > b[2]);
        assert!(m[1] > 200);
        assert_eq!(turbo(-3.0), a);
    }

    #[test]
    fn colorize_maps_the_range_and_blacks_out_nan() {
        let p = Plane::from_vec(3, 1, vec![0.0, 10.0, f32::NAN]);
        let c = colorize(&p, 0.0, 10.0);
        assert_eq!(c.pixel(0, 0), turbo(0.0));
        assert_eq!(c.pixel(1, 0), turbo(1.0));
        assert_eq!(c.pixel(2, 0), [0, 0, 0]);
    }
}
