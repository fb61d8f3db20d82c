//! Focus measures (thesis §3.2.3, eq. 18; DESIGN.md §2 step 2).
//!
//! The thesis measure is the gray-level variance written as a sum of squared deviations over
//! an r×r window, F(x) = Σ_{y∈Ω(x)} (Y(y) − μ_Ω(x))², followed by an r×r mean filter over F.
//! Windows mirror at the image border (symmetric reflection: index −1 reads index 0).
//! Units: luma in [0, 1], so F is in luma² (no normalisation by the window size).

use crate::image::Plane;

/// Symmetric (half-sample) reflection of `i` into 0..n.
#[inline]
pub fn mirror(i: isize, n: usize) -> usize {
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
    let n = (window * window) as f32;
    let mut out = vec![0f32; w * h];
    let cols: Vec<Vec<usize>> = (0..w)
        .map(|x| (-r..=r).map(|d| mirror(x as isize + d, w)).collect())
        .collect();
    for yy in 0..h {
        let rows: Vec<&[f32]> = (-r..=r)
            .map(|d| {
                let ry = mirror(yy as isize + d, h);
                &y.data[ry * w..(ry + 1) * w]
            })
            .collect();
        let centre_row = &y.data[yy * w..(yy + 1) * w];
        for x in 0..w {
            let c = centre_row[x];
            let (mut s1, mut s2) = (0f32, 0f32);
            for row in &rows {
                for &cx in &cols[x] {
                    let d = row[cx] - c;
                    s1 += d;
                    s2 += d * d;
                }
            }
            out[yy * w + x] = (s2 - s1 * s1 / n).max(0.0);
        }
    }
    Plane::from_vec(w, h, out)
}

/// `window`×`window` mean filter with mirrored borders (separable, running sums in f64 rows).
pub fn mean_filter(f: &Plane, window: usize) -> Plane {
    assert!(window % 2 == 1, "window must be odd");
    if window == 1 {
        return f.clone();
    }
    let (w, h) = (f.width, f.height);
    let r = (window / 2) as isize;
    let inv = 1.0 / window as f32;
    // Horizontal pass.
    let mut tmp = vec![0f32; w * h];
    for yy in 0..h {
        let row = &f.data[yy * w..(yy + 1) * w];
        let out = &mut tmp[yy * w..(yy + 1) * w];
        for x in 0..w {
            let mut s = 0f32;
            for d in -r..=r {
                s += row[mirror(x as isize + d, w)];
            }
            out[x] = s * inv;
        }
    }
    // Vertical pass.
    let mut out = vec![0f32; w * h];
    for yy in 0..h {
        let rows: Vec<usize> = (-r..=r).map(|d| mirror(yy as isize + d, h)).collect();
        let o = &mut out[yy * w..(yy + 1) * w];
        for &ry in &rows {
            let src = &tmp[ry * w..(ry + 1) * w];
            for x in 0..w {
                o[x] += src[x];
            }
        }
        o.iter_mut().for_each(|v| *v *= inv);
    }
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
        let mut s = seed;
        let data = (0..w * h)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 40) as f32) / (1u64 << 24) as f32
            })
            .collect();
        Plane::from_vec(w, h, data)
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
