//! The tethered backend: a Canon EOS body driven through libgphoto2's configuration widgets.
//!
//! [`GphotoCamera`] implements the crate's [`Camera`] over any [`WidgetLayer`], the few
//! libgphoto2 operations it needs (read a widget's value and choices, set a widget, wait for
//! an event, download a file, the model and the library version). The real layer over the
//! `gphoto2` crate is [`real`] (cargo feature `gphoto2`); [`fake::FakeWidgetLayer`], always
//! built, emulates an EOS body of either libgphoto2 generation and records the exact command
//! trace, so the logic is tested without a camera.
//!
//! What libgphoto2 needs, and why the code does it this way:
//! - `viewfinder` = 1 turns Live View on; focus can only be driven in Live View.
//! - `autoexposuremode` must read `AV`, and `focusmode` must not be `Manual` (libgphoto2
//!   reports the lens's AF/MF switch there): the body only drives an AF lens.
//! - `capturetarget` is set to the memory card, so every frame stays on the card too and the
//!   body never waits for the host's RAM.
//! - `manualfocusdrive` takes `Near 1..3` / `Far 1..3`. libgphoto2 only sends a widget
//!   whose value changed, and the widget object keeps the last value set: a second `Far 2`
//!   on the same object is silently dropped. So every motor call fetches a fresh widget, sets
//!   the drive, and sets the object back to `None` (which the driver ignores).
//! - `aperture` is chosen from the body's own choice list (nearest f-number in stops), so a
//!   lens with other stops than the plan's still gets a value it accepts; it is read back.
//! - The release goes through `eosremoterelease` with a press that does not autofocus.
//!   libgphoto2 before 2.5.34 names the choices `Press Half`, `Press Full`, `Immediate`,
//!   `Release Full`, ... (`Immediate` = half and full press without AF); 2.5.34 renamed them
//!   to say whether a press autofocuses (`... no AF` / `... AF`, libgphoto2 issue 778). The
//!   generation is detected from the widget's choices, the version string only confirms.
//! - After the release the new file arrives as a `FILE_ADDED` event; it is waited for with a
//!   timeout and downloaded (the JPEG of a RAW+JPEG pair).
//! - "Device busy" (`GP_ERROR_CAMERA_BUSY`, −110) is retried with a doubling, bounded wait.
//!
//! libgphoto2 reports neither a focus distance nor the end stops (Canon answers OK at a
//! stop), so the near end stop counts as reached after [`GphotoOptions::homing_calls`]
//! consecutive coarse near drives, and tethered plans use a fixed number of focus steps.

pub mod fake;
#[cfg(feature = "gphoto2")]
pub mod real;

use crate::camera::{Camera, CapturedFrame, FocusDirection, FocusOutcome, Precondition};
use crate::error::CameraError;

/// `GP_ERROR`: a generic failure.
pub const GP_ERROR: i32 = -1;
/// `GP_ERROR_BAD_PARAMETERS`.
pub const GP_ERROR_BAD_PARAMETERS: i32 = -2;
/// `GP_ERROR_NOT_SUPPORTED`.
pub const GP_ERROR_NOT_SUPPORTED: i32 = -6;
/// `GP_ERROR_IO`.
pub const GP_ERROR_IO: i32 = -7;
/// `GP_ERROR_TIMEOUT`.
pub const GP_ERROR_TIMEOUT: i32 = -10;
/// `GP_ERROR_IO_USB_FIND`.
pub const GP_ERROR_IO_USB_FIND: i32 = -52;
/// `GP_ERROR_MODEL_NOT_FOUND`.
pub const GP_ERROR_MODEL_NOT_FOUND: i32 = -105;
/// `GP_ERROR_CAMERA_BUSY`: "device busy", worth retrying.
pub const GP_ERROR_CAMERA_BUSY: i32 = -110;
/// `GP_ERROR_CAMERA_ERROR`.
pub const GP_ERROR_CAMERA_ERROR: i32 = -113;
/// `GP_ERROR_NO_SPACE`.
pub const GP_ERROR_NO_SPACE: i32 = -115;

/// A libgphoto2 error: its result code and message.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{message} (libgphoto2 error {code})")]
pub struct GpError {
    pub code: i32,
    pub message: String,
}

impl GpError {
    pub fn new(code: i32, message: impl Into<String>) -> GpError {
        GpError {
            code,
            message: message.into(),
        }
    }
    pub fn busy() -> GpError {
        GpError::new(GP_ERROR_CAMERA_BUSY, "I/O in progress")
    }
    pub fn is_busy(&self) -> bool {
        self.code == GP_ERROR_CAMERA_BUSY
    }
    /// The crate's error for this one, `what` naming the widget and value.
    fn to_camera_error(&self, what: &str) -> CameraError {
        match self.code {
            GP_ERROR_CAMERA_BUSY => CameraError::Busy,
            GP_ERROR_IO | GP_ERROR_IO_USB_FIND | GP_ERROR_MODEL_NOT_FOUND => {
                CameraError::Disconnected
            }
            GP_ERROR_NO_SPACE => CameraError::CardFull,
            _ => CameraError::Other(format!("{what}: {self}")),
        }
    }
}

/// libgphoto2's widget types.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WidgetKind {
    Window,
    Section,
    Text,
    Range,
    Toggle,
    Radio,
    Menu,
    Button,
    Date,
}

/// A configuration widget as fetched from the camera: the object libgphoto2 hands out,
/// reduced to what the backend reads. `value` is the value the object holds, which
/// [`WidgetLayer::set_widget`] updates; `fetch` identifies the fetch it came from.
#[derive(Clone, Debug, PartialEq)]
pub struct Widget {
    pub name: String,
    pub kind: WidgetKind,
    /// As text: a toggle reads "0"/"1"/"2", a range its number.
    pub value: String,
    /// The choices of a radio or menu widget.
    pub choices: Vec<String>,
    pub fetch: u64,
}

/// An event from `gp_camera_wait_for_event`.
#[derive(Clone, Debug, PartialEq)]
pub enum GpEvent {
    Timeout,
    FileAdded { folder: String, name: String },
    FolderAdded { folder: String, name: String },
    FileChanged { folder: String, name: String },
    CaptureComplete,
    Unknown(String),
}

/// The libgphoto2 operations the backend needs.
pub trait WidgetLayer {
    /// The library's version string (`gp_library_version`), e.g. "2.5.30".
    fn library_version(&self) -> String;
    /// The camera model (from its abilities), e.g. "Canon EOS 600D".
    fn model(&mut self) -> Result<String, GpError>;
    /// The camera summary text.
    fn summary(&mut self) -> Result<String, GpError>;
    /// Fetches widget `name` from the camera: a fresh object every call.
    fn get_widget(&mut self, name: &str) -> Result<Widget, GpError>;
    /// Sets `value` on the fetched object `widget` and sends it to the camera. As in
    /// libgphoto2, a value equal to the one the object holds is not sent. On success
    /// `widget.value` becomes `value`.
    fn set_widget(&mut self, widget: &mut Widget, value: &str) -> Result<(), GpError>;
    /// Waits at most `timeout_ms` for the next event.
    fn wait_for_event(&mut self, timeout_ms: u32) -> Result<GpEvent, GpError>;
    /// Downloads a file from the camera.
    fn download(&mut self, folder: &str, name: &str) -> Result<Vec<u8>, GpError>;
    /// Seconds since an arbitrary origin (real for hardware, simulated for the fake).
    fn now_s(&self) -> f64;
    fn sleep_s(&mut self, seconds: f64);
}

/// Which libgphoto2 names `eosremoterelease` uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReleaseGeneration {
    /// Before libgphoto2 2.5.34: `Immediate`, `Press Full`, `Release Full`, `Press 1`, ...
    Legacy,
    /// libgphoto2 2.5.34 and later: the names say whether a press autofocuses.
    Current,
}

/// The `eosremoterelease` choices that release without autofocus.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReleaseChoices {
    pub generation: ReleaseGeneration,
    /// Presses the shutter fully, without AF.
    pub press: String,
    /// Lets the shutter button go again.
    pub release: String,
}

/// Parses "2.5.30" (or "2.5.34.1", "2.5.33-dev") into (major, minor, patch).
pub fn parse_version(version: &str) -> Option<(u32, u32, u32)> {
    let mut it = version
        .trim()
        .split(|c: char| !c.is_ascii_digit())
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<u32>().ok());
    Some((it.next()??, it.next()??, it.next().flatten().unwrap_or(0)))
}

fn has_no_af(lower: &str) -> bool {
    lower.contains("no af")
        || lower.contains("no-af")
        || lower.contains("non-af")
        || lower.contains("without af")
        || lower.contains("af off")
}

/// Finds the release choices in `eosremoterelease`'s choice list. The legacy names are
/// matched exactly; the current ones by meaning (a press, explicitly without AF, full or
/// instant, and the release of the same button state), so small renamings still work.
/// `version` only adds a note when it disagrees with what the choices say.
pub fn detect_release_choices(
    choices: &[String],
    version: &str,
) -> Result<(ReleaseChoices, Option<String>), String> {
    let has = |n: &str| choices.iter().any(|c| c == n);
    let lower: Vec<String> = choices.iter().map(|c| c.to_ascii_lowercase()).collect();
    let mentions_af = lower.iter().any(|c| c.contains("af"));
    let found = if has("Immediate") && has("Release Full") && !mentions_af {
        Some(ReleaseChoices {
            generation: ReleaseGeneration::Legacy,
            press: "Immediate".into(),
            release: "Release Full".into(),
        })
    } else {
        let press = ["instant", "immediate", "full"].iter().find_map(|kind| {
            lower
                .iter()
                .position(|c| c.contains("press") && has_no_af(c) && c.contains(kind))
                .map(|i| (i, *kind))
        });
        press.and_then(|(pi, kind)| {
            let is_release = |c: &String| c.contains("release") && !c.contains("press");
            let ri = lower
                .iter()
                .position(|c| is_release(c) && c.contains(kind))
                .or_else(|| {
                    lower
                        .iter()
                        .position(|c| is_release(c) && c.contains("full"))
                })?;
            Some(ReleaseChoices {
                generation: ReleaseGeneration::Current,
                press: choices[pi].clone(),
                release: choices[ri].clone(),
            })
        })
    };
    let Some(found) = found else {
        return Err(format!(
            "eosremoterelease offers [{}]: neither the names of libgphoto2 before 2.5.34 \
             (Immediate, Release Full) nor a full press without AF (2.5.34 and later); a \
             localised libgphoto2 translates them, so run with LC_ALL=C",
            choices.join(", ")
        ));
    };
    let note = parse_version(version).and_then(|v| {
        let newer = v >= (2, 5, 34);
        match (found.generation, newer) {
            (ReleaseGeneration::Legacy, true) => Some(format!(
                "libgphoto2 {version} but eosremoterelease has the pre-2.5.34 names; using {:?}",
                found.press
            )),
            (ReleaseGeneration::Current, false) => Some(format!(
                "libgphoto2 {version} but eosremoterelease has the 2.5.34 names; using {:?}",
                found.press
            )),
            _ => None,
        }
    });
    Ok((found, note))
}

/// Parses an `aperture` choice ("5.6", "f/5.6"); `None` for "implicit auto" and the like.
pub fn parse_f_number(choice: &str) -> Option<f64> {
    let t = choice.trim();
    let t = t
        .strip_prefix("f/")
        .or_else(|| t.strip_prefix("F/"))
        .unwrap_or(t);
    t.parse::<f64>().ok().filter(|n| *n > 0.0 && n.is_finite())
}

/// The choice of `choices` nearest to `f_number` in stops, with its value; an error when
/// `f_number` lies more than a third of a stop outside the offered range.
pub fn nearest_aperture_choice(
    choices: &[String],
    f_number: f64,
) -> Result<(String, f64), CameraError> {
    let offered: Vec<(String, f64)> = choices
        .iter()
        .filter_map(|c| parse_f_number(c).map(|n| (c.clone(), n)))
        .collect();
    let (Some(widest), Some(narrowest)) = (
        offered.iter().map(|o| o.1).reduce(f64::min),
        offered.iter().map(|o| o.1).reduce(f64::max),
    ) else {
        return Err(CameraError::Other(format!(
            "aperture offers no f-number (choices [{}]): is a lens attached, with its \
             aperture ring at the A/minimum position?",
            choices.join(", ")
        )));
    };
    if !(f_number > 0.0 && f_number.is_finite()) {
        return Err(CameraError::Other(format!(
            "aperture: f/{f_number} is not an f-number"
        )));
    }
    let l = f_number.log2();
    // One stop is a factor √2 in N, ½ in log2(N): a third of a stop is 1/6.
    let third = 1.0 / 6.0 + 1e-3;
    if l < widest.log2() - third || l > narrowest.log2() + third {
        return Err(CameraError::ApertureOutOfRange {
            f_number,
            widest,
            narrowest,
        });
    }
    let best = offered
        .iter()
        .min_by(|a, b| {
            (a.1.log2() - l)
                .abs()
                .partial_cmp(&(b.1.log2() - l).abs())
                .unwrap()
        })
        .expect("offered is not empty");
    Ok(best.clone())
}

/// Parses `shutterspeed` ("1/60", "0.5", "2", "30\"") into seconds.
pub fn parse_shutter_s(value: &str) -> Option<f64> {
    let t = value.trim().trim_end_matches(['"', 's']);
    if let Some((a, b)) = t.split_once('/') {
        let (a, b) = (a.trim().parse::<f64>().ok()?, b.trim().parse::<f64>().ok()?);
        return (b > 0.0).then(|| a / b);
    }
    t.parse::<f64>().ok().filter(|s| *s > 0.0)
}

/// Tuning of the tethered backend.
#[derive(Clone, Debug, PartialEq)]
pub struct GphotoOptions {
    /// How long to wait for the new file after a release, seconds.
    pub file_timeout_s: f64,
    /// Retries of one widget operation answered "device busy".
    pub busy_retries: u32,
    /// First wait after "busy", seconds; doubled each retry up to `busy_max_wait_s`.
    pub busy_wait_s: f64,
    pub busy_max_wait_s: f64,
    /// Consecutive `Near 3` drives after which the near end stop counts as reached.
    pub homing_calls: u32,
}

impl Default for GphotoOptions {
    fn default() -> Self {
        GphotoOptions {
            file_timeout_s: 10.0,
            busy_retries: 6,
            busy_wait_s: 0.05,
            busy_max_wait_s: 1.0,
            homing_calls: 40,
        }
    }
}

/// A Canon EOS body over a [`WidgetLayer`].
pub struct GphotoCamera<W: WidgetLayer> {
    layer: W,
    opts: GphotoOptions,
    model: String,
    version: String,
    release: Option<ReleaseChoices>,
    near_run: u32,
    f_number: Option<f64>,
    /// What the backend noticed but did not fail on (generation mismatch, skipped files).
    pub notes: Vec<String>,
}

impl<W: WidgetLayer> GphotoCamera<W> {
    /// Reads the library version and the camera model.
    pub fn connect(mut layer: W, opts: GphotoOptions) -> Result<GphotoCamera<W>, CameraError> {
        let version = layer.library_version();
        let model = layer
            .model()
            .map_err(|e| e.to_camera_error("read the camera model"))?;
        Ok(GphotoCamera {
            layer,
            opts,
            model,
            version,
            release: None,
            near_run: 0,
            f_number: None,
            notes: Vec::new(),
        })
    }

    pub fn layer(&self) -> &W {
        &self.layer
    }

    pub fn layer_mut(&mut self) -> &mut W {
        &mut self.layer
    }

    pub fn into_layer(self) -> W {
        self.layer
    }

    /// The release choices detected (after [`Camera::check_preconditions`] or a capture).
    pub fn release_choices(&self) -> Option<&ReleaseChoices> {
        self.release.as_ref()
    }

    fn backoff(&mut self, attempt: u32) {
        let w = (self.opts.busy_wait_s * 2f64.powi(attempt as i32)).min(self.opts.busy_max_wait_s);
        self.layer.sleep_s(w);
    }

    fn get(&mut self, name: &str) -> Result<Widget, CameraError> {
        let mut attempt = 0;
        loop {
            match self.layer.get_widget(name) {
                Ok(w) => return Ok(w),
                Err(e) if e.is_busy() && attempt < self.opts.busy_retries => {
                    self.backoff(attempt);
                    attempt += 1;
                }
                Err(e) => return Err(e.to_camera_error(&format!("read {name}"))),
            }
        }
    }

    /// Sets `value` on `w`, a widget just fetched; after every "busy" the widget is fetched
    /// again (a failed set leaves libgphoto2's object holding the value it did not send).
    fn set_fetched(&mut self, mut w: Widget, value: &str) -> Result<Widget, CameraError> {
        let mut attempt = 0;
        loop {
            match self.layer.set_widget(&mut w, value) {
                Ok(()) => return Ok(w),
                Err(e) if e.is_busy() && attempt < self.opts.busy_retries => {
                    self.backoff(attempt);
                    attempt += 1;
                    w = self.get(&w.name.clone())?;
                }
                Err(e) => {
                    return Err(e.to_camera_error(&format!("set {} = {value:?}", w.name)));
                }
            }
        }
    }

    /// Sets `value` on a freshly fetched `name`.
    fn set_fresh(&mut self, name: &str, value: &str) -> Result<Widget, CameraError> {
        let w = self.get(name)?;
        self.set_fetched(w, value)
    }

    /// Sets `value` on the already fetched object `w` (busy retried on the same object).
    fn set_on(&mut self, w: &mut Widget, value: &str) -> Result<(), CameraError> {
        let mut attempt = 0;
        loop {
            match self.layer.set_widget(w, value) {
                Ok(()) => return Ok(()),
                Err(e) if e.is_busy() && attempt < self.opts.busy_retries => {
                    self.backoff(attempt);
                    attempt += 1;
                }
                Err(e) => {
                    return Err(e.to_camera_error(&format!("set {} = {value:?}", w.name)));
                }
            }
        }
    }

    fn detect_release(&mut self) -> Result<ReleaseChoices, CameraError> {
        if let Some(r) = &self.release {
            return Ok(r.clone());
        }
        let w = self.get("eosremoterelease")?;
        let (found, note) =
            detect_release_choices(&w.choices, &self.version).map_err(CameraError::Other)?;
        self.notes.extend(note);
        self.release = Some(found.clone());
        Ok(found)
    }

    /// One motor call: a fresh `manualfocusdrive`, the drive, and the object back to None.
    fn drive(&mut self, direction: FocusDirection, step_size: u8) -> Result<(), CameraError> {
        let value = match direction {
            FocusDirection::Near => format!("Near {step_size}"),
            FocusDirection::Far => format!("Far {step_size}"),
        };
        let probe = self.get("manualfocusdrive")?;
        if !probe.choices.contains(&value) {
            return Err(CameraError::Other(format!(
                "manualfocusdrive offers no {value:?} (choices [{}])",
                probe.choices.join(", ")
            )));
        }
        let mut w = self.set_fetched(probe, &value)?;
        self.set_on(&mut w, "None")
    }
}

fn is_manual_focus(value: &str) -> bool {
    let l = value.trim().to_ascii_lowercase();
    l.starts_with("manual") || l == "mf" || l.contains("(mf)")
}

impl<W: WidgetLayer> Camera for GphotoCamera<W> {
    fn name(&self) -> String {
        format!("{} via libgphoto2 {}", self.model, self.version)
    }

    fn check_preconditions(&mut self) -> Result<Vec<Precondition>, CameraError> {
        let mut out = Vec::new();
        let mode = self.get("autoexposuremode")?;
        if !mode.value.trim().eq_ignore_ascii_case("av") {
            out.push(Precondition::Unmet(format!(
                "{} (autoexposuremode = {:?})",
                CameraError::WrongMode {
                    mode: mode.value.clone()
                },
                mode.value
            )));
        }
        let focus = self.get("focusmode")?;
        if is_manual_focus(&focus.value) {
            out.push(Precondition::Unmet(format!(
                "{} (focusmode = {:?})",
                CameraError::LensInManualFocus,
                focus.value
            )));
        }
        if let Err(e) = self.detect_release() {
            out.push(Precondition::Unmet(e.to_string()));
        }
        if !out.is_empty() {
            return Ok(out);
        }
        let target = self.get("capturetarget")?;
        let card = target
            .choices
            .iter()
            .find(|c| c.to_ascii_lowercase().contains("card"))
            .cloned()
            .ok_or_else(|| {
                CameraError::Other(format!(
                    "capturetarget offers no memory card (choices [{}])",
                    target.choices.join(", ")
                ))
            })?;
        if target.value != card {
            self.set_fetched(target, &card)?;
        }
        let lv = self.get("viewfinder")?;
        if lv.value.trim() != "1" {
            out.push(Precondition::LiveViewOff);
        }
        Ok(out)
    }

    fn start_live_view(&mut self) -> Result<(), CameraError> {
        self.set_fresh("viewfinder", "1")?;
        Ok(())
    }

    fn set_aperture(&mut self, f_number: f64) -> Result<f64, CameraError> {
        let w = self.get("aperture")?;
        let (choice, _) = nearest_aperture_choice(&w.choices, f_number)?;
        if w.value != choice {
            self.set_fetched(w, &choice)?;
        }
        let back = self.get("aperture")?;
        let n = parse_f_number(&back.value).ok_or_else(|| {
            CameraError::Other(format!(
                "aperture reads {:?} after setting {choice:?}",
                back.value
            ))
        })?;
        self.f_number = Some(n);
        Ok(n)
    }

    fn move_focus(
        &mut self,
        direction: FocusDirection,
        step_size: u8,
        calls: u32,
    ) -> Result<FocusOutcome, CameraError> {
        if !(1..=3).contains(&step_size) {
            return Err(CameraError::Other(format!(
                "manualfocusdrive step size {step_size} (must be 1, 2 or 3)"
            )));
        }
        for done in 0..calls {
            self.drive(direction, step_size)?;
            if direction == FocusDirection::Near && step_size == 3 {
                self.near_run += 1;
                if self.near_run >= self.opts.homing_calls {
                    self.near_run = 0;
                    return Ok(FocusOutcome::EndStop {
                        completed: done + 1,
                    });
                }
            } else {
                self.near_run = 0;
            }
        }
        Ok(FocusOutcome::Moved)
    }

    fn focus_distance_m(&mut self) -> Result<Option<f64>, CameraError> {
        Ok(None)
    }

    fn capture(&mut self) -> Result<CapturedFrame, CameraError> {
        let release = self.detect_release()?;
        let mut w = self.set_fresh("eosremoterelease", &release.press)?;
        self.set_on(&mut w, &release.release)?;
        let start = self.layer.now_s();
        let timeout_ms = (self.opts.file_timeout_s * 1000.0).round();
        let (folder, name) = loop {
            let left_ms = timeout_ms - ((self.layer.now_s() - start) * 1000.0).round();
            if left_ms <= 0.0 {
                return Err(CameraError::Other(format!(
                    "no new file (FILE_ADDED) within {} s after eosremoterelease = {:?}",
                    self.opts.file_timeout_s, release.press
                )));
            }
            let ev = self
                .layer
                .wait_for_event(left_ms as u32)
                .map_err(|e| e.to_camera_error("wait for the new file"))?;
            if let GpEvent::FileAdded { folder, name } = ev {
                let l = name.to_ascii_lowercase();
                if l.ends_with(".jpg") || l.ends_with(".jpeg") {
                    break (folder, name);
                }
                self.notes
                    .push(format!("skipped {folder}/{name}: not a JPEG"));
            }
        };
        let bytes = self
            .layer
            .download(&folder, &name)
            .map_err(|e| e.to_camera_error(&format!("download {folder}/{name}")))?;
        let exposure_time_s = self
            .get("shutterspeed")
            .ok()
            .and_then(|w| parse_shutter_s(&w.value));
        let iso = self
            .get("iso")
            .ok()
            .and_then(|w| w.value.trim().parse::<f64>().ok());
        Ok(CapturedFrame {
            bytes,
            f_number: self.f_number,
            exposure_time_s,
            iso,
            truth: None,
        })
    }

    fn now_s(&self) -> f64 {
        self.layer.now_s()
    }

    fn sleep_s(&mut self, seconds: f64) {
        if seconds > 0.0 && seconds.is_finite() {
            self.layer.sleep_s(seconds);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(v: &[&str]) -> Vec<String> {
        v.iter().map(|x| x.to_string()).collect()
    }

    #[test]
    fn versions_parse() {
        assert_eq!(parse_version("2.5.30"), Some((2, 5, 30)));
        assert_eq!(parse_version("2.5.34.1"), Some((2, 5, 34)));
        assert_eq!(parse_version("2.5"), Some((2, 5, 0)));
        assert_eq!(parse_version("unknown"), None);
    }

    #[test]
    fn shutter_values_parse() {
        assert_eq!(parse_shutter_s("1/60"), Some(1.0 / 60.0));
        assert_eq!(parse_shutter_s("0.5"), Some(0.5));
        assert_eq!(parse_shutter_s("30\""), Some(30.0));
        assert_eq!(parse_shutter_s("bulb"), None);
    }

    #[test]
    fn unknown_release_names_are_refused_with_the_choices() {
        let err = detect_release_choices(&s(&["Aucun", "Appui complet"]), "2.5.30").unwrap_err();
        assert!(err.contains("Aucun, Appui complet"), "{err}");
        assert!(err.contains("LC_ALL=C"), "{err}");
    }

    #[test]
    fn af_presses_are_never_chosen() {
        let (r, _) = detect_release_choices(
            &s(&["None", "Full-Press AF", "Full-Press no AF", "Full-Release"]),
            "2.5.34",
        )
        .unwrap();
        assert_eq!(r.press, "Full-Press no AF");
        assert_eq!(r.release, "Full-Release");
        assert!(
            detect_release_choices(&s(&["None", "Full-Press AF", "Full-Release"]), "2.5.34")
                .is_err()
        );
    }
}
