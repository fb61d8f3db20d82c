//! All-in-focus composition (thesis §3.2.7, §4.2.8; docs/design.md#thesis-all-in-focus): at
//! each pixel take the frames of focus step k = round(d) and, of their apertures, the one
//! with the largest focus measure F there. The pipeline feeds the frames of one focus step at
//! a time; state is one best F and one colour per pixel. The default method gathers its
//! colour in its focus pass instead (`gather_colour`; docs/design.md#all-in-focus): the
//! luma of the aperture with the largest measure, the chroma of the step's narrowest aperture
//! ([`luma_with_chroma`], `compose_row`).

use rayon::prelude::*;

use crate::align::Resampler;
use crate::buffers;
use crate::focus_measure::SampleGrid;
use crate::image::{code_to_luma, Luma, Plane, RgbImage};
use crate::luminance::{W_B, W_G, W_R};

/// Focus step whose frames supply pixel i: round(d) clamped to the range.
#[inline]
pub fn source_step(d: f32, n_focus: usize) -> usize {
    if !d.is_finite() {
        return 0;
    }
    (d.round().max(0.0) as usize).min(n_focus.saturating_sub(1))
}

/// Running composition.
#[derive(Clone, Debug)]
pub(crate) struct AllInFocus {
    step: Vec<u32>,
    best: Vec<f32>,
    pub image: RgbImage,
    /// The frame id (as given to [`AllInFocus::offer`]) each pixel's colour came from.
    pub source: Vec<u32>,
}

impl AllInFocus {
    /// `depth` is the final focus-index map d.
    pub fn new(depth: &Plane, n_focus: usize) -> Self {
        AllInFocus {
            step: depth
                .data
                .iter()
                .map(|&d| source_step(d, n_focus) as u32)
                .collect(),
            best: vec![f32::NEG_INFINITY; depth.len()],
            image: RgbImage::new(depth.width, depth.height),
            source: vec![0; depth.len()],
        }
    }

    /// Focus steps that some pixel needs (so the others need not be read again).
    pub fn needed_steps(&self, n_focus: usize) -> Vec<usize> {
        let mut need = vec![false; n_focus];
        for &k in &self.step {
            need[k as usize] = true;
        }
        (0..n_focus).filter(|&k| need[k]).collect()
    }

    /// Offers a frame of focus step `k`, identified by `frame_id`, with its focus measure
    /// `f` and colour `rgb`.
    pub fn offer(&mut self, k: usize, frame_id: u32, f: &Plane, rgb: &RgbImage) {
        for i in 0..self.step.len() {
            if self.step[i] as usize == k && f.data[i] > self.best[i] {
                self.best[i] = f.data[i];
                self.source[i] = frame_id;
                self.image.data[3 * i..3 * i + 3].copy_from_slice(&rgb.data[3 * i..3 * i + 3]);
            }
        }
    }
}

/// Grey → RGB by replication (for grey stacks), from luma in [0, 1].
pub fn grey_to_rgb(y: &Plane) -> RgbImage {
    let mut out = RgbImage::new(y.width, y.height);
    for (i, &v) in y.data.iter().enumerate() {
        let b = (v.clamp(0.0, 1.0) * 255.0).round() as u8;
        out.data[3 * i..3 * i + 3].copy_from_slice(&[b, b, b]);
    }
    out
}

/// One all-in-focus pixel of the dual method (docs/design.md#all-in-focus) from its luma
/// and another frame's chroma: `luma` is the normalised luma in [0, 1] (the frame's luma
/// times its exposure factor) of the aperture with the largest measure, `rgb` an 8-bit
/// colour of the same pixel in the step's narrowest aperture and `factor` that frame's
/// exposure factor. Cb and Cr (BT.601, as JPEG codes them) are taken from `rgb` scaled by
/// `factor`, Y from `luma`, and the result converted back to 8-bit RGB, rounded and
/// clamped. With `luma` the luma of `rgb · factor` this is `rgb · factor` again.
#[inline]
pub fn luma_with_chroma(luma: f32, rgb: [u8; 3], factor: f32) -> [u8; 3] {
    let [r, g, b] = rgb.map(|c| c as f32 * factor);
    let y = W_R * r + W_G * g + W_B * b;
    // R − Y and B − Y carry the chroma; G follows from Y's definition.
    let (dr, db) = (r - y, b - y);
    let y = 255.0 * luma;
    let (r, b) = (y + dr, y + db);
    let g = (y - W_R * r - W_B * b) / W_G;
    [r, g, b].map(|c| (c + 0.5).clamp(0.0, 255.0) as u8)
}

/// One row of the dual method's all-in-focus image (docs/design.md#all-in-focus) composed in
/// place: pixel x's colour (`row[3x..3x + 3]`, 8-bit, from the narrowest aperture of its
/// source frame `sources[x]`) becomes [`luma_with_chroma`] of it with luma `lumas[x]` where
/// given and not NaN, else its own luma ([`crate::luminance::luma_rgb8`]) times the factor,
/// and factor `factors[sources[x]]`. With AVX2, eight pixels at a time in intrinsics
/// ([`compose_lanes_avx2`]: the interleaved bytes split and joined again by byte shuffles,
/// the factors gathered), else [`compose_row_lanes`]; the same operations per pixel in the
/// same order either way, so the same bits.
pub(crate) fn compose_row(row: &mut [u8], sources: &[u32], factors: &[f32], lumas: Option<&[f32]>) {
    let n = sources.len();
    assert!(row.len() >= 3 * n && lumas.is_none_or(|l| l.len() >= n));
    #[cfg(target_arch = "x86_64")]
    if crate::simd::has_avx2() {
        // The gather reads factors[sources[x]] without a bounds check.
        assert!(
            sources.iter().all(|&s| (s as usize) < factors.len()),
            "a source past the factors"
        );
        let whole = n / 8 * 8;
        // SAFETY: the CPU has AVX2; every pixel read and written lies within the first
        // `whole` pixels of `row`, `sources` and `lumas`, and every gathered factor within
        // `factors` (the asserts above).
        unsafe {
            compose_lanes_avx2(
                &mut row[..3 * whole],
                &sources[..whole],
                factors,
                lumas.map(|l| &l[..whole]),
            )
        };
        compose_row_lanes(
            &mut row[3 * whole..3 * n],
            &sources[whole..],
            factors,
            lumas.map(|l| &l[whole..n]),
        );
        return;
    }
    compose_row_lanes(row, sources, factors, lumas)
}

/// [`compose_row`] on whole blocks of 8 pixels (`sources.len()` a multiple of 8).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn compose_lanes_avx2(
    row: &mut [u8],
    sources: &[u32],
    factors: &[f32],
    lumas: Option<&[f32]>,
) {
    use std::arch::x86_64::*;
    let n = sources.len();
    debug_assert!(n.is_multiple_of(8) && row.len() == 3 * n);
    // Byte shuffles: channel c of the pixels whose byte lies in the block's bytes 0..16, or
    // (from_hi) in its bytes 16..24, read from a load at byte 8; -1 gives 0.
    const fn split(c: usize, from_hi: bool) -> [i8; 16] {
        let mut t = [-1i8; 16];
        let mut p = 0;
        while p < 8 {
            let at = 3 * p + c;
            if !from_hi && at < 16 {
                t[p] = at as i8;
            } else if from_hi && at >= 16 {
                t[p] = (at - 8) as i8;
            }
            p += 1;
        }
        t
    }
    // Output byte j of the block (half 0: 0..16, half 1: 16..24): channel j % 3 of pixel
    // j / 3, from the R and G bytes (R in 0..8, G in 8..16) or from the B bytes.
    const fn join(from_b: bool, half: usize) -> [i8; 16] {
        let mut t = [-1i8; 16];
        let mut i = 0;
        while i < 16 {
            let j = half * 16 + i;
            if j < 24 {
                let (p, c) = (j / 3, j % 3);
                if from_b && c == 2 {
                    t[i] = p as i8;
                } else if !from_b && c < 2 {
                    t[i] = (8 * c + p) as i8;
                }
            }
            i += 1;
        }
        t
    }
    let ld = |t: [i8; 16]| _mm_loadu_si128(t.as_ptr() as *const __m128i);
    let (r_lo, r_hi) = (ld(split(0, false)), ld(split(0, true)));
    let (g_lo, g_hi) = (ld(split(1, false)), ld(split(1, true)));
    let (b_lo, b_hi) = (ld(split(2, false)), ld(split(2, true)));
    let (rg0, b0) = (ld(join(false, 0)), ld(join(true, 0)));
    let (rg1, b1) = (ld(join(false, 1)), ld(join(true, 1)));
    let (wr, wg, wb) = (
        _mm256_set1_ps(W_R),
        _mm256_set1_ps(W_G),
        _mm256_set1_ps(W_B),
    );
    let (k255, half, zero) = (
        _mm256_set1_ps(255.0),
        _mm256_set1_ps(0.5),
        _mm256_setzero_ps(),
    );
    let channel = |lo: __m128i, hi: __m128i, tl: __m128i, th: __m128i| {
        let bytes = _mm_or_si128(_mm_shuffle_epi8(lo, tl), _mm_shuffle_epi8(hi, th));
        _mm256_cvtepi32_ps(_mm256_cvtepu8_epi32(bytes))
    };
    // (v + 0.5).clamp(0, 255) as u8 (a NaN gives 0 both ways), eight lanes to eight bytes.
    let to_u8 = |v: __m256| {
        let v = _mm256_min_ps(_mm256_max_ps(_mm256_add_ps(v, half), zero), k255);
        let i = _mm256_cvttps_epi32(v);
        let p = _mm_packus_epi32(_mm256_castsi256_si128(i), _mm256_extracti128_si256::<1>(i));
        _mm_packus_epi16(p, p)
    };
    for blk in 0..n / 8 {
        let px = row.as_mut_ptr().add(24 * blk);
        let lo = _mm_loadu_si128(px as *const __m128i);
        let hi = _mm_loadu_si128(px.add(8) as *const __m128i);
        let (r, g, b) = (
            channel(lo, hi, r_lo, r_hi),
            channel(lo, hi, g_lo, g_hi),
            channel(lo, hi, b_lo, b_hi),
        );
        let src = _mm256_loadu_si256(sources.as_ptr().add(8 * blk) as *const __m256i);
        let f = _mm256_i32gather_ps::<4>(factors.as_ptr(), src);
        // Its own luma times the factor, where no luma is given (or it is NaN).
        let own = _mm256_mul_ps(
            _mm256_div_ps(
                _mm256_add_ps(
                    _mm256_add_ps(_mm256_mul_ps(wr, r), _mm256_mul_ps(wg, g)),
                    _mm256_mul_ps(wb, b),
                ),
                k255,
            ),
            f,
        );
        let l = match lumas {
            Some(l) => {
                let l = _mm256_loadu_ps(l.as_ptr().add(8 * blk));
                _mm256_blendv_ps(l, own, _mm256_cmp_ps::<_CMP_UNORD_Q>(l, l))
            }
            None => own,
        };
        let (r, g, b) = (
            _mm256_mul_ps(r, f),
            _mm256_mul_ps(g, f),
            _mm256_mul_ps(b, f),
        );
        let y = _mm256_add_ps(
            _mm256_add_ps(_mm256_mul_ps(wr, r), _mm256_mul_ps(wg, g)),
            _mm256_mul_ps(wb, b),
        );
        let (dr, db) = (_mm256_sub_ps(r, y), _mm256_sub_ps(b, y));
        let y = _mm256_mul_ps(k255, l);
        let (r, b) = (_mm256_add_ps(y, dr), _mm256_add_ps(y, db));
        let g = _mm256_div_ps(
            _mm256_sub_ps(_mm256_sub_ps(y, _mm256_mul_ps(wr, r)), _mm256_mul_ps(wb, b)),
            wg,
        );
        let rg = _mm_unpacklo_epi64(to_u8(r), to_u8(g));
        let b = to_u8(b);
        let out0 = _mm_or_si128(_mm_shuffle_epi8(rg, rg0), _mm_shuffle_epi8(b, b0));
        let out1 = _mm_or_si128(_mm_shuffle_epi8(rg, rg1), _mm_shuffle_epi8(b, b1));
        _mm_storeu_si128(px as *mut __m128i, out0);
        _mm_storel_epi64(px.add(16) as *mut __m128i, out1);
    }
}

crate::avx2_kernel! {
/// [`compose_row`] in lanes of 8 that the compiler vectorises where it can (the baseline, and
/// a row's last pixels with AVX2): the same operations per pixel as [`luma_with_chroma`], so
/// the same bits.
fn compose_row_lanes(row: &mut [u8], sources: &[u32], factors: &[f32], lumas: Option<&[f32]>) {

    const L: usize = 8;
    let n = sources.len();
    let luma_of = |x: usize, c: [u8; 3], f: f32| -> f32 {
        match lumas {
            Some(l) if !l[x].is_nan() => l[x],
            _ => crate::luminance::luma_rgb8(c[0], c[1], c[2]) * f,
        }
    };
    let whole = n / L * L;
    for x0 in (0..whole).step_by(L) {
        let px = &mut row[3 * x0..3 * (x0 + L)];
        let (mut r, mut g, mut b, mut f, mut l) = ([0f32; L], [0f32; L], [0f32; L], [0f32; L], [0f32; L]);
        for j in 0..L {
            f[j] = factors[sources[x0 + j] as usize];
            let c = [px[3 * j], px[3 * j + 1], px[3 * j + 2]];
            l[j] = luma_of(x0 + j, c, f[j]);
            (r[j], g[j], b[j]) = (c[0] as f32 * f[j], c[1] as f32 * f[j], c[2] as f32 * f[j]);
        }
        for j in 0..L {
            let y = W_R * r[j] + W_G * g[j] + W_B * b[j];
            let (dr, db) = (r[j] - y, b[j] - y);
            let y = 255.0 * l[j];
            (r[j], b[j]) = (y + dr, y + db);
            g[j] = (y - W_R * r[j] - W_B * b[j]) / W_G;
        }
        for j in 0..L {
            px[3 * j] = (r[j] + 0.5).clamp(0.0, 255.0) as u8;
            px[3 * j + 1] = (g[j] + 0.5).clamp(0.0, 255.0) as u8;
            px[3 * j + 2] = (b[j] + 0.5).clamp(0.0, 255.0) as u8;
        }
    }
    for x in whole..n {
        let f = factors[sources[x] as usize];
        let c = [row[3 * x], row[3 * x + 1], row[3 * x + 2]];
        let out = luma_with_chroma(luma_of(x, c, f), c, f);
        row[3 * x..3 * x + 3].copy_from_slice(&out);
    }
}
}

// The default method's colour gather: during the focus pass, the frames of each focus step
// are held for a few steps and the colour of the pixels whose source frame is one of them is
// gathered from them (in the reference geometry of the step's registration).

/// Row y of a colour frame in the reference geometry, span by span (the colour's
/// [`reference_row`], for the pixels that take it): a warped row is blended vertically into
/// the caller's scratch once, at the first span asked for.
pub(crate) struct ColourRow<'a> {
    rgb: &'a RgbImage,
    sampler: Option<&'a Resampler>,
    y: usize,
    blended: bool,
}

impl<'a> ColourRow<'a> {
    pub(crate) fn new(rgb: &'a RgbImage, sampler: Option<&'a Resampler>, y: usize) -> Self {
        ColourRow {
            rgb,
            sampler,
            y,
            blended: false,
        }
    }

    /// Pixels x0..x1 into `out` (3 bytes a pixel); `scratch` holds the blended row between
    /// the calls of one row.
    pub(crate) fn span(&mut self, x0: usize, x1: usize, scratch: &mut Vec<f32>, out: &mut [u8]) {
        match self.sampler {
            Some(sm) => {
                if !self.blended {
                    sm.rgb_row(self.rgb, self.y, scratch);
                    self.blended = true;
                }
                sm.rgb_span(scratch, x0, x1, out)
            }
            None => {
                let i = 3 * self.y * self.rgb.width;
                out.copy_from_slice(&self.rgb.data[i + 3 * x0..i + 3 * x1]);
            }
        }
    }
}

/// A focus step once its measures have fed the tracker: its colour (a dual bracketing's: its
/// narrowest aperture's) and, with several apertures, its lumas per aperture (None: the
/// narrowest, whose luma follows from its colour), kept until [`gather_colour`] takes them.
pub(crate) struct HeldColour {
    pub(crate) k: usize,
    pub(crate) colour: Option<RgbImage>,
    pub(crate) lumas: Vec<Option<Luma>>,
    pub(crate) sampler: Option<Resampler>,
}

impl HeldColour {
    /// Its planes back to the pool.
    pub(crate) fn give_back(self) {
        if let Some(rgb) = self.colour {
            buffers::give_u8(rgb.data);
        }
        for luma in self.lumas.into_iter().flatten() {
            luma.give_back();
        }
    }
}

/// A frame's normalised luma as a focus step keeps it for the all-in-focus gather: its plane,
/// or the 8-bit codes it was decoded from (a quarter of the bytes, and no plane made of them:
/// only the pixels that take this frame's luma convert it, with [`code_to_luma`], as
/// [`LumaCodes::row_into`](crate::image::LumaCodes::row_into) does, so the same bits).
impl Luma {
    /// Pixel (x, y) in the reference geometry: through `sampler`, or as it is.
    #[inline]
    pub(crate) fn at(&self, sampler: Option<&Resampler>, x: usize, y: usize) -> f32 {
        match (self, sampler) {
            (Luma::Plane(p), Some(sm)) => sm.sample(p, x, y),
            (Luma::Plane(p), None) => p.data[y * p.width + x],
            (Luma::Codes(c), Some(sm)) => {
                sm.sample_by(c.width, |i| code_to_luma(c.data[i], c.scale), x, y)
            }
            (Luma::Codes(c), None) => code_to_luma(c.data[y * c.width + x], c.scale),
        }
    }
}

/// The all-in-focus colour of the pixels whose source frame is still one of `held`'s step
/// (frames k·m .. k·m + m − 1 of `m` apertures): its colour in the reference geometry and,
/// into `luma` (several apertures), their source aperture's luma, NaN for the narrowest's.
/// A pixel's source changes only when its curve peaks anew, so gathering a step's frames
/// once they have been held for a few steps (and every held step at the end) gives each
/// pixel the colour of its final source, as gathering at every new peak would, but a rising
/// curve's colour is no longer gathered at every step.
pub(crate) fn gather_colour(
    held: &HeldColour,
    aif: &mut RgbImage,
    luma: Option<&mut [f32]>,
    source_frame: &[u32],
    m: usize,
    grid: SampleGrid,
) {
    // Every step has a colour (a source without one gives its grey as RGB), so a pixel's
    // last gather is its final source's.
    let Some(rgb) = &held.colour else {
        debug_assert!(false, "a held step without colour");
        return;
    };
    let (w, gw, s) = (aif.width, grid.cols(), grid.stride);
    let (first, m32) = ((held.k * m) as u32, m as u32);
    let row =
        |rgb_row: &mut Vec<f32>, y: usize, aif_row: &mut [u8], mut l_row: Option<&mut [f32]>| {
            let src_row = &source_frame[grid.cell(y) * gw..][..gw];
            let mut colour = ColourRow::new(rgb, held.sampler.as_ref(), y);
            // A step is the source of a few pixels of a row, in runs: pieces of the row
            // without one are passed over by a compare that vectorises.
            const PIECE: usize = 32;
            for (p, piece) in src_row.chunks(PIECE).enumerate() {
                if !piece
                    .iter()
                    .fold(false, |any, &f| any | (f.wrapping_sub(first) < m32))
                {
                    continue;
                }
                // Runs of the step's grid points, and the pixels of their blocks in this row
                // at once.
                let ours = |i: usize| piece[i].wrapping_sub(first) < m32;
                let mut i = 0;
                while i < piece.len() {
                    if !ours(i) {
                        i += 1;
                        continue;
                    }
                    let start = i;
                    while i < piece.len() && ours(i) {
                        i += 1;
                    }
                    let (x0, x1) = ((p * PIECE + start) * s, ((p * PIECE + i) * s).min(w));
                    colour.span(x0, x1, rgb_row, &mut aif_row[3 * x0..3 * x1]);
                    if let Some(l_row) = l_row.as_deref_mut() {
                        // Each point's pixels take its source aperture's luma.
                        for (cell, &f) in (p * PIECE + start..).zip(&piece[start..i]) {
                            let luma = &held.lumas[(f - first) as usize];
                            let block = cell * s..((cell + 1) * s).min(w);
                            for (x, l) in block.clone().zip(&mut l_row[block]) {
                                *l = match luma {
                                    Some(luma) => luma.at(held.sampler.as_ref(), x, y),
                                    None => f32::NAN,
                                };
                            }
                        }
                    }
                }
            }
        };
    match luma {
        Some(l) => aif
            .data
            .par_chunks_mut(3 * w)
            .zip(l.par_chunks_mut(w))
            .enumerate()
            .for_each_init(Vec::new, |rgb_row, (y, (a, l))| row(rgb_row, y, a, Some(l))),
        None => aif
            .data
            .par_chunks_mut(3 * w)
            .enumerate()
            .for_each_init(Vec::new, |rgb_row, (y, a)| row(rgb_row, y, a, None)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::luminance::luma_rgb8;

    /// A composed row is luma_with_chroma per pixel, to the bit, in both kernel copies:
    /// with lumas (NaN ones among them) and without, rows that are and are not whole lanes.
    #[test]
    fn composed_rows_are_luma_with_chroma_per_pixel() {
        let mut rng = crate::test_rng::Lcg(11);
        let factors: Vec<f32> = (0..7).map(|_| 0.8 + 0.4 * rng.next()).collect();
        for n in [1usize, 7, 8, 9, 45, 300] {
            let rgb: Vec<u8> = (0..3 * n).map(|_| (rng.next() * 256.0) as u8).collect();
            let sources: Vec<u32> = (0..n).map(|_| (rng.next() * 7.0) as u32).collect();
            let lumas: Vec<f32> = (0..n)
                .map(|i| {
                    if i % 3 == 0 {
                        f32::NAN
                    } else {
                        1.1 * rng.next()
                    }
                })
                .collect();
            for with in [None, Some(&lumas[..])] {
                let want: Vec<u8> = (0..n)
                    .flat_map(|x| {
                        let f = factors[sources[x] as usize];
                        let c = [rgb[3 * x], rgb[3 * x + 1], rgb[3 * x + 2]];
                        let l = match with {
                            Some(l) if !l[x].is_nan() => l[x],
                            _ => luma_rgb8(c[0], c[1], c[2]) * f,
                        };
                        luma_with_chroma(l, c, f)
                    })
                    .collect();
                let mut fast = rgb.clone();
                compose_row(&mut fast, &sources, &factors, with);
                assert_eq!(fast, want, "{n} px, lumas {}", with.is_some());
                let mut plain = rgb.clone();
                crate::simd::plain(|| compose_row(&mut plain, &sources, &factors, with));
                assert_eq!(plain, want, "{n} px, baseline");
            }
        }
    }

    #[test]
    fn picks_the_sharpest_aperture_of_the_rounded_step() {
        let depth = Plane::from_vec(3, 1, vec![0.4, 1.6, 7.0]);
        let mut aif = AllInFocus::new(&depth, 3);
        assert_eq!(aif.needed_steps(3), vec![0, 2]);
        let red = RgbImage::from_vec(3, 1, vec![255, 0, 0, 255, 0, 0, 255, 0, 0]);
        let blue = RgbImage::from_vec(3, 1, vec![0, 0, 255, 0, 0, 255, 0, 0, 255]);
        aif.offer(0, 10, &Plane::from_vec(3, 1, vec![1.0, 9.0, 9.0]), &red);
        aif.offer(0, 11, &Plane::from_vec(3, 1, vec![2.0, 9.0, 9.0]), &blue);
        aif.offer(2, 20, &Plane::from_vec(3, 1, vec![9.0, 3.0, 5.0]), &red);
        aif.offer(2, 21, &Plane::from_vec(3, 1, vec![9.0, 8.0, 4.0]), &blue);
        // Pixel 0 (step 0): blue is sharper; step-2 frames do not touch it.
        assert_eq!(aif.image.pixel(0, 0), [0, 0, 255]);
        // Pixel 1: d = 1.6 rounds to step 2, where blue is sharper.
        assert_eq!(aif.image.pixel(1, 0), [0, 0, 255]);
        assert_eq!(aif.image.pixel(2, 0), [255, 0, 0]);
        assert_eq!(aif.source, vec![11, 21, 20]);
    }

    #[test]
    fn luma_with_chroma_keeps_the_colour_and_moves_only_the_luma() {
        for c in [
            [0u8, 0, 0],
            [255, 255, 255],
            [200, 30, 90],
            [12, 240, 100],
            [90, 90, 91],
        ] {
            let luma = |c: [u8; 3], f: f32| luma_rgb8(c[0], c[1], c[2]) * f;
            // Its own luma gives the colour back.
            assert_eq!(luma_with_chroma(luma(c, 1.0), c, 1.0), c, "{c:?}");
            // An exposure factor scales the colour.
            let half = luma_with_chroma(luma(c, 0.5), c, 0.5);
            for k in 0..3 {
                assert!(
                    (half[k] as f32 - c[k] as f32 * 0.5).abs() <= 0.51,
                    "{c:?} {half:?}"
                );
            }
            // Another luma keeps R − Y and B − Y: a brighter grey stays grey.
            let out = luma_with_chroma(0.6, c, 1.0);
            let back = luma(out, 1.0);
            if out.iter().all(|&v| v > 0 && v < 255) {
                assert!((back - 0.6).abs() < 0.004, "{c:?} {out:?} {back}");
                let d = |o: [u8; 3], k: usize| o[k] as f32 - 255.0 * luma(o, 1.0);
                let din = |k: usize| c[k] as f32 - 255.0 * luma(c, 1.0);
                assert!((d(out, 0) - din(0)).abs() < 1.5 && (d(out, 2) - din(2)).abs() < 1.5);
            }
        }
    }
}
