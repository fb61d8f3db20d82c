//! What `dualbracket capture` does, as a library call: plain arguments (one field per
//! command-line flag) are validated into a [`PlanConfig`], planned, and then either printed
//! (`--dry-run`) or shot on the chosen camera into `--out`. The CLI only maps clap flags to
//! [`CaptureArgs`] and prints [`CaptureOutcome::text`].

use std::path::PathBuf;

use dualbracket_sim::SceneKind;

use crate::error::CaptureError;
use crate::executor::{execute, CaptureReport, ExecuteOptions};
use crate::plan::{
    dry_run_text, plan, AperturePreset, ApertureSpec, FocusRange, LensProfile, Plan, PlanConfig,
};
use crate::sim_camera::{FocusReport, SimCamera, SimCameraConfig, SimLens};

/// Which camera `--camera` names.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CameraKind {
    #[default]
    Sim,
    Gphoto2,
}

impl CameraKind {
    pub fn from_name(name: &str) -> Result<CameraKind, CaptureError> {
        match name.to_ascii_lowercase().as_str() {
            "sim" => Ok(CameraKind::Sim),
            "gphoto2" => Ok(CameraKind::Gphoto2),
            other => Err(CaptureError::Plan(format!(
                "unknown camera {other:?} (expected sim or gphoto2)"
            ))),
        }
    }
}

/// The flags of `dualbracket capture`, with their defaults.
#[derive(Clone, Debug, PartialEq)]
pub struct CaptureArgs {
    /// `--camera sim|gphoto2`.
    pub camera: CameraKind,
    /// `--out DIR` (required unless `--dry-run`).
    pub out: Option<PathBuf>,
    /// `--dry-run`: print the plan, shoot nothing.
    pub dry_run: bool,
    /// `--step-size 1|2|3` (default 2).
    pub step_size: u8,
    /// `--steps-per-shot N` motor calls between focus steps (default 1).
    pub steps_per_shot: u32,
    /// `--focus-steps N`: exactly N steps; default: until the hyperfocal distance.
    pub focus_steps: Option<usize>,
    /// `--until-end-stop`: run to the far end stop instead of the hyperfocal distance.
    pub until_end_stop: bool,
    /// `--max-focus-steps N` cap for the open-ended modes (default 200).
    pub max_focus_steps: usize,
    /// `--apertures complete|half|3.5,5.6,8` (default complete).
    pub apertures: String,
    /// `--f-from A --f-to B [--f-increment STOPS]` instead of `--apertures`.
    pub f_from: Option<f64>,
    pub f_to: Option<f64>,
    /// In stops (default 1/3).
    pub f_increment: Option<f64>,
    /// `--settle SECONDS` after each focus move (default 1).
    pub settle_s: f64,
    /// `--between SECONDS` between frames (default 0).
    pub between_frames_s: f64,
    /// `--no-return`: leave focus where the bracket ended.
    pub no_return: bool,
    /// `--resume-from FRAME` (plan index; default 0). A rerun on the same `--out` resumes
    /// automatically; this skips frames deliberately.
    pub resume_from: usize,
    /// `--serpentine`: alternate the aperture order per focus step.
    pub serpentine: bool,
    /// `--scene desk|plane|steps` (sim only, default desk).
    pub scene: String,
    /// `--width`, `--height` of simulated frames (default 360×240).
    pub width: usize,
    pub height: usize,
    /// `--seed` of the simulation (default 1).
    pub seed: u64,
    /// `--focus-report exact|coarse|missing` of the simulated lens (default exact).
    pub focus_report: String,
}

impl Default for CaptureArgs {
    fn default() -> Self {
        CaptureArgs {
            camera: CameraKind::Sim,
            out: None,
            dry_run: false,
            step_size: 2,
            steps_per_shot: 1,
            focus_steps: None,
            until_end_stop: false,
            max_focus_steps: 200,
            apertures: "complete".into(),
            f_from: None,
            f_to: None,
            f_increment: None,
            settle_s: 1.0,
            between_frames_s: 0.0,
            no_return: false,
            resume_from: 0,
            serpentine: false,
            scene: "desk".into(),
            width: 360,
            height: 240,
            seed: 1,
            focus_report: "exact".into(),
        }
    }
}

impl CaptureArgs {
    /// The aperture flags as a spec.
    pub fn aperture_spec(&self) -> Result<ApertureSpec, CaptureError> {
        if let (Some(from), Some(to)) = (self.f_from, self.f_to) {
            return Ok(ApertureSpec::Range {
                from,
                to,
                increment_stops: self.f_increment.unwrap_or(1.0 / 3.0),
            });
        }
        if self.f_from.is_some() != self.f_to.is_some() {
            return Err(CaptureError::Plan(
                "--f-from and --f-to must be given together".into(),
            ));
        }
        match self.apertures.to_ascii_lowercase().as_str() {
            "complete" => Ok(ApertureSpec::Preset(AperturePreset::Complete)),
            "half" => Ok(ApertureSpec::Preset(AperturePreset::Half)),
            list => list
                .split(',')
                .map(|t| {
                    t.trim().trim_start_matches("f/").parse::<f64>().map_err(|_| {
                        CaptureError::Plan(format!(
                            "--apertures: {t:?} is not an f-number (expected complete, half or a list like 3.5,5.6,8)"
                        ))
                    })
                })
                .collect::<Result<Vec<f64>, _>>()
                .map(ApertureSpec::List),
        }
    }

    /// The simulated lens the sim camera uses (also the planner's calibration for it).
    pub fn sim_lens(&self) -> Result<SimLens, CaptureError> {
        let report = match self.focus_report.to_ascii_lowercase().as_str() {
            "exact" => FocusReport::Exact,
            "coarse" => FocusReport::Coarse,
            "missing" | "none" => FocusReport::Missing,
            other => {
                return Err(CaptureError::Plan(format!(
                    "--focus-report {other:?} (expected exact, coarse or missing)"
                )))
            }
        };
        Ok(SimLens {
            report,
            ..SimLens::default()
        })
    }

    /// The validated planner configuration.
    pub fn plan_config(&self) -> Result<PlanConfig, CaptureError> {
        let focus = match (self.focus_steps, self.until_end_stop) {
            (Some(_), true) => {
                return Err(CaptureError::Plan(
                    "--focus-steps and --until-end-stop exclude each other".into(),
                ))
            }
            (Some(n), false) => FocusRange::Steps(n),
            (None, true) => FocusRange::UntilEndStop {
                max_steps: self.max_focus_steps,
            },
            (None, false) => FocusRange::UntilHyperfocal {
                max_steps: self.max_focus_steps,
            },
        };
        let lens = match self.camera {
            CameraKind::Sim => {
                let sim = self.sim_lens()?;
                LensProfile {
                    name: sim.name.clone(),
                    dioptres_per_call: sim.dioptres_per_call(),
                    ..LensProfile::default()
                }
            }
            // A real lens is uncalibrated until a profile says otherwise.
            CameraKind::Gphoto2 => LensProfile {
                dioptres_per_call: [None; 3],
                ..LensProfile::default()
            },
        };
        Ok(PlanConfig {
            focus,
            step_size: self.step_size,
            steps_per_shot: self.steps_per_shot,
            apertures: self.aperture_spec()?,
            order: if self.serpentine {
                crate::plan::ApertureOrder::Serpentine
            } else {
                crate::plan::ApertureOrder::WidestFirst
            },
            lens,
            settle_s: self.settle_s,
            between_frames_s: self.between_frames_s,
            return_to_start: !self.no_return,
            resume_from: self.resume_from,
            ..PlanConfig::default()
        })
    }

    /// The simulated camera of `--camera sim`.
    pub fn sim_camera_config(&self) -> Result<SimCameraConfig, CaptureError> {
        let mut c = SimCameraConfig::small(self.width, self.height);
        c.sim.scene = SceneKind::from_name(&self.scene)
            .map_err(|e| CaptureError::Plan(format!("--scene: {e}")))?;
        c.sim.seed = self.seed;
        c.lens = self.sim_lens()?;
        Ok(c)
    }
}

/// What the command did.
#[derive(Clone, Debug)]
pub struct CaptureOutcome {
    pub plan: Plan,
    /// For the terminal: the dry-run text, or the plan summary plus what was shot.
    pub text: String,
    /// `None` for a dry run.
    pub report: Option<CaptureReport>,
}

/// What `--camera gphoto2` says when the binary was built without the backend.
pub const GPHOTO2_NOT_BUILT: &str = "--camera gphoto2: this dualbracket was built without \
the tethered backend. Install libgphoto2 and rebuild with the feature: `apt-get install \
libgphoto2-dev libclang-dev pkg-config`, then `cargo build --release --features gphoto2` \
(docs/capture.md)";

/// Shoots `plan` on the first camera libgphoto2 finds.
#[cfg(feature = "gphoto2")]
fn run_tethered(plan: &Plan, out: &std::path::Path) -> Result<CaptureReport, CaptureError> {
    use crate::gphoto::{real::RealWidgetLayer, GphotoCamera, GphotoOptions};
    let camera_error = |source| CaptureError::Camera {
        camera: "libgphoto2".into(),
        action: "connect".into(),
        source,
    };
    let layer = RealWidgetLayer::autodetect()
        .map_err(|e| camera_error(crate::error::CameraError::Other(e.to_string())))?;
    let mut camera =
        GphotoCamera::connect(layer, GphotoOptions::default()).map_err(camera_error)?;
    execute(&mut camera, plan, out, &ExecuteOptions::default())
}

#[cfg(not(feature = "gphoto2"))]
fn run_tethered(_plan: &Plan, _out: &std::path::Path) -> Result<CaptureReport, CaptureError> {
    Err(CaptureError::Plan(GPHOTO2_NOT_BUILT.into()))
}

/// `dualbracket capture`: plan, then print (`--dry-run`) or shoot.
pub fn run_capture_command(args: &CaptureArgs) -> Result<CaptureOutcome, CaptureError> {
    let plan = plan(&args.plan_config()?)?;
    let mut text = dry_run_text(&plan);
    if args.dry_run {
        return Ok(CaptureOutcome {
            plan,
            text,
            report: None,
        });
    }
    let out = args
        .out
        .clone()
        .ok_or_else(|| CaptureError::Plan("--out DIR is required unless --dry-run".into()))?;
    let report = match args.camera {
        CameraKind::Sim => {
            let mut camera = SimCamera::new(args.sim_camera_config()?)?;
            execute(&mut camera, &plan, &out, &ExecuteOptions::default())?
        }
        CameraKind::Gphoto2 => run_tethered(&plan, &out)?,
    };
    use std::fmt::Write;
    let _ = writeln!(
        text,
        "{}: {:?}: {} ({} frames shot, {} already there, {} busy retries, {:.1} s camera time)",
        out.display(),
        report.status,
        report.message,
        report.frames_shot,
        report.frames_skipped,
        report.retries,
        report.duration_s
    );
    Ok(CaptureOutcome {
        plan,
        text,
        report: Some(report),
    })
}
