//! Scenes as ground truth in the reference (pinhole, focus step 0, magnification 1) image:
//! a sharp colour image (linear-ish RGB, `f32` in [0, 1]), the axial depth z in metres of
//! every pixel, and a mask of low-texture pixels.
//!
//! Geometry is traced exactly: camera coordinates are x right, y down, z forward (metres),
//! the pinhole sits at the origin with the lens focal length as its image distance, and
//! pixel (x, y) looks along (X/f, Y/f, 1) with X, Y its centre on the sensor. Surfaces
//! (planes, boxes, vertical cylinders, thin rods) carry textures of the configured
//! [`TextureFamily`]. The default, procedural, are solid textures: multi-octave 3D value
//! noise with seeded lattice hashes and offsets (so nothing repeats), hard-edged colour
//! patches, and micro-structure down to 1–2 px wavelength in the reference image —
//! equal-amplitude gradient-noise grain, oriented fibres and sparse speckles, giving a 3×3
//! local contrast of roughly 10–20 % of the mean at every distance — all band-limited by the
//! pixel footprint at the hit so far surfaces do not alias. The photo-like and photographic
//! families ([`crate::texture`]) have far less fine detail. The low-texture material stays
//! nearly uniform in every family. Colour is supersampled 2×2; depth and the mask come from
//! the pixel centre.
//!
//! The maps extend `margin` pixels beyond the frame on every side, because a blurred or
//! breathing-magnified frame sees a little more of the scene than the reference frame.

use std::path::PathBuf;
use std::sync::Arc;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use dualbracket_core::{Plane, RgbImage};

use crate::camera::CameraConfig;
use crate::error::SimError;
use crate::rng::{hash, mix, Rng};
use crate::texture::{
    photo_colour, photo_files, photolike_colour, plane_axes, PhotoTexture, TextureFamily,
    FACING_AXES,
};

/// Depth given to rays that hit nothing, metres.
pub const BACKGROUND_DEPTH_M: f64 = 1000.0;

/// The built-in scenes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SceneKind {
    /// A tabletop receding from 0.3 m to ~2.5 m, a back wall at 2.6–2.85 m, textured boxes
    /// and a cylinder at 0.35–1.8 m, and one low-texture box at 1.0 m (flagged in the mask).
    #[default]
    Desk,
    /// One textured slanted plane, inverse depth linear in the image row: 0.3 m at the
    /// bottom edge to 3 m at the top edge.
    Plane,
    /// Five fronto-parallel textured vertical bands at 0.35, 0.55, 0.9, 1.5 and 2.6 m.
    Steps,
    /// Fine structures and dark areas: thin vertical rods ([`FINE_RODS`], 4–8 mm wide at
    /// 0.45–2 m) and diagonal wires ([`FINE_WIRES`], 3–8 mm thick at 0.6–1.8 m) in front of
    /// a textured back wall at about 2.5 m, a slanted plane receding from 1 m at the left
    /// edge to the wall, and a dark textured panel (mean albedo [`FINE_DARK_ALBEDO`]) at
    /// 1.6 m in the lower right.
    Fine,
    /// One fronto-parallel textured plane at `depth_m` (for tests).
    Fronto { depth_m: f64 },
}

impl SceneKind {
    /// "desk", "plane", "steps" or "fine" (case-insensitive).
    pub fn from_name(name: &str) -> Result<SceneKind, SimError> {
        match name.to_ascii_lowercase().as_str() {
            "desk" => Ok(SceneKind::Desk),
            "plane" => Ok(SceneKind::Plane),
            "steps" => Ok(SceneKind::Steps),
            "fine" => Ok(SceneKind::Fine),
            other => Err(SimError::Config(format!(
                "unknown scene {other:?} (expected desk, plane, steps or fine)"
            ))),
        }
    }

    pub fn name(&self) -> &'static str {
        match self {
            SceneKind::Desk => "desk",
            SceneKind::Plane => "plane",
            SceneKind::Steps => "steps",
            SceneKind::Fine => "fine",
            SceneKind::Fronto { .. } => "fronto",
        }
    }

    /// The scene's surfaces with procedural textures; `seed` picks textures and colours.
    pub fn geometry(&self, seed: u64) -> Geometry {
        self.textured_geometry(seed, &TextureFamily::Procedural)
            .expect("procedural textures need no files")
    }

    /// The scene's surfaces with textures of `family`; `seed` picks textures, colours and
    /// (for photographs) which photo each surface shows, its size and offset. Procedural
    /// textures give exactly [`SceneKind::geometry`]. Fails only when photographs cannot
    /// be listed or decoded (the message names the folder or file).
    pub fn textured_geometry(
        &self,
        seed: u64,
        family: &TextureFamily,
    ) -> Result<Geometry, SimError> {
        let mut t = Texturer::new(hash(&[seed, 0x5CE9E]), family)?;
        let mut g = Geometry::default();
        match self {
            SceneKind::Desk => {
                // Table: 1/z = 0.717 + 6.33·(Y/f): 0.3 m at the bottom of a 3:2 frame,
                // meeting the wall at about the image centre.
                let table = [0.0, 6.33, 0.717];
                g.push(Shape::plane(table, 1.0), t.tex(0.08, Facing::Plane(table))?);
                // Back wall, slightly slanted: 1/z = 1/2.7 + 0.03·(X/f).
                let wall = [0.03, 0.0, 1.0 / 2.7];
                g.push(Shape::plane(wall, 1.0), t.tex(0.25, Facing::Plane(wall))?);
                let table_y = |z: f64| (1.0 - 0.717 * z) / 6.33;
                // Near small box, tall box, far box, a cylinder.
                g.push(
                    Shape::cuboid([0.0, 0.05, 0.35], [0.08, table_y(0.42) + 0.01, 0.42]),
                    t.tex(0.02, Facing::Camera)?,
                );
                g.push(
                    Shape::cuboid([-0.26, -0.06, 0.55], [-0.1, table_y(0.7) + 0.01, 0.7]),
                    t.tex(0.04, Facing::Camera)?,
                );
                g.push(
                    Shape::cuboid([-0.55, -0.12, 1.5], [-0.22, table_y(1.8) + 0.01, 1.8]),
                    t.tex(0.08, Facing::Camera)?,
                );
                g.push(
                    Shape::Cylinder {
                        centre_x: 0.13,
                        centre_z: 0.5,
                        radius: 0.045,
                        y_min: -0.07,
                        y_max: table_y(0.55) + 0.01,
                    },
                    t.tex(0.03, Facing::Camera)?,
                );
                // The low-texture box (in every texture family).
                let c = hsv(t.rng.range(0.0, 1.0), 0.35, 0.7);
                g.push(
                    Shape::cuboid([0.16, -0.14, 1.0], [0.42, table_y(1.25) + 0.01, 1.25]),
                    Material::LowTexture {
                        colour: c,
                        amplitude: 0.004,
                        seed: t.rng.next_u64(),
                    },
                );
            }
            SceneKind::Plane => {
                let n = [0.0, 3.632, 1.833];
                g.push(Shape::plane(n, 1.0), t.tex(0.06, Facing::Plane(n))?);
            }
            SceneKind::Steps => {
                let depths = [0.35, 0.55, 0.9, 1.5, 2.6];
                // Bands split the horizontal field (X/f in ±0.62 for a 22.3 mm sensor
                // behind 18 mm) into fifths; the outer ones run far past the frame.
                for (i, &z) in depths.iter().enumerate() {
                    let lo = if i == 0 {
                        -100.0
                    } else {
                        -0.62 + 0.248 * i as f64
                    };
                    let hi = if i == 4 {
                        100.0
                    } else {
                        -0.62 + 0.248 * (i + 1) as f64
                    };
                    g.push(
                        Shape::cuboid([lo * z, -100.0, z], [hi * z, 100.0, z + 1e-3]),
                        t.tex(0.05 * z.sqrt(), Facing::Camera)?,
                    );
                }
            }
            SceneKind::Fine => {
                // Back wall at about 2.5 m: 1/z = 0.4 + 0.02·(X/f).
                let wall = [0.02, 0.0, 0.4];
                g.push(Shape::plane(wall, 1.0), t.tex(0.25, Facing::Plane(wall))?);
                // Left: a slanted plane receding from 1.0 m at the left edge of the frame to
                // the wall at X/f ≈ −0.25: 1/z = −0.005 − 1.62·(X/f).
                let side = [-1.62, 0.0, -0.005];
                g.push(Shape::plane(side, 1.0), t.tex(0.15, Facing::Plane(side))?);
                // Lower right: a dark textured panel at 1.6 m.
                g.push(
                    Shape::cuboid([0.32, 0.08, 1.6], [2.0, 2.0, 1.62]),
                    t.dark(0.08, Facing::Camera, FINE_DARK_ALBEDO)?,
                );
                // Thin vertical rods (square section) and diagonal wires at several depths.
                for &(x_f, z, w) in &FINE_RODS {
                    let x = x_f * z;
                    g.push(
                        Shape::cuboid([x - 0.5 * w, -10.0, z], [x + 0.5 * w, 10.0, z + w]),
                        t.tex(0.01, Facing::Camera)?,
                    );
                }
                for wire in &FINE_WIRES {
                    let ([x0, y0], [x1, y1], z) = (wire.from, wire.to, wire.depth_m);
                    g.push(
                        Shape::Rod {
                            a: [x0 * z, y0 * z, z],
                            b: [x1 * z, y1 * z, z],
                            radius: wire.radius_m,
                        },
                        t.tex(0.01, Facing::Camera)?,
                    );
                }
            }
            SceneKind::Fronto { depth_m } => {
                let n = [0.0, 0.0, 1.0];
                g.push(
                    Shape::plane(n, *depth_m),
                    t.tex(0.05 * depth_m.sqrt(), Facing::Plane(n))?,
                );
            }
        }
        Ok(g)
    }
}

/// The fine scene's vertical rods: (X/f of the centre, depth of the front face in metres,
/// width = depth extent in metres). Widths grow with depth so that each spans about 2–5
/// pixels of a 720-px frame.
pub const FINE_RODS: [(f64, f64, f64); 5] = [
    (-0.18, 0.45, 0.004),
    (0.42, 0.7, 0.004),
    (0.12, 1.0, 0.005),
    (-0.38, 1.4, 0.006),
    (-0.02, 2.0, 0.008),
];

/// One of the fine scene's diagonal wires ([`Shape::Rod`]), its axis at a constant depth.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FineWire {
    /// End points (X/f, Y/f), beyond the frame.
    pub from: [f64; 2],
    pub to: [f64; 2],
    /// Depth of the axis, metres.
    pub depth_m: f64,
    pub radius_m: f64,
}

/// The fine scene's diagonal wires.
pub const FINE_WIRES: [FineWire; 3] = [
    FineWire {
        from: [-0.8, -0.55],
        to: [0.8, 0.5],
        depth_m: 0.6,
        radius_m: 0.0015,
    },
    FineWire {
        from: [-0.8, 0.5],
        to: [0.8, -0.25],
        depth_m: 1.2,
        radius_m: 0.0025,
    },
    FineWire {
        from: [-0.8, -0.05],
        to: [0.8, -0.5],
        depth_m: 1.8,
        radius_m: 0.004,
    },
];

/// Mean albedo (luma) of the fine scene's dark panel.
pub const FINE_DARK_ALBEDO: f32 = 0.07;

/// How a surface faces the camera, for projecting a photograph onto it.
#[derive(Clone, Copy, Debug)]
enum Facing {
    /// A plane with this normal: axes in the plane.
    Plane([f64; 3]),
    /// Boxes, cylinders, rods: camera x and y.
    Camera,
}

/// Draws the materials of one texture family from the scene's random stream. Photographs:
/// each surface gets a random photo not yet shown in the scene (while there are any), a
/// width of 0.5–1.5 m and a random offset in the mirrored period.
struct Texturer {
    family: TextureFamily,
    rng: Rng,
    photos: Vec<PathBuf>,
    loaded: Vec<Option<Arc<PhotoTexture>>>,
    /// Photos already shown by a surface (each is shown once before any repeats).
    used: Vec<bool>,
}

impl Texturer {
    fn new(stream: u64, family: &TextureFamily) -> Result<Texturer, SimError> {
        let photos = match family {
            TextureFamily::Photo { dir } => photo_files(dir)?,
            _ => Vec::new(),
        };
        Ok(Texturer {
            family: family.clone(),
            rng: Rng::new(stream),
            loaded: vec![None; photos.len()],
            used: vec![false; photos.len()],
            photos,
        })
    }

    fn photo(&mut self, i: usize) -> Result<Arc<PhotoTexture>, SimError> {
        if self.loaded[i].is_none() {
            self.loaded[i] = Some(Arc::new(PhotoTexture::load(&self.photos[i])?));
        }
        Ok(self.loaded[i].clone().unwrap())
    }

    /// A textured material; `feature_m` is the procedural families' largest feature.
    fn tex(&mut self, feature_m: f64, facing: Facing) -> Result<Material, SimError> {
        match self.family {
            TextureFamily::Procedural => Ok(Material::random_texture(&mut self.rng, feature_m)),
            TextureFamily::PhotoLike => Ok(Material::random_photolike(
                &mut self.rng,
                PHOTOLIKE_FEATURE_SCALE * feature_m,
            )),
            TextureFamily::Photo { .. } => {
                // A random photo among those not shown yet (all again once each is).
                if self.used.iter().all(|&u| u) {
                    self.used.iter_mut().for_each(|u| *u = false);
                }
                let free: Vec<usize> = (0..self.used.len()).filter(|&i| !self.used[i]).collect();
                let pick = (self.rng.uniform() * free.len() as f64) as usize;
                let i = free[pick.min(free.len() - 1)];
                self.used[i] = true;
                let scale_m = self.rng.range(0.5, 1.5);
                let offset = [self.rng.range(0.0, 2.0), self.rng.range(0.0, 2.0)];
                let axes = match facing {
                    Facing::Plane(normal) => plane_axes(normal),
                    Facing::Camera => FACING_AXES,
                };
                Ok(Material::Photo {
                    image: self.photo(i)?,
                    scale_m,
                    offset,
                    axes,
                })
            }
        }
    }

    /// A textured material darkened to a mean luma of about `albedo`.
    fn dark(&mut self, feature_m: f64, facing: Facing, albedo: f32) -> Result<Material, SimError> {
        let base = self.tex(feature_m, facing)?;
        let mean = base.mean_luma_estimate();
        Ok(Material::Scaled {
            base: Box::new(base),
            gain: (albedo / mean.max(1e-3)).min(1.0),
        })
    }
}

/// Largest feature of a photo-like texture over that of the procedural texture it replaces.
pub const PHOTOLIKE_FEATURE_SCALE: f64 = 4.0;

/// A surface's shape, in camera coordinates (metres; x right, y down, z forward).
#[derive(Clone, Debug, PartialEq)]
pub enum Shape {
    /// Points P with normal·P = offset.
    Plane { normal: [f64; 3], offset: f64 },
    /// Axis-aligned box.
    Cuboid { min: [f64; 3], max: [f64; 3] },
    /// Vertical (y-axis) cylinder, closed by no caps (its top is never seen from above).
    Cylinder {
        centre_x: f64,
        centre_z: f64,
        radius: f64,
        y_min: f64,
        y_max: f64,
    },
    /// A thin cylinder of `radius` around the segment from `a` to `b` (open: no end caps).
    Rod {
        a: [f64; 3],
        b: [f64; 3],
        radius: f64,
    },
}

impl Shape {
    pub fn plane(normal: [f64; 3], offset: f64) -> Shape {
        Shape::Plane { normal, offset }
    }
    pub fn cuboid(min: [f64; 3], max: [f64; 3]) -> Shape {
        Shape::Cuboid { min, max }
    }

    /// Ray parameter t (= axial depth z, since the ray is (dx, dy, 1)) of the first hit.
    pub fn intersect(&self, d: [f64; 3]) -> Option<f64> {
        match *self {
            Shape::Plane { normal, offset } => {
                let nd = normal[0] * d[0] + normal[1] * d[1] + normal[2] * d[2];
                if nd.abs() < 1e-15 {
                    return None;
                }
                let t = offset / nd;
                (t > 1e-6).then_some(t)
            }
            Shape::Cuboid { min, max } => {
                let (mut t0, mut t1) = (1e-6f64, f64::INFINITY);
                for i in 0..3 {
                    if d[i].abs() < 1e-15 {
                        if 0.0 < min[i] || 0.0 > max[i] {
                            return None;
                        }
                    } else {
                        let (a, b) = (min[i] / d[i], max[i] / d[i]);
                        t0 = t0.max(a.min(b));
                        t1 = t1.min(a.max(b));
                    }
                }
                (t0 <= t1 && t0 > 1e-6).then_some(t0)
            }
            Shape::Cylinder {
                centre_x,
                centre_z,
                radius,
                y_min,
                y_max,
            } => {
                // (t dx − cx)² + (t − cz)² = r²
                let a = d[0] * d[0] + 1.0;
                let b = -2.0 * (d[0] * centre_x + centre_z);
                let c = centre_x * centre_x + centre_z * centre_z - radius * radius;
                let disc = b * b - 4.0 * a * c;
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                for t in [(-b - sq) / (2.0 * a), (-b + sq) / (2.0 * a)] {
                    let y = t * d[1];
                    if t > 1e-6 && y >= y_min && y <= y_max {
                        return Some(t);
                    }
                }
                None
            }
            Shape::Rod { a, b, radius } => {
                // Axis a + s·e, s in [0, len]; |(t d − a) − ((t d − a)·e) e|² = r².
                let ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                let len = (ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]).sqrt();
                if len.is_nan() || len <= 0.0 {
                    return None;
                }
                let e = ab.map(|c| c / len);
                let dot = |u: [f64; 3], v: [f64; 3]| u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
                let (de, ae) = (dot(d, e), dot(a, e));
                let w = [d[0] - de * e[0], d[1] - de * e[1], d[2] - de * e[2]];
                let q = [ae * e[0] - a[0], ae * e[1] - a[1], ae * e[2] - a[2]];
                let qa = dot(w, w);
                if qa < 1e-18 {
                    return None;
                }
                let qb = 2.0 * dot(w, q);
                let qc = dot(q, q) - radius * radius;
                let disc = qb * qb - 4.0 * qa * qc;
                if disc < 0.0 {
                    return None;
                }
                let sq = disc.sqrt();
                for t in [(-qb - sq) / (2.0 * qa), (-qb + sq) / (2.0 * qa)] {
                    let s = t * de - ae;
                    if t > 1e-6 && (0.0..=len).contains(&s) {
                        return Some(t);
                    }
                }
                None
            }
        }
    }
}

/// How a surface looks.
#[derive(Clone, Debug, PartialEq)]
pub enum Material {
    /// Aperiodic solid texture: noise mixing `colours[0]`/`colours[1]`, hard-edged patches of
    /// `colours[2]`, fine brightness detail, and micro-structure (grain, fibres, speckles;
    /// its style drawn from `seed`) down to the pixel scale; `feature_m` is the largest
    /// feature size.
    Texture {
        colours: [[f32; 3]; 3],
        feature_m: f64,
        seed: u64,
    },
    /// One colour everywhere.
    Constant([f32; 3]),
    /// Nearly uniform colour with noise of the given (tiny) amplitude; flagged in the mask.
    LowTexture {
        colour: [f32; 3],
        amplitude: f32,
        seed: u64,
    },
    /// Photograph-like solid texture without files ([`TextureFamily::PhotoLike`]): smooth
    /// 1/f noise mixing `colours[0]`/`colours[1]`, soft-edged patches of `colours[2]`, no
    /// micro-structure; `feature_m` is the largest feature size.
    PhotoLike {
        colours: [[f32; 3]; 3],
        feature_m: f64,
        seed: u64,
    },
    /// A photograph projected onto the tangent axes `axes` (unit vectors, camera
    /// coordinates): texel coordinates ((p·u)/scale_m + offset₀, (p·v)/scale_m + offset₁)
    /// photo widths, so the photo is `scale_m` metres wide; mirrored repeat; filtered by
    /// the pixel footprint with its mip pyramid ([`crate::texture::photo_colour`]).
    Photo {
        image: Arc<PhotoTexture>,
        scale_m: f64,
        offset: [f64; 2],
        axes: [[f64; 3]; 2],
    },
    /// Another material with its colour multiplied by `gain` (a darker albedo).
    Scaled { base: Box<Material>, gain: f32 },
}

impl Material {
    /// A texture with random, varied colours.
    pub fn random_texture(rng: &mut Rng, feature_m: f64) -> Material {
        let h = rng.uniform();
        let colours = [
            hsv(h, rng.range(0.3, 0.8), rng.range(0.55, 0.9)),
            hsv(
                h + rng.range(0.1, 0.4),
                rng.range(0.2, 0.7),
                rng.range(0.15, 0.45),
            ),
            hsv(
                h + rng.range(0.4, 0.6),
                rng.range(0.4, 0.9),
                rng.range(0.4, 0.95),
            ),
        ];
        Material::Texture {
            colours,
            feature_m,
            seed: rng.next_u64(),
        }
    }

    /// A photo-like texture ([`Material::PhotoLike`]) with random, varied colours.
    pub fn random_photolike(rng: &mut Rng, feature_m: f64) -> Material {
        let h = rng.uniform();
        let colours = [
            hsv(h, rng.range(0.2, 0.6), rng.range(0.45, 0.85)),
            hsv(
                h + rng.range(-0.12, 0.12),
                rng.range(0.2, 0.7),
                rng.range(0.15, 0.45),
            ),
            hsv(
                h + rng.range(0.3, 0.7),
                rng.range(0.3, 0.8),
                rng.range(0.3, 0.9),
            ),
        ];
        Material::PhotoLike {
            colours,
            feature_m,
            seed: rng.next_u64(),
        }
    }

    /// Mean BT.601 luma of the material over a deterministic spread of points in a metre
    /// cube at 1–2 m, seen with a 5 mm footprint.
    pub fn mean_luma_estimate(&self) -> f32 {
        let n = 256;
        let mut acc = 0.0f64;
        for i in 0..n {
            let h = mix(0x3EA7 + i as u64);
            let u = |k: u32| ((h >> (k * 20)) & 0xF_FFFF) as f64 / (1u64 << 20) as f64;
            let c = self.colour([u(0) - 0.5, u(1) - 0.5, 1.0 + u(2)], 0.005);
            acc += (0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2]) as f64;
        }
        (acc / n as f64) as f32
    }

    /// Colour at point `p` (metres) seen with a pixel footprint of `footprint_m`.
    pub fn colour(&self, p: [f64; 3], footprint_m: f64) -> [f32; 3] {
        match *self {
            Material::Constant(c) => c,
            Material::PhotoLike {
                ref colours,
                feature_m,
                seed,
            } => photolike_colour(colours, feature_m, seed, p, footprint_m),
            Material::Photo {
                ref image,
                scale_m,
                offset,
                ref axes,
            } => photo_colour(image, scale_m, offset, axes, p, footprint_m),
            Material::Scaled { ref base, gain } => base
                .colour(p, footprint_m)
                .map(|v| (v * gain).clamp(0.0, 1.0)),
            Material::LowTexture {
                colour,
                amplitude,
                seed,
            } => {
                let s = 0.01;
                let n =
                    (fbm([p[0] / s, p[1] / s, p[2] / s], seed, footprint_m / s, 4) - 0.5) as f32;
                colour.map(|c| (c + 2.0 * amplitude * n).clamp(0.0, 1.0))
            }
            Material::Texture {
                colours,
                feature_m,
                seed,
            } => {
                let s = feature_m;
                let q = [p[0] / s, p[1] / s, p[2] / s];
                let fp = footprint_m / s;
                let n1 = fbm(q, seed, fp, 7);
                let t = smoothstep(0.3, 0.7, n1);
                let mut c = lerp3(colours[0], colours[1], t);
                // Hard-edged patches (their edges are anti-aliased by supersampling).
                let q2 = [q[0] * 1.7 + 11.3, q[1] * 1.7 - 5.1, q[2] * 1.7 + 2.9];
                let n2 = fbm(q2, mix(seed ^ 1), fp * 1.7, 5);
                if n2 > 0.6 {
                    c = colours[2];
                } else if n2 < 0.33 {
                    c = c.map(|v| v * 0.55);
                }
                // Fine detail: brightness ±30 % from features 1/12 of the largest.
                let q3 = [q[0] * 12.0 - 3.7, q[1] * 12.0 + 8.2, q[2] * 12.0 + 1.1];
                let n3 = fbm(q3, mix(seed ^ 2), fp * 12.0, 3);
                let b = 0.7 + 0.6 * n3 as f32;
                // Micro-structure down to the pixel scale, on patches too.
                let m = micro_detail(p, feature_m, footprint_m, seed);
                c.map(|v| (v * b * m).clamp(0.02, 0.98))
            }
        }
    }
}

/// How a texture's micro-structure looks, drawn from its seed: the mix of isotropic grain
/// and oriented fibres, the fibre direction, the density and contrast of speckles.
struct MicroStyle {
    fibre: f64,
    direction: [f64; 3],
    speckle_density: f64,
    speckle_contrast: f64,
}

impl MicroStyle {
    fn from_seed(seed: u64) -> MicroStyle {
        let mut rng = Rng::new(mix(seed ^ 0x51C0));
        let fibre = rng.range(0.0, 0.8);
        let (a, z) = (rng.range(0.0, std::f64::consts::TAU), rng.range(-1.0, 1.0));
        let s = (1.0 - z * z).sqrt();
        MicroStyle {
            fibre,
            direction: [s * a.cos(), s * a.sin(), z],
            speckle_density: rng.range(0.15, 0.6),
            speckle_contrast: rng.range(0.25, 0.6),
        }
    }
}

/// Standard deviation of the log-brightness of the micro-structure (grain + fibres).
const MICRO_SIGMA: f64 = 0.3;
/// Coarsest micro-structure wavelength as a fraction of the texture's feature size.
const MICRO_START: f64 = 1.0 / 6.0;

/// Multiplicative brightness detail at `p` (metres): equal-amplitude gradient-noise
/// octaves from `feature_m`/6 down to the pixel scale (each fades out between 3.5 and 2
/// footprints `footprint_m`, i.e. 1–2 px with the 2×2 supersampling, so the local
/// contrast is about the same at every distance), blended with oriented fibres, times
/// sparse speckles (small dark or bright flecks, blurred by the footprint). Median ≈ 1.
fn micro_detail(p: [f64; 3], feature_m: f64, footprint_m: f64, seed: u64) -> f32 {
    let style = MicroStyle::from_seed(seed);
    let f0 = 1.0 / (feature_m * MICRO_START);
    let fp = footprint_m.max(1e-12);
    // Isotropic grain.
    let grain = octave_sum(p, f0, fp, mix(seed ^ 0x6A41), 1.0, None);
    // Fibres: the same octaves squeezed 8× along a direction (streaks along it).
    let fibres = if style.fibre > 0.0 {
        octave_sum(
            p,
            f0 * 0.7,
            fp,
            mix(seed ^ 0xF1B),
            1.0,
            Some((style.direction, 1.0 / 8.0)),
        )
    } else {
        0.0
    };
    let s = (1.0 - style.fibre) * grain + style.fibre * fibres;
    // Blending two unit-variance fields lowers the variance; restore it.
    let norm = ((1.0 - style.fibre).powi(2) + style.fibre.powi(2)).sqrt();
    let mut m = (MICRO_SIGMA * s / norm).exp();
    m *= speckles(p, feature_m / 10.0, fp, seed, &style);
    m as f32
}

/// One octave of gradient noise at `p` scaled by `freq`, shifted by an offset drawn from
/// the octave's seed `os` (so that octaves do not share lattice points).
pub(crate) fn octave_noise(p: [f64; 3], freq: f64, os: u64) -> f64 {
    let off = [
        (os & 0xFFFF) as f64 * 0.013,
        ((os >> 16) & 0xFFFF) as f64 * 0.017,
        ((os >> 32) & 0xFFFF) as f64 * 0.011,
    ];
    gradient_noise(
        [
            p[0] * freq + off[0],
            p[1] * freq + off[1],
            p[2] * freq + off[2],
        ],
        os,
    )
}

/// Sum of gradient-noise octaves with lacunarity 1.93 starting at frequency `f0` (cycles
/// per metre), normalised to unit variance over all of them; octaves whose wavelength is
/// under 2–3.5 footprints fade to zero (their mean). `aniso`: (direction, squeeze) scales
/// the frequency along the direction by the squeeze.
fn octave_sum(
    p: [f64; 3],
    f0: f64,
    footprint: f64,
    seed: u64,
    gain: f64,
    aniso: Option<([f64; 3], f64)>,
) -> f64 {
    const OCTAVES: usize = 8;
    // Gradient noise has a standard deviation of about 0.19.
    const NOISE_SD: f64 = 0.19;
    let q = match aniso {
        Some((u, squeeze)) => {
            let along = p[0] * u[0] + p[1] * u[1] + p[2] * u[2];
            let k = along * (squeeze - 1.0);
            [p[0] + k * u[0], p[1] + k * u[1], p[2] + k * u[2]]
        }
        None => p,
    };
    let (mut sum, mut norm) = (0.0, 0.0);
    let (mut freq, mut amp) = (f0, 1.0);
    for o in 0..OCTAVES {
        norm += amp * amp;
        let wavelength_px = 1.0 / (freq * footprint);
        let fade = smoothstep(2.0, 3.5, wavelength_px) as f64;
        if fade > 0.0 {
            let n = octave_noise(q, freq, mix(seed.wrapping_add(o as u64)));
            sum += amp * fade * n;
        } else if wavelength_px < 2.0 {
            // Every finer octave is faded too.
            for _ in o + 1..OCTAVES {
                amp *= gain;
                norm += amp * amp;
            }
            break;
        }
        freq *= 1.93;
        amp *= gain;
    }
    sum / (NOISE_SD * norm.sqrt())
}

/// Sparse flecks: in each cell of a 3D lattice of spacing `cell` (metres), with the style's
/// probability, a ball of random radius (0.1–0.3 cells) and random sign; its profile is a
/// Gaussian widened by the footprint with its integral kept, and the whole field fades out
/// once the footprint reaches the cell size. Returns a brightness factor around 1.
fn speckles(p: [f64; 3], cell: f64, footprint: f64, seed: u64, style: &MicroStyle) -> f64 {
    let fade = 1.0 - smoothstep(0.5, 1.0, footprint / cell) as f64;
    if fade <= 0.0 {
        return 1.0;
    }
    let q = [p[0] / cell, p[1] / cell, p[2] / cell];
    let base = q.map(|v| v.floor() as i64);
    let blur = 0.5 * footprint / cell;
    let mut acc = 0.0;
    for dz in -1..=1 {
        for dy in -1..=1 {
            for dx in -1..=1 {
                let (ix, iy, iz) = (base[0] + dx, base[1] + dy, base[2] + dz);
                let h = mix(lattice_hash(ix, iy, iz, seed ^ 0x5BEC));
                let u = |k: u32| ((h >> (k * 10)) & 0x3FF) as f64 / 1024.0;
                if u(0) >= style.speckle_density {
                    continue;
                }
                let centre = [ix as f64 + u(1), iy as f64 + u(2), iz as f64 + u(3)];
                let d2 = (q[0] - centre[0]).powi(2)
                    + (q[1] - centre[1]).powi(2)
                    + (q[2] - centre[2]).powi(2);
                let sigma = 0.05 + 0.1 * u(4);
                let s2 = sigma * sigma + blur * blur;
                let amp = if u(5) < 0.5 { -1.0 } else { 0.8 };
                acc += amp * (sigma * sigma / s2) * (-0.5 * d2 / s2).exp();
            }
        }
    }
    (1.0 + fade * style.speckle_contrast * acc.clamp(-1.0, 1.0)).max(0.05)
}

/// A shape with a material.
#[derive(Clone, Debug, PartialEq)]
pub struct Surface {
    pub shape: Shape,
    pub material: Material,
}

/// A set of surfaces; the nearest hit along a ray wins.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Geometry {
    pub surfaces: Vec<Surface>,
}

/// What one ray sees.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    pub rgb: [f32; 3],
    pub depth_m: f64,
    pub low_texture: bool,
}

impl Geometry {
    pub fn push(&mut self, shape: Shape, material: Material) {
        self.surfaces.push(Surface { shape, material });
    }

    /// The nearest surface along (dx, dy, 1): (index, z).
    pub fn trace(&self, dx: f64, dy: f64) -> Option<(usize, f64)> {
        let d = [dx, dy, 1.0];
        let mut best: Option<(usize, f64)> = None;
        for (i, s) in self.surfaces.iter().enumerate() {
            if let Some(t) = s.shape.intersect(d) {
                if best.is_none_or(|(_, bt)| t < bt) {
                    best = Some((i, t));
                }
            }
        }
        best
    }

    /// What the ray (dx, dy, 1) sees; `footprint_per_m` is the pixel footprint per metre of
    /// depth (pixel pitch / focal length).
    pub fn sample(&self, dx: f64, dy: f64, footprint_per_m: f64) -> Sample {
        match self.trace(dx, dy) {
            Some((i, z)) => {
                let s = &self.surfaces[i];
                Sample {
                    rgb: s.material.colour([dx * z, dy * z, z], z * footprint_per_m),
                    depth_m: z,
                    low_texture: matches!(s.material, Material::LowTexture { .. }),
                }
            }
            None => Sample {
                rgb: [0.5; 3],
                depth_m: BACKGROUND_DEPTH_M,
                low_texture: false,
            },
        }
    }
}

/// Ground-truth maps on the extended grid: `(width + 2·margin) × (height + 2·margin)`,
/// where the reference frame is the centre `width × height` block.
#[derive(Clone, Debug)]
pub struct Scene {
    pub width: usize,
    pub height: usize,
    pub margin: usize,
    /// Sharp colour, RGB per pixel, [0, 1].
    pub rgb: Vec<[f32; 3]>,
    /// Axial depth, metres (> 0).
    pub depth_m: Vec<f32>,
    pub low_texture: Vec<bool>,
}

impl Scene {
    pub fn ext_width(&self) -> usize {
        self.width + 2 * self.margin
    }
    pub fn ext_height(&self) -> usize {
        self.height + 2 * self.margin
    }

    /// Builds the maps from a per-ray function `f(dx, dy, footprint_per_m)` (ray (dx, dy, 1)),
    /// colour supersampled 2×2 inside each pixel.
    pub fn from_rays<F>(camera: &CameraConfig, margin: usize, f: F) -> Scene
    where
        F: Fn(f64, f64, f64) -> Sample + Sync,
    {
        let (w, h) = (camera.width, camera.height);
        let (ew, eh) = (w + 2 * margin, h + 2 * margin);
        let k = camera.pixel_pitch_m() / camera.focal_length_m();
        let fp = k; // pixel footprint per metre of depth
        let rows: Vec<Vec<Sample>> = (0..eh)
            .into_par_iter()
            .map(|j| {
                (0..ew)
                    .map(|i| {
                        let cx = i as f64 - margin as f64 + 0.5 - w as f64 / 2.0;
                        let cy = j as f64 - margin as f64 + 0.5 - h as f64 / 2.0;
                        let centre = f(cx * k, cy * k, fp);
                        let mut acc = [0.0f32; 3];
                        for (ox, oy) in [(-0.25, -0.25), (0.25, -0.25), (-0.25, 0.25), (0.25, 0.25)]
                        {
                            let s = f((cx + ox) * k, (cy + oy) * k, fp * 0.5);
                            for c in 0..3 {
                                acc[c] += 0.25 * s.rgb[c];
                            }
                        }
                        Sample { rgb: acc, ..centre }
                    })
                    .collect()
            })
            .collect();
        let mut scene = Scene {
            width: w,
            height: h,
            margin,
            rgb: Vec::with_capacity(ew * eh),
            depth_m: Vec::with_capacity(ew * eh),
            low_texture: Vec::with_capacity(ew * eh),
        };
        for s in rows.into_iter().flatten() {
            scene.rgb.push(s.rgb);
            scene.depth_m.push(s.depth_m as f32);
            scene.low_texture.push(s.low_texture);
        }
        scene
    }

    /// Traces `geometry`.
    pub fn from_geometry(camera: &CameraConfig, margin: usize, geometry: &Geometry) -> Scene {
        Scene::from_rays(camera, margin, |dx, dy, fp| geometry.sample(dx, dy, fp))
    }

    /// Builds the maps pixel by pixel from `f(x, y)` in reference-frame pixel coordinates
    /// (x, y may be negative or beyond the frame inside the margin). No supersampling.
    pub fn from_pixels<F>(width: usize, height: usize, margin: usize, f: F) -> Scene
    where
        F: Fn(isize, isize) -> Sample,
    {
        let (ew, eh) = (width + 2 * margin, height + 2 * margin);
        let mut scene = Scene {
            width,
            height,
            margin,
            rgb: Vec::with_capacity(ew * eh),
            depth_m: Vec::with_capacity(ew * eh),
            low_texture: Vec::with_capacity(ew * eh),
        };
        for j in 0..eh {
            for i in 0..ew {
                let s = f(i as isize - margin as isize, j as isize - margin as isize);
                scene.rgb.push(s.rgb);
                scene.depth_m.push(s.depth_m as f32);
                scene.low_texture.push(s.low_texture);
            }
        }
        scene
    }

    fn crop<T: Copy>(&self, v: &[T]) -> Vec<T> {
        let ew = self.ext_width();
        let m = self.margin;
        (0..self.height)
            .flat_map(|y| {
                v[(y + m) * ew + m..(y + m) * ew + m + self.width]
                    .iter()
                    .copied()
            })
            .collect()
    }

    /// Ground-truth depth of the reference frame, metres.
    pub fn reference_depth_m(&self) -> Plane {
        Plane::from_vec(self.width, self.height, self.crop(&self.depth_m))
    }

    /// The sharp pinhole image of the reference frame, 8-bit (v·255 rounded).
    pub fn reference_sharp(&self) -> RgbImage {
        let data = self
            .crop(&self.rgb)
            .into_iter()
            .flat_map(|c| c.map(to_u8))
            .collect();
        RgbImage::from_vec(self.width, self.height, data)
    }

    /// The low-texture mask of the reference frame, 255 / 0.
    pub fn reference_low_texture(&self) -> Vec<u8> {
        self.crop(&self.low_texture)
            .into_iter()
            .map(|b| if b { 255 } else { 0 })
            .collect()
    }
}

/// [0, 1] → 0..=255, v·255 rounded.
#[inline]
pub fn to_u8(v: f32) -> u8 {
    (v * 255.0).round().clamp(0.0, 255.0) as u8
}

pub(crate) fn smoothstep(a: f64, b: f64, x: f64) -> f32 {
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    (t * t * (3.0 - 2.0 * t)) as f32
}

pub(crate) fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

/// HSV (all in [0, 1], hue wraps) → RGB.
pub fn hsv(h: f64, s: f64, v: f64) -> [f32; 3] {
    let h = (h.rem_euclid(1.0)) * 6.0;
    let i = h.floor();
    let f = h - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    let (r, g, b) = match i as i32 {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    };
    [r as f32, g as f32, b as f32]
}

#[inline]
fn lattice_hash(ix: i64, iy: i64, iz: i64, seed: u64) -> u64 {
    mix(seed
        ^ (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (iz as u64).wrapping_mul(0x1656_67B1_9E37_79F9))
}

#[inline]
fn lattice(ix: i64, iy: i64, iz: i64, seed: u64) -> f64 {
    (lattice_hash(ix, iy, iz, seed) >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// 3D gradient (Perlin) noise, zero mean, standard deviation ≈ 0.19: hashed gradients with
/// components uniform in [−1, 1] at the lattice corners, quintic interpolation.
pub(crate) fn gradient_noise(p: [f64; 3], seed: u64) -> f64 {
    let fl = p.map(f64::floor);
    let i = fl.map(|v| v as i64);
    let f = [p[0] - fl[0], p[1] - fl[1], p[2] - fl[2]];
    let u = f.map(|t| t * t * t * (t * (t * 6.0 - 15.0) + 10.0));
    let mut acc = 0.0;
    for corner in 0..8 {
        let (bx, by, bz) = (corner & 1, (corner >> 1) & 1, (corner >> 2) & 1);
        let w = (if bx == 1 { u[0] } else { 1.0 - u[0] })
            * (if by == 1 { u[1] } else { 1.0 - u[1] })
            * (if bz == 1 { u[2] } else { 1.0 - u[2] });
        let h = lattice_hash(i[0] + bx, i[1] + by, i[2] + bz, seed);
        let g = |k: u32| ((h >> (k * 21)) & 0x1F_FFFF) as f64 / (0x10_0000 as f64) - 1.0;
        acc +=
            w * (g(0) * (f[0] - bx as f64) + g(1) * (f[1] - by as f64) + g(2) * (f[2] - bz as f64));
    }
    acc
}

/// 3D value noise in [0, 1], quintic interpolation between hashed lattice values.
fn value_noise(p: [f64; 3], seed: u64) -> f64 {
    let fl = p.map(f64::floor);
    let i = fl.map(|v| v as i64);
    let f = [p[0] - fl[0], p[1] - fl[1], p[2] - fl[2]];
    let u = f.map(|t| t * t * t * (t * (t * 6.0 - 15.0) + 10.0));
    let mut acc = 0.0;
    for corner in 0..8 {
        let (bx, by, bz) = (corner & 1, (corner >> 1) & 1, (corner >> 2) & 1);
        let w = (if bx == 1 { u[0] } else { 1.0 - u[0] })
            * (if by == 1 { u[1] } else { 1.0 - u[1] })
            * (if bz == 1 { u[2] } else { 1.0 - u[2] });
        acc += w * lattice(i[0] + bx, i[1] + by, i[2] + bz, seed);
    }
    acc
}

/// Fractal sum of `octaves` value-noise octaves (lacunarity 2.03, gain 0.55, a random
/// offset per octave), in [0, 1]. Octaves finer than ~3 footprints fade to their mean so
/// that a far surface does not alias; `footprint` is in the same units as `p`.
fn fbm(p: [f64; 3], seed: u64, footprint: f64, octaves: usize) -> f64 {
    let (mut sum, mut norm) = (0.0, 0.0);
    let (mut freq, mut amp) = (1.0, 1.0);
    for o in 0..octaves {
        let os = mix(seed.wrapping_add(o as u64));
        let off = [
            (os & 0xFFFF) as f64 * 0.013,
            ((os >> 16) & 0xFFFF) as f64 * 0.017,
            ((os >> 32) & 0xFFFF) as f64 * 0.011,
        ];
        let wavelength_px = 1.0 / (freq * footprint.max(1e-12));
        let fade = smoothstep(1.5, 3.0, wavelength_px) as f64;
        let n = if fade > 0.0 {
            value_noise(
                [
                    p[0] * freq + off[0],
                    p[1] * freq + off[1],
                    p[2] * freq + off[2],
                ],
                os,
            )
        } else {
            0.5
        };
        sum += amp * (fade * n + (1.0 - fade) * 0.5);
        norm += amp;
        freq *= 2.03;
        amp *= 0.55;
    }
    sum / norm
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plane_depth_is_geometric_and_continuous() {
        let cam = CameraConfig::default();
        let scene = Scene::from_geometry(&cam, 0, &SceneKind::Plane.geometry(3));
        let d = scene.reference_depth_m();
        let k = cam.pixel_pitch_m() / cam.focal_length_m();
        for y in [0usize, 100, 239, 479] {
            let dy = (y as f64 + 0.5 - 240.0) * k;
            let want = 1.0 / (1.833 + 3.632 * dy);
            assert!((d.at(300, y) as f64 - want).abs() < 1e-5 * want);
        }
        assert!(
            d.at(0, 479) > 0.29 && d.at(0, 479) < 0.31,
            "{}",
            d.at(0, 479)
        );
        assert!(d.at(0, 0) > 2.8 && d.at(0, 0) < 3.2, "{}", d.at(0, 0));
    }

    #[test]
    fn desk_depth_stays_in_the_bracket_and_has_low_texture() {
        let cam = CameraConfig {
            width: 360,
            height: 240,
            ..CameraConfig::default()
        };
        let scene = Scene::from_geometry(&cam, 0, &SceneKind::Desk.geometry(1));
        let d = scene.reference_depth_m();
        let inside = d
            .data
            .iter()
            .filter(|&&z| (0.25..=4.87).contains(&z))
            .count();
        assert!(inside as f64 > 0.99 * d.len() as f64);
        let low = scene.reference_low_texture();
        let n_low = low.iter().filter(|&&v| v == 255).count();
        assert!(n_low > 500 && n_low < d.len() / 4, "{n_low}");
        // Low-texture pixels really are nearly uniform; the rest is textured.
        let sharp = scene.reference_sharp();
        // Interior pixels only: supersampled colour at the box's rim mixes in its neighbours.
        let w = d.width;
        let interior = |i: usize| {
            let (x, y) = (i % w, i / w);
            x > 0
                && y > 0
                && x + 1 < w
                && y + 1 < d.height
                && [i - 1, i + 1, i - w, i + w]
                    .iter()
                    .all(|&j| low[j] == low[i])
        };
        let spread = |sel: bool| {
            let v: Vec<f64> = (0..d.len())
                .filter(|&i| (low[i] == 255) == sel && interior(i))
                .map(|i| sharp.data[3 * i + 1] as f64)
                .collect();
            let m = v.iter().sum::<f64>() / v.len() as f64;
            (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
        };
        assert!(spread(true) < 3.0, "{}", spread(true));
        assert!(spread(false) > 20.0, "{}", spread(false));
    }

    #[test]
    fn textures_are_not_periodic() {
        // Correlation of a texture row with itself shifted never returns near 1.
        let m = Material::random_texture(&mut Rng::new(9), 0.05);
        let row: Vec<f64> = (0..2048)
            .map(|i| m.colour([i as f64 * 1e-3, 0.0, 1.0], 1e-4)[1] as f64)
            .collect();
        let mean = row.iter().sum::<f64>() / row.len() as f64;
        let c: Vec<f64> = row.iter().map(|v| v - mean).collect();
        let var: f64 = c[..1024].iter().map(|v| v * v).sum();
        for shift in 50..1024 {
            let cov: f64 = (0..1024).map(|i| c[i] * c[i + shift]).sum();
            assert!(cov / var < 0.8, "shift {shift}: {}", cov / var);
        }
    }

    #[test]
    fn names_parse() {
        assert_eq!(SceneKind::from_name("Desk").unwrap(), SceneKind::Desk);
        assert_eq!(SceneKind::from_name("steps").unwrap(), SceneKind::Steps);
        assert!(SceneKind::from_name("moon").is_err());
    }
}

#[cfg(test)]
mod detail_tests {
    use super::*;

    #[test]
    fn gradient_noise_has_the_stated_spread() {
        let mut r = Rng::new(3);
        let n = 200_000;
        let (mut s, mut s2) = (0.0, 0.0);
        for _ in 0..n {
            let p = [
                r.range(-50.0, 50.0),
                r.range(-50.0, 50.0),
                r.range(-50.0, 50.0),
            ];
            let v = gradient_noise(p, 77);
            s += v;
            s2 += v * v;
        }
        let m = s / n as f64;
        let sd = (s2 / n as f64 - m * m).sqrt();
        eprintln!("gradient noise mean {m:.4} sd {sd:.4}");
        assert!(m.abs() < 0.01 && (sd - 0.19).abs() < 0.02, "{m} {sd}");
    }
}
