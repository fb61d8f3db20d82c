//! `FakeWidgetLayer`: a Canon EOS body as libgphoto2 presents it, for tests of
//! [`super::GphotoCamera`] without a camera.
//!
//! It offers the widgets the backend uses with the choice lists a 600D reports
//! (`autoexposuremode`, `focusmode`, `viewfinder`, `capturetarget`, `manualfocusdrive`,
//! `aperture`, `eosremoterelease`, `shutterspeed`, `iso`) in either libgphoto2 generation,
//! behaves like the library where the backend can notice (a value equal to the one the widget
//! object holds is not sent; a drive needs Live View and an AF lens; a full press makes a
//! file that arrives as `FILE_ADDED` after a few other events), injects "device busy", and
//! records every command as one line of text ([`FakeWidgetLayer::trace_text`]), which the
//! golden tests compare exactly. Frames are a small valid JPEG, or rendered by a
//! [`SimCamera`] that the fake drives along ([`FakeWidgetLayer::with_sim`]), so a tethered
//! capture in tests has real images and ground truth.

use std::collections::{HashMap, VecDeque};

use super::{
    parse_f_number, GpError, GpEvent, ReleaseGeneration, Widget, WidgetKind, WidgetLayer, GP_ERROR,
    GP_ERROR_BAD_PARAMETERS, GP_ERROR_NOT_SUPPORTED,
};
use crate::camera::{Camera, FocusDirection};
use crate::sim_camera::SimCamera;

/// `eosremoterelease` before libgphoto2 2.5.34 (camlibs/ptp2/config.c of 2.5.30).
pub const LEGACY_RELEASE_CHOICES: [&str; 12] = [
    "None",
    "Press Half",
    "Press Full",
    "Release Half",
    "Release Full",
    "Immediate",
    "Press 1",
    "Press 2",
    "Press 3",
    "Release 1",
    "Release 2",
    "Release 3",
];

/// `eosremoterelease` from libgphoto2 2.5.34 on, as proposed in libgphoto2 issue 778
/// (merged as pull request 1188): each press says whether it autofocuses.
pub const CURRENT_RELEASE_CHOICES: [&str; 9] = [
    "None",
    "Half-Press no AF",
    "Full-Press no AF",
    "Instant-Press no AF",
    "Half-Press AF",
    "Full-Press AF",
    "Instant-Press AF",
    "Half-Release",
    "Full-Release",
];

/// The folder a 600D writes to, as libgphoto2 names it.
pub const CARD_FOLDER: &str = "/store_00020001/DCIM/100CANON";

/// The body the fake emulates.
#[derive(Clone, Debug, PartialEq)]
pub struct FakeEosConfig {
    pub generation: ReleaseGeneration,
    /// What `library_version` answers.
    pub version: String,
    pub model: String,
    pub autoexposuremode: String,
    /// "One Shot", "AI Focus", "AI Servo", or "Manual" (lens switch at MF).
    pub focusmode: String,
    pub viewfinder: bool,
    pub capturetarget: String,
    /// The `aperture` choices (the lens's f-numbers).
    pub apertures: Vec<String>,
    pub aperture: String,
    pub iso: String,
    /// Motor positions between the end stops and units per drive of size 1, 2, 3.
    pub motor_units: u32,
    pub units_per_call: [u32; 3],
    pub start_units: u32,
    /// The next `n` sets of a widget answer "device busy".
    pub busy_sets: Vec<(String, u32)>,
    /// Other events that arrive before each `FILE_ADDED`.
    pub events_before_file: u32,
    /// A CR2 arrives before each JPEG.
    pub raw_plus_jpeg: bool,
    /// `false`: the body never reports a new file (a card problem).
    pub files_appear: bool,
}

impl FakeEosConfig {
    /// A 600D with an EF-S 18-55 at 18 mm, in Av, lens at AF, Live View off, saving to RAM.
    pub fn eos_600d(generation: ReleaseGeneration) -> FakeEosConfig {
        FakeEosConfig {
            generation,
            version: match generation {
                ReleaseGeneration::Legacy => "2.5.30".into(),
                ReleaseGeneration::Current => "2.5.34".into(),
            },
            model: "Canon EOS 600D".into(),
            autoexposuremode: "AV".into(),
            focusmode: "One Shot".into(),
            viewfinder: false,
            capturetarget: "Internal RAM".into(),
            apertures: [
                "3.5", "4", "4.5", "5", "5.6", "6.3", "7.1", "8", "9", "10", "11", "13", "14",
                "16", "18", "20", "22",
            ]
            .iter()
            .map(|s| s.to_string())
            .collect(),
            aperture: "5.6".into(),
            iso: "100".into(),
            motor_units: 400,
            units_per_call: [3, 11, 55],
            start_units: 120,
            busy_sets: Vec::new(),
            events_before_file: 1,
            raw_plus_jpeg: false,
            files_appear: true,
        }
    }
}

/// The fake body.
pub struct FakeWidgetLayer {
    pub config: FakeEosConfig,
    clock_s: f64,
    fetches: u64,
    motor: u32,
    half_pressed: bool,
    full_pressed: bool,
    file_number: u32,
    files: HashMap<String, Vec<u8>>,
    events: VecDeque<GpEvent>,
    busy: HashMap<String, u32>,
    last_exposure_s: f64,
    sim: Option<SimCamera>,
    /// Presses that autofocused (a dual bracketing must have none).
    pub autofocus_presses: u32,
    /// Frames the shutter made.
    pub shots: u32,
    /// Every command, one line each.
    pub trace: Vec<String>,
}

fn shutter_text(t: f64) -> String {
    if t < 0.3 {
        format!("1/{}", (1.0 / t).round())
    } else {
        format!("{:.1}", t)
    }
}

impl FakeWidgetLayer {
    pub fn new(config: FakeEosConfig) -> FakeWidgetLayer {
        let busy = config.busy_sets.iter().cloned().collect();
        FakeWidgetLayer {
            motor: config.start_units.min(config.motor_units),
            config,
            clock_s: 0.0,
            fetches: 0,
            half_pressed: false,
            full_pressed: false,
            file_number: 0,
            files: HashMap::new(),
            events: VecDeque::new(),
            busy,
            last_exposure_s: 1.0 / 80.0,
            sim: None,
            autofocus_presses: 0,
            shots: 0,
            trace: Vec::new(),
        }
    }

    /// A fake whose lens, aperture and frames are `sim`'s: drives move its motor, the
    /// aperture is set on it, and each release renders a frame.
    pub fn with_sim(mut config: FakeEosConfig, sim: SimCamera) -> FakeWidgetLayer {
        config.apertures = sim
            .config
            .lens
            .f_numbers()
            .iter()
            .map(|n| format!("{n}"))
            .collect();
        config.aperture = config.apertures[0].clone();
        config.motor_units = sim.config.lens.motor_units;
        config.units_per_call = sim.config.lens.units_per_call;
        config.start_units = sim.motor_units();
        let mut f = FakeWidgetLayer::new(config);
        f.sim = Some(sim);
        f
    }

    /// The trace, one command per line, ending in a newline.
    pub fn trace_text(&self) -> String {
        let mut s = self.trace.join("\n");
        s.push('\n');
        s
    }

    /// Motor position, units from the near end stop.
    pub fn motor_units(&self) -> u32 {
        self.motor
    }

    pub fn sim(&self) -> Option<&SimCamera> {
        self.sim.as_ref()
    }

    pub fn sim_mut(&mut self) -> Option<&mut SimCamera> {
        self.sim.as_mut()
    }

    fn release_choices(&self) -> Vec<String> {
        let list: &[&str] = match self.config.generation {
            ReleaseGeneration::Legacy => &LEGACY_RELEASE_CHOICES,
            ReleaseGeneration::Current => &CURRENT_RELEASE_CHOICES,
        };
        list.iter().map(|s| s.to_string()).collect()
    }

    fn widget(&self, name: &str) -> Option<(WidgetKind, String, Vec<String>)> {
        let c = &self.config;
        let strs = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        Some(match name {
            "autoexposuremode" => (
                WidgetKind::Radio,
                c.autoexposuremode.clone(),
                strs(&[
                    "P", "TV", "AV", "Manual", "Bulb", "A_DEP", "DEP", "Custom", "Lock", "Green",
                ]),
            ),
            "focusmode" => (
                WidgetKind::Radio,
                c.focusmode.clone(),
                strs(&["One Shot", "AI Focus", "AI Servo", "Manual"]),
            ),
            "viewfinder" => (
                WidgetKind::Toggle,
                if c.viewfinder { "1" } else { "0" }.into(),
                Vec::new(),
            ),
            "capturetarget" => (
                WidgetKind::Radio,
                c.capturetarget.clone(),
                strs(&["Internal RAM", "Memory card"]),
            ),
            "manualfocusdrive" => (
                WidgetKind::Radio,
                "None".into(),
                strs(&[
                    "Near 1", "Near 2", "Near 3", "None", "Far 1", "Far 2", "Far 3",
                ]),
            ),
            "eosremoterelease" => (WidgetKind::Radio, "None".into(), self.release_choices()),
            "aperture" => (WidgetKind::Radio, c.aperture.clone(), c.apertures.clone()),
            "shutterspeed" => (
                WidgetKind::Radio,
                shutter_text(self.last_exposure_s),
                Vec::new(),
            ),
            "iso" => (
                WidgetKind::Radio,
                c.iso.clone(),
                strs(&["Auto", "100", "200", "400"]),
            ),
            _ => return None,
        })
    }

    fn drive(&mut self, value: &str) -> Result<Vec<String>, GpError> {
        let (dir, size) = match value.split_once(' ') {
            Some(("Near", n)) => (FocusDirection::Near, n.parse::<u8>().ok()),
            Some(("Far", n)) => (FocusDirection::Far, n.parse::<u8>().ok()),
            _ => (FocusDirection::Near, None),
        };
        let Some(size @ 1..=3) = size else {
            return Err(GpError::new(GP_ERROR, format!("Could not parse {value}")));
        };
        let code = size as u32
            | if dir == FocusDirection::Far {
                0x8000
            } else {
                0
            };
        if !self.config.viewfinder || self.config.focusmode.eq_ignore_ascii_case("manual") {
            return Err(GpError::new(
                GP_ERROR,
                format!("Canon manual focus drive 0x{code:x} failed"),
            ));
        }
        let before = self.motor;
        if let Some(sim) = self.sim.as_mut() {
            sim.move_focus(dir, size, 1)
                .map_err(|e| GpError::new(GP_ERROR, e.to_string()))?;
            self.motor = sim.motor_units();
        } else {
            let per = self.config.units_per_call[size as usize - 1];
            self.motor = match dir {
                FocusDirection::Near => self.motor.saturating_sub(per),
                FocusDirection::Far => (self.motor + per).min(self.config.motor_units),
            };
        }
        self.clock_s += 0.1;
        Ok(vec![format!("  motor {before} -> {}", self.motor)])
    }

    fn tiny_jpeg(&self) -> Vec<u8> {
        let a = self
            .config
            .apertures
            .iter()
            .position(|c| *c == self.config.aperture)
            .unwrap_or(0) as u32;
        let v = ((self.motor * 7 + a * 13) % 200 + 30) as u8;
        let px: Vec<u8> = (0..16 * 16)
            .map(|i| v.wrapping_add((i % 16) as u8 * 3))
            .collect();
        let mut out = Vec::new();
        jpeg_encoder::Encoder::new(&mut out, 90)
            .encode(&px, 16, 16, jpeg_encoder::ColorType::Luma)
            .expect("a 16x16 JPEG encodes");
        out
    }

    fn shoot(&mut self, autofocus: bool) -> Result<Vec<String>, GpError> {
        let mut fx = Vec::new();
        if autofocus {
            self.autofocus_presses += 1;
            fx.push("  autofocus".to_string());
        }
        let bytes = match self.sim.as_mut() {
            Some(sim) => {
                let frame = sim
                    .capture()
                    .map_err(|e| GpError::new(GP_ERROR, e.to_string()))?;
                if let Some(t) = frame.exposure_time_s {
                    self.last_exposure_s = t;
                }
                frame.bytes
            }
            None => {
                let n = parse_f_number(&self.config.aperture).unwrap_or(3.5);
                self.last_exposure_s = 0.0125 * (n / 3.5).powi(2);
                self.tiny_jpeg()
            }
        };
        self.shots += 1;
        self.clock_s += 0.6 + self.last_exposure_s;
        if !self.config.files_appear {
            fx.push("  shutter (no file reported)".into());
            return Ok(fx);
        }
        self.file_number += 1;
        let name = format!("IMG_{:04}.JPG", self.file_number);
        for _ in 0..self.config.events_before_file {
            self.events
                .push_back(GpEvent::Unknown("PTP Property d1a5 changed".into()));
        }
        if self.config.raw_plus_jpeg {
            let raw = name.replace(".JPG", ".CR2");
            self.files.insert(raw.clone(), vec![0x49, 0x49, 0x2a, 0]);
            self.events.push_back(GpEvent::FileAdded {
                folder: CARD_FOLDER.into(),
                name: raw,
            });
        }
        self.files.insert(name.clone(), bytes);
        self.events.push_back(GpEvent::FileAdded {
            folder: CARD_FOLDER.into(),
            name: name.clone(),
        });
        self.events.push_back(GpEvent::CaptureComplete);
        fx.push(format!("  shutter -> {name}"));
        Ok(fx)
    }

    /// What a value of `eosremoterelease` does: (half, full, autofocus) for a press, or a
    /// release of the half/full state.
    fn release(&mut self, value: &str) -> Result<Vec<String>, GpError> {
        enum Act {
            Nothing,
            Press { full: bool, af: bool },
            ReleaseHalf,
            ReleaseFull,
        }
        let act = match (self.config.generation, value) {
            (_, "None") => Act::Nothing,
            (ReleaseGeneration::Legacy, v) => match v {
                "Press Half" => Act::Press {
                    full: false,
                    af: false,
                },
                "Press Full" | "Immediate" => Act::Press {
                    full: true,
                    af: false,
                },
                "Press 1" => Act::Press {
                    full: false,
                    af: true,
                },
                "Press 2" | "Press 3" => Act::Press {
                    full: true,
                    af: true,
                },
                "Release Half" | "Release 1" => Act::ReleaseHalf,
                "Release Full" | "Release 2" | "Release 3" => Act::ReleaseFull,
                _ => return Err(GpError::new(GP_ERROR_NOT_SUPPORTED, "Unknown value")),
            },
            (ReleaseGeneration::Current, v) => match v {
                "Half-Press no AF" => Act::Press {
                    full: false,
                    af: false,
                },
                "Full-Press no AF" | "Instant-Press no AF" => Act::Press {
                    full: true,
                    af: false,
                },
                "Half-Press AF" => Act::Press {
                    full: false,
                    af: true,
                },
                "Full-Press AF" | "Instant-Press AF" => Act::Press {
                    full: true,
                    af: true,
                },
                "Half-Release" => Act::ReleaseHalf,
                "Full-Release" => Act::ReleaseFull,
                _ => return Err(GpError::new(GP_ERROR_NOT_SUPPORTED, "Unknown value")),
            },
        };
        match act {
            Act::Nothing => Ok(Vec::new()),
            Act::Press { full, af } => {
                if self.full_pressed {
                    return Err(GpError::new(
                        GP_ERROR,
                        "Canon EOS remote release on failed: the shutter button is already pressed",
                    ));
                }
                self.half_pressed = true;
                if !full {
                    if af {
                        self.autofocus_presses += 1;
                        return Ok(vec!["  autofocus".into()]);
                    }
                    return Ok(Vec::new());
                }
                self.full_pressed = true;
                self.shoot(af)
            }
            Act::ReleaseHalf => {
                self.half_pressed = false;
                Ok(Vec::new())
            }
            Act::ReleaseFull => {
                self.full_pressed = false;
                self.half_pressed = false;
                Ok(vec!["  button up".into()])
            }
        }
    }

    fn apply(&mut self, name: &str, value: &str) -> Result<Vec<String>, GpError> {
        self.clock_s += 0.05;
        match name {
            "viewfinder" => {
                let on = value == "1";
                self.config.viewfinder = on;
                if on {
                    if let Some(sim) = self.sim.as_mut() {
                        sim.start_live_view()
                            .map_err(|e| GpError::new(GP_ERROR, e.to_string()))?;
                    }
                }
                Ok(vec![format!(
                    "  live view {}",
                    if on { "on" } else { "off" }
                )])
            }
            "capturetarget" => {
                if !["Internal RAM", "Memory card"].contains(&value) {
                    return Err(GpError::new(GP_ERROR_BAD_PARAMETERS, "Bad parameters"));
                }
                self.config.capturetarget = value.into();
                Ok(Vec::new())
            }
            "manualfocusdrive" => {
                if value == "None" {
                    return Ok(Vec::new());
                }
                self.drive(value)
            }
            "eosremoterelease" => self.release(value),
            "aperture" => {
                if !self.config.apertures.iter().any(|c| c == value) {
                    return Err(GpError::new(GP_ERROR_BAD_PARAMETERS, "Bad parameters"));
                }
                if let Some(sim) = self.sim.as_mut() {
                    let n = parse_f_number(value).unwrap_or(3.5);
                    sim.set_aperture(n)
                        .map_err(|e| GpError::new(GP_ERROR, e.to_string()))?;
                }
                self.config.aperture = value.into();
                Ok(Vec::new())
            }
            "autoexposuremode" | "focusmode" => Err(GpError::new(
                GP_ERROR_NOT_SUPPORTED,
                format!("{name} follows the body's dial and lens switch"),
            )),
            "iso" => {
                self.config.iso = value.into();
                Ok(Vec::new())
            }
            _ => Err(GpError::new(GP_ERROR_NOT_SUPPORTED, "Not supported")),
        }
    }
}

impl WidgetLayer for FakeWidgetLayer {
    fn library_version(&self) -> String {
        self.config.version.clone()
    }

    fn model(&mut self) -> Result<String, GpError> {
        self.trace.push(format!("model -> {}", self.config.model));
        Ok(self.config.model.clone())
    }

    fn summary(&mut self) -> Result<String, GpError> {
        self.trace.push("summary".into());
        Ok(format!(
            "Manufacturer: Canon Inc.\nModel: {}\n",
            self.config.model
        ))
    }

    fn get_widget(&mut self, name: &str) -> Result<Widget, GpError> {
        let Some((kind, value, choices)) = self.widget(name) else {
            self.trace.push(format!("get {name} -> not found"));
            return Err(GpError::new(
                GP_ERROR_BAD_PARAMETERS,
                format!("no widget {name:?}"),
            ));
        };
        self.fetches += 1;
        self.clock_s += 0.01;
        if choices.is_empty() {
            self.trace.push(format!("get {name} -> {value}"));
        } else {
            self.trace
                .push(format!("get {name} -> {value} ({} choices)", choices.len()));
        }
        Ok(Widget {
            name: name.into(),
            kind,
            value,
            choices,
            fetch: self.fetches,
        })
    }

    fn set_widget(&mut self, widget: &mut Widget, value: &str) -> Result<(), GpError> {
        let name = widget.name.clone();
        if widget.value == value {
            self.trace
                .push(format!("set {name} = {value} (unchanged: not sent)"));
            return Ok(());
        }
        if let Some(n) = self.busy.get_mut(&name) {
            if *n > 0 {
                *n -= 1;
                self.trace.push(format!("set {name} = {value} -> busy"));
                return Err(GpError::busy());
            }
        }
        match self.apply(&name, value) {
            Ok(effects) => {
                self.trace.push(format!("set {name} = {value}"));
                self.trace.extend(effects);
                widget.value = value.into();
                Ok(())
            }
            Err(e) => {
                self.trace
                    .push(format!("set {name} = {value} -> error {}", e.code));
                Err(e)
            }
        }
    }

    fn wait_for_event(&mut self, timeout_ms: u32) -> Result<GpEvent, GpError> {
        let ev = match self.events.pop_front() {
            Some(ev) => {
                self.clock_s += 0.05;
                ev
            }
            None => {
                self.clock_s += timeout_ms as f64 / 1000.0;
                GpEvent::Timeout
            }
        };
        let text = match &ev {
            GpEvent::Timeout => "TIMEOUT".to_string(),
            GpEvent::FileAdded { folder, name } => format!("FILE_ADDED {folder}/{name}"),
            GpEvent::FolderAdded { folder, name } => format!("FOLDER_ADDED {folder}/{name}"),
            GpEvent::FileChanged { folder, name } => format!("FILE_CHANGED {folder}/{name}"),
            GpEvent::CaptureComplete => "CAPTURE_COMPLETE".into(),
            GpEvent::Unknown(s) => format!("UNKNOWN {s}"),
        };
        self.trace.push(format!("wait {timeout_ms} ms -> {text}"));
        Ok(ev)
    }

    fn download(&mut self, folder: &str, name: &str) -> Result<Vec<u8>, GpError> {
        self.trace.push(format!("download {folder}/{name}"));
        self.clock_s += 0.2;
        if folder != CARD_FOLDER {
            return Err(GpError::new(-107, "Directory not found"));
        }
        self.files
            .get(name)
            .cloned()
            .ok_or_else(|| GpError::new(-108, "File not found"))
    }

    fn now_s(&self) -> f64 {
        self.clock_s
    }

    fn sleep_s(&mut self, seconds: f64) {
        if seconds > 0.0 && seconds.is_finite() {
            self.trace.push(format!("sleep {seconds:.3} s"));
            self.clock_s += seconds;
        }
    }
}
