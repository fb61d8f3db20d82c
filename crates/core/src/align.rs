//! Alignment for focus breathing (docs/design.md#registration): per focus step a
//! similarity without rotation, a scale s about the image centre c plus a shift t, mapping
//! reference coordinates (focus step 0) to the frame's own: x_k = c + s_k (x₀ − c) + t_k.
//! Units: pixels; s is unitless.
//!
//! Estimated by Gauss–Newton Lucas–Kanade (forward additive) on luma, coarse to fine over a
//! box-filtered pyramid, with both images lightly smoothed at every level so that the small
//! blur difference between neighbouring focus steps does not bias it. Neighbouring steps are
//! registered (at the narrowest aperture, whose depth of field makes them most alike), seeded
//! by the lens model's breathing when focal length and focus distances are known, and each
//! step is then refined against the reference ([`StepRegistration`]).

use rayon::prelude::*;

use crate::focus_measure::SampleGrid;
use crate::image::{Luma, LumaCodes, Plane, RgbImage};

/// x_frame = c + scale · (x_ref − c) + (tx, ty).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Similarity {
    /// The scale s about the centre (1: none; unitless).
    pub scale: f64,
    /// The shift t in x after the scaling, pixels.
    pub tx: f64,
    /// The shift t in y after the scaling, pixels.
    pub ty: f64,
}

impl Similarity {
    /// No change: scale 1, no shift.
    pub const IDENTITY: Similarity = Similarity {
        scale: 1.0,
        tx: 0.0,
        ty: 0.0,
    };

    /// `self` after `first`: x → self(first(x)) (both about the same centre).
    pub fn after(&self, first: &Similarity) -> Similarity {
        Similarity {
            scale: self.scale * first.scale,
            tx: self.scale * first.tx + self.tx,
            ty: self.scale * first.ty + self.ty,
        }
    }

    /// The same transform for an image `factor` times smaller (pyramid level).
    pub fn scaled(&self, factor: f64) -> Similarity {
        Similarity {
            scale: self.scale,
            tx: self.tx / factor,
            ty: self.ty / factor,
        }
    }

    /// The same transform of a `width` × `height` frame on the blocks of `grid` (its
    /// coordinates: block i centred at pixel s·i + [`SampleGrid::centre_offset`]), about the
    /// grid's own centre, as [`Resampler::new`] takes it for a plane of the grid's size.
    pub fn on_grid(&self, grid: &SampleGrid) -> Similarity {
        let s = grid.stride as f64;
        let o = grid.centre_offset();
        let (cx, cy) = centre(grid.width, grid.height);
        let (gx, gy) = centre(grid.cols(), grid.rows());
        // x_frame = c + a (p − c) + t at p = s g + o is, in grid coordinates (x − o) / s,
        // c' + a (g − c') + t / s about c' = (c − o) / s; about the grid's centre the
        // translation takes (1 − a)(c' − centre) more.
        let t = |t: f64, c: f64, g: f64| t / s + (1.0 - self.scale) * ((c - o) / s - g);
        Similarity {
            scale: self.scale,
            tx: t(self.tx, cx, gx),
            ty: t(self.ty, cy, gy),
        }
    }

    /// The reference point (x, y) in the frame's coordinates, about the centre (cx, cy)
    /// (pixels; see [`Similarity`]).
    #[inline]
    pub fn apply(&self, x: f64, y: f64, cx: f64, cy: f64) -> (f64, f64) {
        (
            cx + self.scale * (x - cx) + self.tx,
            cy + self.scale * (y - cy) + self.ty,
        )
    }
}

/// Image centre in pixel coordinates (pixel i is centred at i).
pub(crate) fn centre(width: usize, height: usize) -> (f64, f64) {
    ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0)
}

/// The per-pixel bilinear sample, borders clamped: the plain definition the separable warps
/// are tested against.
#[cfg(test)]
fn bilinear(p: &Plane, x: f64, y: f64) -> f32 {
    let (w, h) = (p.width, p.height);
    let x = x.clamp(0.0, (w - 1) as f64);
    let y = y.clamp(0.0, (h - 1) as f64);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
    let a = p.data[y0 * w + x0] * (1.0 - fx) + p.data[y0 * w + x1] * fx;
    let b = p.data[y1 * w + x0] * (1.0 - fx) + p.data[y1 * w + x1] * fx;
    a * (1.0 - fy) + b * fy
}

/// Bilinear taps along one axis: for each output coordinate, the two source indices and the
/// weight of the second. The similarity has no rotation, so x′ depends on x only and y′ on y
/// only, and a warp is separable into per-column and per-row taps.
fn axis_taps(n: usize, centre: f64, scale: f64, shift: f64) -> Vec<Tap> {
    (0..n)
        .map(|i| {
            let v = (centre + scale * (i as f64 - centre) + shift).clamp(0.0, (n - 1) as f64);
            let i0 = v.floor() as usize;
            Tap {
                i0: i0 as u32,
                i1: (i0 + 1).min(n - 1) as u32,
                f: (v - i0 as f64) as f32,
            }
        })
        .collect()
}

/// One bilinear tap pair along an axis, compact (12 bytes) so that a row's taps stay in cache.
#[derive(Clone, Copy, Debug)]
struct Tap {
    i0: u32,
    i1: u32,
    f: f32,
}

impl Tap {
    #[inline(always)]
    fn get(self) -> (usize, usize, f32) {
        (self.i0 as usize, self.i1 as usize, self.f)
    }
}

/// Per output coordinate along one axis, whether the sample at centre + scale·(i − centre)
/// + shift lies at least `margin` inside the border.
fn inside_margin(n: usize, centre: f64, scale: f64, shift: f64, margin: f64) -> Vec<bool> {
    (0..n)
        .map(|i| {
            let v = centre + scale * (i as f64 - centre) + shift;
            v >= margin && v <= (n - 1) as f64 - margin
        })
        .collect()
}

/// out(x) = frame(S(x)), bilinear, borders clamped.
pub fn warp(frame: &Plane, s: &Similarity) -> Plane {
    let (w, h) = (frame.width, frame.height);
    let resampler = Resampler::new(w, h, s);
    let mut out = vec![0f32; w * h];
    out.par_chunks_mut(w)
        .enumerate()
        .for_each_init(Vec::new, |scratch, (y, row)| {
            resampler.row(frame, y, scratch, row)
        });
    Plane::from_vec(w, h, out)
}

/// Samples frames through a similarity by its per-axis bilinear taps: whole rows of a plane
/// (so a warp can be fused into whatever consumes its rows, with no warped plane), or one
/// pixel at a time; RGB by rows blended once, then read at any pixels (for gathering colour
/// only where it is needed).
#[derive(Clone, Debug)]
pub struct Resampler {
    xs: Vec<Tap>,
    ys: Vec<Tap>,
    /// The row taps as runs of columns whose two taps are the column shifted by fixed
    /// offsets ([`Resampler::row`] reads them as shifted slices, no gather).
    runs: Vec<Run>,
    /// Each column's weight of its second tap (xs' f, contiguous).
    fx: Vec<f32>,
    /// `fx` three times a column, for the RGB rows' channels ([`Resampler::rgb_span`]).
    fx3: Vec<f32>,
    /// The row taps per block of 8 columns as two permutations of 8 consecutive samples
    /// (what the AVX2 row reads: two loads and two permutes a block, whatever the scale).
    blocks: Vec<Block>,
    /// Rows are sampled by blocks (with AVX2): the runs are short. Long runs (scales near 1)
    /// vectorise as they are, and are faster that way (docs/performance.md#registration).
    by_blocks: bool,
}

/// Columns 8b .. 8b + 8: their first taps are `p + ip[l]`, their second `q + iq[l]`, each
/// within 8 consecutive samples of the row; `p == u32::MAX` where they are not (scales over
/// 1 that spread the block's taps more widely, clamped borders), and the block is sampled
/// column by column.
#[derive(Clone, Copy, Debug)]
struct Block {
    p: u32,
    q: u32,
    /// Both permutations are the identity (the block lies within a run): plain loads.
    shifted: bool,
    ip: [u32; 8],
    iq: [u32; 8],
}

/// Rows whose runs are shorter than this on average are sampled by [`Block`]s.
const MIN_MEAN_RUN: usize = 48;

/// The [`Block`]s of the taps `xs`, for a row of `xs.len()` samples.
fn tap_blocks(xs: &[Tap]) -> Vec<Block> {
    let n = xs.len();
    xs.chunks_exact(8)
        .map(|c| {
            let window = |tap: fn(&Tap) -> u32| -> Option<(u32, [u32; 8])> {
                let base = c.iter().map(tap).min()?;
                let offsets: [u32; 8] = std::array::from_fn(|l| tap(&c[l]) - base);
                (offsets.iter().all(|&o| o < 8) && base as usize + 8 <= n)
                    .then_some((base, offsets))
            };
            match (window(|t| t.i0), window(|t| t.i1)) {
                (Some((p, ip)), Some((q, iq))) => {
                    let identity: [u32; 8] = std::array::from_fn(|l| l as u32);
                    let shifted = ip == identity && iq == identity;
                    Block {
                        p,
                        q,
                        shifted,
                        ip,
                        iq,
                    }
                }
                _ => Block {
                    p: u32::MAX,
                    q: 0,
                    shifted: false,
                    ip: [0; 8],
                    iq: [0; 8],
                },
            }
        })
        .collect()
}

/// Columns start..end, whose taps are x + d0 and x + d1.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Run {
    start: usize,
    end: usize,
    d0: isize,
    d1: isize,
}

/// The runs of [`Resampler::runs`] for the taps `xs`.
fn tap_runs(xs: &[Tap]) -> Vec<Run> {
    let mut runs: Vec<Run> = Vec::new();
    for (x, t) in xs.iter().enumerate() {
        let (d0, d1) = (t.i0 as isize - x as isize, t.i1 as isize - x as isize);
        match runs.last_mut() {
            Some(r) if r.d0 == d0 && r.d1 == d1 => r.end = x + 1,
            _ => runs.push(Run {
                start: x,
                end: x + 1,
                d0,
                d1,
            }),
        }
    }
    runs
}

impl Resampler {
    /// The taps of a `width` × `height` frame through `s` (about the frame's centre): the
    /// frame's sample for each pixel of the reference geometry, borders clamped.
    pub fn new(width: usize, height: usize, s: &Similarity) -> Self {
        let (cx, cy) = centre(width, height);
        let xs = axis_taps(width, cx, s.scale, s.tx);
        let runs = tap_runs(&xs);
        Resampler {
            by_blocks: runs.len() * MIN_MEAN_RUN > width,
            runs,
            fx: xs.iter().map(|t| t.f).collect(),
            fx3: xs.iter().flat_map(|t| [t.f; 3]).collect(),
            blocks: tap_blocks(&xs),
            xs,
            ys: axis_taps(height, cy, s.scale, s.ty),
        }
    }

    /// The two source rows that row `y` of the warped frame blends.
    pub fn source_rows(&self, y: usize) -> (usize, usize) {
        let (y0, y1, _) = self.ys[y].get();
        (y0, y1)
    }

    /// Row y of [`warp`]`(frame)` into `out`: the two source rows blended vertically into
    /// `scratch` (contiguous, so it vectorises), then two taps per pixel along the row. The
    /// same arithmetic as [`Resampler::sample`], so the two agree bit for bit.
    #[inline]
    pub fn row(&self, frame: &Plane, y: usize, scratch: &mut Vec<f32>, out: &mut [f32]) {
        resample_row(self, frame, y, scratch, out)
    }

    /// [`warp`]`(frame)` at one pixel.
    #[inline]
    pub fn sample(&self, frame: &Plane, x: usize, y: usize) -> f32 {
        self.sample_by(frame.width, |i| frame.data[i], x, y)
    }

    /// [`Resampler::sample`] of the frame `width` wide whose pixel i is `at(i)`.
    #[inline]
    pub fn sample_by(&self, width: usize, at: impl Fn(usize) -> f32, x: usize, y: usize) -> f32 {
        let w = width;
        let (y0, y1, fy) = self.ys[y].get();
        let (x0, x1, fx) = self.xs[x].get();
        let v = |xx: usize| {
            let (a, b) = (at(y0 * w + xx), at(y1 * w + xx));
            a + (b - a) * fy
        };
        let (a, b) = (v(x0), v(x1));
        a + (b - a) * fx
    }

    /// The vertical half of [`Resampler::sample_rgb`] for row y, every column: the two
    /// source rows blended into `scratch` (3 floats a pixel), for [`Resampler::rgb_at`].
    #[inline]
    pub fn rgb_row(&self, frame: &RgbImage, y: usize, scratch: &mut Vec<f32>) {
        resample_rgb_row(self, frame, y, scratch)
    }

    /// Pixels x0..x1 of the warped row whose [`Resampler::rgb_row`] is `row`, into `out` (3
    /// bytes a pixel): [`Resampler::rgb_at`] of each, by the runs of columns whose taps are
    /// the column shifted by fixed offsets, so that each run is one blend of contiguous
    /// slices (which vectorises), to the same bits.
    pub fn rgb_span(&self, row: &[f32], x0: usize, x1: usize, out: &mut [u8]) {
        assert!(x0 <= x1 && x1 <= self.xs.len() && out.len() == 3 * (x1 - x0));
        let first = self.runs.partition_point(|r| r.end <= x0);
        for r in self.runs[first..].iter().take_while(|r| r.start < x1) {
            let (a, b) = (r.start.max(x0), r.end.min(x1));
            let (p, q) = ((a as isize + r.d0) as usize, (a as isize + r.d1) as usize);
            let len = 3 * (b - a);
            lerp_bytes(
                &row[3 * p..3 * p + len],
                &row[3 * q..3 * q + len],
                &self.fx3[3 * a..3 * b],
                &mut out[3 * (a - x0)..3 * (b - x0)],
            );
        }
    }

    /// Pixel x of the warped row whose [`Resampler::rgb_row`] is `row`; equal to
    /// [`Resampler::sample_rgb`] there.
    #[inline]
    pub fn rgb_at(&self, row: &[f32], x: usize) -> [u8; 3] {
        let (x0, x1, fx) = self.xs[x].get();
        lerp_rgb(&row[3 * x0..3 * x0 + 3], &row[3 * x1..3 * x1 + 3], fx)
    }

    /// frame(S(x, y)), bilinear, rounded.
    #[inline]
    pub fn sample_rgb(&self, frame: &RgbImage, x: usize, y: usize) -> [u8; 3] {
        let w3 = 3 * frame.width;
        let (y0, y1, fy) = self.ys[y].get();
        let (x0, x1, fx) = self.xs[x].get();
        // The vertical blend of column xx, as rgb_row computes it.
        let v = |xx: usize| {
            [0, 1, 2].map(|c| {
                let (a, b) = (
                    frame.data[y0 * w3 + 3 * xx + c] as f32,
                    frame.data[y1 * w3 + 3 * xx + c] as f32,
                );
                a + (b - a) * fy
            })
        };
        lerp_rgb(&v(x0), &v(x1), fx)
    }
}

/// [`Resampler::row`]: with AVX2 by [`Block`]s, else by runs.
#[inline]
fn resample_row(rs: &Resampler, frame: &Plane, y: usize, scratch: &mut Vec<f32>, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    if rs.by_blocks && crate::simd::has_avx2() {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { resample_row_avx2(rs, frame, y, scratch, out) };
    }
    resample_row_by_runs(rs, frame, y, scratch, out)
}

crate::avx2_kernel! {
    /// [`resample_row`] by runs.
    fn resample_row_by_runs(
        rs: &Resampler,
        frame: &Plane,
        y: usize,
        scratch: &mut Vec<f32>,
        out: &mut [f32],
    ) {
        blend_rows(rs, frame, y, scratch);
        // Along a run both taps are shifted slices of the blended row: the loop vectorises.
        let v = &scratch[..];
        let shifted = |x: usize, d: isize| x.wrapping_add_signed(d);
        for r in &rs.runs {
            let (s, e) = (r.start, r.end);
            let p = &v[shifted(s, r.d0)..shifted(e, r.d0)];
            let q = &v[shifted(s, r.d1)..shifted(e, r.d1)];
            for (((o, &p), &q), &f) in out[s..e].iter_mut().zip(p).zip(q).zip(&rs.fx[s..e]) {
                *o = p + (q - p) * f;
            }
        }
    }
}

/// The vertical half of [`Resampler::row`]: row y's two source rows blended into `scratch`.
#[inline(always)]
fn blend_rows(rs: &Resampler, frame: &Plane, y: usize, scratch: &mut Vec<f32>) {
    let w = frame.width;
    let (y0, y1, fy) = rs.ys[y].get();
    let (r0, r1) = (
        &frame.data[y0 * w..(y0 + 1) * w],
        &frame.data[y1 * w..(y1 + 1) * w],
    );
    scratch.clear();
    scratch.extend(r0.iter().zip(r1).map(|(&a, &b)| a + (b - a) * fy));
}

/// [`resample_row`] with AVX2: the horizontal taps of 8 columns by two permutes of the
/// blended row ([`Block`]). A scale away from 1 cuts the runs short (at 0.93 a run is 14
/// columns), which the runs' loop then spends mostly in its scalar remainders.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn resample_row_avx2(
    rs: &Resampler,
    frame: &Plane,
    y: usize,
    scratch: &mut Vec<f32>,
    out: &mut [f32],
) {
    use std::arch::x86_64::*;
    blend_rows(rs, frame, y, scratch);
    let (v, w) = (&scratch[..], frame.width);
    // The resampler's width is the frame's: the blocks' loads stay within the blended row.
    assert!(out.len() >= w && rs.xs.len() == w && rs.fx.len() == w && rs.blocks.len() == w / 8);
    let column = |x: usize| {
        let (i0, i1, f) = rs.xs[x].get();
        let (p, q) = (v[i0], v[i1]);
        p + (q - p) * f
    };
    for (b, blk) in rs.blocks.iter().enumerate() {
        let x = 8 * b;
        if blk.p == u32::MAX {
            for (j, o) in out[x..x + 8].iter_mut().enumerate() {
                *o = column(x + j);
            }
            continue;
        }
        // SAFETY: a block's windows lie within the row (p + 8 ≤ xs.len() = w and q + 8 ≤ w,
        // tap_blocks, asserted above), and its columns x .. x + 8 within `out` and `fx`
        // (8 · blocks ≤ w).
        unsafe {
            let (mut p, mut q) = (
                _mm256_loadu_ps(v.as_ptr().add(blk.p as usize)),
                _mm256_loadu_ps(v.as_ptr().add(blk.q as usize)),
            );
            if !blk.shifted {
                p = _mm256_permutevar8x32_ps(p, _mm256_loadu_si256(blk.ip.as_ptr().cast()));
                q = _mm256_permutevar8x32_ps(q, _mm256_loadu_si256(blk.iq.as_ptr().cast()));
            }
            let f = _mm256_loadu_ps(rs.fx.as_ptr().add(x));
            let o = _mm256_add_ps(p, _mm256_mul_ps(_mm256_sub_ps(q, p), f));
            _mm256_storeu_ps(out.as_mut_ptr().add(x), o);
        }
    }
    let done = 8 * rs.blocks.len();
    for (j, o) in out[done..w].iter_mut().enumerate() {
        *o = column(done + j);
    }
}

crate::avx2_kernel! {
    /// [`Resampler::rgb_row`].
    fn resample_rgb_row(rs: &Resampler, frame: &RgbImage, y: usize, scratch: &mut Vec<f32>) {
        let w3 = 3 * frame.width;
        let (y0, y1, fy) = rs.ys[y].get();
        let (r0, r1) = (
            &frame.data[y0 * w3..(y0 + 1) * w3],
            &frame.data[y1 * w3..(y1 + 1) * w3],
        );
        scratch.clear();
        scratch.extend(r0.iter().zip(r1).map(|(&a, &b)| {
            let (a, b) = (a as f32, b as f32);
            a + (b - a) * fy
        }));
    }
}

crate::avx2_kernel! {
    /// [`lerp_rgb`] of contiguous channels: out = (p + (q − p)·f + 0.5) as u8.
    fn lerp_bytes(p: &[f32], q: &[f32], f: &[f32], out: &mut [u8]) {
        let n = out.len();
        let (p, q, f) = (&p[..n], &q[..n], &f[..n]);
        for k in 0..n {
            out[k] = (p[k] + (q[k] - p[k]) * f[k] + 0.5) as u8;
        }
    }
}

/// The horizontal half of the RGB bilinear sample: p + (q − p)·fx per channel, rounded to
/// 8 bits (`as u8` saturates, so no clamp is needed).
#[inline(always)]
fn lerp_rgb(p: &[f32], q: &[f32], fx: f32) -> [u8; 3] {
    [
        (p[0] + (q[0] - p[0]) * fx + 0.5) as u8,
        (p[1] + (q[1] - p[1]) * fx + 0.5) as u8,
        (p[2] + (q[2] - p[2]) * fx + 0.5) as u8,
    ]
}

/// RGB version of [`warp`].
#[cfg(test)]
pub fn warp_rgb(frame: &RgbImage, s: &Similarity) -> RgbImage {
    let (w, h) = (frame.width, frame.height);
    let sampler = Resampler::new(w, h, s);
    let mut out = vec![0u8; w * h * 3];
    out.par_chunks_mut(3 * w)
        .enumerate()
        .for_each_init(Vec::new, |scratch, (y, row)| {
            sampler.rgb_row(frame, y, scratch);
            sampler.rgb_span(scratch, 0, w, row);
        });
    RgbImage::from_vec(w, h, out)
}

/// Halves an image by 2×2 box averaging (odd last row/column dropped). Not compiled for AVX2
/// (see [`crate::simd`]): eight-wide it was no faster (docs/performance.md#registration).
pub(crate) fn half(p: &Plane) -> Plane {
    let (w, h) = (p.width / 2, p.height / 2);
    // Written in full: a pooled buffer will do (at 24 MP the first level is 24 MB a frame).
    let mut out = crate::buffers::take_f32(w * h);
    if w > 0 {
        // Row by row over pairs of source rows, so that the loop runs without index checks;
        // the sum in the same order as pixel by pixel.
        for (o, rows) in out
            .chunks_exact_mut(w)
            .zip(p.data.chunks_exact(2 * p.width))
        {
            let (r0, r1) = rows.split_at(p.width);
            half_row(r0, r1, o);
        }
    }
    Plane::from_vec(w, h, out)
}

/// One row of [`half`] from the two source rows it averages.
#[inline]
fn half_row(r0: &[f32], r1: &[f32], o: &mut [f32]) {
    let pairs = r0.chunks_exact(2).zip(r1.chunks_exact(2));
    for (v, (a, b)) in o.iter_mut().zip(pairs) {
        *v = 0.25 * (a[0] + a[1] + b[0] + b[1]);
    }
}

/// [`half`] of the luma that `codes` code, with no plane of that luma: the same bits as
/// `half(&codes.to_plane())`.
fn half_of_codes(codes: &LumaCodes) -> Plane {
    let (w, h) = (codes.width / 2, codes.height / 2);
    let mut out = crate::buffers::take_f32(w * h);
    if w > 0 {
        let (mut r0, mut r1) = (vec![0f32; codes.width], vec![0f32; codes.width]);
        for (y, o) in out.chunks_exact_mut(w).enumerate() {
            codes.row_into(2 * y, &mut r0);
            codes.row_into(2 * y + 1, &mut r1);
            half_row(&r0, &r1, o);
        }
    }
    Plane::from_vec(w, h, out)
}

/// Downscales a frame's luma by 2^levels: the first level reads the frame itself (a plane in
/// place, codes row by row), with no copy of it at full resolution.
pub fn downscale(luma: &Luma, levels: usize) -> Plane {
    let first = match (luma, levels) {
        (_, 0) => return luma.plane().into_owned(),
        (Luma::Plane(p), _) => half(p),
        (Luma::Codes(c), _) => half_of_codes(c),
    };
    (1..levels).fold(first, |acc, _| {
        let next = half(&acc);
        crate::buffers::give_f32(acc.data);
        next
    })
}

/// Pyramid levels that bring `width` to at most `max_width`.
pub(crate) fn levels_for(width: usize, max_width: usize) -> usize {
    let mut l = 0;
    while (width >> l) > max_width {
        l += 1;
    }
    l
}

/// [1 2 1]/4 separable, borders clamped: rows, then columns.
fn smooth(p: &Plane) -> Plane {
    let (w, h) = (p.width, p.height);
    let mut tmp = vec![0f32; w * h];
    for (o, row) in tmp
        .chunks_exact_mut(w.max(1))
        .zip(p.data.chunks_exact(w.max(1)))
    {
        smooth_row(row, o);
    }
    let mut out = vec![0f32; w * h];
    for (y, o) in out.chunks_exact_mut(w.max(1)).enumerate() {
        let row = |y: usize| &tmp[y * w..(y + 1) * w];
        let (u, d) = (y.saturating_sub(1), (y + 1).min(h - 1));
        weigh_121(row(u), row(y), row(d), o);
    }
    Plane::from_vec(w, h, out)
}

/// The [1 2 1]/4 weighting, in the order every smoothing sums it.
#[inline(always)]
fn w121(l: f32, c: f32, r: f32) -> f32 {
    0.25 * l + 0.5 * c + 0.25 * r
}

crate::avx2_kernel! {
    /// out = [1 2 1]/4 of `src` along the row, the border samples clamped: the interior as
    /// three shifted slices (so that it vectorises), the two ends apart.
    fn smooth_row(src: &[f32], out: &mut [f32]) {
        let w = src.len();
        if w < 3 {
            for x in 0..w {
                out[x] = w121(src[x.saturating_sub(1)], src[x], src[(x + 1).min(w - 1)]);
            }
            return;
        }
        out[0] = w121(src[0], src[0], src[1]);
        for (((o, &l), &c), &r) in out[1..w - 1]
            .iter_mut()
            .zip(&src[..w - 2])
            .zip(&src[1..w - 1])
            .zip(&src[2..])
        {
            *o = w121(l, c, r);
        }
        out[w - 1] = w121(src[w - 2], src[w - 1], src[w - 1]);
    }
}

crate::avx2_kernel! {
    /// out = [1 2 1]/4 of three rows, element by element.
    fn weigh_121(u: &[f32], c: &[f32], d: &[f32], out: &mut [f32]) {
        for (((o, &u), &c), &d) in out.iter_mut().zip(u).zip(c).zip(d) {
            *o = w121(u, c, d);
        }
    }
}

/// Controls of the estimator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AlignParams {
    /// Smallest pyramid level width.
    pub min_width: usize,
    /// Gauss–Newton iterations per pyramid level, at most.
    pub max_iterations: usize,
    /// Stop a level when the update moves the image corners by less than this (px).
    pub tolerance_px: f64,
}

impl Default for AlignParams {
    fn default() -> Self {
        AlignParams {
            min_width: 48,
            max_iterations: 15,
            tolerance_px: 2e-3,
        }
    }
}

/// A frame as the estimator uses it: its pyramid, finest level first, every level lightly
/// smoothed, with the levels' gradients (used when the frame is the moving one). Built once
/// per frame, so a frame registered against two others is smoothed and differentiated once.
#[derive(Clone, Debug)]
pub(crate) struct Pyramid {
    levels: Vec<Plane>,
    gradients: Vec<(Plane, Plane)>,
}

impl Pyramid {
    /// Halves until the next level would be narrower than `min_width` or lower than 16 px.
    pub fn new(frame: &Plane, min_width: usize) -> Self {
        let mut levels = vec![smooth(frame)];
        while let Some(r) = levels
            .last()
            .filter(|r| r.width / 2 >= min_width && r.height / 2 >= 16)
        {
            let next = smooth(&half(r));
            levels.push(next);
        }
        let gradients = levels.par_iter().map(gradients).collect();
        Pyramid { levels, gradients }
    }

    pub fn levels(&self) -> usize {
        self.levels.len()
    }
}

/// Estimates S such that `moving`(S(x)) ≈ `reference`(x), starting from `init`.
pub fn estimate_similarity(
    reference: &Plane,
    moving: &Plane,
    init: Similarity,
    params: &AlignParams,
) -> Similarity {
    assert_eq!(
        (reference.width, reference.height),
        (moving.width, moving.height)
    );
    let reference = Pyramid::new(reference, params.min_width);
    let moving = Pyramid::new(moving, params.min_width);
    estimate_on_pyramids(&reference, &moving, init, params, 0)
}

/// [`estimate_similarity`] on pyramids built with the same `min_width`, coarse to fine down
/// to level `finest` (0: full resolution; a coarser one is a quicker, rougher estimate).
/// The result is in full-resolution pixels either way.
pub(crate) fn estimate_on_pyramids(
    reference: &Pyramid,
    moving: &Pyramid,
    init: Similarity,
    params: &AlignParams,
    finest: usize,
) -> Similarity {
    assert_eq!(reference.levels(), moving.levels(), "pyramid depths");
    let mut s = init;
    for level in (finest.min(reference.levels() - 1)..reference.levels()).rev() {
        let (r, m) = (&reference.levels[level], &moving.levels[level]);
        assert_eq!((r.width, r.height), (m.width, m.height), "level sizes");
        let f = (1usize << level) as f64;
        let mut sl = s.scaled(f);
        let (w, h) = (r.width, r.height);
        let (mgx, mgy) = &moving.gradients[level];
        let (cx, cy) = centre(w, h);
        let margin = 2.0;
        for _ in 0..params.max_iterations {
            // Without rotation x′ depends on x only and y′ on y only: the moving level and its
            // gradients are resampled a row at a time (Resampler::row, vectorised), and only
            // the samples at least `margin` inside the border count (weight 1, else 0).
            let weight: Vec<f32> = inside_margin(w, cx, sl.scale, sl.tx, margin)
                .iter()
                .enumerate()
                .map(|(x, &v)| if v && x > 0 && x + 1 < w { 1.0 } else { 0.0 })
                .collect();
            let rows_valid = inside_margin(h, cy, sl.scale, sl.ty, margin);
            let rs = Resampler::new(w, h, &sl);
            let xc: Vec<f32> = (0..w).map(|x| (x as f64 - cx) as f32).collect();
            // Normal equations of the 3 parameters (scale, tx, ty), accumulated per row.
            let acc = (1..h - 1)
                .into_par_iter()
                .filter(|&y| rows_valid[y])
                .map_init(
                    || (Vec::new(), vec![0f32; w], vec![0f32; w], vec![0f32; w]),
                    |(scratch, v, gx, gy), y| {
                        rs.row(m, y, scratch, v);
                        rs.row(mgx, y, scratch, gx);
                        rs.row(mgy, y, scratch, gy);
                        let r_row = &r.data[y * w..(y + 1) * w];
                        let yc = (y as f64 - cy) as f32;
                        normal_equations_row(v, gx, gy, r_row, &xc, yc, &weight)
                    },
                )
                .reduce(
                    || ([0f64; 6], [0f64; 3]),
                    |(mut a, mut b), (c, d)| {
                        for i in 0..6 {
                            a[i] += c[i];
                        }
                        for i in 0..3 {
                            b[i] += d[i];
                        }
                        (a, b)
                    },
                );
            let (hm, b) = acc;
            let m3 = [
                [hm[0], hm[1], hm[2]],
                [hm[1], hm[3], hm[4]],
                [hm[2], hm[4], hm[5]],
            ];
            let Some(delta) = solve3(m3, [-b[0], -b[1], -b[2]]) else {
                break;
            };
            sl.scale += delta[0];
            sl.tx += delta[1];
            sl.ty += delta[2];
            let corner_move =
                delta[0].abs() * (cx.abs() + cy.abs()) + delta[1].abs() + delta[2].abs();
            if !sl.scale.is_finite() || !(0.5..2.0).contains(&sl.scale) {
                sl = s.scaled(f);
                break;
            }
            if corner_move < params.tolerance_px {
                break;
            }
        }
        s = sl.scaled(1.0 / f);
    }
    s
}

crate::avx2_kernel! {
    /// One row's terms of the Gauss–Newton normal equations for (scale, tx, ty): per pixel
    /// the residual e = v − r and the Jacobian j = (gx·xc + gy·yc, gx, gy), weighted, summed
    /// in eight f32 lanes (the row's pixels) and returned in f64 as (JᵀJ's upper triangle,
    /// Jᵀe).
    fn normal_equations_row(
        v: &[f32],
        gx: &[f32],
        gy: &[f32],
        r: &[f32],
        xc: &[f32],
        yc: f32,
        weight: &[f32],
    ) -> ([f64; 6], [f64; 3]) {
        const L: usize = 8;
        let mut sums = [[0f32; L]; 9];
        let n = v.len();
        let (r, xc, weight, gx, gy) = (&r[..n], &xc[..n], &weight[..n], &gx[..n], &gy[..n]);
        // Whole lanes of 8 pixels: each term its own loop over the lane, on chunks of equal
        // length, so that it vectorises (the sums stay in registers); per lane the same
        // operations in the same order as the pixel by pixel tail below.
        let whole = n / L * L;
        for (((((vc, gxc), gyc), rc), xcc), wc) in v[..whole]
            .chunks_exact(L)
            .zip(gx[..whole].chunks_exact(L))
            .zip(gy[..whole].chunks_exact(L))
            .zip(r[..whole].chunks_exact(L))
            .zip(xc[..whole].chunks_exact(L))
            .zip(weight[..whole].chunks_exact(L))
        {
            let (mut e, mut j0, mut j1, mut j2) = ([0f32; L], [0f32; L], [0f32; L], [0f32; L]);
            for l in 0..L {
                e[l] = (vc[l] - rc[l]) * wc[l];
                j0[l] = (gxc[l] * xcc[l] + gyc[l] * yc) * wc[l];
                j1[l] = gxc[l] * wc[l];
                j2[l] = gyc[l] * wc[l];
            }
            for (k, (p, q)) in [
                (&j0, &j0),
                (&j0, &j1),
                (&j0, &j2),
                (&j1, &j1),
                (&j1, &j2),
                (&j2, &j2),
                (&j0, &e),
                (&j1, &e),
                (&j2, &e),
            ]
            .into_iter()
            .enumerate()
            {
                for l in 0..L {
                    sums[k][l] += p[l] * q[l];
                }
            }
        }
        for x in whole..n {
            let e = (v[x] - r[x]) * weight[x];
            let j0 = (gx[x] * xc[x] + gy[x] * yc) * weight[x];
            let (j1, j2) = (gx[x] * weight[x], gy[x] * weight[x]);
            for (k, t) in [j0 * j0, j0 * j1, j0 * j2, j1 * j1, j1 * j2, j2 * j2, j0 * e, j1 * e, j2 * e]
                .into_iter()
                .enumerate()
            {
                sums[k][0] += t;
            }
        }
        let total = |k: usize| sums[k].iter().map(|&s| s as f64).sum::<f64>();
        (
            [total(0), total(1), total(2), total(3), total(4), total(5)],
            [total(6), total(7), total(8)],
        )
    }
}

/// Central-difference gradients (one-sided at the borders).
fn gradients(p: &Plane) -> (Plane, Plane) {
    let (w, h) = (p.width, p.height);
    let mut gx = vec![0f32; w * h];
    let mut gy = vec![0f32; w * h];
    let row = |y: usize| &p.data[y * w..(y + 1) * w];
    for y in 0..h {
        let (u, d) = (y.saturating_sub(1), (y + 1).min(h - 1));
        let o = y * w..(y + 1) * w;
        gradient_rows(
            row(y),
            row(u),
            row(d),
            (d - u).max(1) as f32,
            &mut gx[o.clone()],
            &mut gy[o],
        );
    }
    (Plane::from_vec(w, h, gx), Plane::from_vec(w, h, gy))
}

crate::avx2_kernel! {
    /// One row of [`gradients`]: along the row (x ± 1, one-sided at its ends) and across it
    /// (`down − up` over `span`, their distance), the interior as shifted slices.
    fn gradient_rows(row: &[f32], up: &[f32], down: &[f32], span: f32, gx: &mut [f32], gy: &mut [f32]) {
        let w = row.len();
        for ((g, &d), &u) in gy.iter_mut().zip(down).zip(up) {
            *g = (d - u) / span;
        }
        if w < 3 {
            for (x, g) in gx[..w].iter_mut().enumerate() {
                let (l, r) = (x.saturating_sub(1), (x + 1).min(w - 1));
                *g = (row[r] - row[l]) / (r - l).max(1) as f32;
            }
            return;
        }
        gx[0] = (row[1] - row[0]) / 1.0;
        for ((g, &l), &r) in gx[1..w - 1].iter_mut().zip(&row[..w - 2]).zip(&row[2..]) {
            *g = (r - l) / 2.0;
        }
        gx[w - 1] = (row[w - 1] - row[w - 2]) / 1.0;
    }
}

fn solve3(m: [[f64; 3]; 3], r: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(m);
    if !(d.abs() > 1e-30) {
        return None;
    }
    let mut out = [0f64; 3];
    for (j, o) in out.iter_mut().enumerate() {
        let mut mm = m;
        for i in 0..3 {
            mm[i][j] = r[i];
        }
        *o = det(mm) / d;
    }
    Some(out)
}

/// Lens-model breathing: the magnification of focus step k relative to step 0 is the ratio of
/// image distances v_k / v_0 (thin lens), so frame k is scaled by that about the centre.
pub(crate) fn lens_model_scales(focal_length_m: f64, focus_distances_m: &[f64]) -> Vec<f64> {
    let v = |s: f64| crate::optics::image_distance_m(focal_length_m, s);
    let v0 = v(focus_distances_m[0]);
    focus_distances_m.iter().map(|&s| v(s) / v0).collect()
}

/// Finest pyramid level of the neighbour-to-neighbour estimate in [`StepRegistration`]: it
/// only seeds the refinement against step 0, which runs down to full resolution.
pub(crate) const PAIR_FINEST_LEVEL: usize = 1;

/// Registers the focus steps to step 0 one at a time, as the frames stream in focus order,
/// from one luma frame per step (ideally the narrowest aperture). Step k is first registered
/// to step k − 1 (seeded by the lens model's breathing when focal length and focus distances
/// are known), coarse levels only; composed with step k − 1's final transform that seeds the
/// refinement directly against step 0, down to full resolution. Chaining finished transforms
/// lets no per-pair bias accumulate, and the large blur difference between step 0 and a far
/// step is met from an initial guess already within a fraction of a pixel. It keeps step 0's
/// pyramid and the previous step's, nothing else; each frame's pyramid is built once.
#[derive(Clone, Debug)]
pub struct StepRegistration {
    seed_scales: Option<Vec<f64>>,
    params: AlignParams,
    reference: Option<Pyramid>,
    /// The previous step's pyramid, from step 2 on.
    previous: Option<Pyramid>,
    /// The previous step's transform to step 0.
    last: Similarity,
    steps: usize,
}

impl StepRegistration {
    /// A registration of the steps to come. `seed_scales`, where known, are each step's
    /// magnification relative to step 0 by the lens model (the thin lens's image distances,
    /// from the focal length and the focus distances): they seed each neighbour-to-neighbour
    /// estimate. `params` control the estimator.
    pub fn new(seed_scales: Option<Vec<f64>>, params: AlignParams) -> Self {
        StepRegistration {
            seed_scales,
            params,
            reference: None,
            previous: None,
            last: Similarity::IDENTITY,
            steps: 0,
        }
    }

    /// The next step's frame → its similarity to step 0 (the identity for step 0).
    pub fn push(&mut self, frame: Plane) -> Similarity {
        let k = self.steps;
        self.steps += 1;
        let current = Pyramid::new(&frame, self.params.min_width);
        let Some(reference) = &self.reference else {
            self.reference = Some(current);
            return Similarity::IDENTITY;
        };
        // Step 1's previous step is the reference itself.
        let previous = self.previous.as_ref().unwrap_or(reference);
        let init = match &self.seed_scales {
            Some(s) if k < s.len() => Similarity {
                scale: s[k] / s[k - 1],
                tx: 0.0,
                ty: 0.0,
            },
            _ => Similarity::IDENTITY,
        };
        // x_k = P_k(x_{k−1}) and x_{k−1} = S_{k−1}(x_0).
        let pair = estimate_on_pyramids(previous, &current, init, &self.params, PAIR_FINEST_LEVEL);
        let refined =
            estimate_on_pyramids(reference, &current, pair.after(&self.last), &self.params, 0);
        self.last = refined;
        self.previous = Some(current);
        refined
    }
}

/// Row y of the measure `f` in the reference geometry: resampled by the step's `sampler`
/// into `warped`, or the row itself where the step is used as it is.
#[inline]
pub(crate) fn reference_row<'a>(
    f: &'a Plane,
    sampler: Option<&Resampler>,
    y: usize,
    warped: &'a mut Vec<f32>,
    scratch: &mut Vec<f32>,
) -> &'a [f32] {
    let w = f.width;
    match sampler {
        Some(sm) => {
            warped.resize(w, 0.0);
            sm.row(f, y, scratch, warped);
            &warped[..]
        }
        None => &f.data[y * w..(y + 1) * w],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A similarity on a grid moves each block where the similarity moves its centre, in
    /// grid coordinates: inner blocks, strides 1 to 4, odd and even frame sizes.
    #[test]
    fn a_similarity_on_a_grid_moves_its_points_as_their_pixels() {
        let sim = Similarity {
            scale: 0.9931,
            tx: 3.7,
            ty: -2.25,
        };
        for (w, h) in [(6000usize, 4000usize), (721, 481), (64, 9)] {
            for stride in 1..=4 {
                let grid = SampleGrid::new(w, h, stride);
                let on = sim.on_grid(&grid);
                let (cx, cy) = centre(w, h);
                let (gx, gy) = centre(grid.cols(), grid.rows());
                let o = grid.centre_offset();
                for (i, j) in [(0usize, 0usize), (1, 1), (grid.cols() / 2, grid.rows() / 2)] {
                    let (px, py) = ((stride * i) as f64 + o, (stride * j) as f64 + o);
                    let (fx, fy) = sim.apply(px, py, cx, cy);
                    let (ex, ey) = ((fx - o) / stride as f64, (fy - o) / stride as f64);
                    let (qx, qy) = on.apply(i as f64, j as f64, gx, gy);
                    assert!(
                        (qx - ex).abs() < 1e-9 && (qy - ey).abs() < 1e-9,
                        "{w}x{h} s {stride}"
                    );
                }
            }
        }
    }

    #[test]
    fn normal_equations_rows_equal_the_plain_sums() {
        let mut rng = crate::test_rng::Lcg(5);
        for n in [1usize, 7, 8, 9, 45, 360] {
            let mut row = || -> Vec<f32> { (0..n).map(|_| rng.next() - 0.5).collect() };
            let (v, gx, gy, r) = (row(), row(), row(), row());
            let xc: Vec<f32> = (0..n).map(|x| x as f32 - n as f32 / 2.0).collect();
            let weight: Vec<f32> = (0..n).map(|x| if x % 5 == 2 { 0.0 } else { 1.0 }).collect();
            let yc = -3.25f32;
            let got = normal_equations_row(&v, &gx, &gy, &r, &xc, yc, &weight);
            let plain =
                crate::simd::plain(|| normal_equations_row(&v, &gx, &gy, &r, &xc, yc, &weight));
            assert_eq!(got, plain, "{n}: the AVX2 copy and the plain one");
            // The definition, in f64 pixel by pixel.
            let (mut hm, mut b) = ([0f64; 6], [0f64; 3]);
            for x in 0..n {
                if weight[x] == 0.0 {
                    continue;
                }
                let (gx, gy) = (gx[x] as f64, gy[x] as f64);
                let e = v[x] as f64 - r[x] as f64;
                let j = [gx * xc[x] as f64 + gy * yc as f64, gx, gy];
                let mut k = 0;
                for p in 0..3 {
                    for q in p..3 {
                        hm[k] += j[p] * j[q];
                        k += 1;
                    }
                    b[p] += j[p] * e;
                }
            }
            for (g, w) in got.0.iter().chain(&got.1).zip(hm.iter().chain(&b)) {
                assert!((g - w).abs() <= 1e-5 * (1.0 + w.abs()), "{n}: {g} vs {w}");
            }
        }
    }

    /// The smoothing and gradients pixel by pixel, as first written (index clamping in the
    /// loop).
    fn plain_smooth_and_gradients(p: &Plane) -> (Plane, Plane, Plane) {
        let (w, h) = (p.width, p.height);
        let at = |q: &[f32], x: usize, y: usize| q[y * w + x];
        let mut tmp = vec![0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let (l, r) = (x.saturating_sub(1), (x + 1).min(w - 1));
                tmp[y * w + x] =
                    0.25 * at(&p.data, l, y) + 0.5 * at(&p.data, x, y) + 0.25 * at(&p.data, r, y);
            }
        }
        let (mut out, mut gx, mut gy) = (vec![0f32; w * h], vec![0f32; w * h], vec![0f32; w * h]);
        for y in 0..h {
            for x in 0..w {
                let (u, d) = (y.saturating_sub(1), (y + 1).min(h - 1));
                out[y * w + x] =
                    0.25 * at(&tmp, x, u) + 0.5 * at(&tmp, x, y) + 0.25 * at(&tmp, x, d);
                let (l, r) = (x.saturating_sub(1), (x + 1).min(w - 1));
                gx[y * w + x] = (at(&p.data, r, y) - at(&p.data, l, y)) / (r - l).max(1) as f32;
                gy[y * w + x] = (at(&p.data, x, d) - at(&p.data, x, u)) / (d - u).max(1) as f32;
            }
        }
        let plane = |v| Plane::from_vec(w, h, v);
        (plane(out), plane(gx), plane(gy))
    }

    #[test]
    fn smoothing_and_gradients_equal_the_pixel_by_pixel_definition() {
        let mut rng = crate::test_rng::Lcg(17);
        for (w, h) in [(1, 1), (1, 4), (2, 3), (3, 1), (3, 3), (37, 23), (64, 48)] {
            let p = Plane::from_vec(w, h, (0..w * h).map(|_| rng.next() * 100.0).collect());
            let (s, gx, gy) = plain_smooth_and_gradients(&p);
            let bits = |q: &Plane| q.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            let (fast_gx, fast_gy) = gradients(&p);
            assert_eq!(bits(&smooth(&p)), bits(&s), "{w}x{h} smooth");
            assert_eq!(bits(&fast_gx), bits(&gx), "{w}x{h} gx");
            assert_eq!(bits(&fast_gy), bits(&gy), "{w}x{h} gy");
            let plain = crate::simd::plain(|| (smooth(&p), gradients(&p)));
            assert_eq!(bits(&plain.0), bits(&s), "{w}x{h} plain smooth");
            assert_eq!(
                (bits(&plain.1 .0), bits(&plain.1 .1)),
                (bits(&gx), bits(&gy)),
                "{w}x{h} plain gradients"
            );
        }
    }

    #[test]
    fn half_and_downscale_match_the_plain_block_mean_on_odd_sizes() {
        let mut rng = crate::test_rng::Lcg(11);
        for (w, h) in [(37, 23), (64, 48), (9, 2), (1, 5)] {
            let p = Plane::from_vec(w, h, (0..w * h).map(|_| rng.next()).collect());
            let got = half(&p);
            assert_eq!((got.width, got.height), (w / 2, h / 2));
            for y in 0..h / 2 {
                for x in 0..w / 2 {
                    let i = 2 * y * w + 2 * x;
                    let want =
                        0.25 * (p.data[i] + p.data[i + 1] + p.data[i + w] + p.data[i + w + 1]);
                    assert_eq!(got.data[y * (w / 2) + x].to_bits(), want.to_bits());
                }
            }
            let luma = Luma::Plane(p.clone());
            assert_eq!(downscale(&luma, 0).data, p.data);
            assert_eq!(downscale(&luma, 1).data, got.data);
            if w >= 4 && h >= 4 {
                assert_eq!(downscale(&luma, 2).data, half(&got).data);
            }
        }
    }

    /// The pyramid of a coded luma is the pyramid of its plane, to the bit.
    #[test]
    fn downscaling_codes_equals_downscaling_their_plane() {
        for (w, h) in [(37usize, 23usize), (64, 48), (9, 2), (1, 5), (301, 77)] {
            let data: Vec<u8> = (0..w * h).map(|i| (i * 131 % 256) as u8).collect();
            for scale in [1.0f32, 1.07] {
                let mut codes = LumaCodes::from_vec(w, h, data.clone());
                codes.scale = scale;
                let plane = Luma::Plane(codes.to_plane());
                let codes = Luma::Codes(codes);
                let bits = |p: &Plane| p.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                for levels in 0..4 {
                    if (w >> levels) == 0 || (h >> levels) == 0 {
                        continue;
                    }
                    assert_eq!(
                        bits(&downscale(&codes, levels)),
                        bits(&downscale(&plane, levels)),
                        "{w}x{h} × {scale}, {levels} levels"
                    );
                }
            }
        }
    }

    fn texture(w: usize, h: usize) -> Plane {
        // Smooth random blobs plus fine detail, not periodic.
        let mut rng = crate::test_rng::Lcg(3);
        let mut rnd = || rng.next();
        let coarse: Vec<f32> = (0..(w / 8 + 2) * (h / 8 + 2)).map(|_| rnd()).collect();
        let cw = w / 8 + 2;
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f32 / 8.0, (i / w) as f32 / 8.0);
                let (x0, y0) = (x.floor() as usize, y.floor() as usize);
                let (fx, fy) = (x - x0 as f32, y - y0 as f32);
                let c = |a: usize, b: usize| coarse[b * cw + a];
                let v = (c(x0, y0) * (1.0 - fx) + c(x0 + 1, y0) * fx) * (1.0 - fy)
                    + (c(x0, y0 + 1) * (1.0 - fx) + c(x0 + 1, y0 + 1) * fx) * fy;
                0.7 * v + 0.3 * rnd()
            })
            .collect();
        Plane::from_vec(w, h, data)
    }

    #[test]
    fn recovers_a_known_scale_and_shift() {
        let reference = texture(240, 160);
        let truth = Similarity {
            scale: 0.9931,
            tx: 0.8,
            ty: -0.45,
        };
        // moving(S(x)) = reference(x) ⇔ moving(y) = reference(S⁻¹(y)).
        let inv = Similarity {
            scale: 1.0 / truth.scale,
            tx: -truth.tx / truth.scale,
            ty: -truth.ty / truth.scale,
        };
        let moving = warp(&reference, &inv);
        let est = estimate_similarity(
            &reference,
            &moving,
            Similarity::IDENTITY,
            &AlignParams::default(),
        );
        assert!((est.scale - truth.scale).abs() < 2e-4, "{est:?}");
        assert!(
            (est.tx - truth.tx).abs() < 0.05 && (est.ty - truth.ty).abs() < 0.05,
            "{est:?}"
        );
    }

    #[test]
    fn identity_on_identical_frames_and_composition() {
        let reference = texture(128, 96);
        let est = estimate_similarity(
            &reference,
            &reference,
            Similarity::IDENTITY,
            &AlignParams::default(),
        );
        assert!(
            (est.scale - 1.0).abs() < 1e-6 && est.tx.abs() < 1e-4 && est.ty.abs() < 1e-4,
            "{est:?}"
        );
        let a = Similarity {
            scale: 1.01,
            tx: 1.0,
            ty: 2.0,
        };
        let b = Similarity {
            scale: 0.98,
            tx: -0.5,
            ty: 0.25,
        };
        let (cx, cy) = (10.0, 7.0);
        let (x1, y1) = a.apply(3.0, 4.0, cx, cy);
        let (x2, y2) = b.apply(x1, y1, cx, cy);
        let (x3, y3) = b.after(&a).apply(3.0, 4.0, cx, cy);
        assert!((x2 - x3).abs() < 1e-12 && (y2 - y3).abs() < 1e-12);
    }

    #[test]
    fn separable_warps_match_the_per_pixel_bilinear_definition() {
        let frame = texture(61, 37);
        let mut rgb = RgbImage::new(61, 37);
        for (i, &v) in frame.data.iter().enumerate() {
            let b = (v * 255.0) as u8;
            rgb.data[3 * i..3 * i + 3].copy_from_slice(&[b, b / 2, 255 - b]);
        }
        // Shrinking and growing (runs of a few columns, and long ones near scale 1), pure
        // shifts, and shifts past the border (clamped taps).
        for s in [
            (0.9713, 1.37, -2.6),
            (0.93, 0.0, 0.0),
            (1.004, 0.7, -0.3),
            (1.07, -3.2, 1.1),
            (1.0, 0.25, 0.0),
            (1.0, 70.0, -50.0),
            (0.5, 3.0, 1.0),
            (1.3, -1.5, 0.5),
        ]
        .map(|(scale, tx, ty)| Similarity { scale, tx, ty })
        {
            // The AVX2 rows (by blocks) and the plain ones (by runs), bit for bit.
            let plain = crate::simd::plain(|| warp(&frame, &s));
            let bits = |p: &Plane| p.data.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&warp(&frame, &s)), bits(&plain), "{s:?}");
            let (cx, cy) = centre(61, 37);
            let fast = warp(&frame, &s);
            let fast_rgb = warp_rgb(&rgb, &s);
            assert!(crate::simd::plain(|| warp_rgb(&rgb, &s)).data == fast_rgb.data);
            let mut resampler = Resampler::new(61, 37, &s);
            // Spans of a row, pixel by pixel.
            let mut scratch = Vec::new();
            for y in 0..37 {
                resampler.rgb_row(&rgb, y, &mut scratch);
                for (x0, x1) in [(0, 61), (3, 4), (5, 29), (60, 61), (17, 17), (0, 9)] {
                    let mut out = vec![0u8; 3 * (x1 - x0)];
                    resampler.rgb_span(&scratch, x0, x1, &mut out);
                    let want: Vec<u8> = (x0..x1)
                        .flat_map(|x| resampler.rgb_at(&scratch, x))
                        .collect();
                    assert_eq!(out, want, "{s:?} row {y} {x0}..{x1}");
                }
            }
            // Both ways of sampling rows, whichever the runs choose.
            for by_blocks in [false, true] {
                resampler.by_blocks = by_blocks;
                let mut row = vec![0f32; 61];
                let mut scratch = Vec::new();
                for y in 0..37 {
                    resampler.row(&frame, y, &mut scratch, &mut row);
                    assert_eq!(row, fast.data[y * 61..(y + 1) * 61], "{s:?} {by_blocks}");
                }
            }
            let permuted = resampler.blocks.iter().filter(|b| b.p != u32::MAX).count();
            if s.scale <= 1.0 && s.tx.abs() < 10.0 {
                assert!(permuted >= 5, "{s:?}: {permuted} of 7 blocks by permutes");
            }
            for y in 0..37 {
                for x in 0..61 {
                    let (sx, sy) = s.apply(x as f64, y as f64, cx, cy);
                    assert!((fast.at(x, y) - bilinear(&frame, sx, sy)).abs() < 1e-5);
                    assert_eq!(resampler.sample(&frame, x, y), fast.at(x, y));
                    assert_eq!(
                        resampler.sample_rgb(&rgb, x, y),
                        fast_rgb.data[3 * (y * 61 + x)..3 * (y * 61 + x) + 3]
                    );
                    let sx = sx.clamp(0.0, 60.0);
                    let sy = sy.clamp(0.0, 36.0);
                    let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
                    let (x1, y1) = ((x0 + 1).min(60), (y0 + 1).min(36));
                    let (fx, fy) = (sx - x0 as f64, sy - y0 as f64);
                    for c in 0..3 {
                        let p = |xx: usize, yy: usize| rgb.data[3 * (yy * 61 + xx) + c] as f64;
                        let v = (p(x0, y0) * (1.0 - fx) + p(x1, y0) * fx) * (1.0 - fy)
                            + (p(x0, y1) * (1.0 - fx) + p(x1, y1) * fx) * fy;
                        let got = fast_rgb.data[3 * (y * 61 + x) + c] as f64;
                        assert!((got - v).abs() <= 1.0, "({x},{y},{c}): {got} vs {v}");
                    }
                }
            }
        }
    }

    #[test]
    fn lens_model_scales_follow_the_image_distance() {
        let s = lens_model_scales(0.018, &[0.25, 0.5, 4.87]);
        assert_eq!(s[0], 1.0);
        assert!(s[1] < 1.0 && s[2] < s[1]);
        let v = |u: f64| 1.0 / (1.0 / 0.018 - 1.0 / u);
        assert!((s[2] - v(4.87) / v(0.25)).abs() < 1e-12);
    }
}
