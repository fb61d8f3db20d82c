//! `dualbracket-capture`: plan and shoot a dual bracketing (N focus steps × M f-numbers,
//! docs/design.md#notation) from a camera, from a computer, or in simulation.
//!
//! - [`plan`]: the pure planner (focus range, step size, f-numbers snapped to Canon's
//!   1/3 stops, delays, order, resume) → ordered frames, the manifest, a duration estimate;
//! - [`camera`]: the one [`Camera`] trait every backend implements;
//! - [`executor`]: runs a plan on any camera, writes frames and `bracket.json` atomically,
//!   logs every frame and resumes after an interruption with no frame lost or duplicated;
//! - [`sim_camera`]: [`SimCamera`], a simulated body and lens with faults, rendered by
//!   `dualbracket-sim` so the captured stack has ground truth;
//! - [`gphoto`]: the tethered backend, [`GphotoCamera`] over libgphoto2's widgets (the real
//!   library behind the cargo feature `gphoto2`, a recording fake always);
//! - [`import`]: the Magic Lantern script's card (CSV log plus images) → a stack;
//! - [`command`]: what `dualbracket capture` calls.
//!
//! The Magic Lantern script that does the same on the camera is `ml/dualbracket.lua`.
//!
//! ```no_run
//! use dualbracket_capture::{execute, plan, ExecuteOptions, PlanConfig, SimCamera, SimCameraConfig};
//! let plan = plan(&PlanConfig::default())?;
//! println!("{}", dualbracket_capture::dry_run_text(&plan));
//! let mut camera = SimCamera::new(SimCameraConfig::small(160, 120))?;
//! let report = execute(&mut camera, &plan, std::path::Path::new("stack"), &ExecuteOptions::default())?;
//! println!("{} frames, {:?}", report.frames_shot, report.status);
//! # Ok::<(), dualbracket_capture::CaptureError>(())
//! ```

pub mod camera;
pub mod command;
pub mod error;
pub mod executor;
pub mod gphoto;
pub mod import;
pub mod plan;
pub mod sim_camera;

pub use camera::{Camera, CapturedFrame, FocusDirection, FocusOutcome, FrameTruth, Precondition};
pub use command::{run_capture_command, CameraKind, CaptureArgs, CaptureOutcome};
pub use error::{CameraError, CaptureError};
pub use executor::{
    execute, CaptureManifest, CaptureReport, CaptureState, CaptureStatus, ExecuteOptions,
};
pub use gphoto::fake::{FakeEosConfig, FakeWidgetLayer};
pub use gphoto::{GphotoCamera, GphotoOptions, ReleaseGeneration, WidgetLayer};
pub use import::{import_ml_card, ImportOptions, ImportReport};
pub use plan::{
    dry_run_text, plan, AperturePreset, ApertureSpec, FocusRange, LensProfile, Plan, PlanConfig,
    PlannedFrame, TimingModel,
};
pub use sim_camera::{FocusReport, SimBody, SimCamera, SimCameraConfig, SimFaults, SimLens};
