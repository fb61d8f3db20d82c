//! Laplace (harmonic) inpainting (thesis §2.4.2, §3.2.6; DESIGN.md §2 step 6): on the
//! unreliable set D solve Δu = 0 with u = f on ∂D, using the 5-point Laplacian with
//! reflecting (Neumann) image borders. The linear system over the unknown pixels is
//! symmetric positive definite wherever a hole touches a known pixel, and is solved by
//! Jacobi-preconditioned conjugate gradients in f64. Units: those of `f` (focus steps).

use rayon::prelude::*;

use crate::image::Plane;

/// Solver controls.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InpaintParams {
    /// Stop when the residual norm falls below `tolerance` × the right-hand side's norm.
    pub tolerance: f64,
    pub max_iterations: usize,
}

impl Default for InpaintParams {
    fn default() -> Self {
        InpaintParams {
            tolerance: 1e-6,
            max_iterations: 5000,
        }
    }
}

/// What the solver did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InpaintReport {
    pub unknowns: usize,
    pub iterations: usize,
    pub relative_residual: f64,
}

/// Fills the pixels where `mask` is true with the harmonic interpolant of the others.
/// With no known pixel at all, `f` is returned unchanged.
pub fn laplace_inpaint(f: &Plane, mask: &[bool], params: &InpaintParams) -> (Plane, InpaintReport) {
    let (w, h) = (f.width, f.height);
    assert_eq!(mask.len(), w * h);
    let unknown: Vec<usize> = (0..w * h).filter(|&i| mask[i]).collect();
    let n = unknown.len();
    let mut out = f.clone();
    if n == 0 || n == w * h {
        return (
            out,
            InpaintReport {
                unknowns: n,
                iterations: 0,
                relative_residual: 0.0,
            },
        );
    }
    // Index of each unknown pixel in the system, u32::MAX for known pixels.
    let mut slot = vec![u32::MAX; w * h];
    for (j, &i) in unknown.iter().enumerate() {
        slot[i] = j as u32;
    }
    // Per unknown: degree (in-image neighbours), unknown neighbours, known-neighbour sum.
    let mut diag = vec![0f64; n];
    let mut nbrs = vec![[u32::MAX; 4]; n];
    let mut b = vec![0f64; n];
    let known_mean = {
        let (s, c) = (0..w * h)
            .filter(|&i| !mask[i])
            .fold((0f64, 0usize), |(s, c), i| (s + f.data[i] as f64, c + 1));
        s / c as f64
    };
    for (j, &i) in unknown.iter().enumerate() {
        let (x, y) = (i % w, i / w);
        let mut cands = [usize::MAX; 4];
        if x > 0 {
            cands[0] = i - 1;
        }
        if x + 1 < w {
            cands[1] = i + 1;
        }
        if y > 0 {
            cands[2] = i - w;
        }
        if y + 1 < h {
            cands[3] = i + w;
        }
        for (q, &c) in cands.iter().enumerate() {
            if c == usize::MAX {
                continue;
            }
            diag[j] += 1.0;
            if mask[c] {
                nbrs[j][q] = slot[c];
            } else {
                b[j] += f.data[c] as f64;
            }
        }
    }
    let apply = |x: &[f64], y: &mut [f64]| {
        for j in 0..n {
            let mut s = diag[j] * x[j];
            for &q in &nbrs[j] {
                if q != u32::MAX {
                    s -= x[q as usize];
                }
            }
            y[j] = s;
        }
    };
    // Start from the mean of the known values: exact for holes without known neighbours.
    let mut x = vec![known_mean; n];
    let mut r = vec![0f64; n];
    apply(&x, &mut r);
    for j in 0..n {
        r[j] = b[j] - r[j];
    }
    let b_norm = b.iter().map(|v| v * v).sum::<f64>().sqrt().max(1e-300);
    let mut z: Vec<f64> = (0..n).map(|j| r[j] / diag[j]).collect();
    let mut p = z.clone();
    let mut rz: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
    let mut ap = vec![0f64; n];
    let mut iterations = 0;
    let mut rel = r.iter().map(|v| v * v).sum::<f64>().sqrt() / b_norm;
    while rel > params.tolerance && iterations < params.max_iterations {
        apply(&p, &mut ap);
        let pap: f64 = p.iter().zip(&ap).map(|(a, b)| a * b).sum();
        if pap <= 0.0 {
            break;
        }
        let alpha = rz / pap;
        for j in 0..n {
            x[j] += alpha * p[j];
            r[j] -= alpha * ap[j];
        }
        iterations += 1;
        rel = r.iter().map(|v| v * v).sum::<f64>().sqrt() / b_norm;
        for j in 0..n {
            z[j] = r[j] / diag[j];
        }
        let rz_new: f64 = r.iter().zip(&z).map(|(a, b)| a * b).sum();
        let beta = rz_new / rz;
        rz = rz_new;
        for j in 0..n {
            p[j] = z[j] + beta * p[j];
        }
    }
    for (j, &i) in unknown.iter().enumerate() {
        out.data[i] = x[j] as f32;
    }
    (
        out,
        InpaintReport {
            unknowns: n,
            iterations,
            relative_residual: rel,
        },
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reproduces_a_linear_ramp_inside_a_hole() {
        let (w, h) = (40, 30);
        let ramp = |x: usize, y: usize| 0.3 * x as f32 - 0.2 * y as f32 + 5.0;
        let truth = Plane::from_vec(w, h, (0..w * h).map(|i| ramp(i % w, i / w)).collect());
        let mut damaged = truth.clone();
        let mut mask = vec![false; w * h];
        for y in 5..22 {
            for x in 8..30 {
                mask[y * w + x] = true;
                damaged.data[y * w + x] = 100.0;
            }
        }
        let (u, rep) = laplace_inpaint(
            &damaged,
            &mask,
            &InpaintParams {
                tolerance: 1e-12,
                max_iterations: 10_000,
            },
        );
        assert!(rep.iterations > 0 && rep.relative_residual <= 1e-12);
        for i in 0..w * h {
            assert!(
                (u.data[i] - truth.data[i]).abs() < 1e-4,
                "pixel {i}: {} vs {}",
                u.data[i],
                truth.data[i]
            );
        }
    }

    #[test]
    fn harmonic_fill_satisfies_the_discrete_laplace_equation() {
        let (w, h) = (25, 20);
        let f = Plane::from_vec(w, h, (0..w * h).map(|i| ((i * 7919) % 13) as f32).collect());
        let mask: Vec<bool> = (0..w * h)
            .map(|i| (i % w) > 3 && (i / w) % 5 != 0)
            .collect();
        let (u, _) = laplace_inpaint(
            &f,
            &mask,
            &InpaintParams {
                tolerance: 1e-12,
                max_iterations: 10_000,
            },
        );
        for i in 0..w * h {
            if !mask[i] {
                assert_eq!(u.data[i], f.data[i]);
                continue;
            }
            let (x, y) = (i % w, i / w);
            let mut s = 0.0f64;
            let mut d = 0.0f64;
            for (nx, ny) in [
                (x.wrapping_sub(1), y),
                (x + 1, y),
                (x, y.wrapping_sub(1)),
                (x, y + 1),
            ] {
                if nx < w && ny < h {
                    s += u.data[ny * w + nx] as f64;
                    d += 1.0;
                }
            }
            assert!((d * u.data[i] as f64 - s).abs() < 1e-3);
        }
    }

    #[test]
    fn degenerate_masks() {
        let f = Plane::new(4, 4, 2.0);
        let (u, rep) = laplace_inpaint(&f, &[true; 16], &InpaintParams::default());
        assert_eq!(u, f);
        assert_eq!(rep.iterations, 0);
        let (u, _) = laplace_inpaint(&f, &[false; 16], &InpaintParams::default());
        assert_eq!(u, f);
    }
}

/// Controls of [`edge_aware_fill`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgeAwareParams {
    /// Smoothness weight α relative to the data term.
    pub smoothness: f64,
    /// Colour difference (0..255 units, per channel RMS) at which a neighbour link weakens by e.
    pub edge_sigma: f64,
    /// Relative residual at which CG stops on each level.
    pub tolerance: f64,
    pub max_iterations: usize,
}

impl Default for EdgeAwareParams {
    fn default() -> Self {
        EdgeAwareParams {
            smoothness: 1.0,
            edge_sigma: 8.0,
            tolerance: 1e-5,
            max_iterations: 2000,
        }
    }
}

/// Levels narrower than this are solved directly; wider ones start from the next coarser
/// level's solution, so CG only has to remove fine-scale error (O(pixels) overall).
const COARSEST_WIDTH: usize = 256;

/// Confidence-weighted, edge-aware fill: minimises
/// Σ_i c_i (u_i − f_i)² + α Σ_{i~j} w_ij (u_i − u_j)², w_ij = exp(−‖I_i − I_j‖² / (3σ²)),
/// with the guide image I (the all-in-focus colour), so that values spread along surfaces and
/// stop at image edges, where depth edges are. c_i = 0 marks a pixel to fill. The normal
/// equations (diag(c) + α L_w) u = c f are solved by Jacobi-preconditioned CG (row-parallel
/// operator, f32 storage, f64 sums), coarse to fine: each level starts from the 2×-coarser
/// level's solution. A region with no confident pixel keeps the mean of the confident values.
pub fn edge_aware_fill(
    f: &Plane,
    confidence: &[f32],
    guide: &crate::image::RgbImage,
    params: &EdgeAwareParams,
) -> (Plane, InpaintReport) {
    let (w, h) = (f.width, f.height);
    assert_eq!(confidence.len(), w * h);
    assert_eq!((guide.width, guide.height), (w, h));
    let guide_f32: Vec<[f32; 3]> = (0..w * h)
        .map(|i| {
            [
                guide.data[3 * i] as f32,
                guide.data[3 * i + 1] as f32,
                guide.data[3 * i + 2] as f32,
            ]
        })
        .collect();
    let csum: f64 = confidence.iter().map(|&c| c as f64).sum();
    if csum <= 0.0 {
        return (
            f.clone(),
            InpaintReport {
                unknowns: w * h,
                iterations: 0,
                relative_residual: 0.0,
            },
        );
    }
    let (x, iterations, rel) = solve_level(&f.data, confidence, &guide_f32, w, h, params, true);
    let unknowns = confidence.iter().filter(|&&c| c <= 0.0).count();
    (
        Plane::from_vec(w, h, x),
        InpaintReport {
            unknowns,
            iterations,
            relative_residual: rel,
        },
    )
}

/// One level of the solve; with `multilevel` it starts from the 2×-coarser level's solution
/// (the tests compare that against the plain one-level solve).
fn solve_level(
    f: &[f32],
    conf: &[f32],
    guide: &[[f32; 3]],
    w: usize,
    h: usize,
    params: &EdgeAwareParams,
    multilevel: bool,
) -> (Vec<f32>, usize, f64) {
    let n = w * h;
    let csum: f64 = conf.iter().map(|&c| c as f64).sum();
    let mean = if csum > 0.0 {
        (conf
            .iter()
            .zip(f)
            .map(|(&c, &v)| c as f64 * v as f64)
            .sum::<f64>()
            / csum) as f32
    } else {
        f.iter().map(|&v| v as f64).sum::<f64>() as f32 / n.max(1) as f32
    };
    // Initial guess: the coarser level's solution, or the data where confident.
    let mut x: Vec<f32> = if multilevel && w > COARSEST_WIDTH && h >= 32 {
        let (cw, ch) = (w / 2, h / 2);
        let mut cf = vec![0f32; cw * ch];
        let mut cc = vec![0f32; cw * ch];
        let mut cg = vec![[0f32; 3]; cw * ch];
        for y in 0..ch {
            for xx in 0..cw {
                let idx = [
                    2 * y * w + 2 * xx,
                    2 * y * w + 2 * xx + 1,
                    (2 * y + 1) * w + 2 * xx,
                    (2 * y + 1) * w + 2 * xx + 1,
                ];
                let c: f32 = idx.iter().map(|&i| conf[i]).sum();
                let o = y * cw + xx;
                cf[o] = if c > 0.0 {
                    idx.iter().map(|&i| conf[i] * f[i]).sum::<f32>() / c
                } else {
                    idx.iter().map(|&i| f[i]).sum::<f32>() / 4.0
                };
                cc[o] = c / 4.0;
                for k in 0..3 {
                    cg[o][k] = idx.iter().map(|&i| guide[i][k]).sum::<f32>() / 4.0;
                }
            }
        }
        let (coarse, _, _) = solve_level(&cf, &cc, &cg, cw, ch, params, true);
        (0..n)
            .map(|i| coarse[((i / w) / 2).min(ch - 1) * cw + ((i % w) / 2).min(cw - 1)])
            .collect()
    } else {
        (0..n)
            .map(|i| if conf[i] > 0.0 { f[i] } else { mean })
            .collect()
    };
    let inv = 1.0 / (3.0 * params.edge_sigma * params.edge_sigma) as f32;
    let alpha = params.smoothness as f32;
    let link = |i: usize, j: usize| -> f32 {
        let d: f32 = (0..3).map(|c| (guide[i][c] - guide[j][c]).powi(2)).sum();
        alpha * (-d * inv).exp()
    };
    let wr: Vec<f32> = (0..n)
        .into_par_iter()
        .map(|i| if i % w + 1 < w { link(i, i + 1) } else { 0.0 })
        .collect();
    let wd: Vec<f32> = (0..n)
        .into_par_iter()
        .map(|i| if i + w < n { link(i, i + w) } else { 0.0 })
        .collect();
    let diag: Vec<f32> = (0..n)
        .into_par_iter()
        .map(|i| {
            let mut d = conf[i] + wr[i] + wd[i];
            if i % w > 0 {
                d += wr[i - 1];
            }
            if i >= w {
                d += wd[i - w];
            }
            d
        })
        .collect();
    let apply = |x: &[f32], y: &mut [f32]| {
        y.par_chunks_mut(w).enumerate().for_each(|(row, out)| {
            for (col, o) in out.iter_mut().enumerate() {
                let i = row * w + col;
                let mut s = diag[i] * x[i];
                if col + 1 < w {
                    s -= wr[i] * x[i + 1];
                }
                if col > 0 {
                    s -= wr[i - 1] * x[i - 1];
                }
                if row + 1 < h {
                    s -= wd[i] * x[i + w];
                }
                if row > 0 {
                    s -= wd[i - w] * x[i - w];
                }
                *o = s;
            }
        });
    };
    let dot = |a: &[f32], b: &[f32]| -> f64 {
        a.par_iter()
            .zip(b)
            .map(|(&p, &q)| p as f64 * q as f64)
            .sum()
    };
    let b: Vec<f32> = (0..n).map(|i| conf[i] * f[i]).collect();
    let mut r = vec![0f32; n];
    apply(&x, &mut r);
    r.par_iter_mut().zip(&b).for_each(|(r, &b)| *r = b - *r);
    let b_norm = dot(&b, &b).sqrt().max(1e-30);
    let precond = |r: &[f32], z: &mut [f32]| {
        z.par_iter_mut()
            .zip(r)
            .zip(&diag)
            .for_each(|((z, &r), &d)| *z = if d > 0.0 { r / d } else { r });
    };
    let mut z = vec![0f32; n];
    precond(&r, &mut z);
    let mut p = z.clone();
    let mut rz = dot(&r, &z);
    let mut ap = vec![0f32; n];
    let mut iterations = 0;
    let mut rel = dot(&r, &r).sqrt() / b_norm;
    while rel > params.tolerance && iterations < params.max_iterations {
        apply(&p, &mut ap);
        let pap = dot(&p, &ap);
        if pap <= 0.0 {
            break;
        }
        let step = (rz / pap) as f32;
        x.par_iter_mut().zip(&p).for_each(|(x, &p)| *x += step * p);
        r.par_iter_mut().zip(&ap).for_each(|(r, &a)| *r -= step * a);
        iterations += 1;
        rel = dot(&r, &r).sqrt() / b_norm;
        precond(&r, &mut z);
        let rz_new = dot(&r, &z);
        let beta = (rz_new / rz) as f32;
        rz = rz_new;
        p.par_iter_mut()
            .zip(&z)
            .for_each(|(p, &z)| *p = z + beta * *p);
    }
    (x, iterations, rel)
}

#[cfg(test)]
mod edge_aware_tests {
    use super::*;
    use crate::image::RgbImage;

    #[test]
    fn fills_each_side_of_an_image_edge_from_its_own_side() {
        // Left half depth 2 (dark surface), right half depth 8 (bright surface); a hole that
        // straddles the edge is filled from the matching side, not blended across it.
        let (w, h) = (40, 20);
        let f = Plane::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| if i % w < 20 { 2.0 } else { 8.0 })
                .collect(),
        );
        let mut guide = RgbImage::new(w, h);
        for i in 0..w * h {
            let v = if i % w < 20 { 40 } else { 200 };
            guide.data[3 * i..3 * i + 3].copy_from_slice(&[v, v, v]);
        }
        let conf: Vec<f32> = (0..w * h)
            .map(|i| {
                if (10..30).contains(&(i % w)) {
                    0.0
                } else {
                    1.0
                }
            })
            .collect();
        let (u, rep) = edge_aware_fill(
            &f,
            &conf,
            &guide,
            &EdgeAwareParams {
                tolerance: 1e-10,
                ..Default::default()
            },
        );
        assert_eq!(rep.unknowns, 20 * h);
        for y in 0..h {
            assert!((u.at(19, y) - 2.0).abs() < 0.05, "{}", u.at(19, y));
            assert!((u.at(20, y) - 8.0).abs() < 0.05, "{}", u.at(20, y));
        }
        // With a uniform guide the same hole blends linearly (the plain harmonic fill).
        let flat = RgbImage::from_vec(w, h, vec![128; w * h * 3]);
        let (u, _) = edge_aware_fill(
            &f,
            &conf,
            &flat,
            &EdgeAwareParams {
                tolerance: 1e-10,
                ..Default::default()
            },
        );
        assert!((u.at(19, 5) - 2.0).abs() > 1.0);
    }

    #[test]
    fn coarse_to_fine_reaches_the_single_level_solution() {
        // A 600-px-wide problem (three levels) against the same problem solved on one level.
        let (w, h) = (600, 40);
        let f = Plane::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| ((i % w) as f32 / 60.0).sin() * 3.0 + 5.0)
                .collect(),
        );
        let mut guide = RgbImage::new(w, h);
        for i in 0..w * h {
            let v = if (i % w) < 300 { 60 } else { 190 };
            guide.data[3 * i..3 * i + 3].copy_from_slice(&[v, v, v]);
        }
        let conf: Vec<f32> = (0..w * h)
            .map(|i| if (i % w) % 100 < 60 { 1.0 } else { 0.0 })
            .collect();
        let params = EdgeAwareParams {
            tolerance: 1e-7,
            max_iterations: 100_000,
            ..Default::default()
        };
        let (multi, _) = edge_aware_fill(&f, &conf, &guide, &params);
        let g: Vec<[f32; 3]> = (0..w * h).map(|i| [guide.data[3 * i] as f32; 3]).collect();
        let (single, _, _) = super::solve_level(&f.data, &conf, &g, w, h, &params, false);
        let worst = multi
            .data
            .iter()
            .zip(&single)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(worst < 2e-3, "{worst}");
    }
}
