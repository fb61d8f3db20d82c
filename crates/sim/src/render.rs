//! Rendering one frame (k, a) of the bracketing from a [`Scene`]: thin-lens defocus with a
//! disc (pillbox) PSF, layered occlusion compositing, focus breathing, exposure gain,
//! sensor noise and 8-bit quantisation.
//!
//! Defocus: a pixel at depth z, lens focused at s_k, f-number N_a, has the blur-circle
//! diameter `optics::blur_diameter_px` (pixels of the output frame; it is divided by the
//! breathing magnification m_k because the blur is rendered in the reference geometry and
//! then magnified). The sharp image is taken as the continuous, bilinearly interpolated
//! function of its pixels, so the discrete PSF is disc(D) ⊛ tent sampled at the pixel
//! offsets, tent(x, y) = max(0, 1 − |x|)·max(0, 1 − |y|): w(i, j) = ∫ disc_D(p) tent(i − p_x)
//! tent(j − p_y) dp / area ([`DiscKernel`], exact to quadrature precision). It is the delta
//! at D = 0 and varies continuously and monotonically with D (the (±1, 0) weights grow as
//! D/(3π) for small D), so a pixel's focus curve has no flat top; its second moment is
//! D²/8 + 2·E[φ(p_x)] with φ(t) = frac(t)(1 − frac(t)), → D²/8 + 1/3 once D ≳ 2 px. Each row
//! is a flat interior (one prefix-sum run) plus a few edge taps on each side, so a row
//! costs O(1 + edge taps) per pixel, not O(D). Weights sum to 1.
//!
//! Occlusion: depth is quantised into layers uniform in dioptres, fine enough that the blur
//! diameter at the widest aperture changes by ≤ 0.1 px between neighbours. Layers are
//! composited far → near with "over": layer j's alpha is the blur of the CUMULATIVE mask
//! M_j (pixels at layer j or nearer), so adjacent layers of one surface leave no seam, and
//! its colour is the normalised blur of the sharp image over W_j (pixels from layer j to
//! [`CONTINUITY_PX`] px of blur nearer), so a much nearer occluder does not bleed into the
//! blurred background behind it: res ← α·ĉ + (1 − α)·res with α = K_j∗M_j,
//! ĉ = (K_j∗(C·W_j) + ε K_j∗(C·M_j)) / (K_j∗W_j + ε α). Where W_j = M_j over the disc this is
//! exactly res ← K_j∗(C·M_j) + (1 − K_j∗M_j)·res.
//!
//! The fast path works in 32×32 tiles and composites only the layers present in the tile
//! dilated by the largest kernel reach; [`render_region_reference`] is the plain full-region
//! version with dense 2D kernels that the tests hold it to.
//!
//! Units: pixels for sizes and blur, metres for depth, [0, 1] for intensities.

use dualbracket_core::{optics, RgbImage};

use crate::camera::SimConfig;
use crate::error::SimError;
use crate::rng::{hash, Rng};
use crate::scene::{to_u8, Geometry, Sample, Scene};

/// Largest change of blur diameter (px, widest aperture) between adjacent depth layers.
pub const LAYER_STEP_PX: f64 = 0.1;
/// Depth window (in px of blur at the widest aperture) treated as one continuous surface
/// when estimating a layer's colour behind nearer pixels.
pub const CONTINUITY_PX: f64 = 1.0;
/// Output tile size of the fast renderer.
pub const TILE: usize = 32;
const EPS: f32 = 1e-3;

/// Rows ±`dy` (dy ≥ 0) of a PSF: weight `wc` on the run [−n, n] (one prefix-sum
/// difference), plus the symmetric edge taps `taps[t0..t1]` of the kernel, each (dx, w)
/// weighing ±dx by w.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KernelRow {
    pub dy: isize,
    pub wc: f32,
    pub n: isize,
    pub t0: usize,
    pub t1: usize,
}

/// The defocus PSF of a disc of diameter D over the bilinearly interpolated sharp image:
/// the discrete weights w(i, j) = ∫ disc_D(p) tent(i − p_x) tent(j − p_y) dp / area, i.e.
/// disc ⊛ tent sampled at the pixel offsets, normalised to sum 1. Stored as horizontal
/// runs (the flat interior of each row) plus explicit edge taps.
#[derive(Clone, Debug, PartialEq)]
pub struct DiscKernel {
    pub diameter_px: f64,
    /// Rows dy = 0, 1, …, reach_y; each row dy > 0 also stands for −dy (the PSF is
    /// symmetric).
    pub rows: Vec<KernelRow>,
    /// Edge taps (dx > 0, weight) of all rows; row r owns `taps[r.t0..r.t1]`.
    pub taps: Vec<(isize, f32)>,
    /// Largest horizontal offset with a non-zero weight.
    pub reach_x: isize,
    /// Largest vertical offset with a non-zero weight.
    pub reach_y: isize,
}

/// Gauss–Legendre nodes and weights on [−1, 1], 8 points.
const GL8: [(f64, f64); 8] = [
    (-0.960_289_856_497_536_3, 0.101_228_536_290_376_3),
    (-0.796_666_477_413_626_7, 0.222_381_034_453_374_5),
    (-0.525_532_409_916_329_0, 0.313_706_645_877_887_3),
    (-0.183_434_642_495_649_8, 0.362_683_783_378_362_0),
    (0.183_434_642_495_649_8, 0.362_683_783_378_362_0),
    (0.525_532_409_916_329_0, 0.313_706_645_877_887_3),
    (0.796_666_477_413_626_7, 0.222_381_034_453_374_5),
    (0.960_289_856_497_536_3, 0.101_228_536_290_376_3),
];

/// ∫_{−∞}^{x} tent.
#[inline]
fn tent_cdf(x: f64) -> f64 {
    if x <= -1.0 {
        0.0
    } else if x <= 0.0 {
        0.5 * (1.0 + x) * (1.0 + x)
    } else if x < 1.0 {
        1.0 - 0.5 * (1.0 - x) * (1.0 - x)
    } else {
        1.0
    }
}

impl DiscKernel {
    /// The delta (D = 0).
    fn delta(diameter_px: f64) -> DiscKernel {
        DiscKernel {
            diameter_px,
            rows: vec![KernelRow {
                dy: 0,
                wc: 1.0,
                n: 0,
                t0: 0,
                t1: 0,
            }],
            taps: Vec::new(),
            reach_x: 0,
            reach_y: 0,
        }
    }

    /// Exact weights (to quadrature precision, ~1e-9): with y = r sin θ the chord half-width
    /// is c = r cos θ and w(i, j) = ∫ tent(j − y) [T(i + c) − T(i − c)] dy / area, T the
    /// tent's integral. The integrand is a low-degree trigonometric polynomial in θ between
    /// its kinks (y integer, c integer), so 8-point Gauss–Legendre per piece is exact for
    /// practical purposes. Cost O(D²) once per kernel.
    pub fn new(diameter_px: f64) -> DiscKernel {
        let r = 0.5 * diameter_px.max(0.0);
        if !(r >= 1e-7) || !r.is_finite() {
            return DiscKernel::delta(diameter_px);
        }
        // Offsets with a non-zero weight: |i|, |j| < r + 1.
        let reach = ((r + 1.0).ceil() as isize - 1).max(0);
        let nc = reach as usize + 1;
        let nr = 2 * reach as usize + 1;
        let mut w = vec![0.0f64; nr * nc];
        // Kinks of the integrand in θ.
        let mut th = vec![-std::f64::consts::FRAC_PI_2, std::f64::consts::FRAC_PI_2];
        let ri = r.ceil() as i64;
        for k in -ri..=ri {
            let y = k as f64;
            if y.abs() < r {
                th.push((y / r).asin());
            }
            if k > 0 && y < r {
                let s = ((r * r - y * y).sqrt() / r).min(1.0).asin();
                th.push(s);
                th.push(-s);
            }
        }
        th.sort_by(f64::total_cmp);
        th.dedup();
        for seg in th.windows(2) {
            let (mid, half) = (0.5 * (seg[0] + seg[1]), 0.5 * (seg[1] - seg[0]));
            if half <= 0.0 {
                continue;
            }
            for &(x, gw) in &GL8 {
                let (s, co) = (mid + half * x).sin_cos();
                let (y, c) = (r * s, r * co.max(0.0));
                let q = half * gw * c; // dy = r cos θ dθ
                let j0 = y.floor() as isize;
                for j in [j0, j0 + 1] {
                    let ty = 1.0 - (j as f64 - y).abs();
                    if ty <= 0.0 || j.abs() > reach {
                        continue;
                    }
                    let row = &mut w[(j + reach) as usize * nc..][..nc];
                    let imax = ((c + 1.0).ceil() as usize).min(nc);
                    for (i, v) in row.iter_mut().enumerate().take(imax) {
                        let i = i as f64;
                        *v += q * ty * (tent_cdf(i + c) - tent_cdf(i - c));
                    }
                }
            }
        }
        // The kernel is symmetric in y: rows dy > 0 stand for ±dy (average out rounding).
        for d in 1..=reach as usize {
            for i in 0..nc {
                let (a, b) = ((reach as usize - d) * nc + i, (reach as usize + d) * nc + i);
                let m = 0.5 * (w[a] + w[b]);
                w[a] = m;
                w[b] = m;
            }
        }
        // Taps below 1e-6 of the total are dropped (a 1e-6 step in D is invisible) and the
        // rest renormalised.
        let raw: f64 = w
            .chunks(nc)
            .map(|row| row[0] + 2.0 * row[1..].iter().sum::<f64>())
            .sum();
        for v in w.iter_mut() {
            if *v < 1e-6 * raw {
                *v = 0.0;
            }
        }
        let total: f64 = w
            .chunks(nc)
            .map(|row| row[0] + 2.0 * row[1..].iter().sum::<f64>())
            .sum();
        let mut rows = Vec::new();
        let mut taps = Vec::new();
        let (mut rx, mut ry) = (0, 0);
        for (jj, row) in w.chunks(nc).enumerate().skip(reach as usize) {
            let dy = jj as isize - reach;
            if row.iter().all(|&v| v <= 0.0) {
                continue;
            }
            // Flat interior: |i| ≤ c_min − 1 sees the whole chord over the row's support.
            let ymax = (dy.abs() + 1) as f64;
            let cmin = (r * r - ymax * ymax).max(0.0).sqrt();
            let n = if cmin >= 1.0 {
                ((cmin - 1.0).floor() as usize).min(nc - 1)
            } else {
                0
            };
            let t0 = taps.len();
            for (i, &v) in row.iter().enumerate().skip(n + 1) {
                if v > 0.0 {
                    taps.push((i as isize, (v / total) as f32));
                    rx = rx.max(i as isize);
                }
            }
            rx = rx.max(n as isize);
            ry = ry.max(dy.abs());
            rows.push(KernelRow {
                dy,
                wc: (row[0] / total) as f32,
                n: n as isize,
                t0,
                t1: taps.len(),
            });
        }
        DiscKernel {
            diameter_px,
            rows,
            taps,
            reach_x: rx,
            reach_y: ry,
        }
    }

    /// The kernel as a dense (2·reach_y + 1) × (2·reach_x + 1) array, row-major.
    pub fn dense(&self) -> (usize, usize, Vec<f32>) {
        let (w, h) = (2 * self.reach_x as usize + 1, 2 * self.reach_y as usize + 1);
        let mut out = vec![0.0f32; w * h];
        for r in &self.rows {
            let y = (r.dy + self.reach_y) as usize;
            let ys = if r.dy == 0 {
                vec![y]
            } else {
                vec![y, (self.reach_y - r.dy) as usize]
            };
            for y in ys {
                for dx in -r.n..=r.n {
                    out[y * w + (dx + self.reach_x) as usize] += r.wc;
                }
                for &(dx, v) in &self.taps[r.t0..r.t1] {
                    for dx in [-dx, dx] {
                        out[y * w + (dx + self.reach_x) as usize] += v;
                    }
                }
            }
        }
        (w, h, out)
    }

    /// Weight at offset (dx, dy).
    pub fn weight(&self, dx: isize, dy: isize) -> f32 {
        if dx.abs() > self.reach_x || dy.abs() > self.reach_y {
            return 0.0;
        }
        let (w, _, d) = self.dense();
        d[(dy + self.reach_y) as usize * w + (dx + self.reach_x) as usize]
    }
}

/// A rectangle of the extended grid: [x0, x0 + w) × [y0, y0 + h).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rect {
    pub x0: isize,
    pub y0: isize,
    pub w: usize,
    pub h: usize,
}

/// Depth layers: layer j covers dioptres [d_lo + j·step, d_lo + (j+1)·step); higher j is nearer.
#[derive(Clone, Debug)]
pub struct Layers {
    pub d_lo: f64,
    /// Highest dioptre of the scene (the last layer ends here).
    pub d_hi: f64,
    pub step: f64,
    pub count: usize,
    /// Layer of every pixel of the extended grid.
    pub index: Vec<u16>,
    /// Layers spanning [`CONTINUITY_PX`] of blur.
    pub continuity: usize,
}

impl Layers {
    /// Dioptres at the centre of layer j, its range clipped to the scene's [d_lo, d_hi]
    /// (so a single-depth scene is rendered at its exact depth).
    pub fn centre_dioptre(&self, j: usize) -> f64 {
        let lo = self.d_lo + j as f64 * self.step;
        let hi = (lo + self.step).min(self.d_hi.max(lo));
        0.5 * (lo + hi)
    }
}

/// Source maps of the compositor, borrowed from a prepared scene (or built by tests).
pub struct Source<'a> {
    pub ext_width: usize,
    pub ext_height: usize,
    pub rgb: &'a [[f32; 3]],
    pub layer: &'a [u16],
    pub n_layers: usize,
    pub continuity: usize,
}

impl Source<'_> {
    #[inline]
    fn idx(&self, x: isize, y: isize) -> usize {
        let x = x.clamp(0, self.ext_width as isize - 1) as usize;
        let y = y.clamp(0, self.ext_height as isize - 1) as usize;
        y * self.ext_width + x
    }
}

fn max_reach(kernels: &[DiscKernel]) -> (isize, isize) {
    kernels
        .iter()
        .fold((0, 0), |(a, b), k| (a.max(k.reach_x), b.max(k.reach_y)))
}

fn present_layers(src: &Source, r: Rect, rx: isize, ry: isize) -> Vec<usize> {
    let mut seen = vec![false; src.n_layers];
    for y in r.y0 - ry..r.y0 + r.h as isize + ry {
        for x in r.x0 - rx..r.x0 + r.w as isize + rx {
            seen[src.layer[src.idx(x, y)] as usize] = true;
        }
    }
    (0..src.n_layers).filter(|&j| seen[j]).collect()
}

/// Per output row of tile `t`: the lowest and highest layer within the largest kernel reach.
fn row_layer_ranges(src: &Source, t: Rect, rx: isize, ry: isize) -> (Vec<u16>, Vec<u16>) {
    let sh = t.h + 2 * ry as usize;
    let mut lo = vec![u16::MAX; sh];
    let mut hi = vec![0u16; sh];
    for (r, y) in (t.y0 - ry..t.y0 + t.h as isize + ry).enumerate() {
        for x in t.x0 - rx..t.x0 + t.w as isize + rx {
            let l = src.layer[src.idx(x, y)];
            lo[r] = lo[r].min(l);
            hi[r] = hi[r].max(l);
        }
    }
    let win = 2 * ry as usize + 1;
    let row_lo = (0..t.h)
        .map(|oy| *lo[oy..oy + win].iter().min().unwrap())
        .collect();
    let row_hi = (0..t.h)
        .map(|oy| *hi[oy..oy + win].iter().max().unwrap())
        .collect();
    (row_lo, row_hi)
}

/// Reusable buffers of the tile blur.
#[derive(Default)]
struct Scratch<const N: usize> {
    val: Vec<[f32; N]>,
    pre: Vec<[f32; N]>,
    out: Vec<[f32; N]>,
    /// Sum of the source rows +dy and −dy.
    comb: Vec<[f32; N]>,
}

/// Blurs an N-channel tile with `k`: `fetch(x, y)` gives the source at extended-grid
/// coordinates. Per kernel row, one run sum from the row's prefix sums plus two ends.
fn blur_tile<const N: usize, F>(k: &DiscKernel, t: Rect, fetch: F, s: &mut Scratch<N>)
where
    F: Fn(isize, isize) -> [f32; N],
{
    let (kx, ky) = (k.reach_x, k.reach_y);
    let sw = t.w + 2 * kx as usize;
    let sh = t.h + 2 * ky as usize;
    let Scratch {
        val,
        pre,
        out,
        comb,
    } = s;
    val.clear();
    pre.clear();
    for y in 0..sh {
        let mut acc = [0.0f32; N];
        pre.push(acc);
        for x in 0..sw {
            let v = fetch(t.x0 - kx + x as isize, t.y0 - ky + y as isize);
            for c in 0..N {
                acc[c] += v[c];
            }
            val.push(v);
            pre.push(acc);
        }
    }
    out.clear();
    out.resize(t.w * t.h, [0.0; N]);
    comb.resize(sw, [0.0; N]);
    let pw = sw + 1;
    for r in &k.rows {
        let taps = &k.taps[r.t0..r.t1];
        let (hi0, lo0) = ((kx + r.n + 1) as usize, (kx - r.n) as usize);
        for oy in 0..t.h {
            let o_row = &mut out[oy * t.w..(oy + 1) * t.w];
            let sa = (oy as isize + ky + r.dy) as usize;
            let pa = &pre[sa * pw..(sa + 1) * pw];
            let va = &val[sa * sw..(sa + 1) * sw];
            if r.dy == 0 {
                for ((o, hi), lo) in o_row.iter_mut().zip(&pa[hi0..]).zip(&pa[lo0..]) {
                    for c in 0..N {
                        o[c] += r.wc * (hi[c] - lo[c]);
                    }
                }
                for &(dx, w) in taps {
                    let (a, b) = (&va[(kx - dx) as usize..], &va[(kx + dx) as usize..]);
                    for ((o, a), b) in o_row.iter_mut().zip(a).zip(b) {
                        for c in 0..N {
                            o[c] += w * (a[c] + b[c]);
                        }
                    }
                }
                continue;
            }
            // Rows ±dy share their weights: one pass serves both.
            let sb = (oy as isize + ky - r.dy) as usize;
            let pb = &pre[sb * pw..(sb + 1) * pw];
            let vb = &val[sb * sw..(sb + 1) * sw];
            for ((((o, ha), la), hb), lb) in o_row
                .iter_mut()
                .zip(&pa[hi0..])
                .zip(&pa[lo0..])
                .zip(&pb[hi0..])
                .zip(&pb[lo0..])
            {
                for c in 0..N {
                    o[c] += r.wc * ((ha[c] - la[c]) + (hb[c] - lb[c]));
                }
            }
            if taps.len() >= 2 {
                for ((m, a), b) in comb.iter_mut().zip(va).zip(vb) {
                    for c in 0..N {
                        m[c] = a[c] + b[c];
                    }
                }
                for &(dx, w) in taps {
                    let (a, b) = (&comb[(kx - dx) as usize..], &comb[(kx + dx) as usize..]);
                    for ((o, a), b) in o_row.iter_mut().zip(a).zip(b) {
                        for c in 0..N {
                            o[c] += w * (a[c] + b[c]);
                        }
                    }
                }
            } else {
                for &(dx, w) in taps {
                    let (l, h) = ((kx - dx) as usize, (kx + dx) as usize);
                    for ((((o, a), b), c2), d) in o_row
                        .iter_mut()
                        .zip(&va[l..])
                        .zip(&va[h..])
                        .zip(&vb[l..])
                        .zip(&vb[h..])
                    {
                        for c in 0..N {
                            o[c] += w * ((a[c] + b[c]) + (c2[c] + d[c]));
                        }
                    }
                }
            }
        }
    }
}

/// Fast tiled compositor over `region` of the extended grid; `kernels[j]` is layer j's PSF.
/// Returns RGB per pixel of the region, row-major.
pub fn render_region(
    src: &Source,
    kernels: &[DiscKernel],
    region: Rect,
    tile: usize,
) -> Vec<[f32; 3]> {
    let (rx, ry) = max_reach(kernels);
    let mut out = vec![[0.0f32; 3]; region.w * region.h];
    let mut s4 = Scratch::<4>::default();
    let mut s8 = Scratch::<8>::default();
    let mut res: Vec<[f32; 3]> = Vec::new();
    for ty in (0..region.h).step_by(tile) {
        for tx in (0..region.w).step_by(tile) {
            let t = Rect {
                x0: region.x0 + tx as isize,
                y0: region.y0 + ty as isize,
                w: tile.min(region.w - tx),
                h: tile.min(region.h - ty),
            };
            let layers = present_layers(src, t, rx, ry);
            let (row_lo, row_hi) = row_layer_ranges(src, t, rx, ry);
            res.clear();
            res.resize(t.w * t.h, [0.0; 3]);
            for &j in &layers {
                // Rows whose neighbourhood holds only layers ≥ j' > j are overwritten by j'
                // (its cumulative alpha is 1 there); rows with only layers < j see none of j.
                let rows: Vec<usize> = (0..t.h)
                    .filter(|&oy| row_lo[oy] as usize <= j && j <= row_hi[oy] as usize)
                    .collect();
                let (Some(&oy0), Some(&oy1)) = (rows.first(), rows.last()) else {
                    continue;
                };
                let sub = Rect {
                    x0: t.x0,
                    y0: t.y0 + oy0 as isize,
                    w: t.w,
                    h: oy1 + 1 - oy0,
                };
                let res_sub = &mut res[oy0 * t.w..(oy1 + 1) * t.w];
                let jmax_sub = (oy0..=oy1).map(|oy| row_hi[oy] as usize).max().unwrap_or(j);
                let jw = (j + src.continuity) as u16;
                let k = &kernels[j];
                if j + src.continuity >= jmax_sub {
                    blur_tile::<4, _>(
                        k,
                        sub,
                        |x, y| {
                            let i = src.idx(x, y);
                            if src.layer[i] as usize >= j {
                                let c = src.rgb[i];
                                [c[0], c[1], c[2], 1.0]
                            } else {
                                [0.0; 4]
                            }
                        },
                        &mut s4,
                    );
                    for (r, b) in res_sub.iter_mut().zip(&s4.out) {
                        let keep = 1.0 - b[3];
                        for c in 0..3 {
                            r[c] = b[c] + keep * r[c];
                        }
                    }
                } else {
                    blur_tile::<8, _>(
                        k,
                        sub,
                        |x, y| {
                            let i = src.idx(x, y);
                            let l = src.layer[i];
                            if l as usize >= j {
                                let c = src.rgb[i];
                                let w = if l <= jw { 1.0 } else { 0.0 };
                                [c[0] * w, c[1] * w, c[2] * w, w, c[0], c[1], c[2], 1.0]
                            } else {
                                [0.0; 8]
                            }
                        },
                        &mut s8,
                    );
                    for (r, b) in res_sub.iter_mut().zip(&s8.out) {
                        composite_normalised(r, b);
                    }
                }
            }
            for y in 0..t.h {
                let o = (ty + y) * region.w + tx;
                out[o..o + t.w].copy_from_slice(&res[y * t.w..(y + 1) * t.w]);
            }
        }
    }
    out
}

/// res ← α ĉ + (1 − α) res from the blurred (C·W, W, C·M, M).
#[inline]
fn composite_normalised(r: &mut [f32; 3], b: &[f32; 8]) {
    let alpha = b[7];
    if alpha <= 1e-9 {
        return;
    }
    let den = b[3] + EPS * alpha;
    for c in 0..3 {
        let chat = (b[c] + EPS * b[4 + c]) / den;
        r[c] = alpha * chat + (1.0 - alpha) * r[c];
    }
}

/// Plain reference: every layer present in the region (dilated by the largest reach) is
/// blurred over the whole region with its dense 2D kernel, then composited with the
/// normalised formula. O(pixels × diameter²) per layer.
pub fn render_region_reference(
    src: &Source,
    kernels: &[DiscKernel],
    region: Rect,
) -> Vec<[f32; 3]> {
    let (rx, ry) = max_reach(kernels);
    let layers = present_layers(src, region, rx, ry);
    let mut res = vec![[0.0f32; 3]; region.w * region.h];
    for &j in &layers {
        let (kw, kh, dense) = kernels[j].dense();
        let (kx, ky) = (kernels[j].reach_x, kernels[j].reach_y);
        for oy in 0..region.h {
            for ox in 0..region.w {
                let mut b = [0.0f64; 8];
                for v in 0..kh {
                    for u in 0..kw {
                        let wgt = dense[v * kw + u] as f64;
                        if wgt == 0.0 {
                            continue;
                        }
                        let x = region.x0 + ox as isize + u as isize - kx;
                        let y = region.y0 + oy as isize + v as isize - ky;
                        let i = src.idx(x, y);
                        let l = src.layer[i] as usize;
                        if l >= j {
                            let c = src.rgb[i];
                            let w = if l <= j + src.continuity { 1.0 } else { 0.0 };
                            for ch in 0..3 {
                                b[ch] += wgt * w * c[ch] as f64;
                                b[4 + ch] += wgt * c[ch] as f64;
                            }
                            b[3] += wgt * w;
                            b[7] += wgt;
                        }
                    }
                }
                let b32 = b.map(|v| v as f32);
                composite_normalised(&mut res[oy * region.w + ox], &b32);
            }
        }
    }
    res
}

/// A linear RGB frame, [0, 1] per channel (before gain, noise and quantisation).
#[derive(Clone, Debug, PartialEq)]
pub struct LinearImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<[f32; 3]>,
}

impl LinearImage {
    /// BT.601 luma of pixel (x, y).
    pub fn luma(&self, x: usize, y: usize) -> f32 {
        let c = self.data[y * self.width + x];
        0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]
    }
}

/// Half-width (taps per side) of the breathing resampler: a Kaiser-windowed sinc.
pub const RESAMPLE_HALF_WIDTH: usize = 8;
/// Kaiser window shape of the breathing resampler. With 8 taps per side its response is
/// flat to ±0.4 % up to 0.4 cycles/px at every sub-pixel phase (bilinear: 31 % at phase ½;
/// Lanczos-3: 65 %), so breathing adds no phase-dependent (periodic) blur.
pub const RESAMPLE_KAISER_BETA: f64 = 5.0;
const RESAMPLE_TAPS: usize = 2 * RESAMPLE_HALF_WIDTH;

/// Modified Bessel function I0 (power series; plenty for β ≤ 10).
fn bessel_i0(x: f64) -> f64 {
    let (mut sum, mut term) = (1.0, 1.0);
    let q = 0.25 * x * x;
    for k in 1..40 {
        term *= q / (k * k) as f64;
        sum += term;
        if term < 1e-17 * sum {
            break;
        }
    }
    sum
}

/// The resampling kernel at offset d (px): sinc(d)·Kaiser(d / half-width).
pub fn resample_kernel(d: f64) -> f64 {
    let a = RESAMPLE_HALF_WIDTH as f64;
    if d.abs() >= a {
        return 0.0;
    }
    let u = d / a;
    let sinc = if d.abs() < 1e-12 {
        1.0
    } else {
        let x = std::f64::consts::PI * d;
        x.sin() / x
    };
    sinc * bessel_i0(RESAMPLE_KAISER_BETA * (1.0 - u * u).sqrt()) / bessel_i0(RESAMPLE_KAISER_BETA)
}

/// Taps of one output sample: weights of source indices start..start + len.
#[derive(Clone, Copy, Debug)]
pub struct ResampleTaps {
    pub start: usize,
    pub len: usize,
    pub w: [f64; RESAMPLE_TAPS],
}

/// Taps for sampling a row of `n` pixels at continuous positions (pixel-centre index units):
/// normalised windowed-sinc weights, indices beyond the row clamped to its ends.
pub fn resample_taps(positions: impl Iterator<Item = f64>, n: usize) -> Vec<ResampleTaps> {
    assert!(n > 0);
    let half = RESAMPLE_HALF_WIDTH as isize;
    positions
        .map(|p| {
            let i = p.floor() as isize;
            let t = p - i as f64;
            let mut raw = [0.0f64; RESAMPLE_TAPS];
            let mut idx = [0usize; RESAMPLE_TAPS];
            let mut sum = 0.0;
            for (j, r) in raw.iter_mut().enumerate() {
                let o = j as isize - half + 1;
                *r = resample_kernel(o as f64 - t);
                sum += *r;
                idx[j] = (i + o).clamp(0, n as isize - 1) as usize;
            }
            let start = idx[0];
            let len = idx[RESAMPLE_TAPS - 1] + 1 - start;
            let mut w = [0.0f64; RESAMPLE_TAPS];
            for j in 0..RESAMPLE_TAPS {
                w[idx[j] - start] += raw[j] / sum;
            }
            ResampleTaps { start, len, w }
        })
        .collect()
}

/// Separable resampling of a `sw`×`sh` image (row-major) with column taps `tx` and row taps
/// `ty`; returns `tx.len()`×`ty.len()` pixels.
pub fn resample(
    src: &[[f32; 3]],
    sw: usize,
    sh: usize,
    tx: &[ResampleTaps],
    ty: &[ResampleTaps],
) -> Vec<[f32; 3]> {
    assert_eq!(src.len(), sw * sh);
    let mut out = Vec::with_capacity(tx.len() * ty.len());
    let mut row = vec![[0.0f64; 3]; sw];
    for t in ty {
        row.iter_mut().for_each(|v| *v = [0.0; 3]);
        for j in 0..t.len {
            let wj = t.w[j];
            let s = &src[(t.start + j) * sw..(t.start + j + 1) * sw];
            for (r, v) in row.iter_mut().zip(s) {
                r[0] += wj * v[0] as f64;
                r[1] += wj * v[1] as f64;
                r[2] += wj * v[2] as f64;
            }
        }
        for c in tx {
            let mut acc = [0.0f64; 3];
            for (wi, v) in c.w[..c.len].iter().zip(&row[c.start..c.start + c.len]) {
                acc[0] += wi * v[0];
                acc[1] += wi * v[1];
                acc[2] += wi * v[2];
            }
            out.push(acc.map(|v| v as f32));
        }
    }
    out
}

/// A scene ready to render: ground truth on the extended grid, its depth layers, and the
/// per-frame camera state (focus distances, f-numbers, magnifications, exposure gains).
#[derive(Clone, Debug)]
pub struct PreparedScene {
    pub config: SimConfig,
    pub scene: Scene,
    pub layers: Layers,
    pub focus_distances_m: Vec<f64>,
    pub f_numbers: Vec<f64>,
    /// Breathing magnification of each focus step relative to step 0.
    pub magnification: Vec<f64>,
    /// Exposure gain of frame (k, a) at `k * n_apertures + a`.
    pub gains: Vec<f64>,
}

impl PreparedScene {
    /// Builds `config.scene` with `config.textures`.
    pub fn new(config: &SimConfig) -> Result<PreparedScene, SimError> {
        let g = config
            .scene
            .textured_geometry(config.seed, &config.textures)?;
        PreparedScene::with_geometry(config, &g)
    }

    /// Traces an arbitrary geometry (config.scene is ignored).
    pub fn with_geometry(
        config: &SimConfig,
        geometry: &Geometry,
    ) -> Result<PreparedScene, SimError> {
        config.validate()?;
        let cam = &config.camera;
        let k = cam.pixel_pitch_m() / cam.focal_length_m();
        // A coarse depth pass bounds the blur, hence the margin to trace.
        let probe = |m: usize| {
            let mut dio = (f64::INFINITY, f64::NEG_INFINITY);
            let (w, h) = (cam.width as isize, cam.height as isize);
            let m = m as isize;
            for y in (-m..h + m).step_by(4).chain([h + m - 1]) {
                for x in (-m..w + m).step_by(4).chain([w + m - 1]) {
                    let dx = (x as f64 + 0.5 - w as f64 / 2.0) * k;
                    let dy = (y as f64 + 0.5 - h as f64 / 2.0) * k;
                    let z = geometry
                        .trace(dx, dy)
                        .map_or(crate::scene::BACKGROUND_DEPTH_M, |(_, z)| z);
                    dio = (dio.0.min(1.0 / z), dio.1.max(1.0 / z));
                }
            }
            dio
        };
        let m0 = margin_for(config, probe(0));
        let margin = margin_for(config, probe(m0)).max(m0);
        let scene = Scene::from_geometry(cam, margin, geometry);
        PreparedScene::from_scene(config, scene)
    }

    /// Builds the scene pixel by pixel: `f(x, y)` in reference-frame pixels (x, y may lie
    /// outside the frame, in the margin). For tests: point sources, exact edges.
    pub fn with_pixels<F>(config: &SimConfig, f: F) -> Result<PreparedScene, SimError>
    where
        F: Fn(isize, isize) -> Sample,
    {
        config.validate()?;
        let (w, h) = (config.camera.width as isize, config.camera.height as isize);
        let mut dio = (f64::INFINITY, f64::NEG_INFINITY);
        for y in 0..h {
            for x in 0..w {
                let z = f(x, y).depth_m;
                dio = (dio.0.min(1.0 / z), dio.1.max(1.0 / z));
            }
        }
        let margin = margin_for(config, dio);
        let scene = Scene::from_pixels(config.camera.width, config.camera.height, margin, f);
        PreparedScene::from_scene(config, scene)
    }

    /// Wraps maps already built on an extended grid whose margin covers blur and breathing
    /// (see [`margin_for`]); depth must be positive.
    pub fn from_scene(config: &SimConfig, scene: Scene) -> Result<PreparedScene, SimError> {
        config.validate()?;
        if scene.width != config.camera.width || scene.height != config.camera.height {
            return Err(SimError::Config(
                "scene size differs from camera size".into(),
            ));
        }
        if scene.depth_m.iter().any(|&z| !(z > 0.0 && z.is_finite())) {
            return Err(SimError::Config(
                "scene depth must be positive and finite".into(),
            ));
        }
        let focus = config.focus_distances_m();
        let mag = config.magnifications();
        let kappa = px_per_dioptre(config) / mag.iter().cloned().fold(f64::INFINITY, f64::min);
        let dio: Vec<f64> = scene.depth_m.iter().map(|&z| 1.0 / z as f64).collect();
        let d_lo = dio.iter().cloned().fold(f64::INFINITY, f64::min);
        let d_hi = dio.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let mut step = LAYER_STEP_PX / kappa;
        if (d_hi - d_lo) / step > 60000.0 {
            step = (d_hi - d_lo) / 60000.0;
        }
        let count = ((d_hi - d_lo) / step).floor() as usize + 1;
        let index = dio
            .iter()
            .map(|&d| (((d - d_lo) / step).floor() as usize).min(count - 1) as u16)
            .collect();
        let layers = Layers {
            d_lo,
            d_hi,
            step,
            count,
            index,
            continuity: (CONTINUITY_PX / LAYER_STEP_PX).round() as usize,
        };
        let n_a = config.bracket.f_numbers.len();
        let mut gains = Vec::with_capacity(focus.len() * n_a);
        for kk in 0..focus.len() {
            for a in 0..n_a {
                let mut rng = Rng::new(hash(&[config.seed, 0x6A1, kk as u64, a as u64]));
                let g = 1.0 + config.effects.exposure_jitter * rng.gaussian();
                gains.push(g.max(0.1));
            }
        }
        Ok(PreparedScene {
            f_numbers: config.bracket.f_numbers.clone(),
            config: config.clone(),
            scene,
            layers,
            focus_distances_m: focus,
            magnification: mag,
            gains,
        })
    }

    pub fn n_focus(&self) -> usize {
        self.focus_distances_m.len()
    }
    pub fn n_apertures(&self) -> usize {
        self.f_numbers.len()
    }

    /// Blur diameter (px of the reference grid) of layer j in frame (k, a).
    pub fn layer_kernels(&self, k: usize, a: usize) -> Vec<DiscKernel> {
        let cam = &self.config.camera;
        (0..self.layers.count)
            .map(|j| {
                let z = 1.0 / self.layers.centre_dioptre(j);
                let d = optics::blur_diameter_px(
                    cam.focal_length_m(),
                    self.f_numbers[a],
                    z,
                    self.focus_distances_m[k],
                    cam.sensor_width_m(),
                    cam.width,
                ) / self.magnification[k];
                DiscKernel::new(d)
            })
            .collect()
    }

    fn source(&self) -> Source<'_> {
        Source {
            ext_width: self.scene.ext_width(),
            ext_height: self.scene.ext_height(),
            rgb: &self.scene.rgb,
            layer: &self.layers.index,
            n_layers: self.layers.count,
            continuity: self.layers.continuity,
        }
    }

    /// Frame (k, a) through the optics and breathing only: linear RGB, no gain or noise.
    pub fn render_frame_linear(&self, k: usize, a: usize) -> LinearImage {
        assert!(
            k < self.n_focus() && a < self.n_apertures(),
            "frame ({k}, {a}) out of range"
        );
        let (w, h) = (self.scene.width, self.scene.height);
        let m = self.magnification[k];
        let margin = self.scene.margin as f64;
        // Source position (extended-grid pixel-centre index) of output pixel x.
        let src_x =
            |x: usize| (x as f64 + 0.5 - w as f64 / 2.0) / m + w as f64 / 2.0 - 0.5 + margin;
        let src_y =
            |y: usize| (y as f64 + 0.5 - h as f64 / 2.0) / m + h as f64 / 2.0 - 0.5 + margin;
        let ext = (
            self.scene.ext_width() as isize,
            self.scene.ext_height() as isize,
        );
        // The region the bilinear resampler used: beyond it the compositor is not held to
        // its precision (the margin is sized for blur and breathing only); the sinc taps
        // that fall outside are clamped to its edge.
        let reach = 1isize;
        let span = |lo: f64, hi: f64, n: isize| {
            let a = (lo.floor() as isize - reach + 1).max(0).min(n - 1);
            let b = (hi.floor() as isize + reach + 1).min(n).max(a + 1);
            (a, b)
        };
        let (x0, x1) = span(src_x(0), src_x(w - 1), ext.0);
        let (y0, y1) = span(src_y(0), src_y(h - 1), ext.1);
        let region = Rect {
            x0,
            y0,
            w: (x1 - x0) as usize,
            h: (y1 - y0) as usize,
        };
        let kernels = self.layer_kernels(k, a);
        let optical = render_region(&self.source(), &kernels, region, TILE);
        let data = resample(
            &optical,
            region.w,
            region.h,
            &resample_taps((0..w).map(|x| src_x(x) - x0 as f64), region.w),
            &resample_taps((0..h).map(|y| src_y(y) - y0 as f64), region.h),
        );
        LinearImage {
            width: w,
            height: h,
            data,
        }
    }

    /// Frame (k, a) as the camera writes it: optics, breathing, exposure gain, read and shot
    /// noise (per pixel and channel, or with [`EffectsConfig::demosaic_noise`] per photosite
    /// of a Bayer mosaic that is then demosaiced, [`bayer_demosaic_noisy`]), clamped and
    /// quantised to 8 bits (v·255 rounded). Deterministic in the seed.
    ///
    /// [`EffectsConfig::demosaic_noise`]: crate::camera::EffectsConfig::demosaic_noise
    pub fn render_frame(&self, k: usize, a: usize) -> RgbImage {
        let lin = self.render_frame_linear(k, a);
        let e = &self.config.effects;
        let g = self.gains[k * self.n_apertures() + a] as f32;
        let (read, shot) = (e.read_noise as f32, e.shot_noise as f32);
        let noisy = read > 0.0 || shot > 0.0;
        let mut rng = Rng::new(hash(&[self.config.seed, 0x9015E, k as u64, a as u64]));
        if e.demosaic_noise {
            let rgb = bayer_demosaic_noisy(&lin, g, read, shot, &mut rng);
            let data = rgb.iter().flat_map(|c| c.map(to_u8)).collect();
            return RgbImage::from_vec(lin.width, lin.height, data);
        }
        let mut data = Vec::with_capacity(lin.data.len() * 3);
        for c in &lin.data {
            for &v in c {
                let mut v = v * g;
                if noisy {
                    let sigma = (read * read + shot * shot * v.max(0.0)).sqrt();
                    v += sigma * rng.gaussian() as f32;
                }
                data.push(to_u8(v));
            }
        }
        RgbImage::from_vec(lin.width, lin.height, data)
    }
}

/// Colour channel (0 R, 1 G, 2 B) of photosite (x, y) of an RGGB Bayer mosaic: R at even
/// x and y, B at odd x and y, G elsewhere.
#[inline]
pub fn bayer_channel(x: usize, y: usize) -> usize {
    match (x & 1, y & 1) {
        (0, 0) => 0,
        (1, 1) => 2,
        _ => 1,
    }
}

/// A camera's raw path: each photosite of an RGGB mosaic records its channel of
/// `gain · lin` plus Gaussian noise of σ(v)² = read² + shot²·max(v, 0), drawn from `rng` in
/// row-major order; the mosaic is then demosaiced bilinearly (a site's own channel kept, the
/// missing ones the mean of the 2 or 4 nearest sites of that channel; borders mirrored
/// about the edge pixel, which keeps the Bayer phase). Noise-free when read = shot = 0.
/// Demosaicing leaves [`DEMOSAIC_NOISE_VARIANCE`] of the noise variance on average, and
/// the noise of neighbouring pixels correlated.
///
/// [`DEMOSAIC_NOISE_VARIANCE`]: crate::camera::DEMOSAIC_NOISE_VARIANCE
pub fn bayer_demosaic_noisy(
    lin: &LinearImage,
    gain: f32,
    read: f32,
    shot: f32,
    rng: &mut Rng,
) -> Vec<[f32; 3]> {
    let (w, h) = (lin.width, lin.height);
    let noisy = read > 0.0 || shot > 0.0;
    let mut raw = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let mut v = lin.data[y * w + x][bayer_channel(x, y)] * gain;
            if noisy {
                let sigma = (read * read + shot * shot * v.max(0.0)).sqrt();
                v += sigma * rng.gaussian() as f32;
            }
            raw.push(v);
        }
    }
    demosaic_bilinear(&raw, w, h)
}

/// Bilinear demosaicing of an RGGB mosaic (`w`×`h`, row-major; see [`bayer_channel`]).
pub fn demosaic_bilinear(raw: &[f32], w: usize, h: usize) -> Vec<[f32; 3]> {
    assert_eq!(raw.len(), w * h);
    // Mirror about the edge pixel (−1 → 1, n → n − 2): the same Bayer phase.
    let reflect = |i: isize, n: usize| -> usize {
        let n = n as isize;
        let j = if i < 0 {
            -i
        } else if i >= n {
            2 * (n - 1) - i
        } else {
            i
        };
        j.clamp(0, n - 1) as usize
    };
    let at = |x: isize, y: isize| raw[reflect(y, h) * w + reflect(x, w)];
    let mut out = Vec::with_capacity(w * h);
    for y in 0..h {
        for x in 0..w {
            let (xi, yi) = (x as isize, y as isize);
            let own = bayer_channel(x, y);
            let v = raw[y * w + x];
            let cross = 0.25 * (at(xi - 1, yi) + at(xi + 1, yi) + at(xi, yi - 1) + at(xi, yi + 1));
            let diag = 0.25
                * (at(xi - 1, yi - 1)
                    + at(xi + 1, yi - 1)
                    + at(xi - 1, yi + 1)
                    + at(xi + 1, yi + 1));
            let horiz = 0.5 * (at(xi - 1, yi) + at(xi + 1, yi));
            let vert = 0.5 * (at(xi, yi - 1) + at(xi, yi + 1));
            out.push(match own {
                0 => [v, cross, diag],
                2 => [diag, cross, v],
                // G on an R row (even y): R left and right, B above and below.
                _ if y & 1 == 0 => [horiz, v, vert],
                _ => [vert, v, horiz],
            });
        }
    }
    out
}

/// Blur diameter in output pixels per dioptre of defocus at the widest aperture.
pub fn px_per_dioptre(config: &SimConfig) -> f64 {
    let cam = &config.camera;
    optics::blur_diameter_px(
        cam.focal_length_m(),
        config.widest_f_number(),
        1.0,
        f64::INFINITY,
        cam.sensor_width_m(),
        cam.width,
    )
}

/// Margin (px) the extended grid needs for scene dioptres in [d.0, d.1]: the breathing
/// field-of-view growth plus the largest blur radius, with slack.
pub fn margin_for(config: &SimConfig, dioptres: (f64, f64)) -> usize {
    let mag = config.magnifications();
    let m_min = mag.iter().cloned().fold(f64::INFINITY, f64::min).max(1e-3);
    let cam = &config.camera;
    let half = cam.width.max(cam.height) as f64 / 2.0;
    let breathing = (half * (1.0 / m_min - 1.0)).max(0.0);
    let focus = config.focus_distances_m();
    let kappa = px_per_dioptre(config) / m_min;
    let mut dmax: f64 = 0.0;
    for s in &focus {
        let ds = 1.0 / s;
        dmax = dmax
            .max((dioptres.0 - ds).abs())
            .max((dioptres.1 - ds).abs());
    }
    let radius = 0.5 * kappa * dmax;
    (breathing + 1.1 * radius).ceil() as usize + 3
}
