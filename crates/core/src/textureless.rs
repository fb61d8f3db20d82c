//! Depth for textureless regions from their own outline (dual method, beyond the thesis,
//! whose chapter 4 names low texture as one of its failures; docs/design.md#textureless).
//!
//! A region without texture has no focus measure of its own: its pixels are unreliable and
//! the fill gives them the depth of whatever borders them. Its border is misleading in two
//! ways. The region's pixels next to its outline are measured with windows that straddle
//! the outline, so they report the neighbour's texture across it. And where the neighbour
//! occludes the region, the outline itself is the neighbour's edge. What does carry the
//! region's depth is the part of its outline where the region is the occluder (or rests on a
//! surface): that edge is sharpest when the region is in focus.
//!
//! So a band along the boundary between unreliable and measured pixels is measured again:
//! 1. `Band::select`: for the unreliable regions at least a window in area that are plain
//!    in the all-in-focus image (median windowed colour ML² at most `max_region_texture` ×
//!    the measured pixels'), the pixels within `radius + 1` of their boundary, on both sides,
//!    whose colour-similar neighbours (within `share_radius`) are at least `min_share`
//!    unreliable: the region's colour, its measured rim included.
//! 2. A second, targeted pass over the widest apertures' colour frames (the pipeline runs
//!    it): per band pixel, the colour modified Laplacian ([`colour_response`], Σ over R, G, B
//!    of ML²) averaged over the window's pixels of the pixel's own colour (weights
//!    exp(−‖ΔC‖²/σ²) from the all-in-focus image, `Band::guided_means`). The neighbour's
//!    texture across the outline is left out; the region's side of the edge is measured.
//! 3. `apply`: the curve's peak (`curve_peak`, the windowed Gaussian fit) becomes a
//!    measured pixel unless it is the neighbour's edge: a peak within `owner_tolerance` of the
//!    depth measured across the colour edge (the weighted median of the measured pixels of
//!    other colours nearby), or one no clearer than `min_peak_ratio` × the curve's median, or
//!    one at an end of the bracket, is dropped. Every other band pixel becomes a pixel to
//!    fill, so the region is filled from its own edges.

use rayon::prelude::*;

use crate::buffers;
use crate::focus_measure::{box_mean, mirror, modified_laplacian};
use crate::image::{Plane, RgbImage};
use crate::peak::gaussian_fit_mean_sigma;

/// Controls of the stage; [`EdgeParams::for_focus_radius`] scales them with the focus window.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EdgeParams {
    /// Radius of the colour-guided measuring window (px).
    pub radius: usize,
    /// Colour distance (0..255 units, Euclidean over R, G, B) at which a neighbour's weight
    /// falls to 1/e.
    pub colour_sigma: f32,
    /// Radius over which a pixel's colour-similar neighbours decide whether it belongs to an
    /// unreliable region.
    pub share_radius: usize,
    /// Share of unreliable pixels among those neighbours that puts a pixel in the band.
    pub min_share: f32,
    /// A peak this close (focus steps) to the depth across the colour edge is the
    /// neighbour's edge.
    pub owner_tolerance: f32,
    /// A peak must be this many times the curve's median.
    pub min_peak_ratio: f32,
    /// A region is textureless when its all-in-focus texture is at most this share of the
    /// measured pixels' (median windowed colour ML² against median).
    pub max_region_texture: f32,
    /// At most this many apertures are read again: the widest, ...
    pub max_apertures: usize,
    /// ... within this factor of the widest f-number.
    pub aperture_span: f64,
}

impl EdgeParams {
    /// For the focus window radius `r` of the same resolution: a guided window 2 px wider.
    pub fn for_focus_radius(r: usize) -> Self {
        let radius = r + 2;
        EdgeParams {
            radius,
            colour_sigma: 20.0,
            share_radius: 2 * radius + 1,
            min_share: 0.3,
            owner_tolerance: 1.5,
            min_peak_ratio: 3.0,
            max_region_texture: 0.1,
            max_apertures: 3,
            aperture_span: 1.6,
        }
    }
}

/// The apertures the stage reads again: the widest (by f-number, else index 0 first), at
/// most `max_apertures`, all within `aperture_span` × the widest f-number.
pub(crate) fn wide_apertures(
    f_numbers: Option<&[f64]>,
    m: usize,
    params: &EdgeParams,
) -> Vec<usize> {
    let keep = params.max_apertures.clamp(1, m.max(1));
    match f_numbers.filter(|f| f.len() == m && f.iter().all(|v| *v > 0.0)) {
        Some(f) => {
            let mut order: Vec<usize> = (0..m).collect();
            order.sort_by(|&a, &b| f[a].total_cmp(&f[b]).then(a.cmp(&b)));
            let widest = f[order[0]];
            order
                .into_iter()
                .take(keep)
                .filter(|&a| f[a] <= widest * params.aperture_span)
                .collect()
        }
        None => (0..keep).collect(),
    }
}

/// exp(−d²/σ²) in 1/255 for the integer squared RGB distance d², tabulated per 4 units of d²
/// up to where it rounds to 0 (a few hundred bytes: it stays in L1).
struct ColourKernel {
    lut: Vec<u8>,
}

impl ColourKernel {
    fn new(sigma: f32) -> Self {
        let s2 = (sigma as f64).powi(2).max(1e-12);
        let mut lut = vec![255u8];
        loop {
            // Bin i covers d² in 4i .. 4i + 3; its centre.
            let d2 = (4 * lut.len()) as f64 + 1.5;
            let v = (255.0 * (-d2 / s2).exp()).round();
            if v < 1.0 || lut.len() > 3 * 255 * 255 / 4 {
                break;
            }
            lut.push(v as u8);
        }
        ColourKernel { lut }
    }

    /// The weight of colour b seen from colour a, in 1/255 (255 for the same colour).
    #[inline]
    fn weight8(&self, a: &[u8], b: &[u8]) -> u8 {
        let d2: i32 = (0..3).map(|c| (a[c] as i32 - b[c] as i32).pow(2)).sum();
        self.lut.get((d2 >> 2) as usize).copied().unwrap_or(0)
    }

    #[inline]
    fn weight(&self, a: &[u8], b: &[u8]) -> f32 {
        self.weight8(a, b) as f32 / 255.0
    }
}

/// Per pixel, the label (1, 2, ...) of the 4-connected region of unreliable pixels
/// (`confidence` not > 0) it belongs to when that region has at least `min_area` pixels, else 0.
fn large_regions(confidence: &[f32], w: usize, h: usize, min_area: usize) -> Vec<u32> {
    let unknown: Vec<bool> = confidence.iter().map(|&c| !(c > 0.0)).collect();
    let mut keep = vec![0u32; w * h];
    let mut label = 0u32;
    let mut seen = vec![false; w * h];
    let mut region = Vec::new();
    let mut stack = Vec::new();
    for start in 0..w * h {
        if !unknown[start] || seen[start] {
            continue;
        }
        region.clear();
        seen[start] = true;
        stack.push(start);
        while let Some(i) = stack.pop() {
            region.push(i);
            let (x, y) = (i % w, i / w);
            let mut visit = |j: usize| {
                if unknown[j] && !seen[j] {
                    seen[j] = true;
                    stack.push(j);
                }
            };
            if x > 0 {
                visit(i - 1);
            }
            if x + 1 < w {
                visit(i + 1);
            }
            if y > 0 {
                visit(i - w);
            }
            if y + 1 < h {
                visit(i + w);
            }
        }
        if region.len() >= min_area {
            label += 1;
            for &i in &region {
                keep[i] = label;
            }
        }
    }
    keep
}

/// The upper median (element len/2 in order) of `v`, reordering it; None when empty.
pub(crate) fn median(v: &mut [f32]) -> Option<f32> {
    let mid = v.len() / 2;
    (!v.is_empty()).then(|| *v.select_nth_unstable_by(mid, f32::total_cmp).1)
}

/// The texture of an (all-in-focus) image on the `factor`× coarser grid: its colour
/// modified Laplacian ([`colour_response`]) averaged over a window of `radius` there.
pub(crate) fn texture(guide: &RgbImage, factor: usize, radius: usize) -> Plane {
    let rows = vec![true; guide.height.div_ceil(factor.max(1))];
    box_mean(
        &colour_response(guide, guide.height, 1.0, factor, &rows),
        radius,
    )
}

/// Keeps the labels of the regions whose all-in-focus texture (the median over the region of
/// the windowed colour modified Laplacian of `guide`) is at most `max_region_texture` × the
/// median over the measured pixels; the others become 0.
fn textureless_only(
    regions: &mut [u32],
    confidence: &[f32],
    guide: &RgbImage,
    params: &EdgeParams,
) {
    let n_regions = regions.iter().copied().max().unwrap_or(0) as usize;
    if n_regions == 0 {
        return;
    }
    let texture = texture(guide, 1, params.radius.saturating_sub(2).max(1));
    let mut measured: Vec<f32> = texture
        .data
        .iter()
        .zip(confidence)
        .filter(|(_, &c)| c > 0.0)
        .map(|(&t, _)| t)
        .collect();
    let Some(reference) = median(&mut measured) else {
        return;
    };
    let mut per_region: Vec<Vec<f32>> = vec![Vec::new(); n_regions + 1];
    for (&r, &t) in regions.iter().zip(&texture.data) {
        if r > 0 {
            per_region[r as usize].push(t);
        }
    }
    let textureless: Vec<bool> = per_region
        .iter_mut()
        .map(|v| median(v).is_some_and(|m| m <= params.max_region_texture * reference))
        .collect();
    for r in regions.iter_mut() {
        if !textureless[*r as usize] {
            *r = 0;
        }
    }
}

/// The pixels measured again, with their guided-window weights.
#[derive(Clone, Debug)]
pub(crate) struct Band {
    pub width: usize,
    pub height: usize,
    /// Row-major pixel indices.
    pub pixels: Vec<u32>,
    /// Per band pixel, the unreliable region (1 ..= `n_regions`) it borders.
    region: Vec<u32>,
    n_regions: usize,
    radius: usize,
    /// Per band pixel, its (2r+1)² window's colour weights (mirrored at the borders) in
    /// 1/255, and one over their sum.
    weights: Vec<u8>,
    inv_sums: Vec<f32>,
    /// Rows a guided mean reads.
    rows: Vec<bool>,
}

impl Band {
    /// Step 1 of the module doc. `confidence` 0 marks an unreliable pixel; `guide` is the
    /// all-in-focus image.
    pub fn select(confidence: &[f32], guide: &RgbImage, params: &EdgeParams) -> Band {
        let (w, h) = (guide.width, guide.height);
        assert_eq!(confidence.len(), w * h);
        // Only regions at least a window in area (an unreliable speck along a textured edge is
        // the edge's own business: the median and the fill handle it) and without texture in
        // the all-in-focus image (elsewhere unreliable means a weak or ambiguous focus
        // curve, not a region that has no measure of its own).
        let mut regions = large_regions(confidence, w, h, (2 * params.radius + 1).pow(2));
        textureless_only(&mut regions, confidence, guide, params);
        let unknown: Vec<bool> = regions.iter().map(|&r| r > 0).collect();
        // Summed-area table of the unknown pixels: a window "near the boundary" holds both.
        let mut sat = vec![0u32; (w + 1) * (h + 1)];
        for y in 0..h {
            let mut run = 0u32;
            for x in 0..w {
                run += unknown[y * w + x] as u32;
                sat[(y + 1) * (w + 1) + x + 1] = sat[y * (w + 1) + x + 1] + run;
            }
        }
        let reach = params.radius + 1;
        let near = |x: usize, y: usize| {
            let (x0, y0) = (x.saturating_sub(reach), y.saturating_sub(reach));
            let (x1, y1) = ((x + reach + 1).min(w), (y + reach + 1).min(h));
            let count = sat[y1 * (w + 1) + x1] + sat[y0 * (w + 1) + x0]
                - sat[y0 * (w + 1) + x1]
                - sat[y1 * (w + 1) + x0];
            count > 0 && (count as usize) < (x1 - x0) * (y1 - y0)
        };
        let kernel = ColourKernel::new(params.colour_sigma);
        let px = |i: usize| &guide.data[3 * i..3 * i + 3];
        let sr = params.share_radius;
        // The share is a statistic: wide windows (large working grids) are sampled on a grid.
        let stride = (sr / 6).max(1);
        // Band pixels with their region: their own, or that of their most similar unreliable
        // neighbour.
        let (pixels, region): (Vec<u32>, Vec<u32>) = (0..h)
            .into_par_iter()
            .flat_map_iter(|y| {
                let (regions, kernel, near) = (&regions, &kernel, &near);
                (0..w).filter_map(move |x| {
                    if !near(x, y) {
                        return None;
                    }
                    let c = px(y * w + x);
                    let (mut all, mut unreliable) = (0u32, 0u32);
                    let (mut best, mut label) = (0u8, regions[y * w + x]);
                    for yy in (y.saturating_sub(sr)..(y + sr + 1).min(h)).step_by(stride) {
                        for xx in (x.saturating_sub(sr)..(x + sr + 1).min(w)).step_by(stride) {
                            let q = yy * w + xx;
                            let wt = kernel.weight8(c, px(q));
                            all += wt as u32;
                            if regions[q] > 0 {
                                unreliable += wt as u32;
                                if wt > best && regions[y * w + x] == 0 {
                                    best = wt;
                                    label = regions[q];
                                }
                            }
                        }
                    }
                    (unreliable as f32 >= params.min_share * all as f32)
                        .then_some(((y * w + x) as u32, label))
                })
            })
            .unzip();
        let n_regions = regions.iter().copied().max().unwrap_or(0) as usize;
        let r = params.radius as isize;
        let side = (2 * params.radius + 1).pow(2);
        // Weights in 1/255 (the centre's is 255), with their sum per pixel: a quarter of the
        // memory of f32 weights, which at a 1.5 MP working grid is a few hundred MB.
        let mut weights = vec![0u8; pixels.len() * side];
        let mut inv_sums = vec![0f32; pixels.len()];
        weights
            .par_chunks_mut(side)
            .zip(inv_sums.par_iter_mut())
            .zip(&pixels)
            .for_each(|((win, inv), &p)| {
                let (x, y) = ((p as usize % w) as isize, (p as usize / w) as isize);
                let c = px(p as usize);
                let side = 2 * r as usize + 1;
                let mut sum = 0u32;
                // Columns mirrored once per pixel (the reflection divides), rows once per row.
                let cols: Vec<usize> = (-r..=r).map(|dx| mirror(x + dx, w)).collect();
                for (dy, wrow) in (-r..=r).zip(win.chunks_exact_mut(side)) {
                    let row = &guide.data[3 * mirror(y + dy, h) * w..][..3 * w];
                    for (o, &xx) in wrow.iter_mut().zip(&cols) {
                        *o = kernel.weight8(c, &row[3 * xx..3 * xx + 3]);
                        sum += *o as u32;
                    }
                }
                *inv = 1.0 / sum as f32;
            });
        debug_assert_eq!(weights.len(), pixels.len() * side);
        let mut rows = vec![false; h];
        for &p in &pixels {
            let y = p as isize / w as isize;
            for dy in -r..=r {
                rows[mirror(y + dy, h)] = true;
            }
        }
        Band {
            width: w,
            height: h,
            pixels,
            region,
            n_regions,
            radius: params.radius,
            weights,
            inv_sums,
            rows,
        }
    }

    pub fn len(&self) -> usize {
        self.pixels.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }

    /// Per row, whether [`Band::guided_means`] reads it (the others need not be computed).
    pub fn rows(&self) -> &[bool] {
        &self.rows
    }

    /// Per band pixel, the colour-weighted mean of `response` (reference geometry) over its
    /// window.
    pub fn guided_means(&self, response: &Plane) -> Vec<f32> {
        let (w, h) = (self.width, self.height);
        assert_eq!((response.width, response.height), (w, h));
        let r = self.radius as isize;
        let side = (2 * self.radius + 1).pow(2);
        self.pixels
            .par_iter()
            .zip(self.weights.par_chunks(side))
            .zip(&self.inv_sums)
            .map(|((&p, wts), &inv)| {
                let (x, y) = ((p as usize % w) as isize, (p as usize / w) as isize);
                if x >= r && x + r < w as isize {
                    let (x, r) = (x as usize, r as usize);
                    return interior_window_sum(wts, &response.data, w, h, x, y, r) * inv;
                }
                let (mut s, mut t) = (0f32, 0);
                for dy in -r..=r {
                    let row = &response.data[mirror(y + dy, h) * w..][..w];
                    for dx in -r..=r {
                        s += wts[t] as f32 * row[mirror(x + dx, w)];
                        t += 1;
                    }
                }
                s * inv
            })
            .collect()
    }
}

crate::avx2_kernel! {
    /// Σ of `wts` (row-major, (2r+1)² of them) times the window of `response` (w × h)
    /// around (x, y), for x at least r from both sides: each window row is one contiguous
    /// slice, summed in eight lanes (a single running sum is a chain of dependent additions
    /// that does not vectorise), the lanes carried across the rows.
    fn interior_window_sum(
        wts: &[u8],
        response: &[f32],
        w: usize,
        h: usize,
        x: usize,
        y: isize,
        r: usize,
    ) -> f32 {
        const L: usize = 8;
        let side = 2 * r + 1;
        let (mut lanes, mut tail) = ([0f32; L], [0f32; L]);
        for (dy, wrow) in (-(r as isize)..=r as isize).zip(wts.chunks_exact(side)) {
            let row = &response[mirror(y + dy, h) * w..][..w];
            let row = &row[x - r..][..side];
            let (wc, rc) = (wrow.chunks_exact(L), row.chunks_exact(L));
            for (t, (&a, &b)) in tail
                .iter_mut()
                .zip(wc.remainder().iter().zip(rc.remainder()))
            {
                *t += a as f32 * b;
            }
            for (a, b) in wc.zip(rc) {
                for l in 0..L {
                    lanes[l] += a[l] as f32 * b[l];
                }
            }
        }
        let mut s = 0f32;
        for (a, b) in lanes.iter().zip(&tail) {
            s += a + b;
        }
        s
    }
}

/// Σ over R, G, B of ML² (ML = |2v − v₋ₓ − v₊ₓ| + |2v − v₋ᵧ − v₊ᵧ|, mirrored borders) on the
/// working grid, times `gain`² (the frame's exposure normalisation): of the frame itself, or
/// of its `factor`×`factor` block means (partial at the right and bottom) on a coarser grid,
/// so that the measure works at the grid's own scale. Only the grid rows `rows` marks are
/// computed (the others are 0). The frame is `height` rows high; `rgb` may hold only its
/// first `frame_rows_read` rows.
pub fn colour_response(
    rgb: &RgbImage,
    height: usize,
    gain: f32,
    factor: usize,
    rows: &[bool],
) -> Plane {
    let w = rgb.width;
    response_blocks::<3, u8>(w, height, gain, factor, rows, |y| {
        &rgb.data[3 * y * w..3 * (y + 1) * w]
    })
}

/// [`colour_response`] of a grey frame (a source without colour), from its luma.
pub(crate) fn grey_response(
    luma: &Plane,
    height: usize,
    gain: f32,
    factor: usize,
    rows: &[bool],
) -> Plane {
    let w = luma.width;
    response_blocks::<1, f32>(w, height, gain, factor, rows, |y| {
        &luma.data[y * w..(y + 1) * w]
    })
}

/// How many of a frame's first rows (of `height`) [`colour_response`] reads for the grid
/// rows `rows` marks: each grid row's block of `factor` rows, and the blocks (rows, at
/// factor 1) above and below for the Laplacian.
pub(crate) fn frame_rows_read(height: usize, factor: usize, rows: &[bool]) -> usize {
    rows.iter()
        .rposition(|&r| r)
        .map_or(0, |y| ((y + 2) * factor.max(1)).min(height))
}

/// A sample that converts to f32 (u8 colour, f32 luma).
trait Sample: Copy + Sync {
    fn f(self) -> f32;

    /// Per sample, ML² = (|2c − l − r| + |2c − u − d|)² of the samples `c` and their
    /// neighbours left, right, up and down.
    #[inline(always)]
    fn ml2(c: &[Self], l: &[Self], r: &[Self], u: &[Self], d: &[Self], out: &mut [f32]) {
        for (e, ((((&c, &l), &r), &u), &d)) in
            out.iter_mut().zip(c.iter().zip(l).zip(r).zip(u).zip(d))
        {
            let ml = modified_laplacian(c.f(), l.f(), r.f(), u.f(), d.f());
            *e = ml * ml;
        }
    }

    /// Adds each row's samples (`C` interleaved channels) to their `factor`-wide block's
    /// cell of `cells`, rows in order, then pixels left to right.
    #[inline(always)]
    fn add_to_blocks<'a, const C: usize>(
        rows: impl Iterator<Item = &'a [Self]>,
        factor: usize,
        cells: &mut [f32],
    ) where
        Self: 'a,
    {
        for row in rows {
            for (x, px) in row.chunks_exact(C).enumerate() {
                let b = C * (x / factor);
                for c in 0..C {
                    cells[b + c] += px[c].f();
                }
            }
        }
    }
}
impl Sample for u8 {
    /// In integers: a block's sum is below 2²⁴ (255 × factor² for factors up to 256), so
    /// the f32 sums are exact in any order and this is the same value bit for bit.
    #[inline(always)]
    fn add_to_blocks<'a, const C: usize>(
        rows: impl Iterator<Item = &'a [u8]>,
        factor: usize,
        cells: &mut [f32],
    ) {
        // The rows summed per sample first (contiguous: it vectorises), then each block's
        // samples of that sum.
        let mut acc: Vec<u32> = Vec::new();
        for row in rows {
            acc.resize(row.len(), 0);
            for (a, &v) in acc.iter_mut().zip(row) {
                *a += v as u32;
            }
        }
        let span = C * factor;
        for (cell, block) in cells.chunks_exact_mut(C).zip(acc.chunks(span)) {
            let mut sum = [0u32; C];
            for px in block.chunks_exact(C) {
                for c in 0..C {
                    sum[c] += px[c];
                }
            }
            for c in 0..C {
                cell[c] += sum[c] as f32;
            }
        }
    }

    #[inline(always)]
    fn f(self) -> f32 {
        self as f32
    }

    /// In integers: every term is an integer below 2²⁴ (ML ≤ 1020, ML² ≤ 1 040 400), so
    /// the f32 arithmetic is exact and this is the same value bit for bit, in lanes of i32
    /// ([`ml2_u8`]).
    #[inline(always)]
    fn ml2(c: &[u8], l: &[u8], r: &[u8], u: &[u8], d: &[u8], out: &mut [f32]) {
        ml2_u8(c, l, r, u, d, out)
    }
}

crate::avx2_kernel! {
    /// The squared modified Laplacian of 8-bit samples: centre `c`, left `l`, right `r`, up
    /// `u`, down `d`.
    fn ml2_u8(c: &[u8], l: &[u8], r: &[u8], u: &[u8], d: &[u8], out: &mut [f32]) {
        let n = out.len();
        let (c, l, r, u, d) = (&c[..n], &l[..n], &r[..n], &u[..n], &d[..n]);
        for j in 0..n {
            let v = 2 * c[j] as i32;
            let ml = (v - l[j] as i32 - r[j] as i32).abs() + (v - u[j] as i32 - d[j] as i32).abs();
            out[j] = (ml * ml) as f32;
        }
    }
}

impl Sample for f32 {
    #[inline(always)]
    fn f(self) -> f32 {
        self
    }
}

/// One row of Σ_c ML² for `C` interleaved channels; the rows above and below are given
/// (mirrored by the caller), the columns are mirrored here.
#[inline]
fn ml2_row<const C: usize, T: Sample>(up: &[T], mid: &[T], dn: &[T], out: &mut [f32]) {
    let w = out.len();
    let at = |x: usize, xl: usize, xr: usize| -> f32 {
        let mut s = 0f32;
        for c in 0..C {
            let ml = modified_laplacian(
                mid[C * x + c].f(),
                mid[C * xl + c].f(),
                mid[C * xr + c].f(),
                up[C * x + c].f(),
                dn[C * x + c].f(),
            );
            s += ml * ml;
        }
        s
    };
    // Half-sample mirror ([`mirror`]): column −1 is column 0, column w is column w − 1.
    if w < 2 {
        if w == 1 {
            out[0] = at(0, 0, 0);
        }
        return;
    }
    out[0] = at(0, 0, 1);
    out[w - 1] = at(w - 1, w - 2, w - 1);
    // The interior in blocks: each channel's ML² over the interleaved samples (its horizontal
    // neighbours are C samples away, so the loop is contiguous and vectorises), then summed
    // per pixel in channel order, as `at` does.
    const B: usize = 64;
    let mut e = [0f32; 4 * B];
    let mut x0 = 1;
    while x0 + 1 < w {
        let n = B.min(w - 1 - x0);
        let (j0, len) = (C * x0, n * C);
        // Sliced once, so that the loop has no bounds checks and vectorises.
        let (l, c, r) = (
            &mid[j0 - C..][..len],
            &mid[j0..][..len],
            &mid[j0 + C..][..len],
        );
        let (u, d) = (&up[j0..][..len], &dn[j0..][..len]);
        T::ml2(c, l, r, u, d, &mut e[..len]);
        for (t, o) in out[x0..x0 + n].iter_mut().enumerate() {
            let mut s = 0f32;
            for c in 0..C {
                s += e[C * t + c];
            }
            *o = s;
        }
        x0 += n;
    }
}

fn response_blocks<'a, const C: usize, T: Sample + 'a>(
    w: usize,
    h: usize,
    gain: f32,
    factor: usize,
    rows: &[bool],
    row: impl Fn(usize) -> &'a [T] + Sync,
) -> Plane {
    let factor = factor.max(1);
    let (lw, lh) = (w.div_ceil(factor), h.div_ceil(factor));
    assert_eq!(rows.len(), lh);
    let g2 = gain * gain;
    // Every row is written (those not requested with zeros): a pooled buffer will do.
    let mut out = buffers::take_f32(lw * lh);
    if factor == 1 {
        ml2_rows::<C, T>(&mut out, w, h, rows, g2, &row);
        return Plane::from_vec(w, h, out);
    }
    // The block means of the rows the requested rows' stencils read.
    let need: Vec<bool> = (0..lh)
        .map(|y| (-1..=1).any(|d| rows[mirror(y as isize + d, lh)]))
        .collect();
    // Only the rows needed are written and read: a pooled buffer will do (no fresh pages).
    let mut low = buffers::take_f32(C * lw * lh);
    low.par_chunks_mut(C * lw)
        .enumerate()
        .filter(|(by, _)| need[*by])
        .for_each(|(by, o)| {
            o.fill(0.0);
            let (y0, y1) = (by * factor, ((by + 1) * factor).min(h));
            T::add_to_blocks::<C>((y0..y1).map(&row), factor, o);
            for (bx, cell) in o.chunks_exact_mut(C).enumerate() {
                let bw = ((bx + 1) * factor).min(w) - bx * factor;
                let inv = 1.0 / (bw * (y1 - y0)) as f32;
                cell.iter_mut().for_each(|v| *v *= inv);
            }
        });
    ml2_rows::<C, f32>(&mut out, lw, lh, rows, g2, &|y| {
        &low[C * lw * y..C * lw * (y + 1)]
    });
    buffers::give_f32(low);
    Plane::from_vec(lw, lh, out)
}

/// The rows `rows` marks of `out` (w × h) set to [`ml2_row`] of the image whose row y is
/// `row(y)` (rows mirrored at the borders), times `g2`.
fn ml2_rows<'a, const C: usize, T: Sample + 'a>(
    out: &mut [f32],
    w: usize,
    h: usize,
    rows: &[bool],
    g2: f32,
    row: &(impl Fn(usize) -> &'a [T] + Sync),
) {
    out.par_chunks_mut(w.max(1)).enumerate().for_each(|(y, o)| {
        if !rows[y] {
            o.fill(0.0);
            return;
        }
        let (up, dn) = (
            row(mirror(y as isize - 1, h)),
            row(mirror(y as isize + 1, h)),
        );
        ml2_row::<C, T>(up, row(y), dn, o);
        o.iter_mut().for_each(|v| *v *= g2);
    });
}

/// A band pixel's focus curve, summarised.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct CurvePeak {
    /// Peak position (focus steps): the windowed Gaussian fit around the argmax.
    pub index: f32,
    /// Maximum over the curve's median (∞ for a zero median under a positive peak).
    pub ratio: f32,
    /// The argmax is not at an end of the bracket.
    pub interior: bool,
}

/// The peak of one curve (values per focus step) by the same ±2-step window fit as the
/// measured pixels.
pub(crate) fn curve_peak(curve: &[f32]) -> CurvePeak {
    let n = curve.len();
    let (k, max) = curve
        .iter()
        .copied()
        .enumerate()
        .fold(
            (0, f32::NEG_INFINITY),
            |b, (i, v)| if v > b.1 { (i, v) } else { b },
        );
    let median = median(&mut curve.to_vec()).unwrap_or(0.0);
    let ratio = if median > 0.0 {
        max / median
    } else if max > 0.0 {
        f32::INFINITY
    } else {
        0.0
    };
    let samples: Vec<(f32, f32)> = (k.saturating_sub(2)..(k + 3).min(n))
        .map(|i| (i as f32 - k as f32, curve[i]))
        .collect();
    let (t, _) = gaussian_fit_mean_sigma(&samples);
    CurvePeak {
        index: k as f32 + t,
        ratio,
        interior: k > 0 && k + 1 < n,
    }
}

/// What the band's second measurement did (`apply`, step 3 of the module doc).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EdgeReport {
    /// Pixels measured again.
    pub band: usize,
    /// Of them, those that became measured pixels (the region's own edge).
    pub measured: usize,
    /// Measured pixels that became pixels to fill (the neighbour's edge or texture).
    pub dropped: usize,
    /// The widest apertures' frames measured (their responses made in the focus pass, or
    /// the frames read again after it).
    pub frames: usize,
}

/// Step 3 of the module doc, in place: `curves` holds each band pixel's curve over the `n`
/// focus steps (band pixel j at `j·n ..`). A kept peak gets the median confidence of the
/// measured pixels.
pub(crate) fn apply(
    initial: &mut [f32],
    confidence: &mut [f32],
    guide: &RgbImage,
    band: &Band,
    curves: &[f32],
    n: usize,
    params: &EdgeParams,
) -> EdgeReport {
    let (w, h) = (band.width, band.height);
    assert_eq!(curves.len(), band.len() * n);
    let kernel = ColourKernel::new(params.colour_sigma);
    let px = |i: usize| &guide.data[3 * i..3 * i + 3];
    let reach = params.radius + 1;
    let (init, conf): (&[f32], &[f32]) = (initial, confidence);
    let decisions: Vec<Option<f32>> = band
        .pixels
        .par_iter()
        .zip(curves.par_chunks(n.max(1)))
        .map(|(&p, curve)| {
            let peak = curve_peak(curve);
            if !(peak.interior && peak.ratio >= params.min_peak_ratio) {
                return None;
            }
            let p = p as usize;
            let (x, y) = (p % w, p / w);
            // The depth across the colour edge: measured pixels weighted by how different
            // their colour is.
            let mut across: Vec<(f32, f32)> = Vec::new();
            for yy in y.saturating_sub(reach)..(y + reach + 1).min(h) {
                for xx in x.saturating_sub(reach)..(x + reach + 1).min(w) {
                    let q = yy * w + xx;
                    if conf[q] > 0.0 && init[q].is_finite() {
                        across.push((init[q], 1.0 - kernel.weight(px(p), px(q))));
                    }
                }
            }
            let total: f32 = across.iter().map(|a| a.1).sum();
            if !(total >= 1.0) {
                return None;
            }
            across.sort_by(|a, b| a.0.total_cmp(&b.0));
            let mut run = 0f32;
            let median = across
                .iter()
                .find(|a| {
                    run += a.1;
                    run >= total / 2.0
                })
                .map_or(across[across.len() - 1].0, |a| a.0);
            ((peak.index - median).abs() > params.owner_tolerance).then_some(peak.index)
        })
        .collect();
    // A region is filled from its own edges only when enough of them were found; else its
    // band is left as it was.
    let mut kept = vec![0usize; band.n_regions + 1];
    for (d, &r) in decisions.iter().zip(&band.region) {
        if d.is_some() {
            kept[r as usize] += 1;
        }
    }
    let min_kept = 2 * params.radius + 1;
    let mut measured: Vec<f32> = confidence.iter().copied().filter(|&c| c > 0.0).collect();
    let kept_confidence = median(&mut measured).unwrap_or(1.0);
    let mut report = EdgeReport {
        band: band.len(),
        ..EdgeReport::default()
    };
    for ((&p, d), &r) in band.pixels.iter().zip(decisions).zip(&band.region) {
        if kept[r as usize] < min_kept {
            continue;
        }
        let p = p as usize;
        match d {
            Some(v) => {
                initial[p] = v;
                confidence[p] = kept_confidence;
                report.measured += 1;
            }
            None => {
                if confidence[p] > 0.0 {
                    report.dropped += 1;
                }
                confidence[p] = 0.0;
            }
        }
    }
    report
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_rng::Lcg;

    fn noise_rgb(w: usize, h: usize, seed: u64) -> RgbImage {
        let mut g = Lcg(seed);
        RgbImage::from_vec(
            w,
            h,
            (0..3 * w * h).map(|_| (g.next() * 255.0) as u8).collect(),
        )
    }

    /// The plain definition: block means of the colour, then Σ_c ML² per grid pixel with
    /// mirrored borders.
    fn response_plain(rgb: &RgbImage, gain: f32, factor: usize) -> Plane {
        let (w, h) = (rgb.width, rgb.height);
        let (lw, lh) = (w.div_ceil(factor), h.div_ceil(factor));
        let mut low = vec![0f64; 3 * lw * lh];
        for b in 0..lw * lh {
            let (bx, by) = (b % lw, b / lw);
            let mut k = 0usize;
            for y in by * factor..((by + 1) * factor).min(h) {
                for x in bx * factor..((bx + 1) * factor).min(w) {
                    for c in 0..3 {
                        low[3 * b + c] += rgb.data[3 * (y * w + x) + c] as f64;
                    }
                    k += 1;
                }
            }
            for c in 0..3 {
                low[3 * b + c] /= k as f64;
            }
        }
        let v = |x: isize, y: isize, c: usize| low[3 * (mirror(y, lh) * lw + mirror(x, lw)) + c];
        let out: Vec<f32> = (0..lw * lh)
            .map(|i| {
                let (x, y) = ((i % lw) as isize, (i / lw) as isize);
                let s: f64 = (0..3)
                    .map(|c| {
                        let ml = (2.0 * v(x, y, c) - v(x - 1, y, c) - v(x + 1, y, c)).abs()
                            + (2.0 * v(x, y, c) - v(x, y - 1, c) - v(x, y + 1, c)).abs();
                        ml * ml
                    })
                    .sum();
                s as f32 * gain * gain
            })
            .collect();
        Plane::from_vec(lw, lh, out)
    }

    /// The integer kernels for 8-bit colour give the f32 kernels' values bit for bit, at
    /// the extremes of the range too.
    #[test]
    fn byte_kernels_equal_the_float_ones() {
        let floats = |rows: &[Vec<u8>]| -> Vec<Vec<f32>> {
            rows.iter()
                .map(|r| r.iter().map(|&b| b as f32).collect())
                .collect()
        };
        let mut g = Lcg(5);
        for len in [0usize, 1, 7, 64, 200] {
            let v: Vec<Vec<u8>> = (0..5)
                .map(|s| {
                    (0..len)
                        .map(|i| match (i + s) % 7 {
                            0 => 0,
                            1 => 255,
                            _ => (g.next() * 255.0) as u8,
                        })
                        .collect()
                })
                .collect();
            let f = floats(&v);
            let (mut a, mut b) = (vec![0f32; len], vec![0f32; len]);
            u8::ml2(&v[0], &v[1], &v[2], &v[3], &v[4], &mut a);
            f32::ml2(&f[0], &f[1], &f[2], &f[3], &f[4], &mut b);
            assert_eq!(a, b, "ML² at length {len}");
            // The portable copy too (the call above takes AVX2 where the CPU has it).
            crate::simd::plain(|| ml2_u8(&v[0], &v[1], &v[2], &v[3], &v[4], &mut a));
            assert_eq!(a, b, "portable ML² at length {len}");
        }
        for (w, factor) in [(1usize, 1usize), (23, 4), (24, 4), (9, 3), (5, 7)] {
            let rows: Vec<Vec<u8>> = (0..factor)
                .map(|y| {
                    (0..3 * w)
                        .map(|i| {
                            if (i + y) % 5 == 0 {
                                255
                            } else {
                                (i * 37 % 256) as u8
                            }
                        })
                        .collect()
                })
                .collect();
            let rows_f = floats(&rows);
            let cells = 3 * w.div_ceil(factor);
            let (mut a, mut b) = (vec![0f32; cells], vec![0f32; cells]);
            u8::add_to_blocks::<3>(rows.iter().map(|r| &r[..]), factor, &mut a);
            f32::add_to_blocks::<3>(rows_f.iter().map(|r| &r[..]), factor, &mut b);
            assert_eq!(a, b, "block sums {w} px, factor {factor}");
        }
    }

    #[test]
    fn colour_response_matches_its_plain_definition() {
        for (w, h, factor) in [
            (23usize, 17usize, 1usize),
            (23, 17, 3),
            (1, 5, 1),
            (8, 1, 2),
        ] {
            let rgb = noise_rgb(w, h, 7 + w as u64);
            let lh = h.div_ceil(factor);
            // Every other grid row requested: those match, the rest stay 0.
            let rows: Vec<bool> = (0..lh).map(|y| y % 2 == 0).collect();
            let fast = colour_response(&rgb, rgb.height, 1.3, factor, &rows);
            let plain = response_plain(&rgb, 1.3, factor);
            assert_eq!((fast.width, fast.height), (plain.width, plain.height));
            for (i, (&a, &b)) in fast.data.iter().zip(&plain.data).enumerate() {
                let want = if rows[i / fast.width] { b } else { 0.0 };
                assert!(
                    (a - want).abs() <= 1e-4 * want.max(1.0),
                    "{w}x{h}/{factor} at {i}: {a} vs {want}"
                );
            }
            // The frame's first frame_rows_read rows give the same response.
            for last in 0..lh {
                let rows: Vec<bool> = (0..lh).map(|y| y <= last && y % 2 == last % 2).collect();
                let need = frame_rows_read(h, factor, &rows);
                assert!(need <= h);
                let top = RgbImage::from_vec(w, need, rgb.data[..3 * w * need].to_vec());
                let whole = colour_response(&rgb, h, 1.3, factor, &rows);
                assert_eq!(colour_response(&top, h, 1.3, factor, &rows), whole);
            }
        }
        // A grey frame is the one-channel case of the same definition.
        let luma = Plane::from_vec(3, 3, vec![0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]);
        let g = grey_response(&luma, luma.height, 2.0, 1, &[true; 3]);
        // Centre: ML = 2 + 2 = 4, squared, times gain² = 4.
        assert_eq!(g.data[4], 64.0);
        // Left of it: |2·0 − 0 − 1| (column −1 mirrors to column 0), squared, times 4.
        assert_eq!(g.data[3], 4.0);
    }

    #[test]
    fn guided_means_match_the_plain_window_sum() {
        // Small windows (all in the lanes' tail) and wide ones (whole lanes), near the
        // borders (mirrored) and inside.
        for (w, h, focus_radius) in [(19usize, 13usize, 1usize), (61, 41, 4)] {
            guided_means_case(w, h, focus_radius);
        }
    }

    fn guided_means_case(w: usize, h: usize, focus_radius: usize) {
        let guide = noise_rgb(w, h, 3);
        let mut g = Lcg(11);
        let response = Plane::from_vec(w, h, (0..w * h).map(|_| g.next()).collect());
        // Unreliable: a block touching the border, so that band windows are mirrored.
        let b = 9.max(6 * focus_radius);
        let confidence: Vec<f32> = (0..w * h)
            .map(|i| if i % w < b && i / w < b { 0.0 } else { 1.0 })
            .collect();
        // (A noise guide is all texture: every region counts here.)
        let params = EdgeParams {
            min_share: 0.0,
            max_region_texture: f32::INFINITY,
            ..EdgeParams::for_focus_radius(focus_radius)
        };
        let band = Band::select(&confidence, &guide, &params);
        assert!(!band.is_empty());
        let kernel = ColourKernel::new(params.colour_sigma);
        let r = params.radius as isize;
        let means = band.guided_means(&response);
        let plain = crate::simd::plain(|| band.guided_means(&response));
        let bits = |v: &[f32]| {
            v.iter()
                .map(|&x| crate::simd::value_bits(x))
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&means), bits(&plain), "AVX2 and baseline copies");
        for (&p, &m) in band.pixels.iter().zip(&means) {
            let (x, y) = ((p as usize % w) as isize, (p as usize / w) as isize);
            let c = &guide.data[3 * p as usize..3 * p as usize + 3];
            let (mut s, mut t) = (0f64, 0f64);
            for dy in -r..=r {
                for dx in -r..=r {
                    let q = mirror(y + dy, h) * w + mirror(x + dx, w);
                    let wt = kernel.weight8(c, &guide.data[3 * q..3 * q + 3]) as f64;
                    s += wt * response.data[q] as f64;
                    t += wt;
                }
            }
            assert!(
                ((s / t) as f32 - m).abs() < 1e-5,
                "pixel {p}: {m} vs {}",
                s / t
            );
        }
    }

    #[test]
    fn curve_peak_finds_a_gaussian_and_flags_the_ends() {
        let curve: Vec<f32> = (0..20)
            .map(|k| 0.1 + 5.0 * (-((k as f32 - 8.3).powi(2)) / (2.0 * 1.5f32.powi(2))).exp())
            .collect();
        let p = curve_peak(&curve);
        assert!((p.index - 8.3).abs() < 0.15, "{p:?}");
        assert!(p.interior && p.ratio > 10.0);
        let rising: Vec<f32> = (0..10).map(|k| k as f32).collect();
        let p = curve_peak(&rising);
        assert!(!p.interior && p.index >= 8.0);
        let flat = curve_peak(&[2.0; 9]);
        assert_eq!(flat.ratio, 1.0);
        assert_eq!(curve_peak(&[0.0; 5]).ratio, 0.0);
    }

    #[test]
    fn wide_apertures_take_the_widest_within_the_span() {
        let p = EdgeParams::for_focus_radius(3);
        let f = [3.5, 4.5, 5.6, 6.3, 8.0];
        assert_eq!(wide_apertures(Some(&f), 5, &p), vec![0, 1, 2]);
        // Unordered f-numbers, one beyond 1.6 × the widest.
        let f = [8.0, 2.8, 5.0, 3.2];
        assert_eq!(wide_apertures(Some(&f), 4, &p), vec![1, 3]);
        let f = [8.0, 2.8, 4.0, 3.2];
        assert_eq!(wide_apertures(Some(&f), 4, &p), vec![1, 3, 2]);
        assert_eq!(wide_apertures(None, 2, &p), vec![0, 1]);
        assert_eq!(wide_apertures(Some(&[2.0]), 3, &p), vec![0, 1, 2]);
    }

    #[test]
    fn small_unreliable_specks_are_not_regions() {
        let (w, h) = (10usize, 6usize);
        let mut conf = vec![1f32; w * h];
        // A 3 × 3 region and a 2-pixel speck.
        for y in 1..4 {
            for x in 1..4 {
                conf[y * w + x] = 0.0;
            }
        }
        conf[2 * w + 7] = 0.0;
        conf[2 * w + 8] = 0.0;
        let labels = large_regions(&conf, w, h, 9);
        assert!(labels[2 * w + 2] > 0 && labels[w + 1] == labels[3 * w + 3]);
        assert_eq!(labels[2 * w + 7], 0);
        assert_eq!(labels[0], 0);
        assert_eq!(large_regions(&conf, w, h, 10)[2 * w + 2], 0);
    }

    /// Of two unreliable regions in a textured image, only the one that is plain in the
    /// guide counts.
    #[test]
    fn only_regions_without_texture_in_the_guide_count() {
        let (w, h) = (40usize, 20usize);
        let mut guide = noise_rgb(w, h, 9);
        let mut conf = vec![1f32; w * h];
        for y in 4..16 {
            for x in 3..15 {
                conf[y * w + x] = 0.0; // textured (noise) region
            }
            for x in 24..36 {
                conf[y * w + x] = 0.0; // plain region
                guide.data[3 * (y * w + x)..3 * (y * w + x) + 3].copy_from_slice(&[90, 140, 60]);
            }
        }
        let params = EdgeParams::for_focus_radius(1);
        let mut regions = large_regions(&conf, w, h, 9);
        assert!(regions[8 * w + 8] > 0 && regions[8 * w + 30] > 0);
        textureless_only(&mut regions, &conf, &guide, &params);
        assert_eq!(regions[8 * w + 8], 0);
        assert!(regions[8 * w + 30] > 0);
    }

    /// A plain square (unreliable) on a textured background of another colour: the band is
    /// the square's colour along its outline; its measured rim whose peak is the
    /// background's is dropped, the side whose peak differs is kept, and a region with too
    /// few kept pixels is left as it was.
    #[test]
    fn the_band_follows_the_region_colour_and_the_ownership_rule_decides() {
        let (w, h) = (40usize, 30usize);
        let mut g = Lcg(5);
        let square = |x: usize, y: usize| (10..30).contains(&x) && (8..22).contains(&y);
        let guide = RgbImage::from_vec(
            w,
            h,
            (0..w * h)
                .flat_map(|i| {
                    if square(i % w, i / w) {
                        [200u8, 60, 200]
                    } else {
                        let v = (40.0 + 60.0 * g.next()) as u8;
                        [v, v, 40]
                    }
                })
                .collect(),
        );
        // Measured everywhere but the square's interior (a 2-px measured rim remains).
        let inner = |x: usize, y: usize| (12..28).contains(&x) && (10..20).contains(&y);
        let mut confidence: Vec<f32> = (0..w * h)
            .map(|i| if inner(i % w, i / w) { 0.0 } else { 1.0 })
            .collect();
        let mut initial = vec![12f32; w * h];
        let params = EdgeParams::for_focus_radius(1);
        let band = Band::select(&confidence, &guide, &params);
        for &p in &band.pixels {
            let (x, y) = (p as usize % w, p as usize / w);
            assert!(square(x, y), "({x},{y}) is background but in the band");
        }
        assert!(band
            .pixels
            .iter()
            .any(|&p| !inner(p as usize % w, p as usize / w)));
        // Curves: the square's left half peaks at the background's depth (12: the
        // neighbour's edge), its right half at 5 (its own).
        let n = 20;
        let gauss = |mu: f32| -> Vec<f32> {
            (0..n)
                .map(|k| 0.05 + (-((k as f32 - mu).powi(2)) / 2.0).exp())
                .collect()
        };
        let curves: Vec<f32> = band
            .pixels
            .iter()
            .flat_map(|&p| gauss(if (p as usize % w) < 20 { 12.0 } else { 5.0 }))
            .collect();
        let before = (initial.clone(), confidence.clone());
        let report = apply(
            &mut initial,
            &mut confidence,
            &guide,
            &band,
            &curves,
            n,
            &params,
        );
        assert!(report.measured > 0 && report.dropped > 0, "{report:?}");
        // Left: all to fill. Right: kept at 5 where the background is within reach (the
        // depth across is known there), else to fill; never the old value.
        let mut kept_right = 0;
        for &p in &band.pixels {
            let p = p as usize;
            if p % w < 20 {
                assert_eq!(confidence[p], 0.0, "left band pixel {p} kept");
            } else if confidence[p] > 0.0 {
                assert!((initial[p] - 5.0).abs() < 0.1, "pixel {p}: {}", initial[p]);
                kept_right += 1;
            }
        }
        assert_eq!(kept_right, report.measured);
        // Next to the square's right outline (x = 28, 29: the measured rim) all are kept.
        for y in 9..21 {
            assert!(confidence[y * w + 29] > 0.0 && (initial[y * w + 29] - 5.0).abs() < 0.1);
        }
        // Outside the band nothing changed.
        for i in 0..w * h {
            if !band.pixels.contains(&(i as u32)) {
                assert_eq!((initial[i], confidence[i]), (before.0[i], before.1[i]));
            }
        }
        // With every peak the neighbour's, nothing is kept and the band stays as it was.
        let curves: Vec<f32> = band.pixels.iter().flat_map(|_| gauss(12.0)).collect();
        let (mut i2, mut c2) = before.clone();
        let report = apply(&mut i2, &mut c2, &guide, &band, &curves, n, &params);
        assert_eq!((report.measured, report.dropped), (0, 0));
        assert_eq!((i2, c2), before);
    }
}
