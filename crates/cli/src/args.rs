//! The command line: clap's argument structs, and their conversion into the library
//! crates' validated configurations (`DepthParams`, `SimConfig`, `CaptureArgs`).

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use dualbracket_core::{ApertureWeights, DepthParams, DualParams, Method};

#[derive(Parser)]
#[command(
    name = "dualbracket",
    version,
    about = "Depth maps from a focus x aperture bracketing (dual bracketing)"
)]
pub struct Cli {
    /// No progress bars.
    #[arg(long, short, global = true)]
    pub quiet: bool,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Compute depth from a folder of frames (with or without bracket.json).
    Depth {
        /// Folder of frames.
        stack: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        params: ParamArgs,
        /// Replace results already in the output folder (input frames are never touched).
        #[arg(long)]
        force: bool,
        /// Skip the contact sheet and report.
        #[arg(long)]
        no_sheet: bool,
        /// Refuse a stack with a frame that decodes with errors (damaged data a decoder makes
        /// a frame of all the same), instead of naming it and going on.
        #[arg(long)]
        strict: bool,
        /// Write this process's wall time, CPU time and peak memory as JSON (for benchmarks).
        #[arg(long, hide = true)]
        stats_json: Option<PathBuf>,
    },
    /// Benchmark the whole process on simulated stacks: the scaling table and the decode floor.
    Bench {
        /// Where stacks are rendered once and reused.
        #[arg(long, default_value = "dualbracket-bench")]
        dir: PathBuf,
        /// Runs per case (min/median/max are printed).
        #[arg(long, default_value_t = 3)]
        repeats: usize,
        /// Add the 24-megapixel case (slow to render the first time).
        #[arg(long)]
        full: bool,
        /// Run only the cases whose name (WxH_FOCUSxAPERTURES, e.g. 6000x4000_34x1) contains
        /// this text.
        #[arg(long)]
        only: Option<String>,
        /// Extra arguments passed to every `depth` run (e.g. --method thesis).
        #[arg(last = true)]
        depth_args: Vec<String>,
    },
    /// Simulate a desk scene, compute its depth, and write everything with a contact sheet.
    Demo {
        /// Output folder (holds stack/ and depth/).
        #[arg(long, default_value = "dualbracket-demo")]
        out: PathBuf,
        /// Scene: desk, plane, steps or fine.
        #[arg(long, default_value = "desk")]
        scene: String,
        #[command(flatten)]
        sim: SimArgs,
        #[command(flatten)]
        params: ParamArgs,
        #[arg(long)]
        force: bool,
    },
    /// Render a synthetic dual bracketing with ground truth.
    Simulate {
        /// Scene: desk, plane, steps or fine.
        scene: String,
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        sim: SimArgs,
        #[arg(long)]
        force: bool,
    },
    /// Print the metrics (docs/design.md#metrics) of OUT's maps against STACK's ground truth,
    /// as JSON; or, with --ablation, a table of both methods and their variants run on STACK.
    Eval {
        /// A simulated or light-field stack (not needed with --suite).
        stack: Option<PathBuf>,
        /// Output folder of `depth` on STACK (not needed with --ablation).
        out: Option<PathBuf>,
        /// Run the robustness suite (small, standard or full): simulated stacks over texture,
        /// noise, JPEG, breathing and aperture count, and the light field; both methods per
        /// cell, a Markdown table on stdout and the rows as JSON (--suite-json).
        #[arg(long, num_args = 0..=1, default_missing_value = "standard")]
        suite: Option<String>,
        /// With --suite: write the rows and the summary as JSON here.
        #[arg(long)]
        suite_json: Option<PathBuf>,
        /// With --suite: photographs for the photographic textures (default:
        /// ../shared/data/textures where present, else the built-in photograph-like texture).
        #[arg(long)]
        textures: Option<PathBuf>,
        /// With --suite: an HCI light-field folder (default: ../shared/data's antinous).
        #[arg(long)]
        lightfield: Option<PathBuf>,
        /// With --suite: the folder for the cells' stacks (default: a temporary folder).
        #[arg(long)]
        work: Option<PathBuf>,
        /// With --suite: keep the cells' stacks in --work.
        #[arg(long)]
        keep: bool,
        /// Ignore pixels closer than this to the image border.
        #[arg(long, default_value_t = 0)]
        border: usize,
        /// Run the thesis method with its chapter-4 experiments and the default method with
        /// each improvement taken out, and print one Markdown table (JSON with --json).
        #[arg(long)]
        ablation: bool,
        /// With --ablation: print the rows as JSON instead of Markdown.
        #[arg(long)]
        json: bool,
    },
    /// Check the simulator against reality: per stack, the flat-area noise sigma of a
    /// mid-stack frame (native and box-averaged to ~720 px wide), its share of power above
    /// 0.25 cycles/px, and the peak-to-floor ratio of the focus curves (percentiles 10/50/90);
    /// then, per statistic, whether the simulated stacks' range brackets the real ones'.
    /// Without STACK_DIR: the stacks under --data (the light field made into 15 slices) and
    /// the simulated presets (desk and plane; procedural, photo-like and photo textures;
    /// noise 0, 2, 4, 8 /255 at JPEG 95; and a fine-detail, a macro and a smooth preset),
    /// rendered into a temporary folder.
    Realism {
        /// Stack folders to measure (a folder the simulator wrote counts as simulated).
        stacks: Vec<PathBuf>,
        /// Render and measure the simulated presets as well (always without STACK_DIR).
        #[arg(long)]
        sim_presets: bool,
        /// Also write the rows and the summary as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
        /// The data folder with the real stacks and textures/.
        #[arg(long, default_value = "../shared/data")]
        data: PathBuf,
        /// Frame size of the simulated presets, WxH (9 focus steps, f/3.5).
        #[arg(long, default_value = "360x240")]
        sim_size: String,
    },
    /// Open the report page of a `depth` or `demo` output folder in the web browser.
    View {
        /// An output folder of `depth` (or `demo`), or a report.html.
        out: PathBuf,
        /// Only print the page's location, do not start a browser.
        #[arg(long)]
        print: bool,
    },
    /// Plan and shoot a dual bracketing (simulated or tethered camera; --dry-run prints the plan).
    Capture(CaptureFlags),
    /// Turn a card shot with the Magic Lantern script (ML/LOGS/DUALBRK.CSV + DCIM) into a stack.
    ImportMl(ImportMlFlags),
    /// Make a focus x aperture stack from a 4D light field (HCI layout) by shift-and-add.
    Lightfield {
        /// Light-field folder (input_Cam000.png .. input_Cam080.png, optional gt_disp_lowres.pfm).
        lf_dir: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Number of focus slices.
        #[arg(long, default_value_t = 10)]
        slices: usize,
        /// Aperture radii in views, widest first; "all" = every view.
        #[arg(long, default_value = "all,3,2,1", value_delimiter = ',')]
        radii: Vec<String>,
        /// Disparity range of the slices (default: the ground truth's range).
        #[arg(long, allow_hyphen_values = true)]
        d_min: Option<f64>,
        #[arg(long, allow_hyphen_values = true)]
        d_max: Option<f64>,
        #[command(flatten)]
        camera: LightfieldCamera,
        #[arg(long)]
        force: bool,
    },
}

/// `dualbracket lightfield`'s camera model: the refocused frames given a camera's noise,
/// exposure jitter and JPEG (`dualbracket_sim::apply_camera_to_stack`, the suite's
/// camera-like light-field cells).
#[derive(Args, Clone, Copy, Debug, Default)]
pub struct LightfieldCamera {
    /// Demosaiced sensor noise of this σ at mid-grey, in /255 (signal-dependent, as
    /// `simulate --noise`); 0: none.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub noise: f64,
    /// Per-frame exposure gain 1 + N(0, JITTER), e.g. 0.03 for 3 %.
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    pub jitter: f64,
    /// Write the frames as JPEG of this quality (1–100) rather than lossless PNG.
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=100))]
    pub jpeg: Option<u8>,
    /// Seed of the noise and the jitter.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

impl LightfieldCamera {
    /// Whether any effect is asked for.
    pub fn any(&self) -> bool {
        self.noise != 0.0 || self.jitter != 0.0 || self.jpeg.is_some()
    }
}

/// `dualbracket import-ml` flags, onto [`dualbracket_capture::ImportOptions`].
#[derive(Args, Clone)]
pub struct ImportMlFlags {
    /// The card's root folder (holding ML/LOGS/DUALBRK.CSV and DCIM/).
    pub card: PathBuf,
    /// Output stack folder; the frames are copied into it, the card is only read.
    #[arg(long)]
    pub out: PathBuf,
    /// The CSV log, when not at CARD/ML/LOGS/DUALBRK.CSV.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Which run of the log to import (0 = first; default the last).
    #[arg(long)]
    pub run: Option<usize>,
    /// Sensor width for the manifest, mm.
    #[arg(long, default_value_t = 22.3)]
    pub sensor_width: f64,
    /// Replace a stack already in --out.
    #[arg(long)]
    pub force: bool,
}

/// `dualbracket capture` flags, one-to-one onto [`dualbracket_capture::CaptureArgs`].
#[derive(Args, Clone)]
pub struct CaptureFlags {
    /// Camera: sim (the simulated camera) or gphoto2 (tethered; build with --features gphoto2).
    #[arg(long, default_value = "sim")]
    pub camera: String,
    /// Output stack folder (required unless --dry-run); rerun on it to resume.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the plan (shots, f-numbers, focus steps, duration) and shoot nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// Focus step size 1..3 (thesis module).
    #[arg(long, default_value_t = 2)]
    pub step_size: u8,
    /// Motor calls per focus step.
    #[arg(long, default_value_t = 1)]
    pub steps_per_shot: u32,
    /// Exactly N focus steps (default: until the hyperfocal distance).
    #[arg(long)]
    pub focus_steps: Option<usize>,
    /// Run to the far end stop instead of the hyperfocal distance.
    #[arg(long)]
    pub until_end_stop: bool,
    #[arg(long, default_value_t = 200)]
    pub max_focus_steps: usize,
    /// complete (10 f-numbers), half (5) or an explicit list such as 3.5,5.6,8.
    #[arg(long, default_value = "complete")]
    pub apertures: String,
    #[arg(long)]
    pub f_from: Option<f64>,
    #[arg(long)]
    pub f_to: Option<f64>,
    /// In stops (default 1/3).
    #[arg(long)]
    pub f_increment: Option<f64>,
    /// Seconds to settle after each focus move.
    #[arg(long, default_value_t = 1.0)]
    pub settle: f64,
    /// Seconds between frames.
    #[arg(long, default_value_t = 0.0)]
    pub between: f64,
    /// Leave focus where the bracket ended.
    #[arg(long)]
    pub no_return: bool,
    #[arg(long, default_value_t = 0)]
    pub resume_from: usize,
    /// Alternate the aperture order per focus step.
    #[arg(long)]
    pub serpentine: bool,
    /// Simulated scene: desk, plane or steps.
    #[arg(long, default_value = "desk")]
    pub scene: String,
    #[arg(long, default_value_t = 360)]
    pub width: usize,
    #[arg(long, default_value_t = 240)]
    pub height: usize,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Simulated lens focus-distance reports: exact, coarse or missing.
    #[arg(long, default_value = "exact")]
    pub focus_report: String,
}

impl CaptureFlags {
    pub fn to_args(&self) -> Result<dualbracket_capture::CaptureArgs> {
        Ok(dualbracket_capture::CaptureArgs {
            camera: dualbracket_capture::CameraKind::from_name(&self.camera)?,
            out: self.out.clone(),
            dry_run: self.dry_run,
            step_size: self.step_size,
            steps_per_shot: self.steps_per_shot,
            focus_steps: self.focus_steps,
            until_end_stop: self.until_end_stop,
            max_focus_steps: self.max_focus_steps,
            apertures: self.apertures.clone(),
            f_from: self.f_from,
            f_to: self.f_to,
            f_increment: self.f_increment,
            settle_s: self.settle,
            between_frames_s: self.between,
            no_return: self.no_return,
            resume_from: self.resume_from,
            serpentine: self.serpentine,
            scene: self.scene.clone(),
            width: self.width,
            height: self.height,
            seed: self.seed,
            focus_report: self.focus_report.clone(),
        })
    }
}

/// Method parameters (defaults: docs/design.md#cli).
#[derive(Args, Clone)]
pub struct ParamArgs {
    /// Depth method: dual (the default: beyond the thesis) or thesis (docs/design.md#thesis).
    #[arg(long, default_value = "dual")]
    pub method: String,
    /// Dual method: focus operator (lapm, glv, teng, sml; default: the core's).
    #[arg(long)]
    pub operator: Option<String>,
    /// Dual method: focus-measure window radius in px (default: 1/96 of the shorter side, at
    /// least 2: 5 at 720x480, 42 at 24 MP).
    #[arg(long)]
    pub radius: Option<usize>,
    /// Dual method: follow the focus curves per block of N x N pixels, each pixel taking its
    /// block's depth and source frame (default: the radius over 8, at least 1: 1 up to a
    /// radius of 15 px, 2 from 16, 3 from 24, 5 at 24 MP).
    #[arg(long)]
    pub measure_stride: Option<usize>,
    /// Gray-level-variance window (odd).
    #[arg(long, default_value_t = 3)]
    pub window: usize,
    /// Mean filter over the focus measure (odd; 1 = off).
    #[arg(long, default_value_t = 3)]
    pub mean_window: usize,
    /// Credibility threshold T, focus steps (default: 1 for thesis, 2.75 for dual).
    #[arg(long)]
    pub threshold: Option<f32>,
    /// Fidelity trade-off beta: lambda = 1/(2 beta sum W_a) for thesis, 1/(2 beta) for dual
    /// (whose fidelity is weighted per pixel by the data confidence).
    #[arg(long, default_value_t = 1.0)]
    pub beta: f32,
    /// Override lambda directly.
    #[arg(long)]
    pub lambda: Option<f32>,
    /// Aperture weights: thesis (1/a), uniform, or a comma list widest first.
    #[arg(long, default_value = "thesis")]
    pub weights: String,
    /// Chambolle time step tau.
    #[arg(long, default_value_t = 0.25)]
    pub tau: f32,
    /// TV stopping tolerance, focus steps: the largest change over the last 10 iterations
    /// (dual's weighted solver), or the normalised duality gap per pixel (Chambolle's: thesis,
    /// or dual with --tv-weights constant).
    #[arg(long, default_value_t = 1e-3)]
    pub tv_tolerance: f32,
    #[arg(long, default_value_t = 1000)]
    pub tv_max_iterations: usize,
    /// Skip the luminance normalisation.
    #[arg(long)]
    pub no_normalise: bool,
    /// Dual method: skip the registration against focus breathing.
    #[arg(long)]
    pub no_align: bool,
    /// Dual method: frames above this many megapixels are regularised (median, fill, TV) at
    /// a working resolution within it and resampled back; 0 = always at full resolution.
    #[arg(long, default_value_t = 1.5)]
    pub regularise_mp: f64,
    /// Dual method: skip the edge-aware weighted median of the measured depth (the halo
    /// removal at occluding edges).
    #[arg(long)]
    pub no_median: bool,
    /// Dual method: skip the second look at the outline of textureless regions (they are then
    /// filled from their neighbours' depth, as the thesis does).
    #[arg(long)]
    pub no_textureless_edges: bool,
    /// Dual method: skip the thin-lens bound (a pixel whose widest aperture peaks well above
    /// its narrowest is then ordinary data in the fill).
    #[arg(long)]
    pub no_thin_lens_bound: bool,
    /// Dual method: take the measured pixels' depth from the joint thin-lens fit of every
    /// aperture's peak (12 more bytes a pixel per aperture) rather than from the fused curve
    /// alone.
    #[arg(long)]
    pub joint_fit_depth: bool,
    /// Dual method: TV fidelity weights, confidence (per pixel, Chambolle–Pock) or constant
    /// (the thesis's, Chambolle's projection).
    #[arg(long, default_value = "confidence")]
    pub tv_weights: String,
}

impl ParamArgs {
    pub fn to_params(&self) -> Result<DepthParams> {
        let method = Method::from_name(&self.method)
            .with_context(|| format!("unknown --method {:?} (known: dual, thesis)", self.method))?;
        let operator = match &self.operator {
            None => DepthParams::default().dual.operator,
            Some(name) => dualbracket_core::Operator::from_name(name).with_context(|| {
                format!("unknown --operator {name:?} (known: lapm, glv, teng, sml)")
            })?,
        };
        if self.window % 2 == 0
            || self.window == 0
            || self.mean_window % 2 == 0
            || self.mean_window == 0
        {
            bail!("--window and --mean-window must be odd and positive");
        }
        let base = DepthParams::for_method(method);
        let threshold = self.threshold.unwrap_or(base.credibility_threshold);
        if self.measure_stride == Some(0) {
            bail!("--measure-stride must be at least 1");
        }
        if !(threshold > 0.0) || !(self.beta > 0.0) || !(self.tau > 0.0) {
            bail!("--threshold, --beta and --tau must be positive");
        }
        let weights = match self.weights.as_str() {
            "thesis" => ApertureWeights::Thesis,
            "uniform" => ApertureWeights::Uniform,
            list => ApertureWeights::Custom(
                list.split(',')
                    .map(|s| {
                        s.trim()
                            .parse::<f32>()
                            .with_context(|| format!("--weights: {s:?} is not a number"))
                    })
                    .collect::<Result<Vec<_>>>()?,
            ),
        };
        Ok(DepthParams {
            method,
            normalise_luminance: !self.no_normalise,
            focus: dualbracket_core::FocusMeasureParams {
                window: self.window,
                mean_window: self.mean_window,
            },
            weights,
            credibility_threshold: threshold,
            beta: self.beta,
            tv_tau: self.tau,
            tv_tolerance: self.tv_tolerance,
            tv_max_iterations: self.tv_max_iterations,
            lambda: self.lambda,
            dual: DualParams {
                operator,
                radius: self.radius,
                measure_stride: self.measure_stride,
                align: !self.no_align,
                edge_median: !self.no_median,
                region_edges: !self.no_textureless_edges,
                thin_lens_bound: !self.no_thin_lens_bound,
                joint_fit_depth: self.joint_fit_depth,
                max_regularise_mp: self.regularise_mp,
                weighted_rof: match self.tv_weights.as_str() {
                    "confidence" => true,
                    "constant" => false,
                    other => bail!("unknown --tv-weights {other:?} (known: confidence, constant)"),
                },
                ..base.dual
            },
            ..base
        })
    }
}

/// Simulator settings (defaults: Canon 600D, 18 mm, 720x480, 34 focus steps from 0.25 m, 10 f-numbers f/3.5..f/22).
#[derive(Args, Clone)]
pub struct SimArgs {
    #[arg(long, default_value_t = 720)]
    pub width: usize,
    #[arg(long, default_value_t = 480)]
    pub height: usize,
    #[arg(long, default_value_t = 34)]
    pub focus_steps: usize,
    /// Number of f-numbers from f/3.5 to f/22 (Canon 1/3 stops).
    #[arg(long, default_value_t = 10)]
    pub apertures: usize,
    /// Explicit f-numbers, widest first (overrides --apertures).
    #[arg(long, value_delimiter = ',')]
    pub f_numbers: Option<Vec<f64>>,
    /// Focus-breathing factor (0 = none, 1 = thin lens).
    #[arg(long, default_value_t = 1.0)]
    pub breathing: f64,
    /// Write lossless PNG frames instead of JPEG.
    #[arg(long)]
    pub lossless: bool,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Surface textures: procedural (the default), photolike, or a folder of photographs
    /// (*.jpg, *.png).
    #[arg(long)]
    pub textures: Option<String>,
    /// Camera noise preset: demosaiced Bayer noise of this σ at mid-grey (in /255), exposure
    /// jitter 0.03, JPEG frames of --jpeg (default: 2 for `demo`; for `simulate`, omitted
    /// keeps the simulator's plain default effects).
    #[arg(long)]
    pub noise: Option<f64>,
    /// JPEG quality of the camera preset's frames (default 95; --lossless for PNG).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=100))]
    pub jpeg: Option<u8>,
}

impl SimArgs {
    /// The simulator's configuration; `camera_like`: without --noise, a camera's noise (the
    /// demosaiced σ 2/255 preset, JPEG 95) rather than the simulator's plain per-pixel noise.
    /// Textures stay procedural unless --textures says otherwise: the photo-like family is
    /// smoother than most photographs (no edges inside a surface), and photographs cannot ship.
    pub fn to_config(&self, scene: &str, camera_like: bool) -> Result<dualbracket_sim::SimConfig> {
        let kind = dualbracket_sim::SceneKind::from_name(scene).with_context(|| {
            format!("unknown scene {scene:?} (known: desk, plane, steps, fine)")
        })?;
        let mut c = dualbracket_sim::SimConfig::default();
        c.scene = kind;
        c.camera.width = self.width;
        c.camera.height = self.height;
        c.bracket.n_focus = self.focus_steps;
        c.bracket.f_numbers = match &self.f_numbers {
            Some(list) => list.clone(),
            None => dualbracket_sim::canon_f_numbers(self.apertures),
        };
        if let Some(t) = &self.textures {
            c.textures = dualbracket_sim::TextureFamily::from_arg(t);
        }
        let noise = self.noise.or(camera_like.then_some(2.0));
        match noise {
            Some(sigma) => {
                anyhow::ensure!(
                    sigma.is_finite() && sigma >= 0.0,
                    "--noise must be a non-negative number"
                );
                let jpeg = (!self.lossless).then_some(self.jpeg.unwrap_or(95));
                c.effects = dualbracket_sim::EffectsConfig::camera(sigma, jpeg);
            }
            None => {
                anyhow::ensure!(
                    self.jpeg.is_none(),
                    "--jpeg needs --noise (the camera preset)"
                );
                c.effects.lossless = self.lossless;
            }
        }
        c.effects.breathing_factor = self.breathing;
        c.seed = self.seed;
        c.validate()?;
        Ok(c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::CommandFactory;
    use dualbracket_core::{DUAL_THRESHOLD, THESIS_THRESHOLD};

    #[derive(Parser)]
    struct Params {
        #[command(flatten)]
        params: ParamArgs,
    }

    /// `--threshold`'s help names the defaults by value (clap's help cannot be built from a
    /// float constant), so it must follow the core's constants.
    #[test]
    fn threshold_help_names_the_core_defaults() {
        let command = Params::command();
        let help = command
            .get_arguments()
            .find(|a| a.get_id() == "threshold")
            .and_then(|a| a.get_help())
            .expect("--threshold has a help text")
            .to_string();
        for (value, method) in [(THESIS_THRESHOLD, "thesis"), (DUAL_THRESHOLD, "dual")] {
            let named = format!("{value} for {method}");
            assert!(help.contains(&named), "{help:?} should say {named:?}");
        }
    }
}
