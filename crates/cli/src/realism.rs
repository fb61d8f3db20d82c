//! `dualbracket realism`: the simulator checked against reality. For real stacks and for
//! simulated stacks rendered on the fly it measures, side by side,
//!
//! * the noise σ in flat areas of a mid-stack frame (focus step n/2, widest aperture):
//!   Immerkær's estimator over the flattest blocks of its luma
//!   ([`dualbracket_sim::stats::flat_noise_sigma`]), in 8-bit code units (/255), at the
//!   frame's native size and after box-averaging it by an integer factor to about
//!   [`TARGET_WIDTH`] px wide (the size of the dual bracketings the project is tuned for);
//! * the share of that [`TARGET_WIDTH`]-px luma's power above
//!   [`HIGH_FREQ_CUTOFF`] cycles/px ([`dualbracket_sim::stats::high_frequency_share`]);
//! * the peak-to-floor ratio of the focus curves: on every [`GRID_STRIDE`]-th pixel (both
//!   axes) of the [`TARGET_WIDTH`]-px lumas of the widest aperture's frames, one fixed
//!   focus measure ([`PEAK_OPERATOR`], the squared modified Laplacian, whose peaks are the
//!   sharpest: a statistic of the stacks, not of the depth method's default; window radius
//!   [`auto_radius`]) over all focus steps, its maximum over k divided by its minimum; the
//!   10th, 50th and 90th percentiles over the pixels. Pixels whose minimum is zero (an
//!   exactly flat window at some step: noise-free renders) have no finite ratio and are left
//!   out; their number is reported.
//!
//! It then prints, per statistic, the range over the real stacks and over the simulated
//! ones, and whether the simulated range brackets the real one; and the same for the real
//! stacks that came from a camera (not the third-party renders: [`RENDERED_STACKS`] and
//! stacks with ground truth, such as those made from a light field).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use dualbracket_core::{auto_radius, focus_measure, LoadRequest, Luma, Operator, Plane};
use dualbracket_io::Stack;
use dualbracket_sim::stats::{flat_noise_sigma, high_frequency_share, HIGH_FREQ_CUTOFF};
use rayon::prelude::*;
use serde::Serialize;

/// The focus measure of the peak-to-floor statistic (fixed, so that the table does not move
/// with the depth method's default operator).
pub const PEAK_OPERATOR: Operator = Operator::ModifiedLaplacian;

/// The width the statistics are compared at: frames are box-averaged by the integer factor
/// that brings them closest to it (never enlarged).
pub const TARGET_WIDTH: usize = 720;
/// Every this many pixels (both axes) a focus curve is sampled.
pub const GRID_STRIDE: usize = 4;
/// The real stacks under the data folder, when no stack is named.
pub const REAL_STACKS: [&str; 4] = [
    "focus-stack-pcb",
    "phone-balls-unaligned",
    "pixel5-metric",
    "vdff-sim256",
];
/// Real stacks that are third-party renders rather than photographs (by folder name).
pub const RENDERED_STACKS: [&str; 1] = ["vdff-sim256"];
/// The HCI light field under the data folder, turned into a stack of this many slices.
pub const LIGHT_FIELD: &str = "hci-antinous-lightfield";
pub const LIGHT_FIELD_SLICES: usize = 15;
/// The simulated presets' grid: scenes × texture families × noise σ at mid-grey (/255), at
/// JPEG quality [`SIM_JPEG`], [`SIM_FOCUS_STEPS`] focus steps at f/3.5, of the size
/// [`Options::sim_size`]. σ = 8 is a phone at high ISO: the only grid noise level whose
/// reading on the smooth (photo-like, photo) textures passes the phone stack's 1.49.
pub const SIM_SCENES: [&str; 2] = ["desk", "plane"];
pub const SIM_NOISE: [f64; 4] = [0.0, 2.0, 4.0, 8.0];
pub const SIM_JPEG: u8 = 95;
pub const SIM_FOCUS_STEPS: usize = 9;

/// A simulated preset outside the grid, of a fixed size (not [`Options::sim_size`]), for a
/// corner of the camera stacks' range that the grid does not reach.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExtraPreset {
    /// What it is for (shown in its name).
    pub label: &'static str,
    pub scene: &'static str,
    /// "procedural" or "photolike".
    pub textures: &'static str,
    /// Camera noise σ at mid-grey (/255), as in the grid.
    pub sigma: f64,
    /// JPEG quality; `None`: lossless PNG frames.
    pub jpeg: Option<u8>,
    /// Frame size, px.
    pub width: usize,
    pub height: usize,
    /// Width of the full-field frame (the 600D's whole sensor) that this frame is the centre
    /// crop of, px: the pixel pitch is that of a frame this wide, so blur and texture are as
    /// many pixels as there. Equal to `width`: the whole field of view, like the grid.
    pub full_width: usize,
    pub focus_steps: usize,
}

/// The presets outside the grid:
///
/// * **fine detail**: the plane with procedural textures over the whole field of view at
///   120 × 80, where their pixel-scale grain and fibres carry about 12 % of the power above
///   0.25 cycles/px (the grid's frames at 360 × 240 at most 4 %; the Pixel 5's carpet 9.7 %);
/// * **macro**: the desk with procedural textures, noise-free and lossless, 360 × 240 from
///   the centre of a 2160-px frame: 3× the blur per dioptre in pixels of a 720-px frame (as a
///   lens of √3 × the focal length would give), so that the focus curves rise as far above
///   their floor as a macro stack's;
/// * **smooth**: the plane with photo-like textures, noise-free and lossless, the same crop:
///   smoother flat areas than any JPEG preset (the floor of 8-bit quantisation).
pub const SIM_EXTRA: [ExtraPreset; 3] = [
    ExtraPreset {
        label: "fine detail",
        scene: "plane",
        textures: "procedural",
        sigma: 0.0,
        jpeg: Some(SIM_JPEG),
        width: 120,
        height: 80,
        full_width: 120,
        focus_steps: SIM_FOCUS_STEPS,
    },
    ExtraPreset {
        label: "macro",
        scene: "desk",
        textures: "procedural",
        sigma: 0.0,
        jpeg: None,
        width: 360,
        height: 240,
        full_width: 2160,
        focus_steps: SIM_FOCUS_STEPS,
    },
    ExtraPreset {
        label: "smooth",
        scene: "plane",
        textures: "photolike",
        sigma: 0.0,
        jpeg: None,
        width: 360,
        height: 240,
        full_width: 2160,
        focus_steps: SIM_FOCUS_STEPS,
    },
];

impl ExtraPreset {
    /// The row's name: scene, textures, noise, encoding, crop and label.
    pub fn name(&self) -> String {
        let enc = match self.jpeg {
            Some(q) => format!("q{q}"),
            None => "png".into(),
        };
        let crop = if self.full_width != self.width {
            format!(", centre of {} px", self.full_width)
        } else {
            String::new()
        };
        format!(
            "sim {} {} σ{} {enc}{crop} ({})",
            self.scene, self.textures, self.sigma, self.label
        )
    }

    /// Its simulator configuration.
    pub fn config(&self) -> Result<dualbracket_sim::SimConfig> {
        use dualbracket_sim::{EffectsConfig, SceneKind, SimConfig, TextureFamily};
        anyhow::ensure!(
            matches!(self.textures, "procedural" | "photolike"),
            "preset {}: textures {:?} (procedural or photolike)",
            self.label,
            self.textures
        );
        anyhow::ensure!(
            self.full_width >= self.width,
            "preset {}: a crop wider than its frame",
            self.label
        );
        let mut c = SimConfig::small(self.width, self.height, self.focus_steps, 1);
        c.scene = SceneKind::from_name(self.scene)?;
        c.textures = TextureFamily::from_arg(self.textures);
        c.effects = EffectsConfig::camera(self.sigma, self.jpeg);
        c.camera.sensor_width_mm *= self.width as f64 / self.full_width as f64;
        c.validate()?;
        Ok(c)
    }
}

/// One stack's statistics.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// The folder's name, or the preset's.
    pub name: String,
    /// "real" or "sim" (a folder the simulator wrote counts as simulated).
    pub kind: String,
    /// A real stack from a camera (not a render of any kind).
    pub camera: bool,
    pub dir: PathBuf,
    pub width: usize,
    pub height: usize,
    pub n_focus: usize,
    pub n_apertures: usize,
    /// The focus step of the frame the image statistics are measured on (widest aperture).
    pub stats_focus_index: usize,
    /// Luma noise σ in flat areas at native size, /255.
    pub noise_sigma_native: f64,
    /// The box-averaging factor and the size it gives.
    pub factor: usize,
    pub width_reduced: usize,
    pub height_reduced: usize,
    /// Luma noise σ in flat areas at the reduced size, /255.
    pub noise_sigma: f64,
    /// Share of the reduced luma's power above [`HIGH_FREQ_CUTOFF`] cycles/px.
    pub high_freq_share: f64,
    /// Percentiles 10, 50, 90 of the focus curves' max / min over the grid pixels.
    pub peak_to_floor_p10: f64,
    pub peak_to_floor_median: f64,
    pub peak_to_floor_p90: f64,
    /// Grid pixels with a finite ratio, and those left out (minimum zero).
    pub curve_pixels: usize,
    pub curve_pixels_left_out: usize,
}

/// Per statistic: the real and the simulated range, and whether the second holds the first.
#[derive(Clone, Debug, Serialize)]
pub struct Bracket {
    pub statistic: String,
    pub real: Option<(f64, f64)>,
    pub sim: Option<(f64, f64)>,
    /// None when either side has no stack.
    pub brackets: Option<bool>,
    /// The same for the real stacks from a camera.
    pub cameras: Option<(f64, f64)>,
    pub brackets_cameras: Option<bool>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub rows: Vec<Row>,
    pub brackets: Vec<Bracket>,
    /// What was skipped, and why.
    pub notes: Vec<String>,
}

/// What to measure.
pub struct Options {
    /// Stack folders named on the command line (empty: the real stacks under `data`).
    pub stacks: Vec<PathBuf>,
    /// Render and measure the simulated presets too (always when `stacks` is empty).
    pub sim_presets: bool,
    /// The project's data folder (../shared/data).
    pub data: PathBuf,
    /// Size of the frames of the simulated presets' grid ([`SIM_EXTRA`] keep their own).
    pub sim_size: (usize, usize),
    pub quiet: bool,
}

/// Measures every stack of `opts` (temporary stacks in a temp folder, removed after).
pub fn realism(opts: &Options) -> Result<Report> {
    let tmp = tempfile::tempdir().context("a temporary folder for the stacks")?;
    let mut notes = Vec::new();
    let mut todo: Vec<(String, PathBuf)> = Vec::new();
    if opts.stacks.is_empty() {
        if opts.data.is_dir() {
            for name in REAL_STACKS {
                let dir = opts.data.join(name);
                if dir.is_dir() {
                    todo.push((name.to_string(), dir));
                } else {
                    notes.push(format!("{}: absent, skipped", dir.display()));
                }
            }
            let lf = opts.data.join(LIGHT_FIELD);
            if lf.is_dir() {
                let out = tmp.path().join(LIGHT_FIELD);
                if !opts.quiet {
                    eprintln!(
                        "realism: {} -> a {LIGHT_FIELD_SLICES}-slice stack",
                        lf.display()
                    );
                }
                let lf_opts = dualbracket_io::LightFieldOptions {
                    n_slices: LIGHT_FIELD_SLICES,
                    ..Default::default()
                };
                dualbracket_io::lightfield_to_stack(&lf, &out, &lf_opts)
                    .with_context(|| format!("{}: light field to stack", lf.display()))?;
                todo.push((format!("{LIGHT_FIELD} ({LIGHT_FIELD_SLICES} slices)"), out));
            } else {
                notes.push(format!("{}: absent, skipped", lf.display()));
            }
        } else {
            notes.push(format!(
                "{}: no data folder, the real stacks are skipped",
                opts.data.display()
            ));
        }
    } else {
        for dir in &opts.stacks {
            let name = dir
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_else(|| dir.display().to_string());
            todo.push((name, dir.clone()));
        }
    }
    if opts.sim_presets || opts.stacks.is_empty() {
        let presets = render_presets(
            tmp.path(),
            &opts.data,
            opts.sim_size,
            &mut notes,
            opts.quiet,
        )?;
        todo.extend(presets);
    }
    let mut rows = Vec::new();
    for (name, dir) in &todo {
        if !opts.quiet {
            eprintln!("realism: measuring {name}");
        }
        rows.push(
            measure_stack(name, dir)
                .with_context(|| format!("{}: measuring the stack", dir.display()))?,
        );
    }
    let brackets = bracket_all(&rows);
    Ok(Report {
        rows,
        brackets,
        notes,
    })
}

/// Renders the simulated presets into `root`: the grid (scenes × texture families × noise
/// levels at `width`×`height`), then [`SIM_EXTRA`].
fn render_presets(
    root: &Path,
    data: &Path,
    (width, height): (usize, usize),
    notes: &mut Vec<String>,
    quiet: bool,
) -> Result<Vec<(String, PathBuf)>> {
    use dualbracket_sim::{EffectsConfig, SceneKind, SimConfig, TextureFamily};
    let mut textures = vec![
        ("procedural", TextureFamily::Procedural),
        ("photolike", TextureFamily::PhotoLike),
    ];
    let photos = data.join("textures");
    if dualbracket_sim::texture::photo_files(&photos).is_ok() {
        textures.push(("photo", TextureFamily::Photo { dir: photos }));
    } else {
        notes.push(format!(
            "{}: no photographs, the photo-textured presets are skipped",
            photos.display()
        ));
    }
    let mut todo: Vec<(String, String, SimConfig)> = Vec::new();
    for scene in SIM_SCENES {
        for (tex_name, tex) in &textures {
            for sigma in SIM_NOISE {
                let mut config = SimConfig::small(width, height, SIM_FOCUS_STEPS, 1);
                config.scene = SceneKind::from_name(scene)?;
                config.textures = tex.clone();
                config.effects = EffectsConfig::camera(sigma, Some(SIM_JPEG));
                todo.push((
                    format!("sim {scene} {tex_name} σ{sigma} q{SIM_JPEG}"),
                    format!("sim-{scene}-{tex_name}-{sigma}"),
                    config,
                ));
            }
        }
    }
    for (i, extra) in SIM_EXTRA.iter().enumerate() {
        todo.push((extra.name(), format!("sim-extra-{i}"), extra.config()?));
    }
    let mut out = Vec::new();
    let mut prepared: Option<dualbracket_sim::PreparedScene> = None;
    for (name, dir_name, config) in todo {
        let dir = root.join(dir_name);
        if !quiet {
            eprintln!("realism: rendering {name}");
        }
        // The scene is traced once for presets that differ only in their noise and
        // encoding: the preparation depends on the effects only through the breathing and
        // the exposure jitter, so the frames are those `write_stack` would write.
        match prepared.as_mut() {
            Some(p) if same_but_noise(&p.config, &config) => p.config.effects = config.effects,
            _ => {
                prepared = Some(
                    dualbracket_sim::PreparedScene::new(&config)
                        .with_context(|| format!("preparing {name}"))?,
                )
            }
        }
        let p = prepared.as_ref().expect("prepared above");
        dualbracket_sim::write_prepared(&dir, p, None)
            .with_context(|| format!("{}: rendering {name}", dir.display()))?;
        out.push((name, dir));
    }
    Ok(out)
}

/// Whether `a` and `b` differ at most in their noise levels and frame encoding.
fn same_but_noise(a: &dualbracket_sim::SimConfig, b: &dualbracket_sim::SimConfig) -> bool {
    let mut b = b.clone();
    b.effects.read_noise = a.effects.read_noise;
    b.effects.shot_noise = a.effects.shot_noise;
    b.effects.jpeg_quality = a.effects.jpeg_quality;
    b.effects.lossless = a.effects.lossless;
    *a == b
}

/// The statistics of the stack in `dir`.
pub fn measure_stack(name: &str, dir: &Path) -> Result<Row> {
    let stack = Stack::open(dir)?;
    let simulated = stack
        .ground_truth
        .as_ref()
        .is_some_and(|g| g.magnification.is_some());
    let rendered = stack.ground_truth.is_some()
        || dir
            .file_name()
            .and_then(|n| n.to_str())
            .is_some_and(|n| RENDERED_STACKS.contains(&n));
    let (w, h) = (stack.width, stack.height);
    let factor = reduction_factor(w);
    let (wr, hr) = (w / factor, h / factor);
    anyhow::ensure!(
        wr >= 8 && hr >= 8,
        "frames of {w}x{h} are too small to measure"
    );
    let op = PEAK_OPERATOR;
    let radius = auto_radius(wr, hr);
    let mid = stack.n_focus / 2;
    let grid: Vec<usize> = (0..hr)
        .step_by(GRID_STRIDE)
        .flat_map(|y| (0..wr).step_by(GRID_STRIDE).map(move |x| y * wr + x))
        .collect();

    // Each focus step of the widest aperture: its grid measures; the mid step also its
    // image statistics.
    struct Step {
        measures: Vec<f32>,
        image: Option<(f64, f64, f64)>,
    }
    let steps: Vec<Step> = (0..stack.n_focus)
        .into_par_iter()
        .map(|k| -> Result<Step> {
            let full = stack
                .load_frame(k, 0, LoadRequest::new(false))?
                .luma
                .into_plane();
            let reduced = box_reduce(&full, factor);
            let image = (k == mid).then(|| {
                let native = flat_noise_sigma(&to_codes(&full), w, h);
                let r = to_codes(&reduced);
                let sigma = flat_noise_sigma(&r, wr, hr);
                let share = high_frequency_share(&r, wr, hr, HIGH_FREQ_CUTOFF);
                (native, sigma, share)
            });
            drop(full);
            let m = focus_measure(&Luma::Plane(reduced), op, radius);
            Ok(Step {
                measures: grid.iter().map(|&i| m.data[i]).collect(),
                image,
            })
        })
        .collect::<Result<_>>()?;
    let (noise_sigma_native, noise_sigma, high_freq_share) = steps
        .iter()
        .find_map(|s| s.image)
        .expect("the mid step is measured");
    let mut ratios = Vec::with_capacity(grid.len());
    let mut left_out = 0;
    for p in 0..grid.len() {
        let (lo, hi) = steps.iter().fold((f32::INFINITY, 0f32), |(lo, hi), s| {
            (lo.min(s.measures[p]), hi.max(s.measures[p]))
        });
        if lo > 0.0 && lo.is_finite() && hi.is_finite() {
            ratios.push(hi as f64 / lo as f64);
        } else {
            left_out += 1;
        }
    }
    ratios.sort_by(f64::total_cmp);
    Ok(Row {
        name: name.to_string(),
        kind: if simulated { "sim" } else { "real" }.into(),
        camera: !simulated && !rendered,
        dir: dir.to_path_buf(),
        width: w,
        height: h,
        n_focus: stack.n_focus,
        n_apertures: stack.n_apertures,
        stats_focus_index: mid,
        noise_sigma_native,
        factor,
        width_reduced: wr,
        height_reduced: hr,
        noise_sigma,
        high_freq_share,
        peak_to_floor_p10: percentile(&ratios, 0.1),
        peak_to_floor_median: percentile(&ratios, 0.5),
        peak_to_floor_p90: percentile(&ratios, 0.9),
        curve_pixels: ratios.len(),
        curve_pixels_left_out: left_out,
    })
}

/// The integer box factor that brings `width` closest to [`TARGET_WIDTH`], at least 1.
pub fn reduction_factor(width: usize) -> usize {
    ((width as f64 / TARGET_WIDTH as f64).round() as usize).max(1)
}

/// The mean of each `f`×`f` block (the remainder rows and columns dropped).
pub fn box_reduce(p: &Plane, f: usize) -> Plane {
    if f <= 1 {
        return p.clone();
    }
    let (w, h) = (p.width / f, p.height / f);
    let mut out = vec![0f32; w * h];
    let norm = 1.0 / (f * f) as f64;
    out.par_chunks_mut(w.max(1))
        .enumerate()
        .for_each(|(oy, row)| {
            let mut acc = vec![0f64; w];
            for dy in 0..f {
                let src = &p.data[(oy * f + dy) * p.width..][..w * f];
                for (a, block) in acc.iter_mut().zip(src.chunks_exact(f)) {
                    *a += block.iter().map(|&v| v as f64).sum::<f64>();
                }
            }
            for (o, a) in row.iter_mut().zip(&acc) {
                *o = (a * norm) as f32;
            }
        });
    Plane::from_vec(w, h, out)
}

/// A [0, 1] luma plane in 8-bit code units.
fn to_codes(p: &Plane) -> Vec<f64> {
    p.data.iter().map(|&v| v as f64 * 255.0).collect()
}

/// The `q`-quantile of sorted `v` (linear between ranks); NaN when empty.
pub fn percentile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (v.len() - 1) as f64;
    let (i, t) = (pos.floor() as usize, pos.fract());
    if i + 1 < v.len() {
        v[i] + t * (v[i + 1] - v[i])
    } else {
        v[i]
    }
}

/// One statistic of a row.
type Statistic = fn(&Row) -> f64;

/// The statistics the summary compares, by name.
fn statistics() -> [(&'static str, Statistic); 6] {
    [
        ("noise σ native (/255)", |r| r.noise_sigma_native),
        ("noise σ @720 (/255)", |r| r.noise_sigma),
        ("HF share @720", |r| r.high_freq_share),
        ("peak/floor p10", |r| r.peak_to_floor_p10),
        ("peak/floor median", |r| r.peak_to_floor_median),
        ("peak/floor p90", |r| r.peak_to_floor_p90),
    ]
}

fn range(rows: &[Row], keep: impl Fn(&Row) -> bool, f: Statistic) -> Option<(f64, f64)> {
    rows.iter()
        .filter(|r| keep(r))
        .map(f)
        .filter(|v| v.is_finite())
        .fold(None, |acc, v| match acc {
            None => Some((v, v)),
            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
        })
}

fn bracket_all(rows: &[Row]) -> Vec<Bracket> {
    statistics()
        .into_iter()
        .map(|(name, f)| {
            let real = range(rows, |r| r.kind == "real", f);
            let cameras = range(rows, |r| r.camera, f);
            let sim = range(rows, |r| r.kind == "sim", f);
            let holds = |real: Option<(f64, f64)>| match (real, sim) {
                (Some(r), Some(s)) => Some(s.0 <= r.0 && s.1 >= r.1),
                _ => None,
            };
            Bracket {
                statistic: name.into(),
                real,
                sim,
                brackets: holds(real),
                cameras,
                brackets_cameras: holds(cameras),
            }
        })
        .collect()
}

/// The report as a Markdown table and the summary lines.
pub fn render_text(report: &Report) -> String {
    let mut s = String::new();
    s.push_str(
        "| stack | kind | size | N x M | σ native | σ @720 | @720 size | HF share @720 | \
         peak/floor p10 | median | p90 |\n",
    );
    s.push_str("|---|---|---|---|---|---|---|---|---|---|---|\n");
    for r in &report.rows {
        let left = if r.curve_pixels_left_out > 0 {
            format!(
                " ({} of {} px left out)",
                r.curve_pixels_left_out,
                r.curve_pixels + r.curve_pixels_left_out
            )
        } else {
            String::new()
        };
        s.push_str(&format!(
            "| {} | {} | {}x{} | {} x {} | {} | {} | {}x{} | {} | {} | {} | {}{} |\n",
            r.name,
            match (r.kind.as_str(), r.camera) {
                ("real", true) => "real (camera)",
                ("real", false) => "real (render)",
                (k, _) => k,
            },
            r.width,
            r.height,
            r.n_focus,
            r.n_apertures,
            sig(r.noise_sigma_native),
            sig(r.noise_sigma),
            r.width_reduced,
            r.height_reduced,
            sig(r.high_freq_share),
            sig(r.peak_to_floor_p10),
            sig(r.peak_to_floor_median),
            sig(r.peak_to_floor_p90),
            left
        ));
    }
    s.push('\n');
    let fmt = |r: Option<(f64, f64)>| match r {
        Some((lo, hi)) => format!("{} .. {}", sig(lo), sig(hi)),
        None => "-".into(),
    };
    let yes_no = |b: Option<bool>| match b {
        Some(true) => "yes",
        Some(false) => "no",
        None => "n/a",
    };
    for b in &report.brackets {
        s.push_str(&format!(
            "{}: real {}, sim {}: brackets: {}; cameras only {}: brackets: {}\n",
            b.statistic,
            fmt(b.real),
            fmt(b.sim),
            yes_no(b.brackets),
            fmt(b.cameras),
            yes_no(b.brackets_cameras),
        ));
    }
    if report.brackets.iter().any(|b| b.brackets.is_none()) {
        s.push_str("(n/a: a comparison needs real and simulated stacks)\n");
    }
    s
}

/// Three significant digits (no decimals from 100 up; "0" for zero, "-" if not finite).
fn sig(v: f64) -> String {
    if !v.is_finite() {
        return "-".into();
    }
    if v == 0.0 {
        return "0".into();
    }
    let decimals = (2 - v.abs().log10().floor() as i32).clamp(0, 9) as usize;
    format!("{v:.decimals$}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_reduce_averages_blocks() {
        let p = Plane::from_vec(5, 4, (0..20).map(|v| v as f32).collect());
        let r = box_reduce(&p, 2);
        assert_eq!((r.width, r.height), (2, 2));
        assert_eq!(r.data, vec![3.0, 5.0, 13.0, 15.0]);
    }

    #[test]
    fn reduction_factors_bring_widths_near_720() {
        assert_eq!(reduction_factor(256), 1);
        assert_eq!(reduction_factor(720), 1);
        assert_eq!(reduction_factor(1280), 2);
        assert_eq!(reduction_factor(2048), 3);
        assert_eq!(reduction_factor(4080), 6);
    }

    #[test]
    fn numbers_keep_three_significant_digits() {
        assert_eq!(sig(512.46), "512");
        assert_eq!(sig(34.44), "34.4");
        assert_eq!(sig(3.127), "3.13");
        assert_eq!(sig(0.0970), "0.0970");
        assert_eq!(sig(0.0000312), "0.0000312");
        assert_eq!(sig(0.0), "0");
    }

    #[test]
    fn extra_presets_are_valid_and_named_apart() {
        let mut names: Vec<String> = SIM_EXTRA.iter().map(|e| e.name()).collect();
        for e in &SIM_EXTRA {
            let c = e.config().unwrap();
            assert_eq!((c.camera.width, c.camera.height), (e.width, e.height));
            // The pixel pitch of a full-field frame `full_width` wide.
            let pitch = c.camera.pixel_pitch_m();
            let full =
                dualbracket_sim::CameraConfig::default().sensor_width_m() / e.full_width as f64;
            assert!((pitch / full - 1.0).abs() < 1e-12, "{}", e.label);
        }
        assert_eq!(
            SIM_EXTRA[1].name(),
            "sim desk procedural σ0 png, centre of 2160 px (macro)"
        );
        names.sort();
        names.dedup();
        assert_eq!(names.len(), SIM_EXTRA.len());
    }

    #[test]
    fn percentiles_interpolate() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(percentile(&v, 0.5), 3.0);
        assert!((percentile(&v, 0.1) - 1.4).abs() < 1e-12);
        assert!(percentile(&[], 0.5).is_nan());
    }
}
