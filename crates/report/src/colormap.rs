//! The "turbo" colour map (Mikhailov 2019, Google), evaluated with its published polynomial
//! approximation, and mapping of a scalar plane to colours over a value range.

use std::sync::OnceLock;

use dualbracket_core::{Plane, RgbImage};
use rayon::prelude::*;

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

/// Entries of the table [`colorize`] reads: t is rounded to 1/(N − 1), a colour within one
/// level of the polynomial's (the polynomial costs tens of nanoseconds a pixel, and the
/// report colours eight maps).
const TURBO_TABLE: usize = 4096;

fn turbo_table() -> &'static [[u8; 3]] {
    static TABLE: OnceLock<Vec<[u8; 3]>> = OnceLock::new();
    TABLE.get_or_init(|| {
        (0..TURBO_TABLE)
            .map(|i| turbo(i as f32 / (TURBO_TABLE - 1) as f32))
            .collect()
    })
}

/// Colours `plane` linearly between `lo` and `hi` (turbo, through a table of
/// [`TURBO_TABLE`] colours); non-finite values become black.
pub fn colorize(plane: &Plane, lo: f32, hi: f32) -> RgbImage {
    let mut out = RgbImage::new(plane.width, plane.height);
    let span = if hi > lo { hi - lo } else { 1.0 };
    let table = turbo_table();
    let scale = (TURBO_TABLE - 1) as f32 / span;
    let w = plane.width.max(1);
    out.data
        .par_chunks_mut(3 * w)
        .zip(plane.data.par_chunks(w))
        .for_each(|(row, values)| {
            for (px, &v) in row.chunks_exact_mut(3).zip(values) {
                let c = if v.is_finite() {
                    let i = ((v - lo) * scale)
                        .round()
                        .clamp(0.0, (TURBO_TABLE - 1) as f32);
                    table[i as usize]
                } else {
                    [0, 0, 0]
                };
                px.copy_from_slice(&c);
            }
        });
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

    #[test]
    fn the_table_is_within_one_level_of_the_polynomial() {
        let n = 100_003;
        let p = Plane::from_vec(
            n,
            1,
            (0..n)
                .map(|i| i as f32 / (n - 1) as f32 * 7.0 - 1.0)
                .collect(),
        );
        let c = colorize(&p, -1.0, 6.0);
        for (i, &v) in p.data.iter().enumerate() {
            let exact = turbo((v + 1.0) / 7.0);
            let got = c.pixel(i, 0);
            for k in 0..3 {
                assert!(
                    (got[k] as i32 - exact[k] as i32).abs() <= 1,
                    "{v}: {got:?} against {exact:?}"
                );
            }
        }
        // Out of range clamps to the ends, as the polynomial does.
        let ends = colorize(&Plane::from_vec(2, 1, vec![-5.0, 50.0]), 0.0, 1.0);
        assert_eq!(ends.pixel(0, 0), turbo(0.0));
        assert_eq!(ends.pixel(1, 0), turbo(1.0));
    }
}
