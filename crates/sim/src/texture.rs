//! Texture families of the scenes' surfaces, and photographs as textures.
//!
//! [`TextureFamily::Procedural`] is the original solid noise texture with micro-structure
//! down to the pixel scale ([`Material::Texture`](crate::scene::Material::Texture)).
//! Photographs have far less fine detail, so two more families imitate them:
//!
//! * [`TextureFamily::Photo`]: every `*.jpg` / `*.png` in a folder, sorted by name; each
//!   surface shows one of them ([`PhotoTexture`]), projected onto two tangent axes,
//!   0.5–1.5 m wide, mirrored-repeated, and filtered by the pixel footprint with a mip
//!   pyramid (box-downsampled levels, trilinear between levels, up to
//!   [`MAX_ANISOTROPY`] samples along the long axis of a slanted footprint), so that
//!   sampling adds no aliased fine detail.
//! * [`TextureFamily::PhotoLike`]: a procedural texture without files whose spectrum
//!   resembles photographs': a few octaves of large-scale gradient noise with 1/f
//!   amplitude falloff (power per octave falling 4× per doubling of frequency), soft-edged
//!   colour patches and a gentle brightness variation; no per-pixel micro-structure.
//!
//! Photographs are decoded as 8-bit RGB and taken as v = code / 255, the simulator's
//! colour convention (it is not gamma-aware: `Scene::reference_sharp` writes v·255 back).

use std::path::{Path, PathBuf};

use dualbracket_core::LoadRequest;
use serde::{Deserialize, Serialize};

use crate::error::SimError;
use crate::scene::{lerp3, octave_noise, smoothstep};

/// Which textures a scene's surfaces get.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum TextureFamily {
    /// Solid noise textures with micro-structure to the pixel scale (the original).
    #[default]
    Procedural,
    /// Smooth procedural textures with a photograph-like spectrum, no files.
    PhotoLike,
    /// The photographs (`*.jpg`, `*.jpeg`, `*.png`, any case) in `dir`, sorted by name.
    Photo { dir: PathBuf },
}

impl TextureFamily {
    pub fn is_procedural(&self) -> bool {
        matches!(self, TextureFamily::Procedural)
    }

    /// "procedural" or "photolike" (case-insensitive), anything else a folder of photos.
    pub fn from_arg(arg: &str) -> TextureFamily {
        match arg.to_ascii_lowercase().as_str() {
            "procedural" => TextureFamily::Procedural,
            "photolike" | "photo-like" => TextureFamily::PhotoLike,
            _ => TextureFamily::Photo {
                dir: PathBuf::from(arg),
            },
        }
    }
}

/// The photographs in `dir` (`*.jpg`, `*.jpeg`, `*.png`, any case), sorted by file name; an
/// error names the folder when it cannot be read or holds none.
pub fn photo_files(dir: &Path) -> Result<Vec<PathBuf>, SimError> {
    let entries = std::fs::read_dir(dir)
        .map_err(|e| SimError::Config(format!("texture folder {}: {e}", dir.display())))?;
    let mut files = Vec::new();
    for entry in entries {
        let entry = entry
            .map_err(|e| SimError::Config(format!("texture folder {}: {e}", dir.display())))?;
        let path = entry.path();
        let ext = path
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase());
        if matches!(ext.as_deref(), Some("jpg" | "jpeg" | "png")) && path.is_file() {
            files.push(path);
        }
    }
    files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
    if files.is_empty() {
        return Err(SimError::Config(format!(
            "texture folder {} holds no *.jpg or *.png photographs",
            dir.display()
        )));
    }
    Ok(files)
}

/// Most samples taken along the long axis of a slanted pixel footprint.
pub const MAX_ANISOTROPY: usize = 8;

/// One level of a mip pyramid: RGB in [0, 1], row-major.
#[derive(Clone, PartialEq)]
struct MipLevel {
    width: usize,
    height: usize,
    data: Vec<[f32; 3]>,
}

/// A photograph as a texture: its mip pyramid, level 0 the image itself and each next level
/// the 2×2 box average of the previous one (an odd last row or column is averaged with
/// itself), down to 1×1. Coordinates are in level-0 texels, texel centres at i + 0.5.
#[derive(Clone, PartialEq)]
pub struct PhotoTexture {
    /// Where it came from (file name), for messages.
    pub name: String,
    levels: Vec<MipLevel>,
}

impl std::fmt::Debug for PhotoTexture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "PhotoTexture({:?}, {}×{}, {} levels)",
            self.name,
            self.width(),
            self.height(),
            self.levels.len()
        )
    }
}

impl PhotoTexture {
    /// Decodes a JPEG or PNG; an error names the file.
    pub fn load(path: &Path) -> Result<PhotoTexture, SimError> {
        let frame = dualbracket_io::decode::decode_frame(path, LoadRequest::new(true))?.frame;
        let rgb = frame.rgb.ok_or_else(|| {
            SimError::Config(format!(
                "texture {}: no colour image decoded",
                path.display()
            ))
        })?;
        let name = path.file_name().map_or_else(
            || path.display().to_string(),
            |n| n.to_string_lossy().into(),
        );
        PhotoTexture::from_rgb8(name, rgb.width, rgb.height, &rgb.data)
            .map_err(|e| SimError::Config(format!("texture {}: {e}", path.display())))
    }

    /// From 8-bit RGB, v = code / 255.
    pub fn from_rgb8(
        name: String,
        width: usize,
        height: usize,
        data: &[u8],
    ) -> Result<PhotoTexture, String> {
        if width == 0 || height == 0 || data.len() != 3 * width * height {
            return Err(format!("bad image size {width}×{height}"));
        }
        let base = data
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]].map(|v| v as f32 / 255.0))
            .collect();
        Ok(PhotoTexture::from_linear(name, width, height, base))
    }

    /// From RGB values (row-major, `width * height` of them).
    pub fn from_linear(
        name: String,
        width: usize,
        height: usize,
        data: Vec<[f32; 3]>,
    ) -> PhotoTexture {
        assert!(width > 0 && height > 0 && data.len() == width * height);
        let mut levels = vec![MipLevel {
            width,
            height,
            data,
        }];
        while let Some(l) = levels.last().filter(|l| l.width > 1 || l.height > 1) {
            let (w, h) = (l.width.div_ceil(2), l.height.div_ceil(2));
            let mut data = Vec::with_capacity(w * h);
            for y in 0..h {
                let (y0, y1) = (2 * y, (2 * y + 1).min(l.height - 1));
                for x in 0..w {
                    let (x0, x1) = (2 * x, (2 * x + 1).min(l.width - 1));
                    let mut acc = [0.0f32; 3];
                    for (xx, yy) in [(x0, y0), (x1, y0), (x0, y1), (x1, y1)] {
                        let v = l.data[yy * l.width + xx];
                        for c in 0..3 {
                            acc[c] += 0.25 * v[c];
                        }
                    }
                    data.push(acc);
                }
            }
            levels.push(MipLevel {
                width: w,
                height: h,
                data,
            });
        }
        PhotoTexture { name, levels }
    }

    pub fn width(&self) -> usize {
        self.levels[0].width
    }
    pub fn height(&self) -> usize {
        self.levels[0].height
    }
    /// Number of mip levels (level 0 is the image).
    pub fn n_levels(&self) -> usize {
        self.levels.len()
    }
    /// Mean colour (the 1×1 top level).
    pub fn mean(&self) -> [f32; 3] {
        self.levels.last().unwrap().data[0]
    }

    /// Bilinear sample of level `l` at level-0 texel coordinates (x, y), mirrored repeat.
    fn bilinear(&self, l: usize, x: f64, y: f64) -> [f32; 3] {
        let (w0, h0) = (self.width() as f64, self.height() as f64);
        let mirror = |v: f64, n: f64| {
            let m = v.rem_euclid(2.0 * n);
            if m > n {
                2.0 * n - m
            } else {
                m
            }
        };
        let lv = &self.levels[l];
        let s = 1.0 / (1u64 << l) as f64;
        let u = mirror(x, w0) * s - 0.5;
        let v = mirror(y, h0) * s - 0.5;
        let (fu, fv) = (u.floor(), v.floor());
        let (tu, tv) = ((u - fu) as f32, (v - fv) as f32);
        // The mirror at the texel level: index −1 is texel 0, index n is texel n − 1.
        let clamp = |i: f64, n: usize| (i.max(0.0) as usize).min(n - 1);
        let (x0, x1) = (clamp(fu, lv.width), clamp(fu + 1.0, lv.width));
        let (y0, y1) = (clamp(fv, lv.height), clamp(fv + 1.0, lv.height));
        let at = |xx: usize, yy: usize| lv.data[yy * lv.width + xx];
        let top = lerp3(at(x0, y0), at(x1, y0), tu);
        let bottom = lerp3(at(x0, y1), at(x1, y1), tu);
        lerp3(top, bottom, tv)
    }

    /// Trilinear sample at level-0 texel coordinates with level of detail `lod` (log2 of
    /// the filter width in level-0 texels; clamped to the pyramid).
    pub fn trilinear(&self, x: f64, y: f64, lod: f64) -> [f32; 3] {
        let top = (self.levels.len() - 1) as f64;
        let lod = if lod.is_finite() {
            lod.clamp(0.0, top)
        } else {
            top
        };
        let l0 = lod.floor() as usize;
        let t = (lod - l0 as f64) as f32;
        let a = self.bilinear(l0, x, y);
        if t <= 0.0 || l0 + 1 >= self.levels.len() {
            return a;
        }
        lerp3(a, self.bilinear(l0 + 1, x, y), t)
    }

    /// The texture averaged over a pixel footprint centred on (x, y) whose sides are the
    /// texel-space vectors `jx`, `jy` (the change of texel coordinates per output pixel step
    /// in x and in y): the level of detail follows the footprint's short axis, and up to
    /// [`MAX_ANISOTROPY`] trilinear samples spread along its long axis.
    pub fn filtered(&self, x: f64, y: f64, jx: [f64; 2], jy: [f64; 2]) -> [f32; 3] {
        let (lx, ly) = (jx[0].hypot(jx[1]), jy[0].hypot(jy[1]));
        let (major_v, major) = if lx >= ly { (jx, lx) } else { (jy, ly) };
        if !(major.is_finite() && major > 0.0) {
            return self.trilinear(x, y, if major > 0.0 { f64::INFINITY } else { 0.0 });
        }
        // Footprint area / long side = its width across the long axis.
        let area = (jx[0] * jy[1] - jx[1] * jy[0]).abs();
        let minor = (area / major).max(major / MAX_ANISOTROPY as f64);
        let n = ((major / minor).ceil() as usize).clamp(1, MAX_ANISOTROPY);
        let lod = (major / n as f64).max(minor).log2();
        if n == 1 {
            return self.trilinear(x, y, lod);
        }
        let mut acc = [0.0f32; 3];
        for i in 0..n {
            let t = (i as f64 + 0.5) / n as f64 - 0.5;
            let v = self.trilinear(x + t * major_v[0], y + t * major_v[1], lod);
            for c in 0..3 {
                acc[c] += v[c] / n as f32;
            }
        }
        acc
    }
}

/// Two orthonormal tangent axes (u, v) perpendicular to `normal`: u along camera x where it
/// can be, v = n × u turned to point down the image (camera +y) or, failing that, forward.
pub fn plane_axes(normal: [f64; 3]) -> [[f64; 3]; 2] {
    let n = normalise(normal);
    let project = |e: [f64; 3]| {
        let d = dot(e, n);
        [e[0] - d * n[0], e[1] - d * n[1], e[2] - d * n[2]]
    };
    let ux = project([1.0, 0.0, 0.0]);
    let u = if dot(ux, ux) > 1e-6 {
        normalise(ux)
    } else {
        normalise(project([0.0, 0.0, 1.0]))
    };
    let mut v = cross(n, u);
    if v[1] < -1e-9 || (v[1].abs() <= 1e-9 && v[2] < 0.0) {
        v = v.map(|c| -c);
    }
    [u, v]
}

/// Camera-facing axes: x and y.
pub const FACING_AXES: [[f64; 3]; 2] = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];

/// Colour of a photo texture at surface point `p` (camera coordinates, metres), the pixel
/// footprint there `footprint_m` (one output-pixel step at the point's depth, measured
/// perpendicular to the view axis): the texel coordinates are ((p·u)/scale_m + offset₀,
/// (p·v)/scale_m + offset₁) photo widths; the footprint is that of the pixel on the plane
/// through p perpendicular to u × v, through the pinhole at the origin.
pub fn photo_colour(
    image: &PhotoTexture,
    scale_m: f64,
    offset: [f64; 2],
    axes: &[[f64; 3]; 2],
    p: [f64; 3],
    footprint_m: f64,
) -> [f32; 3] {
    let [u, v] = *axes;
    let texels_per_m = image.width() as f64 / scale_m;
    let x = (dot(p, u) / scale_m + offset[0]) * image.width() as f64;
    let y = (dot(p, v) / scale_m + offset[1]) * image.width() as f64;
    // Screen-space derivatives: the ray through pixel (dx, dy) is D = (dx, dy, 1); on the
    // plane w·P = w·p the hit moves by fp·(e − (w_e / w·D)·D) per pixel step along e.
    let w = normalise(cross(u, v));
    let d = [p[0] / p[2], p[1] / p[2], 1.0];
    let dn = (d[0] * d[0] + d[1] * d[1] + 1.0).sqrt();
    let mut wd = dot(w, d);
    // Nearly edge-on: cap the stretch (the level of detail then saturates anyway).
    let min_wd = 0.02 * dn;
    if wd.abs() < min_wd {
        wd = if wd < 0.0 { -min_wd } else { min_wd };
    }
    let step = |e: usize| {
        let k = w[e] / wd;
        let mut s = [-k * d[0], -k * d[1], -k * d[2]];
        s[e] += 1.0;
        let s = s.map(|c| c * footprint_m * texels_per_m);
        [dot(s, u), dot(s, v)]
    };
    image.filtered(x, y, step(0), step(1))
}

/// Colour of the photo-like procedural texture at `p` (metres) with pixel footprint
/// `footprint_m`: two colours mixed by a smooth 1/f noise of largest feature `feature_m`,
/// soft-edged patches of a third colour at a larger scale, a ±15 % brightness variation.
/// Octaves finer than ~3 footprints fade out.
pub fn photolike_colour(
    colours: &[[f32; 3]; 3],
    feature_m: f64,
    seed: u64,
    p: [f64; 3],
    footprint_m: f64,
) -> [f32; 3] {
    let f0 = 1.0 / feature_m;
    let n1 = smooth_fbm(p, f0, footprint_m, seed, 6);
    let t = smoothstep(-1.6, 1.6, n1);
    let mut c = lerp3(colours[0], colours[1], t);
    let n2 = smooth_fbm(p, 0.6 * f0, footprint_m, seed ^ 0x9A7C, 4);
    let patch = smoothstep(0.5, 1.1, n2);
    c = lerp3(c, colours[2], patch);
    let n3 = smooth_fbm(p, 1.3 * f0, footprint_m, seed ^ 0xB81, 4);
    let b = 1.0 + 0.15 * n3.clamp(-2.0, 2.0) as f32;
    c.map(|v| (v * b).clamp(0.02, 0.98))
}

/// Sum of `octaves` gradient-noise octaves from frequency `f0` (cycles per metre), lacunarity
/// 2, amplitude halving per octave (1/f), normalised to unit variance; octaves whose
/// wavelength is under 3–6 footprints fade to zero.
fn smooth_fbm(p: [f64; 3], f0: f64, footprint_m: f64, seed: u64, octaves: usize) -> f64 {
    const NOISE_SD: f64 = 0.19;
    // Normalised over all octaves, so that a far surface is smoother, not louder.
    let norm: f64 = (0..octaves).map(|o| 0.25f64.powi(o as i32)).sum();
    let mut sum = 0.0;
    let (mut freq, mut amp) = (f0, 1.0);
    for o in 0..octaves {
        let wavelength_px = 1.0 / (freq * footprint_m.max(1e-12));
        let fade = smoothstep(3.0, 6.0, wavelength_px) as f64;
        if fade <= 0.0 {
            break;
        }
        let n = octave_noise(p, freq, crate::rng::mix(seed.wrapping_add(0x70 + o as u64)));
        sum += amp * fade * n;
        freq *= 2.0;
        amp *= 0.5;
    }
    sum / (NOISE_SD * norm.sqrt())
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn normalise(a: [f64; 3]) -> [f64; 3] {
    let n = dot(a, a).sqrt();
    if n > 0.0 {
        a.map(|c| c / n)
    } else {
        a
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pyramid_levels_are_box_averages() {
        let data: Vec<[f32; 3]> = (0..6 * 4).map(|i| [i as f32, 0.0, 1.0]).collect();
        let t = PhotoTexture::from_linear("t".into(), 6, 4, data);
        assert_eq!(t.n_levels(), 4); // 6×4, 3×2, 2×1, 1×1
                                     // Level 1 texel (0, 0) averages 0, 1, 6, 7.
        let v = t.bilinear(1, 1.0, 1.0);
        assert!((v[0] - 3.5).abs() < 1e-5, "{v:?}");
        assert!((t.mean()[2] - 1.0).abs() < 1e-6);
    }

    #[test]
    fn mirrored_repeat_is_continuous_and_even() {
        let data: Vec<[f32; 3]> = (0..8 * 8).map(|i| [(i % 8) as f32, 0.0, 0.0]).collect();
        let t = PhotoTexture::from_linear("t".into(), 8, 8, data);
        for x in [0.3, 2.7, 5.5] {
            let a = t.trilinear(x, 4.0, 0.0)[0];
            let b = t.trilinear(-x, 4.0, 0.0)[0];
            let c = t.trilinear(16.0 - x, 4.0, 0.0)[0];
            let d = t.trilinear(16.0 + x, 4.0, 0.0)[0];
            assert!((a - b).abs() < 1e-5 && (a - c).abs() < 1e-5 && (a - d).abs() < 1e-5);
        }
    }

    #[test]
    fn plane_axes_are_orthonormal_and_tangent() {
        for n in [
            [0.0, 6.33, 0.717],
            [0.03, 0.0, 0.37],
            [0.0, 0.0, 1.0],
            [1.0, 0.0, 0.0],
        ] {
            let [u, v] = plane_axes(n);
            let nn = normalise(n);
            assert!(dot(u, nn).abs() < 1e-9 && dot(v, nn).abs() < 1e-9);
            assert!((dot(u, u) - 1.0).abs() < 1e-9 && (dot(v, v) - 1.0).abs() < 1e-9);
            assert!(dot(u, v).abs() < 1e-9);
        }
        let [u, v] = plane_axes([0.0, 0.0, 1.0]);
        assert_eq!((u, v), ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0]));
    }

    #[test]
    fn photo_files_lists_images_sorted_and_names_bad_folders() {
        let dir = std::env::temp_dir().join(format!("dbsim-tex-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        for f in ["b.PNG", "a.jpg", "c.txt"] {
            std::fs::write(dir.join(f), b"x").unwrap();
        }
        let files = photo_files(&dir).unwrap();
        let names: Vec<_> = files
            .iter()
            .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, ["a.jpg", "b.PNG"]);
        // A broken file: the error names it.
        let e = PhotoTexture::load(&files[0]).unwrap_err().to_string();
        assert!(e.contains("a.jpg"), "{e}");
        let e = photo_files(&dir.join("missing")).unwrap_err().to_string();
        assert!(e.contains("missing"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
