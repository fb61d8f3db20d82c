//! Writing a simulated dual bracketing to disk: every frame `f{k:02}_a{a:02}.jpg` (or
//! `.png` when lossless), the ground truth in the reference geometry (focus step 0,
//! magnification 1) — `gt_depth_m.tiff` (f32 metres), `gt_focus_index.tiff` (f32
//! continuous focus index), `gt_sharp.png` (8-bit RGB pinhole image), `gt_low_texture.png`
//! (8-bit mask, 255 = low texture) — and `bracket.json` (docs/design.md#manifest), written last and
//! atomically so that a partial stack never has a manifest naming a missing frame.

use std::path::Path;
use std::sync::atomic::{AtomicUsize, Ordering};

use rayon::prelude::*;

use dualbracket_core::{optics, LoadRequest, Plane, RgbImage};
use dualbracket_io::write::{
    ensure_dir, write_jpeg_rgb8, write_json, write_png_gray8, write_png_rgb8, write_tiff_f32,
};
use dualbracket_io::{FrameEntry, GroundTruth, Manifest};

use crate::camera::SimConfig;
use crate::error::SimError;
use crate::render::PreparedScene;

pub const MANIFEST: &str = "bracket.json";
pub const GT_DEPTH: &str = "gt_depth_m.tiff";
pub const GT_FOCUS_INDEX: &str = "gt_focus_index.tiff";
pub const GT_SHARP: &str = "gt_sharp.png";
pub const GT_LOW_TEXTURE: &str = "gt_low_texture.png";

/// What was written.
#[derive(Clone, Debug)]
pub struct SimSummary {
    pub width: usize,
    pub height: usize,
    pub n_focus: usize,
    pub n_apertures: usize,
    /// Frame files, in manifest order (focus-major).
    pub frames: Vec<String>,
    pub manifest: Manifest,
    /// Wall time of the whole call, seconds.
    pub seconds: f64,
}

/// File name of frame (k, a).
pub fn frame_file_name(k: usize, a: usize, lossless: bool) -> String {
    format!("f{k:02}_a{a:02}.{}", if lossless { "png" } else { "jpg" })
}

/// Ground-truth continuous focus index of every reference pixel.
pub fn focus_index_map(prepared: &PreparedScene) -> Plane {
    let depth = prepared.scene.reference_depth_m();
    let data = depth
        .data
        .iter()
        .map(|&z| optics::distance_to_index(z as f64, &prepared.focus_distances_m) as f32)
        .collect();
    Plane::from_vec(depth.width, depth.height, data)
}

/// The manifest of a prepared stack (frames focus-major, then aperture).
pub fn manifest(prepared: &PreparedScene) -> Manifest {
    let c = &prepared.config;
    let times = c.exposure_times_s();
    let mut frames = Vec::new();
    for k in 0..prepared.n_focus() {
        for a in 0..prepared.n_apertures() {
            frames.push(FrameEntry {
                file: frame_file_name(k, a, c.effects.lossless),
                focus_index: k,
                aperture_index: a,
                focus_distance_m: Some(prepared.focus_distances_m[k]),
                f_number: Some(prepared.f_numbers[a]),
                focal_length_mm: Some(c.camera.focal_length_mm),
                exposure_time_s: Some(times[a]),
                iso: Some(100.0),
            });
        }
    }
    Manifest {
        focal_length_mm: Some(c.camera.focal_length_mm),
        sensor_width_mm: Some(c.camera.sensor_width_mm),
        frames,
        ground_truth: Some(GroundTruth {
            depth_m: Some(GT_DEPTH.into()),
            focus_index: Some(GT_FOCUS_INDEX.into()),
            sharp: Some(GT_SHARP.into()),
            low_texture: Some(GT_LOW_TEXTURE.into()),
            magnification: Some(prepared.magnification.clone()),
            ..GroundTruth::default()
        }),
    }
}

/// Renders every frame in memory (focus-major: index `k * n_apertures + a`), in parallel.
pub fn render_stack_in_memory(prepared: &PreparedScene) -> Vec<RgbImage> {
    let n_a = prepared.n_apertures();
    (0..prepared.n_focus() * n_a)
        .into_par_iter()
        .map(|i| prepared.render_frame(i / n_a, i % n_a))
        .collect()
}

/// Simulates `config` into `dir` (created if missing). `progress(done, total)` is called
/// after each frame from worker threads.
pub fn write_stack(
    dir: &Path,
    config: &SimConfig,
    progress: Option<&(dyn Fn(usize, usize) + Sync)>,
) -> Result<SimSummary, SimError> {
    let start = std::time::Instant::now();
    let prepared = PreparedScene::new(config)?;
    write_prepared(dir, &prepared, progress).map(|mut s| {
        s.seconds = start.elapsed().as_secs_f64();
        s
    })
}

/// Writes the ground-truth maps of `scene` (depth, the given focus-index map, the sharp image,
/// the low-texture mask) under their `GT_*` names in `dir`; shared by every stack writer.
pub fn write_ground_truth_maps(
    dir: &Path,
    scene: &crate::scene::Scene,
    focus_index: &Plane,
) -> Result<(), dualbracket_io::IoError> {
    write_tiff_f32(&dir.join(GT_DEPTH), &scene.reference_depth_m())?;
    write_tiff_f32(&dir.join(GT_FOCUS_INDEX), focus_index)?;
    write_png_rgb8(&dir.join(GT_SHARP), &scene.reference_sharp())?;
    write_png_gray8(
        &dir.join(GT_LOW_TEXTURE),
        scene.width,
        scene.height,
        &scene.reference_low_texture(),
    )
}

/// [`write_stack`] for a scene already prepared (custom geometry or pixels).
pub fn write_prepared(
    dir: &Path,
    prepared: &PreparedScene,
    progress: Option<&(dyn Fn(usize, usize) + Sync)>,
) -> Result<SimSummary, SimError> {
    let start = std::time::Instant::now();
    ensure_dir(dir)?;
    let c = &prepared.config;
    let scene = &prepared.scene;
    write_ground_truth_maps(dir, scene, &focus_index_map(prepared))?;
    let man = manifest(prepared);
    let total = man.frames.len();
    let done = AtomicUsize::new(0);
    man.frames
        .par_iter()
        .try_for_each(|f| -> Result<(), SimError> {
            let img = prepared.render_frame(f.focus_index, f.aperture_index);
            let path = dir.join(&f.file);
            if c.effects.lossless {
                write_png_rgb8(&path, &img)?;
            } else {
                write_jpeg_rgb8(&path, &img, c.effects.jpeg_quality)?;
            }
            let n = done.fetch_add(1, Ordering::Relaxed) + 1;
            if let Some(p) = progress {
                p(n, total);
            }
            Ok(())
        })?;
    write_json(&dir.join(MANIFEST), &man)?;
    Ok(SimSummary {
        width: scene.width,
        height: scene.height,
        n_focus: prepared.n_focus(),
        n_apertures: prepared.n_apertures(),
        frames: man.frames.iter().map(|f| f.file.clone()).collect(),
        manifest: man,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// Gives the frames of an existing stack a camera's effects, in place: per frame an exposure
/// gain 1 + N(0, `jitter`), then the demosaiced sensor noise of [`EffectsConfig::camera`]
/// (`sigma_mid_255` at mid-grey), then JPEG of `jpeg_quality` (the frame becomes `.jpg`) or
/// lossless PNG when `None`. For stacks made elsewhere (a light field's refocused frames)
/// that should look like a camera's; the 8-bit frames are taken as linear values.
/// The manifest is rewritten last (atomically) with the new file names; a frame whose name
/// changes has its old file removed only after its new one is written. Deterministic in
/// `seed`.
///
/// [`EffectsConfig::camera`]: crate::camera::EffectsConfig::camera
pub fn apply_camera_to_stack(
    dir: &Path,
    sigma_mid_255: f64,
    jitter: f64,
    jpeg_quality: Option<u8>,
    seed: u64,
) -> Result<(), SimError> {
    use crate::camera::EffectsConfig;
    use crate::render::{bayer_demosaic_noisy, LinearImage};
    use crate::rng::{hash, Rng};
    if !(sigma_mid_255.is_finite() && sigma_mid_255 >= 0.0 && jitter.is_finite() && jitter >= 0.0) {
        return Err(SimError::Config(format!(
            "camera effects must be finite and non-negative (noise {sigma_mid_255}, jitter {jitter})"
        )));
    }
    let manifest_path = dir.join(MANIFEST);
    let text = std::fs::read_to_string(&manifest_path)
        .map_err(|e| dualbracket_io::IoError::io(&manifest_path, e))?;
    let mut man = Manifest::from_json(&text)
        .map_err(|e| dualbracket_io::IoError::stack(&manifest_path, e.to_string()))?;
    let effects = EffectsConfig::camera(sigma_mid_255, jpeg_quality);
    let (read, shot) = (effects.read_noise as f32, effects.shot_noise as f32);
    let renamed: Vec<(String, String)> = man
        .frames
        .par_iter_mut()
        .enumerate()
        .map(|(i, f)| -> Result<(String, String), SimError> {
            let path = dir.join(&f.file);
            let rgb = dualbracket_io::decode::decode_frame(&path, LoadRequest::new(true))?
                .frame
                .rgb
                .ok_or_else(|| dualbracket_io::IoError::decode(&path, "no colour returned"))?;
            let lin = LinearImage {
                width: rgb.width,
                height: rgb.height,
                data: rgb
                    .data
                    .chunks_exact(3)
                    .map(|c| [c[0], c[1], c[2]].map(|v| v as f32 / 255.0))
                    .collect(),
            };
            let mut rng = Rng::new(hash(&[seed, 0xCA3E, i as u64]));
            let gain = (1.0 + jitter * rng.gaussian()).max(0.0) as f32;
            let out = bayer_demosaic_noisy(&lin, gain, read, shot, &mut rng);
            let data = out
                .iter()
                .flat_map(|c| c.map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8))
                .collect();
            let img = RgbImage::from_vec(lin.width, lin.height, data);
            let old = f.file.clone();
            let stem = Path::new(&old).with_extension("");
            let new = format!(
                "{}.{}",
                stem.display(),
                if jpeg_quality.is_some() { "jpg" } else { "png" }
            );
            let new_path = dir.join(&new);
            match jpeg_quality {
                Some(q) => write_jpeg_rgb8(&new_path, &img, q)?,
                None => write_png_rgb8(&new_path, &img)?,
            }
            f.file = new.clone();
            Ok((old, new))
        })
        .collect::<Result<_, _>>()?;
    write_json(&manifest_path, &man)?;
    for (old, new) in renamed {
        if old != new {
            let p = dir.join(&old);
            std::fs::remove_file(&p).map_err(|e| dualbracket_io::IoError::io(&p, e))?;
        }
    }
    Ok(())
}
