//! `SimCamera`: a simulated Canon body and lens that behaves like the real thing where a
//! capture program can notice, and renders its frames with `dualbracket-sim` so a captured
//! stack carries exact ground truth.
//!
//! The lens has a focus motor of `motor_units` positions between its near and far end stops;
//! focus is linear in dioptres along the motor (1/s = 1/near − units·δ), one motor call of
//! step size 1/2/3 moves `units_per_call[s−1]` units, optionally reversed and with backlash
//! (units lost after a change of direction). Its focus-distance report is exact, coarse
//! (Canon-like distance buckets) or missing. Apertures snap to Canon raw codes
//! ([`crate::plan::CANON_APERTURES`]) and read back as the nominal value. The body needs Av
//! mode, the lens AF switch on and Live View for focus moves, and gives the errors a real
//! body gives. Faults can be injected (busy, disconnect, card full, an early end stop), and
//! time is a simulated clock advanced by each action, so nothing really sleeps.
//!
//! Rendering: the scene is prepared once with one "focus step" per motor position and one
//! "aperture" per f-number the lens offers, so frame (position, aperture) is
//! `PreparedScene::render_frame(position, slot)`: blur, breathing relative to the near end
//! stop (the ground truth's reference geometry), Av exposure jitter and noise, then JPEG.

use std::path::Path;

use dualbracket_core::{optics, Plane};
use dualbracket_io::GroundTruth;
use dualbracket_sim::stack::{GT_DEPTH, GT_FOCUS_INDEX, GT_LOW_TEXTURE, GT_SHARP};
use dualbracket_sim::{PreparedScene, SimConfig};
use serde::{Deserialize, Serialize};

use crate::camera::{
    Camera, CapturedFrame, FocusDirection, FocusOutcome, FrameTruth, Precondition,
};
use crate::error::{CameraError, CaptureError};
use crate::plan::{TimingModel, CANON_APERTURES};

/// How the lens reports its focus distance.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FocusReport {
    /// The true distance, to the centimetre.
    #[default]
    Exact,
    /// The nearest of a few Canon-like buckets (0.25 … 10 m), in dioptres.
    Coarse,
    /// No report (a lens without a distance encoder).
    Missing,
}

/// Distance buckets of [`FocusReport::Coarse`], metres.
pub const COARSE_BUCKETS_M: [f64; 17] = [
    0.25, 0.28, 0.3, 0.35, 0.4, 0.45, 0.5, 0.6, 0.7, 0.8, 1.0, 1.2, 1.5, 2.0, 3.0, 5.0, 10.0,
];

/// The simulated lens.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimLens {
    pub name: String,
    pub focal_length_mm: f64,
    /// Focus distance at the near end stop, metres.
    pub near_focus_m: f64,
    /// Focus distance at the far end stop, metres (beyond the hyperfocal distance).
    pub far_focus_m: f64,
    /// Motor positions between the end stops (at most 999).
    pub motor_units: u32,
    /// Motor units moved by one call of step size 1, 2, 3.
    pub units_per_call: [u32; 3],
    /// The motor turns the other way.
    pub reversed: bool,
    /// Units lost after a change of direction.
    pub backlash_units: u32,
    pub report: FocusReport,
    pub widest_f_number: f64,
    pub narrowest_f_number: f64,
}

impl Default for SimLens {
    /// An EF-S 18-55 at 18 mm: 0.25 m to 20 m in 400 units; step size 2 reaches the
    /// hyperfocal distance at f/3.5 in about 34 steps, step size 3 in 7 (thesis table 2).
    fn default() -> Self {
        SimLens {
            name: "sim EF-S 18-55mm at 18mm".into(),
            focal_length_mm: 18.0,
            near_focus_m: 0.25,
            far_focus_m: 20.0,
            motor_units: 400,
            units_per_call: [3, 11, 55],
            reversed: false,
            backlash_units: 0,
            report: FocusReport::Exact,
            widest_f_number: 3.5,
            narrowest_f_number: 22.0,
        }
    }
}

impl SimLens {
    /// Dioptres per motor unit.
    pub fn dioptres_per_unit(&self) -> f64 {
        (1.0 / self.near_focus_m - 1.0 / self.far_focus_m) / self.motor_units as f64
    }
    /// The calibration a [`crate::plan::LensProfile`] needs: dioptres per call of each size.
    pub fn dioptres_per_call(&self) -> [Option<f64>; 3] {
        let d = self.dioptres_per_unit();
        self.units_per_call.map(|u| Some(u as f64 * d))
    }
    /// True focus distance at motor position `units`, metres.
    pub fn distance_at_m(&self, units: u32) -> f64 {
        1.0 / (1.0 / self.near_focus_m - units as f64 * self.dioptres_per_unit())
    }
    /// The nominal f-numbers this lens offers, widest first.
    pub fn f_numbers(&self) -> Vec<f64> {
        CANON_APERTURES
            .iter()
            .map(|a| a.0)
            .filter(|&n| n >= self.widest_f_number - 1e-9 && n <= self.narrowest_f_number + 1e-9)
            .collect()
    }
}

/// Body state that the preconditions check.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimBody {
    /// Mode dial: "Av", "M", "Tv", "P", ...
    pub mode: String,
    /// Lens AF/MF switch at AF.
    pub af_switch: bool,
    pub live_view: bool,
}

impl Default for SimBody {
    fn default() -> Self {
        SimBody {
            mode: "Av".into(),
            af_switch: true,
            live_view: false,
        }
    }
}

/// Injectable faults; a frame number counts successful captures on this camera from 0.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimFaults {
    /// At frame i, the next `n` capture attempts answer "device busy".
    pub busy_at_frame: Option<(usize, u32)>,
    /// Every aperture change answers "busy" this many times first.
    pub busy_on_aperture: u32,
    /// The camera disconnects when frame i is released (until [`SimCamera::reconnect`]).
    pub disconnect_at_frame: Option<usize>,
    /// The card is full when frame i is released (until [`SimCamera::free_card`]).
    pub card_full_at_frame: Option<usize>,
    /// The far end stop is at this motor position instead of `motor_units`.
    pub end_stop_at_units: Option<u32>,
}

/// Everything a [`SimCamera`] is built from.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SimCameraConfig {
    /// Scene, frame size, effects and seed; its bracket is replaced by the lens's range.
    pub sim: SimConfig,
    pub lens: SimLens,
    pub body: SimBody,
    pub faults: SimFaults,
    /// How long each action takes on the simulated clock.
    pub timing: TimingModel,
    /// Motor position at power-on.
    pub start_units: u32,
}

impl Default for SimCameraConfig {
    fn default() -> Self {
        SimCameraConfig {
            sim: SimConfig::small(360, 240, 2, 2),
            lens: SimLens::default(),
            body: SimBody::default(),
            faults: SimFaults::default(),
            timing: TimingModel::default(),
            start_units: 120,
        }
    }
}

impl SimCameraConfig {
    /// A small, fast camera for tests: `width`×`height` frames of the desk scene.
    pub fn small(width: usize, height: usize) -> Self {
        SimCameraConfig {
            sim: SimConfig::small(width, height, 2, 2),
            ..SimCameraConfig::default()
        }
    }
}

/// The simulated camera.
pub struct SimCamera {
    pub config: SimCameraConfig,
    prepared: PreparedScene,
    f_numbers: Vec<f64>,
    /// True motor position, units from the near end stop.
    position: u32,
    last_direction: Option<FocusDirection>,
    slack_left: u32,
    aperture_slot: usize,
    clock_s: f64,
    frames_taken: usize,
    busy_left: u32,
    aperture_busy_armed: Option<f64>,
    disconnected: bool,
    card_full: bool,
    /// Every action, for tests that check what the executor did.
    pub trace: Vec<String>,
}

impl SimCamera {
    /// Prepares the scene (the expensive part) and powers the camera on.
    pub fn new(config: SimCameraConfig) -> Result<SimCamera, CaptureError> {
        let lens = &config.lens;
        if lens.motor_units == 0 || lens.motor_units > 999 {
            return Err(CaptureError::Plan(format!(
                "sim lens motor_units {} must be 1..=999",
                lens.motor_units
            )));
        }
        if lens.far_focus_m.partial_cmp(&lens.near_focus_m) != Some(std::cmp::Ordering::Greater) {
            return Err(CaptureError::Plan(
                "sim lens far focus must lie beyond its near focus".into(),
            ));
        }
        let f_numbers = lens.f_numbers();
        if f_numbers.is_empty() {
            return Err(CaptureError::Plan("sim lens offers no f-number".into()));
        }
        let mut sim = config.sim.clone();
        sim.camera.focal_length_mm = lens.focal_length_mm;
        sim.bracket.n_focus = lens.motor_units as usize + 1;
        sim.bracket.near_focus_m = lens.near_focus_m;
        sim.bracket.far_focus_m = Some(lens.far_focus_m);
        sim.bracket.f_numbers = f_numbers.clone();
        let prepared = PreparedScene::new(&sim)
            .map_err(|e| CaptureError::Plan(format!("sim camera scene: {e}")))?;
        let position = config.start_units.min(lens.motor_units);
        Ok(SimCamera {
            prepared,
            f_numbers,
            position,
            last_direction: None,
            slack_left: 0,
            aperture_slot: 0,
            clock_s: 0.0,
            frames_taken: 0,
            busy_left: 0,
            aperture_busy_armed: None,
            disconnected: false,
            card_full: false,
            trace: Vec::new(),
            config,
        })
    }

    /// Plugs the camera back in after a disconnect (lens position and settings survive).
    pub fn reconnect(&mut self) {
        self.disconnected = false;
        self.trace.push("reconnect".into());
    }

    /// Makes room on the card after "card full".
    pub fn free_card(&mut self) {
        self.card_full = false;
        self.trace.push("free card".into());
    }

    /// True motor position, units from the near end stop.
    pub fn motor_units(&self) -> u32 {
        self.position
    }

    /// Successful captures so far.
    pub fn frames_taken(&self) -> usize {
        self.frames_taken
    }

    fn far_stop(&self) -> u32 {
        self.config
            .faults
            .end_stop_at_units
            .unwrap_or(self.config.lens.motor_units)
            .min(self.config.lens.motor_units)
    }

    fn connected(&self) -> Result<(), CameraError> {
        if self.disconnected {
            Err(CameraError::Disconnected)
        } else {
            Ok(())
        }
    }

    fn true_distance_m(&self) -> f64 {
        self.config.lens.distance_at_m(self.position)
    }
}

impl Camera for SimCamera {
    fn name(&self) -> String {
        format!("sim 600D + {}", self.config.lens.name)
    }

    fn check_preconditions(&mut self) -> Result<Vec<Precondition>, CameraError> {
        self.connected()?;
        let b = &self.config.body;
        let mut out = Vec::new();
        if b.mode != "Av" {
            out.push(Precondition::Unmet(
                CameraError::WrongMode {
                    mode: b.mode.clone(),
                }
                .to_string(),
            ));
        }
        if !b.af_switch {
            out.push(Precondition::Unmet(
                CameraError::LensInManualFocus.to_string(),
            ));
        }
        if !b.live_view {
            out.push(Precondition::LiveViewOff);
        }
        Ok(out)
    }

    fn start_live_view(&mut self) -> Result<(), CameraError> {
        self.connected()?;
        self.config.body.live_view = true;
        self.clock_s += 1.0;
        self.trace.push("lv.start".into());
        Ok(())
    }

    fn set_aperture(&mut self, f_number: f64) -> Result<f64, CameraError> {
        self.connected()?;
        // Arm the busy answers once per distinct request.
        if self.config.faults.busy_on_aperture > 0 && self.aperture_busy_armed != Some(f_number) {
            self.aperture_busy_armed = Some(f_number);
            self.busy_left = self.config.faults.busy_on_aperture;
        }
        if self.busy_left > 0 {
            self.busy_left -= 1;
            self.trace.push(format!("aperture {f_number}: busy"));
            return Err(CameraError::Busy);
        }
        let lens = &self.config.lens;
        let tol = 1.03;
        if f_number < lens.widest_f_number / tol || f_number > lens.narrowest_f_number * tol {
            return Err(CameraError::ApertureOutOfRange {
                f_number,
                widest: lens.widest_f_number,
                narrowest: lens.narrowest_f_number,
            });
        }
        let l = f_number.log2();
        let slot = (0..self.f_numbers.len())
            .min_by(|&a, &b| {
                (self.f_numbers[a].log2() - l)
                    .abs()
                    .partial_cmp(&(self.f_numbers[b].log2() - l).abs())
                    .unwrap()
            })
            .expect("the lens offers f-numbers");
        self.aperture_slot = slot;
        self.clock_s += self.config.timing.aperture_set_s;
        let n = self.f_numbers[slot];
        self.trace.push(format!("aperture {n}"));
        Ok(n)
    }

    fn move_focus(
        &mut self,
        direction: FocusDirection,
        step_size: u8,
        calls: u32,
    ) -> Result<FocusOutcome, CameraError> {
        self.connected()?;
        if !self.config.body.live_view {
            return Err(CameraError::NotInLiveView);
        }
        if !self.config.body.af_switch {
            return Err(CameraError::LensInManualFocus);
        }
        if !(1..=3).contains(&step_size) {
            return Err(CameraError::Other(format!(
                "focus step size {step_size} (must be 1, 2 or 3)"
            )));
        }
        let physical = if self.config.lens.reversed {
            direction.reversed()
        } else {
            direction
        };
        if self.last_direction.is_some() && self.last_direction != Some(physical) {
            self.slack_left = self.config.lens.backlash_units;
        }
        self.last_direction = Some(physical);
        let per_call = self.config.lens.units_per_call[step_size as usize - 1];
        let far = self.far_stop();
        self.trace
            .push(format!("focus {direction:?} x{calls} (size {step_size})"));
        for done in 0..calls {
            self.clock_s += self.config.timing.focus_call_s;
            let absorbed = self.slack_left.min(per_call);
            self.slack_left -= absorbed;
            let want = per_call - absorbed;
            let (new, hit) = match physical {
                FocusDirection::Far => {
                    let n = (self.position + want).min(far);
                    (n, n - self.position < want)
                }
                FocusDirection::Near => {
                    let n = self.position.saturating_sub(want);
                    (n, self.position - n < want)
                }
            };
            self.position = new;
            if hit {
                self.trace.push(format!("end stop after {done} calls"));
                return Ok(FocusOutcome::EndStop { completed: done });
            }
        }
        Ok(FocusOutcome::Moved)
    }

    fn focus_distance_m(&mut self) -> Result<Option<f64>, CameraError> {
        self.connected()?;
        let d = self.true_distance_m();
        Ok(match self.config.lens.report {
            FocusReport::Exact => Some((d * 100.0).round() / 100.0),
            FocusReport::Missing => None,
            FocusReport::Coarse => COARSE_BUCKETS_M.iter().cloned().min_by(|a, b| {
                (1.0 / a - 1.0 / d)
                    .abs()
                    .partial_cmp(&(1.0 / b - 1.0 / d).abs())
                    .unwrap()
            }),
        })
    }

    fn capture(&mut self) -> Result<CapturedFrame, CameraError> {
        self.connected()?;
        let i = self.frames_taken;
        let faults = &mut self.config.faults;
        if faults.disconnect_at_frame == Some(i) {
            faults.disconnect_at_frame = None;
            self.disconnected = true;
            self.trace.push(format!("frame {i}: disconnect"));
            return Err(CameraError::Disconnected);
        }
        if faults.card_full_at_frame == Some(i) {
            faults.card_full_at_frame = None;
            self.card_full = true;
        }
        if self.card_full {
            self.trace.push(format!("frame {i}: card full"));
            return Err(CameraError::CardFull);
        }
        if let Some((at, n)) = faults.busy_at_frame {
            if at == i {
                faults.busy_at_frame = None;
                self.busy_left = n;
            }
        }
        if self.busy_left > 0 {
            self.busy_left -= 1;
            self.trace.push(format!("frame {i}: busy"));
            return Err(CameraError::Busy);
        }
        let n = self.f_numbers[self.aperture_slot];
        let exposure = self.config.timing.exposure_s(n);
        self.clock_s += exposure + self.config.timing.shot_overhead_s;
        let img = self
            .prepared
            .render_frame(self.position as usize, self.aperture_slot);
        let mut bytes = Vec::new();
        jpeg_encoder::Encoder::new(
            &mut bytes,
            self.config.sim.effects.jpeg_quality.clamp(1, 100),
        )
        .encode(
            &img.data,
            img.width as u16,
            img.height as u16,
            jpeg_encoder::ColorType::Rgb,
        )
        .map_err(|e| CameraError::Other(format!("JPEG encoder: {e}")))?;
        self.frames_taken += 1;
        self.trace
            .push(format!("shoot units={} f/{n}", self.position));
        Ok(CapturedFrame {
            bytes,
            f_number: Some(n),
            exposure_time_s: Some(exposure),
            iso: Some(100.0),
            truth: Some(FrameTruth {
                focus_distance_m: self.true_distance_m(),
                motor_units: self.position,
            }),
        })
    }

    fn now_s(&self) -> f64 {
        self.clock_s
    }

    fn sleep_s(&mut self, seconds: f64) {
        if seconds > 0.0 && seconds.is_finite() {
            self.clock_s += seconds;
        }
    }

    fn write_ground_truth(
        &mut self,
        dir: &Path,
        steps: &[FrameTruth],
    ) -> Result<Option<GroundTruth>, CaptureError> {
        if steps.is_empty() {
            return Ok(None);
        }
        let scene = &self.prepared.scene;
        let depth = scene.reference_depth_m();
        let distances: Vec<f64> = steps.iter().map(|s| s.focus_distance_m).collect();
        let index = Plane::from_vec(
            depth.width,
            depth.height,
            depth
                .data
                .iter()
                .map(|&z| optics::distance_to_index(z as f64, &distances) as f32)
                .collect(),
        );
        dualbracket_sim::stack::write_ground_truth_maps(dir, scene, &index)?;
        Ok(Some(GroundTruth {
            depth_m: Some(GT_DEPTH.into()),
            focus_index: Some(GT_FOCUS_INDEX.into()),
            sharp: Some(GT_SHARP.into()),
            low_texture: Some(GT_LOW_TEXTURE.into()),
            // Relative to the near end stop, the reference geometry of the maps.
            magnification: Some(
                steps
                    .iter()
                    .map(|s| self.prepared.magnification[s.motor_units as usize])
                    .collect(),
            ),
            ..GroundTruth::default()
        }))
    }
}
