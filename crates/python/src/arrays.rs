//! A dual bracketing held in memory as a [`FrameSource`]: the frames `depth_from_arrays` is
//! given (H×W grey or H×W×3 RGB; 8-bit, 16-bit or float in [0, 1]), borrowed, not copied,
//! each converted to a frame when the pipeline asks for it, by the io crate's own conversion
//! ([`dualbracket_io::frame_from_samples`]), so the pipeline sees exactly what it would see
//! had the same pixels been read from PNG or TIFF files.
//!
//! Like a manifest (docs/design.md#manifest), every frame names its focus step and aperture, and may
//! name its focus distance and f-number; [`ArraySource::new`] checks the grid as the stack
//! loader does (every cell once, one size) and says what is wrong, naming the frame.

use std::path::PathBuf;

use dualbracket_core::{Frame, FrameSource, LoadRequest, SourceError};
use dualbracket_io::{frame_from_samples, Samples};

/// One frame's pixels, row-major and interleaved (`channels` per pixel).
#[derive(Clone, Copy)]
pub enum Pixels<'a> {
    U8(&'a [u8]),
    U16(&'a [u16]),
    F32(&'a [f32]),
}

impl Pixels<'_> {
    fn len(&self) -> usize {
        match self {
            Pixels::U8(p) => p.len(),
            Pixels::U16(p) => p.len(),
            Pixels::F32(p) => p.len(),
        }
    }
}

/// One frame as given: its pixels, shape and place in the grid.
pub struct ArrayFrame<'a> {
    pub pixels: Pixels<'a>,
    pub width: usize,
    pub height: usize,
    /// 1 (grey) or 3 (RGB).
    pub channels: usize,
    pub focus_index: usize,
    pub aperture_index: usize,
}

/// Per-frame or per-group metadata: `depth_from_arrays` accepts one value per frame (as a
/// manifest has) or one per focus step / aperture.
pub enum Metadata {
    PerFrame(Vec<f64>),
    PerGroup(Vec<f64>),
}

/// What the caller knows beyond the pixels.
#[derive(Default)]
pub struct Optics {
    pub focus_distance_m: Option<Metadata>,
    pub f_number: Option<Metadata>,
    pub focal_length_mm: Option<f64>,
    pub sensor_width_mm: Option<f64>,
}

/// Frames in memory on a complete focus × aperture grid.
pub struct ArraySource<'a> {
    width: usize,
    height: usize,
    n_focus: usize,
    n_apertures: usize,
    /// Index into `frames` of cell k · n_apertures + a.
    grid: Vec<usize>,
    frames: Vec<ArrayFrame<'a>>,
    focus_distances_m: Option<Vec<f64>>,
    f_numbers: Option<Vec<f64>>,
    focal_length_mm: Option<f64>,
    sensor_width_mm: Option<f64>,
}

/// Relative spread within which a focus step's (or aperture's) frames agree, as the stack
/// loader allows.
const AGREE_REL: f64 = 1e-6;

fn positive(what: &str, v: f64) -> Result<f64, String> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(format!("{what} = {v} must be a finite positive number"))
    }
}

/// One value per group from per-frame values (which must agree within a group) or from
/// per-group values as given.
fn per_group(
    meta: Metadata,
    frames: &[ArrayFrame<'_>],
    n: usize,
    group: impl Fn(&ArrayFrame<'_>) -> usize,
    field: &str,
    group_name: &str,
) -> Result<Vec<f64>, String> {
    match meta {
        Metadata::PerGroup(v) => {
            if v.len() != n {
                return Err(format!(
                    "{field}: {} values for {n} {group_name}s (give one per frame or one per {group_name})",
                    v.len()
                ));
            }
            for (g, &x) in v.iter().enumerate() {
                positive(&format!("{field}[{g}]"), x)?;
            }
            Ok(v)
        }
        Metadata::PerFrame(v) => {
            if v.len() != frames.len() {
                return Err(format!(
                    "{field}: {} values for {} frames (give one per frame or one per {group_name})",
                    v.len(),
                    frames.len()
                ));
            }
            let mut out: Vec<Option<(f64, usize)>> = vec![None; n];
            for (i, (f, &x)) in frames.iter().zip(&v).enumerate() {
                positive(&format!("{field}[{i}]"), x)?;
                let g = group(f);
                match out[g] {
                    None => out[g] = Some((x, i)),
                    Some((first, j)) => {
                        if (x - first).abs() > AGREE_REL * first.abs() {
                            return Err(format!(
                                "{field}: frames {j} and {i} are both {group_name} {g} but give {first} and {x}"
                            ));
                        }
                    }
                }
            }
            Ok(out
                .into_iter()
                .map(|o| o.expect("every group has a frame").0)
                .collect())
        }
    }
}

impl<'a> ArraySource<'a> {
    /// Checks the frames and their metadata; the error says which frame or value is wrong.
    pub fn new(frames: Vec<ArrayFrame<'a>>, optics: Optics) -> Result<Self, String> {
        let first = frames.first().ok_or("frames: no frames given")?;
        let (width, height) = (first.width, first.height);
        if width == 0 || height == 0 {
            return Err(format!("frames[0]: empty ({width}×{height})"));
        }
        for (i, f) in frames.iter().enumerate() {
            if (f.width, f.height) != (width, height) {
                return Err(format!(
                    "frames[{i}] is {}×{} but frames[0] is {width}×{height} (all frames must be one size)",
                    f.width, f.height
                ));
            }
            if f.channels != 1 && f.channels != 3 {
                return Err(format!(
                    "frames[{i}]: {} channels (give H×W grey or H×W×3 RGB)",
                    f.channels
                ));
            }
            if f.pixels.len() != width * height * f.channels {
                return Err(format!(
                    "frames[{i}]: {} samples for {width}×{height}×{}",
                    f.pixels.len(),
                    f.channels
                ));
            }
        }
        let n_focus = frames.iter().map(|f| f.focus_index).max().unwrap_or(0) + 1;
        let n_apertures = frames.iter().map(|f| f.aperture_index).max().unwrap_or(0) + 1;
        let mut grid = vec![usize::MAX; n_focus * n_apertures];
        for (i, f) in frames.iter().enumerate() {
            let cell = &mut grid[f.focus_index * n_apertures + f.aperture_index];
            if *cell != usize::MAX {
                return Err(format!(
                    "frames[{}] and frames[{i}] are both focus step {}, aperture {}",
                    *cell, f.focus_index, f.aperture_index
                ));
            }
            *cell = i;
        }
        if let Some(missing) = grid.iter().position(|&c| c == usize::MAX) {
            return Err(format!(
                "no frame for focus step {}, aperture {} ({} frames given for a grid of {n_focus} focus steps × {n_apertures} apertures; every cell needs one)",
                missing / n_apertures,
                missing % n_apertures,
                frames.len()
            ));
        }
        let focus_distances_m = optics
            .focus_distance_m
            .map(|m| {
                per_group(
                    m,
                    &frames,
                    n_focus,
                    |f| f.focus_index,
                    "focus_distance_m",
                    "focus step",
                )
            })
            .transpose()?;
        let f_numbers = optics
            .f_number
            .map(|m| {
                per_group(
                    m,
                    &frames,
                    n_apertures,
                    |f| f.aperture_index,
                    "f_number",
                    "aperture",
                )
            })
            .transpose()?;
        if let Some(v) = optics.focal_length_mm {
            positive("focal_length_mm", v)?;
        }
        if let Some(v) = optics.sensor_width_mm {
            positive("sensor_width_mm", v)?;
        }
        Ok(ArraySource {
            width,
            height,
            n_focus,
            n_apertures,
            grid,
            frames,
            focus_distances_m,
            f_numbers,
            focal_length_mm: optics.focal_length_mm,
            sensor_width_mm: optics.sensor_width_mm,
        })
    }

    pub fn focal_length_mm(&self) -> Option<f64> {
        self.focal_length_mm
    }
    pub fn sensor_width_mm(&self) -> Option<f64> {
        self.sensor_width_mm
    }
    /// The index in the caller's list of frame (k, a).
    pub fn position(&self, focus_index: usize, aperture_index: usize) -> usize {
        self.grid[focus_index * self.n_apertures + aperture_index]
    }
}

impl FrameSource for ArraySource<'_> {
    fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }
    fn n_focus(&self) -> usize {
        self.n_focus
    }
    fn n_apertures(&self) -> usize {
        self.n_apertures
    }
    fn load(&self, k: usize, a: usize, request: LoadRequest) -> Result<Frame, SourceError> {
        let i = self.position(k, a);
        let f = &self.frames[i];
        // A copy per load, as a decoder makes a buffer per file: the conversion owns it.
        let samples = match f.pixels {
            Pixels::U8(p) => Samples::U8(p.to_vec()),
            Pixels::U16(p) => Samples::U16(p.to_vec()),
            Pixels::F32(p) => Samples::F32(p.to_vec()),
        };
        let name = PathBuf::from(format!("frames[{i}]"));
        frame_from_samples(&name, f.width, f.height, f.channels, samples, request.rgb)
            .map_err(|e| Box::new(e) as SourceError)
    }
    fn focus_distances_m(&self) -> Option<Vec<f64>> {
        self.focus_distances_m.clone()
    }
    fn f_numbers(&self) -> Option<Vec<f64>> {
        self.f_numbers.clone()
    }
    fn focal_length_m(&self) -> Option<f64> {
        self.focal_length_mm.map(|f| f * 1e-3)
    }
    fn sensor_width_m(&self) -> Option<f64> {
        self.sensor_width_mm.map(|w| w * 1e-3)
    }
    fn frame_name(&self, k: usize, a: usize) -> Option<String> {
        Some(format!("frames[{}]", self.position(k, a)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(pixels: Pixels<'_>, k: usize, a: usize, channels: usize) -> ArrayFrame<'_> {
        ArrayFrame {
            pixels,
            width: 2,
            height: 2,
            channels,
            focus_index: k,
            aperture_index: a,
        }
    }

    #[test]
    fn pixels_convert_as_a_file_would() {
        let rgb: Vec<u8> = vec![255, 0, 0, 0, 255, 0, 0, 0, 255, 128, 128, 128];
        let grey16: Vec<u16> = vec![0, 65535, 257, 32768];
        let src = ArraySource::new(
            vec![
                frame(Pixels::U8(&rgb), 0, 0, 3),
                frame(Pixels::U16(&grey16), 1, 0, 1),
            ],
            Optics::default(),
        )
        .unwrap();
        assert_eq!((src.n_focus(), src.n_apertures()), (2, 1));
        let f = src.load(0, 0, LoadRequest::new(true)).unwrap();
        let want = dualbracket_io::frame_from_samples(
            std::path::Path::new("x"),
            2,
            2,
            3,
            Samples::U8(rgb.clone()),
            true,
        )
        .unwrap();
        assert_eq!(f.luma.plane().data, want.luma.plane().data);
        assert_eq!(f.rgb.unwrap().data, rgb);
        let g = src.load(1, 0, LoadRequest::new(true)).unwrap();
        assert_eq!(
            g.luma.plane().data,
            [0.0, 1.0, 257.0 / 65535.0, 32768.0 / 65535.0]
        );
        // 16-bit colour rounds to 8 bits as the PNG reader does: (s + 128) / 257.
        assert_eq!(g.rgb.unwrap().data[6..9], [1, 1, 1]);
    }

    #[test]
    fn grid_and_metadata_errors_name_the_frame() {
        let px = vec![0u8; 4];
        let two = |k0, a0, k1, a1| {
            vec![
                frame(Pixels::U8(&px), k0, a0, 1),
                frame(Pixels::U8(&px), k1, a1, 1),
            ]
        };
        let e = ArraySource::new(two(0, 0, 0, 0), Optics::default())
            .err()
            .unwrap();
        assert!(
            e.contains("frames[0] and frames[1] are both focus step 0"),
            "{e}"
        );
        let e = ArraySource::new(two(0, 0, 1, 1), Optics::default())
            .err()
            .unwrap();
        assert!(e.contains("no frame for focus step 0, aperture 1"), "{e}");
        let optics = Optics {
            f_number: Some(Metadata::PerFrame(vec![2.8, 4.0])),
            ..Optics::default()
        };
        let e = ArraySource::new(two(0, 0, 1, 0), optics).err().unwrap();
        assert!(
            e.contains("f_number: frames 0 and 1 are both aperture 0"),
            "{e}"
        );
        let optics = Optics {
            focus_distance_m: Some(Metadata::PerGroup(vec![0.5, -1.0])),
            ..Optics::default()
        };
        let e = ArraySource::new(two(0, 0, 1, 0), optics).err().unwrap();
        assert!(e.contains("focus_distance_m[1] = -1"), "{e}");
        let optics = Optics {
            focus_distance_m: Some(Metadata::PerGroup(vec![0.5, 1.0])),
            f_number: Some(Metadata::PerFrame(vec![2.8, 2.8])),
            ..Optics::default()
        };
        let src = ArraySource::new(two(0, 0, 1, 0), optics).unwrap();
        assert_eq!(src.focus_distances_m(), Some(vec![0.5, 1.0]));
        assert_eq!(src.f_numbers(), Some(vec![2.8]));
    }
}
