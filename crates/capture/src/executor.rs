//! The executor: runs a [`Plan`] on any [`Camera`] and writes the stack as it goes.
//!
//! Order of work (thesis §3.1.3): check the preconditions (Live View is turned on, Av mode
//! and the AF switch must be right), drive focus to the near end stop, take up backlash,
//! then per focus step move, settle, read the focus distance and shoot the step's
//! apertures. Every frame is written atomically (temporary file + rename), and only then the
//! manifest `bracket.json` that names it, also atomically: a crash at any point never leaves
//! a manifest naming a frame that is not on disk. A frame file on disk but not in the
//! manifest is ours (a crash between the two writes) and is re-shot and overwritten. The
//! manifest carries a `capture` section (plan signature, status, per-step focus records)
//! that readers of the manifest (docs/design.md#manifest) ignore; rerunning the same plan on
//! the folder resumes it: frames already listed are skipped, so after any interruption every
//! planned frame ends up on disk exactly once. "Device busy" is retried; every event is
//! appended to `capture_log.jsonl` (one JSON object per line).

use std::collections::HashSet;
use std::fs::OpenOptions;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use dualbracket_io::write::{ensure_dir, write_bytes, write_json};
use dualbracket_io::{FrameEntry, IoError, Manifest};

use crate::camera::{Camera, FocusDirection, FocusOutcome, FrameTruth, Precondition};
use crate::error::{CameraError, CaptureError};
use crate::plan::{FocusRange, Plan, PlannedFrame, PlannedStep, StopRule};

/// The manifest file of a stack.
pub const MANIFEST: &str = "bracket.json";
/// The per-frame log.
pub const LOG: &str = "capture_log.jsonl";
/// Most motor calls spent looking for the near end stop.
const MAX_HOMING_CALLS: u32 = 10_000;

/// How a capture run ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CaptureStatus {
    /// Interrupted (or running): resume by running the same plan again.
    InProgress,
    /// Every planned step was shot.
    Complete,
    /// The far end stop came before the planned steps ran out.
    EndStop,
    /// The reported focus distance reached the hyperfocal distance.
    Hyperfocal,
}

impl CaptureStatus {
    pub fn is_finished(self) -> bool {
        self != CaptureStatus::InProgress
    }
}

/// What the executor knows about one focus step it reached.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    pub focus_index: usize,
    pub motor_position: u32,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reported_focus_distance_m: Option<f64>,
    /// Simulated cameras only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<FrameTruth>,
}

/// The `capture` section of `bracket.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CaptureState {
    pub camera: String,
    pub plan_signature: String,
    pub planned_frames: usize,
    pub planned_focus_steps: usize,
    pub status: CaptureStatus,
    /// Focus steps whose frames are all on disk, counted from 0.
    pub focus_steps_shot: usize,
    pub message: String,
    pub steps: Vec<StepRecord>,
}

/// `bracket.json` as the capture writes it: the manifest (docs/design.md#manifest)
/// plus `capture`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CaptureManifest {
    #[serde(flatten)]
    pub manifest: Manifest,
    pub capture: CaptureState,
}

impl CaptureManifest {
    /// Reads `dir/bracket.json` if there is one.
    pub fn read(dir: &Path) -> Result<Option<CaptureManifest>, CaptureError> {
        let path = dir.join(MANIFEST);
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(|e| IoError::io(&path, e))?;
        serde_json::from_str(&text)
            .map(Some)
            .map_err(|e| CaptureError::Resume {
                path,
                message: format!("not a capture manifest ({e}); use an empty folder"),
            })
    }
}

/// Options of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct ExecuteOptions {
    /// Attempts after a "device busy" answer.
    pub busy_retries: u32,
    /// Wait before each retry, seconds.
    pub busy_wait_s: f64,
    /// Fault injection: stop with [`CaptureError::SimulatedPowerLoss`] right after writing the
    /// frame with this plan index, before the manifest names it.
    pub power_loss_after_frame: Option<usize>,
}

impl Default for ExecuteOptions {
    fn default() -> Self {
        ExecuteOptions {
            busy_retries: 20,
            busy_wait_s: 0.5,
            power_loss_after_frame: None,
        }
    }
}

/// What a run did.
#[derive(Clone, Debug, PartialEq)]
pub struct CaptureReport {
    pub dir: PathBuf,
    pub status: CaptureStatus,
    pub message: String,
    /// Frames shot by this run.
    pub frames_shot: usize,
    /// Frames found already in the manifest and skipped.
    pub frames_skipped: usize,
    pub focus_steps_shot: usize,
    /// "Busy" answers retried.
    pub retries: u32,
    /// Camera clock spent by this run, seconds.
    pub duration_s: f64,
    pub manifest: Manifest,
}

struct Run<'a> {
    camera: &'a mut dyn Camera,
    name: String,
    opts: &'a ExecuteOptions,
    log_path: PathBuf,
    retries: u32,
}

impl Run<'_> {
    fn log(&mut self, mut value: serde_json::Value) -> Result<(), CaptureError> {
        if let Some(obj) = value.as_object_mut() {
            obj.insert("t_s".into(), serde_json::json!(self.camera.now_s()));
        }
        let path = &self.log_path;
        let mut f = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(|e| IoError::io(path, e))?;
        writeln!(f, "{value}")
            .and_then(|_| f.flush())
            .map_err(|e| IoError::io(path, e))?;
        Ok(())
    }

    fn fail(&mut self, action: &str, source: CameraError) -> CaptureError {
        let _ = self.log(serde_json::json!({"event": "error", "action": action,
            "error": source.to_string()}));
        CaptureError::Camera {
            camera: self.name.clone(),
            action: action.to_string(),
            source,
        }
    }

    /// `f` with "busy" retried.
    fn retry<T>(
        &mut self,
        action: &str,
        mut f: impl FnMut(&mut dyn Camera) -> Result<T, CameraError>,
    ) -> Result<T, CaptureError> {
        let mut attempt = 0;
        loop {
            match f(&mut *self.camera) {
                Ok(v) => return Ok(v),
                Err(e) if e.is_retryable() && attempt < self.opts.busy_retries => {
                    attempt += 1;
                    self.retries += 1;
                    self.log(serde_json::json!({"event": "busy", "action": action,
                        "attempt": attempt}))?;
                    let w = self.opts.busy_wait_s;
                    self.camera.sleep_s(w);
                }
                Err(e) => return Err(self.fail(action, e)),
            }
        }
    }

    fn move_focus(
        &mut self,
        direction: FocusDirection,
        step_size: u8,
        calls: u32,
        action: &str,
    ) -> Result<FocusOutcome, CaptureError> {
        self.retry(action, |c| c.move_focus(direction, step_size, calls))
    }

    /// Drives focus to the near end stop.
    fn home(&mut self, near: FocusDirection) -> Result<(), CaptureError> {
        for _ in 0..MAX_HOMING_CALLS {
            if let FocusOutcome::EndStop { .. } =
                self.move_focus(near, 3, 1, "drive focus to the near end stop")?
            {
                return Ok(());
            }
        }
        Err(self.fail(
            "drive focus to the near end stop",
            CameraError::Other(format!("no end stop after {MAX_HOMING_CALLS} motor calls")),
        ))
    }

    /// Checks the camera's preconditions: Live View is turned on when off; any other unmet
    /// one (mode, AF switch) only the user can fix, so the run stops listing them all.
    fn ensure_preconditions(&mut self) -> Result<(), CaptureError> {
        let problems = self.retry("check preconditions", |c| c.check_preconditions())?;
        let mut unmet = Vec::new();
        for p in problems {
            match p {
                Precondition::LiveViewOff => {
                    self.retry("start Live View", |c| c.start_live_view())?
                }
                Precondition::Unmet(m) => unmet.push(m),
            }
        }
        if !unmet.is_empty() {
            self.log(serde_json::json!({"event": "preconditions", "unmet": unmet}))?;
            return Err(CaptureError::Precondition {
                camera: self.name.clone(),
                problems: unmet,
            });
        }
        Ok(())
    }
}

/// Focus distance of each reached step for the manifest: the reports when they increase
/// strictly; else (coarse reports repeat) a least-squares line in dioptres against the motor
/// position through the reports; else the plan's calibrated estimate; else unknown.
pub fn manifest_focus_distances(plan: &Plan, steps: &[StepRecord]) -> Vec<Option<f64>> {
    let reports: Vec<Option<f64>> = steps.iter().map(|s| s.reported_focus_distance_m).collect();
    let all = reports
        .iter()
        .all(|r| r.is_some_and(|d| d > 0.0 && d.is_finite()));
    if all && reports.windows(2).all(|w| w[1] > w[0]) {
        return reports;
    }
    let pts: Vec<(f64, f64)> = steps
        .iter()
        .filter_map(|s| {
            s.reported_focus_distance_m
                .filter(|d| *d > 0.0 && d.is_finite())
                .map(|d| (s.motor_position as f64, 1.0 / d))
        })
        .collect();
    let distinct = pts.iter().any(|p| (p.1 - pts[0].1).abs() > 1e-12);
    if pts.len() >= 2 && distinct {
        let n = pts.len() as f64;
        let mx = pts.iter().map(|p| p.0).sum::<f64>() / n;
        let my = pts.iter().map(|p| p.1).sum::<f64>() / n;
        let sxx: f64 = pts.iter().map(|p| (p.0 - mx).powi(2)).sum();
        if sxx > 0.0 {
            let b = pts.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum::<f64>() / sxx;
            let a = my - b * mx;
            let fitted: Vec<Option<f64>> = steps
                .iter()
                .map(|s| {
                    let d = a + b * s.motor_position as f64;
                    (d > 0.0).then(|| 1.0 / d)
                })
                .collect();
            if fitted.iter().all(|d| d.is_some()) {
                return fitted;
            }
        }
    }
    steps
        .iter()
        .map(|s| {
            plan.steps
                .get(s.focus_index)
                .and_then(|p| p.expected_focus_distance_m)
        })
        .collect()
}

fn write_manifest(
    dir: &Path,
    plan: &Plan,
    entries: &[FrameEntry],
    state: &CaptureState,
    ground_truth: Option<dualbracket_io::GroundTruth>,
) -> Result<CaptureManifest, CaptureError> {
    let distances = manifest_focus_distances(plan, &state.steps);
    let mut frames: Vec<FrameEntry> = entries.to_vec();
    let order = |e: &FrameEntry| {
        plan.frames
            .iter()
            .position(|f| f.focus_index == e.focus_index && f.aperture_index == e.aperture_index)
            .unwrap_or(usize::MAX)
    };
    frames.sort_by_key(order);
    for e in &mut frames {
        e.focus_distance_m = state
            .steps
            .iter()
            .position(|s| s.focus_index == e.focus_index)
            .and_then(|i| distances[i]);
    }
    let m = CaptureManifest {
        manifest: Manifest {
            focal_length_mm: Some(plan.config.lens.focal_length_mm),
            sensor_width_mm: plan.config.sensor_width_mm,
            frames,
            ground_truth,
        },
        capture: state.clone(),
    };
    write_json(&dir.join(MANIFEST), &m)?;
    Ok(m)
}

/// Runs `plan` on `camera` into `dir` (created if missing), resuming what a previous run of
/// the same plan left there.
pub fn execute(
    camera: &mut dyn Camera,
    plan: &Plan,
    dir: &Path,
    opts: &ExecuteOptions,
) -> Result<CaptureReport, CaptureError> {
    ensure_dir(dir)?;
    let name = camera.name();
    let t0 = camera.now_s();
    let mut run = Run {
        camera,
        name: name.clone(),
        opts,
        log_path: dir.join(LOG),
        retries: 0,
    };
    let (entries, mut state, ground_truth) = resume_or_start(dir, plan, &name)?;
    let done_before: HashSet<(usize, usize)> = entries
        .iter()
        .map(|e| (e.focus_index, e.aperture_index))
        .collect();
    if state.status.is_finished() && steps_listed(plan, state.focus_steps_shot, &done_before) {
        return already_finished(&mut run, dir, plan, &state, entries, ground_truth);
    }
    state.status = CaptureStatus::InProgress;
    run.log(serde_json::json!({"event": "start", "camera": name,
        "planned_frames": plan.frames.len(), "already_listed": entries.len()}))?;
    run.ensure_preconditions()?;

    let cfg = &plan.config;
    let (near, far) = if cfg.lens.reversed {
        (FocusDirection::Far, FocusDirection::Near)
    } else {
        (FocusDirection::Near, FocusDirection::Far)
    };
    run.home(near)?;
    if cfg.lens.backlash_calls > 0 {
        run.move_focus(
            far,
            cfg.step_size,
            cfg.lens.backlash_calls,
            "take up backlash",
        )?;
    }
    let mut capture = Capture {
        run,
        plan,
        dir,
        far,
        entries,
        state,
        position: 0,
        done: done_before,
        shot: 0,
        skipped: 0,
        status: CaptureStatus::Complete,
        message: format!("all {} focus steps shot", plan.steps.len()),
        steps_shot: 0,
    };
    capture.shoot_steps()?;
    capture.finish(near, t0)
}

/// What the folder already holds: (frames listed and still on disk, capture state, ground
/// truth) from a previous run of the same plan, or a fresh state when there is none. A
/// manifest of another plan is an error: the folder holds another bracketing.
fn resume_or_start(
    dir: &Path,
    plan: &Plan,
    camera: &str,
) -> Result<
    (
        Vec<FrameEntry>,
        CaptureState,
        Option<dualbracket_io::GroundTruth>,
    ),
    CaptureError,
> {
    let signature = plan.signature();
    let previous = CaptureManifest::read(dir)?;
    Ok(match previous {
        Some(prev) => {
            if prev.capture.plan_signature != signature {
                return Err(CaptureError::Resume {
                    path: dir.join(MANIFEST),
                    message: format!(
                        "the folder holds another bracketing ({}), not this plan ({signature})",
                        prev.capture.plan_signature
                    ),
                });
            }
            // A listed frame whose file vanished is shot again.
            let entries: Vec<FrameEntry> = prev
                .manifest
                .frames
                .into_iter()
                .filter(|e| {
                    std::fs::metadata(dir.join(&e.file)).is_ok_and(|m| m.is_file() && m.len() > 0)
                })
                .collect();
            (entries, prev.capture, prev.manifest.ground_truth)
        }
        None => (
            Vec::new(),
            CaptureState {
                camera: camera.to_string(),
                plan_signature: signature,
                planned_frames: plan.frames.len(),
                planned_focus_steps: plan.steps.len(),
                status: CaptureStatus::InProgress,
                focus_steps_shot: 0,
                message: String::new(),
                steps: Vec::new(),
            },
            None,
        ),
    })
}

/// Whether every planned frame (from `resume_from` on) of the first `n_steps` focus steps
/// is in `done`.
fn steps_listed(plan: &Plan, n_steps: usize, done: &HashSet<(usize, usize)>) -> bool {
    (0..n_steps).all(|k| {
        plan.frames
            .iter()
            .filter(|f| f.focus_index == k && f.index >= plan.config.resume_from)
            .all(|f| done.contains(&(f.focus_index, f.aperture_index)))
    })
}

/// The report of a run that finds the folder's capture finished, with all its frames on
/// disk: nothing is shot.
fn already_finished(
    run: &mut Run<'_>,
    dir: &Path,
    plan: &Plan,
    state: &CaptureState,
    entries: Vec<FrameEntry>,
    ground_truth: Option<dualbracket_io::GroundTruth>,
) -> Result<CaptureReport, CaptureError> {
    run.log(serde_json::json!({"event": "resume", "note": "already finished"}))?;
    Ok(CaptureReport {
        dir: dir.to_path_buf(),
        status: state.status,
        message: state.message.clone(),
        frames_shot: 0,
        frames_skipped: entries.len(),
        focus_steps_shot: state.focus_steps_shot,
        retries: 0,
        duration_s: 0.0,
        manifest: Manifest {
            focal_length_mm: Some(plan.config.lens.focal_length_mm),
            sensor_width_mm: plan.config.sensor_width_mm,
            frames: entries,
            ground_truth,
        },
    })
}

/// A run past its preconditions: the shooting loop over the plan's focus steps and what it
/// has done so far.
struct Capture<'a> {
    run: Run<'a>,
    plan: &'a Plan,
    dir: &'a Path,
    /// Direction of the far end (reversed lenses swap the motor's directions).
    far: FocusDirection,
    /// The frames the manifest lists, this run's and earlier runs'.
    entries: Vec<FrameEntry>,
    state: CaptureState,
    /// Motor position, calls from the near end stop.
    position: u32,
    /// (focus_index, aperture_index) of every frame on disk and listed.
    done: HashSet<(usize, usize)>,
    /// Frames shot by this run.
    shot: usize,
    /// Frames already listed and skipped.
    skipped: usize,
    status: CaptureStatus,
    message: String,
    /// Focus steps whose frames are all on disk, counted from 0.
    steps_shot: usize,
}

impl<'a> Capture<'a> {
    /// Shoots the plan's focus steps in order until they run out, the far end stop comes
    /// or (with [`StopRule::Hyperfocal`]) the reported focus distance reaches the
    /// hyperfocal distance. A step whose frames are all listed is skipped without moving.
    fn shoot_steps(&mut self) -> Result<(), CaptureError> {
        let plan: &'a Plan = self.plan;
        for step in &plan.steps {
            let k = step.focus_index;
            let pending = self.pending_frames(k);
            let known = self.state.steps.iter().position(|s| s.focus_index == k);
            let record_index = if let (true, Some(i)) = (pending.is_empty(), known) {
                i
            } else {
                match self.reach_step(step, known)? {
                    Some(i) => i,
                    None => break,
                }
            };
            for (j, f) in pending.iter().enumerate() {
                self.shoot_frame(j, f, record_index)?;
            }
            self.steps_shot = k + 1;
            self.state.focus_steps_shot = self.steps_shot;
            if self.hyperfocal_reached(record_index) {
                break;
            }
        }
        Ok(())
    }

    /// The planned frames of focus step `k` (from `resume_from` on) not yet on disk;
    /// counts the others as skipped.
    fn pending_frames(&mut self, k: usize) -> Vec<&'a PlannedFrame> {
        let plan: &'a Plan = self.plan;
        let todo: Vec<&PlannedFrame> = plan
            .frames
            .iter()
            .filter(|f| f.focus_index == k && f.index >= plan.config.resume_from)
            .collect();
        let pending: Vec<&PlannedFrame> = todo
            .iter()
            .copied()
            .filter(|f| !self.done.contains(&(f.focus_index, f.aperture_index)))
            .collect();
        self.skipped += todo.len() - pending.len();
        pending
    }

    /// Moves focus to `step`, lets it settle and records the focus distance the camera
    /// reports (in the step's record `known` if it has one). Returns the record's index in
    /// `state.steps`, or None when the far end stop came first (status and message say so).
    fn reach_step(
        &mut self,
        step: &PlannedStep,
        known: Option<usize>,
    ) -> Result<Option<usize>, CaptureError> {
        let plan: &'a Plan = self.plan;
        let cfg = &plan.config;
        let k = step.focus_index;
        let calls = step.motor_position - self.position;
        if calls > 0 {
            let outcome = self
                .run
                .move_focus(self.far, cfg.step_size, calls, "move focus")?;
            if let FocusOutcome::EndStop { .. } = outcome {
                self.status = CaptureStatus::EndStop;
                self.message = match cfg.focus {
                    FocusRange::UntilEndStop { .. } => {
                        format!("reached the far end stop after {k} focus steps")
                    }
                    _ => format!(
                        "the far end stop came after {k} of {} planned focus steps",
                        plan.steps.len()
                    ),
                };
                self.run
                    .log(serde_json::json!({"event": "end_stop", "focus_index": k}))?;
                return Ok(None);
            }
            self.position = step.motor_position;
        }
        let settle = cfg.settle_s;
        self.run.camera.sleep_s(settle);
        let reported = self
            .run
            .retry("read focus distance", |c| c.focus_distance_m())?;
        let state = &mut self.state;
        let rec = StepRecord {
            focus_index: k,
            motor_position: step.motor_position,
            reported_focus_distance_m: reported,
            truth: known.and_then(|i| state.steps[i].truth),
        };
        Ok(Some(match known {
            Some(i) => {
                state.steps[i] = rec;
                i
            }
            None => {
                state.steps.push(rec);
                state.steps.len() - 1
            }
        }))
    }

    /// Shoots frame `f` (the `j`-th of its step this run): sets the aperture, captures,
    /// writes the file, then the manifest that lists it, and logs it. The file is written
    /// before the manifest names it, so a crash in between never lists a missing frame.
    fn shoot_frame(
        &mut self,
        j: usize,
        f: &PlannedFrame,
        record_index: usize,
    ) -> Result<(), CaptureError> {
        let cfg = &self.plan.config;
        // The frame belongs to the step being shot (see `pending_frames`).
        let k = f.focus_index;
        if j > 0 {
            let w = cfg.between_frames_s;
            self.run.camera.sleep_s(w);
        }
        let set = self
            .run
            .retry(&format!("set f/{} for {}", f.f_number, f.file), |c| {
                c.set_aperture(f.f_number)
            })?;
        let frame = self
            .run
            .retry(&format!("capture {}", f.file), |c| c.capture())?;
        write_bytes(&self.dir.join(&f.file), &frame.bytes)?;
        if self.run.opts.power_loss_after_frame == Some(f.index) {
            return Err(CaptureError::SimulatedPowerLoss {
                file: f.file.clone(),
            });
        }
        let state = &mut self.state;
        if state.steps[record_index].truth.is_none() {
            state.steps[record_index].truth = frame.truth;
        }
        let f_number = frame.f_number.unwrap_or(set);
        self.entries
            .retain(|e| !(e.focus_index == k && e.aperture_index == f.aperture_index));
        self.entries.push(FrameEntry {
            file: f.file.clone(),
            focus_index: k,
            aperture_index: f.aperture_index,
            focus_distance_m: None,
            f_number: Some(f_number),
            focal_length_mm: Some(cfg.lens.focal_length_mm),
            exposure_time_s: frame.exposure_time_s,
            iso: frame.iso,
        });
        self.done.insert((k, f.aperture_index));
        state.focus_steps_shot = self.steps_shot;
        write_manifest(self.dir, self.plan, &self.entries, state, None)?;
        self.shot += 1;
        let rec = &state.steps[record_index];
        self.run.log(
            serde_json::json!({"event": "frame", "index": f.index, "file": f.file,
            "focus_index": k, "aperture_index": f.aperture_index,
            "motor_position": f.motor_position, "f_number": f_number,
            "reported_focus_distance_m": rec.reported_focus_distance_m,
            "exposure_time_s": frame.exposure_time_s, "iso": frame.iso,
            "bytes": frame.bytes.len()}),
        )?;
        Ok(())
    }

    /// With [`StopRule::Hyperfocal`], whether the step just shot reported a focus distance
    /// at or past the hyperfocal distance (then status and message say so).
    fn hyperfocal_reached(&mut self, record_index: usize) -> bool {
        if let StopRule::Hyperfocal { distance_m } = self.plan.stop {
            if self.state.steps[record_index]
                .reported_focus_distance_m
                .is_some_and(|d| d >= distance_m)
            {
                self.status = CaptureStatus::Hyperfocal;
                self.message = format!(
                    "reached the hyperfocal distance {distance_m:.2} m after {} focus steps",
                    self.steps_shot
                );
                return true;
            }
        }
        false
    }

    /// Ends the run: drops what lies past the last step shot, writes the ground truth (for
    /// simulated cameras) and the final manifest, drives focus back to the start if the
    /// plan asks, and reports.
    fn finish(self, near: FocusDirection, t0: f64) -> Result<CaptureReport, CaptureError> {
        let Capture {
            mut run,
            plan,
            dir,
            mut entries,
            mut state,
            shot,
            skipped,
            status,
            message,
            steps_shot,
            ..
        } = self;
        state.status = status;
        state.focus_steps_shot = steps_shot;
        state.message = message.clone();
        state.steps.retain(|s| s.focus_index < steps_shot);
        entries.retain(|e| e.focus_index < steps_shot);
        let truths: Option<Vec<FrameTruth>> = state.steps.iter().map(|s| s.truth).collect();
        let ground_truth = match truths {
            Some(t) if t.len() == steps_shot => run.camera.write_ground_truth(dir, &t)?,
            _ => None,
        };
        let written = write_manifest(dir, plan, &entries, &state, ground_truth)?;
        if plan.config.return_to_start {
            run.home(near)?;
        }
        run.log(
            serde_json::json!({"event": "finish", "status": status, "message": message,
            "frames_shot": shot, "frames_skipped": skipped}),
        )?;
        let duration_s = run.camera.now_s() - t0;
        Ok(CaptureReport {
            dir: dir.to_path_buf(),
            status,
            message,
            frames_shot: shot,
            frames_skipped: skipped,
            focus_steps_shot: steps_shot,
            retries: run.retries,
            duration_s,
            manifest: written.manifest,
        })
    }
}
