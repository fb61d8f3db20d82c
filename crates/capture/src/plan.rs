//! The bracketing planner: pure code that turns capture settings into an ordered list of
//! frames, the `bracket.json` they will produce (docs/design.md#manifest) and an estimated
//! duration.
//!
//! It follows the thesis module (§3.1.3): focus is first driven to the nearest distance,
//! then for each focus step a full aperture bracketing is shot (widest → narrowest), a
//! pause, and one focus step of `steps_per_shot` motor calls of `step_size` (1–3, as Magic
//! Lantern's `lens.focus(n, step_size)`), until the hyperfocal distance H = f²/(N·CoC)
//! (at the widest f-number), the lens's end stop, or a fixed number of steps. f-numbers come
//! from the thesis presets (complete: 10, half: 5, the same picks as the simulator's
//! `canon_f_numbers`), an explicit list, or a from/to/increment range, all snapped to
//! Canon's 1/3-stop scale. Units: seconds for times, metres for distances, dioptres (1/m)
//! for lens calibration, "motor calls" for focus positions (one call = one `lens.focus`
//! step of the chosen size, counted from the near end stop).

use serde::{Deserialize, Serialize};

use dualbracket_core::optics;
use dualbracket_io::{FrameEntry, Manifest};

use crate::error::CaptureError;

/// Canon's nominal f-numbers in 1/3 stops from f/1.0 to f/45, with the raw aperture codes
/// a Canon body uses for them: raw = 8 + 8·Av, Av = 2·log2(N) in whole stops, the thirds at
/// +3 and +5 eighths (Magic Lantern's `codes_aperture`).
pub const CANON_APERTURES: [(f64, u8); 34] = [
    (1.0, 8),
    (1.1, 11),
    (1.2, 13),
    (1.4, 16),
    (1.6, 19),
    (1.8, 21),
    (2.0, 24),
    (2.2, 27),
    (2.5, 29),
    (2.8, 32),
    (3.2, 35),
    (3.5, 37),
    (4.0, 40),
    (4.5, 43),
    (5.0, 45),
    (5.6, 48),
    (6.3, 51),
    (7.1, 53),
    (8.0, 56),
    (9.0, 59),
    (10.0, 61),
    (11.0, 64),
    (13.0, 67),
    (14.0, 69),
    (16.0, 72),
    (18.0, 75),
    (20.0, 77),
    (22.0, 80),
    (25.0, 83),
    (29.0, 85),
    (32.0, 88),
    (36.0, 91),
    (40.0, 93),
    (45.0, 96),
];

/// The f-number a raw Canon aperture code stands for exactly: 2^((raw − 8)/16).
pub fn raw_aperture_exact(raw: u8) -> f64 {
    2f64.powf((raw as f64 - 8.0) / 16.0)
}

/// Index into [`CANON_APERTURES`] of the nominal value nearest to `f_number` in stops
/// (log2), `None` for a non-positive or non-finite input.
pub fn nearest_canon_index(f_number: f64) -> Option<usize> {
    if !(f_number.is_finite() && f_number > 0.0) {
        return None;
    }
    let l = f_number.log2();
    CANON_APERTURES
        .iter()
        .enumerate()
        .min_by(|(_, a), (_, b)| {
            (a.0.log2() - l)
                .abs()
                .partial_cmp(&(b.0.log2() - l).abs())
                .unwrap()
        })
        .map(|(i, _)| i)
}

/// `f_number` snapped to Canon's nearest nominal 1/3-stop value.
pub fn snap_f_number(f_number: f64) -> Option<f64> {
    nearest_canon_index(f_number).map(|i| CANON_APERTURES[i].0)
}

/// The thesis module's "aperture bracket range".
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum AperturePreset {
    /// 10 f-numbers from f/3.5 to f/22: 3.5 4.5 5.6 6.3 8 10 13 14 18 22.
    Complete,
    /// 5 f-numbers from f/3.5 to f/22: 3.5 5.6 9 14 22.
    Half,
}

impl AperturePreset {
    pub fn f_numbers(self) -> Vec<f64> {
        match self {
            AperturePreset::Complete => dualbracket_sim::canon_f_numbers(10),
            AperturePreset::Half => dualbracket_sim::canon_f_numbers(5),
        }
    }
}

/// Which f-numbers to bracket.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ApertureSpec {
    Preset(AperturePreset),
    /// Explicit f-numbers, each snapped to the 1/3-stop scale, shot widest first.
    List(Vec<f64>),
    /// From `from` to `to` (snapped) every `increment_stops` stops (snapped to thirds).
    Range {
        from: f64,
        to: f64,
        increment_stops: f64,
    },
}

impl Default for ApertureSpec {
    fn default() -> Self {
        ApertureSpec::Preset(AperturePreset::Complete)
    }
}

impl ApertureSpec {
    /// The f-numbers, widest first, snapped and checked against the lens range.
    pub fn resolve(&self, lens: &LensProfile) -> Result<Vec<f64>, CaptureError> {
        let bad = |m: String| Err(CaptureError::Plan(m));
        let mut idx: Vec<usize> = match self {
            ApertureSpec::Preset(p) => p
                .f_numbers()
                .iter()
                .map(|&n| nearest_canon_index(n).expect("preset values are positive"))
                .collect(),
            ApertureSpec::List(list) => {
                if list.is_empty() {
                    return bad("the f-number list is empty".into());
                }
                let mut out = Vec::new();
                for &n in list {
                    match nearest_canon_index(n) {
                        Some(i) => out.push(i),
                        None => return bad(format!("f-number {n} is not a positive number")),
                    }
                }
                out
            }
            ApertureSpec::Range {
                from,
                to,
                increment_stops,
            } => {
                let (Some(a), Some(b)) = (nearest_canon_index(*from), nearest_canon_index(*to))
                else {
                    return bad(format!("f-number range {from}..{to} is not positive"));
                };
                let thirds = (increment_stops * 3.0).round();
                if !(thirds >= 1.0 && thirds.is_finite()) {
                    return bad(format!(
                        "f-number increment {increment_stops} stops is below 1/3 stop"
                    ));
                }
                let (lo, hi) = (a.min(b), a.max(b));
                (lo..=hi).step_by(thirds as usize).collect()
            }
        };
        idx.sort_unstable();
        let before = idx.len();
        idx.dedup();
        if idx.len() != before {
            return bad(
                "two f-numbers snap to the same 1/3-stop value; list each aperture once".into(),
            );
        }
        let out: Vec<f64> = idx.iter().map(|&i| CANON_APERTURES[i].0).collect();
        for &n in &out {
            if n < lens.widest_f_number - 1e-9 || n > lens.narrowest_f_number + 1e-9 {
                return bad(format!(
                    "f/{n} is outside the lens range f/{}..f/{}",
                    lens.widest_f_number, lens.narrowest_f_number
                ));
            }
        }
        Ok(out)
    }
}

/// How far the focus bracket runs.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FocusRange {
    /// Exactly this many focus steps (ends early, cleanly, if the end stop comes first).
    Steps(usize),
    /// Until the reported focus distance reaches the hyperfocal distance (that step is the
    /// last one shot); at most `max_steps`.
    UntilHyperfocal { max_steps: usize },
    /// Until the lens's far end stop; at most `max_steps`.
    UntilEndStop { max_steps: usize },
}

impl Default for FocusRange {
    fn default() -> Self {
        FocusRange::UntilHyperfocal { max_steps: 200 }
    }
}

/// What the planner knows about the lens: optics, f-number range and, when calibrated,
/// how far one motor call of each step size moves focus (in dioptres).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LensProfile {
    pub name: String,
    pub focal_length_mm: f64,
    /// Nearest focus distance (the near end stop), metres.
    pub near_focus_m: f64,
    /// Circle of confusion for the hyperfocal distance, mm.
    pub coc_mm: f64,
    pub widest_f_number: f64,
    pub narrowest_f_number: f64,
    /// Dioptres moved by one motor call of step size 1, 2, 3; `None` = not calibrated.
    pub dioptres_per_call: [Option<f64>; 3],
    /// The motor turns the other way: "far" moves focus nearer.
    pub reversed: bool,
    /// Motor calls (of the plan's step size) lost when the direction reverses.
    pub backlash_calls: u32,
}

impl Default for LensProfile {
    /// Canon EF-S 18-55 at 18 mm on a 600D, calibrated against [`crate::SimLens::default`].
    fn default() -> Self {
        let lens = crate::sim_camera::SimLens::default();
        LensProfile {
            name: "Canon EF-S 18-55mm at 18mm".into(),
            focal_length_mm: lens.focal_length_mm,
            near_focus_m: lens.near_focus_m,
            coc_mm: optics::COC_APS_C_M * 1e3,
            widest_f_number: lens.widest_f_number,
            narrowest_f_number: lens.narrowest_f_number,
            dioptres_per_call: lens.dioptres_per_call(),
            reversed: false,
            backlash_calls: 0,
        }
    }
}

/// Timing constants of the duration estimate (a Canon 600D in Live View by default).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TimingModel {
    /// One motor call (`lens.focus` step), seconds.
    pub focus_call_s: f64,
    /// Changing the aperture, seconds.
    pub aperture_set_s: f64,
    /// Release, shutter and card write around the exposure, seconds.
    pub shot_overhead_s: f64,
    /// Av-mode exposure at f/3.5, seconds; other f-numbers scale with N².
    pub base_exposure_s: f64,
    /// Driving focus to the near end stop (and back for return-to-start), seconds.
    pub homing_s: f64,
}

impl Default for TimingModel {
    fn default() -> Self {
        TimingModel {
            focus_call_s: 0.1,
            aperture_set_s: 0.05,
            shot_overhead_s: 0.6,
            base_exposure_s: dualbracket_sim::camera::BASE_EXPOSURE_S,
            homing_s: 3.0,
        }
    }
}

impl TimingModel {
    /// Estimated Av-mode exposure time at `f_number`.
    pub fn exposure_s(&self, f_number: f64) -> f64 {
        self.base_exposure_s * (f_number / dualbracket_sim::camera::BASE_F_NUMBER).powi(2)
    }
}

/// Order of the apertures within a focus step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ApertureOrder {
    /// Widest → narrowest at every step (the thesis).
    #[default]
    WidestFirst,
    /// Widest → narrowest on even steps, back on odd ones: one aperture change less per step.
    Serpentine,
}

/// Everything the planner needs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlanConfig {
    pub focus: FocusRange,
    /// Magic Lantern focus step size, 1 (finest) to 3.
    pub step_size: u8,
    /// Motor calls between focus steps.
    pub steps_per_shot: u32,
    pub apertures: ApertureSpec,
    pub order: ApertureOrder,
    pub lens: LensProfile,
    /// Pause after every focus move before the next frame, seconds (the thesis's sleep).
    pub settle_s: f64,
    /// Pause between two frames of one focus step, seconds.
    pub between_frames_s: f64,
    /// Drive focus back to the near end when done.
    pub return_to_start: bool,
    /// Skip the frames before this plan index (a manual resume).
    pub resume_from: usize,
    pub timing: TimingModel,
    pub sensor_width_mm: Option<f64>,
}

impl Default for PlanConfig {
    fn default() -> Self {
        PlanConfig {
            focus: FocusRange::default(),
            step_size: 2,
            steps_per_shot: 1,
            apertures: ApertureSpec::default(),
            order: ApertureOrder::default(),
            lens: LensProfile::default(),
            settle_s: 1.0,
            between_frames_s: 0.0,
            return_to_start: true,
            resume_from: 0,
            timing: TimingModel::default(),
            sensor_width_mm: Some(22.3),
        }
    }
}

/// One focus step of the plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannedStep {
    pub focus_index: usize,
    /// Motor calls from the near end stop.
    pub motor_position: u32,
    /// From the lens calibration, when known.
    pub expected_focus_distance_m: Option<f64>,
}

/// One frame of the plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlannedFrame {
    /// Position in shooting order.
    pub index: usize,
    pub focus_index: usize,
    pub aperture_index: usize,
    pub f_number: f64,
    pub motor_position: u32,
    /// `f{k:02}_a{a:02}.jpg`.
    pub file: String,
}

/// When the executor stops before the planned last step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopRule {
    /// Shoot every planned step (stop cleanly at an early end stop).
    AllSteps,
    /// Stop after the first step whose reported distance is at least this, metres.
    Hyperfocal { distance_m: f64 },
    /// Run until the end stop.
    EndStop,
}

/// An ordered capture plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub config: PlanConfig,
    pub f_numbers: Vec<f64>,
    pub steps: Vec<PlannedStep>,
    pub frames: Vec<PlannedFrame>,
    pub stop: StopRule,
    /// At the widest f-number, metres.
    pub hyperfocal_m: f64,
    /// Whether the step count is exact (fixed steps) or an estimate/upper bound.
    pub step_count_exact: bool,
    pub estimated_duration_s: f64,
}

/// File name of frame (k, a).
pub fn frame_file_name(focus_index: usize, aperture_index: usize) -> String {
    format!("f{focus_index:02}_a{aperture_index:02}.jpg")
}

/// Builds the plan.
pub fn plan(config: &PlanConfig) -> Result<Plan, CaptureError> {
    let bad = |m: String| Err(CaptureError::Plan(m));
    let lens = &config.lens;
    if !(1..=3).contains(&config.step_size) {
        return bad(format!("step size {} must be 1, 2 or 3", config.step_size));
    }
    if config.steps_per_shot == 0 || config.steps_per_shot > 10_000 {
        return bad(format!(
            "steps per shot {} must be 1..=10000",
            config.steps_per_shot
        ));
    }
    if !(lens.focal_length_mm > 0.0 && lens.coc_mm > 0.0) {
        return bad("lens focal length and CoC must be positive".into());
    }
    if !(lens.near_focus_m > lens.focal_length_mm * 1e-3 && lens.near_focus_m.is_finite()) {
        return bad(format!(
            "lens near focus {} m must exceed the focal length",
            lens.near_focus_m
        ));
    }
    for (name, v) in [
        ("settle delay", config.settle_s),
        ("between-frames delay", config.between_frames_s),
    ] {
        if !(v >= 0.0 && v.is_finite()) {
            return bad(format!("{name} {v} s must be finite and non-negative"));
        }
    }
    let f_numbers = config.apertures.resolve(lens)?;
    let widest = f_numbers[0];
    let hyperfocal_m =
        optics::hyperfocal_m(lens.focal_length_mm * 1e-3, widest, lens.coc_mm * 1e-3);
    let per_step_dioptres = lens.dioptres_per_call[config.step_size as usize - 1]
        .filter(|d| *d > 0.0 && d.is_finite())
        .map(|d| d * config.steps_per_shot as f64);
    let near_d = 1.0 / lens.near_focus_m;
    let (n_steps, stop, exact) = match config.focus {
        FocusRange::Steps(n) => (n, StopRule::AllSteps, true),
        FocusRange::UntilHyperfocal { max_steps } => {
            let n = match per_step_dioptres {
                // Steps while above H's dioptre, plus the first at or beyond it.
                Some(d) => {
                    let span = (near_d - 1.0 / hyperfocal_m).max(0.0);
                    ((span / d - 1e-9).ceil() as usize + 1).min(max_steps)
                }
                None => max_steps,
            };
            (
                n,
                StopRule::Hyperfocal {
                    distance_m: hyperfocal_m,
                },
                false,
            )
        }
        FocusRange::UntilEndStop { max_steps } => (max_steps, StopRule::EndStop, false),
    };
    if n_steps == 0 || n_steps > 1000 {
        return bad(format!("{n_steps} focus steps: must be 1..=1000"));
    }
    let steps: Vec<PlannedStep> = (0..n_steps)
        .map(|k| {
            let motor_position = k as u32 * config.steps_per_shot;
            let expected_focus_distance_m = per_step_dioptres.and_then(|d| {
                let dio = near_d - d * k as f64;
                (dio > 0.0).then(|| 1.0 / dio)
            });
            PlannedStep {
                focus_index: k,
                motor_position,
                expected_focus_distance_m,
            }
        })
        .collect();
    let m = f_numbers.len();
    let mut frames = Vec::with_capacity(n_steps * m);
    for s in &steps {
        let reverse = config.order == ApertureOrder::Serpentine && s.focus_index % 2 == 1;
        for j in 0..m {
            let a = if reverse { m - 1 - j } else { j };
            frames.push(PlannedFrame {
                index: frames.len(),
                focus_index: s.focus_index,
                aperture_index: a,
                f_number: f_numbers[a],
                motor_position: s.motor_position,
                file: frame_file_name(s.focus_index, a),
            });
        }
    }
    if config.resume_from > frames.len() {
        return bad(format!(
            "resume from frame {} but the plan has {} frames",
            config.resume_from,
            frames.len()
        ));
    }
    let mut p = Plan {
        config: config.clone(),
        f_numbers,
        steps,
        frames,
        stop,
        hyperfocal_m,
        step_count_exact: exact,
        estimated_duration_s: 0.0,
    };
    p.estimated_duration_s = p.estimate_duration_s();
    Ok(p)
}

impl Plan {
    /// Frames still to shoot (from `resume_from`).
    pub fn frames_to_shoot(&self) -> &[PlannedFrame] {
        &self.frames[self.config.resume_from..]
    }

    /// The estimate of [`TimingModel`]: homing, then per focus step the motor calls and the
    /// settle delay, per frame an aperture change (when it changes), the exposure, the shot
    /// overhead and the between-frames pause; return-to-start adds a homing.
    pub fn estimate_duration_s(&self) -> f64 {
        let c = &self.config;
        let t = &c.timing;
        let mut total = t.homing_s;
        let mut last_step: Option<usize> = None;
        let mut last_a: Option<usize> = None;
        for f in self.frames_to_shoot() {
            if last_step != Some(f.focus_index) {
                if let Some(prev) = last_step {
                    let calls = (f.focus_index - prev) as f64 * c.steps_per_shot as f64;
                    total += calls * t.focus_call_s;
                } else {
                    total += f.motor_position as f64 * t.focus_call_s;
                }
                total += c.settle_s;
                last_step = Some(f.focus_index);
            } else {
                total += c.between_frames_s;
            }
            if last_a != Some(f.aperture_index) {
                total += t.aperture_set_s;
                last_a = Some(f.aperture_index);
            }
            total += t.exposure_s(f.f_number) + t.shot_overhead_s;
        }
        if c.return_to_start {
            total += t.homing_s;
        }
        total
    }

    /// The manifest the plan will produce when every frame is shot: expected focus
    /// distances (when the lens is calibrated), nominal f-numbers, the focal length.
    pub fn manifest(&self) -> Manifest {
        let lens = &self.config.lens;
        Manifest {
            focal_length_mm: Some(lens.focal_length_mm),
            sensor_width_mm: self.config.sensor_width_mm,
            frames: self
                .frames
                .iter()
                .map(|f| FrameEntry {
                    file: f.file.clone(),
                    focus_index: f.focus_index,
                    aperture_index: f.aperture_index,
                    focus_distance_m: self.steps[f.focus_index].expected_focus_distance_m,
                    f_number: Some(f.f_number),
                    focal_length_mm: Some(lens.focal_length_mm),
                    exposure_time_s: None,
                    iso: None,
                })
                .collect(),
            ground_truth: None,
        }
    }

    /// A fingerprint of what makes two runs the same bracketing (frames, f-numbers, motor
    /// positions, step size); a resume refuses a folder shot with another one.
    pub fn signature(&self) -> String {
        let f: Vec<String> = self.f_numbers.iter().map(|n| format!("{n}")).collect();
        format!(
            "steps={} step_size={} steps_per_shot={} f=[{}] order={:?} lens={:?}",
            self.steps.len(),
            self.config.step_size,
            self.config.steps_per_shot,
            f.join(","),
            self.config.order,
            self.config.lens.name
        )
    }
}

fn format_duration(s: f64) -> String {
    let s = s.round() as u64;
    if s >= 3600 {
        format!("{}h {:02}m {:02}s", s / 3600, s / 60 % 60, s % 60)
    } else if s >= 60 {
        format!("{}m {:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

/// The plan for a human: shot count, duration, f-numbers, focus steps (`--dry-run`).
pub fn dry_run_text(plan: &Plan) -> String {
    use std::fmt::Write;
    let c = &plan.config;
    let mut s = String::new();
    let shots = plan.frames_to_shoot().len();
    let bound = if plan.step_count_exact {
        ""
    } else {
        " (estimate)"
    };
    let _ = writeln!(s, "Dual bracketing plan ({})", c.lens.name);
    let _ = writeln!(
        s,
        "  {} focus steps{} x {} f-numbers = {} frames, {} to shoot",
        plan.steps.len(),
        bound,
        plan.f_numbers.len(),
        plan.frames.len(),
        shots
    );
    let _ = writeln!(
        s,
        "  estimated duration: {} ({:.1} s)",
        format_duration(plan.estimated_duration_s),
        plan.estimated_duration_s
    );
    let f: Vec<String> = plan.f_numbers.iter().map(|n| format!("{n}")).collect();
    let _ = writeln!(s, "  f-numbers: {}", f.join(" "));
    let stop = match plan.stop {
        StopRule::AllSteps => "after the last planned step (or at the end stop)".to_string(),
        StopRule::Hyperfocal { distance_m } => {
            format!("at the hyperfocal distance {distance_m:.2} m (or the end stop)")
        }
        StopRule::EndStop => "at the far end stop".to_string(),
    };
    let _ = writeln!(
        s,
        "  focus: from the near end ({:.2} m), step size {}, {} motor call(s) per step; stops {}",
        c.lens.near_focus_m, c.step_size, c.steps_per_shot, stop
    );
    let _ = writeln!(
        s,
        "  delays: settle {:.2} s after each focus move, {:.2} s between frames; return to start: {}",
        c.settle_s,
        c.between_frames_s,
        if c.return_to_start { "yes" } else { "no" }
    );
    if c.resume_from > 0 {
        let _ = writeln!(s, "  resuming from frame {}", c.resume_from);
    }
    let _ = writeln!(s, "  focus steps:");
    for st in &plan.steps {
        let d = st
            .expected_focus_distance_m
            .map_or("distance unknown".to_string(), |d| format!("{d:.3} m"));
        let _ = writeln!(
            s,
            "    {:3}: motor {:5}  {}  {}",
            st.focus_index,
            st.motor_position,
            d,
            frame_file_name(st.focus_index, 0).replace("a00", "a*")
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raw_codes_follow_the_apex_rule() {
        for &(n, raw) in &CANON_APERTURES {
            let exact = raw_aperture_exact(raw);
            // Nominal values are within 4 % of the exact APEX value (f/6.3 vs 6.35, ...).
            assert!((exact / n - 1.0).abs() < 0.04, "f/{n}: raw {raw} → {exact}");
        }
        assert_eq!(snap_f_number(5.7), Some(5.6));
        assert_eq!(snap_f_number(6.0), Some(6.3));
        assert_eq!(snap_f_number(0.0), None);
    }
}
