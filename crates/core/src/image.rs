//! Plain image buffers shared by every crate: a single-channel `f32` plane (luma, focus
//! measures, depth maps) and an interleaved 8-bit RGB image (frames, all-in-focus).
//! Row-major, no padding, `data.len() == width * height (* 3)`.

/// A single-channel `f32` image, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Plane {
    /// Pixels across.
    pub width: usize,
    /// Pixels down.
    pub height: usize,
    /// `width * height` values, row by row.
    pub data: Vec<f32>,
}

impl Plane {
    /// A `width` × `height` plane with every pixel `value`.
    pub fn new(width: usize, height: usize, value: f32) -> Self {
        Plane {
            width,
            height,
            data: vec![value; width * height],
        }
    }

    /// Wraps `data`; panics if its length is not `width * height` (a programming error).
    pub fn from_vec(width: usize, height: usize, data: Vec<f32>) -> Self {
        assert_eq!(data.len(), width * height, "plane data length");
        Plane {
            width,
            height,
            data,
        }
    }

    /// The value at column `x`, row `y`.
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    /// Pixels: `width * height`.
    pub fn len(&self) -> usize {
        self.data.len()
    }

    /// No pixels.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// The mean of every value, summed in f64 (0 for an empty plane; NaN if a value is).
    pub fn mean(&self) -> f64 {
        if self.data.is_empty() {
            return 0.0;
        }
        self.data.iter().map(|&v| v as f64).sum::<f64>() / self.data.len() as f64
    }
}

/// An interleaved 8-bit RGB image, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    /// Pixels across.
    pub width: usize,
    /// Pixels down.
    pub height: usize,
    /// `width * height * 3` bytes, R, G, B per pixel, row by row.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// A black `width` × `height` image.
    pub fn new(width: usize, height: usize) -> Self {
        RgbImage {
            width,
            height,
            data: vec![0; width * height * 3],
        }
    }

    /// Wraps `data`; panics if its length is not `width * height * 3` (a programming error).
    pub fn from_vec(width: usize, height: usize, data: Vec<u8>) -> Self {
        assert_eq!(data.len(), width * height * 3, "rgb data length");
        RgbImage {
            width,
            height,
            data,
        }
    }

    /// The colour at column `x`, row `y`.
    #[inline]
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = 3 * (y * self.width + x);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
}

/// One decoded frame as the pipeline consumes it: luma in [0, 1] (BT.601 weights
/// 0.299 R + 0.587 G + 0.114 B, grey frames as they are) and, when asked for, the colour.
#[derive(Clone, Debug)]
pub struct Frame {
    /// The luma: a plane, or the 8-bit codes it was decoded from.
    pub luma: Luma,
    /// The colour, where it was asked for; `None` otherwise, and from a source without
    /// colour (the pipeline then takes the grey as the colour).
    pub rgb: Option<RgbImage>,
    /// [`Luma::mean`] of `luma`, where the decoder summed it as it wrote the luma (None:
    /// computed when needed).
    pub luma_mean: Option<f64>,
}

impl Frame {
    /// A frame whose luma is `luma` (a [`Plane`] or [`LumaCodes`]).
    pub fn new(luma: impl Into<Luma>, rgb: Option<RgbImage>, luma_mean: Option<f64>) -> Self {
        Frame {
            luma: luma.into(),
            rgb,
            luma_mean,
        }
    }

    /// (width, height) of its luma.
    pub fn size(&self) -> (usize, usize) {
        self.luma.size()
    }
}

/// A frame's luma: a plane of `f32`, or the 8-bit codes it was decoded from (an 8-bit JPEG's
/// Y, a grey file), where the caller asked for them
/// ([`LoadRequest::codes`](crate::source::LoadRequest::codes)) and the source has them. The codes
/// are a quarter of the plane's bytes, and one pass over them less where the consumer
/// computes with the luma row by row ([`Luma::row_into`]): the kernels that read a frame's
/// luma take either, with the same bits.
#[derive(Clone, Debug, PartialEq)]
pub enum Luma {
    /// The luma itself.
    Plane(Plane),
    /// The luma as codes: `code / 255 · scale`.
    Codes(LumaCodes),
}

impl From<Plane> for Luma {
    fn from(p: Plane) -> Self {
        Luma::Plane(p)
    }
}

impl From<LumaCodes> for Luma {
    fn from(c: LumaCodes) -> Self {
        Luma::Codes(c)
    }
}

impl Luma {
    /// (width, height).
    pub fn size(&self) -> (usize, usize) {
        match self {
            Luma::Plane(p) => (p.width, p.height),
            Luma::Codes(c) => (c.width, c.height),
        }
    }

    /// Row y into `out` (as wide as the luma).
    pub fn row_into(&self, y: usize, out: &mut [f32]) {
        match self {
            Luma::Plane(p) => out.copy_from_slice(&p.data[y * p.width..(y + 1) * p.width]),
            Luma::Codes(c) => c.row_into(y, out),
        }
    }

    /// [`mean_luma`](crate::luminance::mean_luma) of the luma (of the codes: with no plane
    /// written, [`LumaCodes::mean`]).
    pub fn mean(&self) -> f64 {
        match self {
            Luma::Plane(p) => crate::luminance::mean_luma(&p.data),
            Luma::Codes(c) => c.mean(),
        }
    }

    /// Scales the luma by `factor` (the luminance normalisation): a plane in place, codes by
    /// their [`LumaCodes::scale`]. Once after decoding, the two give the same bits.
    pub fn scale(&mut self, factor: f32) {
        match self {
            Luma::Plane(p) => crate::luminance::scale_in_place(&mut p.data, factor),
            Luma::Codes(c) => c.scale *= factor,
        }
    }

    /// The plane, made from the codes where it is held as codes (their buffer goes back to
    /// the pool).
    pub fn make_plane(&mut self) -> &mut Plane {
        if let Luma::Codes(c) = self {
            let plane = c.to_plane();
            crate::buffers::give_u8(std::mem::take(&mut c.data));
            *self = Luma::Plane(plane);
        }
        match self {
            Luma::Plane(p) => p,
            Luma::Codes(_) => unreachable!("made a plane"),
        }
    }

    /// The plane, made from the codes where it is held as codes (see [`Luma::make_plane`]).
    pub fn into_plane(mut self) -> Plane {
        self.make_plane();
        match self {
            Luma::Plane(p) => p,
            Luma::Codes(_) => unreachable!("made a plane"),
        }
    }

    /// The plane: borrowed, or made from the codes (a copy, for a caller that only reads).
    pub fn plane(&self) -> std::borrow::Cow<'_, Plane> {
        match self {
            Luma::Plane(p) => std::borrow::Cow::Borrowed(p),
            Luma::Codes(c) => std::borrow::Cow::Owned(c.to_plane()),
        }
    }

    /// Its buffer back to the pool ([`crate::buffers`]).
    pub fn give_back(self) {
        match self {
            Luma::Plane(p) => crate::buffers::give_f32(p.data),
            Luma::Codes(c) => crate::buffers::give_u8(c.data),
        }
    }
}

/// A frame's luma as 8-bit codes (see [`Luma`]): luma = code / 255 · `scale`.
#[derive(Clone, Debug, PartialEq)]
pub struct LumaCodes {
    /// Pixels across.
    pub width: usize,
    /// Pixels down.
    pub height: usize,
    /// `width * height` codes, row by row.
    pub data: Vec<u8>,
    /// The factor the luma of a code is scaled by (1 as decoded; the luminance
    /// normalisation's factor after [`Luma::scale`]).
    pub scale: f32,
}

impl LumaCodes {
    /// Wraps `data` (scale 1); panics if its length is not `width * height` (a programming
    /// error).
    pub fn from_vec(width: usize, height: usize, data: Vec<u8>) -> Self {
        assert_eq!(data.len(), width * height, "codes data length");
        LumaCodes {
            width,
            height,
            data,
            scale: 1.0,
        }
    }

    /// Row y as luma: the bits of converting the code (`code / 255`) and then scaling the
    /// plane by `scale`, as a decoder and the luminance normalisation do.
    pub fn row_into(&self, y: usize, out: &mut [f32]) {
        let w = self.width;
        codes_to_luma(&self.data[y * w..(y + 1) * w], self.scale, out);
    }

    /// The mean of the luma the codes stand for: [`mean_luma`](crate::luminance::mean_luma)
    /// of [`LumaCodes::to_plane`] to the bit (converted and summed a piece at a time in
    /// cache, [`LumaSum`](crate::luminance::LumaSum)), with no plane written.
    pub fn mean(&self) -> f64 {
        // A multiple of 8: every piece but the last fills whole lanes of the sum.
        const PIECE: usize = 4096;
        let mut sum = crate::luminance::LumaSum::new();
        let mut piece = [0f32; PIECE];
        for c in self.data.chunks(PIECE) {
            let l = &mut piece[..c.len()];
            codes_to_luma(c, self.scale, l);
            sum.add(l);
        }
        sum.mean()
    }

    /// The luma plane (a pooled buffer, written in full).
    pub fn to_plane(&self) -> Plane {
        use rayon::prelude::*;
        let mut out = crate::buffers::take_f32(self.data.len());
        out.par_chunks_mut(1 << 16)
            .zip(self.data.par_chunks(1 << 16))
            .for_each(|(o, c)| codes_to_luma(c, self.scale, o));
        Plane::from_vec(self.width, self.height, out)
    }
}

crate::avx2_kernel! {
/// `out[i] = codes[i] / 255 · scale` (two roundings, in that order: the decoder's conversion,
/// then the normalisation's scaling; · 1 changes no bit).
pub fn codes_to_luma(codes: &[u8], scale: f32, out: &mut [f32]) {
    for (o, &c) in out.iter_mut().zip(codes) {
        *o = code_to_luma(c, scale);
    }
}
}

/// One code's luma times `scale`, as [`codes_to_luma`] converts each.
#[inline(always)]
pub(crate) fn code_to_luma(code: u8, scale: f32) -> f32 {
    code as f32 / 255.0 * scale
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Codes to luma is the decoder's conversion (code / 255) and then the normalisation's
    /// scaling (`luminance::scale_in_place`), to the bit, row by row and as a plane, in both
    /// kernel copies; a frame made a plane from its codes has that plane.
    #[test]
    fn codes_give_the_converted_and_scaled_luma() {
        let (w, h) = (300, 7);
        let data: Vec<u8> = (0..w * h).map(|i| (i * 37 % 256) as u8).collect();
        for scale in [1.0f32, 0.87, 1.31] {
            let mut codes = LumaCodes::from_vec(w, h, data.clone());
            let mean = codes.mean();
            codes.scale = scale;
            let mut two_steps: Vec<f32> = data.iter().map(|&c| c as f32 / 255.0).collect();
            crate::luminance::scale_in_place(&mut two_steps, scale);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&codes.to_plane().data), bits(&two_steps));
            assert_eq!(
                mean.to_bits(),
                crate::luminance::mean_luma(
                    &LumaCodes::from_vec(w, h, data.clone()).to_plane().data
                )
                .to_bits()
            );
            assert_eq!(
                codes.mean().to_bits(),
                crate::luminance::mean_luma(&two_steps).to_bits()
            );
            let mut row = vec![0f32; w];
            for y in 0..h {
                codes.row_into(y, &mut row);
                assert_eq!(bits(&row), bits(&two_steps[y * w..(y + 1) * w]));
                crate::simd::plain(|| codes.row_into(y, &mut row));
                assert_eq!(bits(&row), bits(&two_steps[y * w..(y + 1) * w]));
            }
            // Scaled once after decoding, codes and their plane agree.
            let mut coded = Luma::Codes(LumaCodes::from_vec(w, h, data.clone()));
            let mut plane = Luma::Plane(LumaCodes::from_vec(w, h, data.clone()).to_plane());
            coded.scale(scale);
            plane.scale(scale);
            assert_eq!(coded.mean().to_bits(), plane.mean().to_bits());
            assert_eq!(bits(&coded.plane().data), bits(&two_steps));
            assert_eq!(bits(&plane.plane().data), bits(&two_steps));
            let mut frame = Frame::new(codes.clone(), None, None);
            assert_eq!(frame.size(), (w, h));
            assert!(matches!(frame.luma, Luma::Codes(_)));
            assert_eq!(bits(&frame.luma.make_plane().data), bits(&two_steps));
            assert!(matches!(frame.luma, Luma::Plane(_)));
            assert_eq!(frame.size(), (w, h));
        }
    }
}
