//! 3D exports of a depth map: a coloured binary PLY point cloud and a binary glTF 2.0 (GLB)
//! mesh cut at depth discontinuities (issue 6).
//!
//! # Conventions (the same in PLY and GLB)
//!
//! * **Input depth** is metres along the optical axis (the `Z` of a pinhole camera, not the
//!   Euclidean distance along the ray), row-major, `width × height`. A pixel whose depth is
//!   not finite or is `≤ 0` is *invalid* (that is how masked pixels arrive) and is skipped.
//! * **Pixel centres**: pixel `(x, y)` (column, row; row 0 at the top) is sampled at
//!   `(u, v) = (x + 0.5, y + 0.5)`; the principal point of [`Intrinsics::from_focal_length`]
//!   and [`Intrinsics::from_fov`] is the image centre `(width / 2, height / 2)`.
//! * **Camera frame** (glTF / OpenGL): the camera sits at the origin, `+X` points right, `+Y`
//!   up, and the camera looks down `−Z`. A pixel with depth `Z` becomes
//!
//!   ```text
//!   X =  (u − cx) · Z / fx
//!   Y = −(v − cy) · Z / fy
//!   Z' = −Z
//!   ```
//!
//!   so a plane 2 m in front of the camera has `Z' = −2` everywhere. Units are metres.
//! * **Colours**: `rgb` is interleaved 8-bit sRGB, the same size as the depth map. The PLY
//!   stores the bytes unchanged (`uchar red, green, blue`, as PLY viewers expect). The GLB
//!   stores `COLOR_0` as float RGB in *linear* light (the sRGB transfer curve removed), since
//!   glTF defines vertex colours as linear; `TEXCOORD_0` maps each vertex to the pixel centre
//!   it came from (`((x + 0.5) / width, (y + 0.5) / height)`, origin at the top-left as glTF
//!   specifies), so a viewer may texture the mesh with the full-resolution image instead.
//! * **Stride**: both exports sample every `stride`-th pixel in each direction, starting at
//!   pixel `(0, 0)`: columns `0, stride, 2·stride, … < width`, and the same for rows.
//!
//! # Empty results
//!
//! When no pixel is valid (or, for the mesh, no grid cell survives), both writers still
//! write a valid file and report zero: a PLY with `element vertex 0`, and a GLB whose one
//! scene holds one node without a mesh (no mesh, no buffer: glTF forbids empty accessors and
//! buffers).
//! Callers that prefer to fail can test the returned counts.
//!
//! # Errors
//!
//! Mismatched buffer sizes, a zero stride, non-finite or non-positive intrinsics and a
//! negative or NaN `max_rel_jump` are refused with [`IoError::Encode`] naming the output
//! file, before anything is written. Files are written atomically through
//! [`crate::write::atomic_write`].

use std::path::Path;

use serde_json::json;

use crate::error::IoError;
use crate::write::atomic_write;

/// Pinhole camera intrinsics in pixels: focal lengths `fx`, `fy` and principal point
/// `(cx, cy)`, for pixel coordinates whose pixel `(x, y)` has its centre at
/// `(x + 0.5, y + 0.5)` (see the module documentation for the back-projection).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// Intrinsics from a lens focal length and the sensor width (both metres) imaged onto
    /// `width × height` pixels: square pixels (`fx = fy = focal · width / sensor_width`) and
    /// the principal point at the image centre.
    ///
    /// Returns `None` when the sensor width is unknown (`None`) or when any input is not
    /// finite and positive. Nothing is assumed silently: a caller without a sensor width
    /// decides itself, e.g. with [`Intrinsics::from_fov`] and a field of view it states.
    pub fn from_focal_length(
        focal_length_m: f64,
        sensor_width_m: Option<f64>,
        width: usize,
        height: usize,
    ) -> Option<Intrinsics> {
        let sensor_width_m = sensor_width_m?;
        if !(positive(focal_length_m) && positive(sensor_width_m)) || width == 0 || height == 0 {
            return None;
        }
        let f_px = focal_length_m * width as f64 / sensor_width_m;
        Some(Intrinsics::centred(f_px, width, height))
    }

    /// Intrinsics from the horizontal field of view (radians, `0 < fov < π`) across `width`
    /// pixels: square pixels, principal point at the image centre,
    /// `fx = fy = (width / 2) / tan(fov / 2)`. `None` for an invalid field of view or an
    /// empty image.
    pub fn from_fov(horizontal_fov_rad: f64, width: usize, height: usize) -> Option<Intrinsics> {
        if !(horizontal_fov_rad.is_finite()
            && horizontal_fov_rad > 0.0
            && horizontal_fov_rad < std::f64::consts::PI)
            || width == 0
            || height == 0
        {
            return None;
        }
        let f_px = 0.5 * width as f64 / (0.5 * horizontal_fov_rad).tan();
        Some(Intrinsics::centred(f_px, width, height))
    }

    /// Square pixels with focal length `f_px` (pixels) and the principal point at the centre
    /// of a `width × height` image.
    pub fn centred(f_px: f64, width: usize, height: usize) -> Intrinsics {
        Intrinsics {
            fx: f_px,
            fy: f_px,
            cx: 0.5 * width as f64,
            cy: 0.5 * height as f64,
        }
    }

    /// True when all four values are finite and both focal lengths are positive.
    pub fn is_valid(&self) -> bool {
        positive(self.fx) && positive(self.fy) && self.cx.is_finite() && self.cy.is_finite()
    }

    /// Back-projects pixel `(x, y)` with depth `z_m` (metres along the optical axis) to the
    /// camera frame: `[(u − cx)·Z/fx, −(v − cy)·Z/fy, −Z]` with `(u, v) = (x + 0.5, y + 0.5)`.
    pub fn back_project(&self, x: usize, y: usize, z_m: f32) -> [f32; 3] {
        let z = z_m as f64;
        let u = x as f64 + 0.5;
        let v = y as f64 + 0.5;
        [
            ((u - self.cx) * z / self.fx) as f32,
            (-(v - self.cy) * z / self.fy) as f32,
            (-z) as f32,
        ]
    }
}

fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

/// A depth sample is usable when it is finite and positive.
#[inline]
fn valid(z: f32) -> bool {
    z.is_finite() && z > 0.0
}

/// The checks shared by both writers; returns the number of pixels.
fn check_inputs(
    path: &Path,
    depth: &[f32],
    width: usize,
    height: usize,
    rgb: &[u8],
    intrinsics: &Intrinsics,
    stride: usize,
) -> Result<usize, IoError> {
    let n = width
        .checked_mul(height)
        .ok_or_else(|| IoError::encode(path, format!("{width}×{height} pixels overflow")))?;
    if depth.len() != n {
        return Err(IoError::encode(
            path,
            format!(
                "depth map has {} values, expected {width}×{height} = {n}",
                depth.len()
            ),
        ));
    }
    if n.checked_mul(3) != Some(rgb.len()) {
        return Err(IoError::encode(
            path,
            format!(
                "colour image has {} bytes, expected {width}×{height}×3 = {} (interleaved RGB)",
                rgb.len(),
                n.saturating_mul(3)
            ),
        ));
    }
    if stride == 0 {
        return Err(IoError::encode(path, "stride must be at least 1"));
    }
    if !intrinsics.is_valid() {
        return Err(IoError::encode(
            path,
            format!("invalid camera intrinsics {intrinsics:?} (need finite values, fx, fy > 0)"),
        ));
    }
    Ok(n)
}

/// Writes a binary little-endian PLY point cloud (`float x, y, z; uchar red, green, blue`,
/// 15 bytes per point) of every `stride`-th valid pixel, back-projected with `intrinsics`
/// (module documentation: camera at the origin looking down `−Z`, `Y` up, metres) and
/// coloured from `rgb` (interleaved 8-bit RGB, `width × height × 3` bytes, stored
/// unchanged). Pixels whose depth is not finite or `≤ 0` are skipped. Returns the number of
/// points written; with none, the file is a valid PLY with `element vertex 0`.
pub fn write_ply_point_cloud(
    path: &Path,
    depth: &[f32],
    width: usize,
    height: usize,
    rgb: &[u8],
    intrinsics: &Intrinsics,
    stride: usize,
) -> Result<usize, IoError> {
    check_inputs(path, depth, width, height, rgb, intrinsics, stride)?;
    let count = (0..height)
        .step_by(stride)
        .map(|y| {
            (0..width)
                .step_by(stride)
                .filter(|&x| valid(depth[y * width + x]))
                .count()
        })
        .sum::<usize>();
    let header = format!(
        "ply\n\
         format binary_little_endian 1.0\n\
         comment dualbracket depth export: metres, camera at the origin looking down -Z, +Y up\n\
         element vertex {count}\n\
         property float x\n\
         property float y\n\
         property float z\n\
         property uchar red\n\
         property uchar green\n\
         property uchar blue\n\
         end_header\n"
    );
    let io = |e: std::io::Error| IoError::io(path, e);
    atomic_write(path, |w| {
        w.write_all(header.as_bytes()).map_err(io)?;
        let mut row = Vec::with_capacity(width.div_ceil(stride) * 15);
        for y in (0..height).step_by(stride) {
            row.clear();
            for x in (0..width).step_by(stride) {
                let i = y * width + x;
                let z = depth[i];
                if !valid(z) {
                    continue;
                }
                for c in intrinsics.back_project(x, y, z) {
                    row.extend_from_slice(&c.to_le_bytes());
                }
                row.extend_from_slice(&rgb[3 * i..3 * i + 3]);
            }
            w.write_all(&row).map_err(io)?;
        }
        Ok(())
    })?;
    Ok(count)
}

/// sRGB-encoded byte → linear light in `[0, 1]` (the IEC 61966-2-1 curve), as glTF wants
/// vertex colours.
pub fn srgb_to_linear(c: u8) -> f32 {
    let c = c as f64 / 255.0;
    let l = if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    };
    l as f32
}

const GLB_MAGIC: &[u8; 4] = b"glTF";
const CHUNK_JSON: u32 = 0x4E4F_534A;
const CHUNK_BIN: u32 = 0x004E_4942;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_INT: u32 = 5125;

fn pad4(n: usize) -> usize {
    n.div_ceil(4) * 4
}

/// Writes a binary glTF 2.0 (GLB) file holding one triangle mesh built from the depth grid:
/// a vertex at every `stride`-th pixel in each direction (back-projected as in the module
/// documentation), and for every grid cell whose four corners are valid two triangles
/// (counter-clockwise seen from the camera), unless the cell spans a depth discontinuity:
/// `max / min − 1 > max_rel_jump` over its four corner depths (e.g. `0.05` cuts at a 5 %
/// jump; `f32::INFINITY` never cuts). So the mesh is cut at depth edges rather than
/// stretched across them. Vertices used by no triangle are left out.
///
/// Attributes: `POSITION` (float VEC3 with its min/max), `COLOR_0` (float VEC3, linear
/// light), `TEXCOORD_0` (float VEC2, the pixel centre over the image size), and `u32`
/// indices; one unlit, double-sided material (`KHR_materials_unlit`, used but not
/// required; its fallback is non-metallic and fully rough).
///
/// Returns `(vertices, triangles)`. With no triangle the file is a valid GLB whose scene has
/// one node without a mesh, and `(0, 0)` is returned.
#[allow(clippy::too_many_arguments)]
pub fn write_glb_mesh(
    path: &Path,
    depth: &[f32],
    width: usize,
    height: usize,
    rgb: &[u8],
    intrinsics: &Intrinsics,
    stride: usize,
    max_rel_jump: f32,
) -> Result<(usize, usize), IoError> {
    check_inputs(path, depth, width, height, rgb, intrinsics, stride)?;
    if max_rel_jump.is_nan() || max_rel_jump < 0.0 {
        return Err(IoError::encode(
            path,
            format!("max_rel_jump must be ≥ 0, got {max_rel_jump}"),
        ));
    }
    let grid = MeshGrid {
        depth,
        rgb,
        width,
        height,
        stride,
        gw: width.div_ceil(stride),
        gh: height.div_ceil(stride),
    };
    let (mut remap, cells) = mesh_cells(&grid, max_rel_jump as f64);
    let mesh = mesh_vertices(path, &grid, intrinsics, &mut remap)?;
    let indices = triangle_indices(&cells, &remap, grid.gw);
    let vertices = mesh.positions.len();
    let triangles = cells.len() * 2;
    let (json_doc, bin_len) = if triangles == 0 {
        (glb_json_empty(), 0usize)
    } else {
        glb_json_mesh(&mesh, indices.len())
    };
    write_glb(path, &json_doc, bin_len, &mesh, &indices)?;
    Ok((vertices, triangles))
}

/// The mesh's vertex grid: every `stride`-th pixel of the depth map and colour image in each
/// direction, `gw × gh` grid points.
struct MeshGrid<'a> {
    depth: &'a [f32],
    rgb: &'a [u8],
    width: usize,
    height: usize,
    stride: usize,
    gw: usize,
    gh: usize,
}

impl MeshGrid<'_> {
    /// Depth at grid point `(gx, gy)`.
    fn depth_at(&self, gx: usize, gy: usize) -> f32 {
        self.depth[gy * self.stride * self.width + gx * self.stride]
    }
}

/// Marks a grid point that no kept cell uses.
const UNUSED: u32 = u32::MAX;

/// Pass 1: the grid cells that are triangulated, in grid order (all four corners valid, and
/// no depth jump above `jump` across them), and a grid-sized map with their corners marked
/// used (0) and every other point [`UNUSED`].
fn mesh_cells(grid: &MeshGrid, jump: f64) -> (Vec<u32>, Vec<(usize, usize)>) {
    let (gw, gh) = (grid.gw, grid.gh);
    let mut remap = vec![UNUSED; gw * gh];
    let mut cells = Vec::new();
    for gy in 0..gh.saturating_sub(1) {
        for gx in 0..gw.saturating_sub(1) {
            let corners = [
                grid.depth_at(gx, gy),
                grid.depth_at(gx + 1, gy),
                grid.depth_at(gx, gy + 1),
                grid.depth_at(gx + 1, gy + 1),
            ];
            if !corners.iter().all(|&z| valid(z)) {
                continue;
            }
            let lo = corners.iter().fold(f32::INFINITY, |a, &b| a.min(b)) as f64;
            let hi = corners.iter().fold(0.0f32, |a, &b| a.max(b)) as f64;
            if hi / lo - 1.0 > jump {
                continue;
            }
            cells.push((gx, gy));
            for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                remap[(gy + dy) * gw + gx + dx] = 0;
            }
        }
    }
    (remap, cells)
}

/// The mesh's vertex attributes, one entry per used grid point in grid order.
struct MeshVertices {
    positions: Vec<[f32; 3]>,
    /// Linear-light RGB.
    colours: Vec<[f32; 3]>,
    uvs: Vec<[f32; 2]>,
    /// Per-axis minimum and maximum of `positions` (glTF wants them on `POSITION`).
    lo: [f32; 3],
    hi: [f32; 3],
}

/// Pass 2: numbers the used grid points in grid order (writing each one's vertex index into
/// `remap`) and gathers their position, colour and texture coordinate. Fails when the
/// vertex count does not fit a `u32` index.
fn mesh_vertices(
    path: &Path,
    grid: &MeshGrid,
    intrinsics: &Intrinsics,
    remap: &mut [u32],
) -> Result<MeshVertices, IoError> {
    let (width, height, stride, rgb) = (grid.width, grid.height, grid.stride, grid.rgb);
    let mut positions: Vec<[f32; 3]> = Vec::new();
    let mut colours: Vec<[f32; 3]> = Vec::new();
    let mut uvs: Vec<[f32; 2]> = Vec::new();
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    let lut: Vec<f32> = (0..=255u8).map(srgb_to_linear).collect();
    for gy in 0..grid.gh {
        for gx in 0..grid.gw {
            let g = gy * grid.gw + gx;
            if remap[g] == UNUSED {
                continue;
            }
            let next = u32::try_from(positions.len())
                .ok()
                .filter(|&k| k != UNUSED)
                .ok_or_else(|| IoError::limits(path, "more than 2³² − 1 mesh vertices"))?;
            remap[g] = next;
            let (x, y) = (gx * stride, gy * stride);
            let i = y * width + x;
            let p = intrinsics.back_project(x, y, grid.depth[i]);
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
            positions.push(p);
            colours.push([
                lut[rgb[3 * i] as usize],
                lut[rgb[3 * i + 1] as usize],
                lut[rgb[3 * i + 2] as usize],
            ]);
            uvs.push([
                ((x as f64 + 0.5) / width as f64) as f32,
                ((y as f64 + 0.5) / height as f64) as f32,
            ]);
        }
    }
    Ok(MeshVertices {
        positions,
        colours,
        uvs,
        lo,
        hi,
    })
}

/// Two triangles per kept cell, as vertex indices through `remap`.
fn triangle_indices(cells: &[(usize, usize)], remap: &[u32], gw: usize) -> Vec<u32> {
    let mut indices: Vec<u32> = Vec::with_capacity(cells.len() * 6);
    for &(gx, gy) in cells {
        let a = remap[gy * gw + gx];
        let b = remap[gy * gw + gx + 1];
        let c = remap[(gy + 1) * gw + gx];
        let d = remap[(gy + 1) * gw + gx + 1];
        // a b   (top row)      a→c→b and b→c→d are counter-clockwise as seen from the
        // c d   (bottom row)   camera (+X right, +Y up in the view).
        indices.extend_from_slice(&[a, c, b, b, c, d]);
    }
    indices
}

/// The glTF document of a mesh without triangles: one scene, one node, no mesh, no buffer.
fn glb_json_empty() -> serde_json::Value {
    let asset = json!({ "version": "2.0", "generator": "dualbracket" });
    json!({
        "asset": asset,
        "scene": 0,
        // A node without a mesh: readers such as the gltf crate insist on
        // `scene.nodes`, whose schema forbids an empty list.
        "scenes": [{ "name": "depth", "nodes": [0] }],
        "nodes": [{ "name": "depth (empty: no valid cell)" }],
    })
}

/// The glTF document of the mesh and the length of its binary chunk: four buffer views
/// (positions, colours, texture coordinates, indices) one after another, each padded to
/// 4 bytes, and the unlit vertex-colour material.
fn glb_json_mesh(mesh: &MeshVertices, n_indices: usize) -> (serde_json::Value, usize) {
    let asset = json!({ "version": "2.0", "generator": "dualbracket" });
    let vertices = mesh.positions.len();
    let views = [
        (vertices * 12, ARRAY_BUFFER),
        (vertices * 12, ARRAY_BUFFER),
        (vertices * 8, ARRAY_BUFFER),
        (n_indices * 4, ELEMENT_ARRAY_BUFFER),
    ];
    let mut offset = 0usize;
    let mut buffer_views = Vec::new();
    for (len, target) in views {
        buffer_views.push(json!({
            "buffer": 0, "byteOffset": offset, "byteLength": len, "target": target,
        }));
        offset = pad4(offset + len);
    }
    let (lo, hi) = (mesh.lo, mesh.hi);
    (
        json!({
            "asset": asset,
            "extensionsUsed": ["KHR_materials_unlit"],
            "scene": 0,
            "scenes": [{ "name": "depth", "nodes": [0] }],
            "nodes": [{ "name": "depth", "mesh": 0 }],
            "meshes": [{
                "name": "depth",
                "primitives": [{
                    "attributes": { "POSITION": 0, "COLOR_0": 1, "TEXCOORD_0": 2 },
                    "indices": 3,
                    "material": 0,
                    "mode": 4,
                }],
            }],
            "materials": [{
                "name": "vertex colours",
                "pbrMetallicRoughness": {
                    "baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                    "metallicFactor": 0.0,
                    "roughnessFactor": 1.0,
                },
                "doubleSided": true,
                "extensions": { "KHR_materials_unlit": {} },
            }],
            "buffers": [{ "byteLength": offset }],
            "bufferViews": buffer_views,
            "accessors": [
                {
                    "bufferView": 0, "componentType": FLOAT, "count": vertices,
                    "type": "VEC3", "min": lo, "max": hi,
                },
                { "bufferView": 1, "componentType": FLOAT, "count": vertices, "type": "VEC3" },
                { "bufferView": 2, "componentType": FLOAT, "count": vertices, "type": "VEC2" },
                {
                    "bufferView": 3, "componentType": UNSIGNED_INT,
                    "count": n_indices, "type": "SCALAR",
                },
            ],
        }),
        offset,
    )
}

/// Writes the GLB container atomically: the 12-byte header, the JSON chunk (padded with
/// spaces to 4 bytes) and, when `bin_len > 0`, the binary chunk with the vertex attributes
/// and indices in the order of the buffer views. Fails when the file would exceed 4 GiB.
fn write_glb(
    path: &Path,
    json_doc: &serde_json::Value,
    bin_len: usize,
    mesh: &MeshVertices,
    indices: &[u32],
) -> Result<(), IoError> {
    let mut json_bytes =
        serde_json::to_vec(json_doc).map_err(|e| IoError::encode(path, e.to_string()))?;
    json_bytes.resize(pad4(json_bytes.len()), b' ');
    let mut total = 12 + 8 + json_bytes.len();
    if bin_len > 0 {
        total += 8 + bin_len;
    }
    let total = u32::try_from(total)
        .map_err(|_| IoError::limits(path, format!("GLB of {total} bytes exceeds 4 GiB")))?;

    let io = |e: std::io::Error| IoError::io(path, e);
    atomic_write(path, |w| {
        w.write_all(GLB_MAGIC).map_err(io)?;
        w.write_all(&2u32.to_le_bytes()).map_err(io)?;
        w.write_all(&total.to_le_bytes()).map_err(io)?;
        w.write_all(&(json_bytes.len() as u32).to_le_bytes())
            .map_err(io)?;
        w.write_all(&CHUNK_JSON.to_le_bytes()).map_err(io)?;
        w.write_all(&json_bytes).map_err(io)?;
        if bin_len == 0 {
            return Ok(());
        }
        w.write_all(&(bin_len as u32).to_le_bytes()).map_err(io)?;
        w.write_all(&CHUNK_BIN.to_le_bytes()).map_err(io)?;
        // Every view's length is a multiple of 4, so the views follow each other unpadded.
        let mut chunk = Vec::with_capacity(1 << 16);
        let mut flush = |chunk: &mut Vec<u8>, force: bool| -> Result<(), IoError> {
            if force || chunk.len() >= 1 << 16 {
                w.write_all(chunk).map_err(io)?;
                chunk.clear();
            }
            Ok(())
        };
        for v in mesh.positions.iter().chain(mesh.colours.iter()) {
            for c in v {
                chunk.extend_from_slice(&c.to_le_bytes());
            }
            flush(&mut chunk, false)?;
        }
        for v in &mesh.uvs {
            for c in v {
                chunk.extend_from_slice(&c.to_le_bytes());
            }
            flush(&mut chunk, false)?;
        }
        for i in indices {
            chunk.extend_from_slice(&i.to_le_bytes());
            flush(&mut chunk, false)?;
        }
        flush(&mut chunk, true)
    })
}
