//! The one interface every capture path drives: a camera body with a lens whose focus motor
//! moves in calls of a step size 1–3 toward near or far (as Magic Lantern's `lens.focus`
//! and libgphoto2's `manualfocusdrive` do), an aperture set from Canon's 1/3-stop scale and
//! read back as the body snapped it, an optional focus-distance report, a release without
//! autofocus that returns the image bytes, and a clock (real for hardware, simulated for
//! [`crate::SimCamera`], so tests never sleep).

use std::path::Path;

use dualbracket_io::GroundTruth;

use crate::error::{CameraError, CaptureError};

/// Direction of a focus move.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FocusDirection {
    Near,
    Far,
}

impl FocusDirection {
    pub fn reversed(self) -> Self {
        match self {
            FocusDirection::Near => FocusDirection::Far,
            FocusDirection::Far => FocusDirection::Near,
        }
    }
}

/// How a focus move ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FocusOutcome {
    /// Every call moved the motor.
    Moved,
    /// The motor hit its end stop after `completed` of the calls (Magic Lantern's
    /// `lens.focus` returning false).
    EndStop { completed: u32 },
}

/// Something the body must satisfy before a bracketing.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Precondition {
    /// Live View is off; the executor turns it on (the thesis module does).
    LiveViewOff,
    /// A problem the user must fix, in the body's words.
    Unmet(String),
}

/// One captured image.
#[derive(Clone, Debug, PartialEq)]
pub struct CapturedFrame {
    /// The file as the camera wrote it (JPEG).
    pub bytes: Vec<u8>,
    /// f-number as the body reports it (nominal, snapped).
    pub f_number: Option<f64>,
    pub exposure_time_s: Option<f64>,
    pub iso: Option<f64>,
    /// What the frame really is (simulated cameras only): the ground truth of its focus.
    pub truth: Option<FrameTruth>,
}

/// The true optical state of a simulated frame, kept per focus step in the capture log so
/// that ground truth can be written for exactly the steps that were shot.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameTruth {
    /// True focus distance, metres.
    pub focus_distance_m: f64,
    /// Motor position in the simulator's own units from the near end stop.
    pub motor_units: u32,
}

/// A camera body and lens.
pub trait Camera {
    /// A name for messages ("sim 600D", "Canon EOS 600D (usb:001,004)").
    fn name(&self) -> String;
    /// What is not ready (empty when everything is).
    fn check_preconditions(&mut self) -> Result<Vec<Precondition>, CameraError>;
    fn start_live_view(&mut self) -> Result<(), CameraError>;
    /// Sets the aperture nearest to `f_number` that the body offers; returns the f-number it
    /// reports back.
    fn set_aperture(&mut self, f_number: f64) -> Result<f64, CameraError>;
    /// `calls` motor calls of `step_size` (1–3) toward `direction`.
    fn move_focus(
        &mut self,
        direction: FocusDirection,
        step_size: u8,
        calls: u32,
    ) -> Result<FocusOutcome, CameraError>;
    /// The lens's focus distance report, metres (`None` when the lens reports none).
    fn focus_distance_m(&mut self) -> Result<Option<f64>, CameraError>;
    /// Releases the shutter without autofocus and returns the new image.
    fn capture(&mut self) -> Result<CapturedFrame, CameraError>;
    /// Seconds since an arbitrary origin.
    fn now_s(&self) -> f64;
    fn sleep_s(&mut self, seconds: f64);
    /// Writes ground-truth maps for a stack whose focus steps were shot in these true
    /// states (one per focus index) into `dir`; only simulated cameras have any.
    fn write_ground_truth(
        &mut self,
        _dir: &Path,
        _steps: &[FrameTruth],
    ) -> Result<Option<GroundTruth>, CaptureError> {
        Ok(None)
    }
}

/// A real clock, for hardware backends.
#[derive(Clone, Copy, Debug)]
pub struct WallClock(std::time::Instant);

impl Default for WallClock {
    fn default() -> Self {
        WallClock(std::time::Instant::now())
    }
}

impl WallClock {
    pub fn now_s(&self) -> f64 {
        self.0.elapsed().as_secs_f64()
    }
    pub fn sleep_s(&self, seconds: f64) {
        if seconds > 0.0 && seconds.is_finite() {
            std::thread::sleep(std::time::Duration::from_secs_f64(seconds));
        }
    }
}
