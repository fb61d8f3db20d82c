//! `dualbracket`: depth maps from a camera's focus × aperture bracketing.
//!
//! A thin binary over the library crates: arguments → a validated configuration → calls.
//! `main` prints the error chain once and returns a non-zero exit code.

mod ablation;
mod bench;
mod damaged;
mod eval;
mod outputs;
mod progress;
mod realism;
mod suite;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use dualbracket_core::fusion::ApertureWeights;
use dualbracket_core::image::RgbImage;
use dualbracket_core::source::FrameSource;
use dualbracket_core::{estimate_depth, DepthParams, DepthResult, Method};
use dualbracket_io::Stack;
use dualbracket_report::{contact_sheet, SheetInput};

use progress::Bars;

#[derive(Parser)]
#[command(
    name = "dualbracket",
    version,
    about = "Depth maps from a focus x aperture bracketing (dual bracketing)"
)]
struct Cli {
    /// No progress bars.
    #[arg(long, short, global = true)]
    quiet: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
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
    /// Print DESIGN.md §6 metrics of OUT's maps against STACK's ground truth, as JSON; or,
    /// with --ablation, a table of both methods and their variants run on STACK.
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
        #[arg(long)]
        force: bool,
    },
}

/// `dualbracket import-ml` flags, onto [`dualbracket_capture::ImportOptions`].
#[derive(Args, Clone)]
struct ImportMlFlags {
    /// The card's root folder (holding ML/LOGS/DUALBRK.CSV and DCIM/).
    card: PathBuf,
    /// Output stack folder; the frames are copied into it, the card is only read.
    #[arg(long)]
    out: PathBuf,
    /// The CSV log, when not at CARD/ML/LOGS/DUALBRK.CSV.
    #[arg(long)]
    csv: Option<PathBuf>,
    /// Which run of the log to import (0 = first; default the last).
    #[arg(long)]
    run: Option<usize>,
    /// Sensor width for the manifest, mm.
    #[arg(long, default_value_t = 22.3)]
    sensor_width: f64,
    /// Replace a stack already in --out.
    #[arg(long)]
    force: bool,
}

impl ImportMlFlags {
    fn run(&self, quiet: bool) -> Result<()> {
        let opts = dualbracket_capture::ImportOptions {
            csv: self.csv.clone(),
            run: self.run,
            force: self.force,
            sensor_width_mm: Some(self.sensor_width),
        };
        let r = dualbracket_capture::import_ml_card(&self.card, &self.out, &opts)?;
        if !quiet {
            for n in &r.notes {
                eprintln!("note: {n}");
            }
        }
        println!(
            "{}: {} focus steps x {} f-numbers = {} frames (run {} of {})",
            self.out.display(),
            r.n_focus,
            r.n_apertures,
            r.manifest.frames.len(),
            r.run,
            r.runs
        );
        Ok(())
    }
}

/// `dualbracket capture` flags, one-to-one onto [`dualbracket_capture::CaptureArgs`].
#[derive(Args, Clone)]
struct CaptureFlags {
    /// Camera: sim (the simulated camera) or gphoto2 (tethered; build with --features gphoto2).
    #[arg(long, default_value = "sim")]
    camera: String,
    /// Output stack folder (required unless --dry-run); rerun on it to resume.
    #[arg(long)]
    out: Option<PathBuf>,
    /// Print the plan (shots, f-numbers, focus steps, duration) and shoot nothing.
    #[arg(long)]
    dry_run: bool,
    /// Focus step size 1..3 (thesis module).
    #[arg(long, default_value_t = 2)]
    step_size: u8,
    /// Motor calls per focus step.
    #[arg(long, default_value_t = 1)]
    steps_per_shot: u32,
    /// Exactly N focus steps (default: until the hyperfocal distance).
    #[arg(long)]
    focus_steps: Option<usize>,
    /// Run to the far end stop instead of the hyperfocal distance.
    #[arg(long)]
    until_end_stop: bool,
    #[arg(long, default_value_t = 200)]
    max_focus_steps: usize,
    /// complete (10 f-numbers), half (5) or an explicit list such as 3.5,5.6,8.
    #[arg(long, default_value = "complete")]
    apertures: String,
    #[arg(long)]
    f_from: Option<f64>,
    #[arg(long)]
    f_to: Option<f64>,
    /// In stops (default 1/3).
    #[arg(long)]
    f_increment: Option<f64>,
    /// Seconds to settle after each focus move.
    #[arg(long, default_value_t = 1.0)]
    settle: f64,
    /// Seconds between frames.
    #[arg(long, default_value_t = 0.0)]
    between: f64,
    /// Leave focus where the bracket ended.
    #[arg(long)]
    no_return: bool,
    #[arg(long, default_value_t = 0)]
    resume_from: usize,
    /// Alternate the aperture order per focus step.
    #[arg(long)]
    serpentine: bool,
    /// Simulated scene: desk, plane or steps.
    #[arg(long, default_value = "desk")]
    scene: String,
    #[arg(long, default_value_t = 360)]
    width: usize,
    #[arg(long, default_value_t = 240)]
    height: usize,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Simulated lens focus-distance reports: exact, coarse or missing.
    #[arg(long, default_value = "exact")]
    focus_report: String,
}

impl CaptureFlags {
    fn to_args(&self) -> Result<dualbracket_capture::CaptureArgs> {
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

/// Method parameters (DESIGN.md §2 defaults).
#[derive(Args, Clone)]
struct ParamArgs {
    /// Depth method: dual (the default: beyond the thesis) or thesis (DESIGN.md §2 exactly).
    #[arg(long, default_value = "dual")]
    method: String,
    /// Dual method: focus operator (lapm, glv, teng, sml; default: the core's).
    #[arg(long)]
    operator: Option<String>,
    /// Dual method: focus-measure window radius in px (default: scales with the frame size).
    #[arg(long)]
    radius: Option<usize>,
    /// Dual method: follow the focus curves per block of N x N pixels, each pixel taking its
    /// block's depth and source frame (default: 1 up to a radius of 15 px, 2 from 16, 3 from
    /// 24, so 3 at 24 MP).
    #[arg(long)]
    measure_stride: Option<usize>,
    /// Gray-level-variance window (odd).
    #[arg(long, default_value_t = 3)]
    window: usize,
    /// Mean filter over the focus measure (odd; 1 = off).
    #[arg(long, default_value_t = 3)]
    mean_window: usize,
    /// Credibility threshold T, focus steps (default: 1 for thesis, 2 for dual).
    #[arg(long)]
    threshold: Option<f32>,
    /// Fidelity trade-off beta (lambda = 1/(2 beta sum W_a)).
    #[arg(long, default_value_t = 1.0)]
    beta: f32,
    /// Override lambda directly.
    #[arg(long)]
    lambda: Option<f32>,
    /// Aperture weights: thesis (1/a), uniform, or a comma list widest first.
    #[arg(long, default_value = "thesis")]
    weights: String,
    /// Chambolle time step tau.
    #[arg(long, default_value_t = 0.25)]
    tau: f32,
    /// TV stopping tolerance: normalised duality gap, focus steps per pixel.
    #[arg(long, default_value_t = 1e-3)]
    tv_tolerance: f32,
    #[arg(long, default_value_t = 1000)]
    tv_max_iterations: usize,
    /// Skip the luminance normalisation.
    #[arg(long)]
    no_normalise: bool,
    /// Dual method: skip the registration against focus breathing.
    #[arg(long)]
    no_align: bool,
    /// Dual method: frames above this many megapixels are regularised (median, fill, TV) at
    /// a working resolution within it and resampled back; 0 = always at full resolution.
    #[arg(long, default_value_t = 1.5)]
    regularise_mp: f64,
    /// Dual method: skip the edge-aware weighted median of the measured depth (the halo
    /// removal at occluding edges).
    #[arg(long)]
    no_median: bool,
    /// Dual method: skip the second look at the outline of textureless regions (they are then
    /// filled from their neighbours' depth, as the thesis does).
    #[arg(long)]
    no_textureless_edges: bool,
    /// Dual method: TV fidelity weights, confidence (per pixel, Chambolle–Pock) or constant
    /// (the thesis's, Chambolle's projection).
    #[arg(long, default_value = "confidence")]
    tv_weights: String,
}

impl ParamArgs {
    fn to_params(&self) -> Result<DepthParams> {
        let method = Method::from_name(&self.method)
            .with_context(|| format!("unknown --method {:?} (known: dual, thesis)", self.method))?;
        let operator = match &self.operator {
            None => DepthParams::default().operator,
            Some(name) => {
                dualbracket_core::focus_measure::Operator::from_name(name).with_context(|| {
                    format!("unknown --operator {name:?} (known: lapm, glv, teng, sml)")
                })?
            }
        };
        if self.window % 2 == 0
            || self.window == 0
            || self.mean_window % 2 == 0
            || self.mean_window == 0
        {
            bail!("--window and --mean-window must be odd and positive");
        }
        let base = match method {
            Method::Thesis => DepthParams::thesis(),
            Method::Dual => DepthParams::default(),
        };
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
            focus: dualbracket_core::focus_measure::FocusMeasureParams {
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
            operator,
            radius: self.radius,
            measure_stride: self.measure_stride,
            align: !self.no_align,
            edge_median: !self.no_median,
            region_edges: !self.no_textureless_edges,
            max_regularise_mp: self.regularise_mp,
            weighted_rof: match self.tv_weights.as_str() {
                "confidence" => true,
                "constant" => false,
                other => bail!("unknown --tv-weights {other:?} (known: confidence, constant)"),
            },
            ..DepthParams::default()
        })
    }
}

/// Simulator settings (defaults: Canon 600D, 18 mm, 720x480, 34 focus steps from 0.25 m, 10 f-numbers f/3.5..f/22).
#[derive(Args, Clone)]
struct SimArgs {
    #[arg(long, default_value_t = 720)]
    width: usize,
    #[arg(long, default_value_t = 480)]
    height: usize,
    #[arg(long, default_value_t = 34)]
    focus_steps: usize,
    /// Number of f-numbers from f/3.5 to f/22 (Canon 1/3 stops).
    #[arg(long, default_value_t = 10)]
    apertures: usize,
    /// Explicit f-numbers, widest first (overrides --apertures).
    #[arg(long, value_delimiter = ',')]
    f_numbers: Option<Vec<f64>>,
    /// Focus-breathing factor (0 = none, 1 = thin lens).
    #[arg(long, default_value_t = 1.0)]
    breathing: f64,
    /// Write lossless PNG frames instead of JPEG.
    #[arg(long)]
    lossless: bool,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Surface textures: procedural (the default), photolike, or a folder of photographs
    /// (*.jpg, *.png).
    #[arg(long)]
    textures: Option<String>,
    /// Camera noise preset: demosaiced Bayer noise of this σ at mid-grey (in /255), exposure
    /// jitter 0.03, JPEG frames of --jpeg (default: 2 for `demo`; for `simulate`, omitted
    /// keeps the simulator's plain default effects).
    #[arg(long)]
    noise: Option<f64>,
    /// JPEG quality of the camera preset's frames (default 95; --lossless for PNG).
    #[arg(long, value_parser = clap::value_parser!(u8).range(1..=100))]
    jpeg: Option<u8>,
}

impl SimArgs {
    /// The simulator's configuration; `camera_like`: without --noise, a camera's noise (the
    /// demosaiced σ 2/255 preset, JPEG 95) rather than the simulator's plain per-pixel noise.
    /// Textures stay procedural unless --textures says otherwise: the photo-like family is
    /// smoother than most photographs (no edges inside a surface), and photographs cannot ship.
    fn to_config(&self, scene: &str, camera_like: bool) -> Result<dualbracket_sim::SimConfig> {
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

/// Keeps freed frame-sized buffers in the heap for the next frame (glibc only).
///
/// glibc serves blocks above its mmap threshold (128 KiB at start, adapting up to 32 MiB) with
/// fresh mappings and returns them on free, so every frame's planes (1.4 MB each at 720×480,
/// 96 MB at 24 MP) were page-faulted and zeroed anew, under the process's mm lock: 7 % of
/// system time and ~1 s of wall time on the 340-frame bench. Raising both thresholds lets a
/// freed plane serve the next frame's allocation.
fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets allocator parameters; called before any other thread exists.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 16 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 128 << 20);
    }
}

fn main() -> ExitCode {
    tune_allocator();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            if e.chain().any(|c| {
                c.downcast_ref::<std::io::Error>()
                    .is_some_and(|io| io.kind() == std::io::ErrorKind::BrokenPipe)
            }) {
                return ExitCode::SUCCESS;
            }
            eprintln!("dualbracket: error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    let bars = Bars::new(cli.quiet);
    match cli.command {
        Command::Depth {
            stack,
            out,
            params,
            force,
            no_sheet,
            strict,
            stats_json,
        } => {
            let t0 = Instant::now();
            let params = params.to_params()?;
            let summary = depth_command(
                &stack,
                &out,
                &params,
                (force, strict),
                !no_sheet,
                &bars,
                cli.quiet,
            )?;
            if let Some(path) = stats_json {
                let (cpu_s, peak_rss_kb) = bench::self_stats();
                let v = serde_json::json!({
                    "wall_s": t0.elapsed().as_secs_f64(),
                    "cpu_s": cpu_s,
                    "peak_rss_kb": peak_rss_kb
                });
                dualbracket_io::write::write_bytes(&path, v.to_string().as_bytes())?;
            }
            if !cli.quiet {
                for l in summary {
                    eprintln!("{l}");
                }
            }
            Ok(())
        }
        Command::Simulate {
            scene,
            out,
            sim,
            force,
        } => {
            let config = sim.to_config(&scene, false)?;
            simulate(&out, &config, force, &bars)?;
            if !cli.quiet {
                eprintln!(
                    "wrote {} frames and ground truth to {}",
                    config.bracket.n_focus * config.bracket.f_numbers.len(),
                    out.display()
                );
            }
            Ok(())
        }
        Command::Bench {
            dir,
            repeats,
            full,
            only,
            depth_args,
        } => bench::bench(
            &dir,
            &bench::default_cases(full)
                .into_iter()
                .filter(|c| only.as_ref().is_none_or(|o| c.name().contains(o.as_str())))
                .collect::<Vec<_>>(),
            repeats.max(1),
            &depth_args,
        ),
        Command::ImportMl(flags) => flags.run(cli.quiet),
        Command::Capture(flags) => {
            let outcome = dualbracket_capture::run_capture_command(&flags.to_args()?)?;
            print!("{}", outcome.text);
            Ok(())
        }
        Command::View { out, print } => view(&out, print),
        Command::Realism {
            stacks,
            sim_presets,
            json,
            data,
            sim_size,
        } => {
            let sim_size = sim_size
                .split_once(['x', 'X'])
                .and_then(|(w, h)| Some((w.trim().parse().ok()?, h.trim().parse().ok()?)))
                .with_context(|| format!("--sim-size {sim_size:?}: give WxH, e.g. 360x240"))?;
            let report = realism::realism(&realism::Options {
                stacks,
                sim_presets,
                data,
                sim_size,
                quiet: cli.quiet,
            })?;
            for n in &report.notes {
                eprintln!("note: {n}");
            }
            print!("{}", realism::render_text(&report));
            if let Some(path) = json {
                let text = serde_json::to_string_pretty(&report)?;
                dualbracket_io::write::write_bytes(&path, text.as_bytes())?;
            }
            Ok(())
        }
        Command::Eval {
            stack,
            out,
            border,
            ablation,
            json,
            suite,
            suite_json,
            textures,
            lightfield,
            work,
            keep,
        } => {
            if let Some(size) = suite {
                let size = suite::SuiteSize::from_name(&size)?;
                let data = suite::SuiteData::discover(textures, lightfield);
                let tmp;
                let work = match work {
                    Some(w) => w,
                    None => {
                        tmp = tempfile::tempdir()?;
                        tmp.path().to_path_buf()
                    }
                };
                println!("{}", suite::HEADER);
                let report = suite::run_suite(size, &data, &work, keep, 1, |r| {
                    println!("{}", suite::markdown_row(r))
                })?;
                println!("\n{}", suite::markdown_summary(&report.summary));
                if let Some(p) = suite_json {
                    dualbracket_io::write::write_json(&p, &report)?;
                }
                return Ok(());
            }
            let Some(stack) = stack else {
                bail!("eval needs a STACK folder (or --suite)");
            };
            if ablation {
                if !cli.quiet {
                    eprintln!("{}", ablation::HEADER);
                }
                let rows = ablation::ablation(&stack, border, cli.quiet)?;
                if json {
                    println!("{}", serde_json::to_string_pretty(&rows)?);
                } else {
                    println!("{}", ablation::HEADER);
                    for r in &rows {
                        println!("{}", ablation::markdown_row(r));
                    }
                }
                return Ok(());
            }
            let Some(out) = out else {
                bail!("eval needs the output folder of `depth` (or --ablation)");
            };
            let e = eval::evaluate(&stack, &out, border)?;
            println!("{}", serde_json::to_string_pretty(&e)?);
            Ok(())
        }
        Command::Demo {
            out,
            scene,
            sim,
            params,
            force,
        } => demo(
            &out,
            &scene,
            &sim,
            &params.to_params()?,
            force,
            &bars,
            cli.quiet,
        ),
        Command::Lightfield {
            lf_dir,
            out,
            slices,
            radii,
            d_min,
            d_max,
            force,
        } => {
            let radii = radii
                .iter()
                .map(|r| {
                    if r.eq_ignore_ascii_case("all") {
                        Ok(f64::INFINITY)
                    } else {
                        r.parse::<f64>().with_context(|| {
                            format!("--radii: {r:?} is neither a number nor \"all\"")
                        })
                    }
                })
                .collect::<Result<Vec<f64>>>()?;
            refuse_existing_stack(&out, force)?;
            let disparity_range = match (d_min, d_max) {
                (Some(lo), Some(hi)) => Some((lo, hi)),
                (None, None) => None,
                _ => bail!("give both --d-min and --d-max, or neither"),
            };
            let opts = dualbracket_io::lightfield::LightFieldOptions {
                n_slices: slices,
                disparity_range,
                aperture_radii: radii,
                ..Default::default()
            };
            dualbracket_io::lightfield::lightfield_to_stack(&lf_dir, &out, &opts)?;
            if !cli.quiet {
                eprintln!(
                    "wrote a {slices}-slice light-field stack to {}",
                    out.display()
                );
            }
            Ok(())
        }
    }
}

/// A stack folder is only written into when it has no manifest yet, or with --force.
fn refuse_existing_stack(out: &Path, force: bool) -> Result<()> {
    if out.join("bracket.json").exists() && !force {
        bail!(
            "{}: already holds a stack (bracket.json); pass --force to replace it",
            out.display()
        );
    }
    Ok(())
}

fn simulate(
    out: &Path,
    config: &dualbracket_sim::SimConfig,
    force: bool,
    bars: &Bars,
) -> Result<()> {
    refuse_existing_stack(out, force)?;
    let total = (config.bracket.n_focus * config.bracket.f_numbers.len()) as u64;
    let bar = bars.simple("simulating", total);
    let tick = |done: usize, _total: usize| {
        if let Some(b) = &bar {
            b.set_position(done as u64);
        }
    };
    dualbracket_sim::write_stack(out, config, Some(&tick))?;
    if let Some(b) = bar {
        b.finish();
    }
    Ok(())
}

/// Runs the pipeline on a stack folder and writes every output; returns summary lines.
/// `(force, strict)`: replace earlier results; refuse frames that decode with errors.
fn depth_command(
    stack_dir: &Path,
    out: &Path,
    params: &DepthParams,
    (force, strict): (bool, bool),
    sheet: bool,
    bars: &Bars,
    quiet: bool,
) -> Result<Vec<String>> {
    let t0 = Instant::now();
    let stack = Stack::open(stack_dir)?;
    if !quiet {
        eprintln!(
            "{}: {} focus steps x {} apertures, {}x{}",
            stack_dir.display(),
            stack.n_focus,
            stack.n_apertures,
            stack.width,
            stack.height
        );
        for a in &stack.assumptions {
            eprintln!("  assumed: {a}");
        }
    }
    let inputs: Vec<PathBuf> = stack.frames.iter().map(|f| f.path.clone()).collect();
    outputs::prepare_out_dir(out, force, &inputs)?;
    // The sampled focus curves are the report's (its pixel inspector): without it, none.
    let unreported;
    let params = if sheet {
        params
    } else {
        unreported = DepthParams {
            inspect_samples: 0,
            ..params.clone()
        };
        &unreported
    };
    // Every file into a staging folder, moved to its name once all are written; those final
    // before the run ends are written meanwhile.
    let staging = outputs::Staging::new(out)?;
    let intrinsics = intrinsics_of(&stack);
    let mut damage = None;
    let (result, notes, depth_s, outputs_s) = std::thread::scope(|scope| -> Result<_> {
        let early = outputs::EarlyOutputs {
            inner: bars,
            scope,
            dir: staging.dir(),
            started: Default::default(),
        };
        let t_depth = Instant::now();
        let result = estimate_depth(&stack, params, &early)?;
        // Frames that decoded with errors: named, or (--strict) the run refused before an
        // earlier run's outputs are touched.
        damage = damaged::frames_with_errors(&stack, strict)?;
        let depth_s = t_depth.elapsed().as_secs_f64();
        let t_out = Instant::now();
        // An earlier run's outputs (with --force) are removed while the last ones are written.
        let removing = force.then(|| scope.spawn(|| staging.remove_earlier()));
        let early_files = early.finish()?;
        let (_, notes) =
            outputs::write_depth_outputs(staging.dir(), &result, intrinsics, &early_files)?;
        if let Some(h) = removing {
            h.join().unwrap_or_else(|p| std::panic::resume_unwind(p))?;
        }
        Ok((result, notes, depth_s, t_out.elapsed().as_secs_f64()))
    })?;
    staging.commit()?;
    let mut summary = summarise(&result, depth_s, outputs_s, t0.elapsed().as_secs_f64());
    summary.insert(0, format!("stack: {}", stack_dir.display()));
    if let Some(line) = damage {
        summary.insert(1, line);
    }
    summary.extend(notes);
    if sheet {
        let image = sheet_for(&stack, &result, params)?;
        let ctx = report_context(&stack, params, &summary);
        outputs::write_sheet_and_report(out, &result, Some(&image), ctx)?;
    }
    summary.push(format!("outputs in {}", out.display()));
    Ok(summary)
}

/// `dualbracket view`: finds the report page and hands it to the browser ($BROWSER, else the
/// desktop's opener); prints its location either way.
fn view(out: &Path, print_only: bool) -> Result<()> {
    let candidates = [
        out.to_path_buf(),
        out.join(outputs::REPORT),
        out.join("depth").join(outputs::REPORT),
    ];
    let page = candidates
        .iter()
        .find(|p| p.is_file())
        .with_context(|| {
            format!(
                "{}: no {} here (it is written by `dualbracket depth` unless --no-sheet, and by `dualbracket demo`)",
                out.display(),
                outputs::REPORT
            )
        })?
        .canonicalize()
        .with_context(|| format!("{}", out.display()))?;
    let url = format!("file://{}", page.display());
    println!("{url}");
    if print_only {
        return Ok(());
    }
    let mut openers: Vec<(String, Vec<String>)> = Vec::new();
    if let Ok(b) = std::env::var("BROWSER") {
        if !b.trim().is_empty() {
            openers.push((b, vec![]));
        }
    }
    if cfg!(target_os = "macos") {
        openers.push(("open".into(), vec![]));
    } else if cfg!(windows) {
        openers.push(("cmd".into(), vec!["/C".into(), "start".into(), "".into()]));
    } else {
        openers.push(("xdg-open".into(), vec![]));
    }
    for (prog, args) in openers {
        let started = std::process::Command::new(&prog)
            .args(&args)
            .arg(&url)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn();
        if started.is_ok() {
            return Ok(());
        }
    }
    eprintln!("no browser found to start (set $BROWSER); open the address above");
    Ok(())
}

/// Pinhole intrinsics from the stack's focal length and sensor width, when both are known.
fn intrinsics_of(stack: &Stack) -> Option<dualbracket_io::Intrinsics> {
    dualbracket_io::Intrinsics::from_focal_length(
        stack.focal_length_mm? * 1e-3,
        stack.sensor_width_mm.map(|w| w * 1e-3),
        stack.width,
        stack.height,
    )
}

/// What the report page needs from the stack beyond the result.
fn report_context<'a>(
    stack: &'a Stack,
    params: &DepthParams,
    summary: &[String],
) -> dualbracket_report::ReportContext<'a> {
    let (n, m) = (stack.n_focus, stack.n_apertures);
    let frame_names = (0..n * m)
        .map(|id| stack.frame_name(id / m, id % m).unwrap_or_default())
        .collect();
    let intrinsics = intrinsics_of(stack).map(|k| [k.fx, k.fy, k.cx, k.cy]);
    dualbracket_report::ReportContext {
        title: format!("dualbracket: {}", stack.dir.display()),
        summary: summary.to_vec(),
        method: match params.method {
            Method::Thesis => "thesis".into(),
            Method::Dual => "dual".into(),
        },
        focus_distances_m: stack.focus_distances_m.as_deref(),
        f_numbers: stack.f_numbers.as_deref(),
        frame_names,
        intrinsics,
        credibility_threshold: params.credibility_threshold,
        sheet_png: None,
    }
}

/// The summary of a run: `depth_s` in the pipeline, `outputs_s` writing the files, `wall_s`
/// in all so far.
fn summarise(r: &DepthResult, depth_s: f64, outputs_s: f64, wall_s: f64) -> Vec<String> {
    let share =
        r.unreliable.iter().filter(|&&u| u).count() as f64 / r.unreliable.len().max(1) as f64;
    let mut l = vec![
        format!(
            "{} focus steps x {} apertures, {}x{} px",
            r.n_focus, r.n_apertures, r.width, r.height
        ),
        format!("unreliable (inpainted): {:.1}% of pixels", 100.0 * share),
    ];
    if let Some(e) = &r.edges {
        l.push(format!(
            "textureless edges: {} px measured again from {} frames, {} kept as their region's \
             own edge, {} measured px handed to the fill",
            e.band, e.frames, e.measured, e.dropped
        ));
    }
    l.extend([
        format!(
            "inpainting: {} unknowns, {} CG iterations, residual {:.1e}",
            r.inpaint_report.unknowns,
            r.inpaint_report.iterations,
            r.inpaint_report.relative_residual
        ),
        format!(
            "TV (ROF, {}): lambda {:.4}, {} iterations, {} {:.1e}{}",
            if r.rof_report.weighted {
                "confidence-weighted, Chambolle-Pock"
            } else {
                "Chambolle"
            },
            r.rof_params.lambda,
            r.rof_report.iterations,
            if r.rof_report.weighted {
                "last change (steps)"
            } else {
                "duality gap per pixel"
            },
            r.rof_report.gap,
            if r.rof_report.converged {
                ""
            } else {
                " (iteration cap reached)"
            }
        ),
    ]);
    if let Some(a) = &r.alignment {
        let last = a
            .last()
            .copied()
            .unwrap_or(dualbracket_core::align::Similarity::IDENTITY);
        l.push(format!(
            "alignment: last focus step scaled {:.5} and shifted ({:.2}, {:.2}) px relative to the first",
            last.scale, last.tx, last.ty
        ));
    }
    let staged: f64 = r.timings.iter().map(|(_, s)| s).sum();
    for (stage, s) in &r.timings {
        l.push(format!("  {stage}: {s:.2} s"));
    }
    l.push(format!(
        "  other pipeline work: {:.2} s",
        (depth_s - staged).max(0.0)
    ));
    l.push(format!("  writing the outputs: {outputs_s:.2} s"));
    l.push(format!("wall time: {wall_s:.2} s"));
    l
}

fn sheet_for(stack: &Stack, r: &DepthResult, params: &DepthParams) -> Result<RgbImage> {
    let picks: Vec<(usize, usize)> = {
        let (n, m) = (stack.n_focus, stack.n_apertures);
        let mut v: Vec<(usize, usize)> = Vec::new();
        for p in [(0, 0), (n / 2, 0), (n - 1, 0), (n / 2, m - 1)] {
            if !v.contains(&p) {
                v.push(p);
            }
        }
        v
    };
    let mut frames = Vec::new();
    for &(k, a) in &picks {
        let fr = stack.load_frame(k, a, true)?;
        let rgb = fr
            .rgb
            .unwrap_or_else(|| dualbracket_core::all_in_focus::grey_to_rgb(&fr.luma));
        let f = stack
            .f_numbers
            .as_ref()
            .and_then(|f| f.get(a))
            .map(|n| format!(" F/{n:.1}"))
            .unwrap_or_default();
        frames.push((format!("FOCUS {k} AP {a}{f}"), rgb));
    }
    let gt = match stack
        .ground_truth
        .as_ref()
        .and_then(|g| g.focus_index.as_ref())
    {
        Some(name) => dualbracket_io::decode::read_tiff_f32(&stack.dir.join(name)).ok(),
        None => None,
    };
    Ok(contact_sheet(&SheetInput {
        title: format!(
            "DUALBRACKET  {} X {}  METHOD {:?}",
            r.n_focus, r.n_apertures, params.method
        ),
        frames: frames.iter().map(|(l, f)| (l.clone(), f)).collect(),
        initial: &r.initial,
        inpainted: &r.inpainted,
        final_index: &r.focus_index,
        credibility: &r.credibility,
        credibility_threshold: params.credibility_threshold,
        unreliable: &r.unreliable,
        all_in_focus: &r.all_in_focus,
        n_focus: r.n_focus,
        focus_distances_m: stack.focus_distances_m.as_deref(),
        ground_truth: gt
            .as_ref()
            .filter(|g| (g.width, g.height) == (r.width, r.height)),
    }))
}

fn demo(
    out: &Path,
    scene: &str,
    sim: &SimArgs,
    params: &DepthParams,
    force: bool,
    bars: &Bars,
    quiet: bool,
) -> Result<()> {
    let t0 = Instant::now();
    let config = sim.to_config(scene, true)?;
    let stack_dir = out.join("stack");
    let depth_dir = out.join("depth");
    if !quiet {
        eprintln!(
            "demo: simulating the {scene} scene: {} focus steps x {} f-numbers at {}x{} ...",
            config.bracket.n_focus,
            config.bracket.f_numbers.len(),
            config.camera.width,
            config.camera.height
        );
    }
    simulate(&stack_dir, &config, force, bars)?;
    let t_sim = t0.elapsed().as_secs_f64();
    let summary = depth_command(
        &stack_dir,
        &depth_dir,
        params,
        (force, false),
        true,
        bars,
        quiet,
    )?;
    let evaluation = eval::evaluate(&stack_dir, &depth_dir, 0)?;
    let json = serde_json::to_string_pretty(&evaluation)?;
    dualbracket_io::write::write_bytes(&depth_dir.join("metrics.json"), json.as_bytes())?;
    if !quiet {
        eprintln!("simulation: {t_sim:.1} s");
        for l in &summary {
            eprintln!("{l}");
        }
        for s in &evaluation.stages {
            eprintln!(
                "  {:<9} mae {:.2} steps, within 1 step {:.1}%, low-texture mae {}, absrel {}",
                s.stage,
                s.steps.mae_steps,
                100.0 * s.steps.within_1_step,
                s.steps
                    .mae_steps_low_texture
                    .map(|v| format!("{v:.2}"))
                    .unwrap_or("-".into()),
                s.absrel.map(|v| format!("{v:.3}")).unwrap_or("-".into()),
            );
        }
        if let Some(p) = evaluation.all_in_focus_psnr_db {
            eprintln!("  all-in-focus PSNR {p:.2} dB");
        }
        eprintln!(
            "contact sheet: {}",
            depth_dir.join(outputs::CONTACT_SHEET).display()
        );
    }
    Ok(())
}
