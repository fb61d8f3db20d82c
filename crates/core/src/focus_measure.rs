//! Focus measures (thesis §3.2.3, eq. 18; DESIGN.md §2 step 2).
//!
//! The thesis measure is the gray-level variance written as a sum of squared deviations over
//! an r×r window, F(x) = Σ_{y∈Ω(x)} (Y(y) − μ_Ω(x))², followed by an r×r mean filter over F.
//! Windows mirror at the image border (symmetric reflection: index −1 reads index 0).
//! Units: luma in [0, 1], so F is in luma² (no normalisation by the window size).

use rayon::prelude::*;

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
    fn box_mean_matches_the_plain_window_mean() {
        let f = pseudo_random_plane(23, 17, 11);
        for radius in [1usize, 2, 4] {
            let fast = box_mean(&f, radius);
            let r = radius as isize;
            for yy in 0..17 {
                for x in 0..23 {
                    let mut s = 0f64;
                    for dy in -r..=r {
                        for dx in -r..=r {
                            s += f.at(mirror(x as isize + dx, 23), mirror(yy as isize + dy, 17))
                                as f64;
                        }
                    }
                    let plain = s / ((2 * r + 1) * (2 * r + 1)) as f64;
                    assert!(
                        (fast.at(x, yy) as f64 - plain).abs() < 1e-5,
                        "r {radius} ({x},{yy})"
                    );
                }
            }
        }
    }

    #[test]
    fn operators_respond_to_detail_and_not_to_flat_or_linear_images() {
        let flat = Plane::new(16, 12, 0.4);
        let ramp = Plane::from_vec(
            16,
            12,
            (0..16 * 12).map(|i| 0.01 * (i % 16) as f32).collect(),
        );
        let noise = pseudo_random_plane(16, 12, 5);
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
            let textured = focus_measure(&noise, op, 2).mean();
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
        let fast = focus_measure(&noise, Operator::GrayLevelVariance, 2);
        for (a, b) in fast.data.iter().zip(&direct.data) {
            assert!((a * 25.0 - b).abs() < 1e-4, "{a} {b}");
        }
        assert_eq!(auto_radius(720, 480), 3);
        assert_eq!(auto_radius(96, 64), 2);
        assert_eq!(auto_radius(4080, 3072), 19);
    }

    #[test]
    fn pointwise_kernels_match_their_plain_versions() {
        let y = pseudo_random_plane(19, 13, 21);
        let (w, h) = (19usize, 13usize);
        let at = |x: isize, yy: isize| y.data[mirror(yy, h) * w + mirror(x, w)];
        let lapm = pointwise_response(&y, Operator::ModifiedLaplacian);
        let teng = pointwise_response(&y, Operator::Tenengrad);
        for yy in 0..h as isize {
            for x in 0..w as isize {
                let c = 2.0 * at(x, yy);
                let ml = (c - at(x - 1, yy) - at(x + 1, yy)).abs()
                    + (c - at(x, yy - 1) - at(x, yy + 1)).abs();
                let i = yy as usize * w + x as usize;
                assert!((lapm.data[i] - ml * ml).abs() < 1e-5);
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

/// Mean over a (2·radius+1)² window with mirrored borders, by running sums (O(1) per pixel,
/// independent of the radius). Accumulates in f64 so long rows do not drift.
pub fn box_mean(f: &Plane, radius: usize) -> Plane {
    if radius == 0 {
        return f.clone();
    }
    let (w, h) = (f.width, f.height);
    let r = radius as isize;
    let inv = 1.0 / (2 * radius + 1) as f64;
    // Horizontal pass: a running sum, mirrored indices only within `radius` of the borders.
    let mut tmp = vec![0f32; w * h];
    tmp.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
        let row = &f.data[y * w..(y + 1) * w];
        let at = |x: isize| -> f64 {
            if x >= 0 && (x as usize) < w {
                row[x as usize] as f64
            } else {
                row[mirror(x, w)] as f64
            }
        };
        let mut s: f64 = 0.0;
        for x in -r..=r {
            s += at(x);
        }
        for x in 0..w {
            out[x] = (s * inv) as f32;
            let (add, sub) = (x as isize + r + 1, x as isize - r);
            s += at(add) - at(sub);
        }
    });
    // Vertical pass: running column sums, one row in and one row out per output row.
    let mut out = vec![0f32; w * h];
    let mut acc: Vec<f64> = vec![0.0; w];
    for d in -r..=r {
        let src = &tmp[mirror(d, h) * w..(mirror(d, h) + 1) * w];
        for (a, &v) in acc.iter_mut().zip(src) {
            *a += v as f64;
        }
    }
    for y in 0..h {
        for (o, &a) in out[y * w..(y + 1) * w].iter_mut().zip(&acc) {
            *o = (a * inv) as f32;
        }
        let add = &tmp[mirror(y as isize + r + 1, h) * w..][..w];
        let sub = &tmp[mirror(y as isize - r, h) * w..][..w];
        for ((a, &p), &q) in acc.iter_mut().zip(add).zip(sub) {
            *a += p as f64 - q as f64;
        }
    }
    Plane::from_vec(w, h, out)
}

/// Focus-measure operators (Pertuz et al. 2013 names), each aggregated by a box mean.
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
    pub fn from_name(name: &str) -> Option<Operator> {
        match name {
            "glv" | "gray-level-variance" => Some(Operator::GrayLevelVariance),
            "lapm" | "modified-laplacian" => Some(Operator::ModifiedLaplacian),
            "teng" | "tenengrad" => Some(Operator::Tenengrad),
            "sml" | "sum-modified-laplacian" => Some(Operator::SumModifiedLaplacian),
            _ => None,
        }
    }
    pub fn name(&self) -> &'static str {
        match self {
            Operator::GrayLevelVariance => "glv",
            Operator::ModifiedLaplacian => "lapm",
            Operator::Tenengrad => "teng",
            Operator::SumModifiedLaplacian => "sml",
        }
    }
}

/// Window radius that scales with resolution: about 1/160 of the shorter side, at least 2
/// (a 5×5 window), so that the window covers a similar share of the blur at any size.
pub fn auto_radius(width: usize, height: usize) -> usize {
    (width.min(height) as f64 / 160.0).round().max(2.0) as usize
}

/// Per-pixel response of `op` before aggregation. Rows run in parallel; each reads its three
/// source rows (mirrored at the borders) as slices, so the inner loop has no index mapping.
pub fn pointwise_response(y: &Plane, op: Operator) -> Plane {
    let (w, h) = (y.width, y.height);
    if op == Operator::GrayLevelVariance {
        return y.clone();
    }
    let mut out = vec![0f32; w * h];
    let row = |yy: isize| -> &[f32] {
        let r = mirror(yy, h);
        &y.data[r * w..(r + 1) * w]
    };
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
    out.par_chunks_mut(w).enumerate().for_each(|(yy, o)| {
        let (u, c, d) = (row(yy as isize - 1), row(yy as isize), row(yy as isize + 1));
        match op {
            Operator::ModifiedLaplacian | Operator::SumModifiedLaplacian => {
                let squared = op == Operator::ModifiedLaplacian;
                let ml = |x: usize, l: usize, r: usize| {
                    let cc = 2.0 * c[x];
                    let v = (cc - c[l] - c[r]).abs() + (cc - u[x] - d[x]).abs();
                    if squared {
                        v * v
                    } else {
                        v
                    }
                };
                o[0] = ml(0, left(0), right(0));
                for x in 1..w.saturating_sub(1) {
                    o[x] = ml(x, x - 1, x + 1);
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
                for x in 1..w.saturating_sub(1) {
                    o[x] = sobel(x, x - 1, x + 1);
                }
                if w > 1 {
                    o[w - 1] = sobel(w - 1, left(w - 1), right(w - 1));
                }
            }
            Operator::GrayLevelVariance => unreachable!(),
        }
    });
    Plane::from_vec(w, h, out)
}

/// A focus measure: `op` aggregated by a box mean of the given radius.
pub fn focus_measure(y: &Plane, op: Operator, radius: usize) -> Plane {
    match op {
        Operator::GrayLevelVariance => {
            let mean = box_mean(y, radius);
            let sq = Plane::from_vec(y.width, y.height, y.data.iter().map(|v| v * v).collect());
            let mean_sq = box_mean(&sq, radius);
            let data = mean_sq
                .data
                .iter()
                .zip(&mean.data)
                .map(|(s, m)| (s - m * m).max(0.0))
                .collect();
            Plane::from_vec(y.width, y.height, data)
        }
        _ => box_mean(&pointwise_response(y, op), radius),
    }
}
