//! A real focus × aperture stack from a 4D light field (HCI layout: `input_Cam000.png` ..
//! `input_Cam080.png`, 9 × 9 views, Cam index = 9·row + col, centre view (4, 4), optional
//! `gt_disp_lowres.pfm`) by shift-and-add refocusing: the focus slice at disparity d (pixels
//! between adjacent views) is the mean over the aperture's views of view (r, c) shifted by
//! ((r − 4)·d, (c − 4)·d) pixels (row, col), bilinear, clamped at the border — which brings
//! scene points of disparity d into focus (sign checked on the HCI data, see the tests).
//! The aperture is the set of views within Euclidean radius ρ of the centre, in view units
//! (all views, then ρ = 3, 2, 1 by default: aperture_index 0 = widest). Defaults follow
//! AiFDepthNet's 10-slice protocol: 10 disparities evenly spaced over the ground-truth range.
//! Focus index 0 is the nearest slice, and in HCI the larger disparity is nearer, so slice
//! 0 has the largest disparity. Output: 8-bit RGB PNGs `fKK_aAA.png`, `gt_disparity.tiff`,
//! `gt_focus_index.tiff` (disparity mapped linearly onto the slice index, extrapolated
//! beyond the ends), `gt_sharp.png` (the centre view) and, written last, `bracket.json`.

use std::fs;
use std::path::{Path, PathBuf};

use dualbracket_core::{LoadRequest, Plane, RgbImage};
use rayon::prelude::*;

use crate::decode::{decode_frame, read_pfm};
use crate::error::IoError;
use crate::manifest::{FrameEntry, GroundTruth, Manifest};
use crate::stack::MANIFEST_NAME;
use crate::write::{ensure_dir, write_json, write_png_rgb8, write_tiff_f32};

/// Disparity range used when the light field has no ground truth (HCI scenes span about
/// −3.3 .. 2.9 px).
pub const DEFAULT_DISPARITY_RANGE: (f64, f64) = (-3.3, 2.9);

/// Sampling direction of the refocus shift: view (r, c) is sampled at
/// (y + SIGN·(r − c₀)·d, x + SIGN·(c − c₀)·d), i.e. its content moves by +((r − c₀)·d,
/// (c − c₀)·d). Verified on HCI "antinous" (test `hci_refocus_sign` in
/// tests/lightfield.rs: the opposite sign leaves GT-disparity-d pixels ~4× blurrier).
const SIGN: f64 = -1.0;

/// How to synthesise the stack.
#[derive(Clone, Debug, PartialEq)]
pub struct LightFieldOptions {
    /// Number of focus slices (≥ 2).
    pub n_slices: usize,
    /// (min, max) disparity of the slices; `None` = the ground-truth range when present,
    /// else [`DEFAULT_DISPARITY_RANGE`].
    pub disparity_range: Option<(f64, f64)>,
    /// Aperture radii in view units, widest first, strictly decreasing, each ≥ 0;
    /// `f64::INFINITY` = all views.
    pub aperture_radii: Vec<f64>,
    /// Views per side of the square view grid (9 for HCI).
    pub views_per_side: usize,
}

impl Default for LightFieldOptions {
    fn default() -> Self {
        LightFieldOptions {
            n_slices: 10,
            disparity_range: None,
            aperture_radii: vec![f64::INFINITY, 3.0, 2.0, 1.0],
            views_per_side: 9,
        }
    }
}

/// What [`lightfield_to_stack`] wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct LightFieldSummary {
    pub out_dir: PathBuf,
    /// The manifest written to `out_dir/bracket.json`.
    pub manifest: Manifest,
    /// Disparity of each focus slice (index 0 = nearest = largest disparity).
    pub slice_disparity: Vec<f64>,
    /// Number of views averaged for each aperture.
    pub views_per_aperture: Vec<usize>,
    /// Whether ground truth (disparity) was found and written.
    pub has_ground_truth: bool,
}

/// File name of view (row, col) in the HCI layout.
pub fn view_file_name(row: usize, col: usize, views_per_side: usize) -> String {
    format!("input_Cam{:03}.png", row * views_per_side + col)
}

/// `n` disparities from `hi` down to `lo`, evenly spaced (slice 0 = largest = nearest).
pub fn slice_disparities(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if n == 1 {
        return vec![hi];
    }
    (0..n)
        .map(|k| hi - (hi - lo) * k as f64 / (n - 1) as f64)
        .collect()
}

/// Continuous slice index of disparity `d`: piecewise linear through (k, slices[k]),
/// extrapolated with the end segments; NaN for a non-finite `d` or fewer than 2 slices.
pub fn disparity_to_index(d: f64, slices: &[f64]) -> f64 {
    let n = slices.len();
    if n < 2 || !d.is_finite() {
        return f64::NAN;
    }
    let decreasing = slices[0] > slices[n - 1];
    let mut j = 0;
    while j + 2 < n {
        let beyond = if decreasing {
            d < slices[j + 1]
        } else {
            d > slices[j + 1]
        };
        if !beyond {
            break;
        }
        j += 1;
    }
    let (s0, s1) = (slices[j], slices[j + 1]);
    if s1 == s0 {
        return j as f64;
    }
    j as f64 + (d - s0) / (s1 - s0)
}

/// Which views each aperture uses: `member[a][v]` for view v = row·side + col.
fn aperture_members(side: usize, radii: &[f64]) -> Vec<Vec<bool>> {
    let c = (side as f64 - 1.0) / 2.0;
    radii
        .iter()
        .map(|&rho| {
            (0..side * side)
                .map(|v| {
                    let (r, col) = ((v / side) as f64 - c, (v % side) as f64 - c);
                    (r * r + col * col).sqrt() <= rho + 1e-9
                })
                .collect()
        })
        .collect()
}

/// Adds view `img`, sampled at (y + dy, x + dx) bilinearly with clamping, into each of
/// `accs` (interleaved RGB f32 sums).
fn accumulate_shifted(img: &RgbImage, dy: f64, dx: f64, accs: &mut [&mut Vec<f32>]) {
    let (w, h) = (img.width, img.height);
    if w == 0 || h == 0 || accs.is_empty() {
        return;
    }
    let (fy0, fx0) = (dy.floor(), dx.floor());
    let (ty, tx) = ((dy - fy0) as f32, (dx - fx0) as f32);
    let (oy, ox) = (fy0 as i64, fx0 as i64);
    let clamp = |v: i64, n: usize| v.clamp(0, n as i64 - 1) as usize;
    let xa: Vec<usize> = (0..w as i64).map(|x| clamp(x + ox, w)).collect();
    let xb: Vec<usize> = (0..w as i64).map(|x| clamp(x + ox + 1, w)).collect();
    let mut row = vec![0f32; 3 * w];
    for y in 0..h {
        let ya = clamp(y as i64 + oy, h);
        let yb = clamp(y as i64 + oy + 1, h);
        let (ra, rb) = (
            &img.data[3 * w * ya..3 * w * (ya + 1)],
            &img.data[3 * w * yb..3 * w * (yb + 1)],
        );
        for x in 0..w {
            let (a, b) = (3 * xa[x], 3 * xb[x]);
            for ch in 0..3 {
                let top = ra[a + ch] as f32 * (1.0 - tx) + ra[b + ch] as f32 * tx;
                let bot = rb[a + ch] as f32 * (1.0 - tx) + rb[b + ch] as f32 * tx;
                row[3 * x + ch] = top * (1.0 - ty) + bot * ty;
            }
        }
        for acc in accs.iter_mut() {
            let dst = &mut acc[3 * w * y..3 * w * (y + 1)];
            for (d, s) in dst.iter_mut().zip(&row) {
                *d += *s;
            }
        }
    }
}

/// Shift-and-add refocus of a square grid of views (row-major, `side` × `side`, all the
/// same size) at `disparity`, one image per aperture radius (module docs).
pub fn refocus_views(
    views: &[RgbImage],
    side: usize,
    disparity: f64,
    radii: &[f64],
) -> Vec<RgbImage> {
    let Some(first) = views.first() else {
        return Vec::new();
    };
    let (w, h) = (first.width, first.height);
    let members = aperture_members(side, radii);
    let mut sums: Vec<Vec<f32>> = vec![vec![0f32; 3 * w * h]; radii.len()];
    let c = (side as f64 - 1.0) / 2.0;
    for (v, img) in views.iter().enumerate().take(side * side) {
        let (r, col) = ((v / side) as f64 - c, (v % side) as f64 - c);
        let mut accs: Vec<&mut Vec<f32>> = sums
            .iter_mut()
            .zip(&members)
            .filter(|(_, m)| m[v])
            .map(|(s, _)| s)
            .collect();
        accumulate_shifted(img, SIGN * r * disparity, SIGN * col * disparity, &mut accs);
    }
    sums.into_iter()
        .zip(&members)
        .map(|(s, m)| {
            let count = m.iter().filter(|&&b| b).count().max(1) as f32;
            let data = s
                .iter()
                .map(|&v| (v / count).round().clamp(0.0, 255.0) as u8)
                .collect();
            RgbImage::from_vec(w, h, data)
        })
        .collect()
}

fn validate(lf_dir: &Path, opts: &LightFieldOptions) -> Result<(), IoError> {
    if opts.n_slices < 2 || opts.n_slices > 1000 {
        return Err(IoError::stack(
            lf_dir,
            format!("n_slices = {} (need 2..=1000)", opts.n_slices),
        ));
    }
    if opts.views_per_side == 0 || opts.views_per_side % 2 == 0 || opts.views_per_side > 33 {
        return Err(IoError::stack(
            lf_dir,
            format!(
                "views_per_side = {} must be odd, 1..=33",
                opts.views_per_side
            ),
        ));
    }
    let r = &opts.aperture_radii;
    if r.is_empty()
        || r.iter().any(|&x| x.is_nan() || x < 0.0)
        || !r.windows(2).all(|w| w[0] > w[1])
    {
        return Err(IoError::stack(
            lf_dir,
            format!("aperture_radii {r:?} must be non-empty, ≥ 0 and strictly decreasing (widest first)"),
        ));
    }
    if let Some((lo, hi)) = opts.disparity_range {
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(IoError::stack(
                lf_dir,
                format!("disparity_range ({lo}, {hi}) must be finite with min < max"),
            ));
        }
    }
    Ok(())
}

/// Builds a focus × aperture stack in `out_dir` from the light field in `lf_dir`.
pub fn lightfield_to_stack(
    lf_dir: &Path,
    out_dir: &Path,
    opts: &LightFieldOptions,
) -> Result<LightFieldSummary, IoError> {
    validate(lf_dir, opts)?;
    let side = opts.views_per_side;
    let manifest_path = prepare_out_dir(lf_dir, out_dir)?;
    let views = read_views(lf_dir, side)?;
    let (w, h) = (views[0].width, views[0].height);
    let gt = read_ground_truth(lf_dir, w, h)?;
    let (lo, hi) = disparity_range(opts, gt.as_ref());
    let slices = slice_disparities(lo, hi, opts.n_slices);
    write_slices(&views, &slices, opts, out_dir)?;
    let centre = &views[(side / 2) * side + side / 2];
    let ground_truth = write_ground_truth(out_dir, centre, gt.as_ref(), &slices)?;
    let manifest = stack_manifest(opts.n_slices, opts.aperture_radii.len(), ground_truth);
    write_json(&manifest_path, &manifest)?;
    let views_per_aperture = aperture_members(side, &opts.aperture_radii)
        .iter()
        .map(|m| m.iter().filter(|&&b| b).count())
        .collect();
    Ok(LightFieldSummary {
        out_dir: out_dir.to_path_buf(),
        manifest,
        slice_disparity: slices,
        views_per_aperture,
        has_ground_truth: gt.is_some(),
    })
}

/// Creates `out_dir` (which must not be the light-field folder) and removes a manifest
/// left there: a stale one would describe frames this run is about to replace. Returns the
/// manifest's path, written last.
fn prepare_out_dir(lf_dir: &Path, out_dir: &Path) -> Result<PathBuf, IoError> {
    ensure_dir(out_dir)?;
    let same = match (fs::canonicalize(lf_dir), fs::canonicalize(out_dir)) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if same {
        return Err(IoError::stack(
            out_dir,
            "the output folder must differ from the light-field folder",
        ));
    }
    let manifest_path = out_dir.join(MANIFEST_NAME);
    match fs::remove_file(&manifest_path) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(IoError::io(&manifest_path, e)),
    }
    Ok(manifest_path)
}

/// Decodes the `side × side` views (row-major, across the cores); all must be present and
/// of one size.
fn read_views(lf_dir: &Path, side: usize) -> Result<Vec<RgbImage>, IoError> {
    let names: Vec<(usize, String)> = (0..side * side)
        .map(|v| (v, view_file_name(v / side, v % side, side)))
        .collect();
    if let Some((_, missing)) = names.iter().find(|(_, n)| !lf_dir.join(n).is_file()) {
        return Err(IoError::stack(
            lf_dir,
            format!("light field view {missing} is missing ({side}×{side} views expected)"),
        ));
    }
    let views: Vec<RgbImage> = names
        .par_iter()
        .map(|(_, n)| {
            let p = lf_dir.join(n);
            decode_frame(&p, LoadRequest::new(true))?
                .frame
                .rgb
                .ok_or_else(|| IoError::decode(&p, "no colour returned"))
        })
        .collect::<Result<_, _>>()?;
    let (w, h) = (views[0].width, views[0].height);
    if let Some((i, v)) = views
        .iter()
        .enumerate()
        .find(|(_, v)| (v.width, v.height) != (w, h))
    {
        return Err(IoError::stack(
            lf_dir,
            format!(
                "views of mixed sizes: {} is {w}×{h} but {} is {}×{}",
                names[0].1, names[i].1, v.width, v.height
            ),
        ));
    }
    Ok(views)
}

/// The ground-truth disparity `gt_disp_lowres.pfm` when the light field has one; it must be
/// the views' size (`w × h`).
fn read_ground_truth(lf_dir: &Path, w: usize, h: usize) -> Result<Option<Plane>, IoError> {
    let gt_path = lf_dir.join("gt_disp_lowres.pfm");
    if !gt_path.is_file() {
        return Ok(None);
    }
    let g = read_pfm(&gt_path)?;
    if (g.width, g.height) != (w, h) {
        return Err(IoError::stack(
            &gt_path,
            format!(
                "ground truth is {}×{} but the views are {w}×{h}",
                g.width, g.height
            ),
        ));
    }
    Ok(Some(g))
}

/// (min, max) disparity of the slices: the one asked for, else the ground truth's finite
/// range, else [`DEFAULT_DISPARITY_RANGE`].
fn disparity_range(opts: &LightFieldOptions, gt: Option<&Plane>) -> (f64, f64) {
    match (opts.disparity_range, gt) {
        (Some(r), _) => r,
        (None, Some(g)) => {
            let (lo, hi) = g
                .data
                .iter()
                .filter(|v| v.is_finite())
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
                    (l.min(v as f64), h.max(v as f64))
                });
            if lo < hi {
                (lo, hi)
            } else {
                DEFAULT_DISPARITY_RANGE
            }
        }
        (None, None) => DEFAULT_DISPARITY_RANGE,
    }
}

/// Refocuses at each slice's disparity (slices across the cores) and writes one PNG per
/// (slice, aperture), `fKK_aAA.png`.
fn write_slices(
    views: &[RgbImage],
    slices: &[f64],
    opts: &LightFieldOptions,
    out_dir: &Path,
) -> Result<(), IoError> {
    let side = opts.views_per_side;
    let frame_name = |k: usize, a: usize| format!("f{k:02}_a{a:02}.png");
    slices
        .par_iter()
        .enumerate()
        .try_for_each(|(k, &d)| -> Result<(), IoError> {
            let imgs = refocus_views(views, side, d, &opts.aperture_radii);
            for (a, img) in imgs.iter().enumerate() {
                write_png_rgb8(&out_dir.join(frame_name(k, a)), img)?;
            }
            Ok(())
        })
}

/// Writes the ground-truth files: the centre view as `gt_sharp.png` and, with a
/// ground-truth disparity `gt`, `gt_disparity.tiff` and `gt_focus_index.tiff` (the
/// disparity mapped onto the slice index). Returns the manifest's `ground_truth` section.
fn write_ground_truth(
    out_dir: &Path,
    centre: &RgbImage,
    gt: Option<&Plane>,
    slices: &[f64],
) -> Result<GroundTruth, IoError> {
    let mut ground_truth = GroundTruth {
        slice_disparity: Some(slices.to_vec()),
        ..Default::default()
    };
    write_png_rgb8(&out_dir.join("gt_sharp.png"), centre)?;
    ground_truth.sharp = Some("gt_sharp.png".into());
    if let Some(g) = gt {
        write_tiff_f32(&out_dir.join("gt_disparity.tiff"), g)?;
        let idx = Plane::from_vec(
            g.width,
            g.height,
            g.data
                .iter()
                .map(|&d| disparity_to_index(d as f64, slices) as f32)
                .collect(),
        );
        write_tiff_f32(&out_dir.join("gt_focus_index.tiff"), &idx)?;
        ground_truth.disparity = Some("gt_disparity.tiff".into());
        ground_truth.focus_index = Some("gt_focus_index.tiff".into());
    }
    Ok(ground_truth)
}

/// The manifest of the `n_slices × n_ap` frames, slice by slice.
fn stack_manifest(n_slices: usize, n_ap: usize, ground_truth: GroundTruth) -> Manifest {
    let frames = (0..n_slices)
        .flat_map(|k| {
            (0..n_ap).map(move |a| FrameEntry {
                file: format!("f{k:02}_a{a:02}.png"),
                focus_index: k,
                aperture_index: a,
                ..Default::default()
            })
        })
        .collect();
    Manifest {
        focal_length_mm: None,
        sensor_width_mm: None,
        frames,
        ground_truth: Some(ground_truth),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slices_and_index() {
        let s = slice_disparities(-3.0, 2.0, 6);
        assert_eq!(s, vec![2.0, 1.0, 0.0, -1.0, -2.0, -3.0]);
        assert!((disparity_to_index(2.0, &s) - 0.0).abs() < 1e-12);
        assert!((disparity_to_index(0.5, &s) - 1.5).abs() < 1e-12);
        assert!((disparity_to_index(3.0, &s) + 1.0).abs() < 1e-12);
        assert!((disparity_to_index(-4.0, &s) - 6.0).abs() < 1e-12);
        assert!(disparity_to_index(f64::NAN, &s).is_nan());
    }

    #[test]
    fn aperture_view_counts() {
        let m = aperture_members(9, &[f64::INFINITY, 3.0, 2.0, 1.0, 0.0]);
        let counts: Vec<usize> = m.iter().map(|v| v.iter().filter(|&&b| b).count()).collect();
        assert_eq!(counts, vec![81, 29, 13, 5, 1]);
    }
}
