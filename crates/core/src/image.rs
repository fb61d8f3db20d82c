//! Plain image buffers shared by every crate: a single-channel `f32` plane (luma, focus
//! measures, depth maps) and an interleaved 8-bit RGB image (frames, all-in-focus).
//! Row-major, no padding, `data.len() == width * height (* 3)`.

/// A single-channel `f32` image, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Plane {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

impl Plane {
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

    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.data[y * self.width + x]
    }

    pub fn len(&self) -> usize {
        self.data.len()
    }

    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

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
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl RgbImage {
    pub fn new(width: usize, height: usize) -> Self {
        RgbImage {
            width,
            height,
            data: vec![0; width * height * 3],
        }
    }

    pub fn from_vec(width: usize, height: usize, data: Vec<u8>) -> Self {
        assert_eq!(data.len(), width * height * 3, "rgb data length");
        RgbImage {
            width,
            height,
            data,
        }
    }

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
    pub luma: Plane,
    pub rgb: Option<RgbImage>,
    /// [`mean_luma`](crate::luminance::mean_luma) of `luma`, where the decoder summed it as it
    /// wrote the plane (None: computed when needed).
    pub luma_mean: Option<f64>,
}
