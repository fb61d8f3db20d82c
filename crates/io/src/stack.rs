//! Opening a stack folder as a validated N × M grid of frames (docs/design.md#manifest): from
//! `bracket.json` when present, otherwise from the folder's image files, their EXIF and
//! their names. Opening reads only file headers (sizes) and metadata, never pixels;
//! [`Stack::load_frame`] decodes one frame on demand. Everything a fallback guesses (the
//! frame order, the aperture pattern, where focus distances came from, what was ignored)
//! is written to [`Stack::assumptions`] as one human-readable line each.
//!
//! Manifest rules: `file` is relative to the folder and may not leave it (no `..`, no
//! absolute path, no symlink pointing outside); every cell (focus_index, aperture_index)
//! of 0..N × 0..M is present exactly once; numbers are finite and positive; frames of one
//! focus step must agree on `focus_distance_m` (and of one aperture on `f_number`) within
//! 5 %, and the step's value is their mean. Both paths need at least 2 focus steps and
//! frames of one size.

use std::cmp::Ordering;
use std::collections::BTreeMap;
use std::fs;
use std::path::{Component, Path, PathBuf};
use std::sync::{Arc, Mutex};

use dualbracket_core::{Frame, FrameSource, LoadRequest, SourceError};

use crate::decode::{decode_frame, read_dimensions};
use crate::error::IoError;
use crate::exif::{read_exif, ExifInfo};
use crate::manifest::{FrameEntry, GroundTruth, Manifest};

/// File name of the manifest inside a stack folder.
pub const MANIFEST_NAME: &str = "bracket.json";
/// Most frames a stack may have.
pub const MAX_FRAMES: usize = 100_000;
/// Largest manifest read, bytes.
const MAX_MANIFEST_BYTES: u64 = 64 << 20;
/// Relative spread allowed between values that must agree (one focus step, one aperture).
const AGREE_REL: f64 = 0.05;
/// Focus distances read from names or sidecars are believed as metres in this range.
const PLAUSIBLE_M: (f64, f64) = (0.005, 1000.0);

const IMAGE_EXTENSIONS: [&str; 5] = ["jpg", "jpeg", "png", "tif", "tiff"];

/// One frame of the stack: its file and what is known about it.
#[derive(Clone, Debug, PartialEq)]
pub struct StackFrame {
    /// Full path (the folder joined with `entry.file`).
    pub path: PathBuf,
    pub entry: FrameEntry,
}

/// Where the grid came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StackOrigin {
    Manifest,
    /// Folder listing, EXIF, names and sidecars.
    Fallback,
}

/// A validated dual bracketing on disk.
#[derive(Clone, Debug)]
pub struct Stack {
    pub dir: PathBuf,
    pub width: usize,
    pub height: usize,
    pub n_focus: usize,
    pub n_apertures: usize,
    /// Every frame, in manifest (or file) order.
    pub frames: Vec<StackFrame>,
    /// `grid[k * n_apertures + a]` = index into `frames` of frame (k, a).
    pub grid: Vec<usize>,
    pub focal_length_mm: Option<f64>,
    pub sensor_width_mm: Option<f64>,
    pub ground_truth: Option<GroundTruth>,
    /// Focus distance of each step, metres, when known for every step.
    pub focus_distances_m: Option<Vec<f64>>,
    /// f-number of each aperture, when known for every aperture.
    pub f_numbers: Option<Vec<f64>>,
    /// What was assumed while opening, one line each.
    pub assumptions: Vec<String>,
    pub origin: StackOrigin,
    /// The frames loaded so far that decoded with errors (index into `frames`, what was
    /// wrong), shared by the stack's clones: [`Stack::damaged_frames`].
    damaged: Arc<Mutex<Vec<(usize, String)>>>,
}

impl Stack {
    /// Opens `dir`: `bracket.json` if present, else the fallback (module docs).
    pub fn open(dir: &Path) -> Result<Stack, IoError> {
        let meta = fs::metadata(dir).map_err(|e| IoError::io(dir, e))?;
        if !meta.is_dir() {
            return Err(IoError::stack(dir, "not a folder"));
        }
        let manifest_path = dir.join(MANIFEST_NAME);
        if manifest_path.exists() {
            open_manifest(dir, &manifest_path)
        } else {
            open_fallback(dir)
        }
    }

    /// Index into `frames` of frame (k, a).
    pub fn frame_index(&self, focus_index: usize, aperture_index: usize) -> Option<usize> {
        if focus_index >= self.n_focus || aperture_index >= self.n_apertures {
            return None;
        }
        self.grid
            .get(focus_index * self.n_apertures + aperture_index)
            .copied()
    }

    /// Frame (k, a).
    pub fn frame(&self, focus_index: usize, aperture_index: usize) -> Option<&StackFrame> {
        self.frame_index(focus_index, aperture_index)
            .and_then(|i| self.frames.get(i))
    }

    /// Resolves a path relative to the stack folder (e.g. a ground-truth map), refusing
    /// paths that leave the folder.
    pub fn resolve(&self, relative: &str) -> Result<PathBuf, IoError> {
        let canon = fs::canonicalize(&self.dir).map_err(|e| IoError::io(&self.dir, e))?;
        resolve_inside(&self.dir, &canon, relative, &self.dir.join(MANIFEST_NAME))
    }

    /// Decodes frame (k, a) as `request` asks ([`crate::decode::decode_frame`]) and checks
    /// its size against the stack's; damage it decoded despite is noted
    /// ([`Stack::damaged_frames`]).
    pub fn load_frame(
        &self,
        focus_index: usize,
        aperture_index: usize,
        request: LoadRequest,
    ) -> Result<Frame, IoError> {
        let f = self.frame_entry(focus_index, aperture_index)?;
        let decoded = decode_frame(&f.path, request)?;
        self.check_frame_size(&f.path, decoded.frame.size().0, decoded.height)?;
        self.note_damage(focus_index, aperture_index, decoded.corrupt);
        Ok(decoded.frame)
    }

    /// The frames loaded so far (by this stack or a clone of it) whose data is damaged but
    /// decoded all the same ([`crate::decode::DecodedFrame::corrupt`]): each frame's file, as
    /// the manifest or the folder names it, and what was wrong, once per frame, in the order
    /// of [`Stack::frames`]. A frame that does not decode at all is an error of its load
    /// instead.
    pub fn damaged_frames(&self) -> Vec<(String, String)> {
        let mut found = self
            .damaged
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone();
        found.sort_by_key(|&(i, _)| i);
        found
            .into_iter()
            .map(|(i, what)| (self.frames[i].entry.file.clone(), what))
            .collect()
    }

    fn note_damage(&self, focus_index: usize, aperture_index: usize, corrupt: Option<String>) {
        let (Some(what), Some(i)) = (corrupt, self.frame_index(focus_index, aperture_index)) else {
            return;
        };
        let mut found = self.damaged.lock().unwrap_or_else(|p| p.into_inner());
        if !found.iter().any(|&(j, _)| j == i) {
            found.push((i, what));
        }
    }

    fn frame_entry(
        &self,
        focus_index: usize,
        aperture_index: usize,
    ) -> Result<&StackFrame, IoError> {
        self.frame(focus_index, aperture_index).ok_or_else(|| {
            IoError::stack(
                &self.dir,
                format!(
                    "no frame (focus {focus_index}, aperture {aperture_index}) in a {}×{} stack",
                    self.n_focus, self.n_apertures
                ),
            )
        })
    }

    fn check_frame_size(&self, path: &Path, width: usize, height: usize) -> Result<(), IoError> {
        if (width, height) != (self.width, self.height) {
            return Err(IoError::stack(
                path,
                format!(
                    "frame is {width}×{height} but the stack is {}×{}",
                    self.width, self.height
                ),
            ));
        }
        Ok(())
    }
}

impl FrameSource for Stack {
    fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }
    fn n_focus(&self) -> usize {
        self.n_focus
    }
    fn n_apertures(&self) -> usize {
        self.n_apertures
    }
    fn load(
        &self,
        focus_index: usize,
        aperture_index: usize,
        request: LoadRequest,
    ) -> Result<Frame, SourceError> {
        self.load_frame(focus_index, aperture_index, request)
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
    fn frame_name(&self, focus_index: usize, aperture_index: usize) -> Option<String> {
        self.frame(focus_index, aperture_index)
            .map(|f| f.entry.file.clone())
    }
}

// ---------------------------------------------------------------------------------------
// Manifest path

/// Joins `relative` to `dir`, refusing absolute paths, `..` and symlinks leading out.
fn resolve_inside(
    dir: &Path,
    dir_canon: &Path,
    relative: &str,
    manifest: &Path,
) -> Result<PathBuf, IoError> {
    if relative.trim().is_empty() {
        return Err(IoError::manifest(manifest, "empty file name"));
    }
    let rel = Path::new(relative);
    for c in rel.components() {
        match c {
            Component::Normal(_) | Component::CurDir => {}
            Component::ParentDir => {
                return Err(IoError::manifest(
                    manifest,
                    format!(
                        "file {relative:?} uses \"..\": frames must lie inside the stack folder"
                    ),
                ))
            }
            Component::RootDir | Component::Prefix(_) => {
                return Err(IoError::manifest(
                    manifest,
                    format!(
                        "file {relative:?} is absolute: paths must be relative to the stack folder"
                    ),
                ))
            }
        }
    }
    let full = dir.join(rel);
    let canon = match fs::canonicalize(&full) {
        Ok(c) => c,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(IoError::manifest(
                manifest,
                format!("file {relative:?} does not exist ({})", full.display()),
            ))
        }
        Err(e) => return Err(IoError::io(&full, e)),
    };
    if !canon.starts_with(dir_canon) {
        return Err(IoError::manifest(
            manifest,
            format!(
                "file {relative:?} leads outside the stack folder (to {})",
                canon.display()
            ),
        ));
    }
    if !canon.is_file() {
        return Err(IoError::manifest(
            manifest,
            format!("file {relative:?} is not a regular file"),
        ));
    }
    Ok(full)
}

/// Parses manifest text, reporting JSON errors with line and column.
pub fn parse_manifest(path: &Path, text: &str) -> Result<Manifest, IoError> {
    Manifest::from_json(text).map_err(|e| IoError::manifest(path, format!("invalid manifest: {e}")))
}

fn check_positive(
    manifest: &Path,
    what: &str,
    value: Option<f64>,
    ctx: &str,
) -> Result<(), IoError> {
    match value {
        Some(v) if !(v.is_finite() && v > 0.0) => Err(IoError::manifest(
            manifest,
            format!("{ctx}: {what} = {v} must be a finite positive number"),
        )),
        _ => Ok(()),
    }
}

fn open_manifest(dir: &Path, manifest_path: &Path) -> Result<Stack, IoError> {
    let len = fs::metadata(manifest_path)
        .map_err(|e| IoError::io(manifest_path, e))?
        .len();
    if len > MAX_MANIFEST_BYTES {
        return Err(IoError::limits(
            manifest_path,
            format!("manifest is {len} bytes (at most {MAX_MANIFEST_BYTES})"),
        ));
    }
    let bytes = fs::read(manifest_path).map_err(|e| IoError::io(manifest_path, e))?;
    let text = String::from_utf8(bytes)
        .map_err(|_| IoError::manifest(manifest_path, "manifest is not UTF-8 text"))?;
    let manifest = parse_manifest(manifest_path, &text)?;
    let dir_canon = fs::canonicalize(dir).map_err(|e| IoError::io(dir, e))?;

    check_positive(
        manifest_path,
        "focal_length_mm",
        manifest.focal_length_mm,
        "manifest",
    )?;
    check_positive(
        manifest_path,
        "sensor_width_mm",
        manifest.sensor_width_mm,
        "manifest",
    )?;
    if manifest.frames.is_empty() {
        return Err(IoError::stack(dir, "the manifest lists no frames"));
    }
    if manifest.frames.len() > MAX_FRAMES {
        return Err(IoError::limits(
            manifest_path,
            format!("{} frames (at most {MAX_FRAMES})", manifest.frames.len()),
        ));
    }
    let mut frames = Vec::with_capacity(manifest.frames.len());
    for (i, e) in manifest.frames.iter().enumerate() {
        let ctx = format!("frame {i} ({:?})", e.file);
        check_positive(manifest_path, "focus_distance_m", e.focus_distance_m, &ctx)?;
        check_positive(manifest_path, "f_number", e.f_number, &ctx)?;
        check_positive(manifest_path, "focal_length_mm", e.focal_length_mm, &ctx)?;
        check_positive(manifest_path, "exposure_time_s", e.exposure_time_s, &ctx)?;
        check_positive(manifest_path, "iso", e.iso, &ctx)?;
        let path = resolve_inside(dir, &dir_canon, &e.file, manifest_path)?;
        frames.push(StackFrame {
            path,
            entry: e.clone(),
        });
    }
    let mut assumptions = Vec::new();
    let (n_focus, n_apertures, grid) = build_grid(dir, &frames)?;
    let (width, height) = check_sizes(dir, &frames)?;
    let focus_distances_m = per_group(
        manifest_path,
        &frames,
        n_focus,
        |f| f.entry.focus_index,
        |f| f.entry.focus_distance_m,
        "focus step",
        "focus_distance_m",
        &mut assumptions,
    )?;
    let f_numbers = per_group(
        manifest_path,
        &frames,
        n_apertures,
        |f| f.entry.aperture_index,
        |f| f.entry.f_number,
        "aperture",
        "f_number",
        &mut assumptions,
    )?;
    check_monotone(&focus_distances_m, &f_numbers, &mut assumptions);
    let focal_length_mm = manifest.focal_length_mm.or_else(|| {
        let v: Vec<f64> = frames
            .iter()
            .filter_map(|f| f.entry.focal_length_mm)
            .collect();
        let m = mean_if_agree(&v)?;
        assumptions.push(format!(
            "focal length {m:.3} mm taken from the frames' focal_length_mm (none at the top level)"
        ));
        Some(m)
    });
    Ok(Stack {
        dir: dir.to_path_buf(),
        width,
        height,
        n_focus,
        n_apertures,
        frames,
        grid,
        focal_length_mm,
        sensor_width_mm: manifest.sensor_width_mm,
        ground_truth: manifest.ground_truth,
        focus_distances_m,
        f_numbers,
        assumptions,
        origin: StackOrigin::Manifest,
        damaged: Default::default(),
    })
}

/// Checks that every (k, a) of 0..N × 0..M is present exactly once; returns N, M, grid.
fn build_grid(dir: &Path, frames: &[StackFrame]) -> Result<(usize, usize, Vec<usize>), IoError> {
    let mut cells: BTreeMap<(usize, usize), Vec<usize>> = BTreeMap::new();
    for (i, f) in frames.iter().enumerate() {
        cells
            .entry((f.entry.focus_index, f.entry.aperture_index))
            .or_default()
            .push(i);
    }
    let dups: Vec<String> = cells
        .iter()
        .filter(|(_, v)| v.len() > 1)
        .take(5)
        .map(|((k, a), v)| {
            let files: Vec<&str> = v.iter().map(|&i| frames[i].entry.file.as_str()).collect();
            format!("(focus {k}, aperture {a}) in {}", files.join(", "))
        })
        .collect();
    if !dups.is_empty() {
        return Err(IoError::stack(
            dir,
            format!("duplicate cells: {}", dups.join("; ")),
        ));
    }
    let n_focus = frames
        .iter()
        .map(|f| f.entry.focus_index)
        .max()
        .unwrap_or(0)
        + 1;
    let n_apertures = frames
        .iter()
        .map(|f| f.entry.aperture_index)
        .max()
        .unwrap_or(0)
        + 1;
    let cells_needed = n_focus.checked_mul(n_apertures);
    if cells_needed != Some(frames.len()) {
        let mut missing = Vec::new();
        if cells_needed.is_some_and(|c| c <= 4 * MAX_FRAMES) {
            'outer: for k in 0..n_focus {
                for a in 0..n_apertures {
                    if !cells.contains_key(&(k, a)) {
                        missing.push(format!("(focus {k}, aperture {a})"));
                        if missing.len() >= 8 {
                            missing.push("...".into());
                            break 'outer;
                        }
                    }
                }
            }
        }
        return Err(IoError::stack(
            dir,
            format!(
                "incomplete grid: focus_index 0..{} × aperture_index 0..{} needs {} frames, {} given; missing {}",
                n_focus.saturating_sub(1),
                n_apertures.saturating_sub(1),
                cells_needed.map_or("too many".to_string(), |c| c.to_string()),
                frames.len(),
                if missing.is_empty() { "cells beyond any sane grid".to_string() } else { missing.join(", ") }
            ),
        ));
    }
    if n_focus < 2 {
        return Err(IoError::stack(
            dir,
            format!(
                "only {n_focus} focus step ({}): depth from focus needs at least 2",
                frames[0].entry.file
            ),
        ));
    }
    let mut grid = vec![0usize; frames.len()];
    for ((k, a), v) in &cells {
        grid[k * n_apertures + a] = v[0];
    }
    Ok((n_focus, n_apertures, grid))
}

/// Reads every frame's size from its header; all must match.
fn check_sizes(dir: &Path, frames: &[StackFrame]) -> Result<(usize, usize), IoError> {
    let first = frames
        .first()
        .ok_or_else(|| IoError::stack(dir, "no frames"))?;
    // Every header read across the cores (a stack is hundreds of files); the first problem
    // in the frames' order is the one reported.
    use rayon::prelude::*;
    let sizes: Vec<Result<(usize, usize), IoError>> = frames
        .par_iter()
        .map(|f| read_dimensions(&f.path))
        .collect();
    let mut sizes = sizes.into_iter();
    let size = sizes.next().expect("at least the first frame")?;
    for (f, s) in frames[1..].iter().zip(sizes) {
        let s = s?;
        if s != size {
            return Err(IoError::stack(
                dir,
                format!(
                    "frames of mixed sizes: {} is {}×{} but {} is {}×{}",
                    first.entry.file, size.0, size.1, f.entry.file, s.0, s.1
                ),
            ));
        }
    }
    Ok(size)
}

fn mean_if_agree(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    if v.iter().all(|&x| x == v[0]) {
        return Some(v[0]); // exact, not a rounded mean
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let (lo, hi) = v
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &x| {
            (l.min(x), h.max(x))
        });
    (hi - lo <= AGREE_REL * mean.abs()).then_some(mean)
}

/// Per focus step (or aperture) value: the mean of its frames', which must agree.
#[allow(clippy::too_many_arguments)]
fn per_group(
    manifest: &Path,
    frames: &[StackFrame],
    n: usize,
    group: impl Fn(&StackFrame) -> usize,
    value: impl Fn(&StackFrame) -> Option<f64>,
    group_name: &str,
    field: &str,
    assumptions: &mut Vec<String>,
) -> Result<Option<Vec<f64>>, IoError> {
    let mut values: Vec<Vec<(f64, &str)>> = vec![Vec::new(); n];
    let mut counts = vec![0usize; n];
    for f in frames {
        let g = group(f);
        counts[g] += 1;
        if let Some(v) = value(f) {
            values[g].push((v, f.entry.file.as_str()));
        }
    }
    let mut out = Vec::with_capacity(n);
    let mut unknown = Vec::new();
    for (g, vs) in values.iter().enumerate() {
        if vs.is_empty() {
            unknown.push(g);
            continue;
        }
        let xs: Vec<f64> = vs.iter().map(|v| v.0).collect();
        let Some(mean) = mean_if_agree(&xs) else {
            let listed: Vec<String> = vs.iter().map(|(v, f)| format!("{f}: {v}")).collect();
            return Err(IoError::manifest(
                manifest,
                format!(
                    "{group_name} {g}: {field} disagrees between its frames ({})",
                    listed.join(", ")
                ),
            ));
        };
        if vs.len() < counts[g] {
            assumptions.push(format!(
                "{group_name} {g}: {field} given for {} of {} frames; using {mean}",
                vs.len(),
                counts[g]
            ));
        }
        out.push(mean);
    }
    if unknown.is_empty() {
        Ok(Some(out))
    } else {
        if unknown.len() < n {
            assumptions.push(format!(
                "{field} unknown for {group_name}(s) {:?}: not used for any {group_name}",
                unknown
            ));
        }
        Ok(None)
    }
}

fn check_monotone(
    focus_distances_m: &Option<Vec<f64>>,
    f_numbers: &Option<Vec<f64>>,
    assumptions: &mut Vec<String>,
) {
    if let Some(d) = focus_distances_m {
        if !d.windows(2).all(|w| w[0] < w[1]) {
            assumptions.push(format!(
                "focus distances do not increase with focus_index ({d:?}); focus_index 0 should be the nearest step"
            ));
        }
    }
    if let Some(f) = f_numbers {
        if !f.windows(2).all(|w| w[0] < w[1]) {
            assumptions.push(format!(
                "f-numbers do not increase with aperture_index ({f:?}); aperture_index 0 should be the widest"
            ));
        }
    }
}

// ---------------------------------------------------------------------------------------
// Fallback path: no manifest

/// Natural order: digit runs compare as numbers, so `im_2` < `im_10`.
pub fn natural_cmp(a: &str, b: &str) -> Ordering {
    fn chunks(s: &str) -> Vec<(bool, &str)> {
        let mut out = Vec::new();
        let mut start = 0;
        let bytes = s.as_bytes();
        for i in 1..=bytes.len() {
            if i == bytes.len() || bytes[i].is_ascii_digit() != bytes[start].is_ascii_digit() {
                if start < i && s.is_char_boundary(start) && s.is_char_boundary(i) {
                    out.push((bytes[start].is_ascii_digit(), &s[start..i]));
                }
                start = i;
            }
        }
        out
    }
    let (ca, cb) = (chunks(a), chunks(b));
    for (x, y) in ca.iter().zip(cb.iter()) {
        let ord = match (x.0, y.0) {
            (true, true) => {
                let (tx, ty) = (x.1.trim_start_matches('0'), y.1.trim_start_matches('0'));
                tx.len().cmp(&ty.len()).then_with(|| tx.cmp(ty))
            }
            _ => x.1.to_lowercase().cmp(&y.1.to_lowercase()),
        };
        if ord != Ordering::Equal {
            return ord;
        }
    }
    ca.len().cmp(&cb.len()).then_with(|| a.cmp(b))
}

/// A file name with every digit run replaced by `#`, lower-cased: frames of one stack share it.
fn name_pattern(name: &str) -> String {
    let mut out = String::with_capacity(name.len());
    let mut in_digits = false;
    for c in name.chars() {
        if c.is_ascii_digit() {
            if !in_digits {
                out.push('#');
            }
            in_digits = true;
        } else {
            in_digits = false;
            out.extend(c.to_lowercase());
        }
    }
    out
}

fn is_image_name(name: &str) -> bool {
    Path::new(name)
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// The image files of `dir` that can be frames, with notes on what was skipped.
fn list_images(dir: &Path, notes: &mut Vec<String>) -> Result<Vec<String>, IoError> {
    let dir_canon = fs::canonicalize(dir).map_err(|e| IoError::io(dir, e))?;
    let mut names = Vec::new();
    let mut skipped_gt = Vec::new();
    for entry in fs::read_dir(dir).map_err(|e| IoError::io(dir, e))? {
        let entry = entry.map_err(|e| IoError::io(dir, e))?;
        let Some(name) = entry.file_name().to_str().map(str::to_string) else {
            notes.push(format!(
                "ignored {:?}: the name is not UTF-8",
                entry.file_name()
            ));
            continue;
        };
        if name.starts_with('.') || !is_image_name(&name) {
            continue;
        }
        if name.to_ascii_lowercase().starts_with("gt_") {
            skipped_gt.push(name);
            continue;
        }
        let path = entry.path();
        match fs::canonicalize(&path) {
            Ok(c) if c.starts_with(&dir_canon) && c.is_file() => names.push(name),
            Ok(c) if !c.starts_with(&dir_canon) => notes.push(format!(
                "ignored {name}: a link leading outside the folder (to {})",
                c.display()
            )),
            _ => {}
        }
    }
    if !skipped_gt.is_empty() {
        skipped_gt.sort_by(|a, b| natural_cmp(a, b));
        notes.push(format!(
            "ignored ground-truth files: {}",
            skipped_gt.join(", ")
        ));
    }
    if names.len() > MAX_FRAMES {
        return Err(IoError::limits(
            dir,
            format!("{} image files (at most {MAX_FRAMES})", names.len()),
        ));
    }
    // Keep the dominant naming pattern (im_01..im_30 vs a stray vdff_result.png).
    let mut groups: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for n in &names {
        groups.entry(name_pattern(n)).or_default().push(n.clone());
    }
    if groups.len() > 1 {
        let mut sizes: Vec<(usize, &String)> = groups.iter().map(|(p, v)| (v.len(), p)).collect();
        sizes.sort_by_key(|s| std::cmp::Reverse(s.0));
        if sizes[0].0 >= 2 && sizes[0].0 > sizes[1].0 {
            let keep = sizes[0].1.clone();
            let mut ignored: Vec<String> = groups
                .iter()
                .filter(|(p, _)| **p != keep)
                .flat_map(|(_, v)| v.iter().cloned())
                .collect();
            ignored.sort_by(|a, b| natural_cmp(a, b));
            notes.push(format!(
                "frames are the {} files named like {keep:?}; ignored {} other image file(s) with different names: {}",
                sizes[0].0,
                ignored.len(),
                ignored.join(", ")
            ));
            names = groups.remove(&keep).unwrap_or_default();
        }
    }
    names.sort_by(|a, b| natural_cmp(a, b));
    Ok(names)
}

/// `…_<metres>.ext` with a decimal point in the number, e.g. `image_1_0.35.jpg`.
fn metres_from_name(name: &str) -> Option<f64> {
    let stem = Path::new(name).file_stem()?.to_str()?;
    let (_, last) = stem.rsplit_once('_')?;
    if !last.contains('.') || !last.chars().all(|c| c.is_ascii_digit() || c == '.') {
        return None;
    }
    let v: f64 = last.parse().ok()?;
    (v.is_finite() && v >= PLAUSIBLE_M.0 && v <= PLAUSIBLE_M.1).then_some(v)
}

/// How frames map onto the grid when EXIF f-numbers vary.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Layout {
    /// For each focus step all apertures (the camera's shooting order).
    Interleaved,
    /// For each aperture all focus steps.
    Blocked,
}

/// Detects a dual bracketing from the file-order f-numbers: returns (M, layout, aperture
/// rank per frame), or None for a plain focus stack, with a note when it is ambiguous.
fn detect_apertures(
    f_numbers: &[Option<f64>],
    notes: &mut Vec<String>,
) -> Option<(usize, Layout, Vec<usize>)> {
    let n = f_numbers.len();
    let fs: Vec<f64> = f_numbers.iter().copied().collect::<Option<Vec<f64>>>()?;
    // Distinct f-numbers up to EXIF rounding (1 %).
    let mut distinct: Vec<f64> = Vec::new();
    for &f in &fs {
        if !distinct.iter().any(|&d| (d - f).abs() <= 0.01 * d) {
            distinct.push(f);
        }
    }
    let m = distinct.len();
    if m <= 1 {
        return None;
    }
    distinct.sort_by(|a, b| a.total_cmp(b));
    let class: Vec<usize> = fs
        .iter()
        .map(|&f| {
            distinct
                .iter()
                .position(|&d| (d - f).abs() <= 0.01 * d)
                .unwrap_or(0)
        })
        .collect();
    let desc = || {
        distinct
            .iter()
            .map(|d| format!("f/{d}"))
            .collect::<Vec<_>>()
            .join(", ")
    };
    if n % m != 0 || n / m < 2 {
        notes.push(format!(
            "EXIF shows {m} f-numbers ({}) over {n} frames, not a repeating N × M pattern: read as a plain focus stack",
            desc()
        ));
        return None;
    }
    let n_focus = n / m;
    let first_block_distinct = |idx: &dyn Fn(usize) -> usize| {
        let mut seen = vec![false; m];
        (0..m).all(|j| !std::mem::replace(&mut seen[class[idx(j)]], true))
    };
    let interleaved = first_block_distinct(&|j| j) && (0..n).all(|i| class[i] == class[i % m]);
    if interleaved {
        return Some((m, Layout::Interleaved, class));
    }
    let blocked = first_block_distinct(&|j| j * n_focus)
        && (0..n).all(|i| class[i] == class[(i / n_focus) * n_focus]);
    if blocked {
        return Some((m, Layout::Blocked, class));
    }
    notes.push(format!(
        "EXIF shows {m} f-numbers ({}) over {n} frames in no repeating order: read as a plain focus stack",
        desc()
    ));
    None
}

/// Reads `focus_distance.txt`: one number per line, in file order.
fn read_sidecar_numbers(path: &Path) -> Result<Option<Vec<f64>>, IoError> {
    let text = match fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(IoError::io(path, e)),
    };
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let v: f64 = line.parse().map_err(|_| {
            IoError::manifest(path, format!("line {}: {line:?} is not a number", i + 1))
        })?;
        out.push(v);
    }
    Ok(Some(out))
}

/// Opens a folder that has no `bracket.json`: the grid comes from the image files, their
/// EXIF, their names and side files. Each step below writes what it guessed to
/// `assumptions`, in the order the steps run, so a reader of the stack sees the reasoning.
fn open_fallback(dir: &Path) -> Result<Stack, IoError> {
    let mut assumptions = vec![format!(
        "no {MANIFEST_NAME}: the grid comes from the folder's image files, their EXIF and names"
    )];
    let files = list_fallback_frames(dir, &mut assumptions)?;
    let exifs = read_all_exif(&files.paths, &mut assumptions);
    let fnums: Vec<Option<f64>> = exifs
        .iter()
        .map(|e| e.as_ref().and_then(|e| e.f_number))
        .collect();
    let (n_focus, n_apertures, mut cell) = fallback_layout(&fnums, &mut assumptions);
    let distances = fallback_distances(dir, &files.names, &exifs, &mut assumptions)?;
    note_focal_length_txt(dir, &mut assumptions);
    let (step_dist, ordered) = order_focus_steps(distances, n_focus, &mut cell, &mut assumptions);
    if !ordered {
        order_by_breathing(&files, &fnums, n_focus, &mut cell, &mut assumptions);
    }
    let f_numbers = aperture_f_numbers(&cell, &fnums, n_apertures);
    let (focal_length_mm, sensor_width_mm) = lens_from_exif(&exifs, &mut assumptions);
    note_orientation(&exifs, &mut assumptions);
    let frames = fallback_frames(&files, &cell, step_dist.as_deref(), &fnums, &exifs);
    let (n_focus, n_apertures, grid) = build_grid(dir, &frames)?;
    Ok(Stack {
        dir: dir.to_path_buf(),
        width: files.size.0,
        height: files.size.1,
        n_focus,
        n_apertures,
        frames,
        grid,
        focal_length_mm,
        sensor_width_mm,
        ground_truth: None,
        focus_distances_m: step_dist,
        f_numbers,
        assumptions,
        origin: StackOrigin::Fallback,
        damaged: Default::default(),
    })
}

/// The image files of a fallback stack, in file order (natural sort of the names).
struct FallbackFiles {
    names: Vec<String>,
    /// `dir` joined with each name.
    paths: Vec<PathBuf>,
    /// (width, height) shared by every frame.
    size: (usize, usize),
}

/// Lists the folder's image files and checks there are at least two, all of one size.
/// Sizes come from the headers only: cheap, and a wrong file fails before anything else.
fn list_fallback_frames(dir: &Path, notes: &mut Vec<String>) -> Result<FallbackFiles, IoError> {
    let names = list_images(dir, notes)?;
    if names.is_empty() {
        return Err(IoError::stack(
            dir,
            format!(
                "no {MANIFEST_NAME} and no image files (jpg, jpeg, png, tif, tiff) in the folder"
            ),
        ));
    }
    if names.len() < 2 {
        return Err(IoError::stack(
            dir,
            format!(
                "only one frame ({}): depth from focus needs at least 2 focus steps",
                names[0]
            ),
        ));
    }
    let paths: Vec<PathBuf> = names.iter().map(|n| dir.join(n)).collect();
    let size = read_dimensions(&paths[0])?;
    for (n, p) in names.iter().zip(&paths).skip(1) {
        let s = read_dimensions(p)?;
        if s != size {
            return Err(IoError::stack(
                dir,
                format!(
                    "frames of mixed sizes: {} is {}×{} but {n} is {}×{}",
                    names[0], size.0, size.1, s.0, s.1
                ),
            ));
        }
    }
    Ok(FallbackFiles { names, paths, size })
}

/// Every frame's EXIF (None where unreadable), noting how many frames have none.
fn read_all_exif(paths: &[PathBuf], notes: &mut Vec<String>) -> Vec<Option<ExifInfo>> {
    let exifs: Vec<Option<ExifInfo>> = paths.iter().map(|p| read_exif(p)).collect();
    let with_exif = exifs.iter().filter(|e| e.is_some()).count();
    if with_exif < paths.len() {
        notes.push(format!(
            "{} of {} frames have no readable EXIF",
            paths.len() - with_exif,
            paths.len()
        ));
    }
    exifs
}

/// The grid layout from the file-order f-numbers: (N focus steps, M apertures, the
/// (focus_index, aperture_index) of each frame). A dual bracketing when the f-numbers
/// repeat in a pattern ([`detect_apertures`]), otherwise a plain focus stack in file order.
fn fallback_layout(
    fnums: &[Option<f64>],
    notes: &mut Vec<String>,
) -> (usize, usize, Vec<(usize, usize)>) {
    let n = fnums.len();
    match detect_apertures(fnums, notes) {
        Some((m, layout, class)) => {
            let nf = n / m;
            let cells = (0..n)
                .map(|i| match layout {
                    Layout::Interleaved => (i / m, class[i]),
                    Layout::Blocked => (i % nf, class[i]),
                })
                .collect();
            notes.push(format!(
                    "dual bracketing from EXIF f-numbers: {nf} focus steps × {m} apertures, {} in file order; aperture_index 0 = smallest f-number",
                    match layout {
                        Layout::Interleaved => "all apertures of one focus step after another",
                        Layout::Blocked => "all focus steps of one aperture after another",
                    }
                ));
            (nf, m, cells)
        }
        None => {
            notes.push(format!(
                    "plain focus stack: {n} focus steps, one aperture, focus_index = file order (natural sort of the names)"
                ));
            (n, 1, (0..n).map(|i| (i, 0)).collect())
        }
    }
}

/// Per-frame focus values found by [`fallback_distances`].
struct FrameDistances {
    /// Focus distance of each frame, metres, when one source covers every frame.
    metres: Option<Vec<f64>>,
    /// Values of `focus_distance.txt` in an unknown unit: they still give the order the
    /// steps were shot in.
    order_only: Option<Vec<f64>>,
}

/// Focus distance per frame, from the most explicit source that covers every frame:
/// `focus_distance.txt`, then the file names, then EXIF.
fn fallback_distances(
    dir: &Path,
    names: &[String],
    exifs: &[Option<ExifInfo>],
    notes: &mut Vec<String>,
) -> Result<FrameDistances, IoError> {
    let n = names.len();
    let mut frame_dist: Option<Vec<f64>> = None;
    let mut order_only: Option<Vec<f64>> = None;
    let sidecar_path = dir.join("focus_distance.txt");
    if let Some(vals) = read_sidecar_numbers(&sidecar_path)? {
        let plausible = vals
            .iter()
            .all(|&v| v.is_finite() && v >= PLAUSIBLE_M.0 && v <= PLAUSIBLE_M.1);
        let (lo, hi) = vals
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &x| {
                (l.min(x), h.max(x))
            });
        if vals.len() != n {
            notes.push(format!(
                "focus_distance.txt has {} values for {n} frames: not used",
                vals.len()
            ));
        } else if !plausible {
            notes.push(format!(
                "focus_distance.txt values ({lo} .. {hi}) are not plausible as metres (a focus position or another unit?): not used as focus distances, only for the order of the focus steps"
            ));
            order_only = Some(vals);
        } else {
            notes.push(
                "focus distances read from focus_distance.txt as metres, one line per frame in file order"
                    .into(),
            );
            frame_dist = Some(vals);
        }
    }
    if frame_dist.is_none() {
        let from_names: Option<Vec<f64>> = names.iter().map(|n| metres_from_name(n)).collect();
        if let Some(v) = from_names {
            notes
                .push("focus distances read from the file names (…_<metres>.ext) as metres".into());
            frame_dist = Some(v);
        }
    }
    if frame_dist.is_none() {
        let from_exif: Option<Vec<f64>> = exifs
            .iter()
            .map(|e| e.as_ref().and_then(|e| e.focus_distance_m()))
            .collect();
        if let Some(v) = from_exif {
            let src = exifs
                .iter()
                .flatten()
                .find_map(|e| e.focus_distance_source())
                .unwrap_or("EXIF");
            notes.push(format!("focus distances from {src}"));
            frame_dist = Some(v);
        }
    }
    Ok(FrameDistances {
        metres: frame_dist,
        order_only,
    })
}

/// `focal_length.txt` states no unit, so it is never used; says so when it is there.
fn note_focal_length_txt(dir: &Path, notes: &mut Vec<String>) {
    if let Some(path) = Some(dir.join("focal_length.txt")).filter(|p| p.exists()) {
        let shown = fs::read_to_string(&path)
            .map(|t| t.trim().chars().take(40).collect::<String>())
            .unwrap_or_default();
        notes.push(format!(
            "focal_length.txt ({shown:?}) has no stated unit: not used"
        ));
    }
}

/// Per focus step, the mean of a per-frame value when the step's frames agree.
fn per_step(values: &[f64], cell: &[(usize, usize)], n_focus: usize) -> Option<Vec<f64>> {
    let mut per: Vec<Vec<f64>> = vec![Vec::new(); n_focus];
    for (i, &(k, _)) in cell.iter().enumerate() {
        per[k].push(values[i]);
    }
    per.iter().map(|v| mean_if_agree(v)).collect()
}

/// Per-step focus distances (the frames of one step must agree), and the focus order:
/// when the distances (or the unit-less side file) decrease in file order, `cell`'s focus
/// indices are reversed so that focus_index 0 is the nearest. Returns the distances of the
/// steps in focus_index order, and whether the distances or the side file said the order.
fn order_focus_steps(
    distances: FrameDistances,
    n_focus: usize,
    cell: &mut [(usize, usize)],
    notes: &mut Vec<String>,
) -> (Option<Vec<f64>>, bool) {
    let mut step_dist: Option<Vec<f64>> = None;
    if let Some(fd) = &distances.metres {
        match per_step(fd, cell, n_focus) {
            Some(m) => step_dist = Some(m),
            None => notes.push(
                "focus distances differ between the apertures of a focus step: not used".into(),
            ),
        }
    }
    // The order of the side file's values (unit unknown), per focus step.
    let step_order: Option<Vec<f64>> = distances
        .order_only
        .and_then(|v| per_step(&v, cell, n_focus));
    let reverse = |cell: &mut [(usize, usize)]| {
        for c in cell.iter_mut() {
            c.0 = n_focus - 1 - c.0;
        }
    };
    if let (None, Some(d)) = (&step_dist, &step_order) {
        if d.windows(2).all(|w| w[0] > w[1]) {
            notes.push(
                "focus_distance.txt decreases in file order (shot far → near): focus order reversed so that focus_index 0 is the nearest"
                    .into(),
            );
            reverse(cell);
        } else if d.windows(2).all(|w| w[0] < w[1]) {
            notes.push(
                "focus_distance.txt increases in file order (shot near → far): file order kept"
                    .into(),
            );
        } else {
            notes.push("focus_distance.txt is not monotonic in file order: file order kept".into());
        }
    } else if let Some(d) = &step_dist {
        if d.windows(2).all(|w| w[0] > w[1]) {
            notes.push(
                "focus distances decrease in file order: focus order reversed so that focus_index 0 is the nearest"
                    .into(),
            );
            reverse(cell);
            step_dist = Some(d.iter().rev().copied().collect());
        } else if !d.windows(2).all(|w| w[0] < w[1]) {
            notes.push(format!(
                "focus distances are not monotonic in file order ({d:?}): file order kept"
            ));
        }
    }
    let ordered = step_dist.is_some() || step_order.is_some();
    (step_dist, ordered)
}

/// Least relative change of the image scale between the first and the last focus step that
/// tells the direction of the focus breathing (the default 18 mm lens's bracket: 7 %; the
/// real stacks: 2 to 16 %; the registration resolves about 1e-4 of scale at this width).
const BREATHING_MIN: f64 = 0.01;

/// Widest frame the breathing is measured on: halved down to it.
const BREATHING_WIDTH: usize = 320;

/// The focus order of a stack whose focus distances are unknown, from its focus breathing:
/// a lens that focuses by moving away from the sensor (most lenses for stills, phone and
/// camera modules, the real stacks here) magnifies the image at near focus, so a stack
/// whose image grows from the first file to the last was shot far → near and is reversed
/// (`cell`'s focus indices), one whose image shrinks is kept. The scale is registered
/// first → middle → last step (one frame each, the narrowest aperture, halved to
/// [`BREATHING_WIDTH`]) and trusted only when both halves agree in direction and each
/// changes it by more than half of [`BREATHING_MIN`]; otherwise, or when a frame does not
/// decode, the file order is kept. Says what it found in `notes`.
fn order_by_breathing(
    files: &FallbackFiles,
    fnums: &[Option<f64>],
    n_focus: usize,
    cell: &mut [(usize, usize)],
    notes: &mut Vec<String>,
) {
    const UNKNOWN: &str = "focus distances unknown and no focus breathing to tell the order by: the first file is assumed to be the nearest focus step (if the stack was shot far → near, the focus index is reversed)";
    let scales = (n_focus >= 3)
        .then(|| breathing_scales(files, fnums, n_focus, cell))
        .flatten();
    let Some((first_half, second_half)) = scales else {
        notes.push(UNKNOWN.into());
        return;
    };
    let total = first_half * second_half;
    let half_min = BREATHING_MIN / 2.0;
    let percent = (total - 1.0) * 100.0;
    if (total - 1.0).abs() < BREATHING_MIN
        || (first_half - 1.0).abs() < half_min
        || (second_half - 1.0).abs() < half_min
        || (first_half > 1.0) != (second_half > 1.0)
    {
        notes.push(format!(
            "{UNKNOWN}; the image scale changes by {percent:+.1} % from the first file to the last, {:+.1} % and {:+.1} % in each half",
            (first_half - 1.0) * 100.0,
            (second_half - 1.0) * 100.0
        ));
    } else if total > 1.0 {
        for c in cell.iter_mut() {
            c.0 = n_focus - 1 - c.0;
        }
        notes.push(format!(
            "focus distances unknown: the image grows {percent:.1} % from the first file to the last (focus breathing: near focus magnifies), so the stack was shot far → near: focus order reversed so that focus_index 0 is the nearest"
        ));
    } else {
        notes.push(format!(
            "focus distances unknown: the image shrinks {:.1} % from the first file to the last (focus breathing: near focus magnifies), so the stack was shot near → far: file order kept",
            -percent
        ));
    }
}

/// The image scale from the first focus step to the middle one and from the middle to the
/// last ([`order_by_breathing`]); `None` where a frame does not decode.
fn breathing_scales(
    files: &FallbackFiles,
    fnums: &[Option<f64>],
    n_focus: usize,
    cell: &[(usize, usize)],
) -> Option<(f64, f64)> {
    use dualbracket_core::{downscale, estimate_similarity, AlignParams, Similarity};
    // Per step, the file of its narrowest aperture (the sharpest over the bracket).
    let narrowest = |k: usize| {
        (0..cell.len())
            .filter(|&i| cell[i].0 == k)
            .max_by(|&i, &j| {
                let f = |i: usize| fnums[i].unwrap_or(0.0);
                f(i).total_cmp(&f(j)).then(j.cmp(&i))
            })
    };
    let levels = {
        let mut l = 0;
        while files.size.0 >> l > BREATHING_WIDTH {
            l += 1;
        }
        l
    };
    let luma = |k: usize| -> Option<dualbracket_core::Plane> {
        let path = &files.paths[narrowest(k)?];
        let decoded = crate::decode::decode_frame(path, LoadRequest::new(false)).ok()?;
        Some(downscale(&decoded.frame.luma, levels))
    };
    let (first, middle, last) = (luma(0)?, luma(n_focus / 2)?, luma(n_focus - 1)?);
    let params = AlignParams::default();
    // x_moving = S(x_reference): S's scale > 1 where the moving frame's image is larger.
    let grows = |reference: &dualbracket_core::Plane, moving| {
        estimate_similarity(reference, moving, Similarity::IDENTITY, &params).scale
    };
    Some((grows(&first, &middle), grows(&middle, &last)))
}

/// Per-aperture f-numbers, when every aperture has them and its frames agree.
fn aperture_f_numbers(
    cell: &[(usize, usize)],
    fnums: &[Option<f64>],
    n_apertures: usize,
) -> Option<Vec<f64>> {
    let mut per: Vec<Vec<f64>> = vec![Vec::new(); n_apertures];
    for (i, &(_, a)) in cell.iter().enumerate() {
        if let Some(f) = fnums[i] {
            per[a].push(f);
        }
    }
    per.iter().map(|v| mean_if_agree(v)).collect()
}

/// (focal length, sensor width) in mm from EXIF: the focal length when every frame has one
/// and they agree; the sensor width from the 35 mm-equivalent focal length.
fn lens_from_exif(
    exifs: &[Option<ExifInfo>],
    notes: &mut Vec<String>,
) -> (Option<f64>, Option<f64>) {
    let focal_length_mm = {
        let v: Option<Vec<f64>> = exifs
            .iter()
            .map(|e| e.as_ref().and_then(|e| e.focal_length_mm))
            .collect();
        v.and_then(|v| {
            let m = mean_if_agree(&v);
            if m.is_none() {
                notes.push("EXIF focal lengths differ between frames: not used".into());
            }
            m
        })
    };
    if let Some(f) = focal_length_mm {
        notes.push(format!("focal length {f:.3} mm from EXIF FocalLength"));
    }
    let sensor_width_mm = focal_length_mm.and_then(|f| {
        let f35 = exifs
            .iter()
            .flatten()
            .find_map(|e| e.focal_length_35mm)?;
        let w = 36.0 * f / f35;
        notes.push(format!(
            "sensor width ≈ {w:.2} mm from the 35 mm-equivalent focal length ({f35} mm; 36 mm reference width, approximate for non-3:2 sensors)"
        ));
        Some(w)
    });
    (focal_length_mm, sensor_width_mm)
}

/// Frames are used as stored: says so when EXIF asks for a rotation.
fn note_orientation(exifs: &[Option<ExifInfo>], notes: &mut Vec<String>) {
    let orientations: Vec<u32> = exifs
        .iter()
        .flatten()
        .filter_map(|e| e.orientation)
        .filter(|&o| o != 1)
        .collect();
    if let Some(o) = orientations.first() {
        notes.push(format!(
            "EXIF orientation {o} is not applied: frames are used as stored"
        ));
    }
}

/// The stack's frames in file order, each with its grid cell and what EXIF says about it.
fn fallback_frames(
    files: &FallbackFiles,
    cell: &[(usize, usize)],
    step_dist: Option<&[f64]>,
    fnums: &[Option<f64>],
    exifs: &[Option<ExifInfo>],
) -> Vec<StackFrame> {
    (0..files.names.len())
        .map(|i| {
            let e = exifs[i].as_ref();
            StackFrame {
                path: files.paths[i].clone(),
                entry: FrameEntry {
                    file: files.names[i].clone(),
                    focus_index: cell[i].0,
                    aperture_index: cell[i].1,
                    focus_distance_m: step_dist.map(|d| d[cell[i].0]),
                    f_number: fnums[i],
                    focal_length_mm: e.and_then(|e| e.focal_length_mm),
                    exposure_time_s: e.and_then(|e| e.exposure_time_s),
                    iso: e.and_then(|e| e.iso),
                },
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order() {
        let mut v = vec!["im_10.png", "im_2.png", "im_01.png", "IM_3.png", "a.png"];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            v,
            vec!["a.png", "im_01.png", "im_2.png", "IM_3.png", "im_10.png"]
        );
        assert_eq!(natural_cmp("x", "x"), Ordering::Equal);
        assert_eq!(natural_cmp("", "a"), Ordering::Less);
        assert_eq!(natural_cmp("é1", "é01"), Ordering::Greater);
    }

    #[test]
    fn patterns_and_metres() {
        assert_eq!(name_pattern("im_01.PNG"), "im_#.png");
        assert_eq!(name_pattern("image_1_0.35.jpg"), "image_#_#.#.jpg");
        assert_eq!(metres_from_name("image_1_0.35.jpg"), Some(0.35));
        assert_eq!(metres_from_name("im_01.png"), None);
        assert_eq!(metres_from_name("a_1e5.png"), None);
        assert_eq!(metres_from_name("a_5000.5.png"), None);
    }

    #[test]
    fn aperture_patterns() {
        let mut notes = Vec::new();
        let s = |v: &[f64]| v.iter().map(|&x| Some(x)).collect::<Vec<_>>();
        // Interleaved, apertures shot narrow → wide.
        let (m, l, c) = detect_apertures(&s(&[8.0, 4.0, 8.0, 4.0, 8.0, 4.0]), &mut notes).unwrap();
        assert_eq!((m, l), (2, Layout::Interleaved));
        assert_eq!(c, vec![1, 0, 1, 0, 1, 0]);
        let (m, l, _) = detect_apertures(&s(&[4.0, 4.0, 4.0, 8.0, 8.0, 8.0]), &mut notes).unwrap();
        assert_eq!((m, l), (2, Layout::Blocked));
        assert!(detect_apertures(&s(&[4.0, 4.0, 4.0]), &mut notes).is_none());
        assert!(detect_apertures(&s(&[4.0, 8.0, 8.0, 4.0]), &mut notes).is_none());
        assert!(detect_apertures(&s(&[4.0, 8.0, 5.6]), &mut notes).is_none());
        assert!(detect_apertures(&[Some(4.0), None], &mut notes).is_none());
        assert!(!notes.is_empty());
    }
}
