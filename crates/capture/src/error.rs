//! Errors of the capture crate, split by cause: what a camera body refuses or fails at
//! ([`CameraError`], as a real body reports it), and what a whole capture run fails at
//! ([`CaptureError`]: a bad plan, an unmet precondition, a camera action, a file, a resume
//! that does not fit the folder). Every message names the camera, the action or the file.

use std::path::PathBuf;

use dualbracket_io::IoError;

/// What a camera (real or simulated) reports when an action fails.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum CameraError {
    /// The body is busy (writing to the card, metering); retrying later may succeed.
    #[error("device busy")]
    Busy,
    /// The body is gone (USB unplugged, battery out, camera switched off).
    #[error("camera disconnected")]
    Disconnected,
    /// The memory card has no room for another image.
    #[error("memory card full")]
    CardFull,
    /// Focus can only be driven in Live View (Magic Lantern: "Focus: not in LiveView").
    #[error("not in Live View: focus can only be driven in Live View")]
    NotInLiveView,
    /// The lens AF/MF switch is at MF, so the body cannot drive the focus motor.
    #[error("lens is in MF: set the lens switch to AF so the body can drive focus")]
    LensInManualFocus,
    /// The mode dial is not at Av (aperture priority).
    #[error("camera is in {mode} mode: set the mode dial to Av (aperture priority)")]
    WrongMode { mode: String },
    /// The requested f-number is outside what the lens offers.
    #[error("f/{f_number} is outside the lens's range f/{widest}..f/{narrowest}")]
    ApertureOutOfRange {
        f_number: f64,
        widest: f64,
        narrowest: f64,
    },
    /// Anything else, in the camera's own words.
    #[error("{0}")]
    Other(String),
}

impl CameraError {
    /// Whether waiting and retrying the same action can succeed.
    pub fn is_retryable(&self) -> bool {
        matches!(self, CameraError::Busy)
    }
}

/// What can end a capture run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum CaptureError {
    /// The plan's settings are inconsistent (the message names the setting).
    #[error("invalid capture plan: {0}")]
    Plan(String),
    /// The camera is not ready to bracket; every problem is listed.
    #[error("camera {camera:?} is not ready: {}", problems.join("; "))]
    Precondition {
        camera: String,
        problems: Vec<String>,
    },
    /// A camera action failed (after retries when it was busy).
    #[error("camera {camera:?}: {action}: {source}")]
    Camera {
        camera: String,
        action: String,
        #[source]
        source: CameraError,
    },
    /// Writing a frame, the manifest or the log failed.
    #[error(transparent)]
    Io(#[from] IoError),
    /// An existing `bracket.json` cannot be resumed with this plan.
    #[error("{}: cannot resume: {message}", path.display())]
    Resume { path: PathBuf, message: String },
    /// Fault injection: the run was cut between writing frame `frame` and its manifest
    /// (a power loss of the host), on request of [`crate::executor::ExecuteOptions`].
    #[error("simulated power loss after writing {file} and before the manifest")]
    SimulatedPowerLoss { file: String },
}
