//! Laplace (harmonic) inpainting (thesis §2.4.2, §3.2.6; docs/design.md#thesis-inpainting):
//! on the unreliable set D solve Δu = 0 with u = f on ∂D, using the 5-point Laplacian with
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
    /// Conjugate-gradient iterations, at most.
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
    /// Pixels filled (the Laplace fill's unknowns; the edge-aware fill's pixels of no
    /// confidence).
    pub unknowns: usize,
    /// Conjugate-gradient iterations (the edge-aware fill's: on the full-size level).
    pub iterations: usize,
    /// The residual's norm over the right-hand side's when the solver stopped.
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
    /// Conjugate-gradient iterations per level, at most.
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
const COARSEST_WIDTH: usize = 64;

/// Confidence-weighted, edge-aware fill (docs/design.md#fill): minimises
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
        .into_par_iter()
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
    let (wr, wd) = guide_links(&guide_f32, w, params);
    let (x, iterations, rel) = solve_level(&f.data, confidence, &wr, &wd, w, h, params, true);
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

/// The fill's link weights α·exp(−‖I_i − I_j‖² / (3σ²)) to the right (`wr`) and lower
/// (`wd`) neighbour of each pixel of the guide (0 past the grid's edge).
fn guide_links(guide: &[[f32; 3]], w: usize, params: &EdgeAwareParams) -> (Vec<f32>, Vec<f32>) {
    let n = guide.len();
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
    (wr, wd)
}

/// One 2×-coarser level of the fill's problem, each 2×2 block one unknown: its data weight
/// the block's summed confidence and its value their weighted mean (so the data term keeps
/// its strength per unit area), each link the mean of the two fine links that cross between
/// the blocks (so the smoothness term keeps its strength per unit length, and an image edge
/// the fine links stop at still stops the coarse ones). Returns (f, c, wr, wd).
fn coarsen(f: &[f32], conf: &[f32], wr: &[f32], wd: &[f32], w: usize, h: usize) -> [Vec<f32>; 4] {
    let (cw, ch) = (w / 2, h / 2);
    let mut out = [
        vec![0f32; cw * ch],
        vec![0f32; cw * ch],
        vec![0f32; cw * ch],
        vec![0f32; cw * ch],
    ];
    let [cf, cc, cr, cd] = &mut out;
    for y in 0..ch {
        for x in 0..cw {
            let (a, b) = (2 * y * w + 2 * x, (2 * y + 1) * w + 2 * x);
            let idx = [a, a + 1, b, b + 1];
            let c: f32 = idx.iter().map(|&i| conf[i]).sum();
            let o = y * cw + x;
            cf[o] = if c > 0.0 {
                idx.iter().map(|&i| conf[i] * f[i]).sum::<f32>() / c
            } else {
                idx.iter().map(|&i| f[i]).sum::<f32>() / 4.0
            };
            cc[o] = c;
            if x + 1 < cw {
                cr[o] = 0.5 * (wr[a + 1] + wr[b + 1]);
            }
            if y + 1 < ch {
                cd[o] = 0.5 * (wd[b] + wd[b + 1]);
            }
        }
    }
    out
}

/// One level of the solve of (diag(c) + L) u = c f, L the graph Laplacian of the links `wr`,
/// `wd`; with `multilevel` it starts from the 2×-coarser level's solution (the tests compare
/// that against the plain one-level solve). Returns (u, iterations, relative residual).
#[allow(clippy::too_many_arguments)]
fn solve_level(
    f: &[f32],
    conf: &[f32],
    wr: &[f32],
    wd: &[f32],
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
        let [cf, cc, cr, cd] = coarsen(f, conf, wr, wd, w, h);
        let (coarse, _, _) = solve_level(&cf, &cc, &cr, &cd, cw, ch, params, true);
        (0..n)
            .into_par_iter()
            .map(|i| coarse[((i / w) / 2).min(ch - 1) * cw + ((i % w) / 2).min(cw - 1)])
            .collect()
    } else {
        (0..n)
            .into_par_iter()
            .map(|i| if conf[i] > 0.0 { f[i] } else { mean })
            .collect()
    };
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
    let b: Vec<f32> = (0..n).into_par_iter().map(|i| conf[i] * f[i]).collect();
    let ops = Operator {
        w,
        h,
        diag: &diag,
        wr,
        wd,
    };
    let mut r = vec![0f32; n];
    r.par_chunks_mut(w)
        .enumerate()
        .for_each_init(RowScratch::default, |s, (row, out)| {
            ops.apply_row(row, |i| &x[i * w..(i + 1) * w], s, out);
        });
    r.par_iter_mut().zip(&b).for_each(|(r, &b)| *r = b - *r);
    let dot = |a: &[f32], b: &[f32]| -> f64 {
        a.par_chunks(CHUNK)
            .zip(b.par_chunks(CHUNK))
            .map(|(a, b)| dot_f64(a, b))
            .sum()
    };
    let b_norm = dot(&b, &b).sqrt().max(1e-30);
    let inv_diag: Vec<f32> = diag
        .par_iter()
        .map(|&d| if d > 0.0 { 1.0 / d } else { 1.0 })
        .collect();
    let mut z: Vec<f32> = r.par_iter().zip(&inv_diag).map(|(&r, &d)| r * d).collect();
    let mut rz = dot(&r, &z);
    let mut rel = dot(&r, &r).sqrt() / b_norm;
    // Jacobi-preconditioned CG in two fused passes an iteration: (1) the new search direction
    // p = z + β p_old, formed row by row on the fly, with A p and p·A p; (2) the x, r and z
    // updates with r·r and r·z. p ping-pongs between two buffers, since (1) reads p_old at
    // the neighbouring rows.
    let (mut p, mut p_old) = (vec![0f32; n], vec![0f32; n]);
    let mut beta = 0f32;
    let mut ap = vec![0f32; n];
    let mut iterations = 0;
    while rel > params.tolerance && iterations < params.max_iterations {
        std::mem::swap(&mut p, &mut p_old);
        let (zs, po) = (&z[..], &p_old[..]);
        let pap: f64 = ap
            .par_chunks_mut(w)
            .zip(p.par_chunks_mut(w))
            .enumerate()
            .map_init(
                || (RowScratch::default(), Vec::new()),
                |(s, tmp): &mut (RowScratch, Vec<f32>), (row, (ap_row, p_row))| {
                    // Row `i` of the new direction, into `tmp`.
                    let dir = |i: usize, tmp: &mut Vec<f32>| {
                        let (z, q) = (&zs[i * w..(i + 1) * w], &po[i * w..(i + 1) * w]);
                        tmp.clear();
                        tmp.extend(z.iter().zip(q).map(|(&z, &q)| z + beta * q));
                    };
                    ops.apply_row_with(row, dir, s, tmp, ap_row);
                    p_row.copy_from_slice(&s.mid);
                    dot_f64(&s.mid, ap_row)
                },
            )
            .sum();
        if !(pap > 0.0) {
            break;
        }
        let step = (rz / pap) as f32;
        let (rr, rz_new) = x
            .par_chunks_mut(CHUNK)
            .zip(r.par_chunks_mut(CHUNK))
            .zip(z.par_chunks_mut(CHUNK))
            .zip(p.par_chunks(CHUNK))
            .zip(ap.par_chunks(CHUNK))
            .zip(inv_diag.par_chunks(CHUNK))
            .map(|(((((x, r), z), p), ap), d)| cg_update(step, x, r, z, p, ap, d))
            .reduce(|| (0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
        iterations += 1;
        rel = rr.sqrt() / b_norm;
        beta = (rz_new / rz) as f32;
        rz = rz_new;
    }
    (x, iterations, rel)
}

crate::avx2_kernel! {
    /// One chunk of CG's second pass: x += step·p, r −= step·Ap, z = r / diag; returns
    /// (r·r, r·z).
    fn cg_update(
        step: f32,
        x: &mut [f32],
        r: &mut [f32],
        z: &mut [f32],
        p: &[f32],
        ap: &[f32],
        inv_diag: &[f32],
    ) -> (f64, f64) {
        let n = x.len();
        let (r, z, p, ap, inv_diag) = (&mut r[..n], &mut z[..n], &p[..n], &ap[..n], &inv_diag[..n]);
        for j in 0..n {
            x[j] += step * p[j];
            r[j] -= step * ap[j];
            z[j] = r[j] * inv_diag[j];
        }
        (dot_f64(r, r), dot_f64(r, z))
    }
}

/// Elements per task of the elementwise CG passes.
const CHUNK: usize = 4096;

crate::avx2_kernel! {
/// Σ a·b in f64, over eight lanes (so it vectorises; the lanes are summed at the end).
fn dot_f64(a: &[f32], b: &[f32]) -> f64 {
    const L: usize = 8;
    let mut acc = [0f64; L];
    let (ca, cb) = (a.chunks_exact(L), b.chunks_exact(L));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for j in 0..L {
            acc[j] += x[j] as f64 * y[j] as f64;
        }
    }
    let tail: f64 = ra.iter().zip(rb).map(|(&x, &y)| x as f64 * y as f64).sum();
    acc.iter().sum::<f64>() + tail
}
}

/// The fill's operator diag(c) + α L_w: the diagonal, and the link weights to the right
/// (`wr`) and below (`wd`) neighbours, row-major on a `w`×`h` grid.
struct Operator<'a> {
    w: usize,
    h: usize,
    diag: &'a [f32],
    wr: &'a [f32],
    wd: &'a [f32],
}

/// Rows of the vector an [`Operator`] row reads: the one above, its own, the one below.
#[derive(Default)]
struct RowScratch {
    up: Vec<f32>,
    mid: Vec<f32>,
    down: Vec<f32>,
}

impl Operator<'_> {
    /// Row `row` of A·v into `out`, where `v_row(i)` is row i of v.
    fn apply_row<'v>(
        &self,
        row: usize,
        v_row: impl Fn(usize) -> &'v [f32],
        s: &mut RowScratch,
        out: &mut [f32],
    ) {
        let mut tmp = Vec::new();
        self.apply_row_with(
            row,
            |i, t: &mut Vec<f32>| {
                t.clear();
                t.extend_from_slice(v_row(i));
            },
            s,
            &mut tmp,
            out,
        );
    }

    /// Row `row` of A·v into `out`, where `fill(i, buf)` writes row i of v into `buf`; the
    /// row itself is left in `s.mid`. Whole rows at a time, so the arithmetic vectorises.
    fn apply_row_with(
        &self,
        row: usize,
        fill: impl Fn(usize, &mut Vec<f32>),
        s: &mut RowScratch,
        tmp: &mut Vec<f32>,
        out: &mut [f32],
    ) {
        apply_row_with(self, row, fill, s, tmp, out)
    }
}

crate::avx2_kernel! {
    /// [`Operator::apply_row_with`].
    fn apply_row_with[F: Fn(usize, &mut Vec<f32>)](
        op: &Operator<'_>,
        row: usize,
        fill: F,
        s: &mut RowScratch,
        tmp: &mut Vec<f32>,
        out: &mut [f32],
    ) {
        let (w, h) = (op.w, op.h);
        let o = row * w;
        fill(row, &mut s.mid);
        let (diag, wr) = (&op.diag[o..o + w], &op.wr[o..o + w]);
        let mid = &s.mid[..w];
        // The diagonal and the row's own links.
        for c in 0..w {
            out[c] = diag[c] * mid[c];
        }
        for ((o, &wt), &v) in out[..w - 1].iter_mut().zip(wr).zip(&mid[1..]) {
            *o -= wt * v;
        }
        for ((o, &wt), &v) in out[1..].iter_mut().zip(wr).zip(mid) {
            *o -= wt * v;
        }
        // The links to the rows above and below.
        if row > 0 {
            fill(row - 1, tmp);
            std::mem::swap(&mut s.up, tmp);
            let wu = &op.wd[o - w..o];
            for ((o, &u), &wt) in out.iter_mut().zip(&s.up[..w]).zip(wu) {
                *o -= wt * u;
            }
        }
        if row + 1 < h {
            fill(row + 1, tmp);
            std::mem::swap(&mut s.down, tmp);
            let wd = &op.wd[o..o + w];
            for ((o, &d), &wt) in out.iter_mut().zip(&s.down[..w]).zip(wd) {
                *o -= wt * d;
            }
        }
    }
}

#[cfg(test)]
mod edge_aware_tests {
    use super::*;
    use crate::image::RgbImage;

    #[test]
    fn row_operator_equals_the_plain_five_point_sum() {
        let mut rng = crate::test_rng::Lcg(5);
        let mut rnd = || rng.next();
        for &(w, h) in &[(1usize, 1usize), (1, 5), (6, 1), (9, 7), (33, 4)] {
            let n = w * h;
            let diag: Vec<f32> = (0..n).map(|_| 1.0 + rnd()).collect();
            let wr: Vec<f32> = (0..n)
                .map(|i| if i % w + 1 < w { rnd() } else { 0.0 })
                .collect();
            let wd: Vec<f32> = (0..n)
                .map(|i| if i + w < n { rnd() } else { 0.0 })
                .collect();
            let v: Vec<f32> = (0..n).map(|_| rnd() - 0.5).collect();
            let ops = Operator {
                w,
                h,
                diag: &diag,
                wr: &wr,
                wd: &wd,
            };
            let mut s = RowScratch::default();
            for row in 0..h {
                let mut out = vec![0f32; w];
                ops.apply_row(row, |i| &v[i * w..(i + 1) * w], &mut s, &mut out);
                for (col, &o) in out.iter().enumerate() {
                    let i = row * w + col;
                    let mut e = diag[i] as f64 * v[i] as f64;
                    if col + 1 < w {
                        e -= wr[i] as f64 * v[i + 1] as f64;
                    }
                    if col > 0 {
                        e -= wr[i - 1] as f64 * v[i - 1] as f64;
                    }
                    if row + 1 < h {
                        e -= wd[i] as f64 * v[i + w] as f64;
                    }
                    if row > 0 {
                        e -= wd[i - w] as f64 * v[i - w] as f64;
                    }
                    assert!(
                        (o as f64 - e).abs() < 1e-5,
                        "{w}x{h} ({col}, {row}): {o} vs {e}"
                    );
                }
            }
        }
    }

    #[test]
    fn lane_dot_equals_the_plain_sum() {
        let mut rng = crate::test_rng::Lcg(9);
        for n in [0usize, 1, 7, 8, 9, 100] {
            let a: Vec<f32> = (0..n).map(|_| rng.next() - 0.5).collect();
            let b: Vec<f32> = (0..n).map(|_| rng.next() - 0.5).collect();
            let plain: f64 = a.iter().zip(&b).map(|(&x, &y)| x as f64 * y as f64).sum();
            assert!((dot_f64(&a, &b) - plain).abs() < 1e-12);
        }
    }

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

    /// The operator rows, dot products and updates compiled for AVX2 give the baseline's
    /// bits (both in one thread: the parallel sums' grouping follows the thread count).
    #[test]
    fn avx2_kernels_give_the_baseline_bits() {
        let (w, h) = (300, 37);
        let f = Plane::from_vec(
            w,
            h,
            (0..w * h)
                .map(|i| ((i % w) as f32 / 30.0).sin() * 3.0 + 5.0)
                .collect(),
        );
        let mut guide = RgbImage::new(w, h);
        for i in 0..w * h {
            let v = if (i % w) < 150 { 60 } else { 190 } + (i % 7) as u8;
            guide.data[3 * i..3 * i + 3].copy_from_slice(&[v, v / 2, v]);
        }
        let conf: Vec<f32> = (0..w * h)
            .map(|i| {
                if (i % w) % 50 < 30 {
                    0.5 + (i % 3) as f32
                } else {
                    0.0
                }
            })
            .collect();
        let params = EdgeAwareParams::default();
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let (fast, rf) = one.install(|| edge_aware_fill(&f, &conf, &guide, &params));
        let (plain, rp) = crate::simd::plain(|| edge_aware_fill(&f, &conf, &guide, &params));
        assert_eq!(rf, rp);
        assert!(rf.iterations > 5, "{rf:?}");
        let bits = |p: &Plane| {
            p.data
                .iter()
                .map(|&v| crate::simd::value_bits(v))
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&fast), bits(&plain));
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
        let (wr, wd) = super::guide_links(&g, w, &params);
        let (single, _, _) = super::solve_level(&f.data, &conf, &wr, &wd, w, h, &params, false);
        let worst = multi
            .data
            .iter()
            .zip(&single)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(worst < 2e-3, "{worst}");
    }

    #[test]
    fn a_coarse_level_keeps_the_data_per_area_and_the_links_per_length() {
        // 4×4 grid: confidence 0.5 everywhere, values 1..16, links 0.3 right and 0.7 down,
        // except the right links crossing between columns 1 and 2 of row 0 (cut: 0) .
        let (w, h) = (4, 4);
        let f: Vec<f32> = (1..=16).map(|v| v as f32).collect();
        let conf = vec![0.5f32; 16];
        let wr: Vec<f32> = (0..16)
            .map(|i| match (i % w, i / w) {
                (3, _) => 0.0,
                (1, 0) => 0.0,
                _ => 0.3,
            })
            .collect();
        let wd: Vec<f32> = (0..16).map(|i| if i / w < 3 { 0.7 } else { 0.0 }).collect();
        let [cf, cc, cr, cd] = super::coarsen(&f, &conf, &wr, &wd, w, h);
        // Block (0,0) holds 1, 2, 5, 6; block (1,0) 3, 4, 7, 8.
        assert_eq!(cf, vec![3.5, 5.5, 11.5, 13.5]);
        assert_eq!(cc, vec![2.0; 4]);
        // Between blocks (0,0) and (1,0): fine links (1,0) = 0 and (1,1) = 0.3.
        assert_eq!(cr, vec![0.15, 0.0, 0.3, 0.0]);
        assert_eq!(cd, vec![0.7, 0.7, 0.0, 0.0]);
    }

    #[test]
    fn the_coarse_start_leaves_the_full_level_less_to_do() {
        // A 512×256 grid known on 40-px squares every 128 px (faint at their rims), with an
        // image edge: the full level from the coarse levels' solution against from the plain
        // start.
        let (w, h) = (512, 256);
        let f: Vec<f32> = (0..w * h)
            .map(|i| ((i % w) as f32 / 40.0).cos() * 4.0 + (i / w) as f32 / 50.0)
            .collect();
        let conf: Vec<f32> = (0..w * h)
            .map(|i| match ((i % w) % 128, (i / w) % 128) {
                (4..=35, 4..=35) => 1.0,
                (0..=39, 0..=39) => 1e-4,
                _ => 0.0,
            })
            .collect();
        let g: Vec<[f32; 3]> = (0..w * h)
            .map(|i| [if i % w < 200 { 40.0 } else { 200.0 }; 3])
            .collect();
        let params = EdgeAwareParams::default();
        let (wr, wd) = super::guide_links(&g, w, &params);
        let (_, multi, _) = super::solve_level(&f, &conf, &wr, &wd, w, h, &params, true);
        let (_, single, _) = super::solve_level(&f, &conf, &wr, &wd, w, h, &params, false);
        // 241 against 744 when written.
        assert!(2 * multi < single, "{multi} against {single}");
    }
}
