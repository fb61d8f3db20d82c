//! Laplace (harmonic) inpainting (thesis §2.4.2, §3.2.6; DESIGN.md §2 step 6): on the
//! unreliable set D solve Δu = 0 with u = f on ∂D, using the 5-point Laplacian with
//! reflecting (Neumann) image borders. The linear system over the unknown pixels is
//! symmetric positive definite wherever a hole touches a known pixel, and is solved by
//! Jacobi-preconditioned conjugate gradients in f64. Units: those of `f` (focus steps).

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
