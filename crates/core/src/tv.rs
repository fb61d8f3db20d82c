//! Total-variation regularisation (thesis §3.2.5, eq. 28–35; docs/design.md#thesis-tv): the
//! ROF model min_d TV(d) + (1/2λ)∫(u − d)², λ = 1/(2 β Σ_a W_a), solved with Chambolle's
//! (2004) dual projection p ← (p + τ∇(div p − u/λ)) / (1 + τ|∇(div p − u/λ)|),
//! d = u − λ div p.
//! Forward differences for ∇ (zero across the last row/column) and the adjoint backward
//! differences for div, as in Chambolle's paper. Units: those of `u` (focus steps).

use rayon::prelude::*;

use crate::image::Plane;

/// Solver controls.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RofParams {
    /// Fidelity weight λ (larger smooths more).
    pub lambda: f32,
    /// Chambolle's dual step τ (thesis 1/4; convergence is proven for τ ≤ 1/8). The weighted
    /// solver sets its own steps.
    pub tau: f32,
    /// Stop when the normalised duality gap falls below this (focus steps per pixel;
    /// Chambolle), or the largest change over the last 10 iterations ([`rof_weighted`]).
    pub tolerance: f32,
    /// Iterations, at most.
    pub max_iterations: usize,
}

impl RofParams {
    /// The thesis parameters: λ = 1/(2β Σ W_a), τ = 1/4.
    pub fn thesis(beta: f32, weights: &[f32]) -> Self {
        let sum: f32 = weights.iter().sum();
        RofParams {
            lambda: 1.0 / (2.0 * beta * sum),
            tau: 0.25,
            tolerance: 1e-4,
            max_iterations: 2000,
        }
    }

    /// The default method's: λ = 1/(2β), its fidelity weighted per pixel by the data
    /// confidence (`confidence_weights`, about 1 at a typical measured pixel) instead of by
    /// the sum of the aperture weights; τ, tolerance and cap as the thesis's.
    pub fn weighted(beta: f32) -> Self {
        RofParams {
            lambda: 1.0 / (2.0 * beta),
            ..RofParams::thesis(beta, &[1.0])
        }
    }
}

/// Fidelity weight of an inpainted pixel in the weighted ROF (a measured pixel's is ~1).
pub const UNRELIABLE_WEIGHT: f32 = 0.1;

/// Pixel weights of the TV fidelity (thesis eq. 29–31, per pixel) from the data confidence
/// (0 where unreliable): a measured pixel's confidence relative to the median over the
/// measured pixels, within [1/4, 4], so that no pixel dominates; an inpainted pixel
/// [`UNRELIABLE_WEIGHT`], so that TV mostly decides it.
pub fn confidence_weights(confidence: &[f32]) -> Vec<f32> {
    let mut measured: Vec<f32> = confidence.iter().copied().filter(|&c| c > 0.0).collect();
    let median = crate::textureless::median(&mut measured).unwrap_or(1.0);
    confidence
        .iter()
        .map(|&c| {
            if c > 0.0 {
                (c / median).clamp(0.25, 4.0)
            } else {
                UNRELIABLE_WEIGHT
            }
        })
        .collect()
}

/// What the solver did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RofReport {
    /// Iterations run.
    pub iterations: usize,
    /// max |d_n − d_{n−1}| of the last iteration.
    pub last_change: f32,
    /// Normalised duality gap at the last check (Chambolle), or the largest change over the
    /// last 10 iterations (weighted, Chambolle–Pock).
    pub gap: f64,
    /// Stopped on the tolerance (or had nothing to do) rather than at the iteration cap.
    pub converged: bool,
    /// Solved with per-pixel weights ([`rof_weighted`]).
    pub weighted: bool,
}

/// Discrete isotropic total variation Σ |∇d| (forward differences).
#[cfg(test)]
pub fn total_variation(d: &Plane) -> f64 {
    let (w, h) = (d.width, d.height);
    let mut tv = 0f64;
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let gx = if x + 1 < w {
                d.data[i + 1] - d.data[i]
            } else {
                0.0
            } as f64;
            let gy = if y + 1 < h {
                d.data[i + w] - d.data[i]
            } else {
                0.0
            } as f64;
            tv += (gx * gx + gy * gy).sqrt();
        }
    }
    tv
}

/// The ROF energy TV(d) + (1/2λ) Σ (u − d)².
#[cfg(test)]
pub fn rof_energy(d: &Plane, u: &Plane, lambda: f32) -> f64 {
    let fid: f64 = d
        .data
        .iter()
        .zip(&u.data)
        .map(|(&a, &b)| ((a - b) as f64).powi(2))
        .sum();
    total_variation(d) + fid / (2.0 * lambda as f64)
}

/// Normalised primal–dual gap of an iterate: (TV(d) − ⟨d, div p⟩) / pixels ≥ 0, zero exactly
/// at the ROF minimiser (d = u − λ div p with |p| ≤ 1). Units: focus steps per pixel.
pub fn duality_gap(d: &Plane, px: &[f32], py: &[f32]) -> f64 {
    let (w, h) = (d.width, d.height);
    let gap: f64 = (0..h)
        .into_par_iter()
        .map(|y| {
            let r = &d.data[y * w..(y + 1) * w];
            let below = (y + 1 < h).then(|| &d.data[(y + 1) * w..(y + 2) * w]);
            let mut acc = 0f64;
            for x in 0..w {
                let gx = if x + 1 < w { r[x + 1] - r[x] } else { 0.0 };
                let gy = below.map_or(0.0, |b| b[x] - r[x]);
                let i = y * w + x;
                // −⟨d, div p⟩ = ⟨∇d, p⟩.
                acc += ((gx * gx + gy * gy).sqrt() + gx * px[i] + gy * py[i]) as f64;
            }
            acc
        })
        .sum();
    gap / (w * h).max(1) as f64
}

/// (div p) at (x, y) by backward differences, the negative adjoint of the forward-difference
/// gradient (zero flux across the last row and column): `pxr`, `pyr` are row y of p and
/// `pya` row y − 1 of p_y.
#[inline(always)]
fn divergence_at(
    pxr: &[f32],
    pyr: &[f32],
    pya: Option<&[f32]>,
    x: usize,
    y: usize,
    w: usize,
    h: usize,
) -> f32 {
    let dx = if w == 1 {
        0.0
    } else if x == 0 {
        pxr[0]
    } else if x + 1 == w {
        -pxr[x - 1]
    } else {
        pxr[x] - pxr[x - 1]
    };
    let dy = if h == 1 {
        0.0
    } else {
        match pya {
            None => pyr[x],
            Some(a) if y + 1 == h => -a[x],
            Some(a) => pyr[x] - a[x],
        }
    };
    dx + dy
}

/// Chambolle's projection algorithm. `observer` sees each iterate (for tests and progress).
///
/// Each iteration is two row-parallel sweeps: the dual update from g = div p − u/λ, then the
/// divergence of the new p with d = u − λ div p and the next g. It stops when the
/// normalised duality gap ([`duality_gap`], checked every 10 iterations) falls below
/// `tolerance`, or at `max_iterations`.
pub fn rof_chambolle_with(
    u: &Plane,
    params: &RofParams,
    mut observer: impl FnMut(usize, &Plane),
) -> (Plane, RofReport) {
    let (w, h) = (u.width, u.height);
    let n = w * h;
    let lambda = params.lambda;
    let tau = params.tau;
    let mut px = vec![0f32; n];
    let mut py = vec![0f32; n];
    let mut d = u.clone();
    let mut report = RofReport {
        iterations: 0,
        last_change: 0.0,
        gap: 0.0,
        converged: false,
        weighted: false,
    };
    if lambda <= 0.0 || n == 0 {
        report.converged = true;
        return (d, report);
    }
    let inv_lambda = 1.0 / lambda;
    // g = div p − u/λ, with p = 0 initially.
    let mut g: Vec<f32> = u.data.iter().map(|&v| -v * inv_lambda).collect();
    for it in 1..=params.max_iterations {
        // Dual update, row by row (reads g rows y and y + 1).
        px.par_chunks_mut(w)
            .zip(py.par_chunks_mut(w))
            .enumerate()
            .for_each(|(y, (pxr, pyr))| {
                let gr = &g[y * w..(y + 1) * w];
                let step = |p1: &mut f32, p2: &mut f32, gx: f32, gy: f32| {
                    let denom = 1.0 + tau * (gx * gx + gy * gy).sqrt();
                    *p1 = (*p1 + tau * gx) / denom;
                    *p2 = (*p2 + tau * gy) / denom;
                };
                if y + 1 < h {
                    let gb = &g[(y + 1) * w..(y + 2) * w];
                    for x in 0..w - 1 {
                        step(&mut pxr[x], &mut pyr[x], gr[x + 1] - gr[x], gb[x] - gr[x]);
                    }
                    step(&mut pxr[w - 1], &mut pyr[w - 1], 0.0, gb[w - 1] - gr[w - 1]);
                } else {
                    for x in 0..w - 1 {
                        step(&mut pxr[x], &mut pyr[x], gr[x + 1] - gr[x], 0.0);
                    }
                    step(&mut pxr[w - 1], &mut pyr[w - 1], 0.0, 0.0);
                }
            });
        // Divergence (backward differences, the negative adjoint of ∇), primal iterate, next g.
        let change = d
            .data
            .par_chunks_mut(w)
            .zip(g.par_chunks_mut(w))
            .enumerate()
            .map(|(y, (dr, gr))| {
                let pxr = &px[y * w..(y + 1) * w];
                let pyr = &py[y * w..(y + 1) * w];
                let pya = (y > 0).then(|| &py[(y - 1) * w..y * w]);
                let ur = &u.data[y * w..(y + 1) * w];
                let mut change = 0f32;
                for x in 0..w {
                    let div = divergence_at(pxr, pyr, pya, x, y, w, h);
                    let v = ur[x] - lambda * div;
                    change = change.max((v - dr[x]).abs());
                    dr[x] = v;
                    gr[x] = div - ur[x] * inv_lambda;
                }
                change
            })
            .reduce(|| 0f32, f32::max);
        observer(it, &d);
        report.iterations = it;
        report.last_change = change;
        if it % 10 == 0 || change == 0.0 {
            let gap = duality_gap(&d, &px, &py);
            report.gap = gap;
            if gap < params.tolerance as f64 {
                report.converged = true;
                break;
            }
        }
    }
    (d, report)
}

/// Chambolle's projection algorithm for ROF.
pub fn rof_chambolle(u: &Plane, params: &RofParams) -> (Plane, RofReport) {
    rof_chambolle_with(u, params, |_, _| {})
}

/// The weighted ROF energy TV(d) + Σ cᵢ (dᵢ − uᵢ)² / (2λ) (thesis eq. 29–31 with per-pixel
/// weights; cᵢ ≡ 1 is [`rof_energy`]).
#[cfg(test)]
pub fn weighted_rof_energy(d: &Plane, u: &Plane, weights: &[f32], lambda: f32) -> f64 {
    let fid: f64 = d
        .data
        .iter()
        .zip(&u.data)
        .zip(weights)
        .map(|((&a, &b), &c)| c as f64 * ((a - b) as f64).powi(2))
        .sum();
    total_variation(d) + fid / (2.0 * lambda as f64)
}

/// Rows a band of [`rof_weighted`]'s sweep holds.
const TV_BAND_ROWS: usize = 32;

/// Pixel-weighted ROF (docs/design.md#weighted-tv), min_d TV(d) + Σ cᵢ (dᵢ − uᵢ)² / (2λ)
/// with cᵢ ≥ 0, by Chambolle and Pock's (2011) primal–dual algorithm (σ = τ = 1/√8 at the
/// start, so στ‖∇‖² ≤ 1):
/// p ← Π_{|p|≤1}(p + σ∇d̄), dₙ₊₁ = (dₙ + τ div p + (τcᵢ/λ) uᵢ) / (1 + τcᵢ/λ),
/// d̄ = dₙ₊₁ + θ(dₙ₊₁ − dₙ), accelerated when every weight is positive.
/// A pixel of weight 0 is free: TV alone decides it. Zero weights make the dual unbounded, so
/// the stop is on the iterate instead of the gap: the largest change over the last 10
/// iterations below `tolerance` (focus steps), reported in `gap`.
pub fn rof_weighted(u: &Plane, weights: &[f32], params: &RofParams) -> (Plane, RofReport) {
    let (w, h) = (u.width, u.height);
    let n = w * h;
    assert_eq!(weights.len(), n, "one weight per pixel");
    let lambda = params.lambda;
    let mut report = RofReport {
        iterations: 0,
        last_change: 0.0,
        gap: 0.0,
        converged: false,
        weighted: true,
    };
    let mut d = u.clone();
    if lambda <= 0.0 || n == 0 {
        report.converged = true;
        return (d, report);
    }
    let (mut sigma, mut tau) = (1.0 / 8f32.sqrt(), 1.0 / 8f32.sqrt());
    // With every weight positive the fidelity is γ-strongly convex, γ = min cᵢ / λ, and the
    // accelerated variant (algorithm 2: θ = 1/√(1 + 2γτ), τ ← θτ, σ ← σ/θ) converges as
    // O(1/N²); with a zero weight γ = 0 and it is algorithm 1.
    let gamma = weights
        .iter()
        .copied()
        .fold(f32::INFINITY, f32::min)
        .max(0.0)
        / lambda;
    let mut bar = d.data.clone();
    let mut px = vec![0f32; n];
    let mut py = vec![0f32; n];
    // p_y of the row above the first: the zero flux of the adjoint.
    let zeros = vec![0f32; w];
    let mut window_change = 0f32;
    // The iteration runs as one sweep down each band of rows (in parallel): the dual step
    // of row y + 1, then the primal step of row y, whose divergence needs p of rows y and
    // y − 1, so that each row's p and d̄ are still in cache when the primal step reads them
    // (one pass over the state an iteration instead of two). A band's dual step of its last
    // row needs d̄ of the next band's first row, and its first primal step p of the row above
    // it, as they were before the iteration: copied first (the other bands' sweeps overwrite
    // them), and that row's dual step done again on the copies. The same operations on the
    // same values as the dual step over every row and then the primal step.
    let band = TV_BAND_ROWS.min(h);
    let bands = h.div_ceil(band);
    // Per band: d̄ of the row above it and of the row below it, p of the row above it.
    let mut halo = vec![0f32; 4 * w * bands];
    for it in 1..=params.max_iterations {
        for (b, hb) in halo.chunks_exact_mut(4 * w).enumerate() {
            let (y0, y1) = (b * band, ((b + 1) * band).min(h));
            let (bar_above, rest) = hb.split_at_mut(w);
            let (bar_below, rest) = rest.split_at_mut(w);
            let (px_above, py_above) = rest.split_at_mut(w);
            if y0 > 0 {
                let r = (y0 - 1) * w..y0 * w;
                bar_above.copy_from_slice(&bar[r.clone()]);
                px_above.copy_from_slice(&px[r.clone()]);
                py_above.copy_from_slice(&py[r]);
            }
            if y1 < h {
                bar_below.copy_from_slice(&bar[y1 * w..(y1 + 1) * w]);
            }
        }
        let theta = 1.0 / (1.0 + 2.0 * gamma * tau).sqrt();
        let step = PrimalStep { tau, lambda, theta };
        let change = d
            .data
            .par_chunks_mut(band * w)
            .zip(bar.par_chunks_mut(band * w))
            .zip(px.par_chunks_mut(band * w))
            .zip(py.par_chunks_mut(band * w))
            .zip(halo.par_chunks_mut(4 * w))
            .enumerate()
            .map(|(b, ((((dr, br), pxr), pyr), hb))| {
                let (y0, rows) = (b * band, dr.len() / w);
                let last_band = y0 + rows == h;
                let (bar_above, rest) = hb.split_at_mut(w);
                let (bar_below, rest) = rest.split_at_mut(w);
                let (px_above, py_above) = rest.split_at_mut(w);
                // p of the row above, this iteration: its dual step again, on the copies.
                let py_above: &[f32] = if y0 > 0 {
                    dual_row(px_above, py_above, bar_above, Some(&br[..w]), sigma);
                    py_above
                } else {
                    &zeros
                };
                // d̄ of row j + 1 of the band (as before this iteration), if any.
                let dual = |j: usize, pxr: &mut [f32], pyr: &mut [f32], br: &[f32]| {
                    let below = if j + 1 < rows {
                        Some(&br[(j + 1) * w..(j + 2) * w])
                    } else if !last_band {
                        Some(&bar_below[..])
                    } else {
                        None
                    };
                    dual_row(
                        &mut pxr[j * w..(j + 1) * w],
                        &mut pyr[j * w..(j + 1) * w],
                        &br[j * w..(j + 1) * w],
                        below,
                        sigma,
                    );
                };
                dual(0, pxr, pyr, br);
                let mut change = 0f32;
                for j in 0..rows {
                    if j + 1 < rows {
                        dual(j + 1, pxr, pyr, br);
                    }
                    let y = y0 + j;
                    let r = y * w..(y + 1) * w;
                    let above = if j > 0 {
                        &pyr[(j - 1) * w..j * w]
                    } else {
                        py_above
                    };
                    let c = primal_row(
                        step,
                        &mut dr[j * w..(j + 1) * w],
                        &mut br[j * w..(j + 1) * w],
                        &pxr[j * w..(j + 1) * w],
                        &pyr[j * w..(j + 1) * w],
                        above,
                        &u.data[r.clone()],
                        &weights[r],
                    );
                    change = change.max(c);
                }
                change
            })
            .reduce(|| 0f32, f32::max);
        tau *= theta;
        sigma /= theta;
        report.iterations = it;
        report.last_change = change;
        window_change = window_change.max(change);
        if it % 10 == 0 {
            report.gap = window_change as f64;
            if window_change < params.tolerance {
                report.converged = true;
                break;
            }
            window_change = 0.0;
        }
    }
    (d, report)
}

crate::avx2_kernel! {
/// One row of the dual step of [`rof_weighted`]: p ← Π_{|p|≤1}(p + σ∇d̄), with `br` and
/// `below` rows y and y + 1 of d̄ (`None` on the last row, whose ∂ᵧ is zero, as ∂ₓ is in
/// the last column). Branch-free over the row, so it vectorises; p stays exactly zero
/// where the gradient is (the last column of pₓ, the last row of pᵧ), which lets the
/// divergence use one formula everywhere.
fn dual_row(
    pxr: &mut [f32],
    pyr: &mut [f32],
    br: &[f32],
    below: Option<&[f32]>,
    sigma: f32,
) {
    let w = pxr.len();
    let project = |px: &mut f32, py: &mut f32, gx: f32, gy: f32| {
        let (a, b) = (*px + sigma * gx, *py + sigma * gy);
        let norm = (a * a + b * b).sqrt().max(1.0);
        *px = a / norm;
        *py = b / norm;
    };
    let (px_in, px_last) = pxr.split_at_mut(w - 1);
    let (py_in, py_last) = pyr.split_at_mut(w - 1);
    match below {
        Some(bb) => {
            for ((((px, py), &b0), &b1), &c0) in px_in
                .iter_mut()
                .zip(py_in.iter_mut())
                .zip(&br[..w - 1])
                .zip(&br[1..])
                .zip(&bb[..w - 1])
            {
                project(px, py, b1 - b0, c0 - b0);
            }
            project(&mut px_last[0], &mut py_last[0], 0.0, bb[w - 1] - br[w - 1]);
        }
        None => {
            for (((px, py), &b0), &b1) in px_in
                .iter_mut()
                .zip(py_in.iter_mut())
                .zip(&br[..w - 1])
                .zip(&br[1..])
            {
                project(px, py, b1 - b0, 0.0);
            }
            project(&mut px_last[0], &mut py_last[0], 0.0, 0.0);
        }
    }
}
}

/// The primal step of [`rof_weighted`] at one iteration's step sizes ([`primal_row`]).
#[derive(Clone, Copy)]
struct PrimalStep {
    tau: f32,
    lambda: f32,
    theta: f32,
}

crate::avx2_kernel! {
    /// dₙ₊₁ = (dₙ + τ div p + (τc/λ) u) / (1 + τc/λ) and d̄ = dₙ₊₁ + θ(dₙ₊₁ − dₙ) over one
    /// row, with div p = ∂ₓ⁻pₓ + ∂ᵧ⁻pᵧ by backward differences (pₓ of column −1 and `above`
    /// of row −1 are zero). Returns max |dₙ₊₁ − dₙ| over the row. Eight lanes of running
    /// maxima keep the loop vectorisable.
    #[allow(clippy::too_many_arguments)]
    fn primal_row(
        step: PrimalStep,
        dr: &mut [f32],
        br: &mut [f32],
        pxr: &[f32],
        pyr: &[f32],
        above: &[f32],
        ur: &[f32],
        cr: &[f32],
    ) -> f32 {
        let PrimalStep { tau, lambda, theta } = step;
        let update = |d: &mut f32, b: &mut f32, div: f32, u: f32, c: f32| -> f32 {
            let k = tau * c / lambda;
            let v = (*d + tau * div + k * u) / (1.0 + k);
            let change = (v - *d).abs();
            *b = v + theta * (v - *d);
            *d = v;
            change
        };
        let w = dr.len();
        let mut change = update(
            &mut dr[0],
            &mut br[0],
            pxr[0] + (pyr[0] - above[0]),
            ur[0],
            cr[0],
        );
        // Columns 1.. in blocks of eight, each slice of a block cut to length 8 so the inner
        // loop has no bounds checks and vectorises; then the remainder.
        let (dr, br) = (&mut dr[1..], &mut br[1..]);
        let (p1, p0, q1, q0) = (&pxr[1..], &pxr[..w - 1], &pyr[1..], &above[1..]);
        let (ur, cr) = (&ur[1..], &cr[1..]);
        let blocks = (w - 1) / 8 * 8;
        let mut lanes = [0f32; 8];
        for s in (0..blocks).step_by(8) {
            let e = s + 8;
            let (d8, b8) = (&mut dr[s..e], &mut br[s..e]);
            let (p1, p0, q1, q0) = (&p1[s..e], &p0[s..e], &q1[s..e], &q0[s..e]);
            let (u8, c8) = (&ur[s..e], &cr[s..e]);
            for l in 0..8 {
                let div = (p1[l] - p0[l]) + (q1[l] - q0[l]);
                lanes[l] = lanes[l].max(update(&mut d8[l], &mut b8[l], div, u8[l], c8[l]));
            }
        }
        for l in lanes {
            change = change.max(l);
        }
        for i in blocks..w - 1 {
            let div = (p1[i] - p0[i]) + (q1[i] - q0[i]);
            change = change.max(update(&mut dr[i], &mut br[i], div, ur[i], cr[i]));
        }
        change
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn noisy_steps(w: usize, h: usize) -> Plane {
        let mut rng = crate::test_rng::Lcg(12345);
        Plane::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| {
                    let noise = (rng.next() - 0.5) * 2.0;
                    let base = if (i % w) < w / 2 { 3.0 } else { 8.0 };
                    base + noise
                })
                .collect(),
        )
    }

    #[test]
    fn energy_never_increases() {
        let u = noisy_steps(48, 32);
        for &(lambda, tau) in &[(0.171f32, 0.25f32), (1.0, 0.25), (3.0, 0.125)] {
            let params = RofParams {
                lambda,
                tau,
                tolerance: 0.0,
                max_iterations: 300,
            };
            let mut prev = rof_energy(&u, &u, lambda);
            rof_chambolle_with(&u, &params, |it, d| {
                let e = rof_energy(d, &u, lambda);
                assert!(
                    e <= prev * (1.0 + 1e-6) + 1e-6,
                    "λ {lambda} τ {tau}: iteration {it}: {e} > {prev}"
                );
                prev = e;
            });
            assert!(
                prev < rof_energy(&u, &u, lambda),
                "energy must drop below the data's"
            );
        }
    }

    #[test]
    fn the_duality_gap_certifies_convergence() {
        let u = noisy_steps(48, 32);
        let lambda = 0.5;
        let (reference, _) = rof_chambolle(
            &u,
            &RofParams {
                lambda,
                tau: 0.25,
                tolerance: 0.0,
                max_iterations: 20_000,
            },
        );
        let (d, rep) = rof_chambolle(
            &u,
            &RofParams {
                lambda,
                tau: 0.25,
                tolerance: 1e-3,
                max_iterations: 20_000,
            },
        );
        assert!(rep.converged && rep.gap >= 0.0 && rep.gap < 1e-3, "{rep:?}");
        let worst = d
            .data
            .iter()
            .zip(&reference.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(
            worst < 0.05,
            "stopped {worst} steps from the minimiser after {} iterations",
            rep.iterations
        );
        let e = rof_energy(&d, &u, lambda);
        let e_ref = rof_energy(&reference, &u, lambda);
        assert!(e - e_ref <= 1e-3 * (48.0 * 32.0), "{e} vs {e_ref}");
    }

    /// The per-pixel-branching form of [`rof_weighted`] that the row kernels replaced.
    fn rof_weighted_plain(u: &Plane, weights: &[f32], params: &RofParams) -> (Plane, RofReport) {
        let (w, h) = (u.width, u.height);
        let n = w * h;
        assert_eq!(weights.len(), n, "one weight per pixel");
        let lambda = params.lambda;
        let mut report = RofReport {
            iterations: 0,
            last_change: 0.0,
            gap: 0.0,
            converged: false,
            weighted: true,
        };
        let mut d = u.clone();
        if lambda <= 0.0 || n == 0 {
            report.converged = true;
            return (d, report);
        }
        let (mut sigma, mut tau) = (1.0 / 8f32.sqrt(), 1.0 / 8f32.sqrt());
        // With every weight positive the fidelity is γ-strongly convex, γ = min cᵢ / λ, and the
        // accelerated variant (algorithm 2: θ = 1/√(1 + 2γτ), τ ← θτ, σ ← σ/θ) converges as
        // O(1/N²); with a zero weight γ = 0 and it is algorithm 1.
        let gamma = weights
            .iter()
            .copied()
            .fold(f32::INFINITY, f32::min)
            .max(0.0)
            / lambda;
        let mut bar = d.data.clone();
        let mut px = vec![0f32; n];
        let mut py = vec![0f32; n];
        let mut window_change = 0f32;
        for it in 1..=params.max_iterations {
            // Dual ascent on p with the forward-difference gradient of d̄, then projection.
            px.par_chunks_mut(w)
                .zip(py.par_chunks_mut(w))
                .enumerate()
                .for_each(|(y, (pxr, pyr))| {
                    let br = &bar[y * w..(y + 1) * w];
                    let bb = (y + 1 < h).then(|| &bar[(y + 1) * w..(y + 2) * w]);
                    for x in 0..w {
                        let gx = if x + 1 < w { br[x + 1] - br[x] } else { 0.0 };
                        let gy = bb.map_or(0.0, |b| b[x] - br[x]);
                        let (a, b) = (pxr[x] + sigma * gx, pyr[x] + sigma * gy);
                        let norm = (a * a + b * b).sqrt().max(1.0);
                        pxr[x] = a / norm;
                        pyr[x] = b / norm;
                    }
                });
            // Primal descent with the divergence (the negative adjoint), prox of the weighted
            // fidelity, over-relaxation.
            let theta = 1.0 / (1.0 + 2.0 * gamma * tau).sqrt();
            let change = d
                .data
                .par_chunks_mut(w)
                .zip(bar.par_chunks_mut(w))
                .enumerate()
                .map(|(y, (dr, br))| {
                    let pxr = &px[y * w..(y + 1) * w];
                    let pyr = &py[y * w..(y + 1) * w];
                    let pya = (y > 0).then(|| &py[(y - 1) * w..y * w]);
                    let ur = &u.data[y * w..(y + 1) * w];
                    let cr = &weights[y * w..(y + 1) * w];
                    let mut change = 0f32;
                    for x in 0..w {
                        let k = tau * cr[x] / lambda;
                        let div = divergence_at(pxr, pyr, pya, x, y, w, h);
                        let v = (dr[x] + tau * div + k * ur[x]) / (1.0 + k);
                        change = change.max((v - dr[x]).abs());
                        br[x] = v + theta * (v - dr[x]);
                        dr[x] = v;
                    }
                    change
                })
                .reduce(|| 0f32, f32::max);
            tau *= theta;
            sigma /= theta;
            report.iterations = it;
            report.last_change = change;
            window_change = window_change.max(change);
            if it % 10 == 0 {
                report.gap = window_change as f64;
                if window_change < params.tolerance {
                    report.converged = true;
                    break;
                }
                window_change = 0.0;
            }
        }
        (d, report)
    }

    #[test]
    fn fast_weighted_rof_equals_the_plain_one() {
        let mut rng = crate::test_rng::Lcg(99);
        let mut next = || rng.next();
        // Frames of one band of the sweep and of several (32 rows a band), a last band of
        // one row, bands of one column.
        for &(w, h) in &[
            (37, 23),
            (1, 9),
            (9, 1),
            (2, 2),
            (64, 3),
            (29, 97),
            (17, 65),
            (1, 70),
            (41, 32),
            (23, 33),
        ] {
            let u = Plane::from_vec(w, h, (0..w * h).map(|_| 20.0 * next()).collect());
            // Some zero weights (free pixels): the unaccelerated branch.
            let c: Vec<f32> = (0..w * h)
                .map(|_| {
                    let r = next();
                    if r < 0.2 {
                        0.0
                    } else {
                        4.0 * r
                    }
                })
                .collect();
            let positive: Vec<f32> = c.iter().map(|&v| v.max(0.25)).collect();
            for weights in [&c, &positive] {
                let params = RofParams {
                    lambda: 0.7,
                    tau: 0.25,
                    tolerance: 1e-4,
                    max_iterations: 300,
                };
                let (a, ra) = rof_weighted(&u, weights, &params);
                let (b, rb) = rof_weighted_plain(&u, weights, &params);
                assert_eq!(ra.iterations, rb.iterations, "{w}x{h}");
                for (i, (x, y)) in a.data.iter().zip(&b.data).enumerate() {
                    assert!(
                        (x - y).abs() <= 1e-5 * (1.0 + y.abs()),
                        "{w}x{h} at {i}: {x} vs {y}"
                    );
                }
            }
        }
    }

    #[test]
    fn avx2_rows_give_the_baseline_bits() {
        let mut rng = crate::test_rng::Lcg(5);
        let (w, h) = (53, 21);
        let u = Plane::from_vec(w, h, (0..w * h).map(|_| 20.0 * rng.next()).collect());
        let c: Vec<f32> = (0..w * h).map(|_| 0.25 + rng.next()).collect();
        let params = RofParams {
            lambda: 0.7,
            tau: 0.25,
            tolerance: 1e-4,
            max_iterations: 200,
        };
        let (a, ra) = rof_weighted(&u, &c, &params);
        let (b, rb) = crate::simd::plain(|| rof_weighted(&u, &c, &params));
        assert_eq!(ra, rb);
        assert!(ra.iterations > 20, "{ra:?}");
        assert!(a
            .data
            .iter()
            .zip(&b.data)
            .all(|(x, y)| x.to_bits() == y.to_bits()));
    }

    #[test]
    fn weighted_rof_with_unit_weights_is_rof() {
        let u = noisy_steps(48, 32);
        let params = RofParams {
            lambda: 0.5,
            tau: 0.25,
            tolerance: 1e-5,
            max_iterations: 4000,
        };
        let (a, _) = rof_chambolle(&u, &params);
        let (b, rep) = rof_weighted(&u, &vec![1.0; u.len()], &params);
        let worst = a
            .data
            .iter()
            .zip(&b.data)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        assert!(
            worst < 0.02,
            "Chambolle and Chambolle–Pock differ by {worst} ({rep:?})"
        );
        let (ea, eb) = (rof_energy(&a, &u, 0.5), rof_energy(&b, &u, 0.5));
        assert!((ea - eb).abs() < 1e-3 * ea, "energies {ea} vs {eb}");
    }

    #[test]
    fn weighted_rof_minimises_the_weighted_energy_and_fills_free_pixels() {
        // A two-level image whose right half is corrupted but weighted 0 there: the
        // solution ignores the corruption, and beats the unweighted ROF on the weighted energy.
        let (w, h) = (40, 30);
        let truth = Plane::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| if i / w < 15 { 2.0 } else { 6.0 })
                .collect(),
        );
        let mut u = truth.clone();
        let mut c = vec![1f32; w * h];
        for y in 0..h {
            for x in 30..w {
                u.data[y * w + x] = if (x + y) % 2 == 0 { 20.0 } else { -10.0 };
                c[y * w + x] = 0.0;
            }
        }
        let params = RofParams {
            lambda: 0.2,
            tau: 0.25,
            tolerance: 1e-5,
            max_iterations: 5000,
        };
        let (d, rep) = rof_weighted(&u, &c, &params);
        assert!(rep.converged, "{rep:?}");
        for y in 0..h {
            for x in 30..w {
                let (e, t) = (d.data[y * w + x], truth.data[y * w + x]);
                assert!((e - t).abs() < 0.1, "({x}, {y}): {e} vs {t}");
            }
        }
        let (plain, _) = rof_chambolle(&u, &params);
        let (ew, ep) = (
            weighted_rof_energy(&d, &u, &c, 0.2),
            weighted_rof_energy(&plain, &u, &c, 0.2),
        );
        assert!(ew <= ep + 1e-6, "weighted solution {ew} vs unweighted {ep}");
        assert!(ew <= weighted_rof_energy(&u, &u, &c, 0.2));
    }

    #[test]
    fn a_constant_image_stays_constant() {
        let u = Plane::new(20, 10, 7.25);
        let (d, rep) = rof_chambolle(
            &u,
            &RofParams {
                lambda: 2.0,
                tau: 0.25,
                tolerance: 1e-6,
                max_iterations: 100,
            },
        );
        assert!(rep.converged);
        assert!(d.data.iter().all(|&v| v == 7.25));
    }

    #[test]
    fn thesis_lambda() {
        let w: Vec<f32> = (1..=10).map(|a| 1.0 / a as f32).collect();
        let p = RofParams::thesis(1.0, &w);
        assert!((p.lambda - 1.0 / (2.0 * 2.928_968)).abs() < 1e-5);
        assert_eq!(p.tau, 0.25);
    }

    #[test]
    fn denoising_reduces_error_and_keeps_the_edge() {
        let u = noisy_steps(64, 32);
        let (d, rep) = rof_chambolle(
            &u,
            &RofParams {
                lambda: 2.0,
                tau: 0.25,
                tolerance: 1e-4,
                max_iterations: 5000,
            },
        );
        assert!(rep.converged, "{rep:?}");
        let err = |p: &Plane| -> f64 {
            p.data
                .iter()
                .enumerate()
                .map(|(i, &v)| {
                    let t = if (i % 64) < 32 { 3.0 } else { 8.0 };
                    ((v - t) as f64).powi(2)
                })
                .sum::<f64>()
        };
        assert!(err(&d) < 0.3 * err(&u), "{} vs {}", err(&d), err(&u));
        // The step between columns 31 and 32 survives (ROF loses 2λ/width-ish contrast only).
        let left: f32 = (0..32).map(|y| d.at(30, y)).sum::<f32>() / 32.0;
        let right: f32 = (0..32).map(|y| d.at(33, y)).sum::<f32>() / 32.0;
        assert!(right - left > 4.0, "{left} {right}");
    }
}
